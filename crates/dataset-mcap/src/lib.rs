//! ROS 2 MCAP recording and reading for SSIL.
//!
//! What it does:
//! - CDR encoding and decoding ([`cdr`]) of the messages a driving run needs, byte-compatible
//!   with ROS 2 (little-endian XCDR1; big-endian and plain XCDR2 are read too):
//!   `sensor_msgs/msg/PointCloud2` ([`PointCloud2`], from and to [`dataset::LidarScan`]),
//!   `sensor_msgs/msg/CompressedImage` (PNG / JPEG) and `sensor_msgs/msg/Image`,
//!   `nav_msgs/msg/Odometry`, `geometry_msgs/msg/{PoseStamped, PoseWithCovarianceStamped,
//!   TwistStamped, TransformStamped}`, `tf2_msgs/msg/TFMessage`, and the project's own
//!   `ssil_msgs/msg/Steering` and `ssil_msgs/msg/Instruction`; their `ros2msg` schema texts with
//!   the `MSG:` dependency sections rosbag2 writes ([`schemas`]);
//! - [`BagWriter`] / [`write_run`]: record a run (a sequence of [`dataset::Frame`] plus the
//!   expert's [`ExpertLabel`]s) into any `Write + Seek` sink: profile `ros2`, encoding `cdr`,
//!   schemas embedded, zstd chunks by default (or lz4, uncompressed, unchunked), `log_time` =
//!   header stamp, topics from [`Topics::ssil`]; [`BackgroundWriter`] does the same on a thread
//!   of its own (the same bytes), so recording overlaps with producing the next frame;
//! - [`McapDataset`]: a bag, or a folder of bags (one scene per file), as a
//!   [`dataset::DrivingDataset`]: messages are indexed once (header stamp and file position) and
//!   decoded on demand; frames follow the LiDAR sweeps (configurable), other streams are
//!   associated by nearest header stamp within a tolerance, and what is missing is reported in
//!   the scene warnings;
//! - [`BagSummary`] / [`message_counts`]: topics, types and message counts of any MCAP file.
//!
//! Frames and axes (REP-103): ROS `base_link` and the LiDAR frame are x forward, y left, z up
//! ([`spatial::AxisConvention::Iso8855`]); the camera's optical frame is x right, y down,
//! z forward. SSIL's vehicle frame (X right, Y forward, Z up) is `base_link` with its axes
//! renamed: `vehicle_from_base_link` is the quarter turn `R_z(+90°)` ([`topics`]). The writer
//! stores clouds in REP-103 axes (an exact signed permutation of the scan's), the ground truth as
//! `world_from_base_link`, the LiDAR extrinsic as `/tf_static` `base_link → lidar`, and steering
//! angles positive = **left** as ROS does; the reader undoes each, so frames come back in the
//! project's conventions (steering positive = right, vehicle poses in SSIL axes, LiDAR scans in
//! [`ReaderConfig::lidar_axes`]).
//!
//! What it does not do: no ROS 1 message decoding (ROS 1 bags can be summarised, not read as
//! frames), no `ros2idl` schemas, no dynamic `/tf` tree (a TF ground truth is one direct
//! `world_frame → base_frame` edge; only `/tf_static` chains are followed), no interpolation
//! between messages (nearest in time), no de-skewing, no rosbag2 `metadata.yaml` (split bags are
//! separate scenes), no topic type hashes in channel metadata, no printing and no file writes
//! except [`write_run_file`]; the only thread it starts is [`BackgroundWriter`]'s.

mod background;
pub mod cdr;
mod error;
mod header;
mod image_msgs;
mod index;
mod point_cloud2;
mod pose_msgs;
mod reader;
pub mod schemas;
mod ssil_msgs;
mod summary;
pub mod topics;
mod writer;

pub use background::BackgroundWriter;
pub use cdr::{CdrReader, CdrWriter, Encapsulation, RosMessage};
pub use error::{CdrError, MessageLocation, ReadError, WriteError};
pub use header::{Header, RosTime, peek_header_stamp};
pub use image_msgs::{
    CompressedImage, Image, ImageCompression, compress_rgb, image_from_rgb, rgb_from_compressed,
    rgb_from_image,
};
pub use index::ReadLimits;
pub use point_cloud2::{
    CloudFields, DecodedCloud, PointCloud2, PointField, cloud_from_scan, datatype, scan_from_cloud,
};
pub use pose_msgs::{
    Odometry, PoseStamped, PoseWithCovarianceStamped, RosPose, TfMessage, TransformStamped, TwistStamped,
};
pub use reader::{FrameReport, McapDataset, ReaderConfig, Reference};
pub use ssil_msgs::{ExpertLabel, InstructionMsg, Steering};
pub use summary::{BagSummary, TopicSummary, message_counts};
pub use topics::{FrameIds, Topics};
pub use writer::{BagWriter, CameraEncoding, Chunking, WriterConfig, write_run, write_run_file};
