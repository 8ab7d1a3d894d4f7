//! `io::mcap` against the `mcap` crate: files the crate writes (random channels,
//! schemas, payloads; unchunked, or chunked with zstd, lz4 or no compression) read back
//! with the same messages as the crate's own reader sees; damaged files keep the
//! messages before the damage and say where it is.

use std::collections::BTreeMap;
use std::io::Cursor;

use godeform_core::io::mcap::{MAGIC, MAX_RECORD_BYTES, Message, read_bytes};
use godeform_core::rng::Rng;

/// Every message of a recording, and where it is damaged.
struct Read {
    messages: Vec<Message>,
    damage: Option<(u64, String)>,
}

fn read_messages(bytes: &[u8], keep: impl Fn(&str) -> bool) -> godeform_core::Result<Read> {
    let mut stream = read_bytes(bytes, keep)?;
    let messages = stream.by_ref().collect();
    Ok(Read {
        messages,
        damage: stream.damage().cloned(),
    })
}

/// A recording of `n` random messages on up to 4 channels, as the `mcap` crate writes it.
fn recording(
    seed: u64,
    n: usize,
    compression: Option<mcap::Compression>,
    chunked: bool,
) -> Vec<u8> {
    let mut rng = Rng::new(seed);
    let mut writer = mcap::WriteOptions::new()
        .compression(compression)
        .use_chunks(chunked)
        .chunk_size(Some(1 + rng.below(4000)))
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let channels: Vec<u16> = (0..1 + rng.below(4))
        .map(|c| {
            let schema = if c % 2 == 0 {
                let data: Vec<u8> = (0..rng.below(40)).map(|_| rng.next_u64() as u8).collect();
                writer
                    .add_schema(&format!("schema/{c}"), "ros2msg", &data)
                    .unwrap()
            } else {
                0
            };
            let metadata: BTreeMap<String, String> = (0..rng.below(3))
                .map(|k| (format!("key{k}"), format!("value {c}")))
                .collect();
            writer
                .add_channel(schema, &format!("/topic/{c}"), "cdr", &metadata)
                .unwrap()
        })
        .collect();
    for i in 0..n {
        let channel_id = channels[rng.below(channels.len() as u64) as usize];
        let data: Vec<u8> = (0..rng.below(300)).map(|_| rng.next_u64() as u8).collect();
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: i as u32,
            log_time: rng.next_u64() >> 4,
            publish_time: rng.next_u64() >> 4,
        };
        writer.write_to_known_channel(&header, &data).unwrap();
    }
    writer.finish().unwrap();
    writer.into_inner().into_inner()
}

#[test]
fn reads_the_messages_the_mcap_crate_reads() {
    let modes = [
        (None, false),
        (None, true),
        (Some(mcap::Compression::Zstd), true),
        (Some(mcap::Compression::Lz4), true),
    ];
    for seed in 0..12u64 {
        let (compression, chunked) = modes[seed as usize % modes.len()];
        let bytes = recording(seed, 1 + seed as usize * 7, compression, chunked);
        let ours = read_messages(&bytes, |_| true).unwrap();
        assert_eq!(ours.damage, None, "seed {seed}");
        let theirs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(Result::unwrap)
            .collect();
        assert_eq!(ours.messages.len(), theirs.len(), "seed {seed}");
        for (a, b) in ours.messages.iter().zip(&theirs) {
            assert_eq!(a.channel.topic, b.channel.topic);
            assert_eq!(a.channel.message_encoding, b.channel.message_encoding);
            assert_eq!(a.channel.metadata, b.channel.metadata);
            assert_eq!(
                a.channel
                    .schema
                    .as_ref()
                    .map(|s| (&s.name, &s.encoding, &s.data[..])),
                b.channel
                    .schema
                    .as_ref()
                    .map(|s| (&s.name, &s.encoding, &s.data[..]))
            );
            assert_eq!(
                (a.sequence, a.log_time, a.publish_time),
                (b.sequence, b.log_time, b.publish_time)
            );
            assert_eq!(a.data[..], b.data[..]);
        }
        // Filtering by topic keeps exactly that topic's messages.
        let only = read_messages(&bytes, |t| t == "/topic/0").unwrap();
        let expected = theirs
            .iter()
            .filter(|m| m.channel.topic == "/topic/0")
            .count();
        assert_eq!(only.messages.len(), expected);
    }
}

