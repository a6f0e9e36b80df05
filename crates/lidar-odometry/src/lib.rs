//! h1 of SSIL: the pose of every LiDAR sweep from the sweeps alone.
//!
//! The design follows KISS-ICP's split by concern (methods.md §B): [`preprocess`] (range crop,
//! voxel downsampling), [`deskew`] (constant-velocity motion compensation), [`VoxelMap`] (a
//! voxel hash with bounded points per voxel and far voxels dropped), [`AdaptiveThreshold`]
//! (correspondence distance from the observed model error), [`registration`] (robust Gauss–Newton
//! on SE(3)), and [`Odometry`], the per-sweep pipeline that ties them together.
//!
//! Three residuals are available ([`Residual`]): KISS-ICP's point-to-point with a Geman–McClure
//! kernel; point-to-plane against per-voxel normals, which falls back to a down-weighted
//! point-to-point where a voxel is not planar (the default, chosen by measurement: see
//! ARCHITECTURE.md); and A-LOAM's edge/plane features ([`loam`]), the paper's choice. Every frame returns a [`FrameResult`] with its pose, the iteration
//! count, whether registration converged, and a [`Degeneracy`] measure — the smallest
//! eigenvalues of the point-to-plane normal matrix along translation and rotation — so labels can
//! be flagged where the scene is feature-poor (the paper's first limitation).
//!
//! What it does not do: no file IO, no dataset formats (it takes [`dataset::LidarScan`] values), no
//! loop closure or global mapping, no printing. Poses are `first_from_sensor`: the sensor pose in
//! the frame of the first sweep, in the sensor's own axes.

mod adaptive_threshold;
mod config;
pub mod deskew;
mod error;
pub mod loam;
mod odometry;
pub mod preprocess;
pub mod registration;
pub use registration::RegistrationParams;
mod voxel_map;

pub use adaptive_threshold::AdaptiveThreshold;
pub use config::{DeskewMode, OdometryConfig, Residual};
pub use error::{ConfigReason, OdometryError};
pub use odometry::{FrameResult, FrameWarning, Odometry};
pub use registration::{Degeneracy, Registration};
pub use voxel_map::{Candidates, VoxelMap};

/// A 3-D point in metres, `f64`.
pub type Point = nalgebra::Vector3<f64>;
