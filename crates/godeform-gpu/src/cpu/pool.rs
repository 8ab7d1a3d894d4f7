//! Large host buffers kept for reuse by the CPU backend's operations.
//!
//! A forward pass makes and drops tensors of tens of megabytes at every layer (U-2-Net's
//! 320 x 320 x 64 maps are 26 MB). From the allocator each one is fresh memory mapped
//! from the kernel page by page as it is first written, and unmapped when dropped: on
//! the salient-object network that page-faulting took a fifth of the time, and its
//! concatenations twice as long as copying. A tensor's buffer of at least [`MIN_LEN`]
//! values goes back here when the last tensor holding it is dropped (`HostBuf`'s
//! `Drop`), and the next operation that needs about as many values takes it, its pages
//! already mapped. At most [`MAX_BYTES`] are kept; the oldest go first.

use std::sync::{Mutex, PoisonError};

/// Buffers shorter than this (f32 values: 1 MiB) come from the allocator as usual.
pub(crate) const MIN_LEN: usize = 1 << 18;

/// The most bytes of free buffers the backend keeps.
pub(crate) const MAX_BYTES: usize = 512 << 20;

/// Free buffers, oldest first, at most `max_bytes` of them.
pub(crate) struct Pool {
    free: Mutex<Vec<Vec<f32>>>,
    max_bytes: usize,
}

/// The CPU backend's pool.
pub(crate) static POOL: Pool = Pool::new(MAX_BYTES);

impl Pool {
    const fn new(max_bytes: usize) -> Pool {
        Pool {
            free: Mutex::new(Vec::new()),
            max_bytes,
        }
    }

    /// An empty vector with room for `len` values: a kept buffer with a capacity of
    /// `len` to `2 len` where there is one, else a new one.
    pub(crate) fn with_capacity(&self, len: usize) -> Vec<f32> {
        self.take(len).unwrap_or_else(|| Vec::with_capacity(len))
    }

    /// `len` zeros, in a kept buffer where [`Pool::with_capacity`] finds one.
    pub(crate) fn zeroed(&self, len: usize) -> Vec<f32> {
        match self.take(len) {
            Some(mut v) => {
                v.resize(len, 0.0);
                v
            }
            None => vec![0.0; len],
        }
    }

    fn take(&self, len: usize) -> Option<Vec<f32>> {
        if len < MIN_LEN {
            return None;
        }
        let mut free = self.free.lock().unwrap_or_else(PoisonError::into_inner);
        let (best, _) = free
            .iter()
            .enumerate()
            .filter(|(_, v)| (len..=2 * len).contains(&v.capacity()))
            .min_by_key(|(_, v)| v.capacity())?;
        let mut v = free.remove(best);
        v.clear();
        Some(v)
    }

    /// Keeps `v` for reuse when it is large enough to be worth it.
    pub(crate) fn keep(&self, v: Vec<f32>) {
        if v.capacity() < MIN_LEN {
            return;
        }
        let mut free = self.free.lock().unwrap_or_else(PoisonError::into_inner);
        free.push(v);
        let mut bytes: usize = free.iter().map(|v| v.capacity() * 4).sum();
        while bytes > self.max_bytes {
            let oldest = free.remove(0);
            bytes -= oldest.capacity() * 4;
        }
    }

    /// Bytes of free buffers kept now.
    #[cfg(test)]
    fn kept_bytes(&self) -> usize {
        let free = self.free.lock().unwrap_or_else(PoisonError::into_inner);
        free.iter().map(|v| v.capacity() * 4).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_are_reused_zeroed_and_bounded() {
        let pool = Pool::new(16 * MIN_LEN * 4);
        // A large buffer comes back zeroed, the same memory.
        let mut v = pool.zeroed(MIN_LEN + 5);
        v.iter_mut().for_each(|x| *x = 3.0);
        let at = v.as_ptr();
        pool.keep(v);
        let again = pool.zeroed(MIN_LEN);
        assert_eq!(again.as_ptr(), at);
        assert_eq!(again.len(), MIN_LEN);
        assert!(again.iter().all(|&x| x == 0.0));
        // Not for a request of less than half its size, nor for a larger one.
        pool.keep(again);
        assert_eq!(pool.kept_bytes(), (MIN_LEN + 5) * 4);
        drop(pool.with_capacity(MIN_LEN / 2 + MIN_LEN));
        drop(pool.with_capacity(3 * MIN_LEN));
        assert_eq!(pool.kept_bytes(), (MIN_LEN + 5) * 4);
        // Small buffers are not kept.
        pool.keep(Vec::with_capacity(MIN_LEN - 1));
        assert_eq!(pool.kept_bytes(), (MIN_LEN + 5) * 4);
        // Never more than max_bytes, the oldest (the first buffer) dropped first.
        for _ in 0..16 {
            pool.keep(Vec::with_capacity(MIN_LEN));
        }
        assert_eq!(pool.kept_bytes(), 16 * MIN_LEN * 4);
        assert!(pool.take(MIN_LEN + 5).is_none());
    }
}
