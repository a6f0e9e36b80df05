//! The PCD header: from `VERSION` to the `DATA` line.

use crate::PcdError;

/// A field's numeric type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// `I`: signed integer.
    Int,
    /// `U`: unsigned integer.
    Uint,
    /// `F`: IEEE float.
    Float,
}

impl Kind {
    pub(crate) fn letter(self) -> char {
        match self {
            Self::Int => 'I',
            Self::Uint => 'U',
            Self::Float => 'F',
        }
    }
}

/// What this reader does with a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    X,
    Y,
    Z,
    Intensity,
    Ring,
    Time,
    Skip,
}

impl Role {
    fn of(name: &str) -> Self {
        match name {
            "x" => Self::X,
            "y" => Self::Y,
            "z" => Self::Z,
            "intensity" => Self::Intensity,
            "ring" => Self::Ring,
            "t" | "time" | "timestamp" => Self::Time,
            _ => Self::Skip,
        }
    }
}

/// One field of a point.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Field {
    pub name: String,
    pub kind: Kind,
    /// Bytes per value: 1, 2, 4 or 8.
    pub size: usize,
    /// Values per point.
    pub count: usize,
    pub role: Role,
    /// Byte offset of the field inside a packed point.
    pub offset: usize,
}

/// How the data after the header is laid out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum DataKind {
    Ascii,
    Binary,
    BinaryCompressed,
}

/// A parsed and checked header.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Header {
    pub fields: Vec<Field>,
    pub points: usize,
    pub viewpoint: [f64; 7],
    pub data: DataKind,
    /// Bytes per packed point (sum of SIZE × COUNT).
    pub point_size: usize,
    /// `points × point_size`.
    pub data_size: usize,
    /// Byte offset of the first data byte.
    pub data_offset: usize,
    /// 1-based line number of the `DATA` line.
    pub data_line: usize,
}

/// The value tokens of one header line, with its number.
#[derive(Debug, Default)]
struct Entry<'a> {
    line: usize,
    values: Vec<&'a str>,
}

#[derive(Debug, Default)]
struct Raw<'a> {
    version: Option<Entry<'a>>,
    fields: Option<Entry<'a>>,
    size: Option<Entry<'a>>,
    kind: Option<Entry<'a>>,
    count: Option<Entry<'a>>,
    width: Option<Entry<'a>>,
    height: Option<Entry<'a>>,
    viewpoint: Option<Entry<'a>>,
    points: Option<Entry<'a>>,
}

fn bad(line: usize, key: &'static str, value: &str, expected: &'static str) -> PcdError {
    PcdError::BadValue {
        line,
        key,
        value: value.to_owned(),
        expected,
    }
}

fn required<'e, 'a>(
    e: &'e Option<Entry<'a>>,
    key: &'static str,
    data_line: usize,
) -> Result<&'e Entry<'a>, PcdError> {
    e.as_ref().ok_or(PcdError::MissingKey { line: data_line, key })
}

/// The single value of `e`, parsed as a non-negative integer.
fn one_usize(e: &Entry<'_>, key: &'static str) -> Result<usize, PcdError> {
    match e.values.as_slice() {
        [v] => v
            .parse()
            .map_err(|_| bad(e.line, key, v, "a non-negative integer")),
        other => Err(bad(e.line, key, &other.join(" "), "one non-negative integer")),
    }
}

/// The values of `e`, one per field, each parsed by `parse`.
fn per_field<T>(
    e: &Entry<'_>,
    key: &'static str,
    n_fields: usize,
    mut parse: impl FnMut(&str) -> Option<T>,
    expected: &'static str,
) -> Result<Vec<T>, PcdError> {
    if e.values.len() != n_fields {
        return Err(PcdError::LengthMismatch {
            line: e.line,
            key,
            found: e.values.len(),
            expected: n_fields,
        });
    }
    e.values
        .iter()
        .map(|v| parse(v).ok_or_else(|| bad(e.line, key, v, expected)))
        .collect()
}

/// Stores the values of a header line, rejecting a keyword given twice.
fn store<'a>(
    slot: &mut Option<Entry<'a>>,
    key: &'static str,
    line: usize,
    values: Vec<&'a str>,
) -> Result<(), PcdError> {
    if slot.is_some() {
        return Err(PcdError::DuplicateKey { line, key });
    }
    *slot = Some(Entry { line, values });
    Ok(())
}

/// Parses the header of `bytes`. Lines starting with `#` and blank lines are skipped; keywords may
/// come in any order but each only once, and `DATA` ends the header.
pub(crate) fn parse_header(bytes: &[u8]) -> Result<Header, PcdError> {
    let mut raw = Raw::default();
    let mut pos = 0;
    let mut line = 0;
    loop {
        if pos >= bytes.len() {
            return Err(PcdError::NoDataLine { line });
        }
        let rest = &bytes[pos..];
        let len = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        line += 1;
        let next = (pos + len + 1).min(bytes.len());
        let text = std::str::from_utf8(&rest[..len]).map_err(|_| PcdError::HeaderNotText { line })?;
        pos = next;
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut tokens = text.split_whitespace();
        let key = tokens.next().unwrap_or("");
        let values: Vec<&str> = tokens.collect();
        match key {
            "VERSION" => store(&mut raw.version, "VERSION", line, values)?,
            "FIELDS" => store(&mut raw.fields, "FIELDS", line, values)?,
            "SIZE" => store(&mut raw.size, "SIZE", line, values)?,
            "TYPE" => store(&mut raw.kind, "TYPE", line, values)?,
            "COUNT" => store(&mut raw.count, "COUNT", line, values)?,
            "WIDTH" => store(&mut raw.width, "WIDTH", line, values)?,
            "HEIGHT" => store(&mut raw.height, "HEIGHT", line, values)?,
            "VIEWPOINT" => store(&mut raw.viewpoint, "VIEWPOINT", line, values)?,
            "POINTS" => store(&mut raw.points, "POINTS", line, values)?,
            "DATA" => {
                let data = match values.as_slice() {
                    ["ascii"] => DataKind::Ascii,
                    ["binary"] => DataKind::Binary,
                    ["binary_compressed"] => DataKind::BinaryCompressed,
                    other => {
                        return Err(PcdError::UnknownDataKind {
                            line,
                            kind: other.join(" "),
                        });
                    }
                };
                return finish(&raw, data, line, next);
            }
            other => {
                return Err(PcdError::UnknownKey {
                    line,
                    key: other.to_owned(),
                });
            }
        }
    }
}

