//! Recording a run (frames plus the expert's labels) as a ROS 2 MCAP bag.
//!
//! Profile `ros2`, message encoding `cdr` (little-endian XCDR1), `ros2msg` schemas embedded,
//! zstd chunks by default. Every message's `log_time` (and `publish_time`) is its header stamp,
//! so the bag's time line is sensor time. Channels are created on first use, so a run without a
//! camera has no camera topic.
//!
//! Per frame (at the frame's time unless said otherwise), for each stream with a topic and data:
//! `tf_static` `base_link → lidar` when the extrinsic changes, the LiDAR cloud (in REP-103 axes),
//! the camera (at its own exposure time), the ground-truth odometry (twist left at zero: speed
//! has its own topic), the speed, the measured steering, the instruction, the expert's label.
//! Every frame is checked before any of its messages is written, so an error leaves a bag that
//! holds exactly the frames before it.

use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use atomic_file::AtomicFile;
use dataset::{Frame, LidarScan, ScanError};
use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions};
use spatial::{AxisConvention, Pose, Timestamp};

use crate::cdr::RosMessage;
use crate::error::{CdrError, WriteError};
use crate::header::{Header, RosTime};
use crate::image_msgs::{ImageCompression, compress_rgb, image_from_rgb};
use crate::point_cloud2::cloud_from_scan;
use crate::pose_msgs::{Odometry, RosPose, TfMessage, TransformStamped, TwistStamped};
use crate::schemas::{MESSAGE_ENCODING, SCHEMA_ENCODING, ros2msg_schema};
use crate::ssil_msgs::{ExpertLabel, InstructionMsg, Steering};
use crate::topics::{FrameIds, Topics, base_link_from_vehicle, qos_profile, vehicle_from_base_link};

/// How messages are grouped in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Chunking {
    /// zstd-compressed chunks (the default; what rosbag2 writes with `--compression-format zstd`
    /// in file mode is similar).
    #[default]
    Zstd,
    /// lz4-compressed chunks.
    Lz4,
    /// Uncompressed chunks.
    Uncompressed,
    /// No chunks: message records directly in the data section.
    Unchunked,
}

/// How camera images are recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraEncoding {
    /// `sensor_msgs/msg/CompressedImage` on [`Topics::camera_compressed`].
    Compressed(ImageCompression),
    /// `sensor_msgs/msg/Image` (`rgb8`) on [`Topics::camera_raw`].
    Raw,
}

impl Default for CameraEncoding {
    /// Lossless PNG.
    fn default() -> Self {
        Self::Compressed(ImageCompression::Png)
    }
}

/// Settings of [`BagWriter`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterConfig {
    /// Chunking and compression.
    pub chunking: Chunking,
    /// Target uncompressed size of a chunk, bytes (a chunk is closed once it is larger).
    pub chunk_size_bytes: u64,
    /// Compression level of the chunks: zstd 1–22, lz4 0–12; 0 is the library's default
    /// (zstd 3).
    pub compression_level: u32,
    /// zstd worker threads (0: compress on the writing thread). With workers the output is a
    /// different (still valid) byte stream than without; the default keeps a bag's bytes
    /// independent of the machine's core count.
    pub compression_threads: u32,
    /// How images are stored.
    pub camera: CameraEncoding,
    /// The topic of each stream (`None`: not recorded).
    pub topics: Topics,
    /// The frame ids in headers.
    pub frames: FrameIds,
}

impl Default for WriterConfig {
    /// zstd chunks of 1 MiB at level 1 on the writing thread, PNG images, [`Topics::ssil`],
    /// [`FrameIds::default`]. Level 1 because a simulated run is written as fast as it is
    /// simulated: on a recorded 32 × 1024 sweep + 256 × 64 camera frame it is several times
    /// faster than level 3 for a bag a few per cent larger (`cargo bench -p driving-sim`,
    /// `mcap_recording_only`).
    fn default() -> Self {
        Self {
            chunking: Chunking::default(),
            chunk_size_bytes: WriteOptions::DEFAULT_CHUNK_SIZE,
            compression_level: 1,
            compression_threads: 0,
            camera: CameraEncoding::default(),
            topics: Topics::ssil(),
            frames: FrameIds::default(),
        }
    }
}

