//! Frame assembly: fetching the messages a frame links to (with a small cache of decompressed
//! chunks) and decoding them into a [`Frame`].

use std::collections::VecDeque;
use std::sync::{Arc, PoisonError};

use dataset::{BoxError, CameraImage, Frame};

use super::McapDataset;
use super::config::{FrameReport, Reference};
use super::scan_bag::Bag;
use super::streams::{Entry, Kind, STREAMS, Stream};
use crate::cdr::RosMessage;
use crate::error::{CdrError, MessageLocation, ReadError};
use crate::image_msgs::{CompressedImage, Image, rgb_from_compressed, rgb_from_image};
use crate::index::{read_chunk_messages, read_record_message};
use crate::point_cloud2::{PointCloud2, scan_from_cloud};
use crate::pose_msgs::{Odometry, PoseStamped, PoseWithCovarianceStamped, TfMessage, TwistStamped};
use crate::ssil_msgs::{ExpertLabel, InstructionMsg, Steering};
use crate::topics::base_link_from_vehicle;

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

pub(super) type ChunkCache = VecDeque<((usize, u64), Arc<Vec<Vec<u8>>>)>;

impl McapDataset {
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
}

impl McapDataset {
    /// [`Self::assemble`], with what had to be left out logged.
    pub(super) fn frame_logged(
        &self,
        scene: usize,
        index: usize,
        with_camera: bool,
    ) -> Result<Frame, BoxError> {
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
