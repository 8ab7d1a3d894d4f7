//! Images: RGB (8-bit PNG written; PNG or JPEG read, a JPEG turned upright by its EXIF
//! orientation), masks (8-bit grey PNG written, 0 or 255; grey or a cut-out's alpha
//! read) and depth maps (16-bit grey PNG, `round(depth * DEPTH_SCALE)`, 0 = no surface).

use std::path::Path;

use crate::error::{Error, Result};
use crate::render::Image;

/// The most pixels an image may declare before it is decoded (64 megapixels), unless
/// the environment variable `GODEFORM_MAX_IMAGE_PIXELS` says otherwise: a file's header
/// is checked against it before any pixel buffer is allocated, so a tiny file declaring
/// a huge image (a decompression bomb) is refused instead of exhausting memory.
pub const DEFAULT_MAX_PIXELS: u64 = 64 * 1024 * 1024;

/// The pixel limit in force: `GODEFORM_MAX_IMAGE_PIXELS` when set to a positive integer,
/// else [`DEFAULT_MAX_PIXELS`].
pub fn max_pixels() -> u64 {
    std::env::var("GODEFORM_MAX_IMAGE_PIXELS")
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .filter(|&v| v > 0)
        .unwrap_or(DEFAULT_MAX_PIXELS)
}

/// Refuses a declared `width x height` above [`max_pixels`].
pub(crate) fn check_size(format: &'static str, width: u64, height: u64) -> Result<()> {
    let limit = max_pixels();
    if width.saturating_mul(height) > limit {
        return Err(Error::format(
            format,
            format!(
                "declares {width} x {height} pixels, more than the limit of {limit} \
                 (raise it with GODEFORM_MAX_IMAGE_PIXELS if the image is real)"
            ),
        ));
    }
    Ok(())
}

/// Depth PNG units per world unit: 1e4, so 16 bits cover depths up to 6.55 (the
/// canonical frame's objects have a diagonal of 1 and cameras stand about 2.5 away).
pub const DEPTH_SCALE: f32 = 10_000.0;

fn write_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<()> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    let fail = |e: png::EncodingError| Error::format("PNG", e.to_string()).in_file(path);
    let mut writer = encoder.write_header().map_err(fail)?;
    writer.write_image_data(data).map_err(fail)?;
    writer.finish().map_err(fail)?;
    super::write_atomically(path, &bytes)
}

/// PNG bytes as `(width, height, colour type, bit depth, bytes)`, as stored.
fn decode_png(
    bytes: &[u8],
    transformations: png::Transformations,
) -> Result<(u32, u32, png::ColorType, png::BitDepth, Vec<u8>)> {
    let fail = |e: png::DecodingError| Error::format("PNG", e.to_string());
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(transformations);
    let mut reader = decoder.read_info().map_err(fail)?;
    let (w, h) = (reader.info().width, reader.info().height);
    check_size("PNG", u64::from(w), u64::from(h))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| Error::format("PNG", "the image is too large"))?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(fail)?;
    buf.truncate(info.buffer_size());
    Ok((
        info.width,
        info.height,
        info.color_type,
        info.bit_depth,
        buf,
    ))
}

/// Writes an RGB image.
pub fn write_rgb(path: impl AsRef<Path>, image: &Image<[u8; 3]>) -> Result<()> {
    let data: Vec<u8> = image.pixels.iter().flatten().copied().collect();
    write_png(
        path.as_ref(),
        image.width,
        image.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &data,
    )
}

/// Writes a mask as 8-bit grey (255 = covered).
pub fn write_mask(path: impl AsRef<Path>, mask: &Image<bool>) -> Result<()> {
    let data: Vec<u8> = mask
        .pixels
        .iter()
        .map(|&m| if m { 255 } else { 0 })
        .collect();
    write_png(
        path.as_ref(),
        mask.width,
        mask.height,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &data,
    )
}

/// Writes a depth map as 16-bit grey in units of `1 / DEPTH_SCALE`; depths beyond the
/// 16-bit range are an error, not clipped.
pub fn write_depth(path: impl AsRef<Path>, depth: &Image<f32>) -> Result<()> {
    let path = path.as_ref();
    let mut data = Vec::with_capacity(depth.pixels.len() * 2);
    for &d in &depth.pixels {
        let q = (d * DEPTH_SCALE).round();
        if !(0.0..=65535.0).contains(&q) {
            return Err(Error::invalid(
                "depth",
                format!(
                    "{d} does not fit a 16-bit depth PNG (0 to {})",
                    65535.0 / DEPTH_SCALE
                ),
            )
            .in_file(path));
        }
        data.extend_from_slice(&(q as u16).to_be_bytes());
    }
    write_png(
        path,
        depth.width,
        depth.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &data,
    )
}

