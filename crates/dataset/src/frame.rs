//! The common driving frame and the [`DrivingDataset`] trait every adapter implements.

use std::fmt;

use spatial::{Pose, Timestamp};

use crate::LidarScan;

/// A high-level navigation instruction (CIL's command), issued ahead of intersections.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Instruction {
    /// Follow the lane (CIL command 2; CARLA `LANEFOLLOW`).
    FollowLane,
    /// Turn left at the next intersection (CIL 3).
    Left,
    /// Turn right at the next intersection (CIL 4).
    Right,
    /// Go straight through the next intersection (CIL 5).
    Straight,
}

impl Instruction {
    /// All instructions in one-hot order.
    pub const ALL: [Self; 4] = [Self::FollowLane, Self::Left, Self::Right, Self::Straight];

    /// Index into a one-hot vector / a branch of module selection: follow 0, left 1, right 2,
    /// straight 3.
    #[must_use]
    pub fn index(self) -> usize {
        match self {
            Self::FollowLane => 0,
            Self::Left => 1,
            Self::Right => 2,
            Self::Straight => 3,
        }
    }

    /// The instruction of a one-hot index.
    #[must_use]
    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }

    /// The lower-case name used in files and on the command line.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::FollowLane => "follow",
            Self::Left => "left",
            Self::Right => "right",
            Self::Straight => "straight",
        }
    }

    /// Parses [`Instruction::name`].
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|i| i.name() == name)
    }
}

impl fmt::Display for Instruction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A front-camera image (8-bit RGB) with its own capture time.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraImage {
    /// When the image was exposed.
    pub timestamp: Timestamp,
    /// The pixels.
    pub image: image::RgbImage,
}

/// One time step of a drive, as every adapter delivers it.
///
/// Units and frames: SI units; the vehicle frame is SSIL's (X right, Y forward, Z up);
/// steering is positive to the **right** (adapters flip left-positive sources).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// The frame's reference time (the LiDAR sweep's, where there is one).
    pub timestamp: Timestamp,
    /// The front camera, if recorded.
    pub camera: Option<CameraImage>,
    /// The LiDAR sweep in the **sensor** frame (see [`LidarScan::axes`]).
    pub lidar: Option<LidarScan>,
    /// Extrinsic of the LiDAR: `vehicle_from_lidar`, vehicle frame in SSIL axes.
    pub vehicle_from_lidar: Option<Pose>,
    /// Measured steering-wheel angle, radians, positive = right.
    pub steering_wheel_angle_rad: Option<f64>,
    /// Measured speed, m/s.
    pub speed_mps: Option<f64>,
    /// The high-level instruction in force.
    pub instruction: Option<Instruction>,
    /// Ground-truth `world_from_vehicle` (SSIL axes for the vehicle), where known.
    pub world_from_vehicle: Option<Pose>,
}

/// What an adapter knows about one scene (a continuous drive) before loading it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneInfo {
    /// The dataset's own name for it (`scene-0061`, `20180810_150607`, a bag's file name).
    pub name: String,
    /// Number of frames.
    pub frames: usize,
    /// Things the user must know: missing CAN data, skipped files (never silent).
    pub warnings: Vec<String>,
}

/// The error type of the trait: each adapter's own typed error, boxed.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A driving dataset: scenes of frames, loaded lazily.
pub trait DrivingDataset {
    /// A short name of the dataset kind (`kitti`, `nuscenes`, …).
    fn kind(&self) -> &'static str;
    /// The scenes, in a stable order.
    fn scenes(&self) -> &[SceneInfo];
    /// Loads frame `index` of scene `scene`.
    ///
    /// # Errors
    /// A missing or corrupt file, naming it and the field.
    fn frame(&self, scene: usize, index: usize) -> Result<Frame, BoxError>;

    /// Loads frame `index` of scene `scene` without its camera image (`camera` is `None`, every
    /// other field as [`Self::frame`] gives it): what odometry and labelling read. The default
    /// loads the whole frame and drops the image; adapters whose images cost a decode override
    /// it and never read them.
    ///
    /// # Errors
    /// As [`Self::frame`], less the camera's.
    fn frame_without_camera(&self, scene: usize, index: usize) -> Result<Frame, BoxError> {
        let mut frame = self.frame(scene, index)?;
        frame.camera = None;
        Ok(frame)
    }

    /// The duration of one LiDAR sweep, seconds, where the dataset's sensor fixes it (nuScenes'
    /// LIDAR_TOP spins at 20 Hz: 0.05 s). Odometry deskews a sweep without per-point times
    /// over it. `None` (the default): not known here; the odometry's setting applies.
    fn lidar_sweep_period_s(&self) -> Option<f64> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One scene of frames with a camera image each.
    struct OneScene(Vec<SceneInfo>);

    impl DrivingDataset for OneScene {
        fn kind(&self) -> &'static str {
            "test"
        }
        fn scenes(&self) -> &[SceneInfo] {
            &self.0
        }
        fn frame(&self, _scene: usize, index: usize) -> Result<Frame, BoxError> {
            let t = Timestamp::from_nanos(i64::try_from(index)? * 100_000_000);
            Ok(Frame {
                timestamp: t,
                camera: Some(CameraImage {
                    timestamp: t,
                    image: image::RgbImage::new(4, 2),
                }),
                speed_mps: Some(3.0),
                ..Frame::default()
            })
        }
    }

    #[test]
    fn the_default_frame_without_camera_is_the_frame_less_its_image() {
        let ds = OneScene(vec![SceneInfo {
            name: "s".into(),
            frames: 2,
            warnings: vec![],
        }]);
        let with = ds.frame(0, 1).expect("frame");
        let without = ds.frame_without_camera(0, 1).expect("frame");
        assert!(with.camera.is_some());
        assert_eq!(without, Frame { camera: None, ..with });
    }

    #[test]
    fn instruction_indices_and_names_round_trip() {
        for (i, ins) in Instruction::ALL.into_iter().enumerate() {
            assert_eq!(ins.index(), i);
            assert_eq!(Instruction::from_index(i), Some(ins));
            assert_eq!(Instruction::from_name(ins.name()), Some(ins));
        }
        assert_eq!(Instruction::from_index(4), None);
        assert_eq!(Instruction::from_name("Left"), None);
    }
}
