//! `A2d2Dataset` on tiny trees written to a temporary folder (datasets.md §7 "A2D2"), and the
//! split lists in `datasets/a2d2/`.

mod common;

use std::fs;
use std::path::Path;

use approx::assert_relative_eq;
use common::*;
use dataset::{DrivingDataset, IndexError, Instruction};
use dataset_a2d2::{A2d2Config, A2d2Dataset, A2d2Error, ConfigReason, parse_cams_lidars};
use nalgebra::Point3;
use spatial::{AxisConvention, Pose, Timestamp};

fn standard(name: &str) -> TempTree {
    let tree = TempTree::new(name);
    write_a2d2(&tree);
    tree
}

fn open(tree: &TempTree, config: A2d2Config) -> A2d2Dataset {
    A2d2Dataset::open(&tree.0, config).expect("valid dataset")
}

fn has(warnings: &[String], needle: &str) -> bool {
    warnings.iter().any(|w| w.contains(needle))
}

#[test]
fn drives_come_in_name_order() {
    let tree = standard("order");
    let ds = open(&tree, A2d2Config::new());
    assert_eq!(ds.kind(), "a2d2");
    let scenes: Vec<_> = ds.scenes().iter().map(|s| (s.name.as_str(), s.frames)).collect();
    assert_eq!(scenes, [(GAIMERSHEIM, 3), (MUNICH, 1), (INGOLSTADT, 1)]);
    // The folder `camera_lidar/` itself works as the root too.
    let inner = A2d2Dataset::open(&tree.path("camera_lidar"), A2d2Config::new()).expect("valid");
    assert_eq!(inner.scenes().len(), 3);
}

#[test]
fn points_go_from_the_camera_view_to_the_ssil_vehicle_frame() {
    let tree = standard("points");
    let ds = open(&tree, A2d2Config::new());
    let frame = ds.frame(0, 0).expect("frame");
    let without = ds.frame_without_camera(0, 0).expect("frame");
    assert!(frame.camera.is_some() && without.camera.is_none());
    assert_eq!(
        without,
        dataset::Frame {
            camera: None,
            ..frame.clone()
        }
    );
    assert_eq!(frame.vehicle_from_lidar, Some(Pose::identity()));
    let lidar = frame.lidar.expect("lidar");
    assert_eq!(lidar.axes(), AxisConvention::Ssil);
    // View (10, 1, 0) → vehicle (11.7, 1, 1.3) → S (−1, 11.7, 1.3); the invalid point is gone.
    assert_eq!(lidar.len(), 2);
    assert_relative_eq!(lidar.points_m()[0][0], -1.0, epsilon = 1e-6);
    assert_relative_eq!(lidar.points_m()[0][1], 11.7, epsilon = 1e-6);
    assert_relative_eq!(lidar.points_m()[0][2], 1.3, epsilon = 1e-6);
    assert_relative_eq!(lidar.points_m()[1][1], 8.7, epsilon = 1e-6);
    assert_relative_eq!(lidar.points_m()[1][2], 0.3, epsilon = 1e-6);
    assert_eq!(lidar.intensity(), Some([10.0, 30.0].as_slice()));
    // rectime is on the camera's clock: 50 ms and 48 ms before cam_tstamp.
    let dt = lidar.time_offset_s().expect("times");
    assert_relative_eq!(dt[0], -0.050, epsilon = 1e-7);
    assert_relative_eq!(dt[1], -0.048, epsilon = 1e-7);
    let cloud = ds.cloud(0, 0).expect("cloud");
    assert_eq!((cloud.dropped_invalid, cloud.dropped_by_lidar), (1, 0));
}

#[test]
fn the_semantic_key_set_is_read_too() {
    let tree = standard("semantic");
    let ds = open(&tree, A2d2Config::new());
    let lidar = ds.frame(0, 1).expect("frame").lidar.expect("lidar");
    assert_eq!(lidar.len(), 1);
    assert_relative_eq!(lidar.points_m()[0][1], 3.7, epsilon = 1e-6);
    assert_eq!(lidar.intensity(), Some([7.0].as_slice()));
    assert_eq!(lidar.time_offset_s(), None, "the semantic set has no rectime");
}

