//! Reader for the KITTI odometry benchmark layout.
//!
//! What it does:
//! - [`parse_velodyne_bin`]: a `velodyne/NNNNNN.bin` scan (little-endian `f32` ×4 per point:
//!   x, y, z, reflectance) into a [`dataset::LidarScan`] in the velodyne frame
//!   ([`spatial::AxisConvention::Iso8855`]: x forward, y left, z up), reflectance as intensity;
//! - [`parse_calib`]: `calib.txt` (`P0`..`P3` and `Tr` = `cam0_from_velo`);
//! - [`KittiSequence`]: opens a sequence folder (flat, or the official
//!   `dataset/sequences/NN` + `dataset/poses/NN.txt`), checks that scans are numbered
//!   `0..n` without gaps and that `times.txt` has one line per scan, reads scans with their
//!   timestamps, and gives the ground truth re-expressed in the velodyne frame.
//!
//! What it does not do: no images, no rectification or projection, no conversion to SSIL axes
//! (callers use [`spatial::AxisConvention`]), no de-skewing (KITTI odometry scans are already
//! motion-compensated), no caching and no logging. Only [`KittiSequence`] touches the file
//! system; the `parse_*` functions are pure.

mod calib;
mod error;
mod sequence;
mod velodyne;

pub use calib::{KittiCalib, parse_calib};
pub use error::KittiError;
pub use sequence::KittiSequence;
pub use velodyne::{BYTES_PER_POINT, VERTICAL_OFFSET_DEG, correct_vertical_angle, parse_velodyne_bin};
