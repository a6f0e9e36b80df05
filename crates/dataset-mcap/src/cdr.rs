//! The OMG CDR wire format as ROS 2 writes it: a 4-byte encapsulation header, then the fields in
//! declaration order, each primitive aligned to its size **relative to byte 4** (datasets.md §5.4).
//!
//! Reading accepts plain XCDR1 (`0x00` big-endian, `0x01` little-endian, what ROS 2 writes) and
//! plain XCDR2 (`0x06`/`0x10` big-endian, `0x07`/`0x11` little-endian), where 8-byte values align
//! to 4 instead of 8. Parameter-list and delimited encodings (mutable / appendable types) are
//! refused: ROS 2 message types are final.

use crate::error::CdrError;

/// The plain CDR encodings this crate reads and writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Encapsulation {
    /// XCDR1, big-endian (kind `0x00`).
    CdrBe,
    /// XCDR1, little-endian (kind `0x01`): what ROS 2 writes.
    CdrLe,
    /// Plain XCDR2, big-endian (kind `0x06`, or `0x10`).
    Cdr2Be,
    /// Plain XCDR2, little-endian (kind `0x07`, or `0x11`).
    Cdr2Le,
}

impl Encapsulation {
    /// The encoding of an encapsulation kind byte (byte 1 of the header).
    ///
    /// # Errors
    /// [`CdrError::UnsupportedEncapsulation`] for parameter-list, delimited or unknown kinds.
    pub fn from_kind(kind: u8) -> Result<Self, CdrError> {
        match kind {
            0x00 => Ok(Self::CdrBe),
            0x01 => Ok(Self::CdrLe),
            0x06 | 0x10 => Ok(Self::Cdr2Be),
            0x07 | 0x11 => Ok(Self::Cdr2Le),
            _ => Err(CdrError::UnsupportedEncapsulation { kind }),
        }
    }

    /// The kind byte written for this encoding (the RTPS identifiers for XCDR2).
    #[must_use]
    pub fn kind(self) -> u8 {
        match self {
            Self::CdrBe => 0x00,
            Self::CdrLe => 0x01,
            Self::Cdr2Be => 0x06,
            Self::Cdr2Le => 0x07,
        }
    }

    /// Whether multi-byte values are little-endian.
    #[must_use]
    pub fn is_little_endian(self) -> bool {
        matches!(self, Self::CdrLe | Self::Cdr2Le)
    }

    /// The largest alignment: 8 in XCDR1, 4 in XCDR2.
    #[must_use]
    pub fn max_alignment(self) -> usize {
        match self {
            Self::CdrBe | Self::CdrLe => 8,
            Self::Cdr2Be | Self::Cdr2Le => 4,
        }
    }
}

/// Bytes of the encapsulation header; alignment is relative to its end.
pub const HEADER_LEN: usize = 4;

/// Reads one CDR-encoded message. Every read names the field it is for, so an error says which
/// field of which message ran out of bytes or held a bad value.
///
/// Sequence lengths are checked against the bytes left before anything is allocated, so a corrupt
/// length can never cause a huge allocation.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    enc: Encapsulation,
}

