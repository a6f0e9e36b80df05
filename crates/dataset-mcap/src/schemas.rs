//! `ros2msg` schema texts, as rosbag2 embeds them: the top-level `.msg` text first, then every
//! dependency once, each preceded by a line of 80 `=` and a line `MSG: pkg/Type`
//! (rosbag2 docs/message_definition_encoding.md; real bags write `pkg/Type` without `/msg/`).
//!
//! The standard definitions are the ROS 2 ones (common_interfaces) with their comments dropped;
//! default values and constants are kept.

/// The schema encoding of every schema this crate writes.
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// The message encoding of every channel this crate writes and reads.
pub const MESSAGE_ENCODING: &str = "cdr";

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) = (
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
);
const POINT_FIELD: (&str, &str) = (
    "sensor_msgs/PointField",
    "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\nuint8 UINT16  = 4\n\
     uint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n\
     string name\nuint32 offset\nuint8  datatype\nuint32 count\n",
);
const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) = (
    "geometry_msgs/Quaternion",
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
);
const POSE: (&str, &str) = ("geometry_msgs/Pose", "Point position\nQuaternion orientation\n");
const POSE_WITH_COVARIANCE: (&str, &str) = (
    "geometry_msgs/PoseWithCovariance",
    "Pose pose\nfloat64[36] covariance\n",
);
const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const TWIST: (&str, &str) = ("geometry_msgs/Twist", "Vector3  linear\nVector3  angular\n");
const TWIST_WITH_COVARIANCE: (&str, &str) = (
    "geometry_msgs/TwistWithCovariance",
    "Twist twist\nfloat64[36] covariance\n",
);
const TRANSFORM: (&str, &str) = (
    "geometry_msgs/Transform",
    "Vector3 translation\nQuaternion rotation\n",
);
const TRANSFORM_STAMPED: (&str, &str) = (
    "geometry_msgs/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
);

const STEERING: &str = "\
# SSIL steering angles (measured, or the expert's label).
# Angles in radians, positive = LEFT (REP-103: counter-clockwise about base_link z),
# as ackermann_msgs. NaN = not measured.
std_msgs/Header header
float64 steering_wheel_angle_rad
float64 wheel_angle_rad
";

const INSTRUCTION: &str = "\
# SSIL high-level route instruction, CIL numbering.
uint8 FOLLOW_LANE = 2
uint8 LEFT = 3
uint8 RIGHT = 4
uint8 STRAIGHT = 5
std_msgs/Header header
uint8 command
";

/// The top-level text and the dependencies (in rosbag2's depth-first order) of a type.
fn parts(type_name: &str) -> Option<(&'static str, Vec<(&'static str, &'static str)>)> {
    let header_deps = || vec![HEADER, TIME];
    Some(match type_name {
        "std_msgs/msg/Header" => (HEADER.1, vec![TIME]),
        "sensor_msgs/msg/PointCloud2" => (
            "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n\
             bool    is_bigendian\nuint32  point_step\nuint32  row_step\nuint8[] data\n\
             bool is_dense\n",
            vec![HEADER, TIME, POINT_FIELD],
        ),
        "sensor_msgs/msg/CompressedImage" => (
            "std_msgs/Header header\nstring format\nuint8[] data\n",
            header_deps(),
        ),
        "sensor_msgs/msg/Image" => (
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
             uint8 is_bigendian\nuint32 step\nuint8[] data\n",
            header_deps(),
        ),
        "nav_msgs/msg/Odometry" => (
            "std_msgs/Header header\nstring child_frame_id\n\
             geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
            vec![
                HEADER,
                TIME,
                POSE_WITH_COVARIANCE,
                POSE,
                POINT,
                QUATERNION,
                TWIST_WITH_COVARIANCE,
                TWIST,
                VECTOR3,
            ],
        ),
        "geometry_msgs/msg/PoseStamped" => (
            "std_msgs/Header header\nPose pose\n",
            vec![HEADER, TIME, POSE, POINT, QUATERNION],
        ),
        "geometry_msgs/msg/PoseWithCovarianceStamped" => (
            "std_msgs/Header header\nPoseWithCovariance pose\n",
            vec![HEADER, TIME, POSE_WITH_COVARIANCE, POSE, POINT, QUATERNION],
        ),
        "geometry_msgs/msg/TwistStamped" => (
            "std_msgs/Header header\nTwist twist\n",
            vec![HEADER, TIME, TWIST, VECTOR3],
        ),
        "geometry_msgs/msg/TransformStamped" => (
            TRANSFORM_STAMPED.1,
            vec![HEADER, TIME, TRANSFORM, VECTOR3, QUATERNION],
        ),
        "tf2_msgs/msg/TFMessage" => (
            "geometry_msgs/TransformStamped[] transforms\n",
            vec![TRANSFORM_STAMPED, HEADER, TIME, TRANSFORM, VECTOR3, QUATERNION],
        ),
        "ssil_msgs/msg/Steering" => (STEERING, header_deps()),
        "ssil_msgs/msg/Instruction" => (INSTRUCTION, header_deps()),
        _ => return None,
    })
}

