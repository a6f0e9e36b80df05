//! `NuscenesDataset` on tiny trees written to a temporary folder (datasets.md §7 "nuScenes"),
//! and the split lists in `datasets/nuscenes/`.

#![expect(clippy::cast_possible_wrap, reason = "timestamps from small sample indices")]

mod common;

use std::collections::BTreeSet;
use std::fs;
use std::path::Path;

use approx::assert_relative_eq;
use common::*;
use dataset::{DrivingDataset, IndexError, Instruction};
use dataset_nuscenes::{
    ConfigReason, FrameSelection, InstructionBody, NuscenesConfig, NuscenesDataset, NuscenesError,
    NuscenesTables,
};
use nalgebra::{Point3, UnitQuaternion, Vector3};
use spatial::Timestamp;

fn open(tree: &TempTree, config: NuscenesConfig) -> NuscenesDataset {
    NuscenesDataset::open(&tree.0, config).expect("valid dataset")
}

fn standard(name: &str) -> TempTree {
    let tree = TempTree::new(name);
    write_nuscenes(&tree, &standard_scenes());
    tree
}

#[test]
fn scenes_come_in_name_order_with_their_frame_counts() {
    let tree = standard("order");
    let ds = open(&tree, NuscenesConfig::mini());
    assert_eq!(ds.kind(), "nuscenes");
    let names: Vec<_> = ds.scenes().iter().map(|s| (s.name.as_str(), s.frames)).collect();
    assert_eq!(names, [("scene-0001", 8), ("scene-0061", 8), ("scene-0161", 8)]);
    assert_eq!(ds.location(0), Some("singapore-onenorth"));
    assert_eq!(ds.location(3), None);
}

#[test]
fn the_transform_chain_maps_the_known_point() {
    let tree = standard("chain");
    let ds = open(&tree, NuscenesConfig::mini());
    let frame = ds.frame(0, 0).expect("frame");
    // Odometry's read: the same frame, the JPEG never decoded.
    let without = ds.frame_without_camera(0, 0).expect("frame");
    assert!(frame.camera.is_some() && without.camera.is_none());
    assert_eq!(
        without,
        dataset::Frame {
            camera: None,
            ..frame.clone()
        }
    );
    let lidar = frame.lidar.as_ref().expect("lidar");
    assert_eq!(lidar.points_m()[0], [0.0, 10.0, 0.0]);
    assert_eq!(lidar.intensity().map(|v| v[0]), Some(12.0));
    assert_eq!(lidar.ring(), Some([5, 31].as_slice()));
    // lidar (0, 10, 0) → ego (10.94, 0, 1.84) → S (0, 10.94, 1.84).
    let vehicle_from_lidar = frame.vehicle_from_lidar.expect("extrinsic");
    assert_relative_eq!(
        vehicle_from_lidar * Point3::new(0.0, 10.0, 0.0),
        Point3::new(0.0, 10.94, 1.84),
        epsilon = 1e-6
    );
    // And on to the world at a frame where the ego has turned (checks the [w, x, y, z] order):
    // world = ego position + R(ψ)·(10.94, 0, 1.84) with ψ the yaw of that frame.
    let spec = &standard_scenes()[0];
    for index in [0, 3, 7] {
        let frame = ds.frame(0, index).expect("frame");
        let (x, y, psi) = ego_at(0, spec, scene_t0(0) + index as i64 * KEY_STEP_US);
        let expected = Point3::new(x, y, 0.0)
            + UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi) * Vector3::new(10.94, 0.0, 1.84);
        let world_from_lidar =
            frame.world_from_vehicle.expect("pose") * frame.vehicle_from_lidar.expect("extrinsic");
        assert_relative_eq!(
            world_from_lidar * Point3::new(0.0, 10.0, 0.0),
            expected,
            epsilon = 1e-6
        );
        // The vehicle's forward axis (+Y in S) points along the heading.
        let forward = frame.world_from_vehicle.expect("pose").rotation * Vector3::y();
        assert_relative_eq!(forward, Vector3::new(psi.cos(), psi.sin(), 0.0), epsilon = 1e-9);
    }
}

#[test]
fn times_are_microseconds_turned_into_nanoseconds_exactly() {
    let tree = standard("time");
    let ds = open(&tree, NuscenesConfig::mini());
    let frame = ds.frame(0, 2).expect("frame");
    let t_us = T0_US + 2 * KEY_STEP_US;
    assert_eq!(frame.timestamp, Timestamp(t_us * 1_000));
    assert_eq!(
        frame.lidar.as_ref().and_then(|l| l.timestamp()),
        Some(Timestamp(t_us * 1_000))
    );
    let camera = frame.camera.expect("camera");
    assert_eq!(camera.timestamp, Timestamp((t_us - CAMERA_LEAD_US) * 1_000));
    assert_eq!(camera.image.dimensions(), (16, 9));
}

