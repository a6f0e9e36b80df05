//! Walking an MCAP file record by record, and fetching one message again later.
//!
//! The walk reads the top-level records itself so that it knows each record's file offset (the
//! `mcap` crate's readers do not report offsets): a message is remembered as "record at byte N"
//! or "message k of the chunk at byte N" ([`MessageLocation`]) and decoded only when asked for.
//! Chunks are decompressed and CRC-checked by the `mcap` crate's sans-IO reader, fed exactly one
//! chunk record at a time with a record length limit.
//!
//! Every length read from the file is checked against the bytes that remain and against
//! [`ReadLimits`] before anything is allocated, so a truncated or corrupt file ends in a
//! [`ReadError`], never in a panic or a huge allocation.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::error::{MessageLocation, ReadError};

/// Size limits for reading untrusted files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadLimits {
    /// Largest top-level record (a chunk, or an unchunked message), bytes.
    pub max_record_bytes: u64,
    /// Largest decompressed chunk, bytes.
    pub max_chunk_bytes: u64,
}

impl Default for ReadLimits {
    /// 256 MiB for both: far above rosbag2's chunks (a few MiB) and a 4K raw image (25 MiB).
    fn default() -> Self {
        Self {
            max_record_bytes: 256 << 20,
            max_chunk_bytes: 256 << 20,
        }
    }
}

/// Where a bag's bytes come from.
#[derive(Debug, Clone)]
pub(crate) enum Source {
    /// A file, opened anew for each read.
    File(PathBuf),
    /// Bytes in memory, with a name for messages.
    Memory { name: PathBuf, bytes: Arc<[u8]> },
}

enum Reader {
    File(BufReader<File>),
    Memory(Cursor<Arc<[u8]>>),
}

impl Read for Reader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Self::File(r) => r.read(buf),
            Self::Memory(r) => r.read(buf),
        }
    }
}

impl Reader {
    fn skip(&mut self, n: u64) -> std::io::Result<()> {
        let n = i64::try_from(n).map_err(std::io::Error::other)?;
        match self {
            Self::File(r) => r.seek_relative(n),
            Self::Memory(r) => r.seek(SeekFrom::Current(n)).map(|_| ()),
        }
    }

    fn seek_to(&mut self, pos: u64) -> std::io::Result<()> {
        match self {
            Self::File(r) => r.seek(SeekFrom::Start(pos)).map(|_| ()),
            Self::Memory(r) => r.seek(SeekFrom::Start(pos)).map(|_| ()),
        }
    }
}

impl Source {
    pub(crate) fn path(&self) -> &Path {
        match self {
            Self::File(p) => p,
            Self::Memory { name, .. } => name,
        }
    }

    fn io(&self, source: std::io::Error) -> ReadError {
        ReadError::Io {
            path: self.path().to_owned(),
            source,
        }
    }

    /// A reader and the total length.
    fn open(&self) -> Result<(Reader, u64), ReadError> {
        match self {
            Self::File(p) => {
                let f = File::open(p).map_err(|e| self.io(e))?;
                let len = f.metadata().map_err(|e| self.io(e))?.len();
                Ok((Reader::File(BufReader::with_capacity(1 << 16, f)), len))
            }
            Self::Memory { bytes, .. } => {
                Ok((Reader::Memory(Cursor::new(bytes.clone())), bytes.len() as u64))
            }
        }
    }
}

/// A channel as the walk saw it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ChannelInfo {
    pub(crate) topic: String,
    /// Empty when the channel has no schema.
    pub(crate) schema_name: String,
    pub(crate) message_encoding: String,
}

/// One message met by the walk. `data` is the serialized payload.
pub(crate) struct RawMessage<'a> {
    pub(crate) channel_id: u16,
    /// `None` for a message whose channel no Channel record defines (the spec forbids it, but
    /// such files exist: the walk reports them rather than failing).
    pub(crate) channel: Option<&'a ChannelInfo>,
    pub(crate) log_time: u64,
    pub(crate) data: &'a [u8],
    pub(crate) location: MessageLocation,
}

/// What the walk learnt besides the messages.
#[derive(Debug, Clone, Default)]
pub(crate) struct Walk {
    pub(crate) profile: String,
    pub(crate) channels: BTreeMap<u16, ChannelInfo>,
    pub(crate) chunks: u64,
}

