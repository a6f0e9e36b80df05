//! The crate's errors: [`CdrError`] for one message's bytes (pure decoding, no file), [`ReadError`]
//! for a bag on disk (naming the file, the topic, the message and its place in the file) and
//! [`WriteError`] for recording.

use std::fmt;
use std::path::PathBuf;

use spatial::Timestamp;

/// A message that cannot be decoded (or encoded): names the field and the byte offset within the
/// message (the 4-byte encapsulation header included).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The message ended before the field.
    #[error("{field}: needs {needed} bytes at byte {offset}, but the message has {len}")]
    UnexpectedEnd {
        /// The field being read.
        field: &'static str,
        /// Byte offset of the field (after alignment).
        offset: usize,
        /// Bytes the field needs.
        needed: usize,
        /// Length of the message.
        len: usize,
    },
    /// The encapsulation kind is not plain CDR.
    #[error(
        "encapsulation kind 0x{kind:02x} is not plain CDR (supported: 0x00/0x01 XCDR1, \
         0x06/0x07/0x10/0x11 plain XCDR2)"
    )]
    UnsupportedEncapsulation {
        /// Byte 1 of the message.
        kind: u8,
    },
    /// A sequence's count cannot fit in the rest of the message.
    #[error("{field}: {count} elements at byte {offset} cannot fit in the {remaining} bytes left")]
    SequenceTooLong {
        /// The sequence.
        field: &'static str,
        /// Byte offset of the count.
        offset: usize,
        /// The count read.
        count: u32,
        /// Bytes after the count.
        remaining: usize,
    },
    /// A string does not end with NUL.
    #[error("{field}: string at byte {offset} is not NUL-terminated")]
    StringNotTerminated {
        /// The string field.
        field: &'static str,
        /// Byte offset of its first character.
        offset: usize,
    },
    /// A string is not UTF-8.
    #[error("{field}: string at byte {offset} is not UTF-8")]
    InvalidUtf8 {
        /// The string field.
        field: &'static str,
        /// Byte offset of its first character.
        offset: usize,
    },
    /// A field decoded but its value is unusable (a cloud layout that overruns the data, an
    /// unknown image encoding, a zero quaternion, ...).
    #[error("{field}: {reason}")]
    InvalidValue {
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A string or sequence longer than CDR's `u32` count can hold (encoding only).
    #[error("{field}: {len} elements do not fit a CDR u32 count")]
    TooLong {
        /// The field.
        field: &'static str,
        /// Its length.
        len: usize,
    },
}

/// Where one message sits in a bag file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageLocation {
    /// A Message record directly in the data section (an unchunked file).
    Record {
        /// File offset of the record's opcode byte.
        offset: u64,
    },
    /// A message inside a Chunk record.
    Chunk {
        /// File offset of the chunk record's opcode byte.
        chunk_offset: u64,
        /// 0-based position of the message among the chunk's messages.
        ordinal: u32,
    },
}

impl fmt::Display for MessageLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Record { offset } => write!(f, "record at byte {offset}"),
            Self::Chunk {
                chunk_offset,
                ordinal,
            } => write!(f, "message {ordinal} of the chunk at byte {chunk_offset}"),
        }
    }
}

/// A bag (or a folder of bags) that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The operating system refused.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start (or end) with the MCAP magic.
    #[error("{}: not an MCAP file: bad magic at byte {offset}", path.display())]
    BadMagic {
        /// The file.
        path: PathBuf,
        /// Where the magic was expected.
        offset: u64,
    },
    /// The file ends in the middle of something (a record whose length runs past the end, a
    /// missing footer): typically a recording that was not closed.
    #[error("{}: truncated at byte {offset}: {what}", path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Where the incomplete part starts.
        offset: u64,
        /// What is incomplete.
        what: String,
    },
    /// A record or chunk is larger than [`crate::ReadLimits`] allows.
    #[error(
        "{}: {what} at byte {offset} declares {size} bytes, over the limit of {limit}",
        path.display()
    )]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The record's offset.
        offset: u64,
        /// The record kind.
        what: &'static str,
        /// The size it declares.
        size: u64,
        /// The limit.
        limit: u64,
    },
    /// A record does not parse, a chunk does not decompress or fails its CRC.
    #[error("{}: corrupt {what} at byte {offset}: {reason}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// The record's offset.
        offset: u64,
        /// The record kind.
        what: &'static str,
        /// The underlying error.
        reason: String,
    },
    /// A topic the reader decodes is not CDR-encoded.
    #[error("{}: topic {topic}: message encoding {encoding:?} is not cdr", path.display())]
    UnsupportedEncoding {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Its message encoding.
        encoding: String,
    },
    /// A topic's schema is not a type the reader can use for that stream.
    #[error("{}: topic {topic}: type {found:?} cannot be read as {wanted}", path.display())]
    UnexpectedType {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// Its schema name (empty when it has none).
        found: String,
        /// What the stream accepts.
        wanted: &'static str,
    },
    /// One message does not decode.
    #[error(
        "{}: topic {topic}, message {index} ({location}): {source}",
        path.display()
    )]
    Message {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// 0-based index of the message among the topic's messages, in file order.
        index: usize,
        /// Where it sits in the file.
        location: MessageLocation,
        /// The field that failed.
        #[source]
        source: CdrError,
    },
    /// A folder without any `.mcap` file.
    #[error("{}: no .mcap files", path.display())]
    NoBags {
        /// The folder.
        path: PathBuf,
    },
    /// A scene index past the end, or a frame index past the end of its scene.
    #[error(transparent)]
    Index(#[from] dataset::IndexError),
}

