//! The one error type of this crate.

use std::fmt;
use std::io;
use std::path::PathBuf;

/// What is wrong with an LZF stream (inside [`PcdError::Lzf`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LzfProblem {
    /// The stream ends inside a literal run or a back-reference.
    TruncatedInput,
    /// A back-reference points before the start of the output.
    BackReferenceBeforeStart {
        /// How far back it points.
        distance: usize,
        /// Bytes produced so far.
        produced: usize,
    },
    /// The stream would produce more bytes than the stated uncompressed size.
    OutputOverflow,
    /// The stream ends having produced fewer bytes than the stated uncompressed size.
    ShortOutput {
        /// Bytes produced.
        produced: usize,
    },
}

impl fmt::Display for LzfProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TruncatedInput => f.write_str("the stream ends inside a run"),
            Self::BackReferenceBeforeStart { distance, produced } => write!(
                f,
                "a back-reference of distance {distance} after only {produced} bytes"
            ),
            Self::OutputOverflow => f.write_str("more output than the stated size"),
            Self::ShortOutput { produced } => {
                write!(f, "only {produced} bytes of output")
            }
        }
    }
}

/// Anything that can go wrong reading PCD data.
///
/// Header errors name the 1-based header line; data errors name the byte offset from the start of
/// the file (or the line, for `ascii` data). [`PcdDir`](crate::PcdDir) wraps them in
/// [`PcdError::File`], which names the file.
#[derive(Debug, thiserror::Error)]
pub enum PcdError {
    /// A file or folder could not be read.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating-system error.
        cause: io::Error,
    },
    /// An error inside a file.
    #[error("{}: {cause}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong inside it.
        cause: Box<PcdError>,
    },
    /// A header line that is not UTF-8 text.
    #[error("header line {line} is not text")]
    HeaderNotText {
        /// 1-based line number.
        line: usize,
    },
    /// The input ends before the `DATA` line.
    #[error("no DATA line (the header ends after line {line})")]
    NoDataLine {
        /// Number of lines read.
        line: usize,
    },
    /// A header line with an unknown keyword.
    #[error("header line {line}: unknown keyword `{key}`")]
    UnknownKey {
        /// 1-based line number.
        line: usize,
        /// The keyword.
        key: String,
    },
    /// A keyword given twice.
    #[error("header line {line}: {key} given twice")]
    DuplicateKey {
        /// 1-based line number of the second occurrence.
        line: usize,
        /// The keyword.
        key: &'static str,
    },
    /// A required keyword is missing before `DATA`.
    #[error("header line {line}: DATA before {key}")]
    MissingKey {
        /// 1-based line number of the `DATA` line.
        line: usize,
        /// The missing keyword.
        key: &'static str,
    },
    /// A malformed value in a header line.
    #[error("header line {line}: {key} value `{value}` is not {expected}")]
    BadValue {
        /// 1-based line number.
        line: usize,
        /// The keyword.
        key: &'static str,
        /// The offending token (or the whole value).
        value: String,
        /// What was expected.
        expected: &'static str,
    },
    /// A version other than 0.7.
    #[error("header line {line}: unsupported VERSION `{version}` (only 0.7)")]
    UnsupportedVersion {
        /// 1-based line number.
        line: usize,
        /// The version as written.
        version: String,
    },
    /// `SIZE`, `TYPE` or `COUNT` does not list one value per field.
    #[error("header line {line}: {key} lists {found} values for {expected} fields")]
    LengthMismatch {
        /// 1-based line number.
        line: usize,
        /// The keyword.
        key: &'static str,
        /// Number of values given.
        found: usize,
        /// Number of fields.
        expected: usize,
    },
    /// A `TYPE`/`SIZE` pair that PCD does not allow (`I`/`U` with 1, 2, 4, 8; `F` with 4, 8).
    #[error("header line {line}: field `{field}` has TYPE {kind} with SIZE {size}")]
    BadTypeSize {
        /// 1-based line number of `TYPE`.
        line: usize,
        /// The field name.
        field: String,
        /// The type letter.
        kind: String,
        /// The size in bytes.
        size: usize,
    },
    /// A required field (`x`, `y` or `z`) is missing.
    #[error("header line {line}: no field `{field}`")]
    MissingField {
        /// 1-based line number of `FIELDS`.
        line: usize,
        /// The missing field.
        field: &'static str,
    },
    /// A field this reader uses appears twice (counting `t`, `time` and `timestamp` as one).
    #[error("header line {line}: field `{field}` given twice")]
    DuplicateField {
        /// 1-based line number of `FIELDS`.
        line: usize,
        /// The field name.
        field: String,
    },
    /// A field this reader uses has a `COUNT` other than 1.
    #[error("header line {line}: field `{field}` has COUNT {count}, expected 1")]
    FieldCount {
        /// 1-based line number of `COUNT`.
        line: usize,
        /// The field name.
        field: String,
        /// Its count.
        count: usize,
    },
    /// `POINTS` is not `WIDTH × HEIGHT`.
    #[error("header line {line}: POINTS {points} is not WIDTH {width} × HEIGHT {height}")]
    PointsMismatch {
        /// 1-based line number of `POINTS`.
        line: usize,
        /// `POINTS`.
        points: usize,
        /// `WIDTH`.
        width: usize,
        /// `HEIGHT`.
        height: usize,
    },
    /// The point size or the data size overflows.
    #[error("header line {line}: the cloud's size in bytes overflows")]
    TooLarge {
        /// 1-based line number of `DATA`.
        line: usize,
    },
    /// A `DATA` kind other than `ascii`, `binary`, `binary_compressed`.
    #[error("header line {line}: unknown DATA kind `{kind}`")]
    UnknownDataKind {
        /// 1-based line number.
        line: usize,
        /// The kind as written.
        kind: String,
    },
    /// Binary data ends early.
    #[error("byte {offset}: {needed} bytes needed but only {available} left")]
    Truncated {
        /// Byte offset from the start of the input where the missing part begins.
        offset: usize,
        /// Bytes needed from there.
        needed: usize,
        /// Bytes available from there.
        available: usize,
    },
    /// A `binary_compressed` uncompressed size that is not `POINTS ×` the point size.
    #[error("byte {offset}: stated uncompressed size {stated} is not the cloud's size {expected}")]
    UncompressedSize {
        /// Byte offset of the size field.
        offset: usize,
        /// The stated size.
        stated: usize,
        /// `POINTS ×` the point size.
        expected: usize,
    },
    /// A corrupt LZF stream.
    #[error("byte {offset}: corrupt LZF data: {problem}")]
    Lzf {
        /// Byte offset (from the start of the input) of the control byte at fault, or of the end
        /// of the stream.
        offset: usize,
        /// What is wrong.
        problem: LzfProblem,
    },
    /// An `ascii` data line that is not text.
    #[error("line {line}: not text")]
    AsciiNotText {
        /// 1-based line number in the file.
        line: usize,
    },
    /// An `ascii` data line with the wrong number of values.
    #[error("line {line}: {found} values, expected {expected}")]
    AsciiValueCount {
        /// 1-based line number in the file.
        line: usize,
        /// Values on the line.
        found: usize,
        /// Total `COUNT` of all fields.
        expected: usize,
    },
    /// An `ascii` value that does not parse as its field's type.
    #[error("line {line}: value `{value}` of field `{field}` is not a {kind}{size_bits}")]
    AsciiValue {
        /// 1-based line number in the file.
        line: usize,
        /// The field name.
        field: String,
        /// The token.
        value: String,
        /// The type letter.
        kind: char,
        /// The size in bits.
        size_bits: usize,
    },
    /// `ascii` data with a different number of points than `POINTS`.
    #[error("line {line}: {found} points in the data, POINTS says {expected}")]
    AsciiPointCount {
        /// 1-based line number where the data ends or the first extra point is.
        line: usize,
        /// Points found (up to the first extra one).
        found: usize,
        /// `POINTS`.
        expected: usize,
    },
    /// A ring value that is not an integer in `0..=65535`.
    #[error("point {point}: ring {value} is not an integer in 0..=65535")]
    RingValue {
        /// 0-based index of the point in the file.
        point: usize,
        /// The value.
        value: f64,
    },
    /// An absolute per-point time that is not a valid [`spatial::Timestamp`].
    #[error("point {point}: {cause}")]
    Time {
        /// 0-based index of the point in the file.
        point: usize,
        /// Why.
        cause: spatial::TimestampError,
    },
    /// The decoded columns are not a valid [`dataset::LidarScan`].
    #[error("{0}")]
    Scan(#[from] dataset::ScanError),
    /// A `.pcd` file whose stem is not a decimal number.
    #[error("{} is not named by a number (N.pcd)", path.display())]
    FileName {
        /// The file.
        path: PathBuf,
    },
    /// Two `.pcd` files with the same number (e.g. `1.pcd` and `01.pcd`).
    #[error("{} and {} have the same number", first.display(), second.display())]
    DuplicateNumber {
        /// One file.
        first: PathBuf,
        /// The other file.
        second: PathBuf,
    },
    /// A file index past the end of a [`PcdDir`](crate::PcdDir).
    #[error("file {index} requested but the folder has {len}")]
    Index {
        /// The requested index.
        index: usize,
        /// The number of files.
        len: usize,
    },
}

impl PcdError {
    /// Wraps `self` as an error inside the file `path`.
    pub(crate) fn in_file(self, path: impl Into<PathBuf>) -> Self {
        Self::File {
            path: path.into(),
            cause: Box::new(self),
        }
    }
}
