//! The run's report: `report.md` (the paper's tables with its numbers beside ours, odometry and
//! label accuracy, training, and plain statements where our results disagree with the paper),
//! `report.json` (everything, machine-readable) and the plots.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::config::{Backbone, Conditioning, ModelSpec, PipelineConfig, Predictor, Supervision};
use super::drive::{ClosedLoopSummary, RouteResult};
use super::labels::LabelsSummary;
use super::learn::{OpenLoopSummary, TrainSummary, TrainingDrive};
use super::plots;
use super::stage::StageTime;
use crate::fsio::write_atomic;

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

/// The paper's Table I (A2D2 SIL, A2D2 SSIL, nuScenes SIL, nuScenes SSIL) and Table II (RC SIL,
/// RC SSIL, DS SIL, DS SSIL) for a network.
fn paper_numbers(b: Backbone, c: Conditioning) -> Option<([f64; 4], [f64; 4])> {
    use Backbone::{Pilotnet as P, Transfuser as T};
    use Conditioning::{Caca, Selection, SelfAttention};
    Some(match (b, c) {
        (P, Selection) => ([0.0264, 0.0224, 0.0094, 0.0096], [18.0, 17.0, 14.0, 13.0]),
        (T, Selection) => ([0.0084, 0.0087, 0.0058, 0.0056], [50.0, 51.0, 44.0, 42.0]),
        (P, SelfAttention) => ([0.0203, 0.0199, 0.0064, 0.0065], [19.0, 18.0, 15.0, 14.0]),
        (T, SelfAttention) => ([0.0062, 0.0063, 0.0056, 0.0053], [53.0, 52.0, 43.0, 44.0]),
        (P, Caca) => ([0.0174, 0.0157, 0.0054, 0.0052], [24.0, 22.0, 18.0, 17.0]),
        (T, Caca) => ([0.0058, 0.0057, 0.0046, 0.0048], [62.0, 64.0, 57.0, 58.0]),
        (_, Conditioning::CacaLiteral) => return None,
    })
}

/// The paper's Table III (label MSE, RC, DS) by k, and Table IV's PID row.
const PAPER_K: [(usize, f64, f64, f64); 4] = [
    (1, 0.00053, 64.0, 58.0),
    (2, 0.00075, 37.0, 28.0),
    (4, 0.00096, 14.0, 5.0),
    (8, 0.00190, 6.0, 2.0),
];
const PAPER_PID: (f64, f64, f64) = (0.00796, 6.0, 3.0);

/// Label MSE over all drives (pooled by valid frames) for a predictor and source.
fn pooled(report: &Report, predictor: &str, source: &str) -> Option<(f64, usize, Option<f64>, usize)> {
    let (mut se, mut n, mut se_d, mut n_d) = (0.0, 0, 0.0, 0);
    for (_, l) in &report.labels {
        for s in l
            .scores
            .iter()
            .filter(|s| s.predictor == predictor && s.source == source)
        {
            {
                se += s.mse_rad2 * s.valid as f64;
                n += s.valid;
                if let Some(d) = s.mse_degenerate_rad2 {
                    se_d += d * s.degenerate_valid as f64;
                    n_d += s.degenerate_valid;
                }
            }
        }
    }
    (n > 0).then(|| (se / n as f64, n, (n_d > 0).then(|| se_d / n_d as f64), n_d))
}

/// The first model (not a retraining with its own `seed`) that `f` accepts.
fn find(r: &Report, f: impl Fn(&ModelSpec) -> bool) -> Option<&ModelResult> {
    r.models.iter().find(|m| m.spec.seed.is_none() && f(&m.spec))
}

/// Each model that was also trained with other seeds, with all its runs (the first listed
/// first).
fn seed_groups(r: &Report) -> Vec<Vec<&ModelResult>> {
    same_but_seed(r.models.iter().map(|m| &m.spec))
        .into_iter()
        .map(|g| g.into_iter().map(|i| &r.models[i]).collect())
        .collect()
}

/// The positions of the specs that differ only in their `seed`, in groups of two or more, in
/// order of first appearance.
fn same_but_seed<'a>(specs: impl Iterator<Item = &'a ModelSpec>) -> Vec<Vec<usize>> {
    let mut groups: Vec<(ModelSpec, Vec<usize>)> = Vec::new();
    for (i, spec) in specs.enumerate() {
        let base = ModelSpec { seed: None, ..*spec };
        match groups.iter_mut().find(|(b, _)| *b == base) {
            Some((_, g)) => g.push(i),
            None => groups.push((base, vec![i])),
        }
    }
    groups
        .into_iter()
        .map(|(_, g)| g)
        .filter(|g| g.len() > 1)
        .collect()
}

/// Mean, min and max of some values (`None` when there are none).
fn spread(values: &[f64]) -> Option<(f64, f64, f64)> {
    if values.is_empty() {
        return None;
    }
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    Some((mean, lo, hi))
}

/// The closed-loop DS of every run of a group, on the test town and in the diagnostic.
fn group_ds(g: &[&ModelResult]) -> (Vec<f64>, Vec<f64>) {
    (
        g.iter()
            .filter_map(|m| m.closed_loop.as_ref().map(|c| c.driving_score_pct))
            .collect(),
        g.iter()
            .filter_map(|m| m.closed_loop_training_town.as_ref().map(|c| c.driving_score_pct))
            .collect(),
    )
}