macro_rules! read_primitive {
    ($(#[$doc:meta] $name:ident: $t:ty;)*) => {
        $(
            #[$doc]
            ///
            /// # Errors
            /// [`CdrError::UnexpectedEnd`] when the message ends first.
            pub fn $name(&mut self, field: &'static str) -> Result<$t, CdrError> {
                let bytes = self.take::<{ size_of::<$t>() }>(field)?;
                Ok(if self.enc.is_little_endian() {
                    <$t>::from_le_bytes(bytes)
                } else {
                    <$t>::from_be_bytes(bytes)
                })
            }
        )*
    };
}

impl<'a> CdrReader<'a> {
    /// Starts reading `buf`, whose first 4 bytes are the encapsulation header.
    ///
    /// # Errors
    /// A buffer shorter than the header, or an unsupported encapsulation kind.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < HEADER_LEN {
            return Err(CdrError::UnexpectedEnd {
                field: "encapsulation header",
                offset: 0,
                needed: HEADER_LEN,
                len: buf.len(),
            });
        }
        let enc = Encapsulation::from_kind(buf[1])?;
        Ok(Self {
            buf,
            pos: HEADER_LEN,
            enc,
        })
    }

    /// The message's encoding.
    #[must_use]
    pub fn encapsulation(&self) -> Encapsulation {
        self.enc
    }

    /// The byte offset of the next read (from the start of the buffer, header included).
    #[must_use]
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes after the read position.
    #[must_use]
    pub fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    fn align(&mut self, size: usize) {
        let a = size.min(self.enc.max_alignment());
        if a > 1 {
            let rel = self.pos - HEADER_LEN;
            self.pos += (a - rel % a) % a;
        }
    }

    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N);
        let end = self.pos.checked_add(N).filter(|&e| e <= self.buf.len());
        let Some(end) = end else {
            return Err(self.end_error(field, N));
        };
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buf[self.pos..end]);
        self.pos = end;
        Ok(out)
    }

    fn end_error(&self, field: &'static str, needed: usize) -> CdrError {
        CdrError::UnexpectedEnd {
            field,
            offset: self.pos,
            needed,
            len: self.buf.len(),
        }
    }

    read_primitive! {
        /// An `uint8` (also `byte`, `char`).
        u8: u8;
        /// An `int8`.
        i8: i8;
        /// An `uint16`.
        u16: u16;
        /// An `int16`.
        i16: i16;
        /// An `uint32`.
        u32: u32;
        /// An `int32`.
        i32: i32;
        /// An `uint64`.
        u64: u64;
        /// An `int64`.
        i64: i64;
        /// A `float32`.
        f32: f32;
        /// A `float64`.
        f64: f64;
    }

    /// A `bool` (one byte; any non-zero value is `true`, as C++ deserializers read it).
    ///
    /// # Errors
    /// [`CdrError::UnexpectedEnd`] when the message ends first.
    pub fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        Ok(self.u8(field)? != 0)
    }

    /// A `string`: `u32` length including the terminating NUL, the bytes, the NUL. A length of 0
    /// (written by some non-ROS encoders) reads as the empty string.
    ///
    /// # Errors
    /// The message ends first, the NUL is missing, or the text is not UTF-8.
    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let len = self.u32(field)? as usize;
        let start = self.pos;
        if len == 0 {
            return Ok(String::new());
        }
        if len > self.remaining() {
            return Err(self.end_error(field, len));
        }
        let bytes = &self.buf[start..start + len];
        self.pos = start + len;
        let Some((&0, text)) = bytes.split_last() else {
            return Err(CdrError::StringNotTerminated { field, offset: start });
        };
        String::from_utf8(text.to_vec()).map_err(|_| CdrError::InvalidUtf8 { field, offset: start })
    }

    /// The `u32` element count of a sequence `T[]` whose elements take at least
    /// `min_element_bytes` each; fails before any allocation if they cannot fit in what is left.
    ///
    /// # Errors
    /// The message ends first, or the count cannot fit.
    pub fn sequence_len(&mut self, field: &'static str, min_element_bytes: usize) -> Result<usize, CdrError> {
        let offset = self.pos;
        let count = self.u32(field)?;
        let needed = (count as usize).saturating_mul(min_element_bytes.max(1));
        if needed > self.remaining() {
            return Err(CdrError::SequenceTooLong {
                field,
                offset,
                count,
                remaining: self.remaining(),
            });
        }
        Ok(count as usize)
    }

    /// A `uint8[]` sequence, borrowed.
    ///
    /// # Errors
    /// The message ends first.
    pub fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let len = self.sequence_len(field, 1)?;
        let out = &self.buf[self.pos..self.pos + len];
        self.pos += len;
        Ok(out)
    }

    /// A fixed-size `float64[N]` array (no count on the wire).
    ///
    /// # Errors
    /// The message ends first.
    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }
}

