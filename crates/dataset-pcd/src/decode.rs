//! The data section: `ascii`, `binary` and `binary_compressed` into a [`PcdCloud`].

use dataset::LidarScan;
use spatial::{AxisConvention, Timestamp};

use crate::PcdError;
use crate::header::{DataKind, Field, Header, Kind, Role, parse_header};
use crate::lzf::decompress;

/// Per-point times whose magnitude exceeds this many seconds (about 11.6 days) are taken as
/// absolute: the scan timestamp becomes the earliest kept point's time and the per-point offsets
/// are relative to it. Smaller times are kept as offsets, with no scan timestamp.
pub const ABSOLUTE_TIME_THRESHOLD_S: f64 = 1e6;

/// A parsed PCD file.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdCloud {
    /// The finite points with their columns. Its timestamp is `None` unless the per-point times
    /// are absolute (see [`ABSOLUTE_TIME_THRESHOLD_S`]).
    pub scan: LidarScan,
    /// Points dropped because `x`, `y`, `z`, `intensity` or the time was NaN or infinite (the
    /// padding of organized clouds).
    pub dropped_non_finite: usize,
    /// `VIEWPOINT` as written (`tx ty tz qw qx qy qz`); not applied to the points.
    pub viewpoint: [f64; 7],
}

/// The columns this reader uses, in file order, as `f64`, indexed by [`slot`].
type Columns = [Option<Vec<f64>>; 6];

fn slot(role: Role) -> Option<usize> {
    match role {
        Role::X => Some(0),
        Role::Y => Some(1),
        Role::Z => Some(2),
        Role::Intensity => Some(3),
        Role::Ring => Some(4),
        Role::Time => Some(5),
        Role::Skip => None,
    }
}

/// Parses a whole PCD v0.7 file. Points are in the sensor frame, whose axes are `axes` (PCD does
/// not record them).
///
/// Per-point time (`t`, `time` or `timestamp`) is in seconds for `F` fields and in nanoseconds
/// for `I`/`U` fields (as in Ouster's `t`).
///
/// # Errors
/// A malformed header (naming the line), data that end early or do not decompress to the stated
/// size (naming the byte offset), a malformed `ascii` line (naming the line), or a ring value that
/// is not a `u16`.
pub fn parse_pcd(bytes: &[u8], axes: AxisConvention) -> Result<PcdCloud, PcdError> {
    let h = parse_header(bytes)?;
    let cols = match h.data {
        DataKind::Ascii => read_ascii(bytes, &h)?,
        DataKind::Binary => {
            let available = bytes.len() - h.data_offset;
            if available < h.data_size {
                return Err(PcdError::Truncated {
                    offset: h.data_offset,
                    needed: h.data_size,
                    available,
                });
            }
            read_packed(&bytes[h.data_offset..], h.data_offset, &h, false)?
        }
        DataKind::BinaryCompressed => {
            let buf = decompress_section(bytes, &h)?;
            read_packed(&buf, h.data_offset + 8, &h, true)?
        }
    };
    assemble(cols, &h, axes)
}

fn u32_at(bytes: &[u8], at: usize) -> usize {
    let b = [bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]];
    u32::from_le_bytes(b) as usize
}

/// `binary_compressed`: u32 compressed size, u32 uncompressed size, LZF data.
fn decompress_section(bytes: &[u8], h: &Header) -> Result<Vec<u8>, PcdError> {
    let off = h.data_offset;
    let available = bytes.len() - off;
    if available < 8 {
        return Err(PcdError::Truncated {
            offset: off,
            needed: 8,
            available,
        });
    }
    let compressed = u32_at(bytes, off);
    let stated = u32_at(bytes, off + 4);
    if stated != h.data_size {
        return Err(PcdError::UncompressedSize {
            offset: off + 4,
            stated,
            expected: h.data_size,
        });
    }
    let start = off + 8;
    let input = bytes
        .get(start..start.saturating_add(compressed))
        .ok_or(PcdError::Truncated {
            offset: start,
            needed: compressed,
            available: available - 8,
        })?;
    decompress(input, h.data_size, start)
}