/// Writes the points of `scan` in REP-103 axes (x forward, y left, z up). The change of axes is
/// a signed permutation, applied exactly.
fn scan_in_rep103(scan: &LidarScan) -> Result<LidarScan, ScanError> {
    if scan.axes() == AxisConvention::Iso8855 {
        return Ok(scan.clone());
    }
    let m = scan.axes().to_from(AxisConvention::Iso8855).into_inner();
    // For each output axis: which input axis, and its sign (entries are exactly 0 or ±1).
    let mut perm = [(0usize, 1.0f32); 3];
    for (i, p) in perm.iter_mut().enumerate() {
        for j in 0..3 {
            if m[(i, j)] != 0.0 {
                *p = (j, if m[(i, j)] > 0.0 { 1.0 } else { -1.0 });
            }
        }
    }
    let points = scan
        .points_m()
        .iter()
        .map(|q| perm.map(|(j, s)| s * q[j]))
        .collect();
    let mut out = LidarScan::new(scan.timestamp(), points, AxisConvention::Iso8855)?;
    if let Some(c) = scan.intensity() {
        out = out.with_intensity(c.to_vec())?;
    }
    if let Some(c) = scan.ring() {
        out = out.with_ring(c.to_vec())?;
    }
    if let Some(c) = scan.time_offset_s() {
        out = out.with_time_offset_s(c.to_vec())?;
    }
    Ok(out)
}

/// One encoded message waiting to be written.
struct Pending {
    topic: String,
    type_name: &'static str,
    latched: bool,
    stamp: Timestamp,
    data: Vec<u8>,
}

/// Records a run into any `Write + Seek` sink (a file, or `Cursor<Vec<u8>>` in tests).
pub struct BagWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    config: WriterConfig,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, (u16, u32)>,
    counts: BTreeMap<String, u64>,
    frames: usize,
    last_time: Option<Timestamp>,
    last_base_link_from_lidar: Option<Pose>,
}

impl<W: Write + Seek> std::fmt::Debug for BagWriter<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagWriter")
            .field("config", &self.config)
            .field("frames", &self.frames)
            .field("counts", &self.counts)
            .finish_non_exhaustive()
    }
}

fn finite(index: usize, what: &'static str, value: f64) -> Result<f64, WriteError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(WriteError::NotFinite { index, what, value })
    }
}

fn finite_pose(index: usize, what: &'static str, pose: RosPose) -> Result<RosPose, WriteError> {
    match pose
        .position
        .iter()
        .chain(&pose.orientation_xyzw)
        .find(|v| !v.is_finite())
    {
        Some(&value) => Err(WriteError::NotFinite { index, what, value }),
        None => Ok(pose),
    }
}

impl<W: Write + Seek> BagWriter<W> {
    /// Starts a bag in `sink`.
    ///
    /// # Errors
    /// The sink fails while the MCAP header is written.
    pub fn new(sink: W, config: WriterConfig) -> Result<Self, WriteError> {
        let (use_chunks, compression) = match config.chunking {
            Chunking::Zstd => (true, Some(Compression::Zstd)),
            Chunking::Lz4 => (true, Some(Compression::Lz4)),
            Chunking::Uncompressed => (true, None),
            Chunking::Unchunked => (false, None),
        };
        let mcap = WriteOptions::new()
            .profile("ros2")
            .library(concat!("ssil-rs dataset-mcap ", env!("CARGO_PKG_VERSION")))
            .use_chunks(use_chunks)
            .chunk_size(Some(config.chunk_size_bytes.max(1)))
            .compression(compression)
            .compression_level(config.compression_level)
            .compression_threads(config.compression_threads)
            .create(sink)?;
        Ok(Self {
            mcap,
            config,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            counts: BTreeMap::new(),
            frames: 0,
            last_time: None,
            last_base_link_from_lidar: None,
        })
    }

    /// Messages written so far, per topic.
    #[must_use]
    pub fn message_counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Appends one frame and, if given, the expert's label for it.
    ///
    /// # Errors
    /// A time that is not after the previous frame's or outside ROS time, a scan whose time is
    /// not the frame's, a non-finite value, an encoder failure, or the sink failing. Nothing of
    /// the frame is written unless every check passes (a sink failure aside).
    pub fn write_frame(&mut self, frame: &Frame, label: Option<&ExpertLabel>) -> Result<(), WriteError> {
        let pending = self.encode_frame(frame, label)?;
        for p in pending {
            self.write_pending(p)?;
        }
        self.last_time = Some(frame.timestamp);
        self.frames += 1;
        Ok(())
    }

