//! Camera frames from robot recordings (MCAP): ROS 2 `sensor_msgs/msg/Image` and
//! `sensor_msgs/msg/CompressedImage` (CDR), and Foxglove `RawImage` / `CompressedImage`
//! (JSON), decoded to RGB. A frame that cannot be decoded is an error for that frame.

use anyhow::{Context, Result, bail};
use base64::Engine;
use godeform_core::render::Image;

/// A little-endian CDR reader (ROS 2's encoding: a 4-byte encapsulation header, then
/// fields aligned to their size relative to the end of that header).
struct Cdr<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Cdr<'a> {
    fn new(data: &'a [u8]) -> Result<Cdr<'a>> {
        match data.get(..4) {
            Some([0, 1, _, _]) => Ok(Cdr {
                data: &data[4..],
                pos: 0,
            }),
            Some([0, 0, _, _]) => bail!("big-endian CDR is not supported"),
            _ => bail!("not a CDR message (bad encapsulation header)"),
        }
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8]> {
        self.pos = self.pos.div_ceil(align) * align;
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .context("message ends early")?;
        let out = &self.data[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn u32(&mut self) -> Result<u32> {
        let b = self.take(4, 4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1, 1)?[0])
    }

    fn string(&mut self) -> Result<String> {
        let n = self.u32()? as usize;
        let b = self.take(n, 1)?;
        Ok(String::from_utf8_lossy(b.strip_suffix(&[0]).unwrap_or(b)).into_owned())
    }

    fn bytes(&mut self) -> Result<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n, 1)
    }

    /// `std_msgs/Header`: stamp (sec, nanosec) and frame id, skipped.
    fn header(&mut self) -> Result<()> {
        self.u32()?;
        self.u32()?;
        self.string()?;
        Ok(())
    }
}

/// Raw pixels of `encoding` (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) to RGB.
fn raw(width: u32, height: u32, step: u32, encoding: &str, data: &[u8]) -> Result<Image<[u8; 3]>> {
    let channels = match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" | "8UC1" => 1,
        other => {
            bail!("image encoding {other:?} is not supported (rgb8, bgr8, rgba8, bgra8, mono8)")
        }
    };
    let (w, h, step) = (width as usize, height as usize, step as usize);
    if w == 0 || h == 0 || step < w * channels || data.len() < step * (h - 1) + w * channels {
        bail!(
            "{} bytes do not hold a {w} x {h} {encoding} image with row step {step}",
            data.len()
        );
    }
    let bgr = encoding.starts_with("bgr");
    let mut pixels = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let p = &data[y * step + x * channels..y * step + (x + 1) * channels];
            pixels.push(match (channels, bgr) {
                (1, _) => [p[0]; 3],
                (_, true) => [p[2], p[1], p[0]],
                _ => [p[0], p[1], p[2]],
            });
        }
    }
    Ok(Image {
        width,
        height,
        pixels,
    })
}

/// PNG or JPEG bytes to RGB.
fn compressed(format: &str, data: &[u8]) -> Result<Image<[u8; 3]>> {
    godeform_core::io::image::decode_rgb(data)
        .with_context(|| format!("compressed image of format {format:?}"))
}

/// Whether godeform can decode messages of `schema` in `encoding`.
pub fn supported(schema: &str, encoding: &str) -> bool {
    matches!(
        (schema, encoding),
        (
            "sensor_msgs/msg/Image" | "sensor_msgs/msg/CompressedImage",
            "cdr"
        ) | ("foxglove.RawImage" | "foxglove.CompressedImage", "json")
    )
}

/// Decodes one message of `schema` (see [`supported`]).
pub fn decode(schema: &str, data: &[u8]) -> Result<Image<[u8; 3]>> {
    match schema {
        "sensor_msgs/msg/Image" => {
            let mut c = Cdr::new(data)?;
            c.header()?;
            let (height, width) = (c.u32()?, c.u32()?);
            let encoding = c.string()?;
            if c.u8()? != 0 {
                bail!("big-endian pixel data is not supported");
            }
            let step = c.u32()?;
            raw(width, height, step, &encoding, c.bytes()?)
        }
        "sensor_msgs/msg/CompressedImage" => {
            let mut c = Cdr::new(data)?;
            c.header()?;
            let format = c.string()?;
            compressed(&format, c.bytes()?)
        }
        _ => {
            let json: serde_json::Value = serde_json::from_slice(data).context("not JSON")?;
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(json["data"].as_str().context("no base64 `data` field")?)
                .context("`data` is not base64")?;
            if schema == "foxglove.RawImage" {
                let field = |k: &str| {
                    json[k]
                        .as_u64()
                        .map(|v| v as u32)
                        .with_context(|| format!("no `{k}` field"))
                };
                raw(
                    field("width")?,
                    field("height")?,
                    field("step")?,
                    json["encoding"].as_str().unwrap_or(""),
                    &bytes,
                )
            } else {
                compressed(json["format"].as_str().unwrap_or(""), &bytes)
            }
        }
    }
}