/// One little-endian value of `kind`/`size` at `at`, widened to `f64`.
fn value_at(buf: &[u8], at: usize, kind: Kind, size: usize) -> Option<f64> {
    let b = buf.get(at..at.checked_add(size)?)?;
    Some(match (kind, size) {
        (Kind::Float, 4) => f64::from(f32::from_le_bytes(b.try_into().ok()?)),
        (Kind::Float, 8) => f64::from_le_bytes(b.try_into().ok()?),
        (Kind::Uint, 1) => f64::from(b[0]),
        (Kind::Uint, 2) => f64::from(u16::from_le_bytes(b.try_into().ok()?)),
        (Kind::Uint, 4) => f64::from(u32::from_le_bytes(b.try_into().ok()?)),
        (Kind::Uint, 8) => u64::from_le_bytes(b.try_into().ok()?) as f64,
        (Kind::Int, 1) => f64::from(i8::from_le_bytes(b.try_into().ok()?)),
        (Kind::Int, 2) => f64::from(i16::from_le_bytes(b.try_into().ok()?)),
        (Kind::Int, 4) => f64::from(i32::from_le_bytes(b.try_into().ok()?)),
        (Kind::Int, 8) => i64::from_le_bytes(b.try_into().ok()?) as f64,
        _ => return None,
    })
}

/// Reads the used columns of a packed buffer: point after point (`binary`), or field after field
/// (`columnar`, the decompressed `binary_compressed` layout). `base` is the buffer's offset in
/// the file, for errors.
fn read_packed(buf: &[u8], base: usize, h: &Header, columnar: bool) -> Result<Columns, PcdError> {
    let mut cols: Columns = Default::default();
    for f in &h.fields {
        let Some(s) = slot(f.role) else { continue };
        let (start, stride) = if columnar {
            (h.points * f.offset, f.size * f.count)
        } else {
            (f.offset, h.point_size)
        };
        let mut col = Vec::with_capacity(h.points);
        for p in 0..h.points {
            let at = start + p * stride;
            let v = value_at(buf, at, f.kind, f.size).ok_or(PcdError::Truncated {
                offset: base + at,
                needed: f.size,
                available: buf.len().saturating_sub(at),
            })?;
            col.push(v);
        }
        cols[s] = Some(col);
    }
    Ok(cols)
}

/// Parses one `ascii` token of field `f`.
fn parse_token(tok: &str, f: &Field, line: usize) -> Result<f64, PcdError> {
    let v = match (f.kind, f.size) {
        (Kind::Float, 4) => tok.parse::<f32>().ok().map(f64::from),
        (Kind::Float, _) => tok.parse::<f64>().ok(),
        (Kind::Uint, size) => tok
            .parse::<u64>()
            .ok()
            .filter(|&v| size >= 8 || v >> (size * 8) == 0)
            .map(|v| v as f64),
        (Kind::Int, size) => tok
            .parse::<i64>()
            .ok()
            .filter(|&v| size >= 8 || (v >> (size * 8 - 1)) == 0 || (v >> (size * 8 - 1)) == -1)
            .map(|v| v as f64),
    };
    v.ok_or_else(|| PcdError::AsciiValue {
        line,
        field: f.name.clone(),
        value: tok.to_owned(),
        kind: f.kind.letter(),
        size_bits: f.size * 8,
    })
}

/// `ascii`: one point per line, values separated by whitespace, `COUNT` values per field.
fn read_ascii(bytes: &[u8], h: &Header) -> Result<Columns, PcdError> {
    let data = &bytes[h.data_offset..];
    let tokens_per_point: usize = h.fields.iter().map(|f| f.count).sum();
    // (slot, token index, field) for each used field.
    let mut used = Vec::new();
    let mut tok_index = 0;
    for f in &h.fields {
        if let Some(s) = slot(f.role) {
            used.push((s, tok_index, f));
        }
        tok_index += f.count;
    }
    // A point takes at least two bytes per value (digit and separator): bound the reservation by
    // the data actually present, not by a POINTS that may lie.
    let capacity = h.points.min(data.len() / (2 * tokens_per_point) + 1);
    let mut cols: Columns = Default::default();
    for &(s, _, _) in &used {
        cols[s] = Some(Vec::with_capacity(capacity));
    }
    let mut found = 0;
    let mut line = h.data_line;
    for raw in data.split(|&b| b == b'\n') {
        line += 1;
        let text = std::str::from_utf8(raw).map_err(|_| PcdError::AsciiNotText { line })?;
        let text = text.trim();
        if text.is_empty() {
            continue;
        }
        if found == h.points {
            return Err(PcdError::AsciiPointCount {
                line,
                found: found + 1,
                expected: h.points,
            });
        }
        let toks: Vec<&str> = text.split_whitespace().collect();
        if toks.len() != tokens_per_point {
            return Err(PcdError::AsciiValueCount {
                line,
                found: toks.len(),
                expected: tokens_per_point,
            });
        }
        for &(s, i, f) in &used {
            let v = parse_token(toks[i], f, line)?;
            if let Some(col) = cols[s].as_mut() {
                col.push(v);
            }
        }
        found += 1;
    }
    if found != h.points {
        return Err(PcdError::AsciiPointCount {
            line,
            found,
            expected: h.points,
        });
    }
    Ok(cols)
}