    fn encode_frame(
        &mut self,
        frame: &Frame,
        label: Option<&ExpertLabel>,
    ) -> Result<Vec<Pending>, WriteError> {
        let index = self.frames;
        let t = frame.timestamp;
        if let Some(previous) = self.last_time.filter(|&p| t <= p) {
            return Err(WriteError::NonIncreasingTime {
                index,
                timestamp: t,
                previous,
            });
        }
        let stamp = |what: &'static str, ts: Timestamp| {
            RosTime::from_timestamp(ts)
                .filter(|_| ts.as_nanos() >= 0)
                .ok_or(WriteError::TimeOutOfRange {
                    index,
                    what,
                    timestamp: ts,
                })
        };
        let frame_stamp = stamp("frame", t)?;
        let header = |frame_id: &str| Header {
            stamp: frame_stamp,
            frame_id: frame_id.to_owned(),
        };
        let encode = |what: &'static str, r: Result<Vec<u8>, CdrError>| {
            r.map_err(|source| WriteError::Encode { index, what, source })
        };
        let topics = &self.config.topics;
        let ids = &self.config.frames;
        let mut out = Vec::new();
        let mut push = |topic: &Option<String>,
                        type_name: &'static str,
                        latched: bool,
                        stamp: Timestamp,
                        data: Vec<u8>| {
            if let Some(topic) = topic {
                out.push(Pending {
                    topic: topic.clone(),
                    type_name,
                    latched,
                    stamp,
                    data,
                });
            }
        };

        let lidar_axes = frame
            .lidar
            .as_ref()
            .map_or(AxisConvention::Iso8855, LidarScan::axes);
        let mut new_extrinsic = None;
        if let (Some(vehicle_from_lidar), Some(_)) = (&frame.vehicle_from_lidar, &topics.tf_static) {
            let base_link_from_lidar = base_link_from_vehicle()
                * vehicle_from_lidar
                * AxisConvention::Iso8855.to_from_pose(lidar_axes);
            if self.last_base_link_from_lidar != Some(base_link_from_lidar) {
                let tf = TfMessage {
                    transforms: vec![TransformStamped {
                        header: header(&ids.base_link),
                        child_frame_id: ids.lidar.clone(),
                        transform: finite_pose(
                            index,
                            "vehicle_from_lidar",
                            RosPose::from_pose(&base_link_from_lidar),
                        )?,
                    }],
                };
                push(
                    &topics.tf_static,
                    TfMessage::TYPE_NAME,
                    true,
                    t,
                    encode("tf_static", tf.to_cdr())?,
                );
                new_extrinsic = Some(base_link_from_lidar);
            }
        }
        if let (Some(scan), Some(_)) = (&frame.lidar, &topics.lidar) {
            if let Some(scan_time) = scan.timestamp().filter(|&s| s != t) {
                return Err(WriteError::ScanTimeMismatch {
                    index,
                    scan: scan_time,
                    frame: t,
                });
            }
            let rep103 = scan_in_rep103(scan).map_err(|e| WriteError::Encode {
                index,
                what: "lidar",
                source: CdrError::InvalidValue {
                    field: "points",
                    reason: e.to_string(),
                },
            })?;
            let cloud = cloud_from_scan(header(&ids.lidar), &rep103);
            let data = encode("lidar", cloud.and_then(|c| c.to_cdr()))?;
            push(&topics.lidar, "sensor_msgs/msg/PointCloud2", false, t, data);
        }
        if let Some(cam) = &frame.camera {
            let h = Header {
                stamp: stamp("camera", cam.timestamp)?,
                frame_id: ids.camera.clone(),
            };
            match self.config.camera {
                CameraEncoding::Compressed(c) if topics.camera_compressed.is_some() => {
                    let msg = compress_rgb(h, &cam.image, c);
                    let data = encode("camera", msg.and_then(|m| m.to_cdr()))?;
                    push(
                        &topics.camera_compressed,
                        "sensor_msgs/msg/CompressedImage",
                        false,
                        cam.timestamp,
                        data,
                    );
                }
                CameraEncoding::Raw if topics.camera_raw.is_some() => {
                    let data = encode("camera", image_from_rgb(h, &cam.image).to_cdr())?;
                    push(
                        &topics.camera_raw,
                        "sensor_msgs/msg/Image",
                        false,
                        cam.timestamp,
                        data,
                    );
                }
                _ => {}
            }
        }
        if let Some(world_from_vehicle) = &frame.world_from_vehicle {
            let world_from_base_link = world_from_vehicle * vehicle_from_base_link();
            let odom = Odometry {
                header: header(&ids.world),
                child_frame_id: ids.base_link.clone(),
                pose: finite_pose(
                    index,
                    "world_from_vehicle",
                    RosPose::from_pose(&world_from_base_link),
                )?,
                pose_covariance: [0.0; 36],
                linear: [0.0; 3],
                angular: [0.0; 3],
                twist_covariance: [0.0; 36],
            };
            let data = encode("ground truth", odom.to_cdr())?;
            push(&topics.ground_truth, Odometry::TYPE_NAME, false, t, data);
        }
        if let Some(speed) = frame.speed_mps {
            let msg = TwistStamped {
                header: header(&ids.base_link),
                linear: [finite(index, "speed_mps", speed)?, 0.0, 0.0],
                angular: [0.0; 3],
            };
            let data = encode("speed", msg.to_cdr())?;
            push(&topics.speed, TwistStamped::TYPE_NAME, false, t, data);
        }
        if let Some(angle) = frame.steering_wheel_angle_rad {
            let msg = Steering {
                header: header(&ids.base_link),
                steering_wheel_angle_rad: -finite(index, "steering_wheel_angle_rad", angle)?,
                wheel_angle_rad: f64::NAN,
            };
            let data = encode("steering", msg.to_cdr())?;
            push(&topics.steering, Steering::TYPE_NAME, false, t, data);
        }
        if let Some(ins) = frame.instruction {
            let msg = InstructionMsg {
                header: header(&ids.base_link),
                command: InstructionMsg::command_of(ins),
            };
            let data = encode("instruction", msg.to_cdr())?;
            push(&topics.instruction, InstructionMsg::TYPE_NAME, false, t, data);
        }
        if let Some(label) = label {
            let msg = Steering {
                header: header(&ids.base_link),
                steering_wheel_angle_rad: -finite(
                    index,
                    "label steering_wheel_angle_rad",
                    label.steering_wheel_angle_rad,
                )?,
                wheel_angle_rad: -finite(index, "label wheel_angle_rad", label.wheel_angle_rad)?,
            };
            let data = encode("expert label", msg.to_cdr())?;
            push(&topics.expert, Steering::TYPE_NAME, false, t, data);
        }
        if new_extrinsic.is_some() {
            self.last_base_link_from_lidar = new_extrinsic;
        }
        Ok(out)
    }

    fn write_pending(&mut self, p: Pending) -> Result<(), WriteError> {
        let (channel_id, sequence) = match self.channels.get_mut(&p.topic) {
            Some((id, seq)) => {
                *seq = seq.wrapping_add(1);
                (*id, *seq)
            }
            None => {
                let schema_id = match self.schemas.get(p.type_name) {
                    Some(&id) => id,
                    None => {
                        let text = ros2msg_schema(p.type_name).unwrap_or_default();
                        let id = self
                            .mcap
                            .add_schema(p.type_name, SCHEMA_ENCODING, text.as_bytes())?;
                        self.schemas.insert(p.type_name, id);
                        id
                    }
                };
                let metadata = BTreeMap::from([("offered_qos_profiles".to_owned(), qos_profile(p.latched))]);
                let id = self
                    .mcap
                    .add_channel(schema_id, &p.topic, MESSAGE_ENCODING, &metadata)?;
                self.channels.insert(p.topic.clone(), (id, 0));
                (id, 0)
            }
        };
        // Checked non-negative when the frame was encoded.
        let log_time = u64::try_from(p.stamp.as_nanos()).unwrap_or(0);
        self.mcap.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence,
                log_time,
                publish_time: log_time,
            },
            &p.data,
        )?;
        *self.counts.entry(p.topic).or_insert(0) += 1;
        Ok(())
    }

    /// Writes the summary and footer and returns the sink.
    ///
    /// # Errors
    /// The sink fails.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.mcap.finish()?;
        Ok(self.mcap.into_inner())
    }
}

