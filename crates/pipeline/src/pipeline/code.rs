//! Which code computes each kind of stage, and its fingerprint for the stage keys.
//!
//! A stage's code is the closure of the workspace crates it calls (their sources, as embedded
//! by the build script: [`crate::code_index`]), the files of this crate that hold the stage,
//! the shared base (the workspace manifest, `Cargo.lock`, the compiler's version, the stage
//! cache itself), and the code of every kind of stage upstream of it. So a change to
//! `driving-net` redoes the trainings, the open and the closed loops, and a change to
//! `driving-sim` redoes everything from the simulation on; a change to the report's code
//! redoes nothing (the report is rebuilt every run).
//!
//! Invariant: `pipeline/mod.rs` only wires stages together, choosing which to run and with
//! which settings; every value it hands a stage body is part of that stage's key, and what a
//! stage computes lives in the files listed for its kind here. A test checks that every
//! source file of this crate is either listed for a kind or declared not to be stage code.

use std::collections::BTreeMap;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::code_index::{CrateCode, Index};

mod embedded {
    include!(concat!(env!("OUT_DIR"), "/code_index.rs"));
}

pub use embedded::{GIT_COMMIT, GIT_DIRTY, RUSTC};

/// The kinds of cached stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StageKind {
    /// `simulate/<town>`: the expert's recorded drives.
    Simulate,
    /// `labels/<drive>`: odometry and pseudo labels.
    Labels,
    /// `frames/<drive>`: extracted camera frames and recorded values.
    Frames,
    /// `train/<model>`.
    Train,
    /// `open-loop/<model>`.
    OpenLoop,
    /// `closed-loop/<model>`.
    ClosedLoop,
}

/// Files of this crate (relative to the workspace root) that every stage shares.
const PIPELINE_BASE: [&str; 4] = [
    "crates/pipeline/Cargo.toml",
    "crates/pipeline/src/fsio.rs",
    "crates/pipeline/src/pipeline/stage.rs",
    "crates/pipeline/src/pipeline/code.rs",
];

/// Workspace crates that every stage runs (through [`PIPELINE_BASE`]: `fsio.rs` writes every
/// output with `atomic-file`).
const BASE_CRATES: [&str; 1] = ["atomic-file"];

/// Files of this crate that compute no stage (wiring, the report, other commands, this
/// index's scanner); a change to them redoes nothing.
#[cfg_attr(not(test), allow(dead_code))]
pub const NOT_STAGE_CODE: [&str; 18] = [
    "crates/pipeline/build.rs",
    "crates/pipeline/src/main.rs",
    "crates/pipeline/src/code_index.rs",
    "crates/pipeline/src/drive_cmd.rs",
    "crates/pipeline/src/inspect_cmd.rs",
    "crates/pipeline/src/compare_cmd.rs",
    "crates/pipeline/src/odometry_cmd.rs",
    "crates/pipeline/src/label_cmd.rs",
    "crates/pipeline/src/pipeline/mod.rs",
    "crates/pipeline/src/pipeline/report/mod.rs",
    "crates/pipeline/src/pipeline/report/tables.rs",
    "crates/pipeline/src/pipeline/report/details.rs",
    "crates/pipeline/src/pipeline/report/findings.rs",
    "crates/pipeline/src/pipeline/report/query.rs",
    "crates/pipeline/src/pipeline/plots.rs",
    "crates/pipeline/src/pipeline/shard.rs",
    "datasets/nuscenes/ssil-test.txt",
    "datasets/a2d2/test.txt",
];

impl StageKind {
    /// Every kind, upstream first.
    pub const ALL: [Self; 6] = [
        Self::Simulate,
        Self::Labels,
        Self::Frames,
        Self::Train,
        Self::OpenLoop,
        Self::ClosedLoop,
    ];

