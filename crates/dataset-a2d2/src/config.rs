//! [`A2d2Config`]: what to read and how to associate it.

use dataset::InstructionRule;

use crate::Tolerance;

/// Everything [`crate::A2d2Dataset::open`] needs besides the data root.
#[derive(Debug, Clone, PartialEq)]
pub struct A2d2Config {
    /// The subset folder under the data root (`camera_lidar`, the raw sensor-fusion set).
    pub subset_dir: String,
    /// The camera view whose images and LiDAR folder are read (`front_center`); its folders are
    /// `camera/cam_<view>/` and `lidar/cam_<view>/`.
    pub camera: String,
    /// Keep only the points of these LiDARs (names from the frame's `lidar_ids`:
    /// `front_center`, `front_left`, `front_right`, `rear_left`, `rear_right`); `None` keeps
    /// every point of the view's file.
    pub lidars: Option<Vec<String>>,
    /// Lookup of `steering_angle_calculated` (and its sign) at the frame time.
    pub steering: Tolerance,
    /// Lookup of `vehicle_speed`.
    pub speed: Tolerance,
    /// Added to `cam_tstamp` before looking bus signals up, µs. A2D2 does not say in which
    /// direction the cameras' `tstamp_delay` applies (datasets.md §2.7); the default is 0.
    pub bus_time_offset_us: i64,
    /// The instruction rule, applied to the dead-reckoned trajectory.
    pub instruction: InstructionRule,
    /// Time step of the dead reckoning of speed and yaw rate, µs.
    pub dead_reckoning_step_us: i64,
}

impl A2d2Config {
    /// Front-centre camera, every LiDAR point of its file, bus lookups interpolating across up to
    /// 100 ms and reaching 50 ms to the nearest sample, VAD's instruction rule, 10 ms dead
    /// reckoning.
    #[must_use]
    pub fn new() -> Self {
        let tol = Tolerance {
            max_gap_us: 100_000,
            max_offset_us: 50_000,
        };
        Self {
            subset_dir: "camera_lidar".to_owned(),
            camera: "front_center".to_owned(),
            lidars: None,
            steering: tol,
            speed: tol,
            bus_time_offset_us: 0,
            instruction: InstructionRule::vad(),
            dead_reckoning_step_us: 10_000,
        }
    }

    /// The paper's input: [`A2d2Config::new`] with the points of the front-left, front-centre
    /// and front-right LiDARs only.
    #[must_use]
    pub fn paper() -> Self {
        Self {
            lidars: Some(
                ["front_left", "front_center", "front_right"]
                    .map(str::to_owned)
                    .to_vec(),
            ),
            ..Self::new()
        }
    }

    /// The token of the camera in file names: `front_center` → `frontcenter`.
    #[must_use]
    pub fn camera_token(&self) -> String {
        self.camera.replace('_', "")
    }
}

impl Default for A2d2Config {
    fn default() -> Self {
        Self::new()
    }
}
