//! Images: RGB (8-bit PNG written; PNG, JPEG, WebP, TIFF or BMP read, turned upright by
//! its EXIF orientation), masks (8-bit grey PNG written, 0 or 255; grey or a cut-out's alpha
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

/// Refuses a declared `width x height` above [`max_pixels`] (of an image file, or of an
/// array given as an image: `format` names which).
pub fn check_size(format: &'static str, width: u64, height: u64) -> Result<()> {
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

/// Bytes an encoder made, written to `path` atomically; an encoding error names `path`.
fn write_encoded(path: &Path, encoded: Result<Vec<u8>>) -> Result<()> {
    super::write_atomically(path, &encoded.map_err(|e| e.in_file(path))?)
}

/// `frames` (each `width x height` pixels of `color` at `depth`) encoded as one PNG, or
/// as an animated PNG (APNG, looping) showing each frame for `delay_ms` when that is
/// given.
fn encode_png(
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    frames: &[&[u8]],
    delay_ms: Option<u16>,
) -> Result<Vec<u8>> {
    let fail = |e: png::EncodingError| Error::format("PNG", e.to_string());
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    if let Some(ms) = delay_ms {
        let count = u32::try_from(frames.len())
            .map_err(|_| Error::invalid("animation", "too many frames"))?;
        encoder.set_animated(count, 0).map_err(fail)?;
        encoder.set_frame_delay(ms, 1000).map_err(fail)?;
    }
    let mut writer = encoder.write_header().map_err(fail)?;
    for data in frames {
        writer.write_image_data(data).map_err(fail)?;
    }
    writer.finish().map_err(fail)?;
    Ok(bytes)
}

/// An RGB image as PNG bytes (for embedding, e.g. in an HTML report).
pub fn encode_rgb(image: &Image<[u8; 3]>) -> Result<Vec<u8>> {
    let data: Vec<u8> = image.pixels.iter().flatten().copied().collect();
    encode_png(
        image.width,
        image.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &[&data],
        None,
    )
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
    write_encoded(path.as_ref(), encode_rgb(image))
}

/// Writes RGB frames of one size as a looping animated PNG (APNG; viewers without APNG
/// show the first frame), each shown for `delay_ms` milliseconds.
pub fn write_rgb_animation(
    path: impl AsRef<Path>,
    frames: &[Image<[u8; 3]>],
    delay_ms: u16,
) -> Result<()> {
    let path = path.as_ref();
    let Some(first) = frames.first() else {
        return Err(Error::invalid("animation", "no frames").in_file(path));
    };
    if frames
        .iter()
        .any(|f| (f.width, f.height) != (first.width, first.height))
    {
        return Err(Error::invalid("animation", "frames of different sizes").in_file(path));
    }
    let data: Vec<Vec<u8>> = frames
        .iter()
        .map(|f| f.pixels.iter().flatten().copied().collect())
        .collect();
    let data: Vec<&[u8]> = data.iter().map(Vec::as_slice).collect();
    let encoded = encode_png(
        first.width,
        first.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &data,
        Some(delay_ms),
    );
    write_encoded(path, encoded)
}

/// Writes a mask as 8-bit grey (255 = covered).
pub fn write_mask(path: impl AsRef<Path>, mask: &Image<bool>) -> Result<()> {
    let data: Vec<u8> = mask
        .pixels
        .iter()
        .map(|&m| if m { 255 } else { 0 })
        .collect();
    let encoded = encode_png(
        mask.width,
        mask.height,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &[&data],
        None,
    );
    write_encoded(path.as_ref(), encoded)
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
    let encoded = encode_png(
        depth.width,
        depth.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &[&data],
        None,
    );
    write_encoded(path, encoded)
}

/// Reads a colour image as 8-bit RGB: a PNG (grey, grey + alpha, RGB, RGBA or palette,
/// 1 to 16 bits per channel; alpha dropped, 16-bit values reduced to their high byte), a
/// JPEG (colour, grey or CMYK, baseline or progressive), WebP, TIFF or BMP (through the
/// `image` crate), turned upright by its EXIF orientation, as cameras and phones record
/// it. The format is told by the file's first bytes, not its name.
pub fn read_rgb(path: impl AsRef<Path>) -> Result<Image<[u8; 3]>> {
    let path = path.as_ref();
    let bytes = read_image_file(path)?;
    decode_rgb(&bytes).map_err(|e| e.in_file(path))
}

/// Decodes image bytes as [`read_rgb`] reads a file.
pub fn decode_rgb(bytes: &[u8]) -> Result<Image<[u8; 3]>> {
    Ok(decode_colour(bytes)?.0)
}

/// A colour image and, when it is a cut-out, its alpha's mask ([`read_rgb_cutout`]).
pub type Cutout = (Image<[u8; 3]>, Option<Image<bool>>);

/// Reads a colour image as [`read_rgb`] does and, when it is a cut-out (an alpha
/// channel with some pixel at most 127: a transparent background), its mask: covered
/// where the alpha is above 127, as [`read_mask`] reads it.
pub fn read_rgb_cutout(path: impl AsRef<Path>) -> Result<Cutout> {
    let path = path.as_ref();
    let bytes = read_image_file(path)?;
    let (rgb, alpha) = decode_colour(&bytes).map_err(|e| e.in_file(path))?;
    let mask = alpha
        .filter(|a| a.iter().any(|&v| v <= 127))
        .map(|a| Image {
            width: rgb.width,
            height: rgb.height,
            pixels: a.iter().map(|&v| v > 127).collect(),
        });
    Ok((rgb, mask))
}

/// Reads a mask: covered where the alpha channel is above 127 when the PNG has one (a
/// cut-out), otherwise where the grey value (the red channel of a colour image) is above
/// 127, as [`write_mask`] writes it. Any format [`read_rgb`] reads.
pub fn read_mask(path: impl AsRef<Path>) -> Result<Image<bool>> {
    let path = path.as_ref();
    let bytes = read_image_file(path)?;
    decode_mask(&bytes).map_err(|e| e.in_file(path))
}

/// Decodes image bytes as [`read_mask`] reads a file.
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

/// The bytes of an image file: a regular file of at most
/// [`super::IMAGE_FILE_LIMIT`] bytes starting with a PNG, JPEG, WebP, TIFF or BMP
/// signature (checked before the rest is read).
fn read_image_file(path: &Path) -> Result<Vec<u8>> {
    super::read_checked(path, "image", super::IMAGE_FILE_LIMIT, |head| {
        let known = head.starts_with(b"\x89PNG\r\n\x1a\n")
            || matches!(
                image::guess_format(head),
                Ok(image::ImageFormat::Jpeg
                    | image::ImageFormat::WebP
                    | image::ImageFormat::Tiff
                    | image::ImageFormat::Bmp)
            );
        if known {
            Ok(())
        } else {
            Err(Error::format("image", NO_SIGNATURE))
        }
    })
}

/// What an image of no known format is told.
const NO_SIGNATURE: &str =
    "not a PNG, JPEG, WebP, TIFF or BMP (the first bytes are no signature of any)";

/// An image as 8-bit RGB and, for an image with transparency, its alpha.
type WithAlpha = (Image<[u8; 3]>, Option<Vec<u8>>);

/// Image bytes as 8-bit RGB and, for an image with transparency, its alpha.
fn decode_colour(bytes: &[u8]) -> Result<WithAlpha> {
    if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return match image::guess_format(bytes) {
            Ok(
                f @ (image::ImageFormat::Jpeg
                | image::ImageFormat::WebP
                | image::ImageFormat::Tiff
                | image::ImageFormat::Bmp),
            ) => decode_other(bytes, f),
            _ => Err(Error::format("image", NO_SIGNATURE)),
        };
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

/// A JPEG, WebP, TIFF or BMP decoded by the `image` crate (zune-jpeg for JPEG, CMYK
/// included) as 8-bit RGB and, where the format carries one, alpha; turned upright by
/// its EXIF orientation (JPEG, WebP, TIFF), as cameras and phones record it. The declared
/// size is checked against [`max_pixels`] before any pixel buffer is allocated.
fn decode_other(bytes: &[u8], format: image::ImageFormat) -> Result<WithAlpha> {
    use image::ImageDecoder;
    let name = match format {
        image::ImageFormat::Jpeg => "JPEG",
        image::ImageFormat::WebP => "WebP",
        image::ImageFormat::Tiff => "TIFF",
        _ => "BMP",
    };
    let fail = |e: image::ImageError| {
        let reason = e.to_string();
        let lower = reason.to_lowercase();
        let cut = [
            "end of file",
            "unexpectedeof",
            "not enough bytes",
            "premature end",
        ];
        if cut.iter().any(|c| lower.contains(c)) {
            Error::format(
                name,
                format!("the file ends before its image data does (truncated?): {reason}"),
            )
        } else {
            Error::format(name, reason)
        }
    };
    if format == image::ImageFormat::Jpeg
        && let Some((width, height)) = jpeg_declared_size(bytes)
    {
        // Before the decoder, which may stop at a later header first.
        check_size(name, u64::from(width), u64::from(height))?;
    }
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(bytes), format);
    let mut limits = image::Limits::default();
    limits.max_alloc = Some(max_pixels().saturating_mul(16));
    reader.limits(limits);
    let mut decoder = reader.into_decoder().map_err(fail)?;
    let (width, height) = decoder.dimensions();
    check_size(name, u64::from(width), u64::from(height))?;
    let orientation = decoder.orientation().map_err(fail)?;
    let mut decoded = image::DynamicImage::from_decoder(decoder).map_err(fail)?;
    decoded.apply_orientation(orientation);
    let image = |pixels| Image {
        width: decoded.width(),
        height: decoded.height(),
        pixels,
    };
    Ok(if decoded.color().has_alpha() {
        let rgba = decoded.to_rgba8();
        (
            image(rgba.pixels().map(|p| [p[0], p[1], p[2]]).collect()),
            Some(rgba.pixels().map(|p| p[3]).collect()),
        )
    } else {
        (
            image(decoded.to_rgb8().pixels().map(|p| p.0).collect()),
            None,
        )
    })
}

/// The `(width, height)` a JPEG's frame header (SOF0 to SOF15) declares, found by
/// walking its marker segments from the start; `None` when there is none before the
/// scan data or the segments do not hold together.
fn jpeg_declared_size(bytes: &[u8]) -> Option<(u32, u32)> {
    let mut at = 2;
    loop {
        let (&ff, &marker) = (bytes.get(at)?, bytes.get(at + 1)?);
        if ff != 0xFF {
            return None;
        }
        if marker == 0xFF {
            at += 1; // fill byte
            continue;
        }
        let length = usize::from(u16::from_be_bytes([
            *bytes.get(at + 2)?,
            *bytes.get(at + 3)?,
        ]));
        let frame = (0xC0..=0xCF).contains(&marker) && ![0xC4, 0xC8, 0xCC].contains(&marker);
        if frame {
            let h = u16::from_be_bytes([*bytes.get(at + 5)?, *bytes.get(at + 6)?]);
            let w = u16::from_be_bytes([*bytes.get(at + 7)?, *bytes.get(at + 8)?]);
            return Some((u32::from(w), u32::from(h)));
        }
        if marker == 0xDA || marker == 0xD9 {
            return None; // scan data or the end before any frame header
        }
        at += 2 + length;
    }
}

/// Reads a depth map written by [`write_depth`].
pub fn read_depth(path: impl AsRef<Path>) -> Result<Image<f32>> {
    let path = path.as_ref();
    let bytes = read_image_file(path)?;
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