fn record_name(opcode: u8) -> &'static str {
    match opcode {
        op::HEADER => "header record",
        op::FOOTER => "footer record",
        op::SCHEMA => "schema record",
        op::CHANNEL => "channel record",
        op::MESSAGE => "message record",
        op::CHUNK => "chunk record",
        op::MESSAGE_INDEX => "message index record",
        op::CHUNK_INDEX => "chunk index record",
        op::ATTACHMENT => "attachment record",
        op::ATTACHMENT_INDEX => "attachment index record",
        op::STATISTICS => "statistics record",
        op::METADATA => "metadata record",
        op::METADATA_INDEX => "metadata index record",
        op::SUMMARY_OFFSET => "summary offset record",
        op::DATA_END => "data end record",
        _ => "record",
    }
}

/// A parsed message record: channel id, log time, payload.
type ParsedMessage<'d> = (u16, u64, &'d [u8]);

/// Shared state of one walk: the schemas and channels defined so far.
struct Defs<'s> {
    source: &'s Source,
    schemas: BTreeMap<u16, String>,
    walk: Walk,
}

impl Defs<'_> {
    fn corrupt(&self, offset: u64, what: &'static str, reason: impl ToString) -> ReadError {
        ReadError::Corrupt {
            path: self.source.path().to_owned(),
            offset,
            what,
            reason: reason.to_string(),
        }
    }

    /// Registers a schema or channel record; returns `Ok(None)` for those, and the parsed message
    /// (channel id, log time, payload) for a message record.
    fn handle<'d>(
        &mut self,
        opcode: u8,
        body: &'d [u8],
        offset: u64,
    ) -> Result<Option<ParsedMessage<'d>>, ReadError> {
        if !matches!(opcode, op::SCHEMA | op::CHANNEL | op::MESSAGE | op::HEADER) {
            return Ok(None);
        }
        let what = record_name(opcode);
        check_string_lengths(opcode, body).map_err(|e| self.corrupt(offset, what, e))?;
        let record = mcap::parse_record(opcode, body).map_err(|e| self.corrupt(offset, what, e))?;
        match record {
            Record::Header(h) => self.walk.profile = h.profile,
            Record::Schema { header, .. } => {
                if header.id == 0 {
                    return Err(self.corrupt(offset, what, "schema id 0 is reserved"));
                }
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema_name = if c.schema_id == 0 {
                    String::new()
                } else {
                    match self.schemas.get(&c.schema_id) {
                        Some(name) => name.clone(),
                        None => {
                            return Err(self.corrupt(
                                offset,
                                what,
                                format!(
                                    "channel {} ({}) refers to undefined schema {}",
                                    c.id, c.topic, c.schema_id
                                ),
                            ));
                        }
                    }
                };
                self.walk.channels.insert(
                    c.id,
                    ChannelInfo {
                        topic: c.topic,
                        schema_name,
                        message_encoding: c.message_encoding,
                    },
                );
            }
            Record::Message { header, .. } => {
                // parse_record checked the 22-byte message header; the payload follows it.
                let data = body.get(22..).unwrap_or_default();
                return Ok(Some((header.channel_id, header.log_time, data)));
            }
            _ => {}
        }
        Ok(None)
    }

    fn message<F>(
        &self,
        (channel_id, log_time, data): ParsedMessage<'_>,
        location: MessageLocation,
        on_message: &mut F,
    ) -> Result<(), ReadError>
    where
        F: FnMut(&RawMessage<'_>) -> Result<(), ReadError>,
    {
        let channel = self.walk.channels.get(&channel_id);
        on_message(&RawMessage {
            channel_id,
            channel,
            log_time,
            data,
            location,
        })
    }
}

/// A length-prefixed field of a header, schema or channel record that runs past the record.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{field} needs {needed} bytes at byte {offset} of a {len}-byte record")]
struct FieldOverrun {
    /// The field (`topic`, `schema data`, `metadata key`).
    field: &'static str,
    /// Bytes it needs (its length prefix, or the length it declares).
    needed: usize,
    /// Where it starts in the record body.
    offset: usize,
    /// Length of the record body.
    len: usize,
}

