//! One function per parser under fuzzing: it feeds the bytes to the parser and must return
//! without panicking, whatever the bytes (errors are fine). Shared, through `#[path]`, by the
//! cargo-fuzz targets in `fuzz/fuzz_targets/` and by the stable regression test that replays
//! every input kept under `fuzz/regressions/<target>/` (`crates/pipeline/tests/fuzz_regressions.rs`).

use std::path::Path;

use dataset::DrivingDataset as _;
use spatial::AxisConvention;

/// A target: bytes in, no panic.
pub type Target = fn(&[u8]);

/// Every target, by name (the file names in `fuzz/fuzz_targets/`).
pub const TARGETS: [(&str, Target); 8] = [
    ("kitti_bin", kitti_bin),
    ("pcd", pcd),
    ("nuscenes_pcd_bin", nuscenes_pcd_bin),
    ("nuscenes_tables", nuscenes_tables),
    ("a2d2_npz", a2d2_npz),
    ("a2d2_json", a2d2_json),
    ("cdr_point_cloud2", cdr_point_cloud2),
    ("mcap_bag", mcap_bag),
];

/// KITTI velodyne `.bin` (float32 × 4 per point).
pub fn kitti_bin(data: &[u8]) {
    let _ = dataset_kitti::parse_velodyne_bin(data);
}

/// PCD v0.7 (ascii, binary, binary_compressed).
pub fn pcd(data: &[u8]) {
    let _ = dataset_pcd::parse_pcd(data, AxisConvention::Iso8855);
}

/// nuScenes LIDAR_TOP `.pcd.bin` (float32 × 5 per point).
pub fn nuscenes_pcd_bin(data: &[u8]) {
    let _ = dataset_nuscenes::parse_pcd_bin(data);
}

/// The nuScenes JSON tables: the input is one table (chosen by its first byte), the others
/// empty arrays.
pub fn nuscenes_tables(data: &[u8]) {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    let mut t = ["[]"; 7];
    t[usize::from(which) % 7] = text;
    let texts = dataset_nuscenes::TableTexts {
        scene: t[0],
        sample: t[1],
        sample_data: t[2],
        ego_pose: t[3],
        calibrated_sensor: t[4],
        sensor: t[5],
        log: t[6],
    };
    let _ = dataset_nuscenes::NuscenesTables::parse(&texts, Path::new("fuzz"));
}

/// A2D2 lidar `.npz` (zip of `.npy` members, both key sets).
pub fn a2d2_npz(data: &[u8]) {
    let _ = dataset_a2d2::parse_npz(data);
}

/// A2D2 JSON: bus signals, `cams_lidars.json` or a camera sidecar (by the first byte).
pub fn a2d2_json(data: &[u8]) {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(rest) else {
        return;
    };
    match which % 3 {
        0 => {
            let _ = dataset_a2d2::parse_bus_signals(text);
        }
        1 => {
            let _ = dataset_a2d2::parse_cams_lidars(text);
        }
        _ => {
            let _ = dataset_a2d2::parse_camera_frame(text);
        }
    }
}

/// A CDR `sensor_msgs/msg/PointCloud2` and its decoding into a scan.
pub fn cdr_point_cloud2(data: &[u8]) {
    use dataset_mcap::RosMessage as _;
    if let Ok(cloud) = dataset_mcap::PointCloud2::from_cdr(data) {
        let _ = dataset_mcap::scan_from_cloud(
            &cloud,
            &dataset_mcap::CloudFields::default(),
            AxisConvention::Iso8855,
        );
    }
}

/// A whole MCAP file read as a ROS 2 bag (its first few frames decoded).
pub fn mcap_bag(data: &[u8]) {
    let Ok(ds) = dataset_mcap::McapDataset::from_bytes(
        vec![("fuzz.mcap".into(), data.to_vec())],
        dataset_mcap::ReaderConfig::ssil(),
    ) else {
        return;
    };
    for (s, scene) in ds.scenes().iter().enumerate() {
        for i in 0..scene.frames.min(4) {
            let _ = ds.frame(s, i);
        }
    }
}