#[test]
fn a_rotated_camera_view_rotates_its_points() {
    let tree = standard("rotated");
    let ds = open(
        &tree,
        A2d2Config {
            camera: "side_left".to_owned(),
            ..A2d2Config::new()
        },
    );
    // side_left is yawed +90° at (0.5, 0.9, 1.2): view (2, 0, 0) → vehicle (0.5, 2.9, 1.2)
    // → S (−2.9, 0.5, 1.2).
    let lidar = ds.frame(0, 0).expect("frame").lidar.expect("lidar");
    let p = lidar.points_m()[0];
    assert_relative_eq!(
        Point3::new(p[0], p[1], p[2]),
        Point3::new(-2.9, 0.5, 1.2),
        epsilon = 1e-6
    );
    // The other drives have no side_left folder and say so.
    assert_eq!(ds.scenes()[1].frames, 0);
    assert!(has(&ds.scenes()[1].warnings, "cam_side_left is missing"));
}

#[test]
fn a_non_orthogonal_axis_is_re_orthogonalised() {
    let tree = standard("ortho");
    let cfg =
        parse_cams_lidars(&fs::read_to_string(tree.path("cams_lidars.json")).expect("read")).expect("valid");
    let skewed = cfg.ssil_vehicle_from_camera("front_left").expect("valid");
    // The same camera with clean axes: forward along x, at (1.6, 0.7, 1.3).
    let p = skewed * Point3::new(1.0, 0.0, 0.0);
    assert_relative_eq!(p, Point3::new(-0.7, 2.6, 1.3), epsilon = 1e-12);
    let q = skewed * Point3::new(0.0, 1.0, 0.0);
    assert_relative_eq!(q, Point3::new(-1.7, 1.6, 1.3), epsilon = 1e-12);
}

#[test]
fn steering_is_signed_converted_and_invalid_at_sentinels() {
    let tree = standard("steer");
    let ds = open(&tree, A2d2Config::new());
    // t0: 10.5° with sign 1 = right, i.e. −10.5° in A2D2's left-positive degrees, and so
    // +10.5° = +0.1833 rad in SSIL (positive = right).
    let f0 = ds.frame(0, 0).expect("frame");
    let steer = f0.steering_wheel_angle_rad.expect("steering");
    assert_relative_eq!(steer, 10.5f64.to_radians(), epsilon = 1e-15);
    assert!(steer > 0.0);
    assert_relative_eq!(f0.speed_mps.expect("speed"), 10.0, epsilon = 1e-12);
    // t1 lands on 614.25 (error): no steering, but speed.
    let f1 = ds.frame(0, 1).expect("frame");
    assert_eq!(f1.steering_wheel_angle_rad, None);
    assert!(f1.speed_mps.is_some());
    // t2 lies outside every signal: nothing.
    let f2 = ds.frame(0, 2).expect("frame");
    assert_eq!(
        (f2.steering_wheel_angle_rad, f2.speed_mps, f2.instruction),
        (None, None, None)
    );
    let w = &ds.scenes()[0].warnings;
    assert!(has(w, "1 steering samples are sentinels"), "{w:?}");
    assert!(has(w, "2 of 3 frames have no steering"), "{w:?}");
    // Munich: 30° and 32° 10 ms either side, sign 1: interpolated 31° right.
    let m = ds
        .frame(1, 0)
        .expect("frame")
        .steering_wheel_angle_rad
        .expect("steering");
    assert_relative_eq!(m, 31f64.to_radians(), epsilon = 1e-12);
}

#[test]
fn times_are_cam_tstamp_in_nanoseconds_and_images_are_rgb() {
    let tree = standard("time");
    let ds = open(&tree, A2d2Config::new());
    let frame = ds.frame(0, 1).expect("frame");
    assert_eq!(frame.timestamp, Timestamp(T1_US * 1_000));
    assert_eq!(
        frame.lidar.as_ref().and_then(|l| l.timestamp()),
        Some(Timestamp(T1_US * 1_000))
    );
    let camera = frame.camera.expect("camera");
    assert_eq!(camera.timestamp, frame.timestamp);
    assert_eq!(camera.image.dimensions(), (4, 3));
    assert_eq!(camera.image.get_pixel(3, 2).0, [150, 160, 200]);
    // Frames are ordered by cam_tstamp.
    let times: Vec<i64> = (0..3)
        .map(|i| ds.sidecar(0, i).expect("sidecar").cam_tstamp_us)
        .collect();
    assert_eq!(times, [T0_US, T1_US, T2_US]);
}