/// Every type [`ros2msg_schema`] knows.
pub const SUPPORTED_TYPES: &[&str] = &[
    "std_msgs/msg/Header",
    "sensor_msgs/msg/PointCloud2",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/Image",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/TwistStamped",
    "geometry_msgs/msg/TransformStamped",
    "tf2_msgs/msg/TFMessage",
    "ssil_msgs/msg/Steering",
    "ssil_msgs/msg/Instruction",
];

/// The complete `ros2msg` definition of `type_name` (e.g. `sensor_msgs/msg/PointCloud2`),
/// `None` for a type this crate does not know.
#[must_use]
pub fn ros2msg_schema(type_name: &str) -> Option<String> {
    let (top, deps) = parts(type_name)?;
    let mut text = top.to_owned();
    for (name, body) in deps {
        text.push_str(&"=".repeat(80));
        text.push_str("\nMSG: ");
        text.push_str(name);
        text.push('\n');
        text.push_str(body);
    }
    Some(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    const PRIMITIVES: &[&str] = &[
        "bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
        "float32", "float64", "string",
    ];

    /// Every non-primitive field type of every section resolves to exactly one `MSG:` section
    /// (relative names resolve within the section's package), and no section is unused.
    #[test]
    fn every_dependency_is_embedded_once() {
        for &ty in SUPPORTED_TYPES {
            let text = ros2msg_schema(ty).expect("known");
            let sep = format!("{}\n", "=".repeat(80));
            let mut sections: Vec<(String, &str)> = Vec::new();
            for (i, part) in text.split(sep.as_str()).enumerate() {
                if i == 0 {
                    let pkg = ty.split('/').next().unwrap_or_default();
                    sections.push((pkg.to_owned(), part));
                } else {
                    let (first, body) = part.split_once('\n').expect("MSG line");
                    let name = first.strip_prefix("MSG: ").expect("MSG: prefix");
                    sections.push((name.to_owned(), body));
                }
            }
            let names: Vec<&str> = sections[1..].iter().map(|(n, _)| n.as_str()).collect();
            let mut used = std::collections::BTreeSet::new();
            for (name, body) in &sections {
                let pkg = name.split('/').next().unwrap_or_default();
                for line in body.lines() {
                    let line = line.trim();
                    if line.is_empty() || line.starts_with('#') || line.contains('=') {
                        continue;
                    }
                    let field_type = line.split_whitespace().next().expect("type");
                    let base = field_type.split('[').next().expect("base");
                    if PRIMITIVES.contains(&base) {
                        continue;
                    }
                    let full = if base.contains('/') {
                        base.to_owned()
                    } else {
                        format!("{pkg}/{base}")
                    };
                    assert_eq!(
                        names.iter().filter(|n| **n == full).count(),
                        1,
                        "{ty}: {full} must be embedded once"
                    );
                    used.insert(full);
                }
            }
            assert_eq!(used.len(), names.len(), "{ty}: unused sections in {names:?}");
        }
        assert_eq!(ros2msg_schema("foo_msgs/msg/Bar"), None);
    }
}