#[test]
fn a_truncated_recording_keeps_the_messages_before_the_cut_and_says_where() {
    let bytes = recording(3, 40, None, false);
    let whole = read_messages(&bytes, |_| true).unwrap().messages.len();
    // Missing its last byte (in the summary after the data-end record), the file still
    // gives every message.
    let read = read_messages(&bytes[..bytes.len() - 1], |_| true).unwrap();
    assert_eq!((read.messages.len(), read.damage), (whole, None));
    for cut in [bytes.len() * 2 / 3, bytes.len() / 3, 20] {
        let read = read_messages(&bytes[..cut], |_| true).unwrap();
        let (at, reason) = read.damage.expect("a cut file is damaged");
        assert!(at <= cut as u64, "{at} > {cut}");
        assert!(
            reason.contains("byte") || reason.contains("closing magic"),
            "{reason}"
        );
        assert!(read.messages.len() <= whole);
        // The messages kept are a prefix of the whole file's.
        let all = read_messages(&bytes, |_| true).unwrap().messages;
        for (a, b) in read.messages.iter().zip(&all) {
            assert_eq!(a.data, b.data);
        }
    }
    assert!(read_messages(b"not an mcap file", |_| true).is_err());
}

#[test]
fn hostile_lengths_are_refused_without_allocating_them() {
    // A schema record whose name declares 4 GiB, in a 40-byte file.
    let mut bytes = MAGIC.to_vec();
    bytes.push(0x03);
    bytes.extend_from_slice(&10u64.to_le_bytes());
    bytes.extend_from_slice(&1u16.to_le_bytes());
    bytes.extend_from_slice(&u32::MAX.to_le_bytes());
    bytes.extend_from_slice(b"abcd");
    let read = read_messages(&bytes, |_| true).unwrap();
    let (_, reason) = read.damage.unwrap();
    assert!(
        reason.contains("schema name declares 4294967295 bytes"),
        "{reason}"
    );

    // A chunk declaring more than the chunk limit uncompressed.
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes());
    chunk.extend_from_slice(&0u64.to_le_bytes());
    chunk.extend_from_slice(&(MAX_RECORD_BYTES + 1).to_le_bytes());
    chunk.extend_from_slice(&0u32.to_le_bytes());
    chunk.extend_from_slice(&4u32.to_le_bytes());
    chunk.extend_from_slice(b"zstd");
    chunk.extend_from_slice(&0u64.to_le_bytes());
    let mut bytes = MAGIC.to_vec();
    bytes.push(0x06);
    bytes.extend_from_slice(&(chunk.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&chunk);
    let (_, reason) = read_messages(&bytes, |_| true).unwrap().damage.unwrap();
    assert!(reason.contains("more than the"), "{reason}");

    // A record declaring u64::MAX bytes.
    let mut bytes = MAGIC.to_vec();
    bytes.push(0x05);
    bytes.extend_from_slice(&u64::MAX.to_le_bytes());
    let (_, reason) = read_messages(&bytes, |_| true).unwrap().damage.unwrap();
    assert!(
        reason.contains("declares 18446744073709551615 bytes"),
        "{reason}"
    );
}

/// The resident memory of this process, and its peak, KiB (`VmRSS`, `VmHWM`).
fn memory_kib() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let field = |name: &str| -> u64 {
        let line = status.lines().find(|l| l.starts_with(name)).unwrap();
        line[name.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .unwrap()
    };
    (field("VmRSS:"), field("VmHWM:"))
}

#[test]
fn a_recording_of_hundreds_of_megabytes_is_read_in_the_memory_of_one_chunk() {
    let path = std::env::temp_dir().join(format!("godeform-big-{}.mcap", std::process::id()));
    let frame = vec![7u8; 1 << 20];
    let (messages, topics) = (300usize, ["/camera", "/other"]);
    {
        let file = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(4 << 20))
            .create(file)
            .unwrap();
        let channels: Vec<u16> = topics
            .iter()
            .map(|t| writer.add_channel(0, t, "cdr", &BTreeMap::new()).unwrap())
            .collect();
        for i in 0..messages {
            let header = mcap::records::MessageHeader {
                channel_id: channels[i % 2],
                sequence: i as u32,
                log_time: i as u64,
                publish_time: i as u64,
            };
            writer.write_to_known_channel(&header, &frame).unwrap();
        }
        writer.finish().unwrap();
    }
    assert!(std::fs::metadata(&path).unwrap().len() > 300 << 20);
    // Reset the peak to the current resident size (Linux: 5 > clear_refs), then read.
    std::fs::write("/proc/self/clear_refs", "5").unwrap();
    let (before, _) = memory_kib();
    let mut stream = godeform_core::io::mcap::open(&path, |t| t == "/camera").unwrap();
    let mut count = 0;
    for (i, m) in stream.by_ref().enumerate() {
        assert_eq!((m.log_time, m.data.len()), (2 * i as u64, 1 << 20));
        count += 1;
    }
    let (_, peak) = memory_kib();
    std::fs::remove_file(&path).unwrap();
    assert_eq!((count, stream.damage()), (messages / 2, None));
    // One 4 MiB chunk and its messages at a time, not the 300 MiB file.
    assert!(
        peak - before < 64 << 10,
        "reading took {} MiB more",
        (peak - before) >> 10
    );
}
