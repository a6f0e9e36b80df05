//! Poses and motion: `geometry_msgs` (Pose, PoseStamped, PoseWithCovarianceStamped, TwistStamped,
//! TransformStamped), `tf2_msgs/msg/TFMessage` and `nav_msgs/msg/Odometry`.
//!
//! The wire structs mirror the messages field by field (quaternions in ROS order **x, y, z, w**);
//! [`RosPose::to_pose`] and [`RosPose::from_pose`] convert to the project's [`Pose`].

use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use spatial::Pose;

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::CdrError;
use crate::header::Header;

/// How far a quaternion's norm may be from 1 before it is refused rather than normalised.
const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// `geometry_msgs/msg/Pose`: `Point position`, `Quaternion orientation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RosPose {
    /// `position.{x,y,z}`, metres.
    pub position: [f64; 3],
    /// `orientation.{x,y,z,w}`.
    pub orientation_xyzw: [f64; 4],
}

impl RosPose {
    /// The pose of a transform `parent_from_child` (the child's origin and axes in the parent).
    #[must_use]
    pub fn from_pose(parent_from_child: &Pose) -> Self {
        let t = parent_from_child.translation.vector;
        let q = parent_from_child.rotation;
        Self {
            position: [t.x, t.y, t.z],
            orientation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }

    /// The transform `parent_from_child`. A quaternion within 10⁻³ of unit norm is normalised.
    ///
    /// # Errors
    /// [`CdrError::InvalidValue`] for a non-finite value or a quaternion far from unit norm
    /// (`(0, 0, 0, 0)` included).
    pub fn to_pose(&self, field: &'static str) -> Result<Pose, CdrError> {
        let [x, y, z, w] = self.orientation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if !self.position.iter().all(|v| v.is_finite())
            || !norm.is_finite()
            || (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE
        {
            return Err(CdrError::InvalidValue {
                field,
                reason: format!(
                    "not a rigid pose: position {:?}, quaternion xyzw {:?} (norm {norm})",
                    self.position, self.orientation_xyzw
                ),
            });
        }
        let [px, py, pz] = self.position;
        Ok(Pose::from_parts(
            Translation3::new(px, py, pz),
            UnitQuaternion::from_quaternion(q),
        ))
    }

    fn encode(&self, w: &mut CdrWriter) {
        w.f64_array(&self.position);
        w.f64_array(&self.orientation_xyzw);
    }

    fn decode(r: &mut CdrReader<'_>, field: &'static str) -> Result<Self, CdrError> {
        Ok(Self {
            position: r.f64_array(field)?,
            orientation_xyzw: r.f64_array(field)?,
        })
    }
}

/// `geometry_msgs/msg/PoseStamped`: the pose of `base_link` (or whatever the topic says) in
/// `header.frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStamped {
    /// Time and parent frame.
    pub header: Header,
    /// The pose.
    pub pose: RosPose,
}

impl RosMessage for PoseStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseStamped";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        self.pose.encode(w);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            pose: RosPose::decode(r, "pose")?,
        })
    }
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped` (e.g. nav2's `/amcl_pose`).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseWithCovarianceStamped {
    /// Time and parent frame.
    pub header: Header,
    /// The pose.
    pub pose: RosPose,
    /// Row-major 6×6 covariance of (x, y, z, rot x, rot y, rot z).
    pub covariance: [f64; 36],
}

impl RosMessage for PoseWithCovarianceStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/PoseWithCovarianceStamped";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        self.pose.encode(w);
        w.f64_array(&self.covariance);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            pose: RosPose::decode(r, "pose.pose")?,
            covariance: r.f64_array("pose.covariance")?,
        })
    }
}

/// `geometry_msgs/msg/TwistStamped`: velocity in `header.frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct TwistStamped {
    /// Time and the frame the velocity is expressed in.
    pub header: Header,
    /// `twist.linear`, m/s.
    pub linear: [f64; 3],
    /// `twist.angular`, rad/s.
    pub angular: [f64; 3],
}

impl RosMessage for TwistStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/TwistStamped";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.f64_array(&self.linear);
        w.f64_array(&self.angular);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            linear: r.f64_array("twist.linear")?,
            angular: r.f64_array("twist.angular")?,
        })
    }
}

