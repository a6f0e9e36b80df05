//! `KittiSequence` on tiny trees written to a temporary folder (datasets.md §7 "KITTI").

use std::fs;
use std::path::{Path, PathBuf};

use approx::assert_relative_eq;
use dataset_kitti::{KittiError, KittiSequence};
use nalgebra::Vector3;
use spatial::{AxisConvention, Timestamp};

const CALIB: &str = "P0: 7.188560e+02 0 6.071928e+02 0 0 7.188560e+02 1.852157e+02 0 0 0 1 0
P1: 7.188560e+02 0 6.071928e+02 -3.861448e+02 0 7.188560e+02 1.852157e+02 0 0 0 1 0
P2: 7.188560e+02 0 6.071928e+02 4.538225e+01 0 7.188560e+02 1.852157e+02 -1.130887e-01 0 0 1 3.779761e-03
P3: 7.188560e+02 0 6.071928e+02 -3.372877e+02 0 7.188560e+02 1.852157e+02 2.369057e+00 0 0 1 4.915215e-03
Tr: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27
";

const POINTS: [[f32; 4]; 2] = [[10.5, -1.25, -1.73, 0.25], [3.0e-3, 42.0, 0.5, 1.0]];

/// A unique folder under the system temp dir, removed on drop (also when a test fails).
struct TempTree(PathBuf);

impl TempTree {
    fn new(name: &str) -> Self {
        let root = std::env::temp_dir().join(format!("dataset-kitti-test-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        fs::create_dir_all(&root).expect("create temp dir");
        Self(root)
    }

    fn write(&self, rel: &str, bytes: impl AsRef<[u8]>) -> PathBuf {
        let path = self.0.join(rel);
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent).expect("create dir");
        }
        fs::write(&path, bytes).expect("write file");
        path
    }
}