#[test]
fn measured_steering_is_flipped_to_positive_right() {
    let tree = standard("steer");
    let ds = open(&tree, NuscenesConfig::mini());
    // nuScenes stores 0.5 rad (left) at t0, rising 0.2 rad/s; SSIL is positive-right.
    for index in 0..4 {
        let frame = ds.frame(0, index).expect("frame");
        let t = scene_t0(0) + index as i64 * KEY_STEP_US;
        let steer = frame.steering_wheel_angle_rad.expect("steering");
        assert_relative_eq!(steer, -steer_left_rad(0, t), epsilon = 1e-12);
        assert!(steer < 0.0, "a left turn is negative in SSIL");
        assert_relative_eq!(frame.speed_mps.expect("speed"), SPEED_MPS, epsilon = 1e-12);
    }
    // Frame 4 lies 7 ms after the last message (within 25 ms): the nearest message.
    let last = scene_t0(0) + STEER_END_US - 7_000;
    let frame = ds.frame(0, 4).expect("frame");
    assert_relative_eq!(
        frame.steering_wheel_angle_rad.expect("steering"),
        -steer_left_rad(0, last)
    );
    // Frames past the messages have no steering (but still a speed from `pose`).
    for index in 5..8 {
        let frame = ds.frame(0, index).expect("frame");
        assert_eq!(frame.steering_wheel_angle_rad, None, "frame {index}");
        assert!(frame.speed_mps.is_some());
    }
    let warnings = &ds.scenes()[0].warnings;
    assert!(
        warnings
            .iter()
            .any(|w| w.starts_with("3 of 8 frames have no steeranglefeedback message")),
        "{warnings:?}"
    );
}

#[test]
fn a_scene_without_can_files_has_no_steering_and_says_so() {
    let tree = standard("nocan");
    let ds = open(&tree, NuscenesConfig::mini());
    let info = &ds.scenes()[2];
    assert_eq!(info.name, "scene-0161");
    assert!(
        info.warnings.iter().any(|w| w.contains("no CAN bus data")
            && w.contains("scene-0161_*.json")
            && w.contains("the devkit lists this scene")),
        "{:?}",
        info.warnings
    );
    for index in 0..info.frames {
        let frame = ds.frame(2, index).expect("frame");
        assert_eq!(frame.steering_wheel_angle_rad, None);
        assert_eq!(frame.speed_mps, None);
        assert!(frame.lidar.is_some() && frame.camera.is_some());
    }
    // scene-0061 has steering only: the missing pose and vehicle_monitor files are named.
    let w = &ds.scenes()[1].warnings;
    assert!(
        w.iter().any(|w| w.contains("scene-0061_pose.json is missing")),
        "{w:?}"
    );
    assert!(
        w.iter()
            .any(|w| w.contains("scene-0061_vehicle_monitor.json is missing")),
        "{w:?}"
    );
    let frame = ds.frame(1, 0).expect("frame");
    assert!(frame.steering_wheel_angle_rad.is_some());
    assert_eq!(frame.speed_mps, None);
}

#[test]
fn instructions_follow_the_future_trajectory() {
    let tree = standard("instr");
    for body in [InstructionBody::LidarTop, InstructionBody::Vehicle] {
        let ds = open(
            &tree,
            NuscenesConfig {
                instruction_body: body,
                ..NuscenesConfig::mini()
            },
        );
        let ins = |scene: usize, index: usize| ds.frame(scene, index).expect("frame").instruction;
        assert_eq!(ins(0, 0), Some(Instruction::Left), "{body:?}");
        assert_eq!(ins(1, 0), Some(Instruction::Straight), "{body:?}");
        assert_eq!(ins(2, 0), Some(Instruction::Right), "{body:?}");
        // The last frame of a scene looks at itself: no turn.
        assert_eq!(ins(0, 7), Some(Instruction::Straight), "{body:?}");
    }
}