    /// The first part of its stages' names (`train` of `train/pilotnet-caca-sil`).
    #[must_use]
    pub const fn prefix(self) -> &'static str {
        match self {
            Self::Simulate => "simulate",
            Self::Labels => "labels",
            Self::Frames => "frames",
            Self::Train => "train",
            Self::OpenLoop => "open-loop",
            Self::ClosedLoop => "closed-loop",
        }
    }

    /// The kinds whose outputs it reads.
    #[must_use]
    pub const fn upstream(self) -> &'static [Self] {
        match self {
            Self::Simulate => &[],
            Self::Labels | Self::Frames => &[Self::Simulate],
            Self::Train => &[Self::Labels, Self::Frames],
            Self::OpenLoop => &[Self::Train, Self::Frames],
            Self::ClosedLoop => &[Self::Train, Self::Simulate],
        }
    }

    /// The workspace crates it calls (their dependencies follow).
    #[must_use]
    pub const fn crates(self) -> &'static [&'static str] {
        const READERS: [&str; 6] = [
            "dataset",
            "dataset-kitti",
            "dataset-pcd",
            "dataset-nuscenes",
            "dataset-a2d2",
            "dataset-mcap",
        ];
        match self {
            Self::Simulate => &["driving-sim", "dataset-mcap"],
            Self::Labels => &[
                "lidar-odometry",
                "ackermann-geometry",
                "dataset",
                "dataset-kitti",
                "dataset-pcd",
                "dataset-nuscenes",
                "dataset-a2d2",
                "dataset-mcap",
            ],
            Self::Frames => &READERS,
            Self::Train | Self::OpenLoop => &["driving-net"],
            Self::ClosedLoop => &["driving-sim", "driving-net", "dataset-mcap"],
        }
    }

    /// The files of this crate that hold it.
    #[must_use]
    pub const fn pipeline_files(self) -> &'static [&'static str] {
        match self {
            Self::Simulate => &[
                "crates/pipeline/src/simulate_cmd.rs",
                "crates/pipeline/src/pipeline/simulate.rs",
            ],
            Self::Labels => &[
                "crates/pipeline/src/pipeline/labels.rs",
                "crates/pipeline/src/pipeline/samples.rs",
                "crates/pipeline/src/scene_odometry.rs",
                "crates/pipeline/src/source.rs",
                "crates/pipeline/src/labels_csv.rs",
            ],
            Self::Frames => &[
                "crates/pipeline/src/pipeline/samples.rs",
                "crates/pipeline/src/source.rs",
            ],
            Self::Train => &[
                "crates/pipeline/src/pipeline/learn.rs",
                "crates/pipeline/src/pipeline/config.rs",
                "crates/pipeline/src/pipeline/samples.rs",
            ],
            Self::OpenLoop => &[
                "crates/pipeline/src/pipeline/learn.rs",
                "crates/pipeline/src/pipeline/predictions.rs",
                "crates/pipeline/src/pipeline/samples.rs",
            ],
            Self::ClosedLoop => &[
                "crates/pipeline/src/pipeline/drive.rs",
                "crates/pipeline/src/pipeline/learn.rs",
                "crates/pipeline/src/pipeline/samples.rs",
                "crates/pipeline/src/simulate_cmd.rs",
            ],
        }
    }

    /// The kind named by a stage name's first part.
    #[must_use]
    pub fn of_name(name: &str) -> Option<Self> {
        let first = name.split('/').next().unwrap_or(name);
        Self::ALL.into_iter().find(|k| k.prefix() == first)
    }
}

/// The code index this binary was built from.
#[must_use]
pub fn embedded() -> &'static Index {
    static INDEX: OnceLock<Index> = OnceLock::new();
    INDEX.get_or_init(|| Index {
        crates: embedded::CRATES
            .iter()
            .map(|(name, dir, deps, files)| CrateCode {
                name: (*name).to_owned(),
                dir: (*dir).to_owned(),
                deps: deps.iter().map(|d| (*d).to_owned()).collect(),
                files: files
                    .iter()
                    .map(|(p, h)| ((*p).to_owned(), (*h).to_owned()))
                    .collect(),
            })
            .collect(),
        base: embedded::BASE
            .iter()
            .map(|(p, h)| ((*p).to_owned(), (*h).to_owned()))
            .collect(),
    })
}

/// The fingerprint of some code: a hash over its parts, and the parts (`crates/driving-sim` →
/// the hash of its files, a file path → its hash), so a changed fingerprint can say what changed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint {
    /// BLAKE3 over the parts, hex.
    pub hex: String,
    /// Part → hash.
    pub parts: BTreeMap<String, String>,
}

impl Fingerprint {
    fn of(parts: BTreeMap<String, String>) -> Self {
        let mut h = blake3::Hasher::new();
        for (k, v) in &parts {
            h.update(k.as_bytes());
            h.update(b"\0");
            h.update(v.as_bytes());
            h.update(b"\n");
        }
        Self {
            hex: h.finalize().to_hex().to_string(),
            parts,
        }
    }

    /// The parts that differ from `older`'s (changed, added or removed), sorted.
    #[must_use]
    pub fn changed_since(&self, older: &BTreeMap<String, String>) -> Vec<String> {
        let mut changed: Vec<String> = self
            .parts
            .iter()
            .filter(|(k, v)| older.get(*k) != Some(v))
            .map(|(k, _)| k.clone())
            .collect();
        changed.extend(older.keys().filter(|k| !self.parts.contains_key(*k)).cloned());
        changed.sort();
        changed
    }
}

