//! Images to encoder inputs, as the Hugging Face image processors do it (the same
//! definitions as `godeform.model.preprocessing`, which is checked against
//! `transformers`):
//!
//! - `dinov3` (`DINOv3ViTImageProcessorFast`): `x = u8 * rescale_factor` in f32, a
//!   separable resize to S x S with PIL's antialiased triangle filter in float, then
//!   `(x - mean) / std`.
//! - `dinov2` (`BitImageProcessor`): Pillow's 8-bit bicubic resize (a = -0.5, 22-bit
//!   fixed-point weights, rounded to u8 after each pass) of the shorter side to
//!   `shortest_edge`, a centre crop to S x S, then `f32(f64(u8) * rescale_factor)` and
//!   `(x - mean) / std`.
//!
//! A resize to the size an image already has is skipped.

use crate::config::ModelConfig;
use crate::error::{Error, Result};

const PRECISION_BITS: u32 = 22;

/// A resampling filter of Pillow's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Filter {
    /// `BILINEAR`: the triangle, support 1.
    Triangle,
    /// `BICUBIC`: Keys' cubic with a = -0.5, support 2.
    Bicubic,
    /// `LANCZOS`: `sinc(x) sinc(x / 3)`, support 3.
    Lanczos,
}

impl Filter {
    fn support(self) -> f64 {
        match self {
            Filter::Triangle => 1.0,
            Filter::Bicubic => 2.0,
            Filter::Lanczos => 3.0,
        }
    }

    fn weight(self, x: f64) -> f64 {
        let x = x.abs();
        match self {
            Filter::Triangle if x < 1.0 => 1.0 - x,
            Filter::Bicubic if x < 1.0 => ((-0.5 + 2.0) * x - (-0.5 + 3.0)) * x * x + 1.0,
            Filter::Bicubic if x < 2.0 => (((x - 5.0) * x + 8.0) * x - 4.0) * -0.5,
            Filter::Lanczos if x < 3.0 => sinc(x) * sinc(x / 3.0),
            _ => 0.0,
        }
    }
}

/// `sin(pi x) / (pi x)`, 1 at 0 (Pillow's).
fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let px = std::f64::consts::PI * x;
        px.sin() / px
    }
}

/// `(m x n)` weights resizing an axis of `n` samples to `m` (each row sums to 1): PIL's
/// `precompute_coeffs`, output i centred at `(i + 0.5) n / m`, the filter stretched by
/// `max(n / m, 1)`, in f64.
fn resample_weights(n: usize, m: usize, filter: Filter) -> Vec<Vec<(usize, f64)>> {
    let scale = n as f64 / m as f64;
    let stretch = scale.max(1.0);
    let (support, inverse) = (filter.support() * stretch, 1.0 / stretch);
    (0..m)
        .map(|i| {
            let centre = (i as f64 + 0.5) * scale;
            let lo = ((centre - support + 0.5) as i64).max(0) as usize;
            let hi = ((centre + support + 0.5) as i64).min(n as i64) as usize;
            let w: Vec<f64> = (lo..hi)
                .map(|j| filter.weight((j as f64 - centre + 0.5) * inverse))
                .collect();
            let total: f64 = w.iter().sum();
            (lo..hi)
                .zip(w)
                .map(|(j, v)| (j, if total != 0.0 { v / total } else { v }))
                .collect()
        })
        .collect()
}

/// A float `(h, w, 3)` image resized along x to `m` columns (f32 weights, as the
/// reference's float32 einsum).
fn resize_x_f32(x: &[f32], h: usize, w: usize, m: usize) -> Vec<f32> {
    let weights = resample_weights(w, m, Filter::Triangle);
    let mut out = vec![0f32; h * m * 3];
    for y in 0..h {
        for (o, taps) in weights.iter().enumerate() {
            for c in 0..3 {
                out[(y * m + o) * 3 + c] = taps
                    .iter()
                    .map(|&(j, k)| k as f32 * x[(y * w + j) * 3 + c])
                    .sum();
            }
        }
    }
    out
}

fn resize_y_f32(x: &[f32], h: usize, w: usize, m: usize) -> Vec<f32> {
    let weights = resample_weights(h, m, Filter::Triangle);
    let mut out = vec![0f32; m * w * 3];
    for (o, taps) in weights.iter().enumerate() {
        for xx in 0..w {
            for c in 0..3 {
                out[(o * w + xx) * 3 + c] = taps
                    .iter()
                    .map(|&(j, k)| k as f32 * x[(j * w + xx) * 3 + c])
                    .sum();
            }
        }
    }
    out
}

/// Pillow's fixed-point weights.
fn fixed(taps: &[(usize, f64)]) -> Vec<(usize, i64)> {
    let one = f64::from(1u32 << PRECISION_BITS);
    taps.iter()
        .map(|&(j, w)| {
            (
                j,
                (if w < 0.0 {
                    w * one - 0.5
                } else {
                    w * one + 0.5
                })
                .trunc() as i64,
            )
        })
        .collect()
}

