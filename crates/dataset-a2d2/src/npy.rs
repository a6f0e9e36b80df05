//! The NPY array format (numpy `format.py`), versions 1.0, 2.0 and 3.0, for the dtypes A2D2
//! writes: little-endian floats and integers and `|b1` booleans.
//!
//! Layout: the magic `\x93NUMPY`, a major and a minor version byte, the header length
//! (`u16` LE in 1.0, `u32` LE in 2.0 and 3.0), then a Python dict literal such as
//! `{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }` padded with spaces to a
//! multiple of 64 (16 in older numpy) and ending in `\n`, then the raw data. The header length
//! is always read from the file, never assumed.

/// The elements of an array, in file order.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `<f8`.
    F64(Vec<f64>),
    /// `<f4`.
    F32(Vec<f32>),
    /// `<i8`, `<i4`, `<i2`, `|i1` (widened).
    I64(Vec<i64>),
    /// `<u4`, `<u2`, `|u1` (widened).
    U64(Vec<u64>),
    /// `|b1`.
    Bool(Vec<bool>),
}

impl NpyData {
    /// Number of elements.
    #[must_use]
    pub fn len(&self) -> usize {
        match self {
            Self::F64(v) => v.len(),
            Self::F32(v) => v.len(),
            Self::I64(v) => v.len(),
            Self::U64(v) => v.len(),
            Self::Bool(v) => v.len(),
        }
    }

    /// Whether there are no elements.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The elements as `f64` (integers and booleans convert exactly up to 2⁵³).
    #[must_use]
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            Self::F64(v) => v.clone(),
            Self::F32(v) => v.iter().map(|&x| f64::from(x)).collect(),
            Self::I64(v) => v.iter().map(|&x| x as f64).collect(),
            Self::U64(v) => v.iter().map(|&x| x as f64).collect(),
            Self::Bool(v) => v.iter().map(|&x| f64::from(u8::from(x))).collect(),
        }
    }

    /// The elements as `i64` when the dtype is an integer or boolean one (`None` for floats and
    /// for unsigned values above `i64::MAX`).
    #[must_use]
    pub fn to_i64(&self) -> Option<Vec<i64>> {
        match self {
            Self::I64(v) => Some(v.clone()),
            Self::U64(v) => v.iter().map(|&x| i64::try_from(x).ok()).collect(),
            Self::Bool(v) => Some(v.iter().map(|&x| i64::from(x)).collect()),
            Self::F64(_) | Self::F32(_) => None,
        }
    }

    /// The elements as booleans: `|b1`, or an integer array of 0 and 1 (A2R documents
    /// `valid` as int64). `None` for floats or other integer values.
    #[must_use]
    pub fn to_bool(&self) -> Option<Vec<bool>> {
        match self {
            Self::Bool(v) => Some(v.clone()),
            Self::I64(_) | Self::U64(_) => self
                .to_i64()?
                .into_iter()
                .map(|x| match x {
                    0 => Some(false),
                    1 => Some(true),
                    _ => None,
                })
                .collect(),
            Self::F64(_) | Self::F32(_) => None,
        }
    }

    /// The dtype descriptor it was read from, normalised (`<f8`, `<f4`, `<i8`, `<u8`, `|b1`).
    #[must_use]
    pub fn descr(&self) -> &'static str {
        match self {
            Self::F64(_) => "<f8",
            Self::F32(_) => "<f4",
            Self::I64(_) => "<i8",
            Self::U64(_) => "<u8",
            Self::Bool(_) => "|b1",
        }
    }
}

/// One parsed `.npy` array.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// The format version, `(major, minor)`.
    pub version: (u8, u8),
    /// The shape (`()` for a scalar).
    pub shape: Vec<usize>,
    /// Whether the data is in column-major (Fortran) order.
    pub fortran_order: bool,
    /// The elements, in file order.
    pub data: NpyData,
}