#[test]
fn sweeps_mode_reads_every_lidar_sweep_with_the_nearest_camera() {
    let tree = standard("sweeps");
    let ds = open(
        &tree,
        NuscenesConfig {
            frames: FrameSelection::Sweeps,
            ..NuscenesConfig::mini()
        },
    );
    assert_eq!(ds.scenes()[0].frames, 15);
    let sweep = ds.frame(0, 1).expect("frame");
    let t_us = T0_US + SWEEP_OFFSET_US;
    assert_eq!(sweep.timestamp, Timestamp(t_us * 1_000));
    assert_eq!(
        sweep.camera.expect("camera").timestamp,
        Timestamp((t_us - CAMERA_LEAD_US) * 1_000)
    );
    assert!(
        ds.lidar_path(0, 1)
            .is_some_and(|p| p.starts_with(tree.path("sweeps/LIDAR_TOP")))
    );
    assert_eq!(sweep.instruction, Some(Instruction::Left));
    assert_relative_eq!(
        sweep.steering_wheel_angle_rad.expect("steering"),
        -steer_left_rad(0, t_us),
        epsilon = 1e-12
    );
    // A camera farther than the tolerance is not associated.
    let strict = open(
        &tree,
        NuscenesConfig {
            frames: FrameSelection::Sweeps,
            camera_tolerance_us: 10_000,
            ..NuscenesConfig::mini()
        },
    );
    assert!(strict.frame(0, 1).expect("frame").camera.is_none());
    assert!(
        strict.scenes()[0]
            .warnings
            .iter()
            .any(|w| w.contains("have no CAM_FRONT image"))
    );
    // The ground truth has one pose per frame at the frame times.
    let gt = ds.ground_truth(0).expect("trajectory");
    assert_eq!(gt.len(), 15);
    assert_eq!(gt.timestamps().map(|t| t[1]), Some(Timestamp(t_us * 1_000)));
}

#[test]
fn the_sample_data_index_is_rebuilt() {
    let tree = standard("index");
    let tables = NuscenesTables::load(&tree.path("v1.0-mini")).expect("tables");
    assert_eq!(
        tables.key_frame("sample-scene-0001-03", "LIDAR_TOP"),
        Some("sd-scene-0001-LIDAR_TOP-06")
    );
    assert_eq!(
        tables.key_frame("sample-scene-0001-03", "CAM_FRONT"),
        Some("sd-scene-0001-CAM_FRONT-06")
    );
    // Sweeps are not key frames.
    assert_eq!(tables.channel("sd-scene-0001-LIDAR_TOP-05"), Some("LIDAR_TOP"));
    assert_eq!(tables.key_frame("sample-scene-0001-03", "RADAR_FRONT"), None);
    let mut names: Vec<_> = tables.scene_names().collect();
    names.sort_unstable();
    assert_eq!(names, ["scene-0001", "scene-0061", "scene-0161"]);
}

#[test]
fn a_corrupt_or_missing_sensor_file_is_reported() {
    let tree = standard("corrupt");
    let bad = ds_path(&tree, 0, 1, true);
    fs::write(&bad, [0u8; 21]).expect("write");
    let gone = ds_path(&tree, 0, 2, false);
    fs::remove_file(&gone).expect("remove");
    let ds = open(&tree, NuscenesConfig::mini());
    let err = ds.frame(0, 1).expect_err("corrupt lidar").to_string();
    assert!(err.starts_with(&bad.display().to_string()), "{err}");
    assert!(err.contains("21 bytes, which is not a multiple of 20"), "{err}");
    let err = ds.load_frame(0, 2).expect_err("missing camera");
    assert!(
        matches!(&err, NuscenesError::Missing { path } if *path == gone),
        "{err}"
    );
    let w = &ds.scenes()[0].warnings;
    assert!(
        w.iter()
            .any(|w| w.starts_with("1 of 8 CAM_FRONT files are missing")
                && w.contains(&*gone.to_string_lossy())),
        "{w:?}"
    );
    // The others still load; out-of-range indices are errors.
    assert!(ds.frame(0, 3).is_ok());
    assert!(matches!(
        ds.load_frame(0, 8),
        Err(NuscenesError::Index(IndexError::Frame {
            scene: 0,
            index: 8,
            count: 8,
            ..
        }))
    ));
    assert!(matches!(
        ds.load_frame(7, 0),
        Err(NuscenesError::Index(IndexError::Scene { index: 7, count: 3 }))
    ));
    assert!(matches!(
        ds.ground_truth(3),
        Err(NuscenesError::Index(IndexError::Scene { index: 3, count: 3 }))
    ));
    let err = ds.frame(0, 8).expect_err("past the end").to_string();
    let wanted = format!(
        "frame 8 of scene 0 ({}) requested but it has 8 frames",
        ds.scenes()[0].name
    );
    assert_eq!(err, wanted);
    assert_eq!(ds.lidar_path(0, 8), None);
    assert_eq!(ds.location(3), None);
}

fn ds_path(tree: &TempTree, k: usize, index: usize, lidar: bool) -> std::path::PathBuf {
    let t = scene_t0(k) + index as i64 * KEY_STEP_US;
    if lidar {
        tree.path(&format!("samples/LIDAR_TOP/{LOG}__LIDAR_TOP__{t}.pcd.bin"))
    } else {
        tree.path(&format!(
            "samples/CAM_FRONT/{LOG}__CAM_FRONT__{}.jpg",
            t - CAMERA_LEAD_US
        ))
    }
}

