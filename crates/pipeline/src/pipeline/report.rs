//! The run's report: `report.md` (the paper's tables with its numbers beside ours, odometry and
//! label accuracy, training, and plain statements where our results disagree with the paper),
//! `report.json` (everything, machine-readable) and the plots.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::config::{Backbone, Conditioning, ModelSpec, PipelineConfig, Predictor, Supervision};
use super::drive::ClosedLoopSummary;
use super::labels::LabelsSummary;
use super::learn::{OpenLoopSummary, TrainSummary, TrainingDrive};
use super::plots;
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
    /// Table V, when run.
    pub feature_learning: Option<FeatureLearningResult>,
    /// Wall-clock seconds of this run (cached stages cost nothing).
    pub seconds: f64,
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
            #[allow(clippy::cast_precision_loss)]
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
    #[allow(clippy::cast_precision_loss)]
    (n > 0).then(|| (se / n as f64, n, (n_d > 0).then(|| se_d / n_d as f64), n_d))
}

fn find(r: &Report, f: impl Fn(&ModelSpec) -> bool) -> Option<&ModelResult> {
    r.models.iter().find(|m| f(&m.spec))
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
#[allow(clippy::too_many_lines)] // one section after another
pub fn markdown(r: &Report) -> String {
    let mut o = String::new();
    let c = &r.config;
    let train_frames: usize = r.labels.iter().map(|(_, l)| l.odometry.frames).sum();
    let _ = writeln!(o, "# SSIL pipeline report — preset `{}`\n", r.preset);
    let _ = writeln!(
        o,
        "{} ({train_frames} training frames, {} test frames). Vehicle {} for the labels. Every network sees the front \
         camera at 256 × 64 and the route instruction. Models are selected on the last {:.0} % of each training drive, \
         never on the test data. This run took {:.0} s (cached stages are reused).\n",
        r.source,
        r.test_frames,
        r.vehicle,
        100.0 * c.train.validation_fraction,
        r.seconds
    );
    if r.expert.is_some() {
        let _ = writeln!(
            o,
            "Closed loop: {} route(s) of the test town, at most {:.0} s each.\n",
            c.closed_loop.routes, c.closed_loop.max_seconds_per_route
        );
    }
    let _ = writeln!(
        o,
        "Units: steering-wheel angle in rad (positive = right), MSE in rad². The paper's numbers are from real datasets \
         (A2D2, nuScenes) and CARLA with its own units and scale; compare the *relations* (SSIL vs SIL, k, predictor), \
         not the magnitudes.\n"
    );

    // Table I.
    let _ = writeln!(o, "## Table I — open-loop MSE on the test town\n");
    let _ = writeln!(
        o,
        "| network | SIL | SSIL | predicting 0 | paper A2D2 SIL / SSIL | paper nuScenes SIL / SSIL |\n|---|---|---|---|---|---|"
    );
    let mut networks: Vec<(Backbone, Conditioning)> = Vec::new();
    for m in &r.models {
        if !networks.contains(&(m.spec.backbone, m.spec.conditioning)) {
            networks.push((m.spec.backbone, m.spec.conditioning));
        }
    }
    for &(b, cnd) in &networks {
        let same = |sp: &ModelSpec| sp.backbone == b && sp.conditioning == cnd;
        let sil = find(r, |sp| same(sp) && sp.supervision == Supervision::Sil);
        let ssil = find(r, |sp| same(sp) && is_main_ssil(sp));
        let name = sil.or(ssil).map(|m| m.spec.network_name()).unwrap_or_default();
        let zero = sil.or(ssil).map(|m| m.open_loop.zero_baseline_mse_rad2);
        let paper = paper_numbers(b, cnd);
        let _ = writeln!(
            o,
            "| {name} | {} | {} | {} | {} | {} |",
            opt(sil.map(|m| m.open_loop.mse_rad2), 4),
            opt(ssil.map(|m| m.open_loop.mse_rad2), 4),
            opt(zero, 4),
            paper.map_or("—".into(), |p| format!("{} / {}", p.0[0], p.0[1])),
            paper.map_or("—".into(), |p| format!("{} / {}", p.0[2], p.0[3])),
        );
    }

    // Table II.
    let _ = writeln!(
        o,
        "\n## Table II — closed loop on the test town (RC % and DS %)\n"
    );
    let _ = writeln!(
        o,
        "| network | RC SIL | RC SSIL | DS SIL | DS SSIL | paper RC SIL / SSIL | paper DS SIL / SSIL |\n|---|---|---|---|---|---|---|"
    );
    for &(b, cnd) in &networks {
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
        }
        None => {
            let _ = writeln!(o, "\nNo closed loop on recorded data: it needs the simulator.");
        }
    }

    // Table III and IV.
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
    let _ = writeln!(o, "\n## Table V — feature learning (closed loop, RC % / DS %)\n");
    match &r.feature_learning {
        Some(f) => {
            let _ = writeln!(
                o,
                "Small labelled set: {} frames recorded with vehicle `{}` (the large pseudo-labelled set is the SSIL \
                 training set, vehicle {}); both models drive the test town with `{}`.\n",
                f.small_frames, f.vehicle, r.vehicle, f.vehicle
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
    // Odometry and labels.
    let _ = writeln!(o, "## Odometry (h1) against ground truth, per training drive\n");
    let _ = writeln!(
        o,
        "| drive | sweeps | distance m | APE m (SE(3)) | RPE m/frame | RPE deg/frame | KITTI % | degenerate | s |\n|---|---|---|---|---|---|---|---|---|"
    );
    for (name, l) in &r.labels {
        let d = &l.odometry;
        let _ = writeln!(
            o,
            "| {name} | {} | {:.0} | {} | {} | {} | {} | {} | {:.1} |",
            d.frames,
            d.distance_m,
            opt(d.ape_m, 3),
            opt(d.rpe_m, 4),
            opt(d.rpe_deg, 4),
            opt(d.kitti_percent, 3),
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

    // Training.
    let _ = writeln!(
        o,
        "\n## Training\n\n| model | train / val samples | skipped | epochs | best epoch | val MSE (own labels) | ms/step | resumed |\n|---|---|---|---|---|---|---|---|"
    );
    for m in &r.models {
        let t = &m.train;
        let _ = writeln!(
            o,
            "| {} | {} / {} | {} | {} | {} | {} | {:.0} | {} |",
            m.spec.name(),
            t.train_samples,
            t.val_samples,
            t.skipped_frames,
            t.history.len(),
            t.best_epoch.map_or("—".into(), |e| (e + 1).to_string()),
            opt(t.val_mse_rad2, 4),
            t.median_step_ms,
            t.resumed_from_step
                .map_or("no".into(), |s| format!("from step {s}"))
        );
    }

    // Findings.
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
    o
}

/// Plain statements comparing our results with the paper's claims.
fn findings(r: &Report) -> Vec<String> {
    let mut out = Vec::new();
    for m in r.models.iter().filter(|m| m.spec.supervision == Supervision::Sil) {
        let Some(ss) = find(r, |sp| {
            sp.backbone == m.spec.backbone && sp.conditioning == m.spec.conditioning && is_main_ssil(sp)
        }) else {
            continue;
        };
        let ratio = ss.open_loop.mse_rad2 / m.open_loop.mse_rad2;
        let dds = match (&ss.closed_loop, &m.closed_loop) {
            (Some(a), Some(b)) => a.driving_score_pct - b.driving_score_pct,
            _ => 0.0,
        };
        let verdict = if (0.8..=1.25).contains(&ratio) && dds.abs() <= 10.0 {
            "agrees with the paper (SSIL ≈ SIL)"
        } else {
            "does **not** match the paper's SSIL ≈ SIL"
        };
        out.push(format!(
            "{}: SSIL/SIL open-loop MSE ratio {ratio:.2}, DS difference {dds:+.1} points — {verdict}.",
            m.spec.network_name()
        ));
    }
    for m in &r.models {
        if m.open_loop.mse_rad2 >= m.open_loop.zero_baseline_mse_rad2 {
            out.push(format!(
                "`{}` does not beat always steering straight in open loop ({:.4} vs {:.4} rad²): it has not learnt to \
                 generalise to the test town.",
                m.spec.name(),
                m.open_loop.mse_rad2,
                m.open_loop.zero_baseline_mse_rad2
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
                "Closed loop, every model is far from the expert (best DS {:.1} % vs {:.1} %): with this little training data and \
                 no noise injection in the recordings, covariate shift dominates; read Table II as a smoke test of the loop, \
                 not as evidence for or against the paper.",
                best, expert.driving_score_pct
            ));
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
