//! Camera frames from robot recordings (MCAP): ROS 2 `sensor_msgs/msg/Image` and
//! `sensor_msgs/msg/CompressedImage` (CDR), and Foxglove `RawImage` / `CompressedImage`
//! (JSON, or protobuf as Foxglove's own SDKs write them: `foxglove.RawImage` width 2,
//! height 3 and step 5 fixed32, encoding 4, data 6; `foxglove.CompressedImage` data 2,
//! format 3; other fields skipped), decoded to RGB. A frame that cannot be decoded is an error for that frame.
//! Raw frames are held to the same pixel limit as image files
//! ([`super::image::max_pixels`]).

use base64::Engine;

use crate::error::{Error, Result};
use crate::render::Image;

fn cdr_error(reason: impl Into<String>) -> Error {
    Error::format("CDR", reason)
}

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
            Some([0, 0, _, _]) => Err(cdr_error("big-endian CDR is not supported")),
            _ => Err(cdr_error("not a CDR message (bad encapsulation header)")),
        }
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8]> {
        self.pos = self.pos.div_ceil(align) * align;
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| cdr_error("the message ends early"))?;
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

    /// `std_msgs/Header`: stamp (sec, nanosec), skipped, and the frame id.
    fn header(&mut self) -> Result<String> {
        self.u32()?;
        self.u32()?;
        self.string()
    }
}

fn protobuf_error(reason: impl Into<String>) -> Error {
    Error::format("Foxglove image protobuf", reason)
}

/// A protobuf field's value by wire type.
#[derive(Clone, Copy, Debug)]
enum Wire<'a> {
    Varint(u64),
    /// Skipped: no Foxglove image field is 64-bit.
    Fixed64,
    Bytes(&'a [u8]),
    Fixed32(u32),
}

/// The fields of one protobuf message in order: (field number, value). Groups (wire
/// types 3 and 4, deprecated) and lengths past the end are errors.
fn protobuf_fields(data: &[u8]) -> Result<Vec<(u64, Wire<'_>)>> {
    let mut pos = 0usize;
    let varint = |pos: &mut usize| -> Result<u64> {
        let mut value = 0u64;
        for shift in (0..64).step_by(7) {
            let byte = *data
                .get(*pos)
                .ok_or_else(|| protobuf_error("the message ends inside a varint"))?;
            *pos += 1;
            value |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(protobuf_error("a varint longer than 10 bytes"))
    };
    let take = |pos: &mut usize, n: u64| -> Result<&[u8]> {
        let end = usize::try_from(n)
            .ok()
            .and_then(|n| pos.checked_add(n))
            .filter(|&e| e <= data.len())
            .ok_or_else(|| {
                protobuf_error(format!(
                    "a field of {n} bytes at byte {pos} ends past the message"
                ))
            })?;
        let out = &data[*pos..end];
        *pos = end;
        Ok(out)
    };
    let mut fields = Vec::new();
    while pos < data.len() {
        let tag = varint(&mut pos)?;
        let value = match tag & 7 {
            0 => Wire::Varint(varint(&mut pos)?),
            1 => {
                take(&mut pos, 8)?;
                Wire::Fixed64
            }
            2 => {
                let n = varint(&mut pos)?;
                Wire::Bytes(take(&mut pos, n)?)
            }
            5 => {
                let b = take(&mut pos, 4)?;
                Wire::Fixed32(u32::from_le_bytes(b.try_into().unwrap_or_default()))
            }
            other => {
                return Err(protobuf_error(format!(
                    "field {} has wire type {other}, which a Foxglove image does not use",
                    tag >> 3
                )));
            }
        };
        fields.push((tag >> 3, value));
    }
    Ok(fields)
}

/// A Foxglove `RawImage` or `CompressedImage` in protobuf.
fn decode_foxglove_protobuf(schema: &str, data: &[u8]) -> Result<Frame> {
    let fields = protobuf_fields(data)?;
    // The last occurrence of a field wins, as protobuf parsers do.
    let last = |number: u64| {
        fields
            .iter()
            .rev()
            .find(|(n, _)| *n == number)
            .map(|(_, v)| *v)
    };
    let bytes = |number: u64, name: &str| -> Result<&[u8]> {
        match last(number) {
            Some(Wire::Bytes(b)) => Ok(b),
            None => Ok(&[]),
            Some(_) => Err(protobuf_error(format!(
                "`{name}` (field {number}) is not length-delimited"
            ))),
        }
    };
    let text = |number: u64, name: &str| -> Result<String> {
        std::str::from_utf8(bytes(number, name)?)
            .map(str::to_owned)
            .map_err(|_| protobuf_error(format!("`{name}` (field {number}) is not UTF-8")))
    };
    if schema == "foxglove.RawImage" {
        let size = |number: u64, name: &str| -> Result<u32> {
            match last(number) {
                Some(Wire::Fixed32(v)) => Ok(v),
                Some(Wire::Varint(v)) => u32::try_from(v)
                    .map_err(|_| protobuf_error(format!("`{name}` is {v}, not below 2^32"))),
                None => Ok(0),
                Some(_) => Err(protobuf_error(format!(
                    "`{name}` (field {number}) is not an integer"
                ))),
            }
        };
        Ok(Frame {
            image: raw(
                size(2, "width")?,
                size(3, "height")?,
                size(5, "step")?,
                &text(4, "encoding")?,
                bytes(6, "data")?,
            )?,
            frame_id: text(7, "frame_id")?,
        })
    } else {
        Ok(Frame {
            image: compressed(&text(3, "format")?, bytes(2, "data")?)?,
            frame_id: text(4, "frame_id")?,
        })
    }
}

/// A decoded camera frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The image, RGB.
    pub image: Image<[u8; 3]>,
    /// The message's coordinate frame (its `frame_id`; empty when it gives none).
    pub frame_id: String,
}