fn parse_kind(s: &str) -> Option<Kind> {
    match s {
        "I" => Some(Kind::Int),
        "U" => Some(Kind::Uint),
        "F" => Some(Kind::Float),
        _ => None,
    }
}

/// Checks the collected header lines and lays out the fields.
fn finish(raw: &Raw<'_>, data: DataKind, data_line: usize, data_offset: usize) -> Result<Header, PcdError> {
    let version = required(&raw.version, "VERSION", data_line)?;
    if !matches!(version.values.as_slice(), ["0.7" | ".7"]) {
        return Err(PcdError::UnsupportedVersion {
            line: version.line,
            version: version.values.join(" "),
        });
    }
    let names = required(&raw.fields, "FIELDS", data_line)?;
    let n = names.values.len();
    let sizes_e = required(&raw.size, "SIZE", data_line)?;
    let sizes = per_field(sizes_e, "SIZE", n, |s| s.parse::<usize>().ok(), "a size in bytes")?;
    let kinds_e = required(&raw.kind, "TYPE", data_line)?;
    let kinds = per_field(kinds_e, "TYPE", n, parse_kind, "I, U or F")?;
    let counts = match &raw.count {
        Some(e) => per_field(
            e,
            "COUNT",
            n,
            |s| s.parse::<usize>().ok().filter(|&c| c > 0),
            "a positive integer",
        )?,
        None => vec![1; n],
    };
    let count_line = raw.count.as_ref().map_or(names.line, |e| e.line);

    let mut fields = Vec::with_capacity(n);
    let mut offset = 0usize;
    for (i, name) in names.values.iter().enumerate() {
        let (kind, size, count) = (kinds[i], sizes[i], counts[i]);
        let ok = match kind {
            Kind::Float => matches!(size, 4 | 8),
            Kind::Int | Kind::Uint => matches!(size, 1 | 2 | 4 | 8),
        };
        if !ok {
            return Err(PcdError::BadTypeSize {
                line: kinds_e.line,
                field: (*name).to_owned(),
                kind: kind.letter().to_string(),
                size,
            });
        }
        let role = Role::of(name);
        if role != Role::Skip {
            if count != 1 {
                return Err(PcdError::FieldCount {
                    line: count_line,
                    field: (*name).to_owned(),
                    count,
                });
            }
            if fields.iter().any(|f: &Field| f.role == role) {
                return Err(PcdError::DuplicateField {
                    line: names.line,
                    field: (*name).to_owned(),
                });
            }
        }
        fields.push(Field {
            name: (*name).to_owned(),
            kind,
            size,
            count,
            role,
            offset,
        });
        offset = size
            .checked_mul(count)
            .and_then(|b| offset.checked_add(b))
            .ok_or(PcdError::TooLarge { line: data_line })?;
    }
    for (role, field) in [(Role::X, "x"), (Role::Y, "y"), (Role::Z, "z")] {
        if !fields.iter().any(|f| f.role == role) {
            return Err(PcdError::MissingField {
                line: names.line,
                field,
            });
        }
    }

    let width = one_usize(required(&raw.width, "WIDTH", data_line)?, "WIDTH")?;
    let height = one_usize(required(&raw.height, "HEIGHT", data_line)?, "HEIGHT")?;
    let points_e = required(&raw.points, "POINTS", data_line)?;
    let points = one_usize(points_e, "POINTS")?;
    if width.checked_mul(height) != Some(points) {
        return Err(PcdError::PointsMismatch {
            line: points_e.line,
            points,
            width,
            height,
        });
    }
    let viewpoint = match &raw.viewpoint {
        None => [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        Some(e) => {
            let v = e
                .values
                .iter()
                .map(|s| s.parse::<f64>().ok().filter(|x| x.is_finite()))
                .collect::<Option<Vec<f64>>>();
            match v.as_deref() {
                Some(&[a, b, c, d, e2, f, g]) => [a, b, c, d, e2, f, g],
                _ => return Err(bad(e.line, "VIEWPOINT", &e.values.join(" "), "7 finite numbers")),
            }
        }
    };
    let data_size = points
        .checked_mul(offset)
        .ok_or(PcdError::TooLarge { line: data_line })?;
    Ok(Header {
        fields,
        points,
        viewpoint,
        data,
        point_size: offset,
        data_size,
        data_offset,
        data_line,
    })
}

#[cfg(test)]
mod tests;