#[test]
fn a_corrupt_can_file_fails_every_frame_of_its_scene() {
    let tree = standard("badcan");
    let path = tree.write(
        "can_bus/scene-0061_steeranglefeedback.json",
        "[{\"utime\": 1, \"value\": }]",
    );
    let ds = open(&tree, NuscenesConfig::mini());
    let w = &ds.scenes()[1].warnings;
    assert!(
        w.iter()
            .any(|w| w.contains("cannot be read") && w.contains("line 1")),
        "{w:?}"
    );
    let err = ds.load_frame(1, 0).expect_err("corrupt CAN");
    assert!(
        matches!(&err, NuscenesError::CanBus { path: p, .. } if *p == path),
        "{err}"
    );
    assert!(ds.frame(0, 0).is_ok(), "other scenes are unaffected");
}

#[test]
fn bad_tables_are_errors_naming_the_file_and_field() {
    let tree = standard("badtable");
    let calib = tree.path("v1.0-mini/calibrated_sensor.json");
    edit_json(&calib, |v| v[0]["rotation"] = serde_json::json!([1.0, 0.0, 0.0]));
    let err = NuscenesDataset::open(&tree.0, NuscenesConfig::mini())
        .expect_err("bad rotation")
        .to_string();
    assert!(err.starts_with(&calib.display().to_string()), "{err}");
    assert!(
        err.contains("record 0 (token \"cs-lidar\"), field `rotation`"),
        "{err}"
    );

    let tree = standard("badchain");
    let sample = tree.path("v1.0-mini/sample.json");
    edit_json(&sample, |v| {
        v[1]["next"] = serde_json::json!("sample-scene-0001-00")
    });
    let err = NuscenesDataset::open(&tree.0, NuscenesConfig::mini()).expect_err("loop");
    assert!(
        matches!(&err, NuscenesError::Chain { scene, .. } if scene == "scene-0001"),
        "{err}"
    );

    let early = NuscenesConfig {
        camera_tolerance_us: -1,
        ..NuscenesConfig::mini()
    };
    let err = NuscenesDataset::open(&tree.0, early).expect_err("negative tolerance");
    assert!(
        matches!(
            err,
            NuscenesError::Config {
                field: "camera_tolerance_us",
                reason: ConfigReason::Negative { value: -1 }
            }
        ),
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        "config: camera_tolerance_us must not be negative, got -1"
    );

    let err = NuscenesDataset::open(&tree.0, NuscenesConfig::trainval()).expect_err("no folder");
    assert!(
        matches!(&err, NuscenesError::Missing { path } if path.ends_with("v1.0-trainval")),
        "{err}"
    );
    fs::remove_file(tree.path("v1.0-mini/log.json")).expect("remove");
    let err = NuscenesDataset::open(&tree.0, NuscenesConfig::mini()).expect_err("no log");
    assert!(
        matches!(&err, NuscenesError::Missing { path } if path.ends_with("log.json")),
        "{err}"
    );
}

fn read_list(name: &str) -> Vec<String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../datasets/nuscenes")
        .join(name);
    let text = fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines().map(str::to_owned).collect()
}

#[test]
fn the_split_lists_partition_the_thousand_scenes() {
    let well_formed =
        |s: &String| s.len() == 10 && s.starts_with("scene-") && s[6..].bytes().all(|b| b.is_ascii_digit());
    let lists: Vec<(&str, usize)> = vec![
        ("official-train.txt", 700),
        ("official-val.txt", 150),
        ("official-test.txt", 150),
        ("ssil-train.txt", 850),
        ("ssil-test.txt", 150),
    ];
    let mut sets = Vec::new();
    for (name, n) in lists {
        let list = read_list(name);
        assert_eq!(list.len(), n, "{name}");
        assert!(list.iter().all(well_formed), "{name}");
        let set: BTreeSet<String> = list.iter().cloned().collect();
        assert_eq!(set.len(), n, "{name} has duplicates");
        assert!(list.windows(2).all(|w| w[0] < w[1]), "{name} is not sorted");
        sets.push(set);
    }
    let (train, val, test, ssil_train, ssil_test) = (&sets[0], &sets[1], &sets[2], &sets[3], &sets[4]);
    assert!(train.is_disjoint(val) && train.is_disjoint(test) && val.is_disjoint(test));
    // The paper's 850 / 150: trainval (train + val) for training, the official test split for test.
    let trainval: BTreeSet<String> = train.union(val).cloned().collect();
    assert_eq!(&trainval, ssil_train);
    assert_eq!(test, ssil_test);
    assert!(ssil_train.contains("scene-0061") && ssil_test.contains("scene-0077"));
}