/// Raw pixels of `encoding` (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`) to RGB.
fn raw(width: u32, height: u32, step: u32, encoding: &str, data: &[u8]) -> Result<Image<[u8; 3]>> {
    let fail = |reason: String| Error::format("raw image", reason);
    let channels: u64 = match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" | "8UC1" => 1,
        other => {
            return Err(fail(format!(
                "image encoding {other:?} is not supported (rgb8, bgr8, rgba8, bgra8, mono8)"
            )));
        }
    };
    super::image::check_size("raw image", u64::from(width), u64::from(height))?;
    // In u64 with the sizes below 2^32, so none of these products overflows.
    let (w, h, step) = (u64::from(width), u64::from(height), u64::from(step));
    let needed = (step * h.saturating_sub(1)).checked_add(w * channels);
    if w == 0 || h == 0 || step < w * channels || needed.is_none_or(|n| (data.len() as u64) < n) {
        return Err(fail(format!(
            "{} bytes do not hold a {w} x {h} {encoding} image with row step {step}",
            data.len()
        )));
    }
    let (w, h, step, channels) = (w as usize, h as usize, step as usize, channels as usize);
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
    super::image::decode_rgb(data).map_err(|e| {
        Error::invalid(
            format!("compressed image of format {format:?}"),
            e.to_string(),
        )
    })
}

/// Whether godeform can decode messages of `schema` in `encoding`.
pub fn supported(schema: &str, encoding: &str) -> bool {
    matches!(
        (schema, encoding),
        (
            "sensor_msgs/msg/Image" | "sensor_msgs/msg/CompressedImage",
            "cdr"
        ) | (
            "foxglove.RawImage" | "foxglove.CompressedImage",
            "json" | "protobuf"
        )
    )
}

/// Decodes one message of `schema` in `encoding` (see [`supported`]).
pub fn decode(schema: &str, encoding: &str, data: &[u8]) -> Result<Frame> {
    if encoding == "protobuf" {
        return match schema {
            "foxglove.RawImage" | "foxglove.CompressedImage" => {
                decode_foxglove_protobuf(schema, data)
            }
            other => Err(Error::invalid(
                format!("schema {other:?} in protobuf"),
                "not a camera image schema godeform reads",
            )),
        };
    }
    match schema {
        "sensor_msgs/msg/Image" => {
            let mut c = Cdr::new(data)?;
            let frame_id = c.header()?;
            let (height, width) = (c.u32()?, c.u32()?);
            let encoding = c.string()?;
            if c.u8()? != 0 {
                return Err(cdr_error("big-endian pixel data is not supported"));
            }
            let step = c.u32()?;
            Ok(Frame {
                image: raw(width, height, step, &encoding, c.bytes()?)?,
                frame_id,
            })
        }
        "sensor_msgs/msg/CompressedImage" => {
            let mut c = Cdr::new(data)?;
            let frame_id = c.header()?;
            let format = c.string()?;
            Ok(Frame {
                image: compressed(&format, c.bytes()?)?,
                frame_id,
            })
        }
        "foxglove.RawImage" | "foxglove.CompressedImage" => {
            let fail = |reason: String| Error::format("Foxglove image JSON", reason);
            let json: serde_json::Value =
                serde_json::from_slice(data).map_err(|e| fail(format!("not JSON: {e}")))?;
            let text = json["data"]
                .as_str()
                .ok_or_else(|| fail("no base64 `data` field".into()))?;
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(text)
                .map_err(|e| fail(format!("`data` is not base64: {e}")))?;
            let image = if schema == "foxglove.RawImage" {
                let field = |k: &str| {
                    json[k]
                        .as_u64()
                        .and_then(|v| u32::try_from(v).ok())
                        .ok_or_else(|| fail(format!("no `{k}` field (an integer below 2^32)")))
                };
                raw(
                    field("width")?,
                    field("height")?,
                    field("step")?,
                    json["encoding"].as_str().unwrap_or(""),
                    &bytes,
                )?
            } else {
                compressed(json["format"].as_str().unwrap_or(""), &bytes)?
            };
            Ok(Frame {
                image,
                frame_id: json["frame_id"].as_str().unwrap_or("").to_owned(),
            })
        }
        other => Err(Error::invalid(
            format!("schema {other:?}"),
            "not a camera image schema godeform reads",
        )),
    }
}
