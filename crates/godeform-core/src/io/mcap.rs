//! Reading MCAP recordings (feature `mcap`): the messages of a file in file order, with
//! their channels and schemas, chunks decompressed (zstd, lz4 or none).
//!
//! The file is untrusted input. Every length field is checked against the bytes that
//! are really there before anything is allocated, a chunk's declared size against
//! [`MAX_CHUNK_BYTES`], and decompression stops at the declared size; so a damaged or
//! hostile file costs at most its own size plus one chunk. (The `mcap` crate, which
//! godeform uses to write recordings, reserves whatever a length field says and panics
//! on some damaged files: fuzzing found both, so reading does not go through it.)
//!
//! A damaged record ends the read: the messages before it are kept, and
//! [`Messages::damage`] says where and what, so a caller can use the complete frames
//! and report the rest as lost.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::sync::Arc;

use crate::error::{Error, Result};

/// The 8 bytes an MCAP file starts (and ends) with.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// The largest decompressed chunk read (256 MiB; writers use chunks of a few MiB).
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

const SCHEMA: u8 = 0x03;
const CHANNEL: u8 = 0x04;
const MESSAGE: u8 = 0x05;
const CHUNK: u8 = 0x06;
const DATA_END: u8 = 0x0F;

/// A schema record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Schema {
    /// Its name, e.g. `sensor_msgs/msg/Image`.
    pub name: String,
    /// Its encoding, e.g. `ros2msg` or `jsonschema`.
    pub encoding: String,
    /// The schema text or bytes.
    pub data: Vec<u8>,
}

/// A channel record with its schema (none for schema id 0).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Channel {
    /// The channel id in its file.
    pub id: u16,
    /// The topic, e.g. `/camera/image_raw`.
    pub topic: String,
    /// How its messages are encoded, e.g. `cdr` or `json`.
    pub message_encoding: String,
    /// Its metadata.
    pub metadata: BTreeMap<String, String>,
    /// Its schema.
    pub schema: Option<Arc<Schema>>,
}

/// One message.
#[derive(Clone, Debug)]
pub struct Message {
    /// The channel it was logged on.
    pub channel: Arc<Channel>,
    /// Its sequence number on the channel.
    pub sequence: u32,
    /// When it was logged, ns.
    pub log_time: u64,
    /// When it was published, ns.
    pub publish_time: u64,
    /// Its encoded payload.
    pub data: Vec<u8>,
}

/// The messages of a recording, and where reading stopped if it was damaged.
#[derive(Debug, Default)]
pub struct Messages {
    /// Every message read, in file order.
    pub messages: Vec<Message>,
    /// `None` when the file was read to its end (its data-end record or its closing
    /// magic); otherwise the byte offset of the damaged record and what was wrong.
    pub damage: Option<(u64, String)>,
}

/// Reads the messages of the MCAP file `bytes` whose topic passes `keep` (the others
/// are skipped without being copied). Bytes that are no MCAP file at all (no magic)
/// are an error; damage further on ends the read as [`Messages::damage`] says.
pub fn read_messages(bytes: &[u8], keep: impl Fn(&str) -> bool) -> Result<Messages> {
    if !bytes.starts_with(MAGIC) {
        return Err(Error::format(
            "MCAP",
            "no MCAP magic at the start: not an MCAP file",
        ));
    }
    let mut reader = Reader {
        schemas: HashMap::new(),
        channels: HashMap::new(),
        out: Messages::default(),
        keep: &keep,
    };
    let damage = reader.records(&bytes[MAGIC.len()..], MAGIC.len() as u64, true);
    let mut out = reader.out;
    out.damage = damage.err().map(|(at, e)| (at, e.to_string()));
    Ok(out)
}

struct Reader<'k> {
    schemas: HashMap<u16, Arc<Schema>>,
    channels: HashMap<u16, Arc<Channel>>,
    out: Messages,
    keep: &'k dyn Fn(&str) -> bool,
}

/// A record body being read field by field; every read is checked against its end.
struct Fields<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    fn take(&mut self, n: u64, what: &str) -> Result<&'a [u8]> {
        let left = (self.data.len() - self.pos) as u64;
        if n > left {
            return Err(Error::format(
                "MCAP",
                format!("{what} declares {n} bytes, but its record has {left} left"),
            ));
        }
        let out = &self.data[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(out)
    }

    fn u16(&mut self, what: &str) -> Result<u16> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self, what: &str) -> Result<u32> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self, what: &str) -> Result<u64> {
        let b = self.take(8, what)?;
        let mut a = [0; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn bytes(&mut self, what: &str) -> Result<&'a [u8]> {
        let n = self.u32(what)?;
        self.take(u64::from(n), what)
    }

    fn string(&mut self, what: &str) -> Result<String> {
        let b = self.bytes(what)?;
        String::from_utf8(b.to_vec())
            .map_err(|_| Error::format("MCAP", format!("{what} is not UTF-8")))
    }

    fn rest(&mut self) -> &'a [u8] {
        let out = &self.data[self.pos..];
        self.pos = self.data.len();
        out
    }
}