#[test]
fn instructions_come_from_the_dead_reckoned_trajectory() {
    let tree = standard("instr");
    let ds = open(&tree, A2d2Config::new());
    let ins = |s: usize, i: usize| ds.frame(s, i).expect("frame").instruction;
    // +10°/s at 10 m/s: 30° and about 7.7 m to the left after 3 s.
    assert_eq!(ins(0, 0), Some(Instruction::Left));
    assert_eq!(ins(0, 1), Some(Instruction::Left));
    assert_eq!(ins(1, 0), Some(Instruction::Right));
    assert_eq!(ins(2, 0), Some(Instruction::Straight));
    let track = ds.dead_reckoned(0).expect("track");
    assert_eq!(track.len(), 2, "the third frame is outside the bus span");
    let lateral = track.relative(0, 1).translation.vector.x;
    // 40 ms at 10 m/s turning left: 0.4 m forward, a hair to the left.
    assert!(lateral < 0.0 && lateral > -0.01, "{lateral}");
}

#[test]
fn the_paper_keeps_the_front_lidars_only() {
    let tree = standard("paper");
    let ds = open(&tree, A2d2Config::paper());
    let cloud = ds.cloud(0, 0).expect("cloud");
    // Of the two valid points, the second comes from rear_left (id 3).
    assert_eq!(
        (cloud.scan.len(), cloud.dropped_invalid, cloud.dropped_by_lidar),
        (1, 1, 1)
    );
}

#[test]
fn missing_and_corrupt_files_are_reported() {
    let tree = standard("broken");
    let seq = GAIMERSHEIM.replace('_', "");
    let npz = tree.path(&format!(
        "camera_lidar/{GAIMERSHEIM}/lidar/cam_front_center/{seq}_lidar_frontcenter_000000001.npz"
    ));
    fs::write(&npz, b"PK\x03\x04 truncated").expect("write");
    let png = tree.path(&format!(
        "camera_lidar/{GAIMERSHEIM}/camera/cam_front_center/{seq}_camera_frontcenter_000000002.png"
    ));
    fs::remove_file(&png).expect("remove");
    tree.write(
        &format!(
            "camera_lidar/{GAIMERSHEIM}/camera/cam_front_center/{seq}_camera_frontcenter_000000009.json"
        ),
        "{\"cam_tstamp\": 1}",
    );
    let ingolstadt_bus = tree.path(&format!(
        "camera_lidar/{INGOLSTADT}/bus/{}_bus_signals.json",
        INGOLSTADT.replace('_', "")
    ));
    fs::remove_file(&ingolstadt_bus).expect("remove");
    let munich_bus = write_bus(
        &tree,
        MUNICH,
        &serde_json::json!({"vehicle_speed": {"unit": "Unit_KiloMeterPerHour", "values": [[1, "x"]]}}),
    );

    let ds = open(&tree, A2d2Config::new());
    let g = &ds.scenes()[0];
    assert_eq!(g.frames, 3, "the unreadable sidecar is left out");
    assert!(
        has(&g.warnings, "1 camera frame JSON files cannot be read")
            && has(&g.warnings, "missing field `cam_name`"),
        "{:?}",
        g.warnings
    );
    assert!(
        has(&g.warnings, "1 of 3 image files are missing"),
        "{:?}",
        g.warnings
    );
    let err = ds.load_frame(0, 1).expect_err("corrupt npz").to_string();
    assert!(
        err.starts_with(&npz.display().to_string()) && err.contains("npz (ZIP)"),
        "{err}"
    );
    assert!(matches!(ds.load_frame(0, 2), Err(A2d2Error::Missing { path }) if path == png));
    assert!(ds.frame(0, 0).is_ok());
    // No bus signals: a warning, and no steering, speed or instruction.
    let i = &ds.scenes()[2];
    assert!(has(&i.warnings, "no bus signals"), "{:?}", i.warnings);
    let f = ds.frame(2, 0).expect("frame");
    assert_eq!(
        (f.steering_wheel_angle_rad, f.speed_mps, f.instruction),
        (None, None, None)
    );
    // Corrupt bus signals: every frame of the drive reports them.
    assert!(has(&ds.scenes()[1].warnings, "cannot be read"));
    assert!(matches!(ds.load_frame(1, 0), Err(A2d2Error::Bus { path, .. }) if path == munich_bus));
    assert!(matches!(
        ds.load_frame(0, 3),
        Err(A2d2Error::Index(IndexError::Frame {
            scene: 0,
            index: 3,
            count: 3,
            ..
        }))
    ));
    assert!(matches!(
        ds.load_frame(3, 0),
        Err(A2d2Error::Index(IndexError::Scene { index: 3, count: 3 }))
    ));
    let err = ds.frame(0, 3).expect_err("past the end").to_string();
    let wanted = format!(
        "frame 3 of scene 0 ({}) requested but it has 3 frames",
        ds.scenes()[0].name
    );
    assert_eq!(err, wanted);
    assert!(ds.sidecar(0, 3).is_none() && ds.paths(3, 0).is_none());
    assert!(ds.ssil_from_view(3).is_none() && ds.dead_reckoned(3).is_none());
}