/// Writes one CDR-encoded message. Writing cannot fail part-way; a length that does not fit the
/// `u32` of CDR is remembered and reported by [`CdrWriter::finish`].
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    enc: Encapsulation,
    error: Option<CdrError>,
}

macro_rules! write_primitive {
    ($(#[$doc:meta] $name:ident: $t:ty;)*) => {
        $(
            #[$doc]
            pub fn $name(&mut self, v: $t) {
                self.align(size_of::<$t>());
                if self.enc.is_little_endian() {
                    self.buf.extend_from_slice(&v.to_le_bytes());
                } else {
                    self.buf.extend_from_slice(&v.to_be_bytes());
                }
            }
        )*
    };
}

impl CdrWriter {
    /// Starts a message with the encapsulation header of `enc`.
    #[must_use]
    pub fn new(enc: Encapsulation) -> Self {
        Self {
            buf: vec![0, enc.kind(), 0, 0],
            enc,
            error: None,
        }
    }

    fn align(&mut self, size: usize) {
        let a = size.min(self.enc.max_alignment());
        if a > 1 {
            let rel = self.buf.len() - HEADER_LEN;
            let pad = (a - rel % a) % a;
            self.buf.resize(self.buf.len() + pad, 0);
        }
    }

    write_primitive! {
        /// An `uint8`.
        u8: u8;
        /// An `int8`.
        i8: i8;
        /// An `uint16`.
        u16: u16;
        /// An `int16`.
        i16: i16;
        /// An `uint32`.
        u32: u32;
        /// An `int32`.
        i32: i32;
        /// An `uint64`.
        u64: u64;
        /// An `int64`.
        i64: i64;
        /// A `float32`.
        f32: f32;
        /// A `float64`.
        f64: f64;
    }

    /// A `bool` as one byte, 0 or 1.
    pub fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }

    /// A sequence's element count.
    pub fn sequence_len(&mut self, field: &'static str, len: usize) {
        match u32::try_from(len) {
            Ok(n) => self.u32(n),
            Err(_) => {
                self.error.get_or_insert(CdrError::TooLong { field, len });
                self.u32(0);
            }
        }
    }

    /// A `string`: length with the NUL, the bytes, the NUL.
    pub fn string(&mut self, field: &'static str, s: &str) {
        self.sequence_len(field, s.len().saturating_add(1));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// A `uint8[]` sequence.
    pub fn bytes(&mut self, field: &'static str, data: &[u8]) {
        self.sequence_len(field, data.len());
        self.buf.extend_from_slice(data);
    }

    /// A fixed-size `float64[N]` array.
    pub fn f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.f64(v);
        }
    }

    /// The encoded message.
    ///
    /// # Errors
    /// [`CdrError::TooLong`] when a string or sequence was longer than `u32::MAX`.
    pub fn finish(self) -> Result<Vec<u8>, CdrError> {
        match self.error {
            Some(e) => Err(e),
            None => Ok(self.buf),
        }
    }
}

/// A ROS 2 message type this crate encodes and decodes.
pub trait RosMessage: Sized {
    /// The ROS 2 type name, e.g. `sensor_msgs/msg/PointCloud2`.
    const TYPE_NAME: &'static str;

    /// Appends the fields (no encapsulation header) to `w`.
    fn encode(&self, w: &mut CdrWriter);

    /// Reads the fields (after the encapsulation header) from `r`.
    ///
    /// # Errors
    /// A truncated message or a bad value, naming the field.
    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// The message as ROS 2 writes it: little-endian XCDR1.
    ///
    /// # Errors
    /// [`CdrError::TooLong`] for a string or sequence beyond `u32::MAX` elements.
    fn to_cdr(&self) -> Result<Vec<u8>, CdrError> {
        self.to_cdr_with(Encapsulation::CdrLe)
    }

