//! Reading MCAP recordings (feature `mcap`): the messages of a file in file order, with
//! their channels and schemas, chunks decompressed (zstd, lz4 or none), streamed: a
//! recording of any size is read in memory of one record (or one chunk) at a time.
//!
//! The file is untrusted input. Every length field is checked against the bytes that
//! are really there before anything is allocated, a record's or chunk's size against
//! [`MAX_RECORD_BYTES`], and decompression stops at the declared size; so a damaged or
//! hostile file costs at most one record. (The `mcap` crate, which godeform uses to
//! write recordings, reserves whatever a length field says and panics on some damaged
//! files: fuzzing found both, so reading does not go through it.)
//!
//! A damaged record ends the read: the messages before it have been given, and
//! [`Messages::damage`] says where and what, so a caller can use the complete frames
//! and report the rest as lost.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::io::Read;
use std::path::Path;
use std::sync::Arc;

use crate::error::{Error, Result};

/// The 8 bytes an MCAP file starts (and ends) with.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// The largest record read into memory, and the largest decompressed chunk (256 MiB;
/// writers use chunks of a few MiB, and a camera frame is well below it). Larger
/// records of kinds a reader of messages does not need (attachments) are skipped
/// without being held.
pub const MAX_RECORD_BYTES: u64 = 256 << 20;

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

/// The messages of a recording, one at a time, in file order: an iterator that ends at
/// the end of the data or at the first damaged record ([`Messages::damage`]).
pub struct Messages<'k, R> {
    input: R,
    /// The file offset of the next byte of `input`.
    offset: u64,
    /// The bytes left in the file (its size less `offset`); `u64::MAX` when unknown.
    left: u64,
    keep: Box<dyn Fn(&str) -> bool + 'k>,
    schemas: HashMap<u16, Arc<Schema>>,
    channels: HashMap<u16, Arc<Channel>>,
    /// Messages of the last chunk not yet given.
    pending: VecDeque<Message>,
    finished: bool,
    damage: Option<(u64, String)>,
}

/// Opens the MCAP file `path` to read the messages whose topic passes `keep` (the
/// others are skipped). A file that cannot be read, or holds no MCAP magic, is an error
/// naming it.
pub fn open<'k>(
    path: &Path,
    keep: impl Fn(&str) -> bool + 'k,
) -> Result<Messages<'k, std::io::BufReader<std::fs::File>>> {
    let fail = |e: Error| e.in_file(path);
    let file = std::fs::File::open(path).map_err(|e| fail(e.into()))?;
    let size = file.metadata().map_err(|e| fail(e.into()))?.len();
    Messages::new(std::io::BufReader::new(file), size, keep).map_err(fail)
}

/// The messages of the MCAP bytes `bytes` whose topic passes `keep`.
pub fn read_bytes<'a, 'k>(
    bytes: &'a [u8],
    keep: impl Fn(&str) -> bool + 'k,
) -> Result<Messages<'k, &'a [u8]>> {
    Messages::new(bytes, bytes.len() as u64, keep)
}

