//! Whole bags: written in memory (zstd chunks, unchunked, ...), read back through the
//! `DrivingDataset` reader with exact values; association; hand-built bags as datasets.md §7
//! describes; writer errors; truncated and corrupt files.

#![expect(
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    reason = "fixtures build positive timestamps and sequence numbers from small known counts"
)]

mod common;

use std::collections::BTreeMap;
use std::io::Cursor;

use approx::assert_relative_eq;
use common::{
    DT, GOLDEN_STAMP, T0, golden_cloud_bytes, golden_scan, image, labels, run, vehicle_from_lidar, write_mem,
};
use dataset::{DrivingDataset, Frame, IndexError, Instruction, LidarScan};
use dataset_mcap::schemas::ros2msg_schema;
use dataset_mcap::{
    BagSummary, BagWriter, CameraEncoding, Chunking, ExpertLabel, Header, ImageCompression, McapDataset,
    MessageLocation, Odometry, ReadError, ReaderConfig, Reference, RosMessage, RosPose, Topics, WriteError,
    WriterConfig, compress_rgb, message_counts, write_run_file,
};
use mcap::records::MessageHeader;
use proptest::prelude::*;
use spatial::{AxisConvention, Pose, Timestamp};

const N: usize = 5;

fn config(chunking: Chunking) -> WriterConfig {
    WriterConfig {
        chunking,
        ..WriterConfig::default()
    }
}

fn open(bytes: Vec<u8>, config: ReaderConfig) -> McapDataset {
    McapDataset::from_bytes(vec![("run.mcap".into(), bytes)], config).expect("opens")
}

fn assert_pose_eq(found: Option<Pose>, expected: Option<Pose>) {
    let (Some(f), Some(e)) = (found, expected) else {
        panic!("pose missing: {found:?} vs {expected:?}");
    };
    assert_relative_eq!(f.to_homogeneous(), e.to_homogeneous(), epsilon = 1e-12);
}

/// Everything but the poses is exact; poses go through quaternions (1e-12).
fn assert_frame_eq(found: &Frame, expected: &Frame) {
    assert_eq!(found.timestamp, expected.timestamp);
    assert_eq!(found.lidar, expected.lidar);
    assert_eq!(found.camera, expected.camera);
    assert_eq!(found.steering_wheel_angle_rad, expected.steering_wheel_angle_rad);
    assert_eq!(found.speed_mps, expected.speed_mps);
    assert_eq!(found.instruction, expected.instruction);
    assert_pose_eq(found.world_from_vehicle, expected.world_from_vehicle);
    assert_pose_eq(found.vehicle_from_lidar, expected.vehicle_from_lidar);
}

#[test]
fn zstd_and_unchunked_bags_read_back_exactly() {
    let frames = run(N);
    let labels = labels(N);
    for chunking in [
        Chunking::Zstd,
        Chunking::Unchunked,
        Chunking::Lz4,
        Chunking::Uncompressed,
    ] {
        let bytes = write_mem(&frames, &labels, &config(chunking));
        let summary = BagSummary::from_bytes("run.mcap", bytes.clone()).expect("summary");
        assert_eq!(summary.profile, "ros2");
        assert_eq!(
            summary.chunks > 0,
            chunking != Chunking::Unchunked,
            "{chunking:?}"
        );
        let counts: BTreeMap<&str, u64> = summary
            .topics
            .iter()
            .map(|t| (t.topic.as_str(), t.message_count))
            .collect();
        let n = N as u64;
        assert_eq!(
            counts,
            BTreeMap::from([
                ("/camera/front/compressed", n),
                ("/expert/steering", n - 1),
                ("/ground_truth/odom", n),
                ("/lidar/points", n),
                ("/route/instruction", n),
                ("/tf_static", 1),
                ("/vehicle/steering", n),
                ("/vehicle/twist", n),
            ]),
            "{chunking:?}"
        );
        let lidar = summary.topic("/lidar/points").expect("lidar");
        assert_eq!(lidar.schema_name, "sensor_msgs/msg/PointCloud2");
        assert_eq!(lidar.message_encoding, "cdr");
        // log_time = header stamp.
        assert_eq!(
            lidar.log_time_range,
            Some((T0 as u64, (T0 + (N as i64 - 1) * DT) as u64))
        );

        let ds = open(bytes, ReaderConfig::ssil());
        assert_eq!(ds.kind(), "mcap");
        let scene = &ds.scenes()[0];
        assert_eq!(scene.name, "run.mcap");
        assert_eq!(scene.frames, N);
        assert_eq!(
            scene.warnings,
            vec![
                "expert label: 1 of 5 frames have no message on /expert/steering within 50 ms; \
                 expert label is None there"
                    .to_owned()
            ],
            "{chunking:?}"
        );
        for (i, expected) in frames.iter().enumerate() {
            let found = ds.frame(0, i).expect("frame");
            assert_frame_eq(&found, expected);
            assert_eq!(
                ds.expert_label(0, i).expect("label"),
                labels[i],
                "{chunking:?} {i}"
            );
        }
        // Random access in any order gives the same frames (the chunk cache is transparent).
        for i in (0..N).rev() {
            assert_frame_eq(&ds.frame(0, i).expect("frame"), &frames[i]);
        }
        // Without the camera: the same frame, the image never decoded.
        for (i, expected) in frames.iter().enumerate() {
            let found = ds.frame_without_camera(0, i).expect("frame");
            assert!(found.camera.is_none());
            assert_frame_eq(
                &found,
                &Frame {
                    camera: None,
                    ..expected.clone()
                },
            );
        }
        assert!(matches!(
            ds.frame_with_report(0, N),
            Err(ReadError::Index(IndexError::Frame {
                scene: 0,
                index: N,
                count: N,
                ..
            }))
        ));
        assert!(matches!(
            ds.frame_with_report(1, 0),
            Err(ReadError::Index(IndexError::Scene { index: 1, count: 1 }))
        ));
        let err = ds.frame(0, N).expect_err("past the end").to_string();
        let wanted = format!(
            "frame {N} of scene 0 ({}) requested but it has {N} frames",
            ds.scenes()[0].name
        );
        assert_eq!(err, wanted);
        assert!(ds.scene_path(1).is_none());
    }
}