/// A `.npy` that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NpyError {
    /// The file does not start with `\x93NUMPY`.
    #[error("not an NPY file (no \\x93NUMPY magic)")]
    Magic,
    /// A major version other than 1, 2 or 3.
    #[error("NPY version {major}.{minor} is not supported (1.0, 2.0 and 3.0 are)")]
    Version {
        /// Major version byte.
        major: u8,
        /// Minor version byte.
        minor: u8,
    },
    /// The file ends before the header or the data does.
    #[error("truncated: {what} needs {needed} bytes, {found} present")]
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        found: usize,
    },
    /// The header dict is not what numpy writes.
    #[error("header, at byte {offset} of the dict: {reason}")]
    Header {
        /// Byte offset inside the header text.
        offset: usize,
        /// What is wrong.
        reason: String,
    },
    /// A dtype this reader does not handle (big-endian, structured, complex, …).
    #[error("dtype {descr:?} is not supported (little-endian f8, f4, i8, i4, i2, i1, u4, u2, u1 and b1 are)")]
    Dtype {
        /// The `descr` value.
        descr: String,
    },
    /// The data size does not match the shape and dtype.
    #[error("the shape {shape:?} of {descr} needs {expected} data bytes but {found} follow the header")]
    DataSize {
        /// The shape.
        shape: Vec<usize>,
        /// The dtype.
        descr: String,
        /// Bytes expected, as text ("more than usize::MAX" when the count overflows).
        expected: String,
        /// Bytes present.
        found: usize,
    },
    /// A `|b1` byte that is neither 0 nor 1.
    #[error("boolean element {index} is {value}, not 0 or 1")]
    Bool {
        /// Element index.
        index: usize,
        /// The byte.
        value: u8,
    },
}

/// A value of the header dict.
#[derive(Debug, Clone, PartialEq)]
enum Lit {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

struct DictParser<'a> {
    s: &'a [u8],
    i: usize,
}

impl DictParser<'_> {
    fn err<T>(&self, reason: impl Into<String>) -> Result<T, NpyError> {
        Err(NpyError::Header {
            offset: self.i,
            reason: reason.into(),
        })
    }

    fn ws(&mut self) {
        while self.s.get(self.i).is_some_and(u8::is_ascii_whitespace) {
            self.i += 1;
        }
    }

    fn peek(&self) -> Option<u8> {
        self.s.get(self.i).copied()
    }

    fn expect(&mut self, c: u8) -> Result<(), NpyError> {
        self.ws();
        if self.peek() == Some(c) {
            self.i += 1;
            Ok(())
        } else {
            self.err(format!("expected {:?}", char::from(c)))
        }
    }

    fn string(&mut self) -> Result<String, NpyError> {
        self.ws();
        let Some(q @ (b'\'' | b'"')) = self.peek() else {
            return self.err("expected a quoted string");
        };
        let start = self.i + 1;
        let Some(len) = self.s[start..].iter().position(|&c| c == q) else {
            return self.err("unterminated string");
        };
        self.i = start + len + 1;
        match std::str::from_utf8(&self.s[start..start + len]) {
            Ok(text) => Ok(text.to_owned()),
            Err(_) => self.err("string is not text"),
        }
    }

    fn word(&mut self) -> &[u8] {
        let start = self.i;
        while self
            .s
            .get(self.i)
            .is_some_and(|c| c.is_ascii_alphanumeric() || *c == b'_')
        {
            self.i += 1;
        }
        &self.s[start..self.i]
    }

    fn tuple(&mut self) -> Result<Vec<usize>, NpyError> {
        self.expect(b'(')?;
        let mut out = Vec::new();
        loop {
            self.ws();
            if self.peek() == Some(b')') {
                self.i += 1;
                return Ok(out);
            }
            let at = self.i;
            let digits = self.word();
            // Python 2 era files may write longs as `3L`.
            let digits = digits.strip_suffix(b"L").unwrap_or(digits);
            let value = std::str::from_utf8(digits)
                .ok()
                .filter(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
                .and_then(|d| d.parse::<usize>().ok());
            match value {
                Some(v) => out.push(v),
                None => {
                    self.i = at;
                    return self.err("expected a dimension (a non-negative integer)");
                }
            }
            self.ws();
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(b')') => {}
                _ => return self.err("expected ',' or ')' in the shape"),
            }
        }
    }

    fn value(&mut self) -> Result<Lit, NpyError> {
        self.ws();
        match self.peek() {
            Some(b'\'' | b'"') => Ok(Lit::Str(self.string()?)),
            Some(b'(') => Ok(Lit::Tuple(self.tuple()?)),
            Some(b'[') => self.err("structured dtypes (a list descr) are not supported"),
            _ => {
                let at = self.i;
                match self.word() {
                    b"True" => Ok(Lit::Bool(true)),
                    b"False" => Ok(Lit::Bool(false)),
                    _ => {
                        self.i = at;
                        self.err("expected a string, True, False or a tuple")
                    }
                }
            }
        }
    }

    fn dict(&mut self) -> Result<Vec<(String, Lit)>, NpyError> {
        self.expect(b'{')?;
        let mut out = Vec::new();
        loop {
            self.ws();
            if self.peek() == Some(b'}') {
                self.i += 1;
                return Ok(out);
            }
            let key = self.string()?;
            self.expect(b':')?;
            let value = self.value()?;
            out.push((key, value));
            self.ws();
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(b'}') => {}
                _ => return self.err("expected ',' or '}'"),
            }
        }
    }
}

