//! Writes the bags that `peers/check_mcap.py` decodes with the Python MCAP peers, and the values
//! it must find (`expected.json`). The expected values are computed here from the run's
//! definition, independently of the writer (the ROS conventions spelt out: steering positive =
//! left, the `base_link` heading = the SSIL heading + 90°, the LiDAR 1.2 m ahead of `base_link`).
//! Before writing `expected.json` it reads each bag back with [`McapDataset`] and checks the
//! frames, so a failure here is ours, a failure in Python is an interop one.
//!
//! ```text
//! cargo run -p dataset-mcap --example interop_bag -- target/interop-mcap
//! target/venv-mcap/bin/python crates/dataset-mcap/peers/check_mcap.py target/interop-mcap/expected.json
//! ```

#![allow(clippy::print_stdout, reason = "an example reports what it wrote")]
#![expect(
    clippy::cast_possible_truncation,
    clippy::cast_possible_wrap,
    reason = "the example builds timestamps and pixel bytes from small known counts"
)]

use std::f64::consts::FRAC_PI_2;
use std::path::PathBuf;
use std::process::ExitCode;

use dataset::{CameraImage, DrivingDataset, Frame, Instruction, LidarScan};
use dataset_mcap::{
    CameraEncoding, Chunking, ExpertLabel, ImageCompression, McapDataset, ReaderConfig, WriterConfig,
    write_run_file,
};
use image::{Rgb, RgbImage};
use nalgebra::{Translation3, UnitQuaternion};
use serde_json::{Value, json};
use spatial::{AxisConvention, Pose, Timestamp};

const T0_NS: i64 = 1_700_000_000_123_456_789;
const FRAMES: usize = 6;
const POINTS: [[f32; 3]; 4] = [
    [10.0, 1.0, -0.5],
    [5.0, -2.0, 0.25],
    [-3.5, 0.5, 1.0],
    [0.125, 20.0, -1.75],
];
const RING: [u16; 4] = [0, 1, 15, 31];
const TIME_S: [f32; 4] = [-0.1, -0.05, 0.0, 0.0125];
const INSTRUCTIONS: [Instruction; FRAMES] = [
    Instruction::FollowLane,
    Instruction::FollowLane,
    Instruction::Left,
    Instruction::Left,
    Instruction::Straight,
    Instruction::Right,
];

/// `ssil_msgs/msg/Instruction` codes of [`INSTRUCTIONS`] (CIL numbering).
const COMMANDS: [u8; FRAMES] = [2, 2, 3, 3, 5, 4];

fn stamp(i: usize) -> i64 {
    T0_NS + i as i64 * 100_000_000
}

fn heading_rad(i: usize) -> f64 {
    0.05 * i as f64
}

fn position_m(i: usize) -> [f64; 3] {
    let f = i as f64;
    [2.0 * f, 0.1 * f * f, 0.0]
}

fn intensity(i: usize) -> [f32; 4] {
    [i as f32 * 10.0, 0.5, 255.0, 7.0]
}

fn steering_right_rad(i: usize) -> f64 {
    0.1 * (i as f64 - 2.0)
}

fn label(i: usize) -> Option<ExpertLabel> {
    (i != 0).then(|| {
        let swa = 0.2 * i as f64 - 0.3;
        ExpertLabel {
            steering_wheel_angle_rad: swa,
            wheel_angle_rad: swa / 16.0,
        }
    })
}

fn image(i: usize) -> RgbImage {
    RgbImage::from_fn(4, 3, |x, y| Rgb([x as u8 * 50, y as u8 * 70, i as u8 * 30]))
}

fn run() -> Result<(Vec<Frame>, Vec<Option<ExpertLabel>>), String> {
    let mut frames = Vec::new();
    for (i, instruction) in INSTRUCTIONS.into_iter().enumerate() {
        let t = Timestamp(stamp(i));
        let scan = LidarScan::new(Some(t), POINTS.to_vec(), AxisConvention::Iso8855)
            .and_then(|s| s.with_intensity(intensity(i).to_vec()))
            .and_then(|s| s.with_ring(RING.to_vec()))
            .and_then(|s| s.with_time_offset_s(TIME_S.to_vec()))
            .map_err(|e| e.to_string())?;
        let [x, y, z] = position_m(i);
        frames.push(Frame {
            timestamp: t,
            camera: Some(CameraImage {
                timestamp: t + (-5_000_000),
                image: image(i),
            }),
            lidar: Some(scan),
            // 1.2 m ahead, 1.8 m up, axes aligned with base_link: in SSIL vehicle axes the LiDAR
            // frame (x forward) is R_z(+90°).
            vehicle_from_lidar: Some(Pose::from_parts(
                Translation3::new(0.0, 1.2, 1.8),
                UnitQuaternion::from_euler_angles(0.0, 0.0, FRAC_PI_2),
            )),
            steering_wheel_angle_rad: Some(steering_right_rad(i)),
            speed_mps: Some(5.0 + 0.5 * i as f64),
            instruction: Some(instruction),
            world_from_vehicle: Some(Pose::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_euler_angles(0.0, 0.0, heading_rad(i)),
            )),
        });
    }
    Ok((frames, (0..FRAMES).map(label).collect()))
}