#[test]
fn raw_and_jpeg_cameras() {
    let frames = run(2);
    for (camera, exact) in [
        (CameraEncoding::Raw, true),
        (
            CameraEncoding::Compressed(ImageCompression::Jpeg { quality: 90 }),
            false,
        ),
    ] {
        let cfg = WriterConfig {
            camera,
            ..WriterConfig::default()
        };
        let bytes = write_mem(&frames, &[], &cfg);
        let summary = BagSummary::from_bytes("run.mcap", bytes.clone()).expect("summary");
        let topic = if exact {
            "/camera/front/image_raw"
        } else {
            "/camera/front/compressed"
        };
        assert_eq!(summary.count(topic), 2);
        let ds = open(bytes, ReaderConfig::ssil());
        let found = ds.frame(0, 1).expect("frame").camera.expect("camera");
        let expected = frames[1].camera.clone().expect("camera");
        assert_eq!(found.timestamp, expected.timestamp);
        if exact {
            assert_eq!(found.image, expected.image);
        } else {
            assert_eq!(found.image.dimensions(), expected.image.dimensions());
        }
    }
}

#[test]
fn ssil_axes_scans_are_stored_in_rep103_axes_exactly() {
    let mut frames = run(1);
    let iso = frames[0].lidar.clone().expect("scan");
    // The same physical points in SSIL axes (X right = −y_iso, Y forward = x_iso).
    let ssil_points: Vec<[f32; 3]> = iso.points_m().iter().map(|p| [-p[1], p[0], p[2]]).collect();
    let ssil = LidarScan::new(iso.timestamp(), ssil_points, AxisConvention::Ssil)
        .and_then(|s| s.with_intensity(iso.intensity().expect("col").to_vec()))
        .expect("valid");
    // The extrinsic of an SSIL-axes sensor frame: vehicle_from_lidar_iso · iso_from_ssil.
    let vehicle_from_ssil_lidar =
        vehicle_from_lidar() * AxisConvention::Ssil.to_from_pose(AxisConvention::Iso8855);
    frames[0].lidar = Some(ssil);
    frames[0].vehicle_from_lidar = Some(vehicle_from_ssil_lidar);
    let ds = open(
        write_mem(&frames, &[], &WriterConfig::default()),
        ReaderConfig::ssil(),
    );
    let found = ds.frame(0, 0).expect("frame");
    let scan = found.lidar.expect("scan");
    assert_eq!(scan.axes(), AxisConvention::Iso8855);
    assert_eq!(scan.points_m(), iso.points_m());
    assert_eq!(scan.intensity(), iso.intensity());
    assert_eq!(scan.ring(), None);
    assert_pose_eq(found.vehicle_from_lidar, Some(vehicle_from_lidar()));
}

