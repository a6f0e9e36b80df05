//! Malformed PCD data gives errors naming the line or byte offset, and never panics.

mod common;

use common::{FIELDS, FieldSpec, columns, compressed_section, file, header, lzf_literals, points};
use dataset_pcd::{LzfProblem, PcdError, parse_pcd};
use proptest::prelude::*;
use spatial::AxisConvention;

fn parse(bytes: &[u8]) -> Result<dataset_pcd::PcdCloud, PcdError> {
    parse_pcd(bytes, AxisConvention::Ssil)
}

fn header_len(data: &str) -> usize {
    header(&FIELDS, 2, 2, data).len()
}

#[test]
fn truncated_binary() {
    let mut bytes = file(&FIELDS, &points(), 2, "binary");
    bytes.pop();
    let need = 4 * (1 + 8 + 4 + 2 + 4 + 4 + 12);
    let err = parse(&bytes).expect_err("truncated");
    assert!(
        matches!(err, PcdError::Truncated { offset, needed, available }
            if offset == header_len("binary") && needed == need && available == need - 1),
        "{err:?}"
    );
    assert!(
        err.to_string()
            .starts_with(&format!("byte {}:", header_len("binary"))),
        "{err}"
    );
}

#[test]
fn truncated_binary_compressed() {
    let full = file(&FIELDS, &points(), 2, "binary_compressed");
    let err = parse(&full[..full.len() - 1]).expect_err("truncated stream");
    assert!(
        matches!(err, PcdError::Truncated { offset, .. } if offset == header_len("binary_compressed") + 8),
        "{err:?}"
    );
    let err = parse(&full[..header_len("binary_compressed") + 5]).expect_err("truncated sizes");
    assert!(
        matches!(err, PcdError::Truncated { offset, needed: 8, available: 5 } if offset == header_len("binary_compressed")),
        "{err:?}"
    );
}

#[test]
fn lying_uncompressed_size() {
    let cols = columns(&FIELDS, &points());
    let stream = lzf_literals(&cols);
    for stated in [cols.len() + 1, cols.len() - 1, u32::MAX as usize] {
        let mut bytes = header(&FIELDS, 2, 2, "binary_compressed").into_bytes();
        let mut section = compressed_section(&stream, 0);
        section[4..8].copy_from_slice(&u32::try_from(stated).expect("u32").to_le_bytes());
        bytes.extend(section);
        let err = parse(&bytes).expect_err("lying size");
        assert!(
            matches!(err, PcdError::UncompressedSize { offset, stated: s, expected }
                if offset == header_len("binary_compressed") + 4 && s == stated && expected == cols.len()),
            "{err:?}"
        );
    }
}

#[test]
fn stream_that_does_not_fill_the_stated_size() {
    let cols = columns(&FIELDS, &points());
    let stream = lzf_literals(&cols[..cols.len() - 3]);
    let mut bytes = header(&FIELDS, 2, 2, "binary_compressed").into_bytes();
    bytes.extend(compressed_section(&stream, cols.len()));
    let err = parse(&bytes).expect_err("short stream");
    assert!(
        matches!(err, PcdError::Lzf { problem: LzfProblem::ShortOutput { produced }, .. } if produced == cols.len() - 3),
        "{err:?}"
    );
    // A back-reference before the start of the output, at the first control byte.
    let mut bytes = header(&FIELDS, 2, 2, "binary_compressed").into_bytes();
    bytes.extend(compressed_section(&[1 << 5, 0], cols.len()));
    let err = parse(&bytes).expect_err("bad reference");
    assert!(
        matches!(err, PcdError::Lzf { offset, problem: LzfProblem::BackReferenceBeforeStart { .. } }
            if offset == header_len("binary_compressed") + 8),
        "{err:?}"
    );
}

#[test]
fn wrong_points_and_unknown_data_kind() {
    let text = header(&FIELDS, 2, 2, "binary").replace("POINTS 4", "POINTS 5");
    let err = parse(text.as_bytes()).expect_err("points");
    assert!(
        matches!(
            err,
            PcdError::PointsMismatch {
                line: 10,
                points: 5,
                width: 2,
                height: 2
            }
        ),
        "{err:?}"
    );
    assert!(err.to_string().starts_with("header line 10:"), "{err}");
    let err = parse(header(&FIELDS, 2, 2, "binary_lz4").as_bytes()).expect_err("kind");
    assert!(
        matches!(err, PcdError::UnknownDataKind { line: 11, ref kind } if kind == "binary_lz4"),
        "{err:?}"
    );
}

