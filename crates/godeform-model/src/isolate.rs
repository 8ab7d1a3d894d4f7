//! Masked photos (`godeform deform --mask`): a photo's object put on white and framed the way the
//! training renders frame it (object centred, its larger side about half the image), so
//! that a cluttered, off-centre photo reaches the network like a render; and the mask of
//! an object on a one-colour background (a render), for when no mask is given.

use crate::error::{Error, Result};
use godeform_core::render::Image;

/// The share of the image side that the object's mask box spans in the training
/// renders: the median over the 227 target views of the test set (seed 200) is 0.53,
/// 10% to 90% between 0.41 and 0.66; the box centre is within 2% of the image centre
/// (standard deviation).
pub const TRAINING_FILL: f32 = 0.53;

/// A pixel is background when no channel differs from the background colour by more
/// than this (out of 255): renders' anti-aliased edges and JPEG noise stay below it.
const BACKGROUND_TOLERANCE: u8 = 24;

/// At least this share of the border pixels must have the background colour.
const UNIFORM_BORDER: f64 = 0.9;

/// The object's mask in an image of an object on one background colour (a render): the
/// colour most of the border has (the median of each channel over the border pixels),
/// and every pixel that differs from it by more than [`BACKGROUND_TOLERANCE`] in some
/// channel. An image whose border is not one colour (under [`UNIFORM_BORDER`] of it),
/// or with nothing but background, is an error that asks for a mask.
pub fn background_mask(image: &Image<[u8; 3]>) -> Result<Image<bool>> {
    let background = border_colour(image)?;
    let is_background = |p: &[u8; 3]| near(p, &background);
    let pixels: Vec<bool> = image.pixels.iter().map(|p| !is_background(p)).collect();
    if !pixels.contains(&true) {
        return Err(Error::input(
            "image",
            format!("holds nothing but its background colour {background:?}"),
        ));
    }
    Ok(Image {
        width: image.width,
        height: image.height,
        pixels,
    })
}

/// Whether `p` is within [`BACKGROUND_TOLERANCE`] of `background` in every channel.
fn near(p: &[u8; 3], background: &[u8; 3]) -> bool {
    p.iter()
        .zip(background)
        .all(|(a, b)| a.abs_diff(*b) <= BACKGROUND_TOLERANCE)
}

/// The background colour of an image on one background colour (a render): the median
/// of each channel over the border pixels, when at least [`UNIFORM_BORDER`] of them are
/// within [`BACKGROUND_TOLERANCE`] of it; an error asking for a mask otherwise.
pub fn border_colour(image: &Image<[u8; 3]>) -> Result<[u8; 3]> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 || image.pixels.len() != w * h {
        return Err(Error::input("image", "has no pixels to find an object in"));
    }
    let border: Vec<[u8; 3]> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| x == 0 || y == 0 || x + 1 == w || y + 1 == h)
        .map(|(x, y)| image.pixels[y * w + x])
        .collect();
    let mut background = [0u8; 3];
    for (c, b) in background.iter_mut().enumerate() {
        let mut channel: Vec<u8> = border.iter().map(|p| p[c]).collect();
        channel.sort_unstable();
        *b = channel[channel.len() / 2];
    }
    let is_background = |p: &[u8; 3]| near(p, &background);
    let uniform = border.iter().filter(|p| is_background(p)).count();
    if (uniform as f64) < UNIFORM_BORDER * border.len() as f64 {
        return Err(Error::input(
            "image",
            format!(
                "its border is not one colour ({:.0}% of it is the median colour {background:?}), so the object cannot be told from the background: give its mask",
                100.0 * uniform as f64 / border.len() as f64
            ),
        ));
    }
    Ok(background)
}

/// The isolated image is at most this many pixels wide (the network reads 128 to 512).
const MAX_SIDE: u32 = 512;