#[test]
fn association_by_header_stamp_within_the_tolerance() {
    let mut frames = run(4);
    // Frame 1: camera 80 ms early (beyond 50 ms); frame 2: no steering, no instruction;
    // frame 3: no ground truth.
    let t1 = frames[1].timestamp;
    if let Some(c) = frames[1].camera.as_mut() {
        c.timestamp = t1 + (-80_000_000);
    }
    frames[2].steering_wheel_angle_rad = None;
    frames[2].instruction = None;
    frames[3].world_from_vehicle = None;
    let mut cfg = WriterConfig::default();
    cfg.topics.speed = None; // no speed topic at all
    let bytes = write_mem(&frames, &[], &cfg);
    let ds = open(bytes, ReaderConfig::ssil());
    let warnings = &ds.scenes()[0].warnings;
    let expected = [
        "speed: no topic /vehicle/twist in the bag; speed is None in every frame",
        "expert label: no topic /expert/steering in the bag; expert label is None in every frame",
        "camera: 1 of 4 frames have no message on /camera/front/compressed within 50 ms; camera \
         is None there",
        "ground truth: 1 of 4 frames have no message on /ground_truth/odom within 50 ms; ground \
         truth is None there",
        "steering: 1 of 4 frames have no message on /vehicle/steering within 50 ms; steering is \
         None there",
    ];
    assert_eq!(warnings, &expected, "{warnings:#?}");
    let f: Vec<Frame> = (0..4).map(|i| ds.frame(0, i).expect("frame")).collect();
    assert!(f[1].camera.is_none());
    assert!(f[0].camera.is_some() && f[2].camera.is_some());
    assert_eq!(f[2].steering_wheel_angle_rad, None);
    // The instruction stays in force until the next one.
    assert_eq!(f[2].instruction, frames[1].instruction);
    assert_eq!(f[3].world_from_vehicle, None);
    assert!(f.iter().all(|f| f.speed_mps.is_none()));

    // A wider tolerance finds the early camera image.
    let wide = ReaderConfig {
        tolerance_ns: 90_000_000,
        ..ReaderConfig::ssil()
    };
    let ds = open(write_mem(&frames, &[], &cfg), wide);
    assert_eq!(
        ds.frame(0, 1).expect("frame").camera.map(|c| c.timestamp),
        frames[1].camera.as_ref().map(|c| c.timestamp)
    );
}

#[test]
fn other_reference_streams() {
    let frames = run(3);
    let bytes = write_mem(&frames, &[], &WriterConfig::default());
    let ds = open(
        bytes.clone(),
        ReaderConfig {
            reference: Reference::GroundTruth,
            ..ReaderConfig::ssil()
        },
    );
    assert_eq!(ds.scenes()[0].frames, 3);
    assert_frame_eq(&ds.frame(0, 2).expect("frame"), &frames[2]);
    // Camera as reference: frame times are the exposure times, 7 ms before the sweeps.
    let ds = open(
        bytes,
        ReaderConfig {
            reference: Reference::Camera,
            ..ReaderConfig::ssil()
        },
    );
    let f = ds.frame(0, 0).expect("frame");
    assert_eq!(f.timestamp, Timestamp(T0 - 7_000_000));
    assert_eq!(f.lidar, frames[0].lidar);
}

/// datasets.md §7: a bag built with the raw `mcap` writer, the golden vector on `/points`,
/// Odometry on `/odom`, a CompressedImage on `/camera/compressed`; log times 3 ms after the
/// header stamps (receive time), so association must use the stamps.
fn hand_built_bag(use_chunks: bool) -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .use_chunks(use_chunks)
        .compression(use_chunks.then_some(mcap::Compression::Zstd))
        .create(Cursor::new(Vec::new()))
        .expect("writer");
    let channel = |w: &mut mcap::Writer<Cursor<Vec<u8>>>, ty: &str, topic: &str| {
        let schema = ros2msg_schema(ty).expect("known type");
        let sid = w.add_schema(ty, "ros2msg", schema.as_bytes()).expect("schema");
        w.add_channel(sid, topic, "cdr", &BTreeMap::new())
            .expect("channel")
    };
    let points = channel(&mut w, "sensor_msgs/msg/PointCloud2", "/points");
    let odom = channel(&mut w, "nav_msgs/msg/Odometry", "/odom");
    let camera = channel(&mut w, "sensor_msgs/msg/CompressedImage", "/camera/compressed");
    let stamp = GOLDEN_STAMP.as_nanos();
    let write = |w: &mut mcap::Writer<_>, channel_id, t: i64, data: &[u8]| {
        let log_time = (t + 3_000_000) as u64;
        w.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: 0,
                log_time,
                publish_time: log_time,
            },
            data,
        )
        .expect("message");
    };
    let odom_msg = Odometry {
        header: Header::new(Timestamp(stamp + 10_000_000), "odom").expect("range"),
        child_frame_id: "base_link".into(),
        pose: RosPose {
            position: [1.0, 2.0, 0.0],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        },
        pose_covariance: [0.0; 36],
        linear: [4.5, 0.0, 0.0],
        angular: [0.0; 3],
        twist_covariance: [0.0; 36],
    };
    let img = compress_rgb(
        Header::new(Timestamp(stamp - 20_000_000), "cam").expect("range"),
        &image(1),
        ImageCompression::Png,
    )
    .expect("png");
    write(&mut w, camera, stamp - 20_000_000, &img.to_cdr().expect("cdr"));
    write(&mut w, points, stamp, &golden_cloud_bytes());
    write(&mut w, odom, stamp + 10_000_000, &odom_msg.to_cdr().expect("cdr"));
    // A second sweep 100 ms later with nothing near it.
    let mut later = golden_cloud_bytes();
    later[8..12].copy_from_slice(&(123_456_789u32 + 100_000_000).to_le_bytes());
    write(&mut w, points, stamp + 100_000_000, &later);
    w.finish().expect("finish");
    w.into_inner().into_inner()
}

