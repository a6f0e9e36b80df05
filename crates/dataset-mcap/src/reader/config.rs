//! The settings of [`McapDataset`] and what decoding a frame reports.

use spatial::AxisConvention;

use crate::index::ReadLimits;
use crate::point_cloud2::CloudFields;
use crate::topics::Topics;

#[cfg(doc)]
use super::McapDataset;

/// The stream whose messages define the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Reference {
    /// One frame per LiDAR sweep (the default; the frame time is the sweep's header stamp).
    #[default]
    Lidar,
    /// One frame per camera image.
    Camera,
    /// One frame per ground-truth pose (e.g. a bag with odometry only).
    GroundTruth,
}

/// Settings of [`McapDataset`].
#[derive(Debug, Clone, PartialEq)]
pub struct ReaderConfig {
    /// The topic of each stream (`None`: not read).
    pub topics: Topics,
    /// The stream that defines the frames.
    pub reference: Reference,
    /// Largest header-time difference between a frame and a message associated with it, ns.
    pub tolerance_ns: i64,
    /// Axis convention of the LiDAR frame (REP-103 [`AxisConvention::Iso8855`] for ROS).
    pub lidar_axes: AxisConvention,
    /// The vehicle frame of the bag (REP-103 axes): the root of the LiDAR's `/tf_static` chain,
    /// and the child of the ground-truth transform when the ground truth is a TF topic.
    pub base_frame: String,
    /// The fixed frame of the ground truth when [`Topics::ground_truth`] is a
    /// `tf2_msgs/msg/TFMessage` topic (`/tf`): its transforms `world_frame → base_frame` are the
    /// poses (a direct edge; chains through `/tf` are not resolved).
    pub world_frame: String,
    /// Names of the optional cloud fields.
    pub cloud_fields: CloudFields,
    /// Size limits for untrusted files.
    pub limits: ReadLimits,
}

impl ReaderConfig {
    /// The project's own bags, as [`crate::BagWriter`] writes them: 50 ms tolerance.
    #[must_use]
    pub fn ssil() -> Self {
        Self {
            topics: Topics::ssil(),
            reference: Reference::Lidar,
            tolerance_ns: 50_000_000,
            lidar_axes: AxisConvention::Iso8855,
            base_frame: "base_link".into(),
            world_frame: "map".into(),
            cloud_fields: CloudFields::default(),
            limits: ReadLimits::default(),
        }
    }

    /// A bag with only an odometry topic (`nav_msgs/msg/Odometry`, e.g. `/odom` of a nav2 run):
    /// one frame per message, with its pose as ground truth and its `twist.linear.x` as speed.
    #[must_use]
    pub fn odometry(topic: &str) -> Self {
        let mut topics = Topics::none();
        topics.ground_truth = Some(topic.to_owned());
        topics.speed = Some(topic.to_owned());
        Self {
            topics,
            reference: Reference::GroundTruth,
            ..Self::ssil()
        }
    }
}

impl Default for ReaderConfig {
    /// [`ReaderConfig::ssil`].
    fn default() -> Self {
        Self::ssil()
    }
}

/// What decoding a frame had to leave out (never silent).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct FrameReport {
    /// LiDAR points dropped for a NaN or infinite value.
    pub skipped_non_finite_points: usize,
    /// The LiDAR cloud's `frame_id`, when there is a cloud.
    pub lidar_frame_id: Option<String>,
    /// Why the LiDAR extrinsic is `None` although there is a cloud (no `/tf_static` entry).
    pub missing_extrinsic: Option<String>,
}