/// What a ROS consumer must find, per frame.
fn expected_frame(i: usize) -> Value {
    let yaw_base = heading_rad(i) + FRAC_PI_2;
    let mut points = Vec::new();
    for (k, p) in POINTS.iter().enumerate() {
        points.push(json!([p[0], p[1], p[2], intensity(i)[k], RING[k], TIME_S[k]]));
    }
    json!({
        "stamp_ns": stamp(i),
        "camera_stamp_ns": stamp(i) - 5_000_000,
        "points": points,
        "base_link_position": position_m(i),
        "base_link_orientation_xyzw": [0.0, 0.0, (yaw_base / 2.0).sin(), (yaw_base / 2.0).cos()],
        "speed_mps": 5.0 + 0.5 * i as f64,
        "steering_wheel_angle_left_rad": -steering_right_rad(i),
        "command": COMMANDS[i],
        "expert_left_rad": label(i).map(|l| [-l.steering_wheel_angle_rad, -l.wheel_angle_rad]),
        "image_rgb": image(i).into_raw(),
    })
}

fn check_read_back(path: &std::path::Path, frames: &[Frame]) -> Result<(), String> {
    let ds = McapDataset::open(path, ReaderConfig::ssil()).map_err(|e| e.to_string())?;
    let scene = &ds.scenes()[0];
    let wanted = [
        "expert label: 1 of 6 frames have no message on /expert/steering within 50 ms; \
                   expert label is None there"
            .to_owned(),
    ];
    if scene.frames != frames.len() || scene.warnings != wanted {
        return Err(format!("{}: scene {scene:?}", path.display()));
    }
    for (i, want) in frames.iter().enumerate() {
        let got = ds.frame(0, i).map_err(|e| e.to_string())?;
        let close = |a: &Option<Pose>, b: &Option<Pose>| match (a, b) {
            (Some(a), Some(b)) => (a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-12,
            _ => false,
        };
        let exact = got.timestamp == want.timestamp
            && got.lidar == want.lidar
            && got.camera == want.camera
            && got.steering_wheel_angle_rad == want.steering_wheel_angle_rad
            && got.speed_mps == want.speed_mps
            && got.instruction == want.instruction;
        if !exact
            || !close(&got.world_from_vehicle, &want.world_from_vehicle)
            || !close(&got.vehicle_from_lidar, &want.vehicle_from_lidar)
        {
            return Err(format!(
                "{} frame {i}: read back {got:?}, wrote {want:?}",
                path.display()
            ));
        }
        let l = ds.expert_label(0, i).map_err(|e| e.to_string())?;
        if l != label(i) {
            return Err(format!("{} frame {i}: label {l:?}", path.display()));
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match write_all() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            println!("interop_bag: {e}");
            ExitCode::FAILURE
        }
    }
}

fn write_all() -> Result<(), String> {
    let dir = std::env::args_os()
        .nth(1)
        .map_or_else(|| PathBuf::from("target/interop-mcap"), PathBuf::from);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let (frames, labels) = run()?;
    let variants = [
        (
            "ssil_zstd.mcap",
            Chunking::Zstd,
            CameraEncoding::Compressed(ImageCompression::Png),
            "zstd",
        ),
        (
            "ssil_unchunked.mcap",
            Chunking::Unchunked,
            CameraEncoding::Compressed(ImageCompression::Png),
            "none",
        ),
        ("ssil_lz4_raw.mcap", Chunking::Lz4, CameraEncoding::Raw, "lz4"),
    ];
    let mut bags = Vec::new();
    for (name, chunking, camera, compression) in variants {
        let config = WriterConfig {
            chunking,
            camera,
            ..WriterConfig::default()
        };
        let path = dir.join(name);
        write_run_file(&path, &frames, &labels, &config).map_err(|e| e.to_string())?;
        check_read_back(&path, &frames)?;
        let camera_topic = match camera {
            CameraEncoding::Raw => {
                json!({"topic": "/camera/front/image_raw", "type": "sensor_msgs/msg/Image"})
            }
            CameraEncoding::Compressed(_) => {
                json!({"topic": "/camera/front/compressed", "type": "sensor_msgs/msg/CompressedImage"})
            }
        };
        bags.push(json!({"file": name, "compression": compression, "camera": camera_topic}));
        println!("wrote {} (read back: ok)", path.display());
    }
    let n = FRAMES;
    let expected = json!({
        "bags": bags,
        "profile": "ros2",
        "frame_ids": {"base_link": "base_link", "lidar": "lidar", "camera": "camera_front_optical_frame", "world": "map"},
        "topics": {
            "/lidar/points": {"type": "sensor_msgs/msg/PointCloud2", "count": n},
            "/ground_truth/odom": {"type": "nav_msgs/msg/Odometry", "count": n},
            "/vehicle/twist": {"type": "geometry_msgs/msg/TwistStamped", "count": n},
            "/vehicle/steering": {"type": "ssil_msgs/msg/Steering", "count": n},
            "/route/instruction": {"type": "ssil_msgs/msg/Instruction", "count": n},
            "/expert/steering": {"type": "ssil_msgs/msg/Steering", "count": n - 1},
            "/tf_static": {"type": "tf2_msgs/msg/TFMessage", "count": 1},
        },
        "camera_count": n,
        "lidar_fields": [["x", 0, 7, 1], ["y", 4, 7, 1], ["z", 8, 7, 1], ["intensity", 12, 7, 1], ["ring", 16, 4, 1], ["t", 20, 7, 1]],
        "point_step": 24,
        "tf_static": {"parent": "base_link", "child": "lidar", "translation": [1.2, 0.0, 1.8], "rotation_xyzw": [0.0, 0.0, 0.0, 1.0]},
        "frames": (0..n).map(expected_frame).collect::<Vec<_>>(),
    });
    let path = dir.join("expected.json");
    let text = serde_json::to_string_pretty(&expected).map_err(|e| e.to_string())?;
    std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}