#[test]
fn hand_built_bags_with_receive_time_log_times() {
    let mut topics = Topics::none();
    topics.lidar = Some("/points".into());
    topics.ground_truth = Some("/odom".into());
    topics.speed = Some("/odom".into());
    topics.camera_compressed = Some("/camera/compressed".into());
    let config = ReaderConfig {
        topics,
        ..ReaderConfig::ssil()
    };
    for use_chunks in [true, false] {
        let ds = open(hand_built_bag(use_chunks), config.clone());
        let scene = &ds.scenes()[0];
        assert_eq!(scene.frames, 2);
        let near = |s: &str, t: &str| {
            format!("{s}: 1 of 2 frames have no message on {t} within 50 ms; {s} is None there")
        };
        assert_eq!(
            scene.warnings,
            [
                near("camera", "/camera/compressed"),
                near("ground truth", "/odom"),
                near("speed", "/odom"),
            ]
        );
        let f = ds.frame(0, 0).expect("frame");
        assert_eq!(f.timestamp, GOLDEN_STAMP);
        assert_eq!(f.lidar, Some(golden_scan()));
        assert_eq!(f.vehicle_from_lidar, None);
        assert_eq!(f.speed_mps, Some(4.5));
        let camera = f.camera.expect("camera within 50 ms");
        assert_eq!(camera.timestamp, Timestamp(GOLDEN_STAMP.as_nanos() - 20_000_000));
        assert_eq!(camera.image, image(1));
        // base_link at (1, 2) heading along world x: SSIL vehicle heading is x too, so
        // world_from_vehicle = R_z(−90°) at (1, 2).
        let world_from_vehicle = f.world_from_vehicle.expect("odom within 50 ms");
        assert_relative_eq!(
            world_from_vehicle * nalgebra::Point3::new(0.0, 1.0, 0.0),
            nalgebra::Point3::new(2.0, 2.0, 0.0),
            epsilon = 1e-12
        );
        let later = ds.frame(0, 1).expect("frame");
        assert!(later.camera.is_none() && later.world_from_vehicle.is_none());
        assert_eq!(later.lidar.map(|s| s.len()), Some(2));
    }
}

#[test]
fn ground_truth_from_tf_and_the_lidar_extrinsic_through_a_static_chain() {
    use dataset_mcap::{TfMessage, TransformStamped};
    let stamp = GOLDEN_STAMP.as_nanos();
    let transform = |t: i64, parent: &str, child: &str, x: f64, yaw: f64| TransformStamped {
        header: Header::new(Timestamp(t), parent).expect("range"),
        child_frame_id: child.into(),
        transform: RosPose {
            position: [x, 0.0, 0.0],
            orientation_xyzw: [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()],
        },
    };
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(Cursor::new(Vec::new()))
        .expect("writer");
    let channel = |w: &mut mcap::Writer<Cursor<Vec<u8>>>, ty: &str, topic: &str| {
        let schema = ros2msg_schema(ty).expect("known type");
        let sid = w.add_schema(ty, "ros2msg", schema.as_bytes()).expect("schema");
        w.add_channel(sid, topic, "cdr", &BTreeMap::new())
            .expect("channel")
    };
    let tf = channel(&mut w, "tf2_msgs/msg/TFMessage", "/tf");
    let tf_static = channel(&mut w, "tf2_msgs/msg/TFMessage", "/tf_static");
    let points = channel(&mut w, "sensor_msgs/msg/PointCloud2", "/points");
    let write = |w: &mut mcap::Writer<_>, channel_id, t: i64, data: Vec<u8>| {
        let header = MessageHeader {
            channel_id,
            sequence: 0,
            log_time: t as u64,
            publish_time: t as u64,
        };
        w.write_to_known_channel(&header, &data).expect("message");
    };
    // base_link -> mount (0.5 m ahead) -> lidar (0.25 m further, yawed 90°).
    let statics = TfMessage {
        transforms: vec![
            transform(0, "mount", "lidar", 0.25, std::f64::consts::FRAC_PI_2),
            transform(0, "base_link", "mount", 0.5, 0.0),
        ],
    };
    write(&mut w, tf_static, stamp, statics.to_cdr().expect("cdr"));
    // /tf: map -> base_link at the sweep (x = 7), with an unrelated edge in the same message.
    let dynamic = TfMessage {
        transforms: vec![
            transform(stamp, "base_link", "wheel", 1.0, 0.3),
            transform(stamp, "map", "base_link", 7.0, 0.0),
        ],
    };
    write(&mut w, tf, stamp, dynamic.to_cdr().expect("cdr"));
    // The golden cloud's frame_id is "lidar".
    write(&mut w, points, stamp, golden_cloud_bytes());
    w.finish().expect("finish");
    let bytes = w.into_inner().into_inner();

    let mut topics = Topics::none();
    topics.lidar = Some("/points".into());
    topics.ground_truth = Some("/tf".into());
    topics.tf_static = Some("/tf_static".into());
    let ds = open(
        bytes,
        ReaderConfig {
            topics,
            ..ReaderConfig::ssil()
        },
    );
    assert_eq!(ds.scenes()[0].warnings, Vec::<String>::new());
    let f = ds.frame(0, 0).expect("frame");
    // base_link at x = 7 heading along map x: the SSIL vehicle's Y axis points along map x.
    let world_from_vehicle = f.world_from_vehicle.expect("pose from /tf");
    assert_relative_eq!(
        world_from_vehicle * nalgebra::Point3::new(0.0, 1.0, 0.0),
        nalgebra::Point3::new(8.0, 0.0, 0.0),
        epsilon = 1e-12
    );
    // The LiDAR origin 0.75 m ahead of base_link: SSIL (0, 0.75, 0); its x axis (yawed 90° in
    // base_link, so pointing left) is SSIL −X.
    let vehicle_from_lidar = f.vehicle_from_lidar.expect("static chain");
    assert_relative_eq!(
        vehicle_from_lidar * nalgebra::Point3::origin(),
        nalgebra::Point3::new(0.0, 0.75, 0.0),
        epsilon = 1e-12
    );
    assert_relative_eq!(
        vehicle_from_lidar * nalgebra::Vector3::x(),
        -nalgebra::Vector3::x(),
        epsilon = 1e-12
    );
    let base_from_lidar = ds.static_transform(0, "base_link", "lidar").expect("chain");
    assert_relative_eq!(base_from_lidar.translation.vector.x, 0.75, epsilon = 1e-12);
    assert_eq!(ds.static_transform(0, "base_link", "wheel"), None);
    assert_eq!(ds.static_transform(0, "map", "lidar"), None);
}