impl Drop for TempTree {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

fn bin(points: &[[f32; 4]]) -> Vec<u8> {
    points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect()
}

/// `times.txt` with `n` lines 0.1 s apart, and KITTI poses driving straight ahead (+z_cam) 1 m
/// per frame.
fn times_and_poses(n: usize) -> (String, String) {
    let times = (0..n).map(|i| format!("{:e}\n", i as f64 * 0.1)).collect();
    let poses = (0..n).map(|i| format!("1 0 0 0 0 1 0 0 0 0 1 {i}\n")).collect();
    (times, poses)
}

/// A sequence of `n` scans under `seq` (relative to the tree), each scan holding `POINTS`.
fn write_sequence(tree: &TempTree, seq: &str, n: usize) {
    for i in 0..n {
        tree.write(&format!("{seq}/velodyne/{i:06}.bin"), bin(&POINTS));
    }
    let (times, _) = times_and_poses(n);
    tree.write(&format!("{seq}/calib.txt"), CALIB);
    tree.write(&format!("{seq}/times.txt"), times);
}

#[test]
fn official_layout_reads_scans_times_and_ground_truth() {
    let tree = TempTree::new("official");
    write_sequence(&tree, "dataset/sequences/00", 3);
    tree.write("dataset/poses/00.txt", times_and_poses(3).1);
    // Another sequence's poses must not be picked up.
    tree.write("dataset/poses/01.txt", times_and_poses(5).1);
    let dir = tree.0.join("dataset/sequences/00");
    let seq = KittiSequence::open(&dir).expect("valid sequence");
    assert_eq!(seq.len(), 3);
    assert!(!seq.is_empty());
    assert_eq!(seq.dir(), dir.as_path());
    assert_eq!(seq.poses_path(), Some(dir.join("../../poses/00.txt").as_path()));
    assert_eq!(seq.times()[2], Timestamp::from_nanos(200_000_000));

    let scan = seq.read_scan(1).expect("scan 1");
    assert_eq!(scan.timestamp(), Some(Timestamp::from_nanos(100_000_000)));
    assert_eq!(scan.axes(), AxisConvention::Iso8855);
    assert_eq!(scan.points_m(), &[[10.5, -1.25, -1.73], [3.0e-3, 42.0, 0.5]]);
    assert_eq!(scan.intensity(), Some([0.25, 1.0].as_slice()));
    assert!(matches!(
        seq.read_scan(3),
        Err(KittiError::ScanIndex { index: 3, len: 3 })
    ));

    let cam = seq.ground_truth_cam0().expect("ground truth");
    assert_relative_eq!(cam.poses()[2].translation.vector, Vector3::new(0.0, 0.0, 2.0));
    // Straight ahead along z_cam is +x (forward) in the velodyne's ISO axes, with no rotation.
    let velo = seq.ground_truth_velo().expect("ground truth");
    assert_eq!(velo.timestamps(), Some(seq.times()));
    for (i, pose) in velo.poses().iter().enumerate() {
        assert_relative_eq!(
            pose.translation.vector,
            Vector3::new(i as f64, 0.0, 0.0),
            epsilon = 1e-9
        );
        assert_relative_eq!(pose.rotation.angle(), 0.0, epsilon = 1e-9);
    }
    // Forward in ISO axes is forward (+Y) in SSIL axes.
    let ssil = velo.convert_axes(AxisConvention::Iso8855, AxisConvention::Ssil);
    assert_relative_eq!(
        ssil.relative(0, 2).translation.vector,
        Vector3::new(0.0, 2.0, 0.0),
        epsilon = 1e-9
    );
}

#[test]
fn flat_layout_with_and_without_poses() {
    let tree = TempTree::new("flat");
    write_sequence(&tree, "seq", 2);
    let dir = tree.0.join("seq");
    let seq = KittiSequence::open(&dir).expect("valid");
    assert!(seq.ground_truth_cam0().is_none());
    assert!(seq.ground_truth_velo().is_none());
    assert_eq!(seq.scan_path(1), Some(dir.join("velodyne/000001.bin").as_path()));
    assert_eq!(seq.scan_path(2), None);
    assert_eq!(seq.calib().projections[3].map(|p| p[(1, 3)]), Some(2.369057));

    tree.write("seq/poses.txt", times_and_poses(2).1);
    let seq = KittiSequence::open(&dir).expect("valid");
    assert_eq!(seq.poses_path(), Some(dir.join("poses.txt").as_path()));
    assert_eq!(seq.ground_truth_velo().map(|t| t.len()), Some(2));
}

#[test]
fn bad_bin_size_names_the_file() {
    let tree = TempTree::new("binsize");
    write_sequence(&tree, "s", 2);
    let mut bytes = bin(&POINTS);
    bytes.truncate(30);
    let bad = tree.write("s/velodyne/000001.bin", bytes);
    let seq = KittiSequence::open(&tree.0.join("s")).expect("listing does not read scans");
    assert!(seq.read_scan(0).is_ok());
    let err = seq.read_scan(1).expect_err("bad size");
    match &err {
        KittiError::File { path, cause: source } => {
            assert_eq!(path, &bad);
            assert!(matches!(**source, KittiError::BinSize { size: 30 }));
        }
        other => panic!("unexpected error {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("000001.bin") && msg.contains("30 bytes"), "{msg}");
}

#[test]
fn bad_lines_name_the_file_and_line() {
    let tree = TempTree::new("lines");
    write_sequence(&tree, "s", 2);
    let dir = tree.0.join("s");

    let calib = tree.write("s/calib.txt", CALIB.replace("Tr: 0 -1 0 0 ", "Tr: 0 -1 0 "));
    let err = KittiSequence::open(&dir).expect_err("short Tr");
    assert!(
        matches!(&err, KittiError::File { path, cause: source }
            if path == &calib && matches!(**source, KittiError::CalibLine { line: 5, .. })),
        "{err:?}"
    );
    assert!(err.to_string().contains("calib.txt: line 5"), "{err}");

    tree.write(
        "s/calib.txt",
        CALIB.lines().take(4).collect::<Vec<_>>().join("\n"),
    );
    let err = KittiSequence::open(&dir).expect_err("no Tr");
    assert!(
        matches!(&err, KittiError::File { cause: source, .. } if matches!(**source, KittiError::MissingTr))
    );

    tree.write("s/calib.txt", CALIB);
    let times = tree.write("s/times.txt", "0.0\nzero\n");
    let err = KittiSequence::open(&dir).expect_err("bad time");
    assert!(
        matches!(&err, KittiError::File { path, cause: source }
            if path == &times && matches!(&**source, KittiError::Text(e) if e.line == 2)),
        "{err:?}"
    );

    tree.write("s/times.txt", "0.0\n");
    let err = KittiSequence::open(&dir).expect_err("one time for two scans");
    assert!(
        matches!(
            err,
            KittiError::LineCount {
                lines: 1,
                scans: 2,
                ..
            }
        ),
        "{err:?}"
    );

    tree.write("s/times.txt", times_and_poses(2).0);
    let poses = tree.write("s/poses.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n");
    let err = KittiSequence::open(&dir).expect_err("short pose");
    assert!(
        matches!(&err, KittiError::File { path, cause: source }
            if path == &poses && matches!(&**source, KittiError::Text(e) if e.line == 2)),
        "{err:?}"
    );
    tree.write("s/poses.txt", times_and_poses(3).1);
    let err = KittiSequence::open(&dir).expect_err("three poses for two scans");
    assert!(
        matches!(
            err,
            KittiError::LineCount {
                lines: 3,
                scans: 2,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn scan_names_must_be_numbers_without_gaps() {
    let tree = TempTree::new("names");
    write_sequence(&tree, "s", 2);
    let dir = tree.0.join("s");
    tree.write("s/velodyne/README.txt", "not a scan, ignored");
    assert_eq!(KittiSequence::open(&dir).map(|s| s.len()).ok(), Some(2));

    let odd = tree.write("s/velodyne/scan_a.bin", bin(&POINTS));
    let err = KittiSequence::open(&dir).expect_err("non-numeric name");
    assert!(
        matches!(&err, KittiError::ScanName { path } if path == &odd),
        "{err:?}"
    );
    fs::remove_file(&odd).expect("remove");

    tree.write("s/velodyne/000003.bin", bin(&POINTS));
    let err = KittiSequence::open(&dir).expect_err("gap");
    assert!(matches!(err, KittiError::MissingScan { index: 2, .. }), "{err:?}");
    assert!(err.to_string().contains("scan 2 is missing"), "{err}");
    fs::remove_file(dir.join("velodyne/000003.bin")).expect("remove");

    tree.write("s/velodyne/1.bin", bin(&POINTS));
    let err = KittiSequence::open(&dir).expect_err("duplicate");
    assert!(matches!(err, KittiError::DuplicateScan { .. }), "{err:?}");
}

#[test]
fn missing_parts_are_errors() {
    let tree = TempTree::new("missing");
    let err = KittiSequence::open(&tree.0).expect_err("empty folder");
    assert!(
        matches!(&err, KittiError::Missing { path } if path.ends_with("velodyne")),
        "{err:?}"
    );
    write_sequence(&tree, ".", 1);
    fs::remove_file(tree.0.join("times.txt")).expect("remove");
    let err = KittiSequence::open(&tree.0).expect_err("no times");
    assert!(
        matches!(&err, KittiError::Missing { path } if path.ends_with("times.txt")),
        "{err:?}"
    );
    assert!(KittiSequence::open(Path::new("/nonexistent/kitti/seq")).is_err());
}
