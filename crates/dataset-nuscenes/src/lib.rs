//! Reader for nuScenes (Caesar et al., CVPR 2020) and its CAN bus expansion, emitting
//! [`dataset::Frame`](::dataset::Frame)s through [`dataset::DrivingDataset`](::dataset::DrivingDataset).
//!
//! What it does:
//! - [`NuscenesTables`]: the JSON tables `scene`, `sample`, `sample_data`, `ego_pose`,
//!   `calibrated_sensor`, `sensor` and `log`, every token resolved and the devkit's
//!   `sample.data` index rebuilt (the raw JSON does not hold it); quaternions are read
//!   `[w, x, y, z]`;
//! - [`parse_pcd_bin`]: LIDAR_TOP `.pcd.bin` sweeps (N × 5 little-endian `f32`: x, y, z,
//!   intensity, ring) and [`parse_jpeg`]: CAM_FRONT images;
//! - [`parse_steer_angle_feedback`], [`parse_can_pose`], [`parse_vehicle_monitor`]: the CAN bus
//!   expansion files `can_bus/scene-XXXX_<message>.json`;
//! - [`NuscenesDataset`]: key frames (2 Hz) or all sweeps (about 20 Hz) of each scene with
//!   the transform chain sensor → ego → global in SSIL axes, the measured steering converted to
//!   SSIL's sign (positive = right; nuScenes is positive-left radians) and interpolated at the
//!   frame's time within [`CanConfig`]'s tolerances, the speed, and the VAD instruction from
//!   the future trajectory ([`dataset::InstructionRule`](::dataset::InstructionRule)). Scenes without CAN data get
//!   `steering = None` and a [`dataset::SceneInfo`](::dataset::SceneInfo) warning.
//!
//! What it does not do: no annotations (boxes, instances, maps, lidarseg), no radar or other
//! cameras than CAM_FRONT, no other CAN messages (`ms_imu`, `zoe_*`, `route`), no multi-sweep
//! accumulation, no de-skewing, no VAD feature tricks (its Singapore steering flip is not
//! applied to measured steering), no caching of decoded files and no logging. Only
//! [`NuscenesDataset`] and [`NuscenesTables::load`] touch the file system; the `parse_*`
//! functions are pure.

mod can;
mod config;
mod dataset;
mod error;
mod pcd_bin;
mod scene;
mod series;
mod tables;

pub use crate::dataset::NuscenesDataset;
pub use can::{
    CanPose, SteerAngleFeedback, VehicleMonitor, parse_can_pose, parse_steer_angle_feedback,
    parse_vehicle_monitor,
};
pub use config::{CanConfig, FrameSelection, InstructionBody, NuscenesConfig};
pub use error::{ConfigReason, NuscenesError};
pub use pcd_bin::{BYTES_PER_POINT, parse_jpeg, parse_pcd_bin};
pub use scene::CAN_BLACKLIST;
pub use series::Tolerance;
pub use tables::{NuscenesTables, TABLES, TableTexts};
