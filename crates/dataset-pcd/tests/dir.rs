//! `PcdDir` on a temporary folder.

mod common;

use std::fs;
use std::path::PathBuf;

use common::{FIELDS, file, points};
use dataset_pcd::{PcdDir, PcdError};
use spatial::AxisConvention;

/// A unique folder under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("dataset-pcd-test-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).expect("create temp dir");
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

#[test]
fn lists_in_numeric_order_and_reads() {
    let tmp = TempDir::new("order");
    for name in ["10.pcd", "2.pcd", "0001.pcd"] {
        fs::write(tmp.0.join(name), file(&FIELDS, &points(), 2, "binary")).expect("write");
    }
    fs::write(tmp.0.join("notes.txt"), "ignored").expect("write");
    let dir = PcdDir::open(&tmp.0, AxisConvention::KittiCamera).expect("valid");
    assert_eq!(dir.len(), 3);
    assert!(!dir.is_empty());
    assert_eq!(dir.dir(), tmp.0.as_path());
    assert_eq!(
        (0..4).map(|i| dir.number(i)).collect::<Vec<_>>(),
        [Some(1), Some(2), Some(10), None]
    );
    assert_eq!(dir.path(2), Some(tmp.0.join("10.pcd").as_path()));
    let cloud = dir.read(1).expect("readable");
    assert_eq!(cloud.scan.axes(), AxisConvention::KittiCamera);
    assert_eq!(cloud.scan.len(), 3);
    assert!(matches!(dir.read(3), Err(PcdError::Index { index: 3, len: 3 })));

    let bad = tmp.0.join("10.pcd");
    fs::write(&bad, b"VERSION 0.7\nFIELDS x y z\n").expect("write");
    let err = dir.read(2).expect_err("bad file");
    assert!(
        matches!(&err, PcdError::File { path, cause: source } if path == &bad && matches!(**source, PcdError::NoDataLine { .. })),
        "{err:?}"
    );
    assert!(err.to_string().contains("10.pcd"), "{err}");
}

#[test]
fn bad_names_are_errors() {
    let tmp = TempDir::new("names");
    fs::write(tmp.0.join("1.pcd"), b"").expect("write");
    fs::write(tmp.0.join("01.pcd"), b"").expect("write");
    let err = PcdDir::open(&tmp.0, AxisConvention::Ssil).expect_err("duplicate");
    assert!(matches!(err, PcdError::DuplicateNumber { .. }), "{err:?}");
    let odd = tmp.0.join("scan_a.pcd");
    fs::write(&odd, b"").expect("write");
    let err = PcdDir::open(&tmp.0, AxisConvention::Ssil).expect_err("non-numeric");
    assert!(
        matches!(&err, PcdError::FileName { path } if path == &odd),
        "{err:?}"
    );
    let err = PcdDir::open(&tmp.0.join("missing"), AxisConvention::Ssil).expect_err("no folder");
    assert!(matches!(err, PcdError::Io { .. }), "{err:?}");
}