/// Reads a colour image as 8-bit RGB: a PNG (grey, grey + alpha, RGB, RGBA or palette,
/// 1 to 16 bits per channel; alpha dropped, 16-bit values reduced to their high byte) or
/// a JPEG (colour or grey, baseline or progressive; turned upright by its EXIF
/// orientation, as cameras and phones record it). The format is told by the file's
/// first bytes, not its name.
pub fn read_rgb(path: impl AsRef<Path>) -> Result<Image<[u8; 3]>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::from(e).in_file(path))?;
    decode_rgb(&bytes).map_err(|e| e.in_file(path))
}

/// Decodes PNG or JPEG bytes as [`read_rgb`] reads a file.
pub fn decode_rgb(bytes: &[u8]) -> Result<Image<[u8; 3]>> {
    Ok(decode_colour(bytes)?.0)
}

/// Reads a mask: covered where the alpha channel is above 127 when the PNG has one (a
/// cut-out), otherwise where the grey value (the red channel of a colour image) is above
/// 127, as [`write_mask`] writes it. PNG or JPEG, as [`read_rgb`].
pub fn read_mask(path: impl AsRef<Path>) -> Result<Image<bool>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::from(e).in_file(path))?;
    decode_mask(&bytes).map_err(|e| e.in_file(path))
}

/// Decodes PNG or JPEG bytes as [`read_mask`] reads a file.
pub fn decode_mask(bytes: &[u8]) -> Result<Image<bool>> {
    let (rgb, alpha) = decode_colour(bytes)?;
    let pixels = match alpha {
        Some(alpha) => alpha.iter().map(|&a| a > 127).collect(),
        None => rgb.pixels.iter().map(|p| p[0] > 127).collect(),
    };
    Ok(Image {
        width: rgb.width,
        height: rgb.height,
        pixels,
    })
}

/// An image as 8-bit RGB and, for a PNG with transparency, its alpha.
type WithAlpha = (Image<[u8; 3]>, Option<Vec<u8>>);

/// PNG or JPEG bytes as 8-bit RGB and, for a PNG with transparency, its alpha.
fn decode_colour(bytes: &[u8]) -> Result<WithAlpha> {
    if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        return Ok((decode_jpeg(bytes)?, None));
    }
    if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Err(Error::format(
            "image",
            "neither a PNG nor a JPEG (the first bytes are no signature of either)",
        ));
    }
    let (width, height, color, _, buf) =
        decode_png(bytes, png::Transformations::normalize_to_color8())?;
    let (pixels, alpha) = match color {
        png::ColorType::Rgb => (
            buf.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            None,
        ),
        png::ColorType::Rgba => (
            buf.chunks_exact(4).map(|c| [c[0], c[1], c[2]]).collect(),
            Some(buf.chunks_exact(4).map(|c| c[3]).collect()),
        ),
        png::ColorType::Grayscale => (buf.iter().map(|&g| [g; 3]).collect(), None),
        png::ColorType::GrayscaleAlpha => (
            buf.chunks_exact(2).map(|c| [c[0]; 3]).collect(),
            Some(buf.chunks_exact(2).map(|c| c[1]).collect()),
        ),
        // `normalize_to_color8` expands palettes to RGB(A).
        png::ColorType::Indexed => {
            return Err(Error::format("PNG", "a palette image was not expanded"));
        }
    };
    let image = Image {
        width,
        height,
        pixels,
    };
    Ok((image, alpha))
}

