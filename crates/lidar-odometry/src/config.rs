//! One flat configuration with named presets.

use crate::error::{ConfigReason, OdometryError};

/// The ring counts A-LOAM's feature extraction knows ([`OdometryConfig::loam_beams`]).
const LOAM_BEAMS: [u16; 3] = [16, 32, 64];

/// The residual minimised by registration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Residual {
    /// KISS-ICP: point to nearest map point, Geman–McClure kernel.
    PointToPoint,
    /// Point to the plane of the nearest map point's voxel (its normal from the voxel's points);
    /// point-to-point where that voxel is not planar. Same kernel.
    PointToPlane,
    /// A-LOAM: edge and plane features per ring, point-to-line and point-to-plane against
    /// feature maps, Huber 0.1 (methods.md §A).
    LoamFeatures,
}

/// How sweeps are motion-compensated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DeskewMode {
    /// No compensation (KITTI odometry scans are already compensated).
    Off,
    /// Per-point times from the scan (`time_offset_s`), or from the azimuth when a scan has
    /// none (a spinning sensor turning clockwise seen from above, as Velodynes do). A scan with
    /// neither per-point times nor a timestamp is left as it is: the time since the previous
    /// sweep is unknown (keyframes are several sweeps apart), as KISS-ICP does without times.
    Auto {
        /// Duration of one sweep in seconds, for azimuth-derived times (0.1 s at 10 Hz).
        sweep_period_s: f64,
    },
}

/// Settings of [`crate::Odometry`]. Defaults are KISS-ICP's (methods.md §B.1) except where noted.
#[derive(Debug, Clone, PartialEq)]
pub struct OdometryConfig {
    /// Points farther than this are dropped, metres (KISS-ICP 100).
    pub max_range_m: f64,
    /// Points nearer than this are dropped, metres (KISS-ICP 0; 0.5 here for the ego vehicle's
    /// own returns, a common setting of real sensors).
    pub min_range_m: f64,
    /// Voxel size of the local map, metres (KISS-ICP `max_range / 100`).
    pub voxel_size_m: f64,
    /// Points kept per map voxel (20).
    pub max_points_per_voxel: usize,
    /// The map is fed the sweep downsampled at this fraction of the voxel size (KISS-ICP α 0.5).
    pub map_downsample_factor: f64,
    /// Registration uses the sweep downsampled at this multiple of the voxel size (β 1.5).
    pub source_downsample_factor: f64,
    /// Initial correspondence threshold σ0, metres (2.0).
    pub initial_threshold_m: f64,
    /// Model errors below this do not update the adaptive threshold, metres (0.1).
    pub min_motion_m: f64,
    /// Floor of the kernel annealing, metres: registration starts at the adaptive σ and halves the
    /// kernel after each convergence down to this (KISS-ICP: no annealing, i.e. a floor ≥ σ).
    pub kernel_floor_m: f64,
    /// Weight of point-to-point residuals on non-planar voxels in point-to-plane mode (0.3 in the default preset).
    pub point_weight: f64,
    /// Register against a coarse map (4 voxels wide) first while the motion is uncertain by more
    /// than two voxels, on sparse sweeps (over 0.15 s apart or steps over 1.5 voxels) and the
    /// first sweeps (KISS-ICP: no).
    pub coarse_stage: bool,
    /// For the second sweep, which has no velocity estimate, try starting points every metre up
    /// to this far ahead (metres; 0 = off, KISS-ICP).
    pub forward_search_m: f64,
    /// LOAM: beams of the sensor, for rings from elevation when a scan has no ring column
    /// (16, 32 or 64).
    pub loam_beams: u16,
    /// Gauss–Newton iteration cap (500).
    pub max_iterations: usize,
    /// Convergence when the update's norm falls below this (1e-4).
    pub convergence: f64,
    /// Residual.
    pub residual: Residual,
    /// Motion compensation.
    pub deskew: DeskewMode,
    /// Deskew passes per deskewed sweep (count, ≥ 1; point-to-point and point-to-plane residuals).
    /// The first deskews with the previous step's motion (constant velocity, KISS-ICP: 1 pass);
    /// each further pass deskews the raw sweep again with the motion just registered for this
    /// step and refines the pose with the narrow kernel. 2 in the default preset: between 2 Hz
    /// keyframes the velocity changes over the 0.5 s step, and the sweep sheared by the old
    /// yaw rate registers with a wrong yaw.
    pub deskew_passes: usize,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        Self::point_to_plane()
    }
}

