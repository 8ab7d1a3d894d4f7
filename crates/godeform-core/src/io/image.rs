//! Images: RGB (8-bit PNG written; PNG or JPEG read), masks (8-bit grey PNG, 0 or 255)
//! and depth maps (16-bit grey PNG, `round(depth * DEPTH_SCALE)`, 0 = no surface).

use std::io::BufWriter;
use std::path::Path;

use crate::error::{Error, Result};
use crate::render::Image;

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
    let file = std::fs::File::create(path).map_err(|e| Error::from(e).in_file(path))?;
    let mut encoder = png::Encoder::new(BufWriter::new(file), width, height);
    encoder.set_color(color);
    encoder.set_depth(depth);
    let fail = |e: png::EncodingError| Error::format("PNG", e.to_string()).in_file(path);
    let mut writer = encoder.write_header().map_err(fail)?;
    writer.write_image_data(data).map_err(fail)?;
    writer.finish().map_err(fail)
}

/// Reads a PNG as `(width, height, colour type, bit depth, bytes)`, as stored.
fn read_png(path: &Path) -> Result<(u32, u32, png::ColorType, png::BitDepth, Vec<u8>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::from(e).in_file(path))?;
    decode_png(&bytes, png::Transformations::IDENTITY).map_err(|e| e.in_file(path))
}

fn decode_png(
    bytes: &[u8],
    transformations: png::Transformations,
) -> Result<(u32, u32, png::ColorType, png::BitDepth, Vec<u8>)> {
    let fail = |e: png::DecodingError| Error::format("PNG", e.to_string());
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(transformations);
    let mut reader = decoder.read_info().map_err(fail)?;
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
/// a JPEG (colour or grey, baseline or progressive). The format is told by the file's
/// first bytes, not its name.
pub fn read_rgb(path: impl AsRef<Path>) -> Result<Image<[u8; 3]>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| Error::from(e).in_file(path))?;
    decode_rgb(&bytes).map_err(|e| e.in_file(path))
}

/// Decodes PNG or JPEG bytes as [`read_rgb`] reads a file.
pub fn decode_rgb(bytes: &[u8]) -> Result<Image<[u8; 3]>> {
    if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        return decode_jpeg(bytes);
    }
    if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Err(Error::format(
            "image",
            "neither a PNG nor a JPEG (the first bytes are no signature of either)",
        ));
    }
    let (width, height, color, _, buf) =
        decode_png(bytes, png::Transformations::normalize_to_color8())?;
    let pixels = match color {
        png::ColorType::Rgb => buf.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        png::ColorType::Rgba => buf.chunks_exact(4).map(|c| [c[0], c[1], c[2]]).collect(),
        png::ColorType::Grayscale => buf.iter().map(|&g| [g; 3]).collect(),
        png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).map(|c| [c[0]; 3]).collect(),
        // `normalize_to_color8` expands palettes to RGB(A).
        png::ColorType::Indexed => {
            return Err(Error::format("PNG", "a palette image was not expanded"));
        }
    };
    Ok(Image {
        width,
        height,
        pixels,
    })
}

fn decode_jpeg(bytes: &[u8]) -> Result<Image<[u8; 3]>> {
    let fail = |e: jpeg_decoder::Error| Error::format("JPEG", e.to_string());
    let mut decoder = jpeg_decoder::Decoder::new(bytes);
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
    Ok(Image {
        width: u32::from(info.width),
        height: u32::from(info.height),
        pixels,
    })
}

/// Reads a mask written by [`write_mask`] (any grey value above 127 is covered).
pub fn read_mask(path: impl AsRef<Path>) -> Result<Image<bool>> {
    let rgb = read_rgb(path)?;
    Ok(Image {
        width: rgb.width,
        height: rgb.height,
        pixels: rgb.pixels.iter().map(|p| p[0] > 127).collect(),
    })
}

/// Reads a depth map written by [`write_depth`].
pub fn read_depth(path: impl AsRef<Path>) -> Result<Image<f32>> {
    let path = path.as_ref();
    let (width, height, color, depth, buf) = read_png(path)?;
    if color != png::ColorType::Grayscale || depth != png::BitDepth::Sixteen {
        return Err(Error::format(
            "PNG",
            format!("a depth map must be 16-bit grey, got {color:?} {depth:?}"),
        )
        .in_file(path));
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
