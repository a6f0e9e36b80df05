//! [`NuscenesConfig`]: what to read and how to associate it.

use dataset::InstructionRule;

use crate::Tolerance;

/// Which LIDAR_TOP records become frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSelection {
    /// The annotated key frames (2 Hz), one frame per sample, with the sample's own CAM_FRONT
    /// key frame (the devkit's `sample.data` association). This is what VAD labels.
    KeyFrames,
    /// Every LIDAR_TOP sweep of the scene (about 20 Hz), each with the CAM_FRONT image nearest
    /// in time within [`NuscenesConfig::camera_tolerance_us`].
    Sweeps,
}

/// Which body's future position decides the instruction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InstructionBody {
    /// The LIDAR_TOP origin in the current LIDAR_TOP frame, exactly as VAD does
    /// (`get_global_sensor_pose`; datasets.md §4).
    LidarTop,
    /// The ego origin (rear axle) in the current SSIL vehicle frame.
    Vehicle,
}

/// How the CAN bus signals are looked up at a frame's time (see [`Tolerance`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanConfig {
    /// `steeranglefeedback` (100 Hz).
    pub steering: Tolerance,
    /// `pose` (50 Hz), for the speed `vel[0]`.
    pub pose: Tolerance,
    /// `vehicle_monitor` (2 Hz), for the speed when `pose` is missing.
    pub vehicle_monitor: Tolerance,
}

impl Default for CanConfig {
    /// Interpolate across up to 5 missed messages; otherwise take the nearest message within
    /// half of that.
    fn default() -> Self {
        Self {
            steering: Tolerance {
                max_gap_us: 50_000,
                max_offset_us: 25_000,
            },
            pose: Tolerance {
                max_gap_us: 100_000,
                max_offset_us: 50_000,
            },
            vehicle_monitor: Tolerance {
                max_gap_us: 2_500_000,
                max_offset_us: 1_250_000,
            },
        }
    }
}

/// Everything [`crate::NuscenesDataset::open`] needs besides the data root.
#[derive(Debug, Clone, PartialEq)]
pub struct NuscenesConfig {
    /// The version folder under the data root: `v1.0-mini`, `v1.0-trainval`, `v1.0-test`.
    pub version: String,
    /// Key frames or all sweeps.
    pub frames: FrameSelection,
    /// Largest distance in time between a sweep and its CAM_FRONT image in
    /// [`FrameSelection::Sweeps`], µs (the camera runs at 12 Hz: 42 ms between images).
    pub camera_tolerance_us: i64,
    /// CAN bus association.
    pub can: CanConfig,
    /// The instruction rule (VAD's by default).
    pub instruction: InstructionRule,
    /// Whose future position the rule measures.
    pub instruction_body: InstructionBody,
}

impl NuscenesConfig {
    /// Key frames of `version`, VAD's instruction rule on the LIDAR_TOP origin, default CAN
    /// tolerances.
    #[must_use]
    pub fn new(version: &str) -> Self {
        Self {
            version: version.to_owned(),
            frames: FrameSelection::KeyFrames,
            camera_tolerance_us: 50_000,
            can: CanConfig::default(),
            instruction: InstructionRule::vad(),
            instruction_body: InstructionBody::LidarTop,
        }
    }

    /// [`NuscenesConfig::new`] for `v1.0-mini`.
    #[must_use]
    pub fn mini() -> Self {
        Self::new("v1.0-mini")
    }

    /// [`NuscenesConfig::new`] for `v1.0-trainval` (the 850 training scenes of the paper).
    #[must_use]
    pub fn trainval() -> Self {
        Self::new("v1.0-trainval")
    }

    /// [`NuscenesConfig::new`] for `v1.0-test` (the 150 test scenes of the paper).
    #[must_use]
    pub fn test() -> Self {
        Self::new("v1.0-test")
    }
}
