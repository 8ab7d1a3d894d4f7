//! The image convolution computed directly from the image, on x86-64 CPUs with AVX2 and
//! FMA, for output channel counts that are multiples of [`CHANNELS`].
//!
//! Each tile of [`PIXELS`] output pixels x [`CHANNELS`] channels keeps its sums in 12
//! vector registers while every tap and input channel is added in (one weight row
//! loaded, one input value broadcast per pixel), which keeps the FMA units busy. Taps
//! that fall outside the image are left out (the pixels near the border go one at a
//! time with their own taps), so nothing is copied: the copy-and-multiply path (a
//! zero-padded copy of the image, each pixel's taps side by side, a product, the output
//! cropped from a wider grid) spent more time writing fresh memory than multiplying on
//! U-2-Net's 16- to 64-channel layers.

/// Output channels per tile: two 8-lane vectors.
pub(super) const CHANNELS: usize = 16;

/// Output pixels per tile: 6 x 2 sums, the 12 of the 16 vector registers that leave room
/// for the two weight vectors and the broadcast input.
const PIXELS: usize = 6;

/// A convolution the direct kernel can run: the image, its shape, and the weights in
/// [`Conv::new`]'s layout.
pub(super) struct Conv<'a> {
    /// The image, `[height * width, cin]` row-major.
    x: &'a [f32],
    height: usize,
    width: usize,
    cin: usize,
    cout: usize,
    /// Kernel side (odd).
    k: usize,
    dilation: usize,
    /// The weights `[k^2, Cin, Cout]` repacked as `[Cout / CHANNELS, k^2, Cin, CHANNELS]`:
    /// a tile reads its weights as one contiguous run. (Passes over blocks of the input
    /// channels, each block's weights kept in the L1 cache, were slower: every pass loads
    /// and stores the tile's sums, and the prefetcher streams the whole run from L2.)
    weights: Vec<f32>,
}

/// One tap of the kernel as a pixel's tile reads it.
#[derive(Clone, Copy)]
struct Tap {
    /// Offset of the tap's input from the output pixel's own input, values.
    offset: isize,
    /// Index among the kernel's k^2 taps (row-major).
    index: usize,
}

impl<'a> Conv<'a> {
    /// The direct kernel for this convolution, or `None` where this CPU has none or `cout`
    /// is not a multiple of [`CHANNELS`]. `x` is `[height * width, cin]`, `weights`
    /// `[k^2, cin, cout]`, row-major.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        x: &'a [f32],
        weights: &[f32],
        (height, width): (usize, usize),
        k: usize,
        dilation: usize,
        cin: usize,
        cout: usize,
    ) -> Option<Self> {
        if cout == 0 || !cout.is_multiple_of(CHANNELS) || cin == 0 || !available() {
            return None;
        }
        assert_eq!(x.len(), height * width * cin);
        assert_eq!(weights.len(), k * k * cin * cout);
        let mut packed = Vec::with_capacity(weights.len());
        for block in 0..cout / CHANNELS {
            for row in weights.chunks_exact(cout) {
                packed.extend_from_slice(&row[block * CHANNELS..(block + 1) * CHANNELS]);
            }
        }
        Some(Conv {
            x,
            height,
            width,
            cin,
            cout,
            k,
            dilation,
            weights: packed,
        })
    }

    /// Adds the convolution of output rows `first_row..` into `dst` (whole rows of
    /// `width x cout`, holding the bias or zeros).
    pub(super) fn rows(&self, first_row: usize, dst: &mut [f32]) {
        let (w, cin, cout) = (self.width, self.cin, self.cout);
        let rows = dst.len() / (w * cout);
        assert!(dst.len() == rows * w * cout && first_row + rows <= self.height);
        let r = (self.k / 2) as isize;
        let d = self.dilation as isize;
        // The columns whose taps all lie inside the image.
        let (lo, hi) = ((r * d) as usize, (w as isize - r * d).max(0) as usize);
        let taps = self.k * self.k;
        let (mut row_taps, mut inside, mut pixel_taps) = (
            Vec::with_capacity(taps),
            Vec::with_capacity(taps),
            Vec::with_capacity(taps),
        );
        for row in 0..rows {
            let y = (first_row + row) as isize;
            // Taps in rows of the image, with their column step.
            row_taps.clear();
            for (index, (dy, dx)) in self.offsets().enumerate() {
                if (0..self.height as isize).contains(&(y + dy * d)) {
                    let offset = ((dy * d) * w as isize + dx * d) * cin as isize;
                    row_taps.push((dx, Tap { offset, index }));
                }
            }
            inside.clear();
            inside.extend(row_taps.iter().map(|&(_, tap)| tap));
            let out = &mut dst[row * w * cout..(row + 1) * w * cout];
            let mut x = 0;
            while x < w {
                let interior = x >= lo && x < hi;
                let run = if interior && x + PIXELS <= hi {
                    PIXELS
                } else {
                    1
                };
                let pixel_set = if interior {
                    &inside
                } else {
                    // A pixel near the left or right border: its taps in columns of the
                    // image.
                    let column = |dx: isize| x as isize + dx * d;
                    pixel_taps.clear();
                    pixel_taps.extend(
                        row_taps
                            .iter()
                            .filter(|(dx, _)| (0..w as isize).contains(&column(*dx)))
                            .map(|&(_, tap)| tap),
                    );
                    &pixel_taps
                };
                // Every block of output channels while the pixels' inputs are in cache.
                for (block, weights) in self.weights.chunks_exact(taps * cin * CHANNELS).enumerate()
                {
                    let span = Span {
                        x: self.x,
                        start: (y as usize * w + x) * cin,
                        pixels: run,
                        cin,
                        taps: pixel_set,
                        weights,
                    };
                    tile(&span, &mut out[x * cout + block * CHANNELS..], cout);
                }
                x += run;
            }
        }
    }

    /// The kernel's taps `(dy, dx)`, row-major, from `(-k/2, -k/2)`.
    fn offsets(&self) -> impl Iterator<Item = (isize, isize)> + use<> {
        let r = (self.k / 2) as isize;
        (-r..=r).flat_map(move |dy| (-r..=r).map(move |dx| (dy, dx)))
    }
}

