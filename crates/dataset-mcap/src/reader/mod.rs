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

mod assemble;
mod config;
mod scan_bag;
mod streams;
mod tf;

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use dataset::{BoxError, DrivingDataset, Frame, SceneInfo, SceneTable};

use crate::error::ReadError;
use crate::index::Source;
use assemble::ChunkCache;
use scan_bag::{Bag, Links, index_bag};

pub use config::{FrameReport, ReaderConfig, Reference};

/// A bag or a folder of bags read lazily as a [`DrivingDataset`].
#[derive(Debug)]
pub struct McapDataset {
    config: ReaderConfig,
    bags: SceneTable<Bag, Links>,
    cache: Mutex<ChunkCache>,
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
        let mut bags = SceneTable::new();
        for source in sources {
            index_bag(source, &config, &mut bags)?;
        }
        Ok(Self {
            config,
            bags,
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
        self.bags.scene(scene).ok().map(|b| b.source.path())
    }

    fn links(&self, scene: usize, index: usize) -> Result<(&Bag, Links), ReadError> {
        let (bag, links) = self.bags.scene_and_frame(scene, index)?;
        Ok((bag, *links))
    }
}

impl DrivingDataset for McapDataset {
    fn kind(&self) -> &'static str {
        "mcap"
    }

    fn scenes(&self) -> &[SceneInfo] {
        self.bags.infos()
    }

    fn frame(&self, scene: usize, index: usize) -> Result<Frame, BoxError> {
        self.frame_logged(scene, index, true)
    }

    fn frame_without_camera(&self, scene: usize, index: usize) -> Result<Frame, BoxError> {
        self.frame_logged(scene, index, false)
    }
}
