//! The LiDAR scan type that every dataset adapter (`dataset-kitti`, `dataset-pcd`, ...) emits
//! and that LiDAR odometry consumes.
//!
//! What it does: [`LidarScan`] holds one sweep's points in the **sensor frame** (metres, `f32`),
//! the optional per-point columns (intensity, ring, time offset) and the axis convention of the
//! sensor frame, and checks on construction that every column has one value per point and that
//! every coordinate and float value is finite.
//!
//! What it does not do: no file or network IO, no format parsing, no frame conversion, no
//! de-skewing or filtering. Every function takes and returns values.

mod scan;

pub use scan::{Column, LidarScan, ScanError};
