//! Frames, time and trajectories: the vocabulary every other crate of ssil-rs speaks.
//!
//! What it does:
//! - names the three axis conventions the project meets ([`AxisConvention`]: SSIL's vehicle frame
//!   X right / Y forward / Z up, ISO 8855 x forward / y left / z up, and the KITTI camera
//!   x right / y down / z forward) and converts poses between them explicitly;
//! - [`Timestamp`]: time as `i64` nanoseconds, never floating-point seconds inside the project;
//! - [`Trajectory`]: sensor-to-world poses (`world_from_sensor`), optionally timestamped;
//! - the KITTI pose text (`3×4` row-major per line) and TUM text (`t tx ty tz qx qy qz qw`),
//!   parsed from `&str` and written to `String`, with errors that name the 1-based line ([`text`]);
//! - trajectory metrics after `evo` and the KITTI devkit ([`metrics`]): APE with optional
//!   SE(3)/Sim(3) Umeyama alignment, RPE with a delta in frames or metres, KITTI segment errors.
//!
//! What it does not do: no file or network IO, no clocks, no logging, no dataset formats
//! (those live in the `dataset-*` crates). Every function takes and returns values.
//!
//! Naming: a pose is `target_from_source`, so `p_world = world_from_sensor * p_sensor` reads right.

mod frames;
pub mod metrics;
pub mod text;
mod time;
mod trajectory;

pub use frames::{AxisConvention, planar_yaw_rad};
pub use time::{Timestamp, TimestampError};
pub use trajectory::{Trajectory, TrajectoryError};

/// A rigid transform in 3-D (rotation + translation), `f64`, named `target_from_source` where used.
pub type Pose = nalgebra::Isometry3<f64>;
