//! Topic names, frame ids and the axis mapping between SSIL's vehicle frame and ROS `base_link`.
//!
//! ROS (REP-103) `base_link` is x forward, y left, z up ([`AxisConvention::Iso8855`]); SSIL's
//! vehicle frame is X right, Y forward, Z up ([`AxisConvention::Ssil`]). Both have their origin at
//! the same point; only the axes are renamed: `X_ssil = −y_base`, `Y_ssil = x_base`,
//! `Z_ssil = z_base`. As a transform, [`vehicle_from_base_link`] is the exact quarter turn
//! `R_z(+90°)` (it maps base_link's forward x onto SSIL's forward Y). So
//! `world_from_base_link = world_from_vehicle · vehicle_from_base_link`, a vehicle heading `ψ`
//! about z in SSIL axes is a `base_link` heading `ψ + 90°`, and a left-positive ROS steering
//! angle is the negated SSIL one.

use spatial::{AxisConvention, Pose};

/// The topics of each stream of a run. `None` means the stream is not written (writer) or not
/// read (reader).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    /// `sensor_msgs/msg/PointCloud2`: the LiDAR sweep, in the LiDAR frame (REP-103 axes).
    pub lidar: Option<String>,
    /// `sensor_msgs/msg/CompressedImage`: the front camera.
    pub camera_compressed: Option<String>,
    /// `sensor_msgs/msg/Image`: the front camera, raw (read when the compressed topic is absent).
    pub camera_raw: Option<String>,
    /// `nav_msgs/msg/Odometry` (reader: also `PoseStamped`, `PoseWithCovarianceStamped`, or a
    /// `tf2_msgs/msg/TFMessage` topic whose `world_frame → base_frame` transforms are read, see
    /// `ReaderConfig::world_frame`): ground-truth pose of `base_link` in the world frame.
    pub ground_truth: Option<String>,
    /// `ssil_msgs/msg/Steering`: the measured steering-wheel angle.
    pub steering: Option<String>,
    /// `geometry_msgs/msg/TwistStamped` (reader: also `Odometry`): speed as `linear.x` in
    /// `base_link`.
    pub speed: Option<String>,
    /// `ssil_msgs/msg/Instruction`: the route instruction in force.
    pub instruction: Option<String>,
    /// `ssil_msgs/msg/Steering`: the expert's labels.
    pub expert: Option<String>,
    /// `tf2_msgs/msg/TFMessage`: `base_link → lidar`, the LiDAR extrinsic.
    pub tf_static: Option<String>,
}

impl Topics {
    /// The project's own topics.
    #[must_use]
    pub fn ssil() -> Self {
        let s = |t: &str| Some(t.to_owned());
        Self {
            lidar: s("/lidar/points"),
            camera_compressed: s("/camera/front/compressed"),
            camera_raw: s("/camera/front/image_raw"),
            ground_truth: s("/ground_truth/odom"),
            steering: s("/vehicle/steering"),
            speed: s("/vehicle/twist"),
            instruction: s("/route/instruction"),
            expert: s("/expert/steering"),
            tf_static: s("/tf_static"),
        }
    }

    /// No topics at all; set the ones a bag has.
    #[must_use]
    pub fn none() -> Self {
        Self {
            lidar: None,
            camera_compressed: None,
            camera_raw: None,
            ground_truth: None,
            steering: None,
            speed: None,
            instruction: None,
            expert: None,
            tf_static: None,
        }
    }
}

impl Default for Topics {
    /// [`Topics::ssil`].
    fn default() -> Self {
        Self::ssil()
    }
}

/// The `frame_id`s the writer puts in headers (and the reader's vehicle frame).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameIds {
    /// The vehicle frame, REP-103 axes (`base_link`).
    pub base_link: String,
    /// The LiDAR frame, REP-103 axes (`lidar`).
    pub lidar: String,
    /// The camera's optical frame, x right / y down / z forward (`camera_front_optical_frame`).
    pub camera: String,
    /// The ground truth's fixed frame (`map`).
    pub world: String,
}

impl Default for FrameIds {
    fn default() -> Self {
        Self {
            base_link: "base_link".into(),
            lidar: "lidar".into(),
            camera: "camera_front_optical_frame".into(),
            world: "map".into(),
        }
    }
}

/// `vehicle_from_base_link`: maps REP-103 `base_link` coordinates to SSIL vehicle coordinates
/// (a pure rotation, `R_z(+90°)`).
#[must_use]
pub fn vehicle_from_base_link() -> Pose {
    AxisConvention::Iso8855.to_from_pose(AxisConvention::Ssil)
}

/// `base_link_from_vehicle`, the inverse of [`vehicle_from_base_link`].
#[must_use]
pub fn base_link_from_vehicle() -> Pose {
    AxisConvention::Ssil.to_from_pose(AxisConvention::Iso8855)
}

/// QoS metadata rosbag2 stores per channel (`offered_qos_profiles`); readers must not depend on
/// it, but the ros2 profile asks for it.
pub(crate) fn qos_profile(latched: bool) -> String {
    let (depth, durability) = if latched {
        (1, "transient_local")
    } else {
        (10, "volatile")
    };
    format!(
        "- history: keep_last\n  depth: {depth}\n  reliability: reliable\n  durability: {durability}\n  \
         deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    \
         nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n    \
         nsec: 854775807\n  avoid_ros_namespace_conventions: false"
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Vector3;

    #[test]
    fn base_link_forward_is_ssil_forward() {
        let v = vehicle_from_base_link();
        assert_relative_eq!(v * Vector3::x(), Vector3::y(), epsilon = 1e-15); // forward
        assert_relative_eq!(v * Vector3::y(), -Vector3::x(), epsilon = 1e-15); // left = −right
        assert_relative_eq!(v * Vector3::z(), Vector3::z(), epsilon = 1e-15);
        assert_relative_eq!(
            (v * base_link_from_vehicle()).to_homogeneous(),
            Pose::identity().to_homogeneous(),
            epsilon = 1e-15
        );
    }
}
