//! The run's report: `report.md` (the paper's tables with its numbers beside ours, odometry and
//! label accuracy, training, and plain statements where our results disagree with the paper),
//! `report.json` (everything, machine-readable) and the plots.
//!
//! This file holds the report's data model (what `report.json` serialises), the order of
//! `report.md`'s sections, the terminal summary and the writing of the files. The sections
//! themselves are in `tables` (one function per top-level table), the detail tables under them in
//! `details`, the statements against the paper's claims in `findings`, and the lookups they share
//! over a report in `query`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::config::{ModelSpec, PipelineConfig};
use super::drive::ClosedLoopSummary;
use super::labels::LabelsSummary;
use super::learn::{OpenLoopSummary, TrainSummary, TrainingDrive};
use super::plots;
use super::stage::StageTime;
use crate::fsio::write_atomic;
use query::networks;
use tables::{
    claims_and_files, introduction, odometry_and_labels, stage_times, table_i, table_ii, table_v,
    tables_iii_iv, training_table,
};

mod details;
mod findings;
mod query;
mod tables;

/// One model's results.
#[derive(Debug, Clone, Serialize)]
pub struct ModelResult {
    /// What was trained.
    pub spec: ModelSpec,
    /// Training.
    pub train: TrainSummary,
    /// Open loop on the test town.
    pub open_loop: OpenLoopSummary,
    /// Closed loop on the test town (synthetic data only).
    pub closed_loop: Option<ClosedLoopSummary>,
    /// Closed loop in the first training town (the diagnostic), when run.
    pub closed_loop_training_town: Option<ClosedLoopSummary>,
    /// The kept weights.
    pub model_file: PathBuf,
}

/// Table V's two models: (stage label, training, closed loop).
#[derive(Debug, Clone, Serialize)]
pub struct FeatureLearningResult {
    /// Vehicle of the small labelled set and the closed loop.
    pub vehicle: String,
    /// Frames of the small labelled set.
    pub small_frames: usize,
    /// SIL on the small set alone.
    pub sil_small: (String, TrainSummary, ClosedLoopSummary),
    /// SSIL features (large pseudo-labelled set) with a new head fitted on the small set.
    pub ssil_features_new_head: (String, TrainSummary, ClosedLoopSummary),
}

/// Everything the report shows.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Preset name.
    pub preset: String,
    /// Where the data came from (one line).
    pub source: String,
    /// The settings in force.
    pub config: PipelineConfig,
    /// Vehicle preset of the labels (the simulated vehicle).
    pub vehicle: String,
    /// Per training drive: odometry and label accuracy.
    pub labels: Vec<(String, LabelsSummary)>,
    /// Frames of the open-loop test drive.
    pub test_frames: usize,
    /// Per model.
    pub models: Vec<ModelResult>,
    /// The expert driving the same closed-loop routes (synthetic data only).
    pub expert: Option<ClosedLoopSummary>,
    /// The expert on the training-town diagnostic's routes, when run.
    pub expert_training_town: Option<ClosedLoopSummary>,
    /// Table V, when run.
    pub feature_learning: Option<FeatureLearningResult>,
    /// Wall-clock seconds of this run (cached stages cost nothing).
    pub seconds: f64,
    /// Every stage of the run with its wall time.
    pub stage_times: Vec<StageTime>,
    /// The code the report came from.
    pub code: CodeInfo,
}

/// The code a report came from.
#[derive(Debug, Clone, Serialize)]
pub struct CodeInfo {
    /// `ssil --version`.
    pub ssil_version: String,
    /// Fingerprint of the whole program's sources (hex; the stages' keys use parts of it).
    pub fingerprint: String,
    /// The git commit of the build (`-dirty` when tracked files differed), if built from a
    /// checkout.
    pub git: Option<String>,
    /// `rustc -V` of the build.
    pub rustc: String,
}

/// The markdown report.
#[must_use]
pub fn markdown(r: &Report) -> String {
    let mut o = String::new();
    let networks = networks(r);
    introduction(&mut o, r);
    table_i(&mut o, r, &networks);
    table_ii(&mut o, r, &networks);
    tables_iii_iv(&mut o, r);
    table_v(&mut o, r);
    odometry_and_labels(&mut o, r);
    training_table(&mut o, r);
    stage_times(&mut o, &r.stage_times);
    claims_and_files(&mut o, r);
    o
}

/// A short summary for the terminal.
#[must_use]
pub fn summary_lines(r: &Report) -> String {
    let mut o = String::from("model                           test MSE   RC %   DS %\n");
    let rc =
        |c: Option<&ClosedLoopSummary>| c.map_or("—".into(), |c| format!("{:.1}", c.route_completion_pct));
    let ds =
        |c: Option<&ClosedLoopSummary>| c.map_or("—".into(), |c| format!("{:.1}", c.driving_score_pct));
    for m in &r.models {
        let _ = writeln!(
            o,
            "{:<30} {:>9.4} {:>6} {:>6}",
            m.spec.name(),
            m.open_loop.mse_rad2,
            rc(m.closed_loop.as_ref()),
            ds(m.closed_loop.as_ref())
        );
    }
    if let Some(e) = &r.expert {
        let _ = write!(
            o,
            "{:<30} {:>9} {:>6} {:>6}",
            "expert",
            "",
            rc(Some(e)),
            ds(Some(e))
        );
    }
    o
}

/// Writes `report.md`, `report.json` and the plots; returns the files written.
///
/// # Errors
/// On IO failure.
pub fn write(
    r: &Report,
    out: &Path,
    drives: &[TrainingDrive],
    label_dirs: &[PathBuf],
) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = plots::write_all(r, out, drives, label_dirs)?;
    let md = out.join("report.md");
    write_atomic(&md, markdown(r).as_bytes())?;
    let json = out.join("report.json");
    write_atomic(&json, serde_json::to_string_pretty(r)?.as_bytes())?;
    files.insert(0, json);
    files.insert(0, md);
    Ok(files)
}
