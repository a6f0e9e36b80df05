//! [`McapDataset`]: a bag, or a folder of bags (one scene per file), as a
//! [`dataset::DrivingDataset`].
//!
//! Opening a bag walks it once: for every message on a configured topic it records the header
//! stamp and where the message sits (never the message itself), and decodes only TF messages
//! (`/tf_static`, and `/tf` when it is the ground truth), which are small. Frames are then formed around the **reference** stream (the LiDAR by default):
//! each other stream contributes its message nearest in header time within
//! [`ReaderConfig::tolerance_ns`], or `None`; the instruction is the latest one issued up to the
//! frame (plus the tolerance). Every stream that is missing or falls short is reported in the
//! scene's warnings. [`McapDataset::frame_with_report`] decodes one frame on demand, with a small
//! cache of decompressed chunks.

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

use dataset::{BoxError, CameraImage, DrivingDataset, Frame, SceneInfo};
use spatial::{AxisConvention, Pose, Timestamp};

use crate::cdr::RosMessage;
use crate::error::{CdrError, MessageLocation, ReadError};
use crate::header::peek_header_stamp;
use crate::image_msgs::{CompressedImage, Image, rgb_from_compressed, rgb_from_image};
use crate::index::{ReadLimits, Source, read_chunk_messages, read_record_message, walk};
use crate::point_cloud2::{CloudFields, PointCloud2, scan_from_cloud};
use crate::pose_msgs::{Odometry, PoseStamped, PoseWithCovarianceStamped, TfMessage, TwistStamped};
use crate::schemas::MESSAGE_ENCODING;
use crate::ssil_msgs::{ExpertLabel, InstructionMsg, Steering};
use crate::topics::{Topics, base_link_from_vehicle, vehicle_from_base_link};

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

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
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
    fn from_schema(name: &str) -> Option<Self> {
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
enum Stream {
    Lidar,
    Camera,
    GroundTruth,
    Speed,
    Steering,
    Instruction,
    Expert,
    TfStatic,
}

const STREAMS: [Stream; 8] = [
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
    fn slot(self) -> usize {
        self as usize
    }

    fn name(self) -> &'static str {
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

    fn wanted(self) -> &'static str {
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

    fn accepts(self, kind: Kind) -> bool {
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
    fn topics(self, t: &Topics) -> Vec<&str> {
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
struct Entry {
    stamp: Timestamp,
    /// 0-based index among the topic's messages, in file order.
    index: usize,
    location: MessageLocation,
    kind: Kind,
    /// For a TF message: which of its transforms.
    transform: usize,
}

#[derive(Debug, Clone)]
struct StreamIndex {
    topic: String,
    /// Sorted by stamp (file order among equal stamps).
    entries: Vec<Entry>,
}

#[derive(Debug, Clone)]
struct StaticTf {
    stamp: Timestamp,
    parent: String,
    child: String,
    parent_from_child: Pose,
}

#[derive(Debug)]
struct Bag {
    source: Source,
    streams: Vec<Option<StreamIndex>>,
    /// Per frame and stream slot: the entry index in that stream.
    frames: Vec<[Option<usize>; STREAMS.len()]>,
    static_tf: Vec<StaticTf>,
}

/// The payload of a fetched message.
enum Payload {
    Owned(Vec<u8>),
    InChunk(Arc<Vec<Vec<u8>>>, usize),
}

impl Payload {
    fn bytes(&self) -> &[u8] {
        match self {
            Self::Owned(v) => v,
            Self::InChunk(c, i) => c.get(*i).map_or(&[][..], Vec::as_slice),
        }
    }
}

/// How many decompressed chunks stay in memory.
const CACHED_CHUNKS: usize = 4;

type ChunkCache = VecDeque<((usize, u64), Arc<Vec<Vec<u8>>>)>;

/// A bag or a folder of bags read lazily as a [`DrivingDataset`].
#[derive(Debug)]
pub struct McapDataset {
    config: ReaderConfig,
    bags: Vec<Bag>,
    scenes: Vec<SceneInfo>,
    cache: Mutex<ChunkCache>,
}

fn frame_id_eq(a: &str, b: &str) -> bool {
    a.trim_start_matches('/') == b.trim_start_matches('/')
}

/// The index of the entry nearest to `t` within `tol` (the earlier one on a tie).
fn nearest(entries: &[Entry], t: Timestamp, tol: i64) -> Option<usize> {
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
fn latest(entries: &[Entry], t: Timestamp, tol: i64) -> Option<usize> {
    let limit = t + tol;
    entries.partition_point(|e| e.stamp <= limit).checked_sub(1)
}

impl McapDataset {
    /// Opens a bag file, or a folder whose `*.mcap` files (sorted by name) are the scenes.
    ///
    /// # Errors
    /// IO errors; a folder without bags; a truncated or corrupt bag; a configured topic whose
    /// encoding is not CDR or whose type does not fit its stream; a message header that does not
    /// decode. Each names the file, and where it applies the topic, message and field.
    pub fn open(path: &Path, config: ReaderConfig) -> Result<Self, ReadError> {
        let io = |source| ReadError::Io {
            path: path.to_owned(),
            source,
        };
        let sources = if path.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(io)?
                .map(|e| e.map(|e| e.path()))
                .collect::<Result<_, _>>()
                .map_err(io)?;
            files.retain(|p| p.is_file() && p.extension().is_some_and(|e| e == "mcap"));
            files.sort();
            if files.is_empty() {
                return Err(ReadError::NoBags {
                    path: path.to_owned(),
                });
            }
            files.into_iter().map(Source::File).collect()
        } else {
            vec![Source::File(path.to_owned())]
        };
        Self::from_sources(sources, config)
    }

    /// Bags held in memory, one scene per `(name, bytes)`; the names appear in errors and as
    /// scene names.
    ///
    /// # Errors
    /// As [`McapDataset::open`].
    pub fn from_bytes(bags: Vec<(String, Vec<u8>)>, config: ReaderConfig) -> Result<Self, ReadError> {
        let sources = bags
            .into_iter()
            .map(|(name, bytes)| Source::Memory {
                name: PathBuf::from(name),
                bytes: Arc::from(bytes),
            })
            .collect();
        Self::from_sources(sources, config)
    }

    fn from_sources(sources: Vec<Source>, config: ReaderConfig) -> Result<Self, ReadError> {
        let mut bags = Vec::with_capacity(sources.len());
        let mut scenes = Vec::with_capacity(sources.len());
        for source in sources {
            let (bag, info) = index_bag(source, &config)?;
            bags.push(bag);
            scenes.push(info);
        }
        Ok(Self {
            config,
            bags,
            scenes,
            cache: Mutex::new(VecDeque::new()),
        })
    }

    /// The settings.
    #[must_use]
    pub fn config(&self) -> &ReaderConfig {
        &self.config
    }

    /// The file of a scene (or the name given to bytes in memory).
    #[must_use]
    pub fn scene_path(&self, scene: usize) -> Option<&Path> {
        self.bags.get(scene).map(|b| b.source.path())
    }

    fn bag(&self, scene: usize) -> Result<&Bag, ReadError> {
        self.bags.get(scene).ok_or(ReadError::SceneOutOfRange {
            scene,
            scenes: self.bags.len(),
        })
    }

    fn links(&self, scene: usize, index: usize) -> Result<(&Bag, [Option<usize>; 8]), ReadError> {
        let bag = self.bag(scene)?;
        let links = bag.frames.get(index).ok_or_else(|| ReadError::FrameOutOfRange {
            path: bag.source.path().to_owned(),
            index,
            frames: bag.frames.len(),
        })?;
        Ok((bag, *links))
    }

    fn fetch(&self, scene: usize, bag: &Bag, location: MessageLocation) -> Result<Payload, ReadError> {
        let limits = &self.config.limits;
        let (chunk_offset, ordinal) = match location {
            MessageLocation::Record { offset } => {
                return read_record_message(&bag.source, limits, offset).map(Payload::Owned);
            }
            MessageLocation::Chunk {
                chunk_offset,
                ordinal,
            } => (chunk_offset, ordinal as usize),
        };
        let key = (scene, chunk_offset);
        let cached = {
            let cache = self.cache.lock().unwrap_or_else(PoisonError::into_inner);
            cache.iter().find(|(k, _)| *k == key).map(|(_, c)| c.clone())
        };
        let chunk = match cached {
            Some(c) => c,
            None => {
                let c = Arc::new(read_chunk_messages(&bag.source, limits, chunk_offset)?);
                let mut cache = self.cache.lock().unwrap_or_else(PoisonError::into_inner);
                if cache.len() >= CACHED_CHUNKS {
                    cache.pop_front();
                }
                cache.push_back((key, c.clone()));
                c
            }
        };
        if ordinal >= chunk.len() {
            return Err(ReadError::Corrupt {
                path: bag.source.path().to_owned(),
                offset: chunk_offset,
                what: "chunk record",
                reason: format!(
                    "holds {} messages, message {ordinal} was indexed (the file changed?)",
                    chunk.len()
                ),
            });
        }
        Ok(Payload::InChunk(chunk, ordinal))
    }

    /// Fetches the message of `stream` at entry `i` and runs `f` on its bytes; a [`CdrError`]
    /// becomes a [`ReadError::Message`] naming the file, topic, message and place.
    fn with_message<T>(
        &self,
        scene: usize,
        bag: &Bag,
        stream: Stream,
        i: usize,
        f: impl FnOnce(&Entry, &[u8]) -> Result<T, CdrError>,
    ) -> Result<T, ReadError> {
        let Some(s) = &bag.streams[stream.slot()] else {
            // Links exist only for indexed streams.
            return Err(ReadError::Corrupt {
                path: bag.source.path().to_owned(),
                offset: 0,
                what: "index",
                reason: format!("no {} stream", stream.name()),
            });
        };
        let e = s.entries[i];
        let payload = self.fetch(scene, bag, e.location)?;
        f(&e, payload.bytes()).map_err(|source| ReadError::Message {
            path: bag.source.path().to_owned(),
            topic: s.topic.clone(),
            index: e.index,
            location: e.location,
            source,
        })
    }

    /// Decodes frame `index` of scene `scene`, with what had to be left out.
    ///
    /// # Errors
    /// An index out of range, an IO error, a corrupt chunk, or a message that does not decode
    /// (naming the file, topic, message and field).
    pub fn frame_with_report(&self, scene: usize, index: usize) -> Result<(Frame, FrameReport), ReadError> {
        self.assemble(scene, index, true)
    }

    /// [`Self::frame_with_report`], the camera message decoded only when `with_camera`.
    fn assemble(
        &self,
        scene: usize,
        index: usize,
        with_camera: bool,
    ) -> Result<(Frame, FrameReport), ReadError> {
        let (bag, links) = self.links(scene, index)?;
        let mut frame = Frame::default();
        let mut report = FrameReport::default();
        let reference = match self.config.reference {
            Reference::Lidar => Stream::Lidar,
            Reference::Camera => Stream::Camera,
            Reference::GroundTruth => Stream::GroundTruth,
        };
        if let (Some(s), Some(i)) = (&bag.streams[reference.slot()], links[reference.slot()]) {
            frame.timestamp = s.entries[i].stamp;
        }
        for stream in STREAMS {
            let Some(i) = links[stream.slot()] else {
                continue;
            };
            match stream {
                Stream::Lidar => {
                    let cfg = &self.config;
                    let (decoded, frame_id) = self.with_message(scene, bag, stream, i, |_, b| {
                        let cloud = PointCloud2::from_cdr(b)?;
                        let d = scan_from_cloud(&cloud, &cfg.cloud_fields, cfg.lidar_axes)?;
                        Ok((d, cloud.header.frame_id))
                    })?;
                    report.skipped_non_finite_points = decoded.skipped_non_finite;
                    let stamp = decoded.scan.timestamp().unwrap_or(frame.timestamp);
                    frame.vehicle_from_lidar = self.extrinsic(bag, &frame_id, stamp);
                    if frame.vehicle_from_lidar.is_none() {
                        report.missing_extrinsic = Some(format!(
                            "no {} entry {} -> {frame_id}",
                            self.config.topics.tf_static.as_deref().unwrap_or("tf_static"),
                            self.config.base_frame
                        ));
                    }
                    report.lidar_frame_id = Some(frame_id);
                    frame.lidar = Some(decoded.scan);
                }
                Stream::Camera if !with_camera => {}
                Stream::Camera => {
                    frame.camera = Some(self.with_message(scene, bag, stream, i, |e, b| {
                        let (timestamp, image) = if e.kind == Kind::Image {
                            let m = Image::from_cdr(b)?;
                            (m.header.stamp.to_timestamp(), rgb_from_image(&m)?)
                        } else {
                            let m = CompressedImage::from_cdr(b)?;
                            (m.header.stamp.to_timestamp(), rgb_from_compressed(&m)?)
                        };
                        Ok(CameraImage { timestamp, image })
                    })?);
                }
                Stream::GroundTruth => {
                    let world_from_base = self.with_message(scene, bag, stream, i, |e, b| match e.kind {
                        Kind::Odometry => Odometry::from_cdr(b)?.pose.to_pose("pose.pose"),
                        Kind::PoseStamped => PoseStamped::from_cdr(b)?.pose.to_pose("pose"),
                        Kind::TfMessage => match TfMessage::from_cdr(b)?.transforms.get(e.transform) {
                            Some(t) => t.transform.to_pose("transforms.transform"),
                            None => Err(CdrError::InvalidValue {
                                field: "transforms",
                                reason: format!("no transform {} (the file changed?)", e.transform),
                            }),
                        },
                        _ => PoseWithCovarianceStamped::from_cdr(b)?.pose.to_pose("pose.pose"),
                    })?;
                    frame.world_from_vehicle = Some(world_from_base * base_link_from_vehicle());
                }
                Stream::Speed => {
                    let v = self.with_message(scene, bag, stream, i, |e, b| {
                        Ok(if e.kind == Kind::Odometry {
                            Odometry::from_cdr(b)?.linear[0]
                        } else {
                            TwistStamped::from_cdr(b)?.linear[0]
                        })
                    })?;
                    frame.speed_mps = Some(v).filter(|v| v.is_finite());
                }
                Stream::Steering => {
                    let m = self.with_message(scene, bag, stream, i, |_, b| Steering::from_cdr(b))?;
                    frame.steering_wheel_angle_rad =
                        Some(-m.steering_wheel_angle_rad).filter(|v| v.is_finite());
                }
                Stream::Instruction => {
                    frame.instruction = Some(self.with_message(scene, bag, stream, i, |_, b| {
                        InstructionMsg::from_cdr(b)?.instruction()
                    })?);
                }
                Stream::Expert | Stream::TfStatic => {}
            }
        }
        Ok((frame, report))
    }

    /// The expert's label of a frame (positive = right), `None` where the bag has none near it.
    ///
    /// # Errors
    /// As [`McapDataset::frame_with_report`].
    pub fn expert_label(&self, scene: usize, index: usize) -> Result<Option<ExpertLabel>, ReadError> {
        let (bag, links) = self.links(scene, index)?;
        let Some(i) = links[Stream::Expert.slot()] else {
            return Ok(None);
        };
        let m = self.with_message(scene, bag, Stream::Expert, i, |_, b| Steering::from_cdr(b))?;
        let label = ExpertLabel {
            steering_wheel_angle_rad: -m.steering_wheel_angle_rad,
            wheel_angle_rad: -m.wheel_angle_rad,
        };
        Ok(Some(label).filter(|l| l.steering_wheel_angle_rad.is_finite() && l.wheel_angle_rad.is_finite()))
    }

    /// `vehicle_from_lidar` (SSIL vehicle axes) from the static transforms
    /// `base_frame → … → lidar_frame`.
    fn extrinsic(&self, bag: &Bag, lidar_frame: &str, t: Timestamp) -> Option<Pose> {
        static_chain(&bag.static_tf, &self.config.base_frame, lidar_frame, t)
            .map(|base_from_lidar| vehicle_from_base_link() * base_from_lidar)
    }

    /// `parent_from_child` through the chain of static transforms of a scene (the latest of
    /// each edge), `None` when `child` does not lead to `parent`.
    #[must_use]
    pub fn static_transform(&self, scene: usize, parent: &str, child: &str) -> Option<Pose> {
        let bag = self.bags.get(scene)?;
        static_chain(&bag.static_tf, parent, child, Timestamp(i64::MAX))
    }
}

/// How many edges a static transform chain may have (a guard against cycles).
const MAX_CHAIN: usize = 64;

/// `parent_from_child` through the static edges: for each edge the latest one stamped at or
/// before `t`, else the earliest.
fn static_chain(edges: &[StaticTf], parent: &str, child: &str, t: Timestamp) -> Option<Pose> {
    let mut current = child;
    let mut parent_from_child = Pose::identity();
    for _ in 0..MAX_CHAIN {
        if frame_id_eq(current, parent) {
            return Some(parent_from_child);
        }
        let mut best: Option<&StaticTf> = None;
        let mut earliest: Option<&StaticTf> = None;
        for s in edges.iter().filter(|s| frame_id_eq(&s.child, current)) {
            if earliest.is_none_or(|e| s.stamp < e.stamp) {
                earliest = Some(s);
            }
            if s.stamp <= t && best.is_none_or(|b| s.stamp >= b.stamp) {
                best = Some(s);
            }
        }
        let edge = best.or(earliest)?;
        parent_from_child = edge.parent_from_child * parent_from_child;
        current = &edge.parent;
    }
    None
}

impl DrivingDataset for McapDataset {
    fn kind(&self) -> &'static str {
        "mcap"
    }

    fn scenes(&self) -> &[SceneInfo] {
        &self.scenes
    }

    fn frame(&self, scene: usize, index: usize) -> Result<Frame, BoxError> {
        self.frame_logged(scene, index, true)
    }

    fn frame_without_camera(&self, scene: usize, index: usize) -> Result<Frame, BoxError> {
        self.frame_logged(scene, index, false)
    }
}

impl McapDataset {
    /// [`Self::assemble`], with what had to be left out logged.
    fn frame_logged(&self, scene: usize, index: usize, with_camera: bool) -> Result<Frame, BoxError> {
        let (frame, report) = self.assemble(scene, index, with_camera)?;
        if report.skipped_non_finite_points > 0 {
            tracing::warn!(
                scene,
                index,
                skipped = report.skipped_non_finite_points,
                "LiDAR points with NaN or infinite values were skipped"
            );
        }
        if let Some(why) = &report.missing_extrinsic {
            tracing::debug!(scene, index, "vehicle_from_lidar is None: {why}");
        }
        Ok(frame)
    }
}

/// Walks one bag and builds its index and scene description.
fn index_bag(source: Source, config: &ReaderConfig) -> Result<(Bag, SceneInfo), ReadError> {
    let path = || source.path().to_owned();
    // Topic → the streams reading it.
    let mut wanted: HashMap<&str, Vec<Stream>> = HashMap::new();
    for stream in STREAMS {
        for topic in stream.topics(&config.topics) {
            wanted.entry(topic).or_default().push(stream);
        }
    }
    let mut entries: HashMap<String, Vec<Entry>> = HashMap::new();
    let mut counters: HashMap<String, usize> = HashMap::new();
    let mut static_tf = Vec::new();
    let mut checked: HashMap<u16, Kind> = HashMap::new();
    let mut undefined_channel_messages = 0usize;
    let walk = walk(&source, &config.limits, |m| {
        let Some(channel) = m.channel else {
            undefined_channel_messages += 1;
            return Ok(());
        };
        let topic = channel.topic.as_str();
        let Some(streams) = wanted.get(topic) else {
            return Ok(());
        };
        let counter = counters.entry(topic.to_owned()).or_insert(0);
        let index = *counter;
        *counter += 1;
        let kind = match checked.get(&m.channel_id) {
            Some(&k) => k,
            None => {
                if channel.message_encoding != MESSAGE_ENCODING {
                    return Err(ReadError::UnsupportedEncoding {
                        path: path(),
                        topic: topic.to_owned(),
                        encoding: channel.message_encoding.clone(),
                    });
                }
                let kind = Kind::from_schema(&channel.schema_name);
                for &stream in streams {
                    if !kind.is_some_and(|k| stream.accepts(k)) {
                        return Err(ReadError::UnexpectedType {
                            path: path(),
                            topic: topic.to_owned(),
                            found: channel.schema_name.clone(),
                            wanted: stream.wanted(),
                        });
                    }
                }
                // Every stream accepted it, so the kind is known.
                let Some(kind) = kind else { return Ok(()) };
                checked.insert(m.channel_id, kind);
                kind
            }
        };
        let message_error = |source: CdrError| ReadError::Message {
            path: path(),
            topic: topic.to_owned(),
            index,
            location: m.location,
            source,
        };
        if kind == Kind::TfMessage {
            let tf = TfMessage::from_cdr(m.data).map_err(message_error)?;
            let is_static = streams.contains(&Stream::TfStatic);
            let is_ground_truth = streams.contains(&Stream::GroundTruth);
            for (j, t) in tf.transforms.into_iter().enumerate() {
                let stamp = t.header.stamp.to_timestamp();
                if is_ground_truth
                    && frame_id_eq(&t.header.frame_id, &config.world_frame)
                    && frame_id_eq(&t.child_frame_id, &config.base_frame)
                {
                    entries.entry(topic.to_owned()).or_default().push(Entry {
                        stamp,
                        index,
                        location: m.location,
                        kind,
                        transform: j,
                    });
                }
                if is_static {
                    static_tf.push(StaticTf {
                        stamp,
                        parent_from_child: t
                            .transform
                            .to_pose("transforms.transform")
                            .map_err(message_error)?,
                        parent: t.header.frame_id,
                        child: t.child_frame_id,
                    });
                }
            }
            return Ok(());
        }
        let stamp = peek_header_stamp(m.data).map_err(message_error)?;
        entries.entry(topic.to_owned()).or_default().push(Entry {
            stamp,
            index,
            location: m.location,
            kind,
            transform: 0,
        });
        Ok(())
    })?;

    let present = |topic: &str| walk.channels.values().any(|c| c.topic == topic);
    let mut warnings = Vec::new();
    if undefined_channel_messages > 0 {
        warnings.push(format!(
            "{undefined_channel_messages} messages refer to channels no Channel record defines; \
             they were ignored"
        ));
    }
    let mut streams: Vec<Option<StreamIndex>> = vec![None; STREAMS.len()];
    for stream in STREAMS {
        if stream == Stream::TfStatic {
            continue;
        }
        let candidates = stream.topics(&config.topics);
        if candidates.is_empty() {
            continue;
        }
        let Some(topic) = candidates.iter().copied().find(|t| present(t)) else {
            warnings.push(format!(
                "{}: no topic {} in the bag; {} is None in every frame",
                stream.name(),
                candidates.join(" or "),
                stream.name()
            ));
            continue;
        };
        let mut list = entries.get(topic).cloned().unwrap_or_default();
        list.sort_by_key(|e| (e.stamp, e.index, e.transform));
        streams[stream.slot()] = Some(StreamIndex {
            topic: topic.to_owned(),
            entries: list,
        });
    }

    let reference = match config.reference {
        Reference::Lidar => Stream::Lidar,
        Reference::Camera => Stream::Camera,
        Reference::GroundTruth => Stream::GroundTruth,
    };
    let mut frames = Vec::new();
    if let Some(r) = &streams[reference.slot()] {
        let duplicates = r.entries.windows(2).filter(|w| w[0].stamp == w[1].stamp).count();
        if duplicates > 0 {
            warnings.push(format!(
                "{}: {duplicates} messages on {} repeat the previous header stamp",
                reference.name(),
                r.topic
            ));
        }
        let mut misses = [0usize; STREAMS.len()];
        for (i, e) in r.entries.iter().enumerate() {
            let mut links = [None; STREAMS.len()];
            links[reference.slot()] = Some(i);
            for stream in STREAMS {
                if stream == reference {
                    continue;
                }
                let Some(s) = &streams[stream.slot()] else {
                    continue;
                };
                let found = if stream == Stream::Instruction {
                    latest(&s.entries, e.stamp, config.tolerance_ns)
                } else {
                    nearest(&s.entries, e.stamp, config.tolerance_ns)
                };
                if found.is_none() {
                    misses[stream.slot()] += 1;
                }
                links[stream.slot()] = found;
            }
            frames.push(links);
        }
        for stream in STREAMS {
            let n = misses[stream.slot()];
            if n == 0 {
                continue;
            }
            if let Some(s) = &streams[stream.slot()] {
                warnings.push(format!(
                    "{}: {n} of {} frames have no message on {} within {} ms; {} is None there",
                    stream.name(),
                    frames.len(),
                    s.topic,
                    config.tolerance_ns as f64 / 1e6,
                    stream.name()
                ));
            }
        }
    } else {
        warnings.push(format!(
            "the reference stream ({}) is missing: the scene has no frames",
            reference.name()
        ));
    }
    if config.topics.tf_static.is_some() && static_tf.is_empty() && streams[Stream::Lidar.slot()].is_some() {
        warnings.push(format!(
            "no static transforms on {}: vehicle_from_lidar is None in every frame",
            config.topics.tf_static.as_deref().unwrap_or_default()
        ));
    }
    let name = source.path().file_name().map_or_else(
        || source.path().display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let info = SceneInfo {
        name,
        frames: frames.len(),
        warnings,
    };
    Ok((
        Bag {
            source,
            streams,
            frames,
            static_tf,
        },
        info,
    ))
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