fn le<const N: usize>(bytes: &[u8]) -> [u8; N] {
    let mut a = [0; N];
    a.copy_from_slice(&bytes[..N]);
    a
}

/// Parses one `.npy` file.
///
/// # Errors
/// See [`NpyError`]; never panics, whatever the bytes.
pub fn parse_npy(bytes: &[u8]) -> Result<NpyArray, NpyError> {
    if bytes.len() < 8 || &bytes[..6] != b"\x93NUMPY" {
        return Err(NpyError::Magic);
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (len_size, header_len) = match major {
        1 if bytes.len() >= 10 => (2, usize::from(u16::from_le_bytes(le(&bytes[8..])))),
        2 | 3 if bytes.len() >= 12 => (
            4,
            usize::try_from(u32::from_le_bytes(le(&bytes[8..]))).unwrap_or(usize::MAX),
        ),
        1..=3 => {
            return Err(NpyError::Truncated {
                what: "the header length",
                needed: if major == 1 { 10 } else { 12 },
                found: bytes.len(),
            });
        }
        _ => return Err(NpyError::Version { major, minor }),
    };
    let start: usize = 8 + len_size;
    let end = start.saturating_add(header_len);
    if end > bytes.len() {
        return Err(NpyError::Truncated {
            what: "the header",
            needed: end,
            found: bytes.len(),
        });
    }
    let header = &bytes[start..end];
    let mut parser = DictParser { s: header, i: 0 };
    let entries = parser.dict()?;
    let get = |key: &str| entries.iter().find(|(k, _)| k == key).map(|(_, v)| v);
    let header_err = |reason: &str| NpyError::Header {
        offset: 0,
        reason: reason.to_owned(),
    };
    let Some(Lit::Str(descr)) = get("descr") else {
        return Err(header_err("no 'descr' string"));
    };
    let Some(Lit::Bool(fortran_order)) = get("fortran_order") else {
        return Err(header_err("no 'fortran_order' boolean"));
    };
    let Some(Lit::Tuple(shape)) = get("shape") else {
        return Err(header_err("no 'shape' tuple"));
    };
    let data = &bytes[end..];
    let item = match descr.as_str() {
        "<f8" | "<i8" | "<u8" => 8,
        "<f4" | "<i4" | "<u4" => 4,
        "<i2" | "<u2" => 2,
        "|i1" | "|u1" | "|b1" | "<i1" | "<u1" | "<b1" => 1,
        _ => return Err(NpyError::Dtype { descr: descr.clone() }),
    };
    let expected = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .and_then(|n| n.checked_mul(item));
    if expected != Some(data.len()) {
        return Err(NpyError::DataSize {
            shape: shape.clone(),
            descr: descr.clone(),
            expected: expected.map_or_else(|| "more than usize::MAX".to_owned(), |n| n.to_string()),
            found: data.len(),
        });
    }
    let chunks = |n: usize| data.chunks_exact(n);
    let data = match &descr[1..] {
        "f8" => NpyData::F64(chunks(8).map(|c| f64::from_le_bytes(le(c))).collect()),
        "f4" => NpyData::F32(chunks(4).map(|c| f32::from_le_bytes(le(c))).collect()),
        "i8" => NpyData::I64(chunks(8).map(|c| i64::from_le_bytes(le(c))).collect()),
        "i4" => NpyData::I64(chunks(4).map(|c| i64::from(i32::from_le_bytes(le(c)))).collect()),
        "i2" => NpyData::I64(chunks(2).map(|c| i64::from(i16::from_le_bytes(le(c)))).collect()),
        "i1" => NpyData::I64(data.iter().map(|&b| i64::from(b.cast_signed())).collect()),
        "u8" => NpyData::U64(chunks(8).map(|c| u64::from_le_bytes(le(c))).collect()),
        "u4" => NpyData::U64(chunks(4).map(|c| u64::from(u32::from_le_bytes(le(c)))).collect()),
        "u2" => NpyData::U64(chunks(2).map(|c| u64::from(u16::from_le_bytes(le(c)))).collect()),
        "u1" => NpyData::U64(data.iter().map(|&b| u64::from(b)).collect()),
        _ => {
            // b1
            if let Some(index) = data.iter().position(|&b| b > 1) {
                return Err(NpyError::Bool {
                    index,
                    value: data[index],
                });
            }
            NpyData::Bool(data.iter().map(|&b| b == 1).collect())
        }
    };
    Ok(NpyArray {
        version: (major, minor),
        shape: shape.clone(),
        fortran_order: *fortran_order,
        data,
    })
}

/// Writes a `.npy` for the tests: `version` 1, 2 or 3, the header padded to a multiple of
/// `align` (64 for current numpy, 16 for older), the data as given.
#[cfg(test)]
pub(crate) fn write_npy(
    version: u8,
    align: usize,
    descr: &str,
    shape: &[usize],
    fortran_order: bool,
    data: &[u8],
) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
    let shape_text = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let order = if fortran_order { "True" } else { "False" };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': {order}, 'shape': {shape_text}, }}");
    let len_size = if version == 1 { 2 } else { 4 };
    let fixed = 8 + len_size;
    let total = (fixed + dict.len() + 1).div_ceil(align) * align;
    dict.push_str(&" ".repeat(total - fixed - dict.len() - 1));
    dict.push('\n');
    let mut out = b"\x93NUMPY".to_vec();
    out.extend([version, 0]);
    if version == 1 {
        out.extend(u16::try_from(dict.len()).unwrap_or(u16::MAX).to_le_bytes());
    } else {
        out.extend(u32::try_from(dict.len()).unwrap_or(u32::MAX).to_le_bytes());
    }
    out.extend(dict.as_bytes());
    out.extend(data);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn f8(v: &[f64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn reads_every_version_and_alignment() {
        for (version, align) in [(1, 64), (1, 16), (2, 64), (3, 64)] {
            let bytes = write_npy(
                version,
                align,
                "<f8",
                &[2, 3],
                false,
                &f8(&[1., 2., 3., 4., 5., 6.]),
            );
            let header_total = bytes.len() - 48;
            assert_eq!(header_total % align, 0);
            let a = parse_npy(&bytes).expect("valid");
            assert_eq!(a.version, (version, 0));
            assert_eq!(a.shape, [2, 3]);
            assert!(!a.fortran_order);
            assert_eq!(a.data, NpyData::F64(vec![1., 2., 3., 4., 5., 6.]));
        }
    }

    #[test]
    fn header_len_is_read_not_assumed() {
        // A hand-written header of odd length (numpy never writes this, but the format allows
        // it) with double quotes, a 1-tuple and no trailing comma.
        let dict = b"{\"descr\":\"|b1\",\"shape\":(3,),\"fortran_order\":False}\n";
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend(u16::try_from(dict.len()).expect("short").to_le_bytes());
        bytes.extend(dict);
        bytes.extend([1, 0, 1]);
        let a = parse_npy(&bytes).expect("valid");
        assert_eq!(a.data, NpyData::Bool(vec![true, false, true]));
        assert_eq!(a.data.to_i64(), Some(vec![1, 0, 1]));
    }

    #[test]
    fn integer_dtypes_widen_and_convert() {
        let i8s: Vec<u8> = [-3i64, 7].iter().flat_map(|x| x.to_le_bytes()).collect();
        let a = parse_npy(&write_npy(1, 64, "<i8", &[2], false, &i8s)).expect("valid");
        assert_eq!(a.data, NpyData::I64(vec![-3, 7]));
        assert_eq!(a.data.to_f64(), vec![-3.0, 7.0]);
        assert_eq!(a.data.to_bool(), None);
        let i4s: Vec<u8> = [0i32, 1].iter().flat_map(|x| x.to_le_bytes()).collect();
        let a = parse_npy(&write_npy(1, 64, "<i4", &[2], false, &i4s)).expect("valid");
        assert_eq!(a.data.to_bool(), Some(vec![false, true]));
        let a = parse_npy(&write_npy(1, 64, "<f8", &[0, 3], true, &[])).expect("empty");
        assert!(a.data.is_empty() && a.fortran_order);
        assert_eq!(a.data.to_i64(), None);
    }

    #[test]
    fn errors() {
        assert_eq!(parse_npy(b"PK\x03\x04"), Err(NpyError::Magic));
        assert!(matches!(
            parse_npy(b"\x93NUMPY\x04\x00\x10\x00"),
            Err(NpyError::Version { major: 4, .. })
        ));
        let good = write_npy(1, 64, "<f8", &[2], false, &f8(&[1., 2.]));
        assert!(matches!(
            parse_npy(&good[..good.len() - 1]),
            Err(NpyError::DataSize { found: 15, .. })
        ));
        assert!(matches!(
            parse_npy(&good[..40]),
            Err(NpyError::Truncated {
                what: "the header",
                ..
            })
        ));
        let be = write_npy(1, 64, ">f8", &[2], false, &f8(&[1., 2.]));
        assert_eq!(
            parse_npy(&be),
            Err(NpyError::Dtype {
                descr: ">f8".to_owned()
            })
        );
        let bad_bool = write_npy(1, 64, "|b1", &[2], false, &[1, 2]);
        assert_eq!(parse_npy(&bad_bool), Err(NpyError::Bool { index: 1, value: 2 }));
        let huge = write_npy(2, 64, "<f8", &[usize::MAX, 2], false, &[]);
        assert!(matches!(parse_npy(&huge), Err(NpyError::DataSize { .. })));
        let mut no_shape = write_npy(1, 64, "<f8", &[0], false, &[]);
        let at = no_shape
            .windows(7)
            .position(|w| w == b"'shape'")
            .expect("shape key");
        no_shape[at + 5] = b'x';
        assert_eq!(
            parse_npy(&no_shape),
            Err(NpyError::Header {
                offset: 0,
                reason: "no 'shape' tuple".to_owned()
            })
        );
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = parse_npy(&bytes);
        }

        #[test]
        fn random_headers_never_panic(header in "\\PC{0,80}", version in 1u8..4, tail in proptest::collection::vec(any::<u8>(), 0..32)) {
            let mut bytes = b"\x93NUMPY".to_vec();
            bytes.extend([version, 0]);
            if version == 1 {
                bytes.extend(u16::try_from(header.len()).unwrap_or(0).to_le_bytes());
            } else {
                bytes.extend(u32::try_from(header.len()).unwrap_or(0).to_le_bytes());
            }
            bytes.extend(header.as_bytes());
            bytes.extend(tail);
            let _ = parse_npy(&bytes);
        }
    }
}
