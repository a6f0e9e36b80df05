//! [`PcdDir`]: a folder of `N.pcd` files.

use std::fs;
use std::path::{Path, PathBuf};

use dataset::NumberedFileError;
use spatial::AxisConvention;

use crate::{PcdCloud, PcdError, parse_pcd};

/// A folder of PCD files named by a decimal number (`0.pcd`, `000017.pcd`, ...), in numeric order.
/// Numbers need not be contiguous; other files are ignored.
#[derive(Debug, Clone)]
pub struct PcdDir {
    dir: PathBuf,
    files: Vec<(u64, PathBuf)>,
    axes: AxisConvention,
}

impl PcdDir {
    /// Lists the `.pcd` files of `dir`; [`PcdDir::read`] will give their points in `axes`.
    ///
    /// # Errors
    /// The folder cannot be read, a `.pcd` file's stem is not a decimal number
    /// ([`PcdError::FileName`]), or two files have the same number
    /// ([`PcdError::DuplicateNumber`]).
    pub fn open(dir: &Path, axes: AxisConvention) -> Result<Self, PcdError> {
        let io = |source| PcdError::Io {
            path: dir.to_owned(),
            cause: source,
        };
        let mut paths = Vec::new();
        for entry in fs::read_dir(dir).map_err(io)? {
            paths.push(entry.map_err(io)?.path());
        }
        let files = dataset::numbered_files(paths, "pcd").map_err(|e| match e {
            NumberedFileError::Name { path } => PcdError::FileName { path },
            NumberedFileError::Duplicate { first, second } => PcdError::DuplicateNumber { first, second },
        })?;
        Ok(Self {
            dir: dir.to_owned(),
            files,
            axes,
        })
    }

    /// The folder.
    #[must_use]
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Number of files.
    #[must_use]
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether the folder has no `.pcd` files.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// The number in the name of file `i` (the `17` of `000017.pcd`).
    #[must_use]
    pub fn number(&self, i: usize) -> Option<u64> {
        self.files.get(i).map(|f| f.0)
    }

    /// The path of file `i`.
    #[must_use]
    pub fn path(&self, i: usize) -> Option<&Path> {
        self.files.get(i).map(|f| f.1.as_path())
    }

    /// Reads and parses file `i` (in numeric order).
    ///
    /// # Errors
    /// [`PcdError::Index`] past the end, [`PcdError::Io`], or a parse error wrapped in
    /// [`PcdError::File`] with the path.
    pub fn read(&self, i: usize) -> Result<PcdCloud, PcdError> {
        let (_, path) = self.files.get(i).ok_or(PcdError::Index {
            index: i,
            len: self.len(),
        })?;
        let bytes = fs::read(path).map_err(|source| PcdError::Io {
            path: path.clone(),
            cause: source,
        })?;
        parse_pcd(&bytes, self.axes).map_err(|e| e.in_file(path))
    }
}
