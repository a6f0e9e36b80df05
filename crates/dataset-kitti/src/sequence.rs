//! [`KittiSequence`]: one sequence folder on disk.

use std::fs;
use std::path::{Path, PathBuf};

use dataset::{LidarScan, NumberedFileError};
use spatial::{Timestamp, Trajectory};

use crate::{KittiCalib, KittiError, parse_calib, parse_velodyne_bin};

/// One KITTI odometry sequence: its scan files, calibration, times and (if present) ground truth.
///
/// Accepted layouts:
/// - flat: `dir/{velodyne/, calib.txt, times.txt}` and optionally `dir/poses.txt`;
/// - official: `dataset/sequences/NN/{velodyne/, calib.txt, times.txt}` with the ground truth at
///   `dataset/poses/NN.txt` (i.e. `dir/../../poses/NN.txt`). `dir/poses.txt` wins when both exist.
#[derive(Debug, Clone)]
pub struct KittiSequence {
    dir: PathBuf,
    scan_paths: Vec<PathBuf>,
    calib: KittiCalib,
    times: Vec<Timestamp>,
    poses_path: Option<PathBuf>,
    ground_truth_cam0: Option<Trajectory>,
}

fn read_text(path: &Path) -> Result<String, KittiError> {
    fs::read_to_string(path).map_err(|source| KittiError::Io {
        path: path.to_owned(),
        cause: source,
    })
}

fn require(path: PathBuf, is_dir: bool) -> Result<PathBuf, KittiError> {
    let ok = if is_dir { path.is_dir() } else { path.is_file() };
    if ok {
        Ok(path)
    } else {
        Err(KittiError::Missing { path })
    }
}

/// The `.bin` files of `velodyne/`, ordered by scan number, checked to be `0..n` without gaps.
fn list_scans(velodyne: &Path) -> Result<Vec<PathBuf>, KittiError> {
    let io = |source| KittiError::Io {
        path: velodyne.to_owned(),
        cause: source,
    };
    let mut paths = Vec::new();
    for entry in fs::read_dir(velodyne).map_err(io)? {
        paths.push(entry.map_err(io)?.path());
    }
    let numbered = dataset::numbered_files(paths, "bin").map_err(|e| match e {
        NumberedFileError::Name { path } => KittiError::ScanName { path },
        NumberedFileError::Duplicate { first, second } => KittiError::DuplicateScan { first, second },
    })?;
    let mut out: Vec<PathBuf> = Vec::with_capacity(numbered.len());
    for (expected, (index, path)) in numbered.into_iter().enumerate() {
        // Sorted and without duplicates: the first number off its position shows a gap.
        if u64::try_from(expected).ok() != Some(index) {
            return Err(KittiError::MissingScan {
                dir: velodyne.to_owned(),
                index: expected,
            });
        }
        out.push(path);
    }
    Ok(out)
}

/// `dir/poses.txt`, else `dir/../../poses/NN.txt` where `NN` is the name of `dir`.
fn find_poses(dir: &Path) -> Option<PathBuf> {
    let flat = dir.join("poses.txt");
    if flat.is_file() {
        return Some(flat);
    }
    let name = match dir.file_name() {
        Some(n) => n.to_owned(),
        None => fs::canonicalize(dir).ok()?.file_name()?.to_owned(),
    };
    let mut file = name;
    file.push(".txt");
    let official = dir.join("..").join("..").join("poses").join(file);
    official.is_file().then_some(official)
}

