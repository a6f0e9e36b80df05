//! The one error type of this crate.

use std::fmt;
use std::io;
use std::path::PathBuf;

use crate::NpyError;

/// Anything that can go wrong reading A2D2 data.
///
/// Errors from the pure `parse_*` functions carry no path; [`crate::A2d2Dataset`] wraps them in
/// [`A2d2Error::File`], which names the file.
#[derive(Debug, thiserror::Error)]
pub enum A2d2Error {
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
        cause: Box<A2d2Error>,
    },
    /// Malformed JSON, or JSON of the wrong shape (a missing field, a string where a number
    /// belongs); serde's message names the line and column, and the field where it can.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// A JSON field with a value that cannot be used.
    #[error("field `{field}`: {reason}")]
    Field {
        /// The field, as a dotted path (`cameras.front_center.view.x-axis`, `lidar_ids.7`).
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A bus signal with the wrong unit string (A2D2's own spellings, e.g. `Unit_DegreOfArc`).
    #[error("signal `{signal}`: unit {found:?}, expected {expected:?}")]
    Unit {
        /// The signal.
        signal: &'static str,
        /// The unit A2D2 documents.
        expected: &'static str,
        /// The unit in the file.
        found: Option<String>,
    },
    /// An `.npz` that is not a readable ZIP archive.
    #[error("not a readable npz (ZIP) archive: {0}")]
    Zip(#[from] zip::result::ZipError),
    /// An `.npy` member of an `.npz` that does not parse.
    #[error("member {member}: {cause}")]
    Npy {
        /// The member's name (`pcloud_points.npy`).
        member: String,
        /// What is wrong.
        cause: NpyError,
    },
    /// An `.npz` member of the wrong dtype, shape or length, or that does not decompress.
    #[error("member {member}: {reason}")]
    Member {
        /// The member's name.
        member: String,
        /// What is wrong.
        reason: String,
    },
    /// An `.npz` with neither `pcloud_points.npy` (sensor-fusion set) nor `points.npy`
    /// (semantic set).
    #[error("no pcloud_points.npy or points.npy member (members: {members:?})")]
    NoPoints {
        /// The members found.
        members: Vec<String>,
    },
    /// A point's `lidar_id` that the frame's `lidar_ids` does not name.
    #[error("point {index}: lidar_id {id} is not in the frame's lidar_ids")]
    LidarId {
        /// 0-based index of the (valid) point.
        index: usize,
        /// The id.
        id: i64,
    },
    /// The points are not a valid [`dataset::LidarScan`](::dataset::LidarScan) (e.g. NaN).
    #[error("{0}")]
    Scan(#[from] dataset::ScanError),
    /// An image that does not decode.
    #[error("{0}")]
    Image(#[from] image::ImageError),
    /// The bus signal file of the scene could not be read when the dataset was opened; the frames
    /// of that scene report it rather than pretend there were no bus signals.
    #[error("{}: {message}", path.display())]
    Bus {
        /// The bus signal file.
        path: PathBuf,
        /// The error met when reading it.
        message: String,
    },
    /// No scene folders (`YYYYMMDD_hhmmss`) under the data root.
    #[error("{}: no scene folders (YYYYMMDD_hhmmss)", dir.display())]
    NoScenes {
        /// The folder searched.
        dir: PathBuf,
    },
    /// A scene index past the end, or a frame index past the end of its scene.
    #[error(transparent)]
    Index(#[from] dataset::IndexError),
    /// A configuration value that cannot be used.
    #[error("config: {field} {reason}")]
    Config {
        /// The setting, as its [`crate::A2d2Config`] field is named.
        field: &'static str,
        /// The rule it breaks, with the value it has.
        reason: ConfigReason,
    },
}

/// Why a setting is rejected: the rule it breaks, with the value it has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigReason {
    /// A count of microseconds that is zero or negative.
    NotPositive {
        /// The value.
        value: i64,
    },
}

impl fmt::Display for ConfigReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotPositive { value } => write!(f, "must be positive, got {value}"),
        }
    }
}

impl A2d2Error {
    /// Wraps `self` as an error inside the file `path`.
    pub(crate) fn in_file(self, path: impl Into<PathBuf>) -> Self {
        Self::File {
            path: path.into(),
            cause: Box::new(self),
        }
    }

    pub(crate) fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Field {
            field: field.into(),
            reason: reason.into(),
        }
    }
}