fn ring_u16(point: usize, value: f64) -> Result<u16, PcdError> {
    if value.fract() == 0.0 && (0.0..=f64::from(u16::MAX)).contains(&value) {
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "checked just above"
        )]
        Ok(value as u16)
    } else {
        Err(PcdError::RingValue { point, value })
    }
}

/// Drops non-finite points, converts the columns and builds the scan.
fn assemble(mut cols: Columns, h: &Header, axes: AxisConvention) -> Result<PcdCloud, PcdError> {
    let n = h.points;
    let [x, y, z, intensity, ring, time] = &mut cols;
    let (Some(x), Some(y), Some(z)) = (x.take(), y.take(), z.take()) else {
        // The header guarantees x, y and z; an empty cloud otherwise.
        return Err(PcdError::MissingField {
            line: h.data_line,
            field: "x",
        });
    };
    if let Some(t) = time.as_mut() {
        let integer = h
            .fields
            .iter()
            .any(|f| f.role == Role::Time && f.kind != Kind::Float);
        if integer {
            t.iter_mut().for_each(|v| *v *= 1e-9);
        }
    }
    let finite = |c: &Option<Vec<f64>>, p: usize| c.as_ref().is_none_or(|c| c[p].is_finite());
    let mut kept = Vec::with_capacity(n);
    for p in 0..n {
        if x[p].is_finite() && y[p].is_finite() && z[p].is_finite() && finite(intensity, p) && finite(time, p)
        {
            kept.push(p);
        }
    }
    #[expect(
        clippy::cast_possible_truncation,
        reason = "f64 → f32 on purpose: the scan's points are f32"
    )]
    let points: Vec<[f32; 3]> = kept
        .iter()
        .map(|&p| [x[p] as f32, y[p] as f32, z[p] as f32])
        .collect();
    let mut timestamp = None;
    let mut offsets = None;
    #[expect(
        clippy::cast_possible_truncation,
        reason = "f64 → f32 on purpose: time offsets within one sweep, stored as the scan's f32"
    )]
    if let Some(t) = time.as_ref() {
        let absolute = kept.iter().any(|&p| t[p].abs() > ABSOLUTE_TIME_THRESHOLD_S);
        let mut t0 = 0.0;
        if absolute {
            let first = kept
                .iter()
                .copied()
                .min_by(|&a, &b| t[a].total_cmp(&t[b]))
                .unwrap_or(0);
            t0 = t[first];
            timestamp = Some(Timestamp::try_from_secs_f64(t0).map_err(|source| PcdError::Time {
                point: first,
                cause: source,
            })?);
        }
        offsets = Some(kept.iter().map(|&p| (t[p] - t0) as f32).collect::<Vec<f32>>());
    }
    let mut scan = LidarScan::new(timestamp, points, axes)?;
    #[expect(
        clippy::cast_possible_truncation,
        reason = "f64 → f32 on purpose: the scan's intensities are f32"
    )]
    if let Some(i) = intensity.as_ref() {
        scan = scan.with_intensity(kept.iter().map(|&p| i[p] as f32).collect())?;
    }
    if let Some(r) = ring.as_ref() {
        let r = kept
            .iter()
            .map(|&p| ring_u16(p, r[p]))
            .collect::<Result<Vec<u16>, _>>()?;
        scan = scan.with_ring(r)?;
    }
    if let Some(o) = offsets {
        scan = scan.with_time_offset_s(o)?;
    }
    Ok(PcdCloud {
        scan,
        dropped_non_finite: n - kept.len(),
        viewpoint: h.viewpoint,
    })
}