/// The table of models trained with several seeds: how far one training run's scores spread.
fn training_seeds(o: &mut String, r: &Report) {
    let groups = seed_groups(r);
    if groups.is_empty() {
        return;
    }
    let run_seed = r.config.train.seed.unwrap_or(r.config.seed);
    let _ = writeln!(
        o,
        "\nTraining seeds: the same model on the same data, retrained from other seeds (`[[models]] seed`; the first \
         is the run's training seed {run_seed}). DS % per seed, then mean [min–max].\n\n\
         | model | seeds | DS town10 | mean | DS diagnostic | mean |\n|---|---|---|---|---|---|"
    );
    let fmt = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.1}"))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    let fmt_spread =
        |v: &[f64]| spread(v).map_or("—".into(), |(m, lo, hi)| format!("{m:.1} [{lo:.1}–{hi:.1}]"));
    for g in &groups {
        let seeds: Vec<String> = g
            .iter()
            .map(|m| m.spec.seed.unwrap_or(run_seed).to_string())
            .collect();
        let (town, diag) = group_ds(g);
        let _ = writeln!(
            o,
            "| `{}` | {} | {} | {} | {} | {} |",
            g[0].spec.name(),
            seeds.join(", "),
            fmt(&town),
            fmt_spread(&town),
            fmt(&diag),
            fmt_spread(&diag)
        );
    }
}

fn is_main_ssil(s: &ModelSpec) -> bool {
    s.supervision == Supervision::Ssil && s.predictor == Predictor::Ackermann && s.k == 1
}