/// Checks that every length-prefixed string (and the schema data) of a header, schema or channel
/// record fits in the record. The `mcap` crate's parser reserves a string's declared length
/// before reading it, so a corrupt length must not reach it.
fn check_string_lengths(opcode: u8, body: &[u8]) -> Result<(), FieldOverrun> {
    let mut pos = 0usize;
    let skip = |pos: &mut usize, n: usize, field: &'static str| {
        if body.len() - *pos < n {
            Err(FieldOverrun {
                field,
                needed: n,
                offset: *pos,
                len: body.len(),
            })
        } else {
            *pos += n;
            Ok(())
        }
    };
    let prefixed = |pos: &mut usize, field: &'static str| -> Result<usize, FieldOverrun> {
        skip(pos, 4, field)?;
        let mut b = [0u8; 4];
        b.copy_from_slice(&body[*pos - 4..*pos]);
        let n = u32::from_le_bytes(b) as usize;
        skip(pos, n, field)?;
        Ok(n)
    };
    match opcode {
        op::HEADER => {
            prefixed(&mut pos, "profile")?;
            prefixed(&mut pos, "library")?;
        }
        op::SCHEMA => {
            skip(&mut pos, 2, "schema id")?;
            prefixed(&mut pos, "schema name")?;
            prefixed(&mut pos, "schema encoding")?;
            prefixed(&mut pos, "schema data")?;
        }
        op::CHANNEL => {
            skip(&mut pos, 4, "channel and schema ids")?;
            prefixed(&mut pos, "topic")?;
            prefixed(&mut pos, "message encoding")?;
            let map_start = pos + 4;
            let map_len = prefixed(&mut pos, "metadata")?;
            let mut at = map_start;
            while at < map_start + map_len {
                prefixed(&mut at, "metadata key")?;
                prefixed(&mut at, "metadata value")?;
            }
        }
        _ => {}
    }
    Ok(())
}

fn read_exact(source: &Source, r: &mut Reader, buf: &mut [u8]) -> Result<(), ReadError> {
    r.read_exact(buf).map_err(|e| source.io(e))
}

/// Walks every record of the data section, calling `on_message` for each message in file
/// order, and checks that the file ends with a footer and the closing magic.
pub(crate) fn walk<F>(source: &Source, limits: &ReadLimits, mut on_message: F) -> Result<Walk, ReadError>
where
    F: FnMut(&RawMessage<'_>) -> Result<(), ReadError>,
{
    let path = || source.path().to_owned();
    let (mut r, file_len) = source.open()?;
    let magic_len = mcap::MAGIC.len() as u64;
    if file_len < magic_len {
        return Err(ReadError::Truncated {
            path: path(),
            offset: 0,
            what: format!("{file_len} bytes, shorter than the MCAP magic"),
        });
    }
    let mut magic = [0u8; 8];
    read_exact(source, &mut r, &mut magic)?;
    if magic != mcap::MAGIC {
        return Err(ReadError::BadMagic {
            path: path(),
            offset: 0,
        });
    }
    let mut defs = Defs {
        source,
        schemas: BTreeMap::new(),
        walk: Walk::default(),
    };
    let mut pos = magic_len;
    let mut in_data_section = true;
    let mut body = Vec::new();
    loop {
        let left = file_len - pos;
        if left < 9 {
            return Err(ReadError::Truncated {
                path: path(),
                offset: pos,
                what: if left == 0 {
                    "the file ends without a footer (a recording that was not closed?)".into()
                } else {
                    format!("{left} bytes left, less than a record header")
                },
            });
        }
        let mut head = [0u8; 9];
        read_exact(source, &mut r, &mut head)?;
        let opcode = head[0];
        let mut len_bytes = [0u8; 8];
        len_bytes.copy_from_slice(&head[1..]);
        let len = u64::from_le_bytes(len_bytes);
        let what = record_name(opcode);
        let available = left - 9;
        if len > available {
            return Err(ReadError::Truncated {
                path: path(),
                offset: pos,
                what: format!("{what} (opcode 0x{opcode:02x}) declares {len} bytes, {available} remain"),
            });
        }
        let wanted = opcode == op::FOOTER
            || (in_data_section
                && matches!(
                    opcode,
                    op::HEADER | op::SCHEMA | op::CHANNEL | op::MESSAGE | op::CHUNK
                ));
        if !wanted {
            r.skip(len).map_err(|e| source.io(e))?;
            if opcode == op::DATA_END {
                in_data_section = false;
            }
            pos += 9 + len;
            continue;
        }
        if len > limits.max_record_bytes {
            return Err(ReadError::TooLarge {
                path: path(),
                offset: pos,
                what,
                size: len,
                limit: limits.max_record_bytes,
            });
        }
        // Bounded by the bytes that remain in the file and by the limit.
        #[expect(
            clippy::cast_possible_truncation,
            reason = "at most limits.max_record_bytes and the bytes left in the file (checked above)"
        )]
        body.resize(len as usize, 0);
        read_exact(source, &mut r, &mut body)?;
        match opcode {
            op::FOOTER => {
                let end = pos + 9 + len;
                if file_len - end < magic_len {
                    return Err(ReadError::Truncated {
                        path: path(),
                        offset: end,
                        what: "the closing magic is missing after the footer".into(),
                    });
                }
                read_exact(source, &mut r, &mut magic)?;
                if magic != mcap::MAGIC {
                    return Err(ReadError::BadMagic {
                        path: path(),
                        offset: end,
                    });
                }
                return Ok(defs.walk);
            }
            op::CHUNK => {
                let chunk_offset = pos;
                let mut ordinal = 0u32;
                let mut inner = |opcode: u8, data: &[u8], defs: &mut Defs<'_>| {
                    if let Some(msg) = defs.handle(opcode, data, chunk_offset)? {
                        let location = MessageLocation::Chunk {
                            chunk_offset,
                            ordinal,
                        };
                        ordinal += 1;
                        defs.message(msg, location, &mut on_message)?;
                    }
                    Ok(())
                };
                for_each_chunk_record(source, limits, &body, chunk_offset, |opcode, data| {
                    inner(opcode, data, &mut defs)
                })?;
                defs.walk.chunks += 1;
            }
            _ => {
                if let Some(msg) = defs.handle(opcode, &body, pos)? {
                    defs.message(msg, MessageLocation::Record { offset: pos }, &mut on_message)?;
                }
            }
        }
        pos += 9 + len;
    }
}