/// `nav_msgs/msg/Odometry`: the pose of `child_frame_id` in `header.frame_id` and its velocity
/// in `child_frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    /// Time and parent frame (`map`, `odom`).
    pub header: Header,
    /// The moving frame (`base_link`).
    pub child_frame_id: String,
    /// `pose.pose`.
    pub pose: RosPose,
    /// `pose.covariance`, row-major 6×6.
    pub pose_covariance: [f64; 36],
    /// `twist.twist.linear` in `child_frame_id`, m/s.
    pub linear: [f64; 3],
    /// `twist.twist.angular` in `child_frame_id`, rad/s.
    pub angular: [f64; 3],
    /// `twist.covariance`, row-major 6×6.
    pub twist_covariance: [f64; 36],
}

impl RosMessage for Odometry {
    const TYPE_NAME: &'static str = "nav_msgs/msg/Odometry";

    fn encode(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.string("child_frame_id", &self.child_frame_id);
        self.pose.encode(w);
        w.f64_array(&self.pose_covariance);
        w.f64_array(&self.linear);
        w.f64_array(&self.angular);
        w.f64_array(&self.twist_covariance);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            child_frame_id: r.string("child_frame_id")?,
            pose: RosPose::decode(r, "pose.pose")?,
            pose_covariance: r.f64_array("pose.covariance")?,
            linear: r.f64_array("twist.twist.linear")?,
            angular: r.f64_array("twist.twist.angular")?,
            twist_covariance: r.f64_array("twist.covariance")?,
        })
    }
}

/// `geometry_msgs/msg/TransformStamped`: the transform of `child_frame_id` in
/// `header.frame_id`, i.e. `parent_from_child`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    /// Time and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// `transform.translation` and `transform.rotation` (same layout as a pose).
    pub transform: RosPose,
}

impl TransformStamped {
    /// Smallest encoded size: time, two string counts, 7 `float64`.
    const MIN_BYTES: usize = 8 + 4 + 4 + 7 * 8;

    fn encode_fields(&self, w: &mut CdrWriter) {
        self.header.encode(w);
        w.string("transforms.child_frame_id", &self.child_frame_id);
        self.transform.encode(w);
    }

    fn decode_fields(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::decode(r)?,
            child_frame_id: r.string("transforms.child_frame_id")?,
            transform: RosPose::decode(r, "transforms.transform")?,
        })
    }
}

impl RosMessage for TransformStamped {
    const TYPE_NAME: &'static str = "geometry_msgs/msg/TransformStamped";

    fn encode(&self, w: &mut CdrWriter) {
        self.encode_fields(w);
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Self::decode_fields(r)
    }
}

/// `tf2_msgs/msg/TFMessage` (`/tf`, `/tf_static`).
#[derive(Debug, Clone, PartialEq)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl RosMessage for TfMessage {
    const TYPE_NAME: &'static str = "tf2_msgs/msg/TFMessage";

    fn encode(&self, w: &mut CdrWriter) {
        w.sequence_len("transforms", self.transforms.len());
        for t in &self.transforms {
            t.encode_fields(w);
        }
    }

    fn decode(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        let n = r.sequence_len("transforms", TransformStamped::MIN_BYTES)?;
        let mut transforms = Vec::with_capacity(n);
        for _ in 0..n {
            transforms.push(TransformStamped::decode_fields(r)?);
        }
        Ok(Self { transforms })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn odometry_layout_matches_the_golden_offsets() {
        // datasets.md §5.6: frame "odom", child "base_link": position.x at 44, orientation.w at
        // 92, twist.linear.x at 388, 724 bytes in all.
        let odom = Odometry {
            header: Header {
                stamp: Default::default(),
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            pose: RosPose {
                position: [1.25, 0.0, 0.0],
                orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
            },
            pose_covariance: [0.0; 36],
            linear: [3.5, 0.0, 0.0],
            angular: [0.0; 3],
            twist_covariance: [0.0; 36],
        };
        let bytes = odom.to_cdr().expect("fits");
        assert_eq!(bytes.len(), 724);
        assert_eq!(bytes[44..52], 1.25f64.to_le_bytes());
        assert_eq!(bytes[92..100], 1.0f64.to_le_bytes());
        assert_eq!(bytes[388..396], 3.5f64.to_le_bytes());
        assert_eq!(Odometry::from_cdr(&bytes), Ok(odom));
    }

    #[test]
    fn poses_convert_both_ways() {
        let pose = Pose::from_parts(
            Translation3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        let ros = RosPose::from_pose(&pose);
        let back = ros.to_pose("pose").expect("unit quaternion");
        assert_relative_eq!(back.to_homogeneous(), pose.to_homogeneous(), epsilon = 1e-15);
        let zero = RosPose {
            position: [0.0; 3],
            orientation_xyzw: [0.0; 4],
        };
        assert!(matches!(
            zero.to_pose("pose"),
            Err(CdrError::InvalidValue { field: "pose", .. })
        ));
    }
}