/// `image` inside `mask` on white, cropped to the square centred on the mask's bounding
/// box whose side is the box's larger side divided by `fill` (white beyond the photo),
/// and reduced to at most [`MAX_SIDE`] pixels by averaging up to 4 x 4 samples a pixel.
pub fn isolate(image: &Image<[u8; 3]>, mask: &Image<bool>, fill: f32) -> Result<Image<[u8; 3]>> {
    if !(fill > 0.0 && fill <= 1.0) {
        return Err(Error::input(
            "masked image",
            format!("the mask fill must be in (0, 1], got {fill}"),
        ));
    }
    if (image.width, image.height) != (mask.width, mask.height) {
        return Err(Error::input(
            "masked image",
            format!(
                "the mask is {} x {} pixels, the image {} x {}",
                mask.width, mask.height, image.width, image.height
            ),
        ));
    }
    let w = image.width as usize;
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for (i, _) in mask.pixels.iter().enumerate().filter(|(_, m)| **m) {
        let (x, y) = (i % w, i / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
    }
    if x0 == usize::MAX {
        return Err(Error::input(
            "masked image",
            "the mask covers no pixel (covered: alpha, or else grey, above 127)",
        ));
    }
    let box_side = (x1 - x0).max(y1 - y0) as f32;
    let side = (box_side / fill).ceil();
    let (cx, cy) = ((x0 + x1) as f32 / 2.0, (y0 + y1) as f32 / 2.0);
    let (left, top) = (cx - side / 2.0, cy - side / 2.0);
    let out_side = (side as u32).clamp(1, MAX_SIDE);
    let step = side / out_side as f32;
    let k = step.ceil().clamp(1.0, 4.0) as usize;
    let mut pixels = Vec::with_capacity((out_side * out_side) as usize);
    for v in 0..out_side {
        for u in 0..out_side {
            let mut sum = [0u32; 3];
            for sy in 0..k {
                for sx in 0..k {
                    let x = left + (u as f32 + (sx as f32 + 0.5) / k as f32) * step;
                    let y = top + (v as f32 + (sy as f32 + 0.5) / k as f32) * step;
                    let inside = x >= 0.0
                        && y >= 0.0
                        && (x as usize) < w
                        && (y as usize) < mask.height as usize;
                    let p = if inside && mask.pixels[y as usize * w + x as usize] {
                        image.pixels[y as usize * w + x as usize]
                    } else {
                        [255; 3]
                    };
                    for c in 0..3 {
                        sum[c] += u32::from(p[c]);
                    }
                }
            }
            let n = (k * k) as u32;
            pixels.push(sum.map(|s| ((s + n / 2) / n) as u8));
        }
    }
    Ok(Image {
        width: out_side,
        height: out_side,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn photo(w: u32, h: u32) -> Image<[u8; 3]> {
        Image {
            width: w,
            height: h,
            pixels: (0..w * h)
                .map(|i| [(i % 251) as u8, (i % 13) as u8, 7])
                .collect(),
        }
    }

    fn mask(w: u32, h: u32, x: std::ops::Range<u32>, y: std::ops::Range<u32>) -> Image<bool> {
        Image {
            width: w,
            height: h,
            pixels: (0..w * h)
                .map(|i| x.contains(&(i % w)) && y.contains(&(i / w)))
                .collect(),
        }
    }

    #[test]
    fn the_object_is_centred_on_white_at_the_fill_and_keeps_its_pixels() -> Result<()> {
        let image = photo(90, 60);
        // A 20 x 10 box at (50..70, 5..15): centre (60, 10), larger side 20.
        let m = mask(90, 60, 50..70, 5..15);
        let out = isolate(&image, &m, 0.5)?;
        assert_eq!((out.width, out.height), (40, 40));
        // The square spans x 40..80, y -10..30: one output pixel per photo pixel.
        for v in 0..40u32 {
            for u in 0..40u32 {
                let (x, y) = (40 + u as i64, v as i64 - 10);
                let inside = (50..70).contains(&x) && (5..15).contains(&y);
                let want = if inside {
                    image.pixels[(y * 90 + x) as usize]
                } else {
                    [255; 3]
                };
                assert_eq!(out.pixels[(v * 40 + u) as usize], want, "({u}, {v})");
            }
        }
        Ok(())
    }

    #[test]
    fn a_large_photo_is_averaged_down_to_the_maximum_side() -> Result<()> {
        let (w, h) = (2000, 1500);
        let image = Image {
            width: w,
            height: h,
            pixels: vec![[10, 20, 30]; (w * h) as usize],
        };
        let out = isolate(&image, &mask(w, h, 0..w, 0..h), 1.0)?;
        assert_eq!((out.width, out.height), (MAX_SIDE, MAX_SIDE));
        // The square is 2000 wide over 1500 rows: an eighth above and below is white.
        let row = |v: u32| out.pixels[(v * MAX_SIDE + MAX_SIDE / 2) as usize];
        assert_eq!(row(MAX_SIDE / 2), [10, 20, 30]);
        assert_eq!(row(2), [255; 3]);
        assert_eq!(row(MAX_SIDE - 3), [255; 3]);
        Ok(())
    }

    #[test]
    fn bad_masks_and_fills_are_refused_with_the_reason() {
        let image = photo(30, 20);
        let msg = |r: Result<Image<[u8; 3]>>| r.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(msg(isolate(&image, &mask(30, 21, 0..5, 0..5), 0.5)).contains("30 x 21"));
        assert!(msg(isolate(&image, &mask(30, 20, 0..0, 0..0), 0.5)).contains("no pixel"));
        for fill in [0.0, -1.0, 1.5, f32::NAN] {
            assert!(
                msg(isolate(&image, &mask(30, 20, 0..5, 0..5), fill))
                    .contains("mask fill must be in")
            );
        }
    }
}
