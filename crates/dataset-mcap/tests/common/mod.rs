//! Shared fixtures: the datasets.md §5.5 golden vector and a small synthetic run.

#![allow(dead_code, reason = "each test binary uses a different part")]
#![expect(
    clippy::cast_possible_truncation,
    clippy::cast_possible_wrap,
    reason = "fixtures build timestamps and pixel bytes from small known counts"
)]

use std::io::Cursor;

use dataset::{CameraImage, Frame, Instruction, LidarScan};
use dataset_mcap::{ExpertLabel, WriterConfig, write_run};
use image::{Rgb, RgbImage};
use nalgebra::{Translation3, UnitQuaternion};
use spatial::{AxisConvention, Pose, Timestamp};

/// datasets.md §5.5: stamp 1700000000 s + 123456789 ns, frame "lidar", 2 points x/y/z/intensity
/// (1, 2, 3, 0.5) and (−1, 0, 0.25, 7), point_step 16, is_dense.
pub const GOLDEN_CLOUD_HEX: &str = "\
    00010000 00f15365 15cd5b07 06000000 6c696461 72000000 01000000 02000000 04000000 02000000 \
    78000000 00000000 07000000 01000000 02000000 79000000 04000000 07000000 01000000 02000000 \
    7a000000 08000000 07000000 01000000 0a000000 696e7465 6e736974 79000000 0c000000 07000000 \
    01000000 00000000 10000000 20000000 20000000 0000803f 00000040 00004040 0000003f 000080bf \
    00000000 0000803e 0000e040 01";

pub const GOLDEN_STAMP: Timestamp = Timestamp(1_700_000_000_123_456_789);

pub fn golden_cloud_bytes() -> Vec<u8> {
    let hex: String = GOLDEN_CLOUD_HEX.split_whitespace().collect();
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex"))
        .collect()
}

pub fn golden_scan() -> LidarScan {
    LidarScan::new(
        Some(GOLDEN_STAMP),
        vec![[1.0, 2.0, 3.0], [-1.0, 0.0, 0.25]],
        AxisConvention::Iso8855,
    )
    .and_then(|s| s.with_intensity(vec![0.5, 7.0]))
    .expect("valid scan")
}

pub const T0: i64 = 1_700_000_000_000_000_000;
pub const DT: i64 = 100_000_000;

pub fn image(i: usize) -> RgbImage {
    RgbImage::from_fn(5, 4, |x, y| {
        Rgb([x as u8 * 40, y as u8 * 60, (i as u8).wrapping_mul(20)])
    })
}

pub fn scan(i: usize, t: Timestamp) -> LidarScan {
    let f = i as f32;
    LidarScan::new(
        Some(t),
        vec![[1.0 + f, 2.0, 3.0], [-4.5, 0.0, 0.25 * f], [0.0, -7.0, 1e-3]],
        AxisConvention::Iso8855,
    )
    .and_then(|s| s.with_intensity(vec![f, 0.5, 255.0]))
    .and_then(|s| s.with_ring(vec![0, 7, 63]))
    .and_then(|s| s.with_time_offset_s(vec![-0.05, 0.0, 0.025]))
    .expect("valid scan")
}

pub fn vehicle_from_lidar() -> Pose {
    Pose::from_parts(
        Translation3::new(0.1, 1.5, 1.9),
        UnitQuaternion::from_euler_angles(0.01, -0.02, std::f64::consts::FRAC_PI_2 + 0.03),
    )
}

pub fn world_from_vehicle(i: usize) -> Pose {
    let f = i as f64;
    Pose::from_parts(
        Translation3::new(100.0 + 3.0 * f, -20.0 + 0.2 * f * f, 0.5),
        UnitQuaternion::from_euler_angles(0.001, 0.002, 0.3 + 0.04 * f),
    )
}

/// `n` frames at 10 Hz with every stream filled; the camera 7 ms before the sweep.
pub fn run(n: usize) -> Vec<Frame> {
    (0..n)
        .map(|i| {
            let t = Timestamp(T0 + i as i64 * DT);
            Frame {
                timestamp: t,
                camera: Some(CameraImage {
                    timestamp: t + (-7_000_000),
                    image: image(i),
                }),
                lidar: Some(scan(i, t)),
                vehicle_from_lidar: Some(vehicle_from_lidar()),
                steering_wheel_angle_rad: Some(0.25 * i as f64 - 0.5),
                speed_mps: Some(3.0 + i as f64),
                instruction: Instruction::from_index(i % 4),
                world_from_vehicle: Some(world_from_vehicle(i)),
            }
        })
        .collect()
}

/// A label for every frame but the first.
pub fn labels(n: usize) -> Vec<Option<ExpertLabel>> {
    (0..n)
        .map(|i| {
            (i > 0).then(|| ExpertLabel {
                steering_wheel_angle_rad: 0.3 * i as f64 - 0.6,
                wheel_angle_rad: (0.3 * i as f64 - 0.6) / 15.5,
            })
        })
        .collect()
}

pub fn write_mem(frames: &[Frame], labels: &[Option<ExpertLabel>], config: &WriterConfig) -> Vec<u8> {
    write_run(Cursor::new(Vec::new()), frames, labels, config)
        .expect("writes")
        .into_inner()
}
