//! LZF decompression (the format of liblzf, used by PCD `binary_compressed`).
//!
//! A stream is a sequence of runs, each starting with a control byte `c`:
//! - `c < 32`: `c + 1` literal bytes follow;
//! - otherwise a back-reference: length `c >> 5` (if 7, add the next byte), distance
//!   `((c & 0x1f) << 8) + next byte + 1`; copy `length + 2` bytes from `distance` bytes back,
//!   byte by byte (the source may overlap the bytes being written).
//!
//! Every bound is checked: corrupt input gives an error, never a panic, and the output never
//! grows past the stated size.

use crate::{LzfProblem, PcdError};

/// The most output one input byte can produce (a 3-byte back-reference of 264 bytes), used to
/// bound the allocation before decompressing.
const MAX_RATIO: usize = 88;

fn fault(offset: usize, problem: LzfProblem) -> PcdError {
    PcdError::Lzf { offset, problem }
}

/// Decompresses `input` into exactly `out_len` bytes. Error offsets are `base + ` the offset
/// inside `input`.
pub(crate) fn decompress(input: &[u8], out_len: usize, base: usize) -> Result<Vec<u8>, PcdError> {
    let mut out: Vec<u8> = Vec::with_capacity(out_len.min(input.len().saturating_mul(MAX_RATIO)));
    let mut ip = 0;
    while ip < input.len() {
        let at = base + ip;
        let ctrl = usize::from(input[ip]);
        ip += 1;
        if ctrl < 32 {
            let n = ctrl + 1;
            let lit = input
                .get(ip..ip + n)
                .ok_or(fault(at, LzfProblem::TruncatedInput))?;
            if out.len() + n > out_len {
                return Err(fault(at, LzfProblem::OutputOverflow));
            }
            out.extend_from_slice(lit);
            ip += n;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += usize::from(*input.get(ip).ok_or(fault(at, LzfProblem::TruncatedInput))?);
                ip += 1;
            }
            let low = usize::from(*input.get(ip).ok_or(fault(at, LzfProblem::TruncatedInput))?);
            ip += 1;
            let distance = ((ctrl & 0x1f) << 8) + low + 1;
            let len = len + 2;
            if distance > out.len() {
                return Err(fault(
                    at,
                    LzfProblem::BackReferenceBeforeStart {
                        distance,
                        produced: out.len(),
                    },
                ));
            }
            if out.len() + len > out_len {
                return Err(fault(at, LzfProblem::OutputOverflow));
            }
            let start = out.len() - distance;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != out_len {
        return Err(fault(
            base + input.len(),
            LzfProblem::ShortOutput { produced: out.len() },
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn problem(r: Result<Vec<u8>, PcdError>) -> Option<(usize, LzfProblem)> {
        match r {
            Err(PcdError::Lzf { offset, problem }) => Some((offset, problem)),
            _ => None,
        }
    }

    #[test]
    fn literals_and_overlapping_back_references() {
        // "abc", then 5 bytes from distance 1 ("ccccc"), then 4 bytes from distance 3.
        let stream = [2, b'a', b'b', b'c', 3 << 5, 0, 2 << 5, 2];
        let out = decompress(&stream, 12, 0).expect("valid");
        assert_eq!(out, b"abcccccccccc");
        let stream = [1, b'x', b'y', 2 << 5, 1];
        assert_eq!(decompress(&stream, 6, 0).expect("valid"), b"xyxyxy");
    }

    #[test]
    fn long_back_reference_uses_the_extra_length_byte() {
        // One literal, then 7 + 100 + 2 = 109 copies from distance 1.
        let stream = [0, 9, 7 << 5, 100, 0];
        let out = decompress(&stream, 110, 0).expect("valid");
        assert_eq!(out, vec![9; 110]);
        // A distance above 256 uses the low 5 bits of the control byte.
        let mut stream = vec![];
        let data: Vec<u8> = (0..=255u8).chain(0..44).collect(); // 300 bytes
        for chunk in data.chunks(32) {
            stream.push(u8::try_from(chunk.len() - 1).expect("≤ 32"));
            stream.extend_from_slice(chunk);
        }
        // Copy 3 bytes from distance 300: 299 = (1 << 8) + 43.
        stream.extend_from_slice(&[(1 << 5) | 1, 43]);
        let out = decompress(&stream, 303, 0).expect("valid");
        assert_eq!(&out[300..], &[0, 1, 2]);
    }

    #[test]
    fn corrupt_streams_are_errors() {
        assert_eq!(
            problem(decompress(&[3, 1, 2], 4, 10)),
            Some((10, LzfProblem::TruncatedInput))
        );
        assert_eq!(
            problem(decompress(&[0, 1, 1 << 5], 3, 0)),
            Some((2, LzfProblem::TruncatedInput))
        );
        assert_eq!(
            problem(decompress(&[0, 1, 7 << 5], 20, 0)),
            Some((2, LzfProblem::TruncatedInput))
        );
        assert_eq!(
            problem(decompress(&[0, 1, 1 << 5, 1], 5, 0)),
            Some((
                2,
                LzfProblem::BackReferenceBeforeStart {
                    distance: 2,
                    produced: 1
                }
            ))
        );
        assert_eq!(
            problem(decompress(&[1, 1, 2], 1, 0)),
            Some((0, LzfProblem::OutputOverflow))
        );
        assert_eq!(
            problem(decompress(&[0, 1, 1 << 5, 0], 3, 0)),
            Some((2, LzfProblem::OutputOverflow))
        );
        assert_eq!(
            problem(decompress(&[1, 1, 2], 3, 5)),
            Some((8, LzfProblem::ShortOutput { produced: 2 }))
        );
        assert_eq!(decompress(&[], 0, 0).expect("empty"), Vec::<u8>::new());
    }

    proptest! {
        #[test]
        fn random_input_never_panics(input in proptest::collection::vec(any::<u8>(), 0..300), out_len in 0usize..2000) {
            if let Ok(out) = decompress(&input, out_len, 0) {
                prop_assert_eq!(out.len(), out_len);
            }
        }
    }
}