impl Reader<'_> {
    /// Reads the records in `data` (which starts at file offset `offset`); the top level
    /// ends at its data-end record or its closing magic, a chunk's records at its end.
    /// On damage: the offset of the record and the error.
    fn records(&mut self, data: &[u8], offset: u64, top: bool) -> Result<(), (u64, Error)> {
        let mut pos = 0usize;
        while pos < data.len() {
            let at = offset + pos as u64;
            if top && data[pos..].starts_with(MAGIC) {
                return Ok(());
            }
            let fail = |reason: String| {
                (
                    at,
                    Error::format("MCAP", format!("record at byte {at}: {reason}")),
                )
            };
            let Some(head) = data.get(pos..pos + 9) else {
                return Err(fail("the file ends inside a record header".into()));
            };
            let op = head[0];
            let mut len = [0; 8];
            len.copy_from_slice(&head[1..9]);
            let len = u64::from_le_bytes(len);
            let left = (data.len() - pos - 9) as u64;
            if len > left {
                return Err(fail(format!("declares {len} bytes, but {left} follow")));
            }
            let body = &data[pos + 9..pos + 9 + len as usize];
            pos += 9 + len as usize;
            let mut f = Fields { data: body, pos: 0 };
            match op {
                SCHEMA => self.schema(&mut f),
                CHANNEL => self.channel(&mut f),
                MESSAGE => self.message(&mut f),
                CHUNK if top => self.chunk(&mut f, at),
                DATA_END if top => return Ok(()),
                // Headers, footers, indexes, statistics, attachments and metadata
                // carry nothing a reader of messages needs.
                _ => Ok(()),
            }
            .map_err(|e| {
                let reason = match &e {
                    Error::Format { reason, .. } => reason.clone(),
                    other => other.to_string(),
                };
                fail(reason)
            })?;
        }
        if top {
            Err((
                offset + data.len() as u64,
                Error::format(
                    "MCAP",
                    "the file ends without its closing magic (truncated?)",
                ),
            ))
        } else {
            Ok(())
        }
    }

    fn schema(&mut self, f: &mut Fields<'_>) -> Result<()> {
        let id = f.u16("schema id")?;
        let name = f.string("schema name")?;
        let encoding = f.string("schema encoding")?;
        let data = f.bytes("schema data")?.to_vec();
        if id == 0 {
            return Err(Error::format("MCAP", "schema id 0 is reserved"));
        }
        self.schemas.insert(
            id,
            Arc::new(Schema {
                name,
                encoding,
                data,
            }),
        );
        Ok(())
    }

    fn channel(&mut self, f: &mut Fields<'_>) -> Result<()> {
        let id = f.u16("channel id")?;
        let schema_id = f.u16("channel schema id")?;
        let topic = f.string("channel topic")?;
        let message_encoding = f.string("channel message encoding")?;
        let map = f.bytes("channel metadata")?;
        let mut m = Fields { data: map, pos: 0 };
        let mut metadata = BTreeMap::new();
        while m.pos < map.len() {
            let key = m.string("metadata key")?;
            metadata.insert(key, m.string("metadata value")?);
        }
        let schema = match schema_id {
            0 => None,
            s => Some(self.schemas.get(&s).cloned().ok_or_else(|| {
                Error::format(
                    "MCAP",
                    format!("channel {id} ({topic}) names schema {s}, which no record defines"),
                )
            })?),
        };
        self.channels.insert(
            id,
            Arc::new(Channel {
                id,
                topic,
                message_encoding,
                metadata,
                schema,
            }),
        );
        Ok(())
    }

    fn message(&mut self, f: &mut Fields<'_>) -> Result<()> {
        let channel_id = f.u16("message channel id")?;
        let sequence = f.u32("message sequence")?;
        let log_time = f.u64("message log time")?;
        let publish_time = f.u64("message publish time")?;
        let channel = self.channels.get(&channel_id).ok_or_else(|| {
            Error::format(
                "MCAP",
                format!("a message on channel {channel_id}, which no record defines"),
            )
        })?;
        if (self.keep)(&channel.topic) {
            self.out.messages.push(Message {
                channel: Arc::clone(channel),
                sequence,
                log_time,
                publish_time,
                data: f.rest().to_vec(),
            });
        }
        Ok(())
    }

    fn chunk(&mut self, f: &mut Fields<'_>, at: u64) -> Result<()> {
        f.u64("chunk start time")?;
        f.u64("chunk end time")?;
        let size = f.u64("chunk uncompressed size")?;
        f.u32("chunk CRC")?;
        let compression = f.string("chunk compression")?;
        let records_len = f.u64("chunk records length")?;
        let compressed = f.take(records_len, "chunk records")?;
        if size > MAX_CHUNK_BYTES {
            return Err(Error::format(
                "MCAP",
                format!(
                    "a chunk declares {size} bytes uncompressed, more than the {MAX_CHUNK_BYTES} godeform reads"
                ),
            ));
        }
        let records = match compression.as_str() {
            "" => compressed.to_vec(),
            "zstd" => inflate(zstd::stream::read::Decoder::new(compressed), size, "zstd")?,
            "lz4" => inflate(lz4::Decoder::new(compressed), size, "lz4")?,
            other => {
                return Err(Error::format(
                    "MCAP",
                    format!("chunk compression {other:?} is not supported (zstd, lz4)"),
                ));
            }
        };
        if records.len() as u64 != size {
            return Err(Error::format(
                "MCAP",
                format!(
                    "a chunk declares {size} bytes uncompressed but holds {}",
                    records.len()
                ),
            ));
        }
        // Records inside a chunk are reported at the chunk's offset.
        self.records(&records, at, false).map_err(|(_, e)| e)
    }
}

/// Reads at most `size + 1` bytes from a decompressor (one more than declared, so an
/// overlong chunk is seen), growing the buffer only as bytes arrive.
fn inflate(decoder: std::io::Result<impl Read>, size: u64, what: &str) -> Result<Vec<u8>> {
    let fail = |e: std::io::Error| {
        Error::format("MCAP", format!("a {what} chunk does not decompress: {e}"))
    };
    let mut out = Vec::new();
    decoder
        .map_err(fail)?
        .take(size + 1)
        .read_to_end(&mut out)
        .map_err(fail)?;
    Ok(out)
}
