//! Opening a bag: one walk over its records that indexes the messages of the configured topics
//! and decodes the TF ones, then the frames linked to the reference stream and the scene's
//! warnings.

use std::collections::HashMap;

use dataset::SceneTable;

use super::config::{ReaderConfig, Reference};
use super::streams::{Entry, Kind, STREAMS, Stream, StreamIndex, latest, nearest};
use super::tf::{StaticTf, frame_id_eq};
use crate::cdr::RosMessage;
use crate::error::{CdrError, ReadError};
use crate::header::peek_header_stamp;
use crate::index::{ChannelInfo, RawMessage, Source, Walk, walk};
use crate::pose_msgs::TfMessage;
use crate::schemas::MESSAGE_ENCODING;

/// One bag's index (its frames' [`Links`] are kept beside it, in the [`SceneTable`]).
#[derive(Debug)]
pub(super) struct Bag {
    pub(super) source: Source,
    pub(super) streams: Vec<Option<StreamIndex>>,
    pub(super) static_tf: Vec<StaticTf>,
}

/// One frame: per stream slot, the entry index in that stream.
pub(super) type Links = [Option<usize>; STREAMS.len()];

/// Walks one bag, builds its index and scene description and appends them to `scenes`.
pub(super) fn index_bag(
    source: Source,
    config: &ReaderConfig,
    scenes: &mut SceneTable<Bag, Links>,
) -> Result<(), ReadError> {
    let wanted = wanted_streams(config);
    let mut walked = Walked::default();
    let walk = walk(&source, &config.limits, |m| {
        walked.message(&source, config, &wanted, m)
    })?;

    let mut warnings = Vec::new();
    let undefined_channel_messages = walked.undefined_channel_messages;
    if undefined_channel_messages > 0 {
        warnings.push(format!(
            "{undefined_channel_messages} messages refer to channels no Channel record defines; \
             they were ignored"
        ));
    }
    let streams = stream_indexes(config, &walk, &walked.entries, &mut warnings);
    let frames = link_frames(config, &streams, &mut warnings);
    let static_tf = walked.static_tf;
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
    let bag = Bag {
        source,
        streams,
        static_tf,
    };
    scenes.push(name, warnings, bag, frames);
    Ok(())
}

/// Topic → the streams reading it.
fn wanted_streams(config: &ReaderConfig) -> HashMap<&str, Vec<Stream>> {
    let mut wanted: HashMap<&str, Vec<Stream>> = HashMap::new();
    for stream in STREAMS {
        for topic in stream.topics(&config.topics) {
            wanted.entry(topic).or_default().push(stream);
        }
    }
    wanted
}

/// What the walk over a bag's records collects.
#[derive(Default)]
struct Walked {
    /// Topic → its indexed messages, in file order.
    entries: HashMap<String, Vec<Entry>>,
    /// Topic → how many of its messages the walk has met.
    counters: HashMap<String, usize>,
    static_tf: Vec<StaticTf>,
    /// Channel id → the kind of its messages, once its encoding and type were checked.
    checked: HashMap<u16, Kind>,
    undefined_channel_messages: usize,
}

impl Walked {
    /// Indexes one message of the walk (or counts it when its channel is undefined); a message on
    /// a topic no stream reads is skipped.
    fn message(
        &mut self,
        source: &Source,
        config: &ReaderConfig,
        wanted: &HashMap<&str, Vec<Stream>>,
        m: &RawMessage<'_>,
    ) -> Result<(), ReadError> {
        let path = || source.path().to_owned();
        let Some(channel) = m.channel else {
            self.undefined_channel_messages += 1;
            return Ok(());
        };
        let topic = channel.topic.as_str();
        let Some(streams) = wanted.get(topic) else {
            return Ok(());
        };
        let counter = self.counters.entry(topic.to_owned()).or_insert(0);
        let index = *counter;
        *counter += 1;
        let kind = match self.checked.get(&m.channel_id) {
            Some(&k) => k,
            None => {
                let kind = channel_kind(source, channel, streams)?;
                // Every stream accepted it, so the kind is known.
                let Some(kind) = kind else { return Ok(()) };
                self.checked.insert(m.channel_id, kind);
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
            return self.tf_message(config, streams, topic, index, m, message_error);
        }
        let stamp = peek_header_stamp(m.data).map_err(message_error)?;
        self.entries.entry(topic.to_owned()).or_default().push(Entry {
            stamp,
            index,
            location: m.location,
            kind,
            transform: 0,
        });
        Ok(())
    }

    /// Decodes a TF message: its `world_frame → base_frame` transforms are entries when the topic
    /// is the ground truth, and all its transforms are static ones when the topic is `/tf_static`.
    fn tf_message(
        &mut self,
        config: &ReaderConfig,
        streams: &[Stream],
        topic: &str,
        index: usize,
        m: &RawMessage<'_>,
        message_error: impl Fn(CdrError) -> ReadError,
    ) -> Result<(), ReadError> {
        let tf = TfMessage::from_cdr(m.data).map_err(&message_error)?;
        let is_static = streams.contains(&Stream::TfStatic);
        let is_ground_truth = streams.contains(&Stream::GroundTruth);
        for (j, t) in tf.transforms.into_iter().enumerate() {
            let stamp = t.header.stamp.to_timestamp();
            if is_ground_truth
                && frame_id_eq(&t.header.frame_id, &config.world_frame)
                && frame_id_eq(&t.child_frame_id, &config.base_frame)
            {
                self.entries.entry(topic.to_owned()).or_default().push(Entry {
                    stamp,
                    index,
                    location: m.location,
                    kind: Kind::TfMessage,
                    transform: j,
                });
            }
            if is_static {
                self.static_tf.push(StaticTf {
                    stamp,
                    parent_from_child: t
                        .transform
                        .to_pose("transforms.transform")
                        .map_err(&message_error)?,
                    parent: t.header.frame_id,
                    child: t.child_frame_id,
                });
            }
        }
        Ok(())
    }
}

/// Checks the first message of a channel: its encoding must be CDR and its type one that every
/// stream reading its topic accepts. The kind of its messages, when the schema names a known one.
fn channel_kind(
    source: &Source,
    channel: &ChannelInfo,
    streams: &[Stream],
) -> Result<Option<Kind>, ReadError> {
    let path = || source.path().to_owned();
    let topic = channel.topic.as_str();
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
    Ok(kind)
}

/// The index of every stream but `/tf_static`: the first of its candidate topics present in the
/// bag, its entries sorted by stamp; a stream with none of its topics in the bag is warned about.
fn stream_indexes(
    config: &ReaderConfig,
    walk: &Walk,
    entries: &HashMap<String, Vec<Entry>>,
    warnings: &mut Vec<String>,
) -> Vec<Option<StreamIndex>> {
    let present = |topic: &str| walk.channels.values().any(|c| c.topic == topic);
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
    streams
}

/// One frame per message of the reference stream, linked to the nearest message of every other
/// stream (the latest one for the instruction); repeated reference stamps, frames a stream
/// misses and a missing reference stream are warned about.
fn link_frames(
    config: &ReaderConfig,
    streams: &[Option<StreamIndex>],
    warnings: &mut Vec<String>,
) -> Vec<Links> {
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
    frames
}