#[test]
fn folders_of_bags_and_files_on_disk() {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dataset-mcap-folder");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let frames = run(3);
    write_run_file(
        &dir.join("b_second.mcap"),
        &frames[..2],
        &[],
        &config(Chunking::Zstd),
    )
    .expect("writes");
    write_run_file(
        &dir.join("a_first.mcap"),
        &frames,
        &labels(3),
        &config(Chunking::Unchunked),
    )
    .expect("writes");
    std::fs::write(dir.join("metadata.yaml"), "rosbag2_bagfile_information: {}\n").expect("yaml");
    let names: Vec<String> = std::fs::read_dir(&dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");

    let ds = McapDataset::open(&dir, ReaderConfig::ssil()).expect("opens");
    let scenes: Vec<(&str, usize)> = ds.scenes().iter().map(|s| (s.name.as_str(), s.frames)).collect();
    assert_eq!(scenes, [("a_first.mcap", 3), ("b_second.mcap", 2)]);
    assert_frame_eq(&ds.frame(1, 1).expect("frame"), &frames[1]);
    assert_frame_eq(&ds.frame(0, 2).expect("frame"), &frames[2]);
    assert_eq!(ds.scene_path(1), Some(dir.join("b_second.mcap").as_path()));

    let counts = message_counts(&dir.join("b_second.mcap")).expect("counts");
    assert_eq!(counts.get("/lidar/points"), Some(&2));
    assert_eq!(counts.get("/expert/steering"), None);

    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).expect("dir");
    assert!(matches!(
        McapDataset::open(&empty, ReaderConfig::ssil()),
        Err(ReadError::NoBags { .. })
    ));
    assert!(matches!(
        McapDataset::open(&dir.join("missing.mcap"), ReaderConfig::ssil()),
        Err(ReadError::Io { .. })
    ));
}