/// A run that cannot be recorded.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The MCAP writer failed (usually an IO error of the sink). The message carries the
    /// whole cause chain: the mcap crate reports a failed sink write as "Record parse failed"
    /// with the IO error only as its source.
    #[error("MCAP writer: {}", cause_chain(.0))]
    Mcap(#[from] mcap::McapError),
    /// An IO error on a named file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Frame times must increase strictly (they become the bag's time line and the reader's
    /// association key).
    #[error("frame {index}: time {timestamp} is not after the previous frame's {previous}")]
    NonIncreasingTime {
        /// 0-based frame index.
        index: usize,
        /// Its time.
        timestamp: Timestamp,
        /// The previous frame's time.
        previous: Timestamp,
    },
    /// A time before the Unix epoch (MCAP log times are unsigned) or past 2038 (ROS time has
    /// `int32` seconds).
    #[error("frame {index}: {what} time {timestamp} is outside 0 ..= 2^31 - 1 s")]
    TimeOutOfRange {
        /// 0-based frame index.
        index: usize,
        /// Which time.
        what: &'static str,
        /// The time.
        timestamp: Timestamp,
    },
    /// The scan carries a time other than the frame's; the frame time is the sweep's.
    #[error("frame {index}: LiDAR scan time {scan} differs from the frame time {frame}")]
    ScanTimeMismatch {
        /// 0-based frame index.
        index: usize,
        /// The scan's time.
        scan: Timestamp,
        /// The frame's time.
        frame: Timestamp,
    },
    /// A measured value or label is NaN or infinite.
    #[error("frame {index}: {what} is not finite ({value})")]
    NotFinite {
        /// 0-based frame index.
        index: usize,
        /// Which value.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// A message could not be encoded (an image encoder error, a sequence beyond `u32`).
    #[error("frame {index}: {what}: {source}")]
    Encode {
        /// 0-based frame index.
        index: usize,
        /// Which message.
        what: &'static str,
        /// The cause.
        #[source]
        source: CdrError,
    },
    /// [`crate::write_run`] got a label list of another length than the frames.
    #[error("{labels} labels for {frames} frames")]
    LabelCount {
        /// Number of frames.
        frames: usize,
        /// Number of labels.
        labels: usize,
    },
    /// [`crate::BackgroundWriter`] could not start its thread.
    #[error("cannot start the MCAP writing thread: {source}")]
    Thread {
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// [`crate::BackgroundWriter`] was used after its error had been returned.
    #[error("the MCAP writing thread stopped after an earlier error")]
    WriterStopped,
    /// [`crate::BackgroundWriter`]'s thread panicked (a bug).
    #[error("the MCAP writing thread panicked")]
    WriterPanicked,
}

impl From<atomic_file::Error> for WriteError {
    /// [`WriteError::Io`] on the target file (not its temporary file).
    fn from(e: atomic_file::Error) -> Self {
        let (path, source) = e.into_parts();
        Self::Io { path, source }
    }
}

/// `error: cause: cause …`, without repeating a cause that its parent's message already
/// contains.
fn cause_chain(error: &dyn std::error::Error) -> String {
    let mut out = error.to_string();
    let mut next = error.source();
    while let Some(cause) = next {
        let text = cause.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        next = cause.source();
    }
    out
}