impl OdometryConfig {
    /// KISS-ICP's defaults: point-to-point, voxel 1 m, 20 points per voxel, σ0 2 m.
    #[must_use]
    pub fn kiss_icp() -> Self {
        Self {
            max_range_m: 100.0,
            min_range_m: 0.5,
            voxel_size_m: 1.0,
            max_points_per_voxel: 20,
            map_downsample_factor: 0.5,
            source_downsample_factor: 1.5,
            initial_threshold_m: 2.0,
            min_motion_m: 0.1,
            kernel_floor_m: f64::INFINITY,
            point_weight: 1.0,
            coarse_stage: false,
            forward_search_m: 0.0,
            loam_beams: 64,
            max_iterations: 500,
            convergence: 1e-4,
            residual: Residual::PointToPoint,
            deskew: DeskewMode::Auto { sweep_period_s: 0.1 },
            deskew_passes: 1,
        }
    }

    /// The project's default: KISS-ICP's map and adaptive threshold with the point-to-plane
    /// residual (non-planar correspondences kept at 0.3 of the weight), a denser registration
    /// sample (source voxels of 1 × the map voxel, not 1.5) and kernel annealing down to half a
    /// voxel (see `cargo xtask bench odometry` and the synthetic tests).
    #[must_use]
    pub fn point_to_plane() -> Self {
        Self {
            residual: Residual::PointToPlane,
            source_downsample_factor: 1.0,
            kernel_floor_m: 0.5,
            point_weight: 0.3,
            coarse_stage: true,
            forward_search_m: 6.0,
            deskew_passes: 2,
            ..Self::kiss_icp()
        }
    }

    /// A-LOAM's scan-to-map feature odometry: edge map 0.4 m, plane map 0.8 m (the HDL-64
    /// settings), Huber 0.1, correspondences re-associated every iteration.
    #[must_use]
    pub fn loam() -> Self {
        Self {
            residual: Residual::LoamFeatures,
            max_iterations: 30,
            ..Self::kiss_icp()
        }
    }

    /// Checks the settings.
    ///
    /// # Errors
    /// [`OdometryError::InvalidConfig`] naming the first setting that is out of its domain.
    pub fn validate(&self) -> Result<(), OdometryError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        let bad = |field, reason| Err(OdometryError::config(field, reason));
        let not_positive = |field, value| bad(field, ConfigReason::NotPositive { value });
        let too_small = |field, value, min| bad(field, ConfigReason::TooSmall { value, min });
        let out_of_range = |field, value, range| bad(field, ConfigReason::OutOfRange { value, range });
        if !(pos(self.max_range_m) && nonneg(self.min_range_m) && self.min_range_m < self.max_range_m) {
            return match (pos(self.max_range_m), nonneg(self.min_range_m)) {
                (false, _) => not_positive("max_range_m", self.max_range_m),
                (true, false) => out_of_range("min_range_m", self.min_range_m, "[0, ∞)"),
                (true, true) => bad(
                    "min_range_m",
                    ConfigReason::Relation {
                        value: self.min_range_m,
                        rule: "below",
                        other: "max_range_m",
                        other_value: self.max_range_m,
                    },
                ),
            };
        }
        if !pos(self.voxel_size_m) {
            return not_positive("voxel_size_m", self.voxel_size_m);
        }
        if !pos(self.map_downsample_factor) {
            return not_positive("map_downsample_factor", self.map_downsample_factor);
        }
        if !pos(self.source_downsample_factor) {
            return not_positive("source_downsample_factor", self.source_downsample_factor);
        }
        if self.max_points_per_voxel == 0 {
            return too_small("max_points_per_voxel", self.max_points_per_voxel, 1);
        }
        if !pos(self.initial_threshold_m) {
            return not_positive("initial_threshold_m", self.initial_threshold_m);
        }
        if !nonneg(self.min_motion_m) {
            return out_of_range("min_motion_m", self.min_motion_m, "[0, ∞)");
        }
        if !nonneg(self.forward_search_m) || self.forward_search_m > 50.0 {
            return out_of_range("forward_search_m", self.forward_search_m, "[0, 50]");
        }
        if !LOAM_BEAMS.contains(&self.loam_beams) {
            return bad(
                "loam_beams",
                ConfigReason::NotOneOf {
                    value: self.loam_beams,
                    allowed: &LOAM_BEAMS,
                },
            );
        }
        if !nonneg(self.point_weight) {
            return out_of_range("point_weight", self.point_weight, "[0, ∞)");
        }
        if self.kernel_floor_m.is_nan() || self.kernel_floor_m <= 0.0 {
            // Infinity is accepted: it disables annealing.
            return out_of_range("kernel_floor_m", self.kernel_floor_m, "(0, ∞]");
        }
        if self.deskew_passes == 0 {
            return too_small("deskew_passes", self.deskew_passes, 1);
        }
        if self.max_iterations == 0 {
            return too_small("max_iterations", self.max_iterations, 1);
        }
        if !pos(self.convergence) {
            return not_positive("convergence", self.convergence);
        }
        if let DeskewMode::Auto { sweep_period_s } = self.deskew
            && !pos(sweep_period_s)
        {
            return not_positive("sweep_period_s", sweep_period_s);
        }
        Ok(())
    }
}