#[test]
fn malformed_ascii() {
    let good = String::from_utf8(file(&FIELDS, &points(), 2, "ascii")).expect("text");
    let lines: Vec<&str> = good.lines().collect();
    let data_line = 12; // header is 11 lines
    let err = parse(lines[..lines.len() - 1].join("\n").as_bytes()).expect_err("missing point");
    assert!(
        matches!(
            err,
            PcdError::AsciiPointCount {
                found: 3,
                expected: 4,
                ..
            }
        ),
        "{err:?}"
    );
    let extra = format!("{good}{}\n", lines[data_line - 1]);
    let err = parse(extra.as_bytes()).expect_err("extra point");
    assert!(
        matches!(
            err,
            PcdError::AsciiPointCount {
                line: 16,
                found: 5,
                expected: 4
            }
        ),
        "{err:?}"
    );
    let bad = good.replacen("\n7 ", "\n7x ", 1);
    let err = parse(bad.as_bytes()).expect_err("bad token");
    assert!(
        matches!(err, PcdError::AsciiValue { line: 12, ref field, .. } if field == "intensity"),
        "{err:?}"
    );
    let big = good.replacen("\n7 ", "\n256 ", 1);
    let err = parse(big.as_bytes()).expect_err("U1 out of range");
    assert!(matches!(err, PcdError::AsciiValue { line: 12, .. }), "{err:?}");
    let short = good.replacen(" 0.1 0.2 0.3\n", " 0.1 0.2\n", 1);
    let err = parse(short.as_bytes()).expect_err("missing value");
    assert!(
        matches!(
            err,
            PcdError::AsciiValueCount {
                line: 12,
                found: 8,
                expected: 9
            }
        ),
        "{err:?}"
    );
}

#[test]
fn ring_that_is_not_a_u16() {
    let fields: [FieldSpec; 4] = [
        ("x", 'F', 4, 1),
        ("y", 'F', 4, 1),
        ("z", 'F', 4, 1),
        ("ring", 'F', 4, 1),
    ];
    for ring in [1.5, -1.0, 70_000.0] {
        let pts = vec![
            vec![vec![0.0], vec![0.0], vec![0.0], vec![0.0]],
            vec![vec![1.0], vec![2.0], vec![3.0], vec![ring]],
        ];
        let err = parse(&file(&fields, &pts, 2, "binary")).expect_err("bad ring");
        assert!(
            matches!(err, PcdError::RingValue { point: 1, value } if value == ring),
            "{err:?}"
        );
    }
}

#[test]
fn huge_points_with_little_data_is_an_error_not_an_allocation() {
    let fields: [FieldSpec; 3] = [("x", 'F', 4, 1), ("y", 'F', 4, 1), ("z", 'F', 4, 1)];
    for data in ["ascii", "binary", "binary_compressed"] {
        let mut bytes = header(&fields, 1 << 40, 1 << 8, data).into_bytes();
        bytes.extend(compressed_section(&[0, 0], 12));
        assert!(parse(&bytes).is_err(), "{data}");
    }
}

proptest! {
    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        let _ = parse(&bytes);
    }

    #[test]
    fn random_data_after_a_valid_header_never_panics(
        kind in 0usize..3,
        width in 0usize..6,
        height in 0usize..4,
        data in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        let kind = ["ascii", "binary", "binary_compressed"][kind];
        let mut bytes = header(&FIELDS, width, height, kind).into_bytes();
        bytes.extend(data);
        let _ = parse(&bytes);
    }

    #[test]
    fn corrupted_files_never_panic(
        kind in 0usize..3,
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
    ) {
        let kind = ["ascii", "binary", "binary_compressed"][kind];
        let mut bytes = file(&FIELDS, &points(), 2, kind);
        for (at, b) in edits {
            let i = at % bytes.len();
            bytes[i] = b;
        }
        let _ = parse(&bytes);
    }
}