#[test]
fn a_failed_run_file_keeps_the_old_bag_and_leaves_no_temporary_file() {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dataset-mcap-failed-write");
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("nested/run.mcap");
    let frames = run(3);
    // The parent folders are created.
    write_run_file(&path, &frames, &labels(3), &config(Chunking::Zstd)).expect("writes");
    let old = std::fs::read(&path).expect("reads");
    let mut bytes = Vec::new();
    dataset_mcap::write_run(
        Cursor::new(&mut bytes),
        &frames,
        &labels(3),
        &config(Chunking::Zstd),
    )
    .expect("in memory");
    assert_eq!(old, bytes, "the file holds the bytes write_run makes");
    let e = write_run_file(&path, &frames[..2], &labels(3), &config(Chunking::Zstd))
        .expect_err("three labels for two frames");
    assert!(
        matches!(e, WriteError::LabelCount { frames: 2, labels: 3 }),
        "{e}"
    );
    assert_eq!(std::fs::read(&path).expect("reads"), old);
    let names: Vec<String> = std::fs::read_dir(dir.join("nested"))
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["run.mcap"]);
    // A parent that is a regular file: the error names the bag.
    let under_a_file = path.join("inner.mcap");
    match write_run_file(&under_a_file, &frames, &[], &config(Chunking::Zstd)) {
        Err(WriteError::Io { path: p, .. }) => assert_eq!(p, under_a_file),
        other => panic!("{other:?}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn writer_refuses_bad_frames_and_keeps_the_bag_consistent() {
    let frames = run(3);
    let mut w = BagWriter::new(Cursor::new(Vec::new()), WriterConfig::default()).expect("writer");
    w.write_frame(&frames[0], None).expect("first");
    w.write_frame(
        &frames[1],
        Some(&ExpertLabel {
            steering_wheel_angle_rad: 0.1,
            wheel_angle_rad: 0.01,
        }),
    )
    .expect("second");

    let mut same_time = frames[2].clone();
    same_time.timestamp = frames[1].timestamp;
    assert!(matches!(
        w.write_frame(&same_time, None),
        Err(WriteError::NonIncreasingTime { index: 2, .. })
    ));
    let mut nan = frames[2].clone();
    nan.steering_wheel_angle_rad = Some(f64::NAN);
    assert!(matches!(
        w.write_frame(&nan, None),
        Err(WriteError::NotFinite {
            index: 2,
            what: "steering_wheel_angle_rad",
            ..
        })
    ));
    let mut nan_pose = frames[2].clone();
    nan_pose.world_from_vehicle = Some(Pose::translation(f64::NAN, 0.0, 0.0));
    assert!(matches!(
        w.write_frame(&nan_pose, None),
        Err(WriteError::NotFinite {
            index: 2,
            what: "world_from_vehicle",
            ..
        })
    ));
    let mut mismatch = frames[2].clone();
    mismatch.lidar = mismatch.lidar.map(|s| s.with_timestamp(Some(Timestamp(1))));
    assert!(matches!(
        w.write_frame(&mismatch, None),
        Err(WriteError::ScanTimeMismatch { index: 2, .. })
    ));
    let bad_label = ExpertLabel {
        steering_wheel_angle_rad: f64::INFINITY,
        wheel_angle_rad: 0.0,
    };
    assert!(matches!(
        w.write_frame(&frames[2], Some(&bad_label)),
        Err(WriteError::NotFinite { index: 2, .. })
    ));
    assert_eq!(w.message_counts().get("/lidar/points"), Some(&2));
    let bytes = w.finish().expect("finish").into_inner();
    let ds = open(bytes, ReaderConfig::ssil());
    assert_eq!(ds.scenes()[0].frames, 2);
    assert_frame_eq(&ds.frame(0, 1).expect("frame"), &frames[1]);

    // Times the wire cannot hold.
    for t in [-1, (i64::from(i32::MAX) + 1) * 1_000_000_000] {
        let mut f = frames[0].clone();
        f.timestamp = Timestamp(t);
        f.lidar = None;
        let mut w = BagWriter::new(Cursor::new(Vec::new()), WriterConfig::default()).expect("w");
        assert!(matches!(
            w.write_frame(&f, None),
            Err(WriteError::TimeOutOfRange { what: "frame", .. })
        ));
    }
    assert!(matches!(
        dataset_mcap::write_run(
            Cursor::new(Vec::new()),
            &frames,
            &labels(2),
            &WriterConfig::default()
        ),
        Err(WriteError::LabelCount { frames: 3, labels: 2 })
    ));
}

#[test]
fn wrong_types_and_encodings_are_named() {
    let frames = run(1);
    let bytes = write_mem(&frames, &[], &WriterConfig::default());
    // The odometry topic read as LiDAR.
    let mut config = ReaderConfig::ssil();
    config.topics.lidar = Some("/ground_truth/odom".into());
    let err = McapDataset::from_bytes(vec![("run.mcap".into(), bytes)], config).expect_err("wrong type");
    assert!(
        matches!(&err, ReadError::UnexpectedType { topic, found, .. }
            if topic == "/ground_truth/odom" && found == "nav_msgs/msg/Odometry"),
        "{err}"
    );
    assert!(
        err.to_string().starts_with("run.mcap: topic /ground_truth/odom"),
        "{err}"
    );

    // A ros1-encoded channel on a configured topic.
    let mut w = mcap::WriteOptions::new()
        .profile("ros1")
        .create(Cursor::new(Vec::new()))
        .expect("writer");
    let sid = w
        .add_schema("sensor_msgs/PointCloud2", "ros1msg", b"")
        .expect("schema");
    let cid = w
        .add_channel(sid, "/lidar/points", "ros1", &BTreeMap::new())
        .expect("channel");
    w.write_to_known_channel(
        &MessageHeader {
            channel_id: cid,
            sequence: 0,
            log_time: 1,
            publish_time: 1,
        },
        &[1, 2, 3],
    )
    .expect("message");
    w.finish().expect("finish");
    let bytes = w.into_inner().into_inner();
    assert_eq!(
        BagSummary::from_bytes("ros1.mcap", bytes.clone())
            .expect("summary")
            .count("/lidar/points"),
        1
    );
    assert!(matches!(
        McapDataset::from_bytes(vec![("ros1.mcap".into(), bytes)], ReaderConfig::ssil()),
        Err(ReadError::UnsupportedEncoding { .. })
    ));
}

#[test]
fn a_message_that_does_not_decode_names_file_topic_index_and_field() {
    // An unchunked bag whose second cloud is cut short inside its point data.
    let frames = run(2);
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .use_chunks(false)
        .create(Cursor::new(Vec::new()))
        .expect("writer");
    let ty = "sensor_msgs/msg/PointCloud2";
    let sid = w
        .add_schema(ty, "ros2msg", ros2msg_schema(ty).expect("known").as_bytes())
        .expect("schema");
    let cid = w
        .add_channel(sid, "/lidar/points", "cdr", &BTreeMap::new())
        .expect("channel");
    for (i, f) in frames.iter().enumerate() {
        let scan = f.lidar.as_ref().expect("scan");
        let header = Header::new(f.timestamp, "lidar").expect("range");
        let mut data = dataset_mcap::cloud_from_scan(header, scan)
            .and_then(|c| c.to_cdr())
            .expect("cdr");
        if i == 1 {
            data.truncate(data.len() - 10);
        }
        let t = f.timestamp.as_nanos() as u64;
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: cid,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            &data,
        )
        .expect("message");
    }
    w.finish().expect("finish");
    let ds = open(w.into_inner().into_inner(), ReaderConfig::ssil());
    assert!(ds.frame(0, 0).is_ok());
    let err = ds.frame_with_report(0, 1).expect_err("cut short");
    let ReadError::Message {
        topic,
        index,
        location,
        source,
        ..
    } = &err
    else {
        panic!("{err}");
    };
    assert_eq!((topic.as_str(), *index), ("/lidar/points", 1));
    assert!(matches!(location, MessageLocation::Record { .. }));
    assert!(matches!(
        source,
        dataset_mcap::CdrError::SequenceTooLong { field: "data", .. }
    ));
    let text = err.to_string();
    assert!(
        text.starts_with("run.mcap: topic /lidar/points, message 1 (record at byte "),
        "{text}"
    );
    assert!(text.contains("data"), "{text}");
}

