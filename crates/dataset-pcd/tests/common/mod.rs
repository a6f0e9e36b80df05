//! A tiny PCD writer for the tests: header, `ascii`, `binary` and `binary_compressed` (with an
//! LZF "compressor" that only emits literal runs).

#![allow(dead_code)]
#![expect(
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "fixtures encode known test values into each PCD field type"
)]

/// A field: name, TYPE letter, SIZE, COUNT.
pub type FieldSpec = (&'static str, char, usize, usize);

/// `intensity t x ring y z normal`: mixed sizes, a non-standard order and a COUNT 3 field.
pub const FIELDS: [FieldSpec; 7] = [
    ("intensity", 'U', 1, 1),
    ("t", 'F', 8, 1),
    ("x", 'F', 4, 1),
    ("ring", 'U', 2, 1),
    ("y", 'F', 4, 1),
    ("z", 'F', 4, 1),
    ("normal", 'F', 4, 3),
];

/// Four points (2 × 2, organized), the third one NaN padding. Values per field, COUNT each.
pub fn points() -> Vec<Vec<Vec<f64>>> {
    let nan = f64::NAN;
    vec![
        vec![
            vec![7.0],
            vec![-0.05],
            vec![1.5],
            vec![3.0],
            vec![-2.25],
            vec![0.125],
            vec![0.1, 0.2, 0.3],
        ],
        vec![
            vec![255.0],
            vec![-0.025],
            vec![100.0625],
            vec![63.0],
            vec![0.0],
            vec![-1.75],
            vec![1.0, 0.0, 0.0],
        ],
        vec![
            vec![0.0],
            vec![0.0],
            vec![nan],
            vec![0.0],
            vec![nan],
            vec![nan],
            vec![nan, nan, nan],
        ],
        vec![
            vec![128.0],
            vec![0.0125],
            vec![-3.5],
            vec![65535.0],
            vec![4.0],
            vec![2.0],
            vec![0.0, 0.0, -1.0],
        ],
    ]
}

/// The header text for `fields`, ending with the `DATA` line.
pub fn header(fields: &[FieldSpec], width: usize, height: usize, data: &str) -> String {
    let col = |f: &dyn Fn(&FieldSpec) -> String| fields.iter().map(f).collect::<Vec<_>>().join(" ");
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA {data}\n",
        col(&|f| f.0.to_owned()),
        col(&|f| f.2.to_string()),
        col(&|f| f.1.to_string()),
        col(&|f| f.3.to_string()),
        width * height,
    )
}

/// One value as little-endian bytes of its TYPE/SIZE.
pub fn encode_value(kind: char, size: usize, v: f64) -> Vec<u8> {
    match (kind, size) {
        ('F', 4) => (v as f32).to_le_bytes().to_vec(),
        ('F', 8) => v.to_le_bytes().to_vec(),
        ('U', 1) => vec![v as u8],
        ('U', 2) => (v as u16).to_le_bytes().to_vec(),
        ('U', 4) => (v as u32).to_le_bytes().to_vec(),
        ('U', 8) => (v as u64).to_le_bytes().to_vec(),
        ('I', 1) => (v as i8).to_le_bytes().to_vec(),
        ('I', 2) => (v as i16).to_le_bytes().to_vec(),
        ('I', 4) => (v as i32).to_le_bytes().to_vec(),
        ('I', 8) => (v as i64).to_le_bytes().to_vec(),
        other => panic!("no such PCD type {other:?}"),
    }
}

/// Row-major packed data: point after point.
pub fn rows(fields: &[FieldSpec], points: &[Vec<Vec<f64>>]) -> Vec<u8> {
    let mut out = Vec::new();
    for p in points {
        for (f, vals) in fields.iter().zip(p) {
            for &v in vals {
                out.extend(encode_value(f.1, f.2, v));
            }
        }
    }
    out
}

/// Column-major packed data (the uncompressed `binary_compressed` layout): field after field.
pub fn columns(fields: &[FieldSpec], points: &[Vec<Vec<f64>>]) -> Vec<u8> {
    let mut out = Vec::new();
    for (i, f) in fields.iter().enumerate() {
        for p in points {
            for &v in &p[i] {
                out.extend(encode_value(f.1, f.2, v));
            }
        }
    }
    out
}

/// An LZF stream of literal runs only (at most 32 bytes each).
pub fn lzf_literals(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 32 + 1);
    for chunk in data.chunks(32) {
        out.push(u8::try_from(chunk.len() - 1).expect("a chunk has 1..=32 bytes"));
        out.extend_from_slice(chunk);
    }
    out
}

/// An LZF back-reference copying `len` (3..=264) bytes from `distance` (1..=8192) bytes back.
pub fn lzf_backref(len: usize, distance: usize) -> Vec<u8> {
    assert!((3..=264).contains(&len) && (1..=8192).contains(&distance));
    let (l, d) = (len - 2, distance - 1);
    let high = u8::try_from(d >> 8).expect("< 32");
    let low = u8::try_from(d & 0xff).expect("< 256");
    if l < 7 {
        vec![(u8::try_from(l).expect("< 7") << 5) | high, low]
    } else {
        vec![(7 << 5) | high, u8::try_from(l - 7).expect("< 256"), low]
    }
}

/// `binary_compressed` section: compressed size, uncompressed size, the stream.
pub fn compressed_section(stream: &[u8], uncompressed: usize) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend(u32::try_from(stream.len()).expect("small").to_le_bytes());
    out.extend(u32::try_from(uncompressed).expect("small").to_le_bytes());
    out.extend_from_slice(stream);
    out
}

/// A whole file in `data` encoding (`ascii`, `binary` or `binary_compressed`).
pub fn file(fields: &[FieldSpec], points: &[Vec<Vec<f64>>], width: usize, data: &str) -> Vec<u8> {
    let height = points.len() / width;
    let mut out = header(fields, width, height, data).into_bytes();
    match data {
        "ascii" => {
            for p in points {
                let vals: Vec<String> = fields
                    .iter()
                    .zip(p)
                    .flat_map(|(f, vals)| {
                        vals.iter().map(move |&v| {
                            if v.is_nan() {
                                "nan".to_owned()
                            } else if f.1 == 'F' && f.2 == 4 {
                                format!("{}", v as f32)
                            } else {
                                format!("{v}")
                            }
                        })
                    })
                    .collect();
                out.extend(vals.join(" ").into_bytes());
                out.push(b'\n');
            }
        }
        "binary" => out.extend(rows(fields, points)),
        "binary_compressed" => {
            let cols = columns(fields, points);
            out.extend(compressed_section(&lzf_literals(&cols), cols.len()));
        }
        other => panic!("no such DATA kind {other}"),
    }
    out
}
