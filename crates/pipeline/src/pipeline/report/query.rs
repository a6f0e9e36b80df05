//! Lookups over a report that several sections share: which model a table means (the first of a
//! spec, the main SSIL model, the networks of the run), label MSE pooled over the drives, and the
//! groups of retrainings with other seeds and the spread of their scores. Nothing here writes
//! markdown; the tables, detail tables and findings that use these are in the sibling modules.

use super::{ModelResult, Report};
use crate::pipeline::config::{Backbone, Conditioning, ModelSpec, Predictor, Supervision};

/// Label MSE over all drives (pooled by valid frames) for a predictor and source.
pub(super) fn pooled(
    report: &Report,
    predictor: &str,
    source: &str,
) -> Option<(f64, usize, Option<f64>, usize)> {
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
pub(super) fn find(r: &Report, f: impl Fn(&ModelSpec) -> bool) -> Option<&ModelResult> {
    r.models.iter().find(|m| m.spec.seed.is_none() && f(&m.spec))
}

/// The SIL model of a network and its main SSIL twin (k = 1, Ackermann).
pub(super) fn twins(
    r: &Report,
    b: Backbone,
    c: Conditioning,
) -> (Option<&ModelResult>, Option<&ModelResult>) {
    let same = |sp: &ModelSpec| sp.backbone == b && sp.conditioning == c;
    (
        find(r, |sp| same(sp) && sp.supervision == Supervision::Sil),
        find(r, |sp| same(sp) && is_main_ssil(sp)),
    )
}

/// Each model that was also trained with other seeds, with all its runs (the first listed
/// first).
pub(super) fn seed_groups(r: &Report) -> Vec<Vec<&ModelResult>> {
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
pub(super) fn spread(values: &[f64]) -> Option<(f64, f64, f64)> {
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
pub(super) fn group_ds(g: &[&ModelResult]) -> (Vec<f64>, Vec<f64>) {
    (
        g.iter()
            .filter_map(|m| m.closed_loop.as_ref().map(|c| c.driving_score_pct))
            .collect(),
        g.iter()
            .filter_map(|m| m.closed_loop_training_town.as_ref().map(|c| c.driving_score_pct))
            .collect(),
    )
}

pub(super) fn is_main_ssil(s: &ModelSpec) -> bool {
    s.supervision == Supervision::Ssil && s.predictor == Predictor::Ackermann && s.k == 1
}

/// The frames of every training drive.
pub(super) fn training_frames(r: &Report) -> usize {
    r.labels.iter().map(|(_, l)| l.odometry.frames).sum()
}

/// Each backbone × conditioning pair of the run, in the order of its first model.
pub(super) fn networks(r: &Report) -> Vec<(Backbone, Conditioning)> {
    let mut networks: Vec<(Backbone, Conditioning)> = Vec::new();
    for m in &r.models {
        if !networks.contains(&(m.spec.backbone, m.spec.conditioning)) {
            networks.push((m.spec.backbone, m.spec.conditioning));
        }
    }
    networks
}

/// Per-drive `(key, frames, MSE)` scores pooled per key, in first-seen order: `(key, frames,
/// frame-weighted MSE)`.
pub(super) fn pooled_mse<K: PartialEq>(
    scores: impl Iterator<Item = (K, usize, f64)>,
) -> Vec<(K, usize, f64)> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retrainings_group_by_everything_but_their_seed() {
        use crate::pipeline::config::{Backbone, Conditioning, Supervision};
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
