//! The streams a frame is assembled from, their indexed messages, and the association of a
//! frame with the message nearest to it (or the latest one before it).

use spatial::Timestamp;

use crate::cdr::RosMessage;
use crate::error::MessageLocation;
use crate::image_msgs::{CompressedImage, Image};
use crate::point_cloud2::PointCloud2;
use crate::pose_msgs::{Odometry, PoseStamped, PoseWithCovarianceStamped, TfMessage, TwistStamped};
use crate::ssil_msgs::{InstructionMsg, Steering};
use crate::topics::Topics;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Kind {
    PointCloud2,
    CompressedImage,
    Image,
    Odometry,
    PoseStamped,
    PoseWithCovarianceStamped,
    TwistStamped,
    Steering,
    Instruction,
    TfMessage,
}

impl Kind {
    pub(super) fn from_schema(name: &str) -> Option<Self> {
        Some(match name {
            PointCloud2::TYPE_NAME => Self::PointCloud2,
            CompressedImage::TYPE_NAME => Self::CompressedImage,
            Image::TYPE_NAME => Self::Image,
            Odometry::TYPE_NAME => Self::Odometry,
            PoseStamped::TYPE_NAME => Self::PoseStamped,
            PoseWithCovarianceStamped::TYPE_NAME => Self::PoseWithCovarianceStamped,
            TwistStamped::TYPE_NAME => Self::TwistStamped,
            Steering::TYPE_NAME => Self::Steering,
            InstructionMsg::TYPE_NAME => Self::Instruction,
            TfMessage::TYPE_NAME => Self::TfMessage,
            _ => return None,
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Stream {
    Lidar,
    Camera,
    GroundTruth,
    Speed,
    Steering,
    Instruction,
    Expert,
    TfStatic,
}

pub(super) const STREAMS: [Stream; 8] = [
    Stream::Lidar,
    Stream::Camera,
    Stream::GroundTruth,
    Stream::Speed,
    Stream::Steering,
    Stream::Instruction,
    Stream::Expert,
    Stream::TfStatic,
];

impl Stream {
    pub(super) fn slot(self) -> usize {
        self as usize
    }

    pub(super) fn name(self) -> &'static str {
        match self {
            Self::Lidar => "lidar",
            Self::Camera => "camera",
            Self::GroundTruth => "ground truth",
            Self::Speed => "speed",
            Self::Steering => "steering",
            Self::Instruction => "instruction",
            Self::Expert => "expert label",
            Self::TfStatic => "tf_static",
        }
    }

    pub(super) fn wanted(self) -> &'static str {
        match self {
            Self::Lidar => "sensor_msgs/msg/PointCloud2",
            Self::Camera => "sensor_msgs/msg/CompressedImage or sensor_msgs/msg/Image",
            Self::GroundTruth => {
                "nav_msgs/msg/Odometry, geometry_msgs/msg/PoseStamped, \
                 geometry_msgs/msg/PoseWithCovarianceStamped or tf2_msgs/msg/TFMessage"
            }
            Self::Speed => "geometry_msgs/msg/TwistStamped or nav_msgs/msg/Odometry",
            Self::Steering | Self::Expert => "ssil_msgs/msg/Steering",
            Self::Instruction => "ssil_msgs/msg/Instruction",
            Self::TfStatic => "tf2_msgs/msg/TFMessage",
        }
    }

    pub(super) fn accepts(self, kind: Kind) -> bool {
        match self {
            Self::Lidar => kind == Kind::PointCloud2,
            Self::Camera => matches!(kind, Kind::CompressedImage | Kind::Image),
            Self::GroundTruth => matches!(
                kind,
                Kind::Odometry | Kind::PoseStamped | Kind::PoseWithCovarianceStamped | Kind::TfMessage
            ),
            Self::Speed => matches!(kind, Kind::TwistStamped | Kind::Odometry),
            Self::Steering | Self::Expert => kind == Kind::Steering,
            Self::Instruction => kind == Kind::Instruction,
            Self::TfStatic => kind == Kind::TfMessage,
        }
    }

    /// The candidate topics of the stream, in order of preference.
    pub(super) fn topics(self, t: &Topics) -> Vec<&str> {
        fn opt(o: &Option<String>) -> Vec<&str> {
            o.as_deref().into_iter().collect()
        }
        match self {
            Self::Lidar => opt(&t.lidar),
            Self::Camera => {
                let mut v = opt(&t.camera_compressed);
                v.extend(opt(&t.camera_raw));
                v
            }
            Self::GroundTruth => opt(&t.ground_truth),
            Self::Speed => opt(&t.speed),
            Self::Steering => opt(&t.steering),
            Self::Instruction => opt(&t.instruction),
            Self::Expert => opt(&t.expert),
            Self::TfStatic => opt(&t.tf_static),
        }
    }
}

/// One indexed message.
#[derive(Debug, Clone, Copy)]
pub(super) struct Entry {
    pub(super) stamp: Timestamp,
    /// 0-based index among the topic's messages, in file order.
    pub(super) index: usize,
    pub(super) location: MessageLocation,
    pub(super) kind: Kind,
    /// For a TF message: which of its transforms.
    pub(super) transform: usize,
}

#[derive(Debug, Clone)]
pub(super) struct StreamIndex {
    pub(super) topic: String,
    /// Sorted by stamp (file order among equal stamps).
    pub(super) entries: Vec<Entry>,
}

/// The index of the entry nearest to `t` within `tol` (the earlier one on a tie).
pub(super) fn nearest(entries: &[Entry], t: Timestamp, tol: i64) -> Option<usize> {
    let i = entries.partition_point(|e| e.stamp < t);
    let before = i.checked_sub(1).map(|j| (j, t - entries[j].stamp));
    let after = entries.get(i).map(|e| (i, e.stamp - t));
    let best = match (before, after) {
        (Some(b), Some(a)) => Some(if a.1 < b.1 { a } else { b }),
        (b, a) => b.or(a),
    };
    best.filter(|&(_, dt)| dt <= tol).map(|(j, _)| j)
}

/// The index of the latest entry at or before `t + tol`.
pub(super) fn latest(entries: &[Entry], t: Timestamp, tol: i64) -> Option<usize> {
    let limit = t + tol;
    entries.partition_point(|e| e.stamp <= limit).checked_sub(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(stamps: &[i64]) -> Vec<Entry> {
        stamps
            .iter()
            .enumerate()
            .map(|(index, &s)| Entry {
                stamp: Timestamp(s),
                index,
                location: MessageLocation::Record { offset: 0 },
                kind: Kind::Steering,
                transform: 0,
            })
            .collect()
    }

    #[test]
    fn nearest_respects_the_tolerance_and_prefers_the_earlier_on_ties() {
        let e = entries(&[100, 200, 300]);
        assert_eq!(nearest(&e, Timestamp(190), 50), Some(1));
        assert_eq!(nearest(&e, Timestamp(150), 50), Some(0));
        assert_eq!(nearest(&e, Timestamp(151), 50), Some(1));
        assert_eq!(nearest(&e, Timestamp(400), 50), None);
        assert_eq!(nearest(&e, Timestamp(40), 50), None);
        assert_eq!(nearest(&[], Timestamp(0), 50), None);
    }

    #[test]
    fn latest_is_the_instruction_in_force() {
        let e = entries(&[100, 200]);
        assert_eq!(latest(&e, Timestamp(99), 0), None);
        assert_eq!(latest(&e, Timestamp(150), 0), Some(0));
        assert_eq!(latest(&e, Timestamp(190), 10), Some(1));
        assert_eq!(latest(&e, Timestamp(1_000), 0), Some(1));
    }
}