/// The hash of one crate's files.
fn crate_hash(c: &CrateCode) -> String {
    let mut h = blake3::Hasher::new();
    for (p, x) in &c.files {
        h.update(p.as_bytes());
        h.update(b"\0");
        h.update(x.as_bytes());
        h.update(b"\n");
    }
    h.finalize().to_hex().to_string()
}

/// The parts every fingerprint has: the shared files and the compiler that built this binary.
fn base_parts(index: &Index) -> BTreeMap<String, String> {
    let mut parts = index.base.clone();
    parts.insert(
        "rustc".into(),
        blake3::hash(RUSTC.as_bytes()).to_hex().to_string(),
    );
    parts
}

/// The fingerprint of the code a kind of stage runs, in `index` (see the module docs).
#[must_use]
pub fn fingerprint(index: &Index, kind: StageKind) -> Fingerprint {
    let by_name: BTreeMap<&str, &CrateCode> = index.crates.iter().map(|c| (c.name.as_str(), c)).collect();
    let pipeline_files: BTreeMap<&str, &str> = by_name
        .get("pipeline")
        .map(|c| c.files.iter().map(|(p, h)| (p.as_str(), h.as_str())).collect())
        .unwrap_or_default();
    let mut parts = base_parts(index);
    let mut kinds = vec![kind];
    let mut crates: Vec<&str> = BASE_CRATES.to_vec();
    while let Some(k) = kinds.pop() {
        kinds.extend_from_slice(k.upstream());
        crates.extend_from_slice(k.crates());
        for f in PIPELINE_BASE.iter().chain(k.pipeline_files()) {
            // A listed file that is gone is a part too, so its removal shows.
            let hash = pipeline_files.get(f).copied().unwrap_or("absent");
            parts.insert((*f).to_owned(), hash.to_owned());
        }
    }
    while let Some(name) = crates.pop() {
        let Some(c) = by_name.get(name) else {
            parts.insert(format!("crates/{name}"), "absent".into());
            continue;
        };
        if parts.insert(c.dir.clone(), crate_hash(c)).is_none() {
            crates.extend(c.deps.iter().map(String::as_str).filter(|d| *d != "pipeline"));
        }
    }
    Fingerprint::of(parts)
}