/// Whether this CPU has the direct kernel.
fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// `pixels` consecutive output pixels of one row, for one block of [`CHANNELS`] output
/// channels.
struct Span<'a> {
    /// The image, `[pixels, cin]`.
    x: &'a [f32],
    /// Where the first pixel's input is in `x`.
    start: usize,
    /// 1 or [`PIXELS`].
    pixels: usize,
    /// Input channels: values from one pixel to the next.
    cin: usize,
    /// The taps inside the image for every pixel of the span.
    taps: &'a [Tap],
    /// The block's weights: k^2 x `cin` rows of [`CHANNELS`].
    weights: &'a [f32],
}

/// Adds the span's sums into `out` (pixel `i`'s [`CHANNELS`] values at `i cout`), after
/// checking that every read stays inside the image and the weights.
fn tile(span: &Span<'_>, out: &mut [f32], cout: usize) {
    assert!(span.pixels > 0 && out.len() >= (span.pixels - 1) * cout + CHANNELS);
    for tap in span.taps {
        let first = span.start as isize + tap.offset;
        let last = first + (span.pixels * span.cin) as isize;
        assert!(first >= 0 && last as usize <= span.x.len());
        assert!((tap.index + 1) * span.cin * CHANNELS <= span.weights.len());
    }
    assert!(available());
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the CPU has AVX2 and FMA, and the checks above keep every read within
    // the image and the weights and every write within `out`.
    unsafe {
        if span.pixels == PIXELS {
            avx2::sums::<PIXELS>(span, out.as_mut_ptr(), cout)
        } else {
            avx2::sums::<1>(span, out.as_mut_ptr(), cout)
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _mm256_broadcast_ss, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_setzero_ps,
        _mm256_storeu_ps,
    };

    use super::{CHANNELS, Span};

    /// `P` (= `span.pixels`) output pixels' [`CHANNELS`] channels at `out` (row stride
    /// `cout`): their sums over the span's taps and input channels added to what `out`
    /// holds.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; every tap's reads lie in `span.x`, its weights in
    /// `span.weights`, and `out + i cout` holds [`CHANNELS`] values for `i < P`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn sums<const P: usize>(span: &Span<'_>, out: *mut f32, cout: usize) {
        let cin = span.cin;
        // SAFETY: the reads and writes are those the caller vouches for.
        unsafe {
            let mut acc: [[__m256; 2]; P] = [[_mm256_setzero_ps(); 2]; P];
            for (i, pair) in acc.iter_mut().enumerate() {
                *pair = [
                    _mm256_loadu_ps(out.add(i * cout)),
                    _mm256_loadu_ps(out.add(i * cout + 8)),
                ];
            }
            for tap in span.taps {
                let x = span.x.as_ptr().offset(span.start as isize + tap.offset);
                let mut w = span.weights.as_ptr().add(tap.index * cin * CHANNELS);
                for c in 0..cin {
                    let (w0, w1) = (_mm256_loadu_ps(w), _mm256_loadu_ps(w.add(8)));
                    for (i, pair) in acc.iter_mut().enumerate() {
                        let v = _mm256_broadcast_ss(&*x.add(i * cin + c));
                        pair[0] = _mm256_fmadd_ps(v, w0, pair[0]);
                        pair[1] = _mm256_fmadd_ps(v, w1, pair[1]);
                    }
                    w = w.add(CHANNELS);
                }
            }
            for (i, pair) in acc.iter().enumerate() {
                _mm256_storeu_ps(out.add(i * cout), pair[0]);
                _mm256_storeu_ps(out.add(i * cout + 8), pair[1]);
            }
        }
    }
}