    /// The message in a chosen encoding (big-endian and XCDR2 are for tests and odd peers).
    ///
    /// # Errors
    /// [`CdrError::TooLong`] for a string or sequence beyond `u32::MAX` elements.
    fn to_cdr_with(&self, enc: Encapsulation) -> Result<Vec<u8>, CdrError> {
        let mut w = CdrWriter::new(enc);
        self.encode(&mut w);
        w.finish()
    }

    /// Decodes a whole message, encapsulation header included. Trailing bytes (alignment padding
    /// some writers add) are ignored.
    ///
    /// # Errors
    /// An unsupported encapsulation, a truncated message or a bad value, naming the field.
    fn from_cdr(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        Self::decode(&mut r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_byte_four() {
        let mut w = CdrWriter::new(Encapsulation::CdrLe);
        w.u8(7);
        w.f64(1.5);
        let bytes = w.finish().expect("fits");
        // u8 at 4, padding 5..12, f64 at 12 (12 - 4 = 8).
        assert_eq!(bytes.len(), 20);
        assert_eq!(&bytes[..5], &[0, 1, 0, 0, 7]);
        assert_eq!(&bytes[12..], &1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&bytes).expect("header");
        assert_eq!(r.u8("a"), Ok(7));
        assert_eq!(r.f64("b"), Ok(1.5));
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn xcdr2_aligns_eight_byte_values_to_four() {
        let mut w = CdrWriter::new(Encapsulation::Cdr2Le);
        w.u32(1);
        w.f64(2.0);
        let bytes = w.finish().expect("fits");
        assert_eq!(bytes.len(), 4 + 4 + 8);
        let mut r = CdrReader::new(&bytes).expect("header");
        assert_eq!(r.u32("a"), Ok(1));
        assert_eq!(r.f64("b"), Ok(2.0));
    }

    #[test]
    fn big_endian_round_trips() {
        let mut w = CdrWriter::new(Encapsulation::CdrBe);
        w.u16(0x0102);
        w.string("s", "hi");
        w.i64(-3);
        let bytes = w.finish().expect("fits");
        assert_eq!(&bytes[4..6], &[1, 2]);
        let mut r = CdrReader::new(&bytes).expect("header");
        assert_eq!(r.u16("a"), Ok(0x0102));
        assert_eq!(r.string("s").as_deref(), Ok("hi"));
        assert_eq!(r.i64("c"), Ok(-3));
    }

    #[test]
    fn strings_carry_their_nul() {
        let mut w = CdrWriter::new(Encapsulation::CdrLe);
        w.string("s", "lidar");
        let bytes = w.finish().expect("fits");
        assert_eq!(&bytes[4..], &[6, 0, 0, 0, b'l', b'i', b'd', b'a', b'r', 0]);
    }

    #[test]
    fn rejects_bad_input_with_the_field_name() {
        assert!(matches!(
            CdrReader::new(&[0, 1]),
            Err(CdrError::UnexpectedEnd { needed: 4, .. })
        ));
        assert_eq!(
            CdrReader::new(&[0, 0x03, 0, 0]).map(|_| ()),
            Err(CdrError::UnsupportedEncapsulation { kind: 3 })
        );
        let mut r = CdrReader::new(&[0, 1, 0, 0, 1, 2]).expect("header");
        let err = r.u32("header.stamp.sec").expect_err("short");
        assert!(err.to_string().contains("header.stamp.sec"), "{err}");
        // A sequence claiming u32::MAX elements fails before allocating.
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 0]).expect("header");
        assert!(matches!(
            r.bytes("data"),
            Err(CdrError::SequenceTooLong { count: u32::MAX, .. })
        ));
        // A string without its NUL.
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b']).expect("header");
        assert!(matches!(
            r.string("frame_id"),
            Err(CdrError::StringNotTerminated { offset: 8, .. })
        ));
    }
}