/// `\x89MCAP0\r\n`, a header record, then a chunk whose length is u64::MAX (as the mcap crate's
/// `chunk_not_closed.mcap`).
fn chunk_not_closed() -> Vec<u8> {
    let mut b = mcap::MAGIC.to_vec();
    let header_body = [4u32.to_le_bytes().as_slice(), b"ros2", &0u32.to_le_bytes()].concat();
    b.push(0x01);
    b.extend_from_slice(&(header_body.len() as u64).to_le_bytes());
    b.extend_from_slice(&header_body);
    b.push(0x06);
    b.extend_from_slice(&u64::MAX.to_le_bytes());
    b.extend_from_slice(&[0u8; 40]);
    b
}

#[test]
fn an_unclosed_chunk_is_a_clean_truncation_error() {
    let bytes = chunk_not_closed();
    for err in [
        BagSummary::from_bytes("x.mcap", bytes.clone())
            .map(|_| ())
            .expect_err("truncated"),
        McapDataset::from_bytes(vec![("x.mcap".into(), bytes)], ReaderConfig::ssil())
            .map(|_| ())
            .expect_err("truncated"),
    ] {
        let ReadError::Truncated { offset, what, .. } = &err else {
            panic!("{err}");
        };
        assert_eq!(*offset, 8 + 9 + 12);
        assert!(what.contains("18446744073709551615"), "{what}");
        assert!(
            err.to_string()
                .starts_with("x.mcap: truncated at byte 29: chunk record"),
            "{err}"
        );
    }
}

#[test]
fn a_chunk_whose_inner_record_claims_u64_max_bytes_is_corrupt() {
    // An uncompressed chunk holding one record header that claims u64::MAX bytes.
    let mut records = vec![0x05u8];
    records.extend_from_slice(&u64::MAX.to_le_bytes());
    records.extend_from_slice(&[0u8; 30]);
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes()); // start
    chunk.extend_from_slice(&0u64.to_le_bytes()); // end
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&0u32.to_le_bytes()); // no CRC
    chunk.extend_from_slice(&0u32.to_le_bytes()); // compression ""
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes());
    chunk.extend_from_slice(&records);
    let mut b = mcap::MAGIC.to_vec();
    b.push(0x06);
    b.extend_from_slice(&(chunk.len() as u64).to_le_bytes());
    b.extend_from_slice(&chunk);
    b.push(0x02);
    b.extend_from_slice(&20u64.to_le_bytes());
    b.extend_from_slice(&[0u8; 20]);
    b.extend_from_slice(mcap::MAGIC);
    let err = BagSummary::from_bytes("x.mcap", b)
        .map(|_| ())
        .expect_err("corrupt");
    assert!(matches!(err, ReadError::Corrupt { offset: 8, .. }), "{err}");
}