#[test]
fn a_bad_or_missing_configuration_fails_to_open() {
    let tree = standard("config");
    let cams = tree.path("cams_lidars.json");
    let mut v = cams_lidars();
    v["cameras"]["front_center"]["view"]["x-axis"] = serde_json::json!([0.0, 0.0, 0.0]);
    fs::write(&cams, v.to_string()).expect("write");
    let err = A2d2Dataset::open(&tree.0, A2d2Config::new())
        .expect_err("degenerate")
        .to_string();
    assert!(err.starts_with(&cams.display().to_string()), "{err}");
    assert!(err.contains("field `cameras.front_center.view.x-axis`"), "{err}");
    fs::remove_file(&cams).expect("remove");
    assert!(
        matches!(A2d2Dataset::open(&tree.0, A2d2Config::new()), Err(A2d2Error::Missing { path }) if path == cams)
    );
    let empty = TempTree::new("empty");
    assert!(matches!(
        A2d2Dataset::open(&empty.0, A2d2Config::new()),
        Err(A2d2Error::NoScenes { .. })
    ));
    let still = A2d2Config {
        dead_reckoning_step_us: 0,
        ..A2d2Config::new()
    };
    let err = A2d2Dataset::open(&empty.0, still).expect_err("zero step");
    assert!(
        matches!(
            err,
            A2d2Error::Config {
                field: "dead_reckoning_step_us",
                reason: ConfigReason::NotPositive { value: 0 }
            }
        ),
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        "config: dead_reckoning_step_us must be positive, got 0"
    );
    // A per-drive cams_lidars.json wins over the root one.
    let tree = standard("perdrive");
    let mut v = cams_lidars();
    v["cameras"]["front_center"]["view"]["origin"] = serde_json::json!([0.0, 0.0, 0.0]);
    tree.write(&format!("camera_lidar/{MUNICH}/cams_lidars.json"), v.to_string());
    let ds = open(&tree, A2d2Config::new());
    let munich = ds.ssil_from_view(1).expect("scene") * Point3::new(1.0, 0.0, 0.0);
    assert_relative_eq!(munich, Point3::new(0.0, 1.0, 0.0), epsilon = 1e-12);
    let gaimersheim = ds.ssil_from_view(0).expect("scene") * Point3::new(1.0, 0.0, 0.0);
    assert_relative_eq!(gaimersheim, Point3::new(0.0, 2.7, 1.3), epsilon = 1e-12);
}

fn read_list(name: &str) -> Vec<String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../datasets/a2d2")
        .join(name);
    let text = fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines().map(str::to_owned).collect()
}

#[test]
fn the_city_split_lists_the_three_drives() {
    assert_eq!(read_list("train.txt"), [GAIMERSHEIM, INGOLSTADT]);
    assert_eq!(read_list("test.txt"), [MUNICH]);
}
