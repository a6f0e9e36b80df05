//! The top-level sections of `report.md`, one function per table in the order `markdown` calls
//! them: the introduction, the paper's Tables I–V with its numbers beside ours, odometry and
//! label accuracy, training, where the time went, and the section listing the claims and files.
//! The detail tables nested under a section (per weather, per drive, per seed, per estimator) are
//! in `details`; the claims themselves and their thresholds are in `findings`.

use std::fmt::Write as _;

use super::details::{closed_loop_details, estimator_table, lead_table, training_seeds};
use super::findings::findings;
use super::query::{find, pooled, training_frames, twins};
use super::{ModelResult, Report};
use crate::pipeline::config::{Backbone, Conditioning, ModelSpec, Predictor, Supervision};
use crate::pipeline::drive::ClosedLoopSummary;
use crate::pipeline::stage::StageTime;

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

/// The title, what was run, the code it ran and the units.
pub(super) fn introduction(o: &mut String, r: &Report) {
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
pub(super) fn table_i(o: &mut String, r: &Report, networks: &[(Backbone, Conditioning)]) {
    let _ = writeln!(o, "## Table I — open-loop MSE on the test town\n");
    let _ = writeln!(
        o,
        "| network | SIL | SSIL | predicting 0 | per-instruction mean SIL / SSIL | paper A2D2 SIL / SSIL | paper nuScenes SIL / SSIL |\n|---|---|---|---|---|---|---|"
    );
    for &(b, cnd) in networks {
        let (sil, ssil) = twins(r, b, cnd);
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
pub(super) fn table_ii(o: &mut String, r: &Report, networks: &[(Backbone, Conditioning)]) {
    let _ = writeln!(
        o,
        "\n## Table II — closed loop on the test town (RC % and DS %)\n"
    );
    let _ = writeln!(
        o,
        "| network | RC SIL | RC SSIL | DS SIL | DS SSIL | paper RC SIL / SSIL | paper DS SIL / SSIL |\n|---|---|---|---|---|---|---|"
    );
    for &(b, cnd) in networks {
        let (sil, ssil) = twins(r, b, cnd);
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
pub(super) fn tables_iii_iv(o: &mut String, r: &Report) {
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
pub(super) fn table_v(o: &mut String, r: &Report) {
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
pub(super) fn odometry_and_labels(o: &mut String, r: &Report) {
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
pub(super) fn training_table(o: &mut String, r: &Report) {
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
pub(super) fn claims_and_files(o: &mut String, r: &Report) {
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
pub(super) fn stage_times(o: &mut String, times: &[StageTime]) {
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
