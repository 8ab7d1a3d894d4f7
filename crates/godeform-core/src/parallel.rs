//! The crate's one switch between rayon and sequential loops (feature `parallel`).

/// Calls `f(i, row)` for every `row_len`-long row of `out`, in parallel when the
/// `parallel` feature is on. Rows are independent, so the result does not depend on
/// the thread count. Once a stop is requested ([`crate::cancel`]) the rows not begun
/// are skipped and the call returns [`crate::Error::Cancelled`].
pub(crate) fn fill_rows<T: Send, F>(out: &mut [T], row_len: usize, f: F) -> crate::Result<()>
where
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    if row_len == 0 {
        return Ok(());
    }
    let fill = |(i, row): (usize, &mut [T])| {
        if !crate::cancel::requested() {
            f(i, row);
        }
    };
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        out.par_chunks_mut(row_len)
            .with_min_len(64)
            .enumerate()
            .for_each(fill);
    }
    #[cfg(not(feature = "parallel"))]
    out.chunks_mut(row_len).enumerate().for_each(fill);
    crate::cancel::check()
}

/// `(0..n).map(f).collect()`, in parallel when the `parallel` feature is on; the order
/// of the result is that of the indices either way.
pub(crate) fn map_indices<T: Send, F>(n: usize, f: F) -> Vec<T>
where
    F: Fn(usize) -> T + Sync + Send,
{
    #[cfg(feature = "parallel")]
    {
        use rayon::prelude::*;
        (0..n).into_par_iter().map(f).collect()
    }
    #[cfg(not(feature = "parallel"))]
    (0..n).map(f).collect()
}

/// Number of worker threads the parallel loops use (1 without the `parallel` feature).
pub fn threads() -> usize {
    #[cfg(feature = "parallel")]
    {
        rayon::current_num_threads()
    }
    #[cfg(not(feature = "parallel"))]
    1
}

/// Wakes the thread pool ahead of a short parallel job (feature `parallel`; a no-op
/// otherwise): the workers start while the caller prepares the job's data, and then pick
/// it up without the wake-up delay, which on the 2-core VM is as long as a 100 us job
/// (Chamfer at 1024 points: 165 us per call without, 100 us with).
pub(crate) fn wake() {
    #[cfg(feature = "parallel")]
    for _ in 0..rayon::current_num_threads() {
        rayon::spawn(|| {});
    }
}
