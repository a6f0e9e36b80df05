//! The detail tables that `report.md`'s sections nest under their main table: under Table II the
//! closed loop per weather, the training-town diagnostic, every drive's outcome and the spread
//! over training seeds; under the label accuracy the pseudo labels against the expert's command
//! at several leads and the estimators at several lags. The section headings and main tables are
//! in `tables`; nothing here states a finding.

use std::fmt::Write as _;

use super::Report;
use super::query::{group_ds, pooled_mse, seed_groups, spread};
use crate::pipeline::drive::ClosedLoopSummary;

/// The table of models trained with several seeds: how far one training run's scores spread.
pub(super) fn training_seeds(o: &mut String, r: &Report) {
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

/// Per-weather scores, the training-town diagnostic and every drive's outcome.
pub(super) fn closed_loop_details(o: &mut String, r: &Report, expert: &ClosedLoopSummary) {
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

/// The pseudo labels against the expert's command at several look-aheads (drives that record
/// the command).
pub(super) fn lead_table(o: &mut String, r: &Report) {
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
pub(super) fn estimator_table(o: &mut String, r: &Report) {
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