fn le_u64(b: &[u8], at: usize) -> u64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(a)
}

/// Decompresses one chunk record's body (CRC-checked) and calls `f` with each inner record.
fn for_each_chunk_record(
    source: &Source,
    limits: &ReadLimits,
    body: &[u8],
    chunk_offset: u64,
    mut f: impl FnMut(u8, &[u8]) -> Result<(), ReadError>,
) -> Result<(), ReadError> {
    let corrupt = |reason: String| ReadError::Corrupt {
        path: source.path().to_owned(),
        offset: chunk_offset,
        what: "chunk record",
        reason,
    };
    // start, end, uncompressed size, crc, compression string length, ..., compressed size.
    const MIN_HEADER: usize = 8 + 8 + 8 + 4 + 4 + 8;
    if body.len() < MIN_HEADER {
        return Err(corrupt(format!(
            "{} bytes, shorter than a chunk header",
            body.len()
        )));
    }
    let uncompressed_size = le_u64(body, 16);
    let mut len4 = [0u8; 4];
    len4.copy_from_slice(&body[28..32]);
    let header_len = MIN_HEADER as u64 + u64::from(u32::from_le_bytes(len4));
    if header_len > body.len() as u64 {
        return Err(corrupt(format!(
            "the compression name runs past the record ({} bytes)",
            body.len()
        )));
    }
    #[expect(
        clippy::cast_possible_truncation,
        reason = "at most body.len() (checked just above)"
    )]
    let header_len = header_len as usize;
    let compressed_size = le_u64(body, header_len - 8);
    let room = (body.len() - header_len) as u64;
    if compressed_size > room {
        return Err(corrupt(format!(
            "declares {compressed_size} compressed bytes, the record holds {room}"
        )));
    }
    if uncompressed_size > limits.max_chunk_bytes {
        return Err(ReadError::TooLarge {
            path: source.path().to_owned(),
            offset: chunk_offset,
            what: "chunk (decompressed)",
            size: uncompressed_size,
            limit: limits.max_chunk_bytes,
        });
    }
    // Feed the reader one chunk record without any padding after the compressed data.
    #[expect(
        clippy::cast_possible_truncation,
        reason = "compressed_size is at most the record's remaining bytes, a usize (checked above)"
    )]
    let used = header_len + compressed_size as usize;
    let mut input = Vec::with_capacity(9);
    input.push(op::CHUNK);
    input.extend_from_slice(&(used as u64).to_le_bytes());
    let pieces: [&[u8]; 2] = [&input, &body[..used]];
    let (mut piece, mut at) = (0usize, 0usize);
    let limit = usize::try_from(limits.max_chunk_bytes.max(1)).unwrap_or(usize::MAX);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(n)) => {
                while piece < pieces.len() && at == pieces[piece].len() {
                    piece += 1;
                    at = 0;
                }
                let Some(src) = pieces.get(piece) else {
                    reader.notify_read(0);
                    continue;
                };
                let k = n.max(1).min(src.len() - at);
                reader.insert(k).copy_from_slice(&src[at..at + k]);
                reader.notify_read(k);
                at += k;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => f(opcode, data)?,
            Err(e) => return Err(corrupt(e.to_string())),
        }
    }
    Ok(())
}

