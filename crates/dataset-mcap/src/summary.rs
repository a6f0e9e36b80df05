//! Topic-level summaries of any MCAP file (any profile, any encoding): per topic, the schema,
//! the encoding and how many messages it holds, counted by reading every record (the file's own
//! statistics record is not trusted).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::error::ReadError;
use crate::index::{ReadLimits, Source, walk};

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSummary {
    /// The topic name.
    pub topic: String,
    /// Its schema name (`nav_msgs/msg/Odometry`; empty when the channel has none).
    pub schema_name: String,
    /// Its message encoding (`cdr`, `ros1`, ...).
    pub message_encoding: String,
    /// Number of messages.
    pub message_count: u64,
    /// Smallest and largest log time, nanoseconds; `None` without messages.
    pub log_time_range: Option<(u64, u64)>,
}

/// What a bag holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagSummary {
    /// The file (or the name given to bytes in memory).
    pub path: PathBuf,
    /// The header's profile (`ros2`, `ros1`, or empty).
    pub profile: String,
    /// Every topic with a channel, sorted by name. Channels that share a topic are merged.
    pub topics: Vec<TopicSummary>,
    /// Number of chunk records.
    pub chunks: u64,
    /// Messages whose channel id no Channel record defines (not in [`BagSummary::topics`]).
    pub undefined_channel_messages: u64,
}

impl BagSummary {
    /// Reads every record of a file.
    ///
    /// # Errors
    /// An IO error, or a truncated or corrupt file ([`ReadError::Truncated`],
    /// [`ReadError::Corrupt`], ...).
    pub fn read(path: &Path) -> Result<Self, ReadError> {
        Self::from_source(&Source::File(path.to_owned()), &ReadLimits::default())
    }

    /// Reads a bag held in memory; `name` is used in errors.
    ///
    /// # Errors
    /// As [`BagSummary::read`].
    pub fn from_bytes(name: &str, bytes: Vec<u8>) -> Result<Self, ReadError> {
        let source = Source::Memory {
            name: PathBuf::from(name),
            bytes: Arc::from(bytes),
        };
        Self::from_source(&source, &ReadLimits::default())
    }

    fn from_source(source: &Source, limits: &ReadLimits) -> Result<Self, ReadError> {
        // Per channel id: count and log time range.
        let mut per_channel: BTreeMap<u16, (u64, Option<(u64, u64)>)> = BTreeMap::new();
        let mut undefined_channel_messages = 0;
        let walk = walk(source, limits, |m| {
            if m.channel.is_none() {
                undefined_channel_messages += 1;
                return Ok(());
            }
            let e = per_channel.entry(m.channel_id).or_insert((0, None));
            e.0 += 1;
            e.1 = Some(match e.1 {
                None => (m.log_time, m.log_time),
                Some((a, b)) => (a.min(m.log_time), b.max(m.log_time)),
            });
            Ok(())
        })?;
        let mut topics: BTreeMap<String, TopicSummary> = BTreeMap::new();
        for (id, ch) in &walk.channels {
            let (count, range) = per_channel.get(id).copied().unwrap_or((0, None));
            let t = topics.entry(ch.topic.clone()).or_insert_with(|| TopicSummary {
                topic: ch.topic.clone(),
                schema_name: ch.schema_name.clone(),
                message_encoding: ch.message_encoding.clone(),
                message_count: 0,
                log_time_range: None,
            });
            t.message_count += count;
            t.log_time_range = match (t.log_time_range, range) {
                (Some((a, b)), Some((c, d))) => Some((a.min(c), b.max(d))),
                (x, y) => x.or(y),
            };
        }
        Ok(Self {
            path: source.path().to_owned(),
            profile: walk.profile,
            topics: topics.into_values().collect(),
            chunks: walk.chunks,
            undefined_channel_messages,
        })
    }

    /// The summary of one topic.
    #[must_use]
    pub fn topic(&self, topic: &str) -> Option<&TopicSummary> {
        self.topics.iter().find(|t| t.topic == topic)
    }

    /// Number of messages on `topic` (0 for an unknown topic).
    #[must_use]
    pub fn count(&self, topic: &str) -> u64 {
        self.topic(topic).map_or(0, |t| t.message_count)
    }

    /// Number of messages in the whole file (those on undefined channels included).
    #[must_use]
    pub fn total_messages(&self) -> u64 {
        self.topics.iter().map(|t| t.message_count).sum::<u64>() + self.undefined_channel_messages
    }
}

/// Messages per topic of a file, counted by reading every record.
///
/// # Errors
/// As [`BagSummary::read`].
pub fn message_counts(path: &Path) -> Result<BTreeMap<String, u64>, ReadError> {
    Ok(BagSummary::read(path)?
        .topics
        .into_iter()
        .map(|t| (t.topic, t.message_count))
        .collect())
}