/// The fingerprint of the whole program: every crate and the base.
#[must_use]
pub fn program_fingerprint(index: &Index) -> Fingerprint {
    let mut parts = base_parts(index);
    for c in &index.crates {
        parts.insert(c.dir.clone(), crate_hash(c));
    }
    Fingerprint::of(parts)
}

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    use super::*;
    use crate::code_index::scan;

    fn workspace_root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
    }

    /// Copies the files the index covers (and every crate manifest) into `to`.
    fn copy_sources(index: &Index, from: &Path, to: &Path) {
        let files = index
            .crates
            .iter()
            .flat_map(|c| c.files.keys())
            .chain(index.base.keys());
        for rel in files {
            let dst = to.join(rel);
            std::fs::create_dir_all(dst.parent().expect("parent")).expect("mkdir");
            std::fs::copy(from.join(rel), &dst).expect("copy");
        }
    }

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ssil-code-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn fingerprints(index: &Index) -> BTreeMap<StageKind, String> {
        StageKind::ALL
            .into_iter()
            .map(|k| (k, fingerprint(index, k).hex))
            .collect()
    }

    /// Appends a comment to `rel` in the copy at `root` and returns the kinds whose
    /// fingerprint changed.
    fn touched(root: &Path, before: &BTreeMap<StageKind, String>, rel: &str) -> Vec<StageKind> {
        let path = root.join(rel);
        let mut text = std::fs::read_to_string(&path).expect("read");
        text.push_str("\n// changed\n");
        std::fs::write(&path, text).expect("write");
        let after = fingerprints(&scan(root).expect("scan"));
        StageKind::ALL
            .into_iter()
            .filter(|k| before[k] != after[k])
            .collect()
    }

    #[test]
    fn the_embedded_index_is_the_source_tree_and_the_same_in_any_directory() {
        let root = workspace_root();
        let here = scan(&root).expect("scan the checkout");
        assert!(
            &here == embedded(),
            "the build embedded another tree (rebuild after editing sources)"
        );
        let (a, b) = (tmp("a"), tmp("b").join("deeper/elsewhere"));
        copy_sources(&here, &root, &a);
        copy_sources(&here, &root, &b);
        let (ia, ib) = (scan(&a).expect("a"), scan(&b).expect("b"));
        assert!(ia == here, "a copy scans as the checkout");
        assert_eq!(fingerprints(&ia), fingerprints(&ib));
        assert_eq!(program_fingerprint(&ia), program_fingerprint(&here));
        // Windows line endings hash the same.
        let lib = a.join("crates/spatial/src/lib.rs");
        let crlf = std::fs::read_to_string(&lib).expect("read").replace('\n', "\r\n");
        std::fs::write(&lib, crlf).expect("write");
        assert!(scan(&a).expect("crlf") == here, "CRLF reads as LF");
        let _ = std::fs::remove_dir_all(&a);
        let _ = std::fs::remove_dir_all(tmp("b"));
    }

    #[test]
    fn a_change_in_a_crate_redoes_exactly_the_stages_that_run_it_and_those_downstream() {
        use StageKind::{ClosedLoop, Frames, Labels, OpenLoop, Simulate, Train};
        let root = workspace_root();
        let here = scan(&root).expect("scan");
        let copy = tmp("touch");
        copy_sources(&here, &root, &copy);
        let mut before = fingerprints(&here);
        let all = StageKind::ALL.to_vec();
        for (file, expected) in [
            ("crates/driving-sim/src/lidar.rs", all.clone()),
            // The towns are included by driving-sim's sources.
            ("datasets/towns/town10.toml", all.clone()),
            ("crates/spatial/src/lib.rs", all.clone()),
            ("Cargo.lock", all.clone()),
            // Every stage writes its outputs through it.
            ("crates/atomic-file/src/lib.rs", all.clone()),
            (
                "crates/lidar-odometry/src/lib.rs",
                vec![Labels, Train, OpenLoop, ClosedLoop],
            ),
            // The simulator's vehicles come from ackermann-geometry's presets.
            ("crates/ackermann-geometry/src/lib.rs", all.clone()),
            (
                "crates/dataset-nuscenes/src/lib.rs",
                vec![Labels, Frames, Train, OpenLoop, ClosedLoop],
            ),
            ("crates/driving-net/src/lib.rs", vec![Train, OpenLoop, ClosedLoop]),
            (
                "crates/cross-attention/src/lib.rs",
                vec![Train, OpenLoop, ClosedLoop],
            ),
            (
                "crates/tensor-kernels/src/lib.rs",
                vec![Train, OpenLoop, ClosedLoop],
            ),
            (
                "crates/pipeline/src/pipeline/learn.rs",
                vec![Train, OpenLoop, ClosedLoop],
            ),
            ("crates/pipeline/src/pipeline/drive.rs", vec![ClosedLoop]),
            (
                "crates/pipeline/src/pipeline/samples.rs",
                vec![Labels, Frames, Train, OpenLoop, ClosedLoop],
            ),
            ("crates/pipeline/src/simulate_cmd.rs", all.clone()),
            ("crates/pipeline/src/pipeline/report/mod.rs", vec![]),
            ("crates/pipeline/src/pipeline/report/findings.rs", vec![]),
            ("crates/pipeline/src/pipeline/mod.rs", vec![]),
        ] {
            assert_eq!(touched(&copy, &before, file), expected, "{file}");
            before = fingerprints(&scan(&copy).expect("scan"));
        }
        assert!(!Simulate.upstream().contains(&Simulate), "the kinds form a DAG");
        let _ = std::fs::remove_dir_all(&copy);
    }

    #[test]
    fn every_source_file_of_the_pipeline_is_stage_code_or_declared_not_to_be() {
        let index = embedded();
        let pipeline = index
            .crates
            .iter()
            .find(|c| c.name == "pipeline")
            .expect("pipeline crate");
        for f in pipeline.files.keys() {
            let listed = PIPELINE_BASE.contains(&f.as_str())
                || NOT_STAGE_CODE.contains(&f.as_str())
                || StageKind::ALL
                    .iter()
                    .any(|k| k.pipeline_files().contains(&f.as_str()));
            assert!(
                listed,
                "{f}: list it for the kinds of stage it computes (or in NOT_STAGE_CODE)"
            );
        }
        for k in StageKind::ALL {
            for f in k.pipeline_files() {
                assert!(
                    pipeline.files.contains_key(*f),
                    "{k:?} lists {f}, which is not there"
                );
            }
            for c in k.crates() {
                assert!(index.crates.iter().any(|x| x.name == *c), "{k:?} lists crate {c}");
            }
        }
        for c in BASE_CRATES {
            assert!(
                index.crates.iter().any(|x| x.name == c),
                "BASE_CRATES lists crate {c}"
            );
        }
    }
}