#[test]
fn string_lengths_beyond_the_record_are_caught_before_any_allocation() {
    // A channel record whose topic claims u32::MAX bytes, and a schema whose data does.
    let channel = [
        1u16.to_le_bytes().as_slice(),
        &0u16.to_le_bytes(),
        &u32::MAX.to_le_bytes(),
        b"/x",
    ]
    .concat();
    let schema = [
        1u16.to_le_bytes().as_slice(),
        &1u32.to_le_bytes(),
        b"a",
        &0u32.to_le_bytes(),
        &u32::MAX.to_le_bytes(),
    ]
    .concat();
    for (opcode, body, what) in [(0x04u8, channel, "topic"), (0x03, schema, "schema data")] {
        let mut b = mcap::MAGIC.to_vec();
        b.push(opcode);
        b.extend_from_slice(&(body.len() as u64).to_le_bytes());
        b.extend_from_slice(&body);
        let err = BagSummary::from_bytes("x.mcap", b)
            .map(|_| ())
            .expect_err("corrupt");
        assert!(
            matches!(&err, ReadError::Corrupt { offset: 8, reason, .. } if reason.starts_with(what)),
            "{err}"
        );
    }
}

#[test]
fn every_truncation_of_a_bag_fails_cleanly() {
    for chunking in [Chunking::Zstd, Chunking::Unchunked] {
        let bytes = write_mem(&run(2), &labels(2), &config(chunking));
        // Every cut near the ends (magic, header, summary, footer), every 7th in between.
        let len = bytes.len();
        for cut in (0..len).filter(|&c| c < 256 || c + 256 > len || c % 7 == 0) {
            let short = bytes[..cut].to_vec();
            let r = McapDataset::from_bytes(vec![("cut.mcap".into(), short)], ReaderConfig::ssil());
            assert!(
                matches!(r, Err(ReadError::Truncated { .. } | ReadError::BadMagic { .. })),
                "{chunking:?} cut at {cut}: {:?}",
                r.map(|d| d.scenes().to_vec())
            );
        }
    }
}

#[test]
fn a_flipped_byte_in_an_uncompressed_chunk_fails_its_crc() {
    let frames = run(1);
    let bytes = write_mem(&frames, &[], &config(Chunking::Uncompressed));
    // Find the first cloud's point data (the golden-style x of point 0 = 1.0f32) and flip it.
    let x = 1.0f32.to_le_bytes();
    let at = bytes.windows(4).position(|w| w == x).expect("x in the data");
    let mut bad = bytes.clone();
    bad[at] ^= 0x40;
    let err = McapDataset::from_bytes(vec![("crc.mcap".into(), bad)], ReaderConfig::ssil())
        .map(|_| ())
        .expect_err("bad CRC");
    assert!(
        matches!(&err, ReadError::Corrupt { what: "chunk record", reason, .. } if reason.contains("CRC")),
        "{err}"
    );
}

/// One small bag per chunking, written once for all fuzz cases.
fn fuzz_bags() -> &'static [Vec<u8>] {
    static BAGS: std::sync::OnceLock<Vec<Vec<u8>>> = std::sync::OnceLock::new();
    BAGS.get_or_init(|| {
        [
            Chunking::Uncompressed,
            Chunking::Unchunked,
            Chunking::Zstd,
            Chunking::Lz4,
        ]
        .into_iter()
        .map(|c| write_mem(&run(2), &labels(2), &config(c)))
        .collect()
    })
}

proptest! {
    /// Random byte changes anywhere in a bag: opening it and reading every frame may fail, but
    /// never panics.
    #[test]
    fn corrupted_bags_never_panic(
        which in 0usize..4,
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let mut bytes = fuzz_bags()[which].clone();
        for (at, v) in flips {
            let i = at.index(bytes.len());
            bytes[i] = v;
        }
        let _ = BagSummary::from_bytes("fuzz.mcap", bytes.clone());
        if let Ok(ds) = McapDataset::from_bytes(vec![("fuzz.mcap".into(), bytes)], ReaderConfig::ssil()) {
            for i in 0..ds.scenes()[0].frames {
                let _ = ds.frame_with_report(0, i);
                let _ = ds.expert_label(0, i);
            }
        }
    }
}

#[test]
fn many_small_chunks_read_in_any_order() {
    // 2 KiB chunks: each frame spans chunks, and there are more chunks than the reader caches.
    let frames = run(12);
    let labels = labels(12);
    let cfg = WriterConfig {
        chunk_size_bytes: 2048,
        ..WriterConfig::default()
    };
    let bytes = write_mem(&frames, &labels, &cfg);
    let summary = BagSummary::from_bytes("small.mcap", bytes.clone()).expect("summary");
    assert!(summary.chunks > 8, "{} chunks", summary.chunks);
    assert_eq!(summary.count("/lidar/points"), 12);
    let ds = open(bytes, ReaderConfig::ssil());
    let order: Vec<usize> = (0..12).rev().chain([3, 9, 0, 11, 5]).collect();
    for i in order {
        assert_frame_eq(&ds.frame(0, i).expect("frame"), &frames[i]);
        assert_eq!(ds.expert_label(0, i).expect("label"), labels[i]);
    }
    assert_eq!(
        frames
            .iter()
            .filter(|f| f.instruction == Some(Instruction::Left))
            .count(),
        3
    );
}