fn clip8(acc: i64) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// One 8-bit pass of an `(h, w, c)` image along x (`horizontal`) or y.
fn resize_u8_pass(
    x: &[u8],
    (h, w, c): (usize, usize, usize),
    m: usize,
    horizontal: bool,
    filter: Filter,
) -> Vec<u8> {
    let half = 1i64 << (PRECISION_BITS - 1);
    let k: Vec<Vec<(usize, i64)>> = resample_weights(if horizontal { w } else { h }, m, filter)
        .iter()
        .map(|t| fixed(t))
        .collect();
    let (oh, ow) = if horizontal { (h, m) } else { (m, w) };
    let mut out = vec![0u8; oh * ow * c];
    for y in 0..oh {
        for xx in 0..ow {
            let taps = &k[if horizontal { xx } else { y }];
            for ch in 0..c {
                let at = |j: usize| {
                    if horizontal {
                        (y * w + j) * c + ch
                    } else {
                        (j * w + xx) * c + ch
                    }
                };
                let acc: i64 = taps.iter().map(|&(j, kk)| kk * i64::from(x[at(j)])).sum();
                out[(y * ow + xx) * c + ch] = clip8(acc + half);
            }
        }
    }
    out
}

/// Pillow 13's 8-bit `resize` with `filter` of an `(h, w, c)` image to `(h2, w2)`: the
/// vertical pass first when `h - h2 > 2 (w - w2)` and `h > h2`, else the horizontal one;
/// a pass to the size an axis already has is skipped.
pub(crate) fn resize_u8(
    x: &[u8],
    (h, w, c): (usize, usize, usize),
    (h2, w2): (usize, usize),
    filter: Filter,
) -> Vec<u8> {
    let vertical_first = h > h2 && (h as i64 - h2 as i64) > (w as i64 - w2 as i64) * 2;
    let step_x = |img: Vec<u8>, hh: usize| {
        if w2 == w {
            img
        } else {
            resize_u8_pass(&img, (hh, w, c), w2, true, filter)
        }
    };
    let step_y = |img: Vec<u8>, ww: usize| {
        if h2 == h {
            img
        } else {
            resize_u8_pass(&img, (h, ww, c), h2, false, filter)
        }
    };
    if vertical_first {
        step_x(step_y(x.to_vec(), w), h2)
    } else {
        step_y(step_x(x.to_vec(), h), w2)
    }
}

/// The encoder input `3 x S x S` (channel-major f32) of an RGB image `rgb` (`height x
/// width x 3` u8, row-major) under `config`'s preprocessing.
pub fn preprocess(
    rgb: &[u8],
    width: usize,
    height: usize,
    config: &ModelConfig,
) -> Result<Vec<f32>> {
    if rgb.len() != width * height * 3 || width == 0 || height == 0 {
        return Err(Error::input(
            "preprocess",
            format!("{} bytes is not a {width} x {height} RGB image", rgb.len()),
        ));
    }
    let p = &config.preprocess;
    let s = config.encoder.image_size;
    let mean: Vec<f32> = p.image_mean.iter().map(|&v| v as f32).collect();
    let std: Vec<f32> = p.image_std.iter().map(|&v| v as f32).collect();
    if mean.len() != 3 || std.len() != 3 {
        return Err(Error::input(
            "preprocess",
            "image_mean and image_std need 3 values",
        ));
    }
    let hwc: Vec<f32> = match p.method.as_str() {
        "dinov3" => {
            let rescale = p.rescale_factor as f32;
            let mut f: Vec<f32> = rgb.iter().map(|&v| f32::from(v) * rescale).collect();
            if width != s {
                f = resize_x_f32(&f, height, width, s);
            }
            if height != s {
                f = resize_y_f32(&f, height, s, s);
            }
            f
        }
        "dinov2" => {
            let edge = p.shortest_edge;
            let (short, long) = (height.min(width), height.max(width));
            let long = (edge as f64 * long as f64 / short as f64) as usize;
            let (h2, w2) = if height <= width {
                (edge, long)
            } else {
                (long, edge)
            };
            if h2 < s || w2 < s {
                return Err(Error::input(
                    "preprocess",
                    format!("shortest_edge {edge} is smaller than the encoder's {s}"),
                ));
            }
            let resized = resize_u8(rgb, (height, width, 3), (h2, w2), Filter::Bicubic);
            let (top, left) = ((h2 - s) / 2, (w2 - s) / 2);
            let mut f = Vec::with_capacity(s * s * 3);
            for y in top..top + s {
                for x in left..left + s {
                    for c in 0..3 {
                        f.push(
                            (f64::from(resized[(y * w2 + x) * 3 + c]) * p.rescale_factor) as f32,
                        );
                    }
                }
            }
            f
        }
        other => {
            return Err(Error::input(
                "preprocess",
                format!("unknown method {other:?}"),
            ));
        }
    };
    let mut out = vec![0f32; 3 * s * s];
    for i in 0..s * s {
        for c in 0..3 {
            out[c * s * s + i] = (hwc[i * 3 + c] - mean[c]) / std[c];
        }
    }
    Ok(out)
}