impl KittiSequence {
    /// Opens the sequence in `dir` (see the type's documentation for the layouts), listing the
    /// scans and reading `calib.txt`, `times.txt` and the ground truth if there is one.
    ///
    /// # Errors
    /// A missing `velodyne/`, `calib.txt` or `times.txt`; a `.bin` whose name is not a number,
    /// two files with one number, or a gap in the numbers; a malformed `calib.txt`, `times.txt` or
    /// pose file (naming the file and line); or a `times.txt` or pose file whose number of lines
    /// differs from the number of scans.
    pub fn open(dir: &Path) -> Result<Self, KittiError> {
        let velodyne = require(dir.join("velodyne"), true)?;
        let calib_path = require(dir.join("calib.txt"), false)?;
        let times_path = require(dir.join("times.txt"), false)?;
        let scan_paths = list_scans(&velodyne)?;
        let calib = parse_calib(&read_text(&calib_path)?).map_err(|e| e.in_file(&calib_path))?;
        let times = spatial::text::parse_times(&read_text(&times_path)?)
            .map_err(|e| KittiError::from(e).in_file(&times_path))?;
        if times.len() != scan_paths.len() {
            return Err(KittiError::LineCount {
                path: times_path,
                lines: times.len(),
                scans: scan_paths.len(),
            });
        }
        let poses_path = find_poses(dir);
        let ground_truth_cam0 = match &poses_path {
            None => None,
            Some(path) => {
                let poses = spatial::text::parse_kitti_poses(&read_text(path)?)
                    .map_err(|e| KittiError::from(e).in_file(path))?;
                if poses.len() != scan_paths.len() {
                    return Err(KittiError::LineCount {
                        path: path.clone(),
                        lines: poses.len(),
                        scans: scan_paths.len(),
                    });
                }
                let traj =
                    Trajectory::new(poses, Some(times.clone())).map_err(|source| KittiError::Trajectory {
                        path: path.clone(),
                        cause: source,
                    })?;
                Some(traj)
            }
        };
        Ok(Self {
            dir: dir.to_owned(),
            scan_paths,
            calib,
            times,
            poses_path,
            ground_truth_cam0,
        })
    }

    /// The folder this sequence was opened from.
    #[must_use]
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of scans.
    #[must_use]
    pub fn len(&self) -> usize {
        self.scan_paths.len()
    }

    /// Whether the sequence has no scans.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.scan_paths.is_empty()
    }

    /// The path of scan `i`, if it exists.
    #[must_use]
    pub fn scan_path(&self, i: usize) -> Option<&Path> {
        self.scan_paths.get(i).map(PathBuf::as_path)
    }

    /// The calibration.
    #[must_use]
    pub fn calib(&self) -> &KittiCalib {
        &self.calib
    }

    /// The scan times from `times.txt` (since the start of the sequence), one per scan.
    #[must_use]
    pub fn times(&self) -> &[Timestamp] {
        &self.times
    }

    /// The ground-truth file that was read, if any.
    #[must_use]
    pub fn poses_path(&self) -> Option<&Path> {
        self.poses_path.as_deref()
    }

    /// Reads scan `i` with its timestamp from `times.txt`.
    ///
    /// # Errors
    /// [`KittiError::ScanIndex`] past the end; otherwise IO or format errors naming the file.
    pub fn read_scan(&self, i: usize) -> Result<LidarScan, KittiError> {
        let path = self.scan_paths.get(i).ok_or(KittiError::ScanIndex {
            index: i,
            len: self.len(),
        })?;
        let bytes = fs::read(path).map_err(|source| KittiError::Io {
            path: path.clone(),
            cause: source,
        })?;
        let scan = parse_velodyne_bin(&bytes).map_err(|e| e.in_file(path))?;
        Ok(scan.with_timestamp(Some(self.times[i])))
    }

    /// The ground truth as given: `world_from_cam0[i]`, world = camera 0 at scan 0, KITTI camera
    /// axes (x right, y down, z forward), timestamped with `times.txt`.
    #[must_use]
    pub fn ground_truth_cam0(&self) -> Option<&Trajectory> {
        self.ground_truth_cam0.as_ref()
    }

    /// The ground truth of the velodyne: `T_velo[i] = Tr⁻¹ · T_cam0[i] · Tr`, world = velodyne at
    /// scan 0, ISO 8855 axes (x forward, y left, z up), timestamped with `times.txt`.
    #[must_use]
    pub fn ground_truth_velo(&self) -> Option<Trajectory> {
        self.ground_truth_cam0
            .as_ref()
            .map(|t| t.conjugate(&self.calib.cam0_from_velo))
    }
}
