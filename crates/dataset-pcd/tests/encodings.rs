//! Exact values from PCD files written in the test in all three encodings.

#![expect(
    clippy::cast_possible_truncation,
    reason = "expected values: f64 literals rounded to the scan's f32"
)]

mod common;

use common::{FIELDS, FieldSpec, columns, compressed_section, file, header, lzf_backref, points};
use dataset_pcd::{PcdCloud, parse_pcd};
use spatial::{AxisConvention, Timestamp};

fn parse(bytes: &[u8]) -> PcdCloud {
    parse_pcd(bytes, AxisConvention::Iso8855).expect("valid PCD")
}

fn assert_reference_cloud(cloud: &PcdCloud) {
    let scan = &cloud.scan;
    assert_eq!(cloud.dropped_non_finite, 1);
    assert_eq!(cloud.viewpoint, [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    assert_eq!(scan.axes(), AxisConvention::Iso8855);
    assert_eq!(scan.timestamp(), None);
    assert_eq!(
        scan.points_m(),
        &[[1.5, -2.25, 0.125], [100.0625, 0.0, -1.75], [-3.5, 4.0, 2.0]]
    );
    assert_eq!(scan.intensity(), Some([7.0, 255.0, 128.0].as_slice()));
    assert_eq!(scan.ring(), Some([3, 63, 65535].as_slice()));
    assert_eq!(
        scan.time_offset_s(),
        Some([-0.05_f64 as f32, -0.025_f64 as f32, 0.0125_f64 as f32].as_slice())
    );
}

#[test]
fn binary_exact_values() {
    assert_reference_cloud(&parse(&file(&FIELDS, &points(), 2, "binary")));
}

#[test]
fn ascii_exact_values() {
    let bytes = file(&FIELDS, &points(), 2, "ascii");
    assert!(String::from_utf8_lossy(&bytes).contains("\n0 0 nan 0 nan nan nan nan nan\n"));
    assert_reference_cloud(&parse(&bytes));
}

#[test]
fn binary_compressed_exact_values() {
    assert_reference_cloud(&parse(&file(&FIELDS, &points(), 2, "binary_compressed")));
}

#[test]
fn unorganized_cloud_without_optional_fields() {
    let fields: [FieldSpec; 3] = [("z", 'F', 8, 1), ("y", 'I', 2, 1), ("x", 'U', 4, 1)];
    let pts = vec![
        vec![vec![0.5], vec![-7.0], vec![9.0]],
        vec![vec![-1.0e3], vec![32767.0], vec![0.0]],
    ];
    for data in ["ascii", "binary", "binary_compressed"] {
        let cloud = parse(&file(&fields, &pts, 2, data));
        assert_eq!(cloud.dropped_non_finite, 0, "{data}");
        assert_eq!(
            cloud.scan.points_m(),
            &[[9.0, -7.0, 0.5], [0.0, 32767.0, -1000.0]],
            "{data}"
        );
        assert_eq!(cloud.scan.intensity(), None);
        assert_eq!(cloud.scan.ring(), None);
        assert_eq!(cloud.scan.time_offset_s(), None);
    }
}

/// The overlap copy of LZF: each column is one 4-byte literal, then back-references of
/// distance 4 (longer than the distance, so source and destination overlap), one of them
/// long enough to need the extra length byte.
#[test]
fn binary_compressed_with_overlapping_back_references() {
    let fields: [FieldSpec; 3] = [("x", 'F', 4, 1), ("y", 'F', 4, 1), ("z", 'F', 4, 1)];
    let n = 100;
    let mut stream = Vec::new();
    for v in [1.0f32, 2.0, 3.0] {
        let b = v.to_le_bytes();
        stream.push(3);
        stream.extend_from_slice(&b);
        stream.extend(lzf_backref(264, 4)); // 4 + 264 = 268
        stream.extend(lzf_backref(132, 4)); // 400 = 100 values
    }
    let mut bytes = header(&fields, n, 1, "binary_compressed").into_bytes();
    bytes.extend(compressed_section(&stream, n * 12));
    let cloud = parse(&bytes);
    assert_eq!(cloud.scan.len(), n);
    assert!(cloud.scan.points_m().iter().all(|p| *p == [1.0, 2.0, 3.0]));
    // Same data with literals only.
    let pts = vec![vec![vec![1.0], vec![2.0], vec![3.0]]; n];
    assert_eq!(
        parse(&file(&fields, &pts, n, "binary_compressed")).scan,
        cloud.scan
    );
    assert_eq!(columns(&fields, &pts).len(), n * 12);
}

#[test]
fn time_aliases_units_and_absolute_times() {
    let base = 1_700_000_000.0;
    // `timestamp` F8 in absolute seconds: rebased on the earliest point.
    let fields: [FieldSpec; 4] = [
        ("x", 'F', 4, 1),
        ("y", 'F', 4, 1),
        ("z", 'F', 4, 1),
        ("timestamp", 'F', 8, 1),
    ];
    let pts = vec![
        vec![vec![1.0], vec![0.0], vec![0.0], vec![base + 0.05]],
        vec![vec![2.0], vec![0.0], vec![0.0], vec![base + 0.0]],
    ];
    let cloud = parse(&file(&fields, &pts, 2, "binary"));
    assert_eq!(
        cloud.scan.timestamp(),
        Some(Timestamp::from_nanos(1_700_000_000_000_000_000))
    );
    let off = cloud.scan.time_offset_s().expect("times");
    assert!((off[0] - 0.05).abs() < 1e-6 && off[1] == 0.0, "{off:?}");

    // `t` U4 in nanoseconds (Ouster): offsets in seconds, no scan timestamp.
    let fields: [FieldSpec; 4] = [
        ("t", 'U', 4, 1),
        ("x", 'F', 4, 1),
        ("y", 'F', 4, 1),
        ("z", 'F', 4, 1),
    ];
    let pts = vec![
        vec![vec![0.0], vec![1.0], vec![0.0], vec![0.0]],
        vec![vec![50_000_000.0], vec![2.0], vec![0.0], vec![0.0]],
    ];
    let cloud = parse(&file(&fields, &pts, 2, "binary_compressed"));
    assert_eq!(cloud.scan.timestamp(), None);
    assert_eq!(cloud.scan.time_offset_s(), Some([0.0, 0.05].as_slice()));

    // `time` F4 in seconds.
    let fields: [FieldSpec; 4] = [
        ("x", 'F', 4, 1),
        ("y", 'F', 4, 1),
        ("z", 'F', 4, 1),
        ("time", 'F', 4, 1),
    ];
    let pts = vec![vec![vec![1.0], vec![0.0], vec![0.0], vec![-0.1]]];
    let cloud = parse(&file(&fields, &pts, 1, "ascii"));
    assert_eq!(cloud.scan.time_offset_s(), Some([-0.1f32].as_slice()));
}

#[test]
fn float_ring_and_integer_intensity_convert() {
    let fields: [FieldSpec; 5] = [
        ("ring", 'F', 4, 1),
        ("intensity", 'I', 2, 1),
        ("x", 'F', 4, 1),
        ("y", 'F', 4, 1),
        ("z", 'F', 4, 1),
    ];
    let pts = vec![vec![vec![12.0], vec![-300.0], vec![1.0], vec![2.0], vec![3.0]]];
    let cloud = parse(&file(&fields, &pts, 1, "binary"));
    assert_eq!(cloud.scan.ring(), Some([12].as_slice()));
    assert_eq!(cloud.scan.intensity(), Some([-300.0].as_slice()));
}