/// Records a whole run into `sink`. `labels` is either empty (no labels) or has one entry per
/// frame (`None` where the label is not valid).
///
/// # Errors
/// [`WriteError::LabelCount`], or anything [`BagWriter::write_frame`] reports.
pub fn write_run<W: Write + Seek>(
    sink: W,
    frames: &[Frame],
    labels: &[Option<ExpertLabel>],
    config: &WriterConfig,
) -> Result<W, WriteError> {
    if !labels.is_empty() && labels.len() != frames.len() {
        return Err(WriteError::LabelCount {
            frames: frames.len(),
            labels: labels.len(),
        });
    }
    let mut writer = BagWriter::new(sink, config.clone())?;
    for (i, frame) in frames.iter().enumerate() {
        writer.write_frame(frame, labels.get(i).and_then(Option::as_ref))?;
    }
    writer.finish()
}

/// Records a whole run into the file `path`, atomically (through [`atomic_file::AtomicFile`]: a
/// temporary file beside it, synced, then renamed), so an interrupted run never leaves a half
/// bag under the final name and a failed one leaves no temporary file.
///
/// # Errors
/// As [`write_run`], plus IO errors naming the file.
pub fn write_run_file(
    path: &Path,
    frames: &[Frame],
    labels: &[Option<ExpertLabel>],
    config: &WriterConfig,
) -> Result<(), WriteError> {
    let file = AtomicFile::create(path)?;
    let file = write_run(BufWriter::new(file), frames, labels, config)?
        .into_inner()
        .map_err(|e| WriteError::Io {
            path: path.to_owned(),
            source: e.into_error(),
        })?;
    Ok(file.commit()?)
}
