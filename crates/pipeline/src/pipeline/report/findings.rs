//! The plain statements comparing our results with the paper's claims (SSIL ≈ SIL, also over
//! training seeds; k = 1 and the proposed predictor give the most accurate labels; CACA has the
//! lowest open-loop MSE) and the caveats that qualify them (a model no better than the
//! per-instruction mean, every model far from the expert, drives the expert did not complete),
//! each with the threshold that decides it. It returns the statements as lines and writes no
//! markdown: `tables::claims_and_files` puts them into `report.md`.

use super::query::{find, group_ds, is_main_ssil, pooled, seed_groups, spread};
use super::{ModelResult, Report};
use crate::pipeline::config::{Backbone, Conditioning, Supervision};
use crate::pipeline::drive::RouteResult;

/// A model must reach this DS (%) in closed loop before its agreement with its twin counts.
const MEANINGFUL_DS_PCT: f64 = 20.0;

/// Plain statements comparing our results with the paper's claims.
pub(super) fn findings(r: &Report) -> Vec<String> {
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
