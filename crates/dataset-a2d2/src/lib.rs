//! Reader for A2D2 (the Audi Autonomous Driving Dataset), sensor-fusion `camera_lidar` set,
//! emitting [`dataset::Frame`](::dataset::Frame)s through [`dataset::DrivingDataset`](::dataset::DrivingDataset).
//!
//! What it does:
//! - [`parse_npy`]: NPY 1.0 / 2.0 / 3.0 arrays (the header length is read, never assumed) of
//!   little-endian floats and integers and `|b1` booleans; [`parse_npz`]: the LiDAR `.npz`
//!   (a ZIP of `.npy` members, DEFLATE or stored) in both key sets (`pcloud_points` /
//!   `pcloud_attr.*` and `points` / `reflectance` / …), dropping `valid == false` points and
//!   counting them;
//! - [`parse_camera_frame`]: the camera sidecar JSON; [`parse_cams_lidars`] and [`View`]: the
//!   sensor configuration and the view maths (axes are the columns, y re-orthogonalised
//!   against x, norms below 1e-10 rejected), with every sensor's `vehicle_from_sensor`
//!   ([`SensorConfig::sensor_poses`]); [`cloud_to_vehicle`]: points from the camera view
//!   frame to the vehicle frame, then to SSIL axes;
//! - [`parse_bus_signals`]: steering (signed with its `_sign` signal, the 614.10 / 614.25
//!   sentinels invalid), speed and yaw rate, each on its own time base, looked up at
//!   `cam_tstamp` (the shared master clock) and converted to SSIL (steering positive = right,
//!   radians; m/s);
//! - [`DeadReckoning`]: the planar track from speed and yaw rate, from which
//!   [`dataset::InstructionRule`](::dataset::InstructionRule) (VAD's rule) gives each frame's instruction;
//! - [`A2d2Dataset`]: the drives of a local copy, with missing files and signals reported as
//!   [`dataset::SceneInfo`](::dataset::SceneInfo) warnings and typed errors from `frame()`.
//!
//! What it does not do: no semantic-set layout (`camera_lidar_semantic*`, whose npz key set
//! [`parse_npz`] nevertheless reads), no labels or boxes, no undistortion or projection, no
//! other cameras' images in one frame, no GNSS, no application of `tstamp_delay` (only a
//! configurable offset, default 0), no steering ratio (the road-wheel angle is not derived),
//! no ground-truth poses (A2D2 has none), no caching and no logging. Only [`A2d2Dataset`]
//! touches the file system; the `parse_*` functions are pure.

mod bus;
mod config;
mod dataset;
mod dead_reckoning;
mod error;
mod npy;
mod npz;
mod scene;
mod sidecar;
mod view;

pub use crate::dataset::{A2d2Cloud, A2d2Dataset, CAMS_LIDARS, cloud_to_vehicle, parse_png};
pub use bus::{BusSignals, SIGNALS, STEERING_ERROR_DEG, STEERING_INIT_DEG, Tolerance, parse_bus_signals};
pub use config::A2d2Config;
pub use dead_reckoning::{DeadReckoning, MAX_STEPS};
pub use error::{A2d2Error, ConfigReason};
pub use npy::{NpyArray, NpyData, NpyError, parse_npy};
pub use npz::{MAX_MEMBER_BYTES, NpzCloud, NpzKeySet, parse_npz};
pub use sidecar::{CameraFrame, parse_camera_frame};
pub use view::{
    CameraConfig, MIN_AXIS_NORM, SensorConfig, SensorKind, SensorPose, View, parse_cams_lidars,
    transform_from_to,
};