fn decode_jpeg(bytes: &[u8]) -> Result<Image<[u8; 3]>> {
    let fail = |e: jpeg_decoder::Error| match e {
        jpeg_decoder::Error::Io(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
            Error::format(
                "JPEG",
                "the file ends before its image data does (truncated?)",
            )
        }
        e => Error::format("JPEG", e.to_string()),
    };
    let mut decoder = jpeg_decoder::Decoder::new(bytes);
    decoder.read_info().map_err(fail)?;
    if let Some(info) = decoder.info() {
        check_size("JPEG", u64::from(info.width), u64::from(info.height))?;
    }
    let limit = usize::try_from(max_pixels().saturating_mul(3)).unwrap_or(usize::MAX);
    decoder.set_max_decoding_buffer_size(limit);
    let data = decoder.decode().map_err(fail)?;
    let info = decoder
        .info()
        .ok_or_else(|| Error::format("JPEG", "no frame header"))?;
    let pixels = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => {
            data.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
        }
        jpeg_decoder::PixelFormat::L8 => data.iter().map(|&g| [g; 3]).collect(),
        other => {
            return Err(Error::format(
                "JPEG",
                format!("pixel format {other:?} is not supported (colour or 8-bit grey only)"),
            ));
        }
    };
    let stored = Image {
        width: u32::from(info.width),
        height: u32::from(info.height),
        pixels,
    };
    Ok(match decoder.exif_data().and_then(exif_orientation) {
        Some(o) if o != 1 => upright(&stored, o),
        _ => stored,
    })
}

/// The orientation tag (0x0112, 1 to 8) of EXIF data that starts at its TIFF header;
/// `None` where the data holds no valid one.
fn exif_orientation(tiff: &[u8]) -> Option<u16> {
    let big = match tiff.get(..2)? {
        b"MM" => true,
        b"II" => false,
        _ => return None,
    };
    // The `n`-byte unsigned integer at `i`, in the data's byte order.
    let uint_at = |i: usize, n: usize| -> Option<u32> {
        let bytes = tiff.get(i..i.checked_add(n)?)?;
        let fold = |v: u32, &b: &u8| (v << 8) | u32::from(b);
        Some(if big {
            bytes.iter().fold(0, fold)
        } else {
            bytes.iter().rev().fold(0, fold)
        })
    };
    let u16_at = |i: usize| uint_at(i, 2).and_then(|v| u16::try_from(v).ok());
    if u16_at(2)? != 42 {
        return None;
    }
    let ifd = usize::try_from(uint_at(4, 4)?).ok()?;
    let entries = usize::from(u16_at(ifd)?);
    (0..entries)
        .map(|k| ifd + 2 + 12 * k)
        .find(|&e| u16_at(e) == Some(0x0112) && u16_at(e + 2) == Some(3))
        .and_then(|e| u16_at(e + 8))
        .filter(|o| (1..=8).contains(o))
}

/// `image` turned upright for EXIF orientation `o` (6 = rotate a quarter turn clockwise,
/// 8 = anticlockwise, 3 = half a turn; 2, 4, 5, 7 = those with a mirror; 1 and anything
/// else = as stored).
fn upright(image: &Image<[u8; 3]>, o: u16) -> Image<[u8; 3]> {
    let (w, h) = (image.width as usize, image.height as usize);
    let swap = o >= 5;
    let (ow, oh) = if swap { (h, w) } else { (w, h) };
    let mut pixels = Vec::with_capacity(w * h);
    for y in 0..oh {
        for x in 0..ow {
            // The stored pixel shown at (x, y).
            let (sx, sy) = match o {
                2 => (w - 1 - x, y),
                3 => (w - 1 - x, h - 1 - y),
                4 => (x, h - 1 - y),
                5 => (y, x),
                6 => (y, h - 1 - x),
                7 => (w - 1 - y, h - 1 - x),
                8 => (w - 1 - y, x),
                _ => (x, y),
            };
            pixels.push(image.pixels[sy * w + sx]);
        }
    }
    Image {
        width: ow as u32,
        height: oh as u32,
        pixels,
    }
}

/// Reads a depth map written by [`write_depth`].
pub fn read_depth(path: impl AsRef<Path>) -> Result<Image<f32>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::from(e).in_file(path))?;
    decode_depth(&bytes).map_err(|e| e.in_file(path))
}

/// Decodes PNG bytes as [`read_depth`] reads a file.
pub fn decode_depth(bytes: &[u8]) -> Result<Image<f32>> {
    let (width, height, color, depth, buf) = decode_png(bytes, png::Transformations::IDENTITY)?;
    if color != png::ColorType::Grayscale || depth != png::BitDepth::Sixteen {
        return Err(Error::format(
            "PNG",
            format!("a depth map must be 16-bit grey, got {color:?} {depth:?}"),
        ));
    }
    let pixels = buf
        .chunks_exact(2)
        .map(|c| f32::from(u16::from_be_bytes([c[0], c[1]])) / DEPTH_SCALE)
        .collect();
    Ok(Image {
        width,
        height,
        pixels,
    })
}