impl<'k, R: Read> Messages<'k, R> {
    /// Reads the magic of `input`, a file of `size` bytes.
    pub fn new(
        mut input: R,
        size: u64,
        keep: impl Fn(&str) -> bool + 'k,
    ) -> Result<Messages<'k, R>> {
        let mut magic = [0; 8];
        if input.read_exact(&mut magic).is_err() || &magic != MAGIC {
            return Err(Error::format(
                "MCAP",
                "no MCAP magic at the start: not an MCAP file",
            ));
        }
        Ok(Messages {
            input,
            offset: 8,
            left: size.saturating_sub(8),
            keep: Box::new(keep),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            pending: VecDeque::new(),
            finished: false,
            damage: None,
        })
    }

    /// Where reading stopped early, if it did: the byte offset of the damaged record and
    /// what was wrong. `None` while reading, and after a file read to its end.
    pub fn damage(&self) -> Option<&(u64, String)> {
        self.damage.as_ref()
    }

    /// Reads `n` bytes (known to be at most `left`).
    fn bytes(&mut self, n: u64) -> std::io::Result<Vec<u8>> {
        let mut out = Vec::new();
        (&mut self.input).take(n).read_to_end(&mut out)?;
        if (out.len() as u64) < n {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        self.offset += n;
        self.left = self.left.saturating_sub(n);
        Ok(out)
    }

    /// The next top-level record, handled; `Ok(false)` at the end of the data. On damage:
    /// the record's offset and what is wrong.
    fn record(&mut self) -> Result<bool, (u64, String)> {
        let at = self.offset;
        let fail = |reason: String| (at, format!("record at byte {at}: {reason}"));
        let mut head = Vec::with_capacity(9);
        (&mut self.input)
            .take(9)
            .read_to_end(&mut head)
            .map_err(|e| fail(e.to_string()))?;
        if head.len() == 8 && head[..] == MAGIC[..] {
            return Ok(false);
        }
        if head.len() < 9 {
            let reason = if head.is_empty() {
                "the file ends without its closing magic (truncated?)"
            } else {
                "the file ends inside a record header (truncated?)"
            };
            return Err(fail(reason.into()));
        }
        self.offset += 9;
        self.left = self.left.saturating_sub(9);
        let op = head[0];
        let len = u64::from_le_bytes([
            head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
        ]);
        if len > self.left {
            return Err(fail(format!(
                "declares {len} bytes, but {} follow",
                self.left
            )));
        }
        if !matches!(op, SCHEMA | CHANNEL | MESSAGE | CHUNK | DATA_END) {
            // Headers, footers, indexes, statistics, attachments and metadata carry
            // nothing a reader of messages needs: skipped, not held.
            let skipped = std::io::copy(&mut (&mut self.input).take(len), &mut std::io::sink())
                .map_err(|e| fail(e.to_string()))?;
            if skipped < len {
                return Err(fail("the file ends inside the record (truncated?)".into()));
            }
            self.offset += len;
            self.left = self.left.saturating_sub(len);
            return Ok(true);
        }
        if len > MAX_RECORD_BYTES {
            return Err(fail(format!(
                "{len} bytes, more than the {MAX_RECORD_BYTES} godeform reads in one record"
            )));
        }
        let body = self
            .bytes(len)
            .map_err(|_| fail("the file ends inside the record (truncated?)".into()))?;
        let mut f = Fields {
            data: &body,
            pos: 0,
        };
        let handled = match op {
            CHUNK => self.chunk(&mut f),
            DATA_END => return Ok(false),
            _ => self.inner(op, &mut f),
        };
        handled.map_err(|e| fail(reason(e)))?;
        Ok(true)
    }

    /// A schema, channel or message record (at the top level or in a chunk).
    fn inner(&mut self, op: u8, f: &mut Fields<'_>) -> Result<()> {
        match op {
            SCHEMA => self.schema(f),
            CHANNEL => self.channel(f),
            MESSAGE => self.message(f),
            _ => Ok(()),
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
        let channel = Channel {
            id,
            topic,
            message_encoding,
            metadata,
            schema,
        };
        self.channels.insert(id, Arc::new(channel));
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
            self.pending.push_back(Message {
                channel: Arc::clone(channel),
                sequence,
                log_time,
                publish_time,
                data: f.rest().to_vec(),
            });
        }
        Ok(())
    }

    /// A chunk: decompressed within [`MAX_RECORD_BYTES`], its records read in order.
    fn chunk(&mut self, f: &mut Fields<'_>) -> Result<()> {
        f.u64("chunk start time")?;
        f.u64("chunk end time")?;
        let size = f.u64("chunk uncompressed size")?;
        f.u32("chunk CRC")?;
        let compression = f.string("chunk compression")?;
        let records_len = f.u64("chunk records length")?;
        let compressed = f.take(records_len, "chunk records")?;
        if size > MAX_RECORD_BYTES {
            return Err(Error::format(
                "MCAP",
                format!(
                    "a chunk declares {size} bytes uncompressed, more than the {MAX_RECORD_BYTES} godeform reads"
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
        let mut r = Fields {
            data: &records,
            pos: 0,
        };
        while r.pos < records.len() {
            let op = r.take(1, "a record's opcode in a chunk")?[0];
            let len = r.u64("a record's length in a chunk")?;
            let body = r.take(len, "a record in a chunk")?;
            self.inner(op, &mut Fields { data: body, pos: 0 })?;
        }
        Ok(())
    }
}

impl<R: Read> Iterator for Messages<'_, R> {
    type Item = Message;

    fn next(&mut self) -> Option<Message> {
        loop {
            if let Some(m) = self.pending.pop_front() {
                return Some(m);
            }
            if self.finished {
                return None;
            }
            match self.record() {
                Ok(true) => {}
                Ok(false) => self.finished = true,
                Err(damage) => {
                    self.finished = true;
                    self.damage = Some(damage);
                }
            }
        }
    }
}

/// The reason of a format error, without its format name.
fn reason(e: Error) -> String {
    match e {
        Error::Format { reason, .. } => reason,
        other => other.to_string(),
    }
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
        Ok(u64::from_le_bytes([
            b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
        ]))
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
