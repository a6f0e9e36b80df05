//! The one error type of this crate.

use std::fmt;
use std::io;
use std::path::PathBuf;

/// Anything that can go wrong reading nuScenes data.
///
/// Errors from the pure `parse_*` functions carry no path; [`crate::NuscenesDataset`] wraps them
/// in [`NuscenesError::File`], which names the file.
#[derive(Debug, thiserror::Error)]
pub enum NuscenesError {
    /// A file or folder could not be read.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating-system error.
        cause: io::Error,
    },
    /// A required file or folder is missing.
    #[error("{} is missing", path.display())]
    Missing {
        /// Where it was expected.
        path: PathBuf,
    },
    /// An error inside a file.
    #[error("{}: {cause}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong inside it.
        cause: Box<NuscenesError>,
    },
    /// Malformed JSON, or JSON of the wrong shape (a missing field, a string where a number
    /// belongs); serde's message names the line and column, and the field where it can.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// A record of a table (or a CAN bus message) with a bad value.
    #[error("record {index} (token {token:?}), field `{field}`: {reason}")]
    Record {
        /// 0-based index of the record in its JSON array.
        index: usize,
        /// Its token (empty for CAN bus messages, which have none).
        token: String,
        /// The field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A token that names no record of the table it refers to.
    #[error("record {index} (token {token:?}), field `{field}`: no {table} record has token {target:?}")]
    UnknownToken {
        /// 0-based index of the referring record.
        index: usize,
        /// Its token.
        token: String,
        /// The field holding the reference.
        field: &'static str,
        /// The table referred to.
        table: &'static str,
        /// The token that was not found.
        target: String,
    },
    /// A `next`/`prev` chain that loops, leaves its scene or changes sensor.
    #[error("scene {scene}: {reason}")]
    Chain {
        /// The scene's name.
        scene: String,
        /// What is wrong.
        reason: String,
    },
    /// A `.pcd.bin` whose size is not a multiple of 20 bytes.
    #[error("pcd.bin has {size} bytes, which is not a multiple of 20 (x, y, z, intensity, ring as f32)")]
    PcdBinSize {
        /// The size in bytes.
        size: usize,
    },
    /// A ring index that is not a whole number in `0..=65535`.
    #[error("point {index}: ring {value} is not a whole number in 0..=65535")]
    PcdRing {
        /// 0-based index of the point.
        index: usize,
        /// The value read.
        value: f32,
    },
    /// The points are not a valid [`dataset::LidarScan`](::dataset::LidarScan) (e.g. NaN).
    #[error("{0}")]
    Scan(#[from] dataset::ScanError),
    /// An image that does not decode.
    #[error("{0}")]
    Image(#[from] image::ImageError),
    /// A CAN bus file of the scene could not be read when the dataset was opened; the frames of
    /// that scene report it rather than pretend there was no CAN data.
    #[error("{}: {message}", path.display())]
    CanBus {
        /// The CAN bus file.
        path: PathBuf,
        /// The error met when reading it.
        message: String,
    },
    /// A scene index past the end, or a frame index past the end of its scene.
    #[error(transparent)]
    Index(#[from] dataset::IndexError),
    /// A configuration value that cannot be used.
    #[error("config: {field} {reason}")]
    Config {
        /// The setting, as its [`crate::NuscenesConfig`] field is named.
        field: &'static str,
        /// The rule it breaks, with the value it has.
        reason: ConfigReason,
    },
}

/// Why a setting is rejected: the rule it breaks, with the value it has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigReason {
    /// A count of microseconds that is negative.
    Negative {
        /// The value.
        value: i64,
    },
}

impl fmt::Display for ConfigReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Negative { value } => write!(f, "must not be negative, got {value}"),
        }
    }
}

impl NuscenesError {
    /// Wraps `self` as an error inside the file `path`.
    pub(crate) fn in_file(self, path: impl Into<PathBuf>) -> Self {
        Self::File {
            path: path.into(),
            cause: Box::new(self),
        }
    }
}
