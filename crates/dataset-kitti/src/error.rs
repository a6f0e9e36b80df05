//! The one error type of this crate.

use std::io;
use std::path::PathBuf;

/// Anything that can go wrong reading KITTI data.
///
/// Errors from the pure `parse_*` functions carry no path; [`crate::KittiSequence`] wraps them
/// in [`KittiError::File`], which names the file.
#[derive(Debug, thiserror::Error)]
pub enum KittiError {
    /// A file or folder could not be read.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating-system error.
        cause: io::Error,
    },
    /// An error inside a file.
    #[error("{}: {cause}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong inside it.
        cause: Box<KittiError>,
    },
    /// A required file or folder of the sequence is missing.
    #[error("{} is missing", path.display())]
    Missing {
        /// Where it was expected.
        path: PathBuf,
    },
    /// A velodyne scan whose size is not a multiple of 16 bytes.
    #[error("velodyne scan has {size} bytes, which is not a multiple of 16 (x, y, z, reflectance as f32)")]
    BinSize {
        /// The size in bytes.
        size: usize,
    },
    /// The points of a velodyne scan are not a valid [`dataset::LidarScan`] (e.g. NaN).
    #[error("{0}")]
    Scan(#[from] dataset::ScanError),
    /// A malformed line in `calib.txt`.
    #[error("line {line}: {reason}")]
    CalibLine {
        /// 1-based line number.
        line: usize,
        /// The key of the line (`P0`..`P3`, `Tr`), empty when there is none.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
    /// `calib.txt` has no `Tr:` line.
    #[error("no `Tr:` line (velodyne to camera 0 transform)")]
    MissingTr,
    /// A malformed line in `times.txt` or a pose file.
    #[error("{0}")]
    Text(#[from] spatial::text::ParseError),
    /// A `.bin` file in `velodyne/` whose stem is not a decimal number.
    #[error("{} is not named by a scan number (NNNNNN.bin)", path.display())]
    ScanName {
        /// The file.
        path: PathBuf,
    },
    /// Two `.bin` files with the same scan number (e.g. `1.bin` and `000001.bin`).
    #[error("{} and {} have the same scan number", first.display(), second.display())]
    DuplicateScan {
        /// One file.
        first: PathBuf,
        /// The other file.
        second: PathBuf,
    },
    /// Scan numbers do not run `0, 1, 2, ...` without gaps.
    #[error("{}: scan {index} is missing (scans must be numbered 0..n without gaps)", dir.display())]
    MissingScan {
        /// The `velodyne` folder.
        dir: PathBuf,
        /// The first missing scan number.
        index: usize,
    },
    /// A text file has a different number of data lines than there are scans.
    #[error("{} has {lines} lines but there are {scans} scans", path.display())]
    LineCount {
        /// The file (`times.txt` or the pose file).
        path: PathBuf,
        /// Its number of data lines.
        lines: usize,
        /// The number of scans.
        scans: usize,
    },
    /// The ground truth is not a valid [`spatial::Trajectory`] (e.g. times that do not increase).
    #[error("{}: {cause}", path.display())]
    Trajectory {
        /// The pose file.
        path: PathBuf,
        /// The broken invariant.
        cause: spatial::TrajectoryError,
    },
    /// A scan index past the end of the sequence.
    #[error("scan {index} requested but the sequence has {len} scans")]
    ScanIndex {
        /// The requested index.
        index: usize,
        /// The number of scans.
        len: usize,
    },
}

impl KittiError {
    /// Wraps `self` as an error inside the file `path`.
    pub(crate) fn in_file(self, path: impl Into<PathBuf>) -> Self {
        Self::File {
            path: path.into(),
            cause: Box::new(self),
        }
    }
}