/// Reads the payload of every message of the chunk record at `chunk_offset`, in order.
pub(crate) fn read_chunk_messages(
    source: &Source,
    limits: &ReadLimits,
    chunk_offset: u64,
) -> Result<Vec<Vec<u8>>, ReadError> {
    let body = read_record(source, limits, chunk_offset, op::CHUNK)?;
    let mut out = Vec::new();
    for_each_chunk_record(source, limits, &body, chunk_offset, |opcode, data| {
        if opcode == op::MESSAGE {
            // Message header: channel u16, sequence u32, log and publish time u64.
            match data.get(22..) {
                Some(payload) => out.push(payload.to_vec()),
                None => {
                    return Err(ReadError::Corrupt {
                        path: source.path().to_owned(),
                        offset: chunk_offset,
                        what: "message record",
                        reason: format!("{} bytes, shorter than a message header", data.len()),
                    });
                }
            }
        }
        Ok(())
    })?;
    Ok(out)
}

/// Reads the payload of the unchunked message record at `offset`.
pub(crate) fn read_record_message(
    source: &Source,
    limits: &ReadLimits,
    offset: u64,
) -> Result<Vec<u8>, ReadError> {
    let mut body = read_record(source, limits, offset, op::MESSAGE)?;
    if body.len() < 22 {
        return Err(ReadError::Corrupt {
            path: source.path().to_owned(),
            offset,
            what: "message record",
            reason: format!("{} bytes, shorter than a message header", body.len()),
        });
    }
    body.drain(..22);
    Ok(body)
}

/// The body of the record at `offset`, which must have opcode `expected`.
fn read_record(
    source: &Source,
    limits: &ReadLimits,
    offset: u64,
    expected: u8,
) -> Result<Vec<u8>, ReadError> {
    let what = record_name(expected);
    let (mut r, file_len) = source.open()?;
    if file_len.saturating_sub(offset) < 9 {
        return Err(ReadError::Truncated {
            path: source.path().to_owned(),
            offset,
            what: format!("no {what} here: the file has {file_len} bytes"),
        });
    }
    r.seek_to(offset).map_err(|e| source.io(e))?;
    let mut head = [0u8; 9];
    read_exact(source, &mut r, &mut head)?;
    let len = le_u64(&head, 1);
    if head[0] != expected {
        return Err(ReadError::Corrupt {
            path: source.path().to_owned(),
            offset,
            what,
            reason: format!("found opcode 0x{:02x} (the file changed?)", head[0]),
        });
    }
    let available = file_len - offset - 9;
    if len > available {
        return Err(ReadError::Truncated {
            path: source.path().to_owned(),
            offset,
            what: format!("{what} declares {len} bytes, {available} remain"),
        });
    }
    if len > limits.max_record_bytes {
        return Err(ReadError::TooLarge {
            path: source.path().to_owned(),
            offset,
            what,
            size: len,
            limit: limits.max_record_bytes,
        });
    }
    #[expect(
        clippy::cast_possible_truncation,
        reason = "at most limits.max_record_bytes and the bytes left in the file (checked above)"
    )]
    let mut body = vec![0u8; len as usize];
    read_exact(source, &mut r, &mut body)?;
    Ok(body)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_string_past_the_record_is_named_with_its_place() {
        // A channel record: ids, then a topic that claims 9 bytes of the 6 left.
        let body = [&[1, 0, 0, 0][..], &9u32.to_le_bytes(), b"/topic"].concat();
        let err = check_string_lengths(op::CHANNEL, &body).expect_err("overrun");
        assert_eq!(
            err,
            FieldOverrun {
                field: "topic",
                needed: 9,
                offset: 8,
                len: 14,
            }
        );
        assert_eq!(
            err.to_string(),
            "topic needs 9 bytes at byte 8 of a 14-byte record"
        );
        assert_eq!(
            check_string_lengths(op::HEADER, &[0, 0]),
            Err(FieldOverrun {
                field: "profile",
                needed: 4,
                offset: 0,
                len: 2,
            })
        );
    }
}