/// A closed-loop figure of a model that may not exist or not have been driven.
fn cl(m: Option<&ModelResult>, f: impl Fn(&ClosedLoopSummary) -> f64) -> String {
    match m {
        None => "not trained".into(),
        Some(m) => m
            .closed_loop
            .as_ref()
            .map_or("—".into(), |c| format!("{:.1}", f(c))),
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "—".to_owned(), |x| format!("{x:.digits$}"))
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

/// The frames of every training drive.
fn training_frames(r: &Report) -> usize {
    r.labels.iter().map(|(_, l)| l.odometry.frames).sum()
}

/// Each backbone × conditioning pair of the run, in the order of its first model.
fn networks(r: &Report) -> Vec<(Backbone, Conditioning)> {
    let mut networks: Vec<(Backbone, Conditioning)> = Vec::new();
    for m in &r.models {
        if !networks.contains(&(m.spec.backbone, m.spec.conditioning)) {
            networks.push((m.spec.backbone, m.spec.conditioning));
        }
    }
    networks
}

/// The title, what was run, the code it ran and the units.
fn introduction(o: &mut String, r: &Report) {
    let c = &r.config;
    let train_frames = training_frames(r);
    let _ = writeln!(o, "# SSIL pipeline report — preset `{}`\n", r.preset);
    let _ = writeln!(
        o,
        "{} ({train_frames} training frames, {} test frames). Vehicle {} for the labels. Every network sees the front \
         camera at 256 × 64 and the route instruction, and outputs the steering-wheel angle; in closed loop the network \
         steers and the simulator controls the speed. Models are selected on {:.0} % of each training drive, held out in \
         stretches spread over the drive, never on the test data. This run took {:.0} s (cached stages are reused).\n",
        r.source,
        r.test_frames,
        r.vehicle,
        100.0 * c.train.validation_fraction,
        r.seconds
    );
    if let Some(e) = &r.expert {
        let weathers: Vec<&str> = e.per_weather.iter().map(|w| w.weather.as_str()).collect();
        let _ = writeln!(
            o,
            "Closed loop: {} evaluation route(s) of {}{}, each driven in {} weather(s) ({}), each weather its own episode \
             seed; a drive ends when the route is completed, failed, or at the CARLA route timeout (0.8 s/m + 5 s). \
             Scores are means over every route and weather.\n",
            c.closed_loop.routes,
            e.town,
            c.closed_loop
                .route_length_m
                .map_or(String::new(), |[lo, hi]| format!(" ({lo:.0}–{hi:.0} m)")),
            weathers.len(),
            weathers.join(", ")
        );
    }
    let _ = writeln!(
        o,
        "Code: ssil {}, source fingerprint `{}`, {}, {}.\n",
        r.code.ssil_version,
        &r.code.fingerprint[..16.min(r.code.fingerprint.len())],
        r.code.git.as_ref().map_or_else(
            || "not built from a git checkout".to_owned(),
            |g| format!("git {g}")
        ),
        r.code.rustc
    );
    let _ = writeln!(
        o,
        "Units: steering-wheel angle in rad (positive = right), MSE in rad². The paper's numbers are from real datasets \
         (A2D2, nuScenes) and CARLA with its own units and scale; compare the *relations* (SSIL vs SIL, k, predictor), \
         not the magnitudes.\n"
    );
}

/// Table I: open-loop MSE on the test town, with the two baselines and the paper's numbers.
fn table_i(o: &mut String, r: &Report, networks: &[(Backbone, Conditioning)]) {
    let _ = writeln!(o, "## Table I — open-loop MSE on the test town\n");
    let _ = writeln!(
        o,
        "| network | SIL | SSIL | predicting 0 | per-instruction mean SIL / SSIL | paper A2D2 SIL / SSIL | paper nuScenes SIL / SSIL |\n|---|---|---|---|---|---|---|"
    );
    for &(b, cnd) in networks {
        let same = |sp: &ModelSpec| sp.backbone == b && sp.conditioning == cnd;
        let sil = find(r, |sp| same(sp) && sp.supervision == Supervision::Sil);
        let ssil = find(r, |sp| same(sp) && is_main_ssil(sp));
        let name = sil.or(ssil).map(|m| m.spec.network_name()).unwrap_or_default();
        let zero = sil.or(ssil).map(|m| m.open_loop.zero_baseline_mse_rad2);
        let paper = paper_numbers(b, cnd);
        let _ = writeln!(
            o,
            "| {name} | {} | {} | {} | {} / {} | {} | {} |",
            opt(sil.map(|m| m.open_loop.mse_rad2), 4),
            opt(ssil.map(|m| m.open_loop.mse_rad2), 4),
            opt(zero, 4),
            opt(sil.map(|m| m.open_loop.instruction_mean_baseline_mse_rad2), 4),
            opt(ssil.map(|m| m.open_loop.instruction_mean_baseline_mse_rad2), 4),
            paper.map_or("—".into(), |p| format!("{} / {}", p.0[0], p.0[1])),
            paper.map_or("—".into(), |p| format!("{} / {}", p.0[2], p.0[3])),
        );
    }
}

/// Table II: closed loop on the test town, the expert and the per-drive details.
fn table_ii(o: &mut String, r: &Report, networks: &[(Backbone, Conditioning)]) {
    let _ = writeln!(
        o,
        "\n## Table II — closed loop on the test town (RC % and DS %)\n"
    );
    let _ = writeln!(
        o,
        "| network | RC SIL | RC SSIL | DS SIL | DS SSIL | paper RC SIL / SSIL | paper DS SIL / SSIL |\n|---|---|---|---|---|---|---|"
    );
    for &(b, cnd) in networks {
        let same = |sp: &ModelSpec| sp.backbone == b && sp.conditioning == cnd;
        let sil = find(r, |sp| same(sp) && sp.supervision == Supervision::Sil);
        let ssil = find(r, |sp| same(sp) && is_main_ssil(sp));
        let name = sil.or(ssil).map(|m| m.spec.network_name()).unwrap_or_default();
        let paper = paper_numbers(b, cnd);
        let _ = writeln!(
            o,
            "| {name} | {} | {} | {} | {} | {} | {} |",
            opt(
                sil.and_then(|m| m.closed_loop.as_ref())
                    .map(|c| c.route_completion_pct),
                1
            ),
            opt(
                ssil.and_then(|m| m.closed_loop.as_ref())
                    .map(|c| c.route_completion_pct),
                1
            ),
            opt(
                sil.and_then(|m| m.closed_loop.as_ref())
                    .map(|c| c.driving_score_pct),
                1
            ),
            opt(
                ssil.and_then(|m| m.closed_loop.as_ref())
                    .map(|c| c.driving_score_pct),
                1
            ),
            paper.map_or("—".into(), |p| format!("{} / {}", p.1[0], p.1[1])),
            paper.map_or("—".into(), |p| format!("{} / {}", p.1[2], p.1[3])),
        );
    }
    match &r.expert {
        Some(e) => {
            let _ = writeln!(
                o,
                "| expert (reference) | {:.1} | | {:.1} | | | |",
                e.route_completion_pct, e.driving_score_pct
            );
            closed_loop_details(o, r, e);
            training_seeds(o, r);
        }
        None => {
            let _ = writeln!(o, "\nNo closed loop on recorded data: it needs the simulator.");
        }
    }
}

/// Tables III (temporal interval k) and IV (predictor).
fn tables_iii_iv(o: &mut String, r: &Report) {
    let c = &r.config;
    let _ = writeln!(
        o,
        "\n## Table III — temporal interval k (label MSE against the measured steering; RC / DS of Latent TransFuser + CACA trained on those labels)\n"
    );
    let _ = writeln!(
        o,
        "| k | label MSE (odometry) | label MSE (true poses) | RC | DS | paper label MSE / RC / DS |\n|---|---|---|---|---|---|"
    );
    let ltf_caca = |sp: &ModelSpec| {
        sp.backbone == Backbone::Transfuser
            && sp.conditioning == Conditioning::Caca
            && sp.supervision == Supervision::Ssil
    };
    for &k in &c.labels.k {
        let name = format!("ackermann_k{k}");
        let m = find(r, |sp| {
            ltf_caca(sp) && sp.predictor == Predictor::Ackermann && sp.k == k
        });
        let paper = PAPER_K.iter().find(|p| p.0 == k);
        let _ = writeln!(
            o,
            "| {k} | {} | {} | {} | {} | {} |",
            opt(pooled(r, &name, "odometry").map(|p| p.0), 5),
            opt(pooled(r, &name, "true poses").map(|p| p.0), 5),
            cl(m, |c| c.route_completion_pct),
            cl(m, |c| c.driving_score_pct),
            paper.map_or("—".into(), |p| format!("{} / {} / {}", p.1, p.2, p.3)),
        );
    }
    let _ = writeln!(o, "\n## Table IV — predictor\n");
    let _ = writeln!(
        o,
        "| predictor | label MSE (odometry) | RC | DS | paper label MSE / RC / DS |\n|---|---|---|---|---|"
    );
    let k1 = find(r, |sp| {
        ltf_caca(sp) && sp.predictor == Predictor::Ackermann && sp.k == 1
    });
    let pid = find(r, |sp| ltf_caca(sp) && sp.predictor == Predictor::Pid);
    for (name, key, m, paper) in [
        (
            "proposed (Ackermann, k = 1)",
            "ackermann_k1",
            k1,
            (PAPER_K[0].1, PAPER_K[0].2, PAPER_K[0].3),
        ),
        ("PID (TransFuser)", "pid", pid, PAPER_PID),
    ] {
        let _ = writeln!(
            o,
            "| {name} | {} | {} | {} | {} / {} / {} |",
            opt(pooled(r, key, "odometry").map(|p| p.0), 5),
            cl(m, |c| c.route_completion_pct),
            cl(m, |c| c.driving_score_pct),
            paper.0,
            paper.1,
            paper.2
        );
    }
}

/// Table V: feature learning.
fn table_v(o: &mut String, r: &Report) {
    let c = &r.config;
    let _ = writeln!(o, "\n## Table V — feature learning (closed loop, RC % / DS %)\n");
    match &r.feature_learning {
        Some(f) => {
            let _ = writeln!(
                o,
                "Small labelled set: {} frames recorded in `{}` with vehicle `{}`, a town outside the large set (the \
                 large pseudo-labelled set is the SSIL training set, vehicle {}); both models drive the test town with \
                 `{}`.\n",
                f.small_frames, c.feature_learning.town, f.vehicle, r.vehicle, f.vehicle
            );
            let _ = writeln!(o, "| model | RC | DS | paper RC / DS |\n|---|---|---|---|");
            for ((name, _, c), paper) in [(&f.sil_small, "13 / 8"), (&f.ssil_features_new_head, "24 / 13")] {
                let _ = writeln!(
                    o,
                    "| `{name}` | {:.1} | {:.1} | {paper} |",
                    c.route_completion_pct, c.driving_score_pct
                );
            }
        }
        None => {
            let _ = writeln!(
                o,
                "Not run in this preset (set `[feature_learning] enabled = true`; the `paper` preset does). The paper \
                 reports SIL on the small set RC 13 / DS 8 against SSIL features + small set RC 24 / DS 13."
            );
        }
    }
    let _ = writeln!(o);
}

/// The odometry table, the pseudo labels against the measured steering, the lead and
/// estimator tables and the degeneracy line.
fn odometry_and_labels(o: &mut String, r: &Report) {
    let c = &r.config;
    let train_frames = training_frames(r);
    let _ = writeln!(o, "## Odometry (h1) against ground truth, per training drive\n");
    let _ = writeln!(
        o,
        "What h2 reads of each step is its planar heading change and chord: their errors, and the k = 1 labels' \
         front-wheel angle against the labels of the true poses, are the last three error columns.\n\n\
         | drive | sweeps | distance m | APE m (SE(3)) | RPE m/frame | RPE deg/frame | KITTI % | yaw deg/step | chord m/step | label wheel deg | degenerate | s |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for (name, l) in &r.labels {
        let d = &l.odometry;
        let _ = writeln!(
            o,
            "| {name} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |",
            d.frames,
            d.distance_m,
            opt(d.ape_m, 3),
            opt(d.rpe_m, 4),
            opt(d.rpe_deg, 4),
            opt(d.kitti_percent, 3),
            opt(d.yaw_step_deg, 4),
            opt(d.chord_step_m, 4),
            opt(d.label_wheel_deg, 4),
            d.degenerate,
            d.seconds
        );
    }
    let _ = writeln!(
        o,
        "\n## Pseudo labels against the measured steering (all training drives)\n\n| predictor | source | valid frames | MSE | MSE on degenerate frames (n) |\n|---|---|---|---|---|"
    );
    let mut keys: Vec<String> = c.labels.k.iter().map(|k| format!("ackermann_k{k}")).collect();
    keys.push("pid".into());
    for key in &keys {
        for source in ["odometry", "true poses"] {
            if let Some((mse, n, deg, nd)) = pooled(r, key, source) {
                let d = if source == "odometry" {
                    deg.map_or(format!("none flagged ({nd})"), |d| format!("{d:.5} ({nd})"))
                } else {
                    "—".into()
                };
                let _ = writeln!(o, "| {key} | {source} | {n} | {mse:.5} | {d} |");
            }
        }
    }
    lead_table(o, r);
    estimator_table(o, r);
    let flagged: usize = r.labels.iter().map(|(_, l)| l.odometry.degenerate).sum();
    let _ = writeln!(
        o,
        "\nDegeneracy-flagged frames: {flagged} of {train_frames}; SSIL training weights them by {} (`train.degenerate_weight`).",
        c.train.degenerate_weight
    );
    if flagged == 0 {
        let _ = writeln!(
            o,
            "No frame was flagged in these towns, so down-weighting has nothing to act on here; its effect needs a feature-poor \
             town (tunnel, open field)."
        );
    }
}

/// One row per trained model.
fn training_table(o: &mut String, r: &Report) {
    let _ = writeln!(
        o,
        "\n## Training\n\n| model | train / val samples | of them extra views | skipped | perturbed (left out) | epochs | best epoch | val MSE (own labels) | ms/step | resumed |\n|---|---|---|---|---|---|---|---|---|---|"
    );
    for m in &r.models {
        let t = &m.train;
        let _ = writeln!(
            o,
            "| {} | {} / {} | {} | {} | {} | {} | {} | {} | {:.0} | {} |",
            m.spec.name(),
            t.train_samples,
            t.val_samples,
            t.view_samples,
            t.skipped_frames,
            t.perturbed_frames,
            t.history.len(),
            t.best_epoch.map_or("—".into(), |e| (e + 1).to_string()),
            opt(t.val_mse_rad2, 4),
            t.median_step_ms,
            t.resumed_from_step
                .map_or("no".into(), |s| format!("from step {s}"))
        );
    }
}

/// The findings against the paper's claims, and where the files are.
fn claims_and_files(o: &mut String, r: &Report) {
    let _ = writeln!(o, "\n## Against the paper's claims\n");
    for line in findings(r) {
        let _ = writeln!(o, "- {line}");
    }
    let _ = writeln!(
        o,
        "\n## Files\n\n- plots: `plots/trajectories.png` (ground truth vs odometry), `plots/steering.png` (recorded, pseudo and \
         predicted steering), `plots/training.png` (training curves), `plots/closed-loop-<model>.png` (map of each drive with its \
         infractions)\n- `report.json`: every number above\n- closed-loop drive for Foxglove: `closed-loop/<first SSIL model>/drive.mcap`"
    );
}

/// "Where the time went": per kind of stage, how many ran and how long they took.
fn stage_times(o: &mut String, times: &[StageTime]) {
    if times.is_empty() {
        return;
    }
    let _ = writeln!(
        o,
        "\n## Where the time went\n\nWall time per kind of stage, as each stage recorded it when it ran (a cached \
         stage cost this run nothing; its time is that of the run that made it).\n\n| stages | ran | cached | seconds (ran) | seconds (cached, when made) |\n|---|---|---|---|---|"
    );
    let mut kinds: Vec<&str> = Vec::new();
    for t in times {
        let kind = t.name.split('/').next().unwrap_or("");
        if !kinds.contains(&kind) {
            kinds.push(kind);
        }
    }
    let secs = |it: &mut dyn Iterator<Item = &StageTime>| -> String {
        let v: Vec<Option<f64>> = it.map(|t| t.wall_s).collect();
        if v.is_empty() {
            "—".into()
        } else if v.iter().all(Option::is_some) {
            format!("{:.0}", v.iter().flatten().sum::<f64>())
        } else {
            format!("≥ {:.0}", v.iter().flatten().sum::<f64>())
        }
    };
    for kind in kinds {
        let of = |cached: bool| {
            times
                .iter()
                .filter(move |t| t.cached == cached && t.name.split('/').next() == Some(kind))
        };
        let _ = writeln!(
            o,
            "| {kind} | {} | {} | {} | {} |",
            of(false).count(),
            of(true).count(),
            secs(&mut of(false)),
            secs(&mut of(true))
        );
    }
}

/// A model must reach this DS (%) in closed loop before its agreement with its twin counts.
const MEANINGFUL_DS_PCT: f64 = 20.0;

/// Per-weather scores, the training-town diagnostic and every drive's outcome.
fn closed_loop_details(o: &mut String, r: &Report, expert: &ClosedLoopSummary) {
    let weathers: Vec<&str> = expert.per_weather.iter().map(|w| w.weather.as_str()).collect();
    let _ = writeln!(o, "\nDS % per weather of the test town (RC % in brackets):\n");
    let _ = writeln!(
        o,
        "| model | {} | mean |\n|---|{}---|",
        weathers.join(" | "),
        "---|".repeat(weathers.len())
    );
    let row = |name: &str, c: &ClosedLoopSummary| {
        let cells: Vec<String> = weathers
            .iter()
            .map(|w| {
                c.per_weather
                    .iter()
                    .find(|x| x.weather == *w)
                    .map_or("—".into(), |x| {
                        format!("{:.1} ({:.1})", x.driving_score_pct, x.route_completion_pct)
                    })
            })
            .collect();
        format!(
            "| {name} | {} | {:.1} ({:.1}) |",
            cells.join(" | "),
            c.driving_score_pct,
            c.route_completion_pct
        )
    };
    for m in &r.models {
        if let Some(c) = &m.closed_loop {
            let _ = writeln!(o, "{}", row(&format!("`{}`", m.spec.name()), c));
        }
    }
    let _ = writeln!(o, "{}", row("expert", expert));
    if let Some(e) = &r.expert_training_town {
        let weathers: Vec<&str> = e.per_weather.iter().map(|w| w.weather.as_str()).collect();
        let _ = writeln!(
            o,
            "\nDiagnostic: the same models in the training town {} ({} drives: its evaluation routes in {}, the \
             weathers of its training drives), where they learnt to drive: it separates \"cannot drive\" from \
             \"cannot generalise\".\n\n| model | RC % | DS % |\n|---|---|---|",
            e.town,
            e.routes.len(),
            weathers.join(", ")
        );
        for m in &r.models {
            if let Some(c) = &m.closed_loop_training_town {
                let _ = writeln!(
                    o,
                    "| `{}` | {:.1} | {:.1} |",
                    m.spec.name(),
                    c.route_completion_pct,
                    c.driving_score_pct
                );
            }
        }
        let _ = writeln!(
            o,
            "| expert | {:.1} | {:.1} |",
            e.route_completion_pct, e.driving_score_pct
        );
    }
    let _ = writeln!(
        o,
        "\nEvery drive of the test town (outcome, RC %, DS %):\n\n| model | {} |\n|---|{}",
        (0..expert.routes.len())
            .map(|i| {
                let x = &expert.routes[i];
                format!("{} m, {}", x.route_length_m.round(), x.weather)
            })
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(expert.routes.len())
    );
    let cells = |c: &ClosedLoopSummary| {
        c.routes
            .iter()
            .map(|x| {
                format!(
                    "{} {:.0}/{:.0}",
                    x.outcome(),
                    x.route_completion_pct,
                    x.driving_score_pct
                )
            })
            .collect::<Vec<_>>()
            .join(" | ")
    };
    for m in &r.models {
        if let Some(c) = &m.closed_loop {
            let _ = writeln!(o, "| `{}` | {} |", m.spec.name(), cells(c));
        }
    }
    let _ = writeln!(o, "| expert | {} |", cells(expert));
    if let Some(e) = &r.expert_training_town {
        let _ = writeln!(
            o,
            "\nEvery drive of the diagnostic in {} (outcome, RC %, DS %):\n\n| model | {} |\n|---|{}",
            e.town,
            e.routes
                .iter()
                .map(|x| format!("{} m, {}", x.route_length_m.round(), x.weather))
                .collect::<Vec<_>>()
                .join(" | "),
            "---|".repeat(e.routes.len())
        );
        for m in &r.models {
            if let Some(c) = &m.closed_loop_training_town {
                let _ = writeln!(o, "| `{}` | {} |", m.spec.name(), cells(c));
            }
        }
        let _ = writeln!(o, "| expert | {} |", cells(e));
    }
}

/// Per-drive `(key, frames, MSE)` scores pooled per key, in first-seen order: `(key, frames,
/// frame-weighted MSE)`.
fn pooled_mse<K: PartialEq>(scores: impl Iterator<Item = (K, usize, f64)>) -> Vec<(K, usize, f64)> {
    let mut pooled: Vec<(K, usize, f64)> = Vec::new();
    for (key, n, mse) in scores {
        match pooled.iter_mut().find(|p| p.0 == key) {
            Some(p) => {
                p.1 += n;
                p.2 += mse * n as f64;
            }
            None => pooled.push((key, n, mse * n as f64)),
        }
    }
    for p in &mut pooled {
        p.2 /= p.1.max(1) as f64;
    }
    pooled
}

/// The pseudo labels against the expert's command at several look-aheads (drives that record
/// the command).
fn lead_table(o: &mut String, r: &Report) {
    // ((predictor, lead), frames, MSE)
    let pooled = pooled_mse(
        r.labels
            .iter()
            .flat_map(|(_, l)| &l.lead_scores)
            .map(|s| ((s.predictor.clone(), s.lead_frames), s.valid, s.mse_rad2)),
    );
    if pooled.is_empty() {
        return;
    }
    let mut leads: Vec<usize> = pooled.iter().map(|p| p.0.1).collect();
    leads.sort_unstable();
    leads.dedup();
    let chosen = r
        .labels
        .first()
        .and_then(|(_, l)| l.lead_frames.get("ackermann_k1").copied())
        .unwrap_or(r.config.labels.lead_frames);
    let _ = writeln!(
        o,
        "\nThe same labels (odometry) against the **expert's command**, the label of frame i + lead against the command of \
         frame i (MSE rad²). SSIL trains on lead `labels.lead_frames` + k / 2 (k = 1: {chosen}): the command of a frame \
         shapes the motion after it, through the actuator's lag, and an interval-k label describes the arc centred k / 2 \
         frames back.\n\n| predictor | {} |\n|---|{}",
        leads
            .iter()
            .map(|l| format!("lead {l}"))
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(leads.len())
    );
    let mut names: Vec<&str> = pooled.iter().map(|p| p.0.0.as_str()).collect();
    names.dedup();
    for name in names {
        let cells: Vec<String> = leads
            .iter()
            .map(|l| {
                pooled
                    .iter()
                    .find(|p| p.0.0 == name && p.0.1 == *l)
                    .map_or("—".into(), |p| format!("{:.5}", p.2))
            })
            .collect();
        let _ = writeln!(o, "| {name} | {} |", cells.join(" | "));
    }
}

/// The estimators (`ssil label --estimator`, `--lag-s`) against the expert's command of the same
/// frame, pooled over the drives that record it.
fn estimator_table(o: &mut String, r: &Report) {
    // ((estimator, k, lag), frames, MSE)
    let pooled = pooled_mse(
        r.labels
            .iter()
            .flat_map(|(_, l)| &l.estimator_scores)
            .map(|s| ((s.estimator.clone(), s.k, s.lag_s), s.valid, s.mse_rad2)),
    );
    if pooled.is_empty() {
        return;
    }
    let mse = |p: &((String, usize, f64), usize, f64)| p.2;
    let mut lags: Vec<f64> = pooled.iter().map(|p| p.0.2).collect();
    lags.sort_by(f64::total_cmp);
    lags.dedup();
    let _ = writeln!(
        o,
        "\nThe estimators of `ssil label --estimator` (docs/labels.md) against the expert's command of the same frame, \
         the motion's start moved by the lag (odometry, MSE rad²; the paper's h2 is backward at lag 0):\n\n\
         | estimator | k | {} |\n|---|---|{}",
        lags.iter()
            .map(|l| format!("lag {l:.1} s"))
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(lags.len())
    );
    let mut rows: Vec<(String, usize)> = pooled.iter().map(|p| (p.0.0.clone(), p.0.1)).collect();
    rows.dedup();
    for (estimator, k) in &rows {
        let cells: Vec<String> = lags
            .iter()
            .map(|lag| {
                pooled
                    .iter()
                    .find(|p| p.0.0 == *estimator && p.0.1 == *k && p.0.2 == *lag)
                    .map_or("—".into(), |p| format!("{:.5}", mse(p)))
            })
            .collect();
        let _ = writeln!(o, "| {estimator} | {k} | {} |", cells.join(" | "));
    }
    let paper = pooled
        .iter()
        .find(|p| p.0.0 == "backward" && p.0.1 == 1 && p.0.2 == 0.0)
        .map(mse);
    let best = pooled
        .iter()
        .filter(|p| !(p.0.0 == "backward" && p.0.2 == 0.0))
        .min_by(|a, b| mse(a).total_cmp(&mse(b)));
    if let (Some(paper), Some(best)) = (paper, best) {
        let _ = writeln!(
            o,
            "\nBest: {} k = {} at lag {:.1} s, {:.5} rad², {:.2}× the paper's backward k = 1 ({paper:.5}).",
            best.0.0,
            best.0.1,
            best.0.2,
            mse(best),
            mse(best) / paper.max(1e-12)
        );
    }
}

/// Plain statements comparing our results with the paper's claims.
fn findings(r: &Report) -> Vec<String> {
    let mut out = Vec::new();
    let groups = seed_groups(r);
    for m in r
        .models
        .iter()
        .filter(|m| m.spec.supervision == Supervision::Sil && m.spec.seed.is_none())
    {
        let Some(ss) = find(r, |sp| {
            sp.backbone == m.spec.backbone && sp.conditioning == m.spec.conditioning && is_main_ssil(sp)
        }) else {
            continue;
        };
        let ratio = ss.open_loop.mse_rad2 / m.open_loop.mse_rad2;
        let (dds, min_ds) = match (&ss.closed_loop, &m.closed_loop) {
            (Some(a), Some(b)) => (
                Some(a.driving_score_pct - b.driving_score_pct),
                Some(a.driving_score_pct.min(b.driving_score_pct)),
            ),
            _ => (None, None),
        };
        // Both must beat the image-blind baseline clearly and drive a meaningful part of the
        // routes before their agreement says anything.
        let beats =
            |x: &ModelResult| x.open_loop.mse_rad2 <= 0.8 * x.open_loop.instruction_mean_baseline_mse_rad2;
        let meaningful = beats(m) && beats(ss) && min_ds.is_none_or(|d| d >= MEANINGFUL_DS_PCT);
        let close = (0.8..=1.25).contains(&ratio) && dds.is_none_or(|d| d.abs() <= 10.0);
        let verdict = match (meaningful, close) {
            (true, true) => "agrees with the paper (SSIL ≈ SIL)",
            (true, false) => "does **not** match the paper's SSIL ≈ SIL",
            (false, _) => {
                "**inconclusive**: one or both models do not clearly beat the per-instruction mean or do not drive a \
                 meaningful part of the routes"
            }
        };
        out.push(format!(
            "{}: SSIL/SIL open-loop MSE ratio {ratio:.2}, DS difference {} points — {verdict}.",
            m.spec.network_name(),
            dds.map_or("n/a".into(), |d| format!("{d:+.1}"))
        ));
        if let (Some(a), Some(b)) = (&ss.closed_loop_training_town, &m.closed_loop_training_town) {
            let d = a.driving_score_pct - b.driving_score_pct;
            if d.abs() > 10.0 {
                out.push(format!(
                    "{}: in the training-town diagnostic ({}) SSIL drives {:.1} points {} than SIL (DS {:.1} against {:.1}).",
                    m.spec.network_name(),
                    a.town,
                    d.abs(),
                    if d < 0.0 { "worse" } else { "better" },
                    a.driving_score_pct,
                    b.driving_score_pct
                ));
            }
        }
        // Over training seeds, where both were retrained.
        let group_of = |x: &ModelResult| groups.iter().find(|g| std::ptr::eq(g[0], x)).map(|g| group_ds(g));
        if let (Some((ss_town, ss_diag)), Some((sil_town, sil_diag))) = (group_of(ss), group_of(m)) {
            let mean = |v: &[f64]| spread(v).map(|(m, _, _)| m);
            let diff = |a: Option<f64>, b: Option<f64>| {
                a.zip(b).map_or("n/a".into(), |(a, b)| format!("{:+.1}", a - b))
            };
            out.push(format!(
                "{}: over training seeds ({} SSIL, {} SIL runs), mean DS SSIL − SIL {} points on the test town and {} \
                 in the training-town diagnostic; a single run's diagnostic DS spans {} (SIL) and {} (SSIL).",
                m.spec.network_name(),
                ss_town.len(),
                sil_town.len(),
                diff(mean(&ss_town), mean(&sil_town)),
                diff(mean(&ss_diag), mean(&sil_diag)),
                spread(&sil_diag).map_or("n/a".into(), |(_, lo, hi)| format!("{lo:.1}–{hi:.1}")),
                spread(&ss_diag).map_or("n/a".into(), |(_, lo, hi)| format!("{lo:.1}–{hi:.1}")),
            ));
        }
    }
    for m in &r.models {
        let base = m.open_loop.instruction_mean_baseline_mse_rad2;
        if m.open_loop.mse_rad2 >= base {
            out.push(format!(
                "`{}` does not beat the per-instruction mean of its training targets in open loop ({:.4} vs {:.4} rad²): \
                 on the test town it uses the camera no better than no camera at all.",
                m.spec.name(),
                m.open_loop.mse_rad2,
                base
            ));
        }
    }
    let mses: Vec<(usize, f64)> = r
        .config
        .labels
        .k
        .iter()
        .filter_map(|&k| pooled(r, &format!("ackermann_k{k}"), "odometry").map(|p| (k, p.0)))
        .collect();
    if let Some(best) = mses.iter().min_by(|a, b| a.1.total_cmp(&b.1)) {
        out.push(if best.0 == 1 {
            "k = 1 gives the most accurate labels, as in the paper's Table III.".into()
        } else {
            format!(
                "k = {} gives the most accurate labels here, **unlike** the paper (k = 1).",
                best.0
            )
        });
    }
    if let (Some(a), Some(p)) = (
        pooled(r, "ackermann_k1", "odometry"),
        pooled(r, "pid", "odometry"),
    ) {
        let ratio = p.0 / a.0;
        out.push(if ratio > 3.0 {
            format!("The PID predictor's labels are {ratio:.0}× less accurate than the proposed predictor's, as the paper finds (15×).")
        } else {
            format!("The PID predictor's labels are only {ratio:.1}× less accurate than the proposed predictor's, **less** of a gap than the paper's 15×.")
        });
    }
    let conds: Vec<Conditioning> = r.models.iter().map(|m| m.spec.conditioning).collect();
    if conds.iter().any(|c| *c != Conditioning::Caca) {
        for b in [Backbone::Pilotnet, Backbone::Transfuser] {
            let best = r
                .models
                .iter()
                .filter(|m| m.spec.backbone == b && m.spec.supervision == Supervision::Sil)
                .min_by(|x, y| x.open_loop.mse_rad2.total_cmp(&y.open_loop.mse_rad2));
            if let Some(m) = best {
                out.push(format!(
                    "Lowest open-loop MSE for {:?} under SIL: {} ({}).",
                    b,
                    m.spec.network_name(),
                    if m.spec.conditioning == Conditioning::Caca {
                        "CACA, as in the paper"
                    } else {
                        "**not** CACA, unlike the paper"
                    }
                ));
            }
        }
    } else {
        out.push(
            "Only CACA was trained in this preset: the conditioning comparison needs the `paper` preset."
                .into(),
        );
    }
    let best_ds = r
        .models
        .iter()
        .filter_map(|m| m.closed_loop.as_ref().map(|c| c.driving_score_pct))
        .max_by(f64::total_cmp);
    if let (Some(best), Some(expert)) = (best_ds, &r.expert)
        && best < 0.5 * expert.driving_score_pct
    {
        out.push(format!(
            "Closed loop, every model is far from the expert (best DS {:.1} % vs {:.1} %): read Table II as a test of the \
             loop, not as evidence for or against the paper.",
            best, expert.driving_score_pct
        ));
    }
    if let Some(e) = &r.expert {
        let short: Vec<&RouteResult> = e.routes.iter().filter(|x| x.status != "completed").collect();
        if !short.is_empty() {
            out.push(format!(
                "The expert did not complete {} of its {} evaluation drives ({}): those routes measure the simulator, not the \
                 networks.",
                short.len(),
                e.routes.len(),
                short.iter().map(|x| x.outcome()).collect::<Vec<_>>().join(", ")
            ));
        }
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retrainings_group_by_everything_but_their_seed() {
        use super::super::config::{Backbone, Conditioning, Supervision};
        let m = |b, sup, seed| ModelSpec {
            seed,
            ..ModelSpec::new(b, Conditioning::Caca, sup)
        };
        let specs = [
            m(Backbone::Pilotnet, Supervision::Sil, None),
            m(Backbone::Pilotnet, Supervision::Ssil, None),
            m(Backbone::Transfuser, Supervision::Sil, None),
            m(Backbone::Pilotnet, Supervision::Sil, Some(2)),
            m(Backbone::Pilotnet, Supervision::Ssil, Some(2)),
            m(Backbone::Pilotnet, Supervision::Sil, Some(3)),
            ModelSpec {
                k: 2,
                ..m(Backbone::Pilotnet, Supervision::Ssil, Some(3))
            },
        ];
        assert_eq!(same_but_seed(specs.iter()), vec![vec![0, 3, 5], vec![1, 4]]);
        assert_eq!(specs[3].name(), "pilotnet-caca-sil-t2");
        assert_eq!(
            spread(&[51.5, 89.6, 50.8]).map(|(m, lo, hi)| ((m * 10.0).round(), lo, hi)),
            Some((640.0, 50.8, 89.6))
        );
        assert_eq!(spread(&[]), None);
    }

    #[test]
    fn pooled_mse_weights_each_drive_by_its_frames_and_keeps_first_seen_order() {
        let pooled = pooled_mse([("b", 10, 1.0), ("a", 5, 4.0), ("b", 30, 3.0), ("a", 0, 9.0)].into_iter());
        assert_eq!(pooled.len(), 2);
        assert_eq!((pooled[0].0, pooled[0].1), ("b", 40));
        assert!((pooled[0].2 - 2.5).abs() < 1e-12);
        assert_eq!((pooled[1].0, pooled[1].1), ("a", 5));
        assert!((pooled[1].2 - 4.0).abs() < 1e-12);
        assert!(pooled_mse(std::iter::empty::<(u8, usize, f64)>()).is_empty());
    }
}
