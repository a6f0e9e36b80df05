//! Trajectory metrics after `evo` and the KITTI devkit (methods.md §C).
//!
//! - [`ape`]: absolute pose error per frame, optionally after an SE(3) or Sim(3) [`umeyama`]
//!   alignment of the estimated positions onto the reference positions;
//! - [`rpe`]: relative pose error over a [`Delta`] in frames or metres of reference path;
//! - [`kitti_segment_errors`]: the KITTI odometry segment metric (100–800 m, every 10th frame);
//! - [`planar_step_errors`]: what a pseudo labeller sees of each step, its planar heading change
//!   and chord length.
//!
//! Poses are `world_from_sensor`; the estimate and the reference must have one pose per frame,
//! in the same order. Rotation errors are angles in degrees (KITTI: degrees per metre).

use nalgebra::{Matrix3, Rotation3, SVD, UnitQuaternion, Vector3};

use crate::Pose;

/// Why a metric could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// The estimate and the reference have different numbers of poses (or points).
    #[error("estimate has {estimate} poses but reference has {reference}")]
    LengthMismatch {
        /// Number of estimated poses.
        estimate: usize,
        /// Number of reference poses.
        reference: usize,
    },
    /// Too few poses (or points) for the metric.
    #[error("needs at least {needed} poses, got {got}")]
    TooFewPoses {
        /// Minimum number required.
        needed: usize,
        /// Number given.
        got: usize,
    },
    /// The input does not determine the result (no spread, collinear points, non-finite values).
    #[error("degenerate input: {0}")]
    Degenerate(&'static str),
    /// The reference path is shorter than the shortest KITTI segment (100 m).
    #[error("reference path of {path_length_m} m is too short for a 100 m segment")]
    TooShort {
        /// Total reference path length in metres.
        path_length_m: f64,
    },
    /// The RPE delta is zero, negative or not finite.
    #[error("invalid delta: {0}")]
    InvalidDelta(String),
    /// No pair of frames matches the RPE delta.
    #[error("no pair of frames matches the delta")]
    NoPairs,
}

/// Summary statistics of per-frame errors, as `evo` prints them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Statistics {
    /// Root mean square.
    pub rmse: f64,
    /// Arithmetic mean.
    pub mean: f64,
    /// Median (mean of the two middle values for an even count).
    pub median: f64,
    /// Population standard deviation (divides by `count`, as `numpy.std`).
    pub std: f64,
    /// Smallest error.
    pub min: f64,
    /// Largest error.
    pub max: f64,
    /// Number of errors.
    pub count: usize,
}

impl Statistics {
    /// Statistics of `errors`; `None` when empty. A NaN among the errors makes the result NaN.
    #[must_use]
    pub fn from_errors(errors: &[f64]) -> Option<Self> {
        if errors.is_empty() {
            return None;
        }
        let n = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / n;
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let mid = sorted.len() / 2;
        let median = if sorted.len() % 2 == 1 {
            sorted[mid]
        } else {
            0.5 * (sorted[mid - 1] + sorted[mid])
        };
        Some(Self {
            rmse,
            mean,
            median,
            std,
            min: errors.iter().copied().fold(f64::INFINITY, f64::min),
            max: errors.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            count: errors.len(),
        })
    }
}

/// A similarity transform `x ↦ scale · rotation · x + translation` (scale 1 for SE(3)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Rotation.
    pub rotation: UnitQuaternion<f64>,
    /// Translation, applied after rotation and scale.
    pub translation: Vector3<f64>,
    /// Scale factor (positive).
    pub scale: f64,
}

impl Similarity {
    /// Maps an estimated `world_from_sensor` pose into the reference world: the position becomes
    /// `s·R·p + t` and the orientation `R·R_pose`.
    #[must_use]
    pub fn apply(&self, pose: &Pose) -> Pose {
        let p = self.scale * (self.rotation * pose.translation.vector) + self.translation;
        Pose::from_parts(p.into(), self.rotation * pose.rotation)
    }
}

/// Least-squares similarity (Umeyama 1991) with `target ≈ s·R·source + t`; `s = 1` unless
/// `with_scale`. The rotation is always proper (det +1): a reflection is corrected by flipping the
/// sign of the smallest singular direction.
///
/// # Errors
/// [`MetricsError::LengthMismatch`] if the slices differ in length, [`MetricsError::TooFewPoses`]
/// below 3 points, [`MetricsError::Degenerate`] for non-finite points, a point set without spread,
/// or a cross-covariance of rank below 2 (collinear points leave the rotation undetermined).
pub fn umeyama(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Similarity, MetricsError> {
    check_lengths(source.len(), target.len())?;
    if source.len() < 3 {
        return Err(MetricsError::TooFewPoses {
            needed: 3,
            got: source.len(),
        });
    }
    if source
        .iter()
        .chain(target)
        .any(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(MetricsError::Degenerate("a point is not finite"));
    }
    let n = source.len() as f64;
    let mean_x = source.iter().sum::<Vector3<f64>>() / n;
    let mean_y = target.iter().sum::<Vector3<f64>>() / n;
    let var_x = source.iter().map(|x| (x - mean_x).norm_squared()).sum::<f64>() / n;
    let var_y = target.iter().map(|y| (y - mean_y).norm_squared()).sum::<f64>() / n;
    for (points, var) in [(source, var_x), (target, var_y)] {
        let extent = points.iter().map(|p| p.norm()).fold(f64::MIN_POSITIVE, f64::max);
        if var.sqrt() <= 1e-12 * extent {
            return Err(MetricsError::Degenerate("all points coincide"));
        }
    }
    let cov = source
        .iter()
        .zip(target)
        .map(|(x, y)| (y - mean_y) * (x - mean_x).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    let svd = SVD::try_new(cov, true, true, f64::EPSILON, 10_000)
        .ok_or(MetricsError::Degenerate("SVD did not converge"))?;
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(MetricsError::Degenerate("SVD without singular vectors"));
    };
    let d = svd.singular_values;
    let mut sorted = [d[0], d[1], d[2]];
    sorted.sort_by(|a, b| b.total_cmp(a));
    if sorted[1] <= 1e-10 * sorted[0] {
        return Err(MetricsError::Degenerate("points are collinear"));
    }
    let mut s = Vector3::repeat(1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        s[d.imin()] = -1.0;
    }
    let r = u * Matrix3::from_diagonal(&s) * v_t;
    let scale = if with_scale { d.dot(&s) / var_x } else { 1.0 };
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Similarity {
        rotation,
        translation: mean_y - scale * (rotation * mean_x),
        scale,
    })
}

/// How [`ape`] aligns the estimate to the reference before comparing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Alignment {
    /// Compare as given.
    None,
    /// Rigid Umeyama alignment of the positions (`evo -a`).
    Se3,
    /// Umeyama alignment with scale (`evo -as`), for monocular estimates.
    Sim3,
}

/// The result of [`ape`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApeResult {
    /// `|p_est,aligned − p_ref|` per frame, metres.
    pub translation_m: Statistics,
    /// Angle of `R_est,aligned⁻¹ · R_ref` per frame, degrees.
    pub rotation_deg: Statistics,
    /// The transform applied to the estimate (`None` for [`Alignment::None`]).
    pub alignment: Option<Similarity>,
}

/// Absolute pose error of `estimate` against `reference` (evo APE, methods.md §C.2).
///
/// # Errors
/// [`MetricsError::LengthMismatch`], [`MetricsError::TooFewPoses`] for an empty input, and the
/// errors of [`umeyama`] when aligning.
pub fn ape(estimate: &[Pose], reference: &[Pose], alignment: Alignment) -> Result<ApeResult, MetricsError> {
    check_lengths(estimate.len(), reference.len())?;
    let fit = match alignment {
        Alignment::None => None,
        Alignment::Se3 | Alignment::Sim3 => Some(umeyama(
            &positions(estimate),
            &positions(reference),
            alignment == Alignment::Sim3,
        )?),
    };
    let (trans, rot): (Vec<f64>, Vec<f64>) = estimate
        .iter()
        .zip(reference)
        .map(|(est, gt)| {
            let est = fit.map_or(*est, |f| f.apply(est));
            (
                (est.translation.vector - gt.translation.vector).norm(),
                est.rotation.angle_to(&gt.rotation).to_degrees(),
            )
        })
        .unzip();
    Ok(ApeResult {
        translation_m: stats(&trans, 1, reference.len())?,
        rotation_deg: stats(&rot, 1, reference.len())?,
        alignment: fit,
    })
}

/// The step between the two frames of an [`rpe`] pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Delta {
    /// Pairs `(i, i + n)`.
    Frames(usize),
    /// Pairs `(i, j)` with `j` the first frame after `i` whose reference path length from `i` is
    /// at least `distance_m`; the pair is kept only if that length exceeds `distance_m` by at most
    /// `tolerance · distance_m` (evo uses a relative tolerance of 0.1).
    Metres {
        /// Path length between the two frames, metres.
        distance_m: f64,
        /// Relative tolerance on the path length.
        tolerance: f64,
    },
}

/// The result of [`rpe`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpeResult {
    /// `|t(E_i)|` per pair, metres.
    pub translation_m: Statistics,
    /// Angle of `R(E_i)` per pair, degrees.
    pub rotation_deg: Statistics,
    /// Number of frame pairs.
    pub pairs: usize,
}

/// Relative pose error (evo RPE, methods.md §C.2): `E_i = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` with `Q` the
/// reference and `P` the estimate, one pair per start frame `i`.
///
/// # Errors
/// [`MetricsError::LengthMismatch`]; [`MetricsError::InvalidDelta`] for a zero frame delta or a
/// non-positive or non-finite distance or tolerance; [`MetricsError::TooFewPoses`] when a frame
/// delta leaves no pair; [`MetricsError::NoPairs`] when no metre pair fits the tolerance.
pub fn rpe(estimate: &[Pose], reference: &[Pose], delta: Delta) -> Result<RpeResult, MetricsError> {
    check_lengths(estimate.len(), reference.len())?;
    let n = reference.len();
    let pairs: Vec<(usize, usize)> = match delta {
        Delta::Frames(0) => return Err(MetricsError::InvalidDelta("0 frames".into())),
        Delta::Frames(k) if n <= k => {
            return Err(MetricsError::TooFewPoses {
                needed: k + 1,
                got: n,
            });
        }
        Delta::Frames(k) => (0..n - k).map(|i| (i, i + k)).collect(),
        Delta::Metres {
            distance_m,
            tolerance,
        } => {
            if !(distance_m.is_finite() && distance_m > 0.0) {
                return Err(MetricsError::InvalidDelta(format!("{distance_m} m")));
            }
            if !(tolerance.is_finite() && tolerance >= 0.0) {
                return Err(MetricsError::InvalidDelta(format!("tolerance {tolerance}")));
            }
            let dist = cumulative_path_m(reference);
            let pairs: Vec<_> = (0..n)
                .filter_map(|i| {
                    let j = (i + 1..n).find(|&j| dist[j] - dist[i] >= distance_m)?;
                    (dist[j] - dist[i] - distance_m <= tolerance * distance_m).then_some((i, j))
                })
                .collect();
            if pairs.is_empty() {
                return Err(MetricsError::NoPairs);
            }
            pairs
        }
    };
    let (trans, rot): (Vec<f64>, Vec<f64>) = pairs
        .iter()
        .map(|&(i, j)| {
            let e = (reference[i].inverse() * reference[j]).inverse() * (estimate[i].inverse() * estimate[j]);
            (e.translation.vector.norm(), e.rotation.angle().to_degrees())
        })
        .unzip();
    Ok(RpeResult {
        translation_m: stats(&trans, 2, n)?,
        rotation_deg: stats(&rot, 2, n)?,
        pairs: pairs.len(),
    })
}

/// The result of [`planar_step_errors`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarStepErrors {
    /// Error of the planar heading change of each step `i → i + 1` (wrapped to ±180°), degrees.
    pub yaw_deg: Statistics,
    /// Error of each step's planar chord length, metres (estimate − reference).
    pub chord_m: Statistics,
}

/// Per-step errors of the two quantities a two-pose labeller reads (the planar heading change
/// and the chord of [`crate::planar_yaw_rad`], poses in `axes`): the part of a trajectory error
/// that reaches the labels, where RPE mixes in pitch, roll and lateral error.
///
/// # Errors
/// [`MetricsError::LengthMismatch`]; [`MetricsError::TooFewPoses`] below two poses.
pub fn planar_step_errors(
    estimate: &[Pose],
    reference: &[Pose],
    axes: crate::AxisConvention,
) -> Result<PlanarStepErrors, MetricsError> {
    check_lengths(estimate.len(), reference.len())?;
    let (yaw, chord): (Vec<f64>, Vec<f64>) = estimate
        .windows(2)
        .zip(reference.windows(2))
        .map(|(e, g)| {
            let (ex, ey, eyaw) = crate::planar_yaw_rad(&(e[0].inverse() * e[1]), axes);
            let (gx, gy, gyaw) = crate::planar_yaw_rad(&(g[0].inverse() * g[1]), axes);
            let pi = std::f64::consts::PI;
            let dyaw = (eyaw - gyaw + pi).rem_euclid(2.0 * pi) - pi;
            (dyaw.to_degrees(), ex.hypot(ey) - gx.hypot(gy))
        })
        .unzip();
    Ok(PlanarStepErrors {
        yaw_deg: stats(&yaw, 2, estimate.len())?,
        chord_m: stats(&chord, 2, estimate.len())?,
    })
}

/// Segment lengths of the KITTI odometry metric, metres.
pub const KITTI_LENGTHS_M: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];
/// Frames between segment starts in the KITTI odometry metric.
pub const KITTI_STEP_FRAMES: usize = 10;

/// The result of [`kitti_segment_errors`].
#[derive(Debug, Clone, PartialEq)]
pub struct KittiErrors {
    /// Mean translational error over all segments, percent of segment length.
    pub translation_percent: f64,
    /// Mean rotational error over all segments, degrees per metre.
    pub rotation_deg_per_m: f64,
    /// Number of segments.
    pub segments: usize,
    /// Per segment length that had segments: `(length_m, translation_percent,
    /// rotation_deg_per_m, count)`.
    pub per_length: Vec<(f64, f64, f64, usize)>,
}

/// The KITTI odometry segment metric (devkit `evaluate_odometry.cpp`, methods.md §C.1): for every
/// [`KITTI_STEP_FRAMES`]-th start frame and each length `L` of [`KITTI_LENGTHS_M`], the segment
/// ends at the first frame whose reference path length from the start exceeds `L`;
/// `E = (P_first⁻¹ P_last)⁻¹ (G_first⁻¹ G_last)`, `t_err = |t_E| / L`, `r_err = angle(R_E) / L`
/// (angle from `acos` of the clamped trace, as the devkit). Errors are averaged over all segments
/// and converted with π (KISS-ICP's port uses 3.14).
///
/// # Errors
/// [`MetricsError::LengthMismatch`], [`MetricsError::TooFewPoses`] below 2 poses, and
/// [`MetricsError::TooShort`] when no segment fits.
pub fn kitti_segment_errors(estimate: &[Pose], reference: &[Pose]) -> Result<KittiErrors, MetricsError> {
    check_lengths(estimate.len(), reference.len())?;
    if reference.len() < 2 {
        return Err(MetricsError::TooFewPoses {
            needed: 2,
            got: reference.len(),
        });
    }
    let dist = cumulative_path_m(reference);
    let mut per_length = Vec::new();
    let (mut t_sum, mut r_sum, mut segments) = (0.0, 0.0, 0);
    for len in KITTI_LENGTHS_M {
        let (mut t_len, mut r_len, mut count) = (0.0, 0.0, 0);
        for first in (0..reference.len()).step_by(KITTI_STEP_FRAMES) {
            let Some(last) = (first..reference.len()).find(|&i| dist[i] > dist[first] + len) else {
                continue;
            };
            let e = (estimate[first].inverse() * estimate[last]).inverse()
                * (reference[first].inverse() * reference[last]);
            let trace = e.rotation.to_rotation_matrix().matrix().trace();
            r_len += ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos() / len;
            t_len += e.translation.vector.norm() / len;
            count += 1;
        }
        if count > 0 {
            let c = count as f64;
            per_length.push((len, 100.0 * t_len / c, (r_len / c).to_degrees(), count));
            t_sum += t_len;
            r_sum += r_len;
            segments += count;
        }
    }
    if segments == 0 {
        return Err(MetricsError::TooShort {
            path_length_m: dist.last().copied().unwrap_or(0.0),
        });
    }
    let c = segments as f64;
    Ok(KittiErrors {
        translation_percent: 100.0 * t_sum / c,
        rotation_deg_per_m: (r_sum / c).to_degrees(),
        segments,
        per_length,
    })
}

fn check_lengths(estimate: usize, reference: usize) -> Result<(), MetricsError> {
    if estimate == reference {
        Ok(())
    } else {
        Err(MetricsError::LengthMismatch { estimate, reference })
    }
}

fn stats(errors: &[f64], needed: usize, got: usize) -> Result<Statistics, MetricsError> {
    Statistics::from_errors(errors).ok_or(MetricsError::TooFewPoses { needed, got })
}

fn positions(poses: &[Pose]) -> Vec<Vector3<f64>> {
    poses.iter().map(|p| p.translation.vector).collect()
}

fn cumulative_path_m(poses: &[Pose]) -> Vec<f64> {
    let mut acc = 0.0;
    let mut out = Vec::with_capacity(poses.len());
    out.extend(poses.first().map(|_| 0.0));
    for w in poses.windows(2) {
        acc += (w[1].translation.vector - w[0].translation.vector).norm();
        out.push(acc);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, Unit};
    use proptest::prelude::*;

    fn pose(t: [f64; 3], roll: f64, pitch: f64, yaw: f64) -> Pose {
        Pose::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        )
    }

    /// A non-planar, turning reference trajectory.
    fn helix(n: usize) -> Vec<Pose> {
        (0..n)
            .map(|i| {
                let a = i as f64 * 0.2;
                pose([10.0 * a.cos(), 10.0 * a.sin(), 0.5 * a], 0.05 * a.sin(), 0.02, a)
            })
            .collect()
    }

    fn tilted(angle: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, -2.0, 0.5)), angle)
    }

    fn cloud() -> Vec<Vector3<f64>> {
        (0..12)
            .map(|i| {
                let k = i as f64;
                Vector3::new((1.3 * k).sin() * 4.0, (0.7 * k).cos() * 3.0, k * k * 0.1 - 2.0)
            })
            .collect()
    }

    #[test]
    fn statistics_match_numpy() {
        let s = Statistics::from_errors(&[4.0, 1.0, 3.0, 2.0]).expect("non-empty");
        assert_relative_eq!(s.mean, 2.5);
        assert_relative_eq!(s.median, 2.5);
        assert_relative_eq!(s.rmse, 7.5f64.sqrt());
        assert_relative_eq!(s.std, 1.25f64.sqrt());
        assert_eq!((s.min, s.max, s.count), (1.0, 4.0, 4));
        let odd = Statistics::from_errors(&[5.0, 1.0, 2.0]).expect("non-empty");
        assert_relative_eq!(odd.median, 2.0);
        assert_eq!(Statistics::from_errors(&[]), None);
    }

    #[test]
    fn umeyama_recovers_a_similarity_and_a_rigid_transform() {
        let rot = tilted(0.9);
        let t = Vector3::new(3.0, -1.0, 2.5);
        let src = cloud();
        for (with_scale, s) in [(true, 1.7), (false, 1.0)] {
            let dst: Vec<_> = src.iter().map(|x| s * (rot * x) + t).collect();
            let fit = umeyama(&src, &dst, with_scale).expect("well-posed");
            assert!(fit.rotation.angle_to(&rot) < 1e-9);
            assert_relative_eq!(fit.translation, t, epsilon = 1e-9);
            assert_relative_eq!(fit.scale, s, epsilon = 1e-9);
        }
    }

    #[test]
    fn umeyama_never_returns_a_reflection() {
        // Planar points, rotation of 179°: the out-of-plane singular direction has no preferred sign.
        let rot = tilted(179f64.to_radians());
        let planar: Vec<_> = cloud().iter().map(|p| Vector3::new(p.x, p.y, 0.0)).collect();
        let dst: Vec<_> = planar.iter().map(|x| rot * x).collect();
        let fit = umeyama(&planar, &dst, false).expect("planar is enough");
        assert!(fit.rotation.angle_to(&rot) < 1e-9);
        // Mirrored target: box corners with spreads 3 > 2 > 1 reflected in z (the smallest axis).
        // Closed form: R = rot, s = (9 + 4 - 1) / (9 + 4 + 1).
        let corners: Vec<_> = (0..8)
            .map(|i| {
                let sign = |b: usize| if i & b == 0 { -1.0 } else { 1.0 };
                Vector3::new(3.0 * sign(1), 2.0 * sign(2), sign(4))
            })
            .collect();
        let dst: Vec<_> = corners
            .iter()
            .map(|x| rot * Vector3::new(x.x, x.y, -x.z))
            .collect();
        let fit = umeyama(&corners, &dst, true).expect("well-posed");
        let r = fit.rotation.to_rotation_matrix();
        assert_relative_eq!(r.matrix().determinant(), 1.0, epsilon = 1e-12);
        assert!(fit.rotation.angle_to(&rot) < 1e-9);
        assert_relative_eq!(fit.scale, 12.0 / 14.0, epsilon = 1e-12);
    }

    #[test]
    fn umeyama_rejects_bad_input() {
        let line: Vec<_> = (0..5).map(|i| Vector3::new(1.0, 2.0, 3.0) * i as f64).collect();
        let same = vec![Vector3::new(0.1, 0.2, 0.3); 5];
        assert!(matches!(
            umeyama(&line, &line, true),
            Err(MetricsError::Degenerate(_))
        ));
        assert!(matches!(
            umeyama(&same, &line, true),
            Err(MetricsError::Degenerate(_))
        ));
        assert!(matches!(
            umeyama(&line, &same, false),
            Err(MetricsError::Degenerate(_))
        ));
        assert_eq!(
            umeyama(&line[..2], &line[..2], true),
            Err(MetricsError::TooFewPoses { needed: 3, got: 2 })
        );
        assert_eq!(
            umeyama(&line, &line[..4], true),
            Err(MetricsError::LengthMismatch {
                estimate: 5,
                reference: 4
            })
        );
    }

    #[test]
    fn ape_of_an_offset_estimate() {
        let reference = helix(40);
        let offset = pose([1.0, 2.0, 2.0], 0.0, 0.0, 0.0);
        let est: Vec<_> = reference.iter().map(|p| offset * p).collect();
        let raw = ape(&est, &reference, Alignment::None).expect("same length");
        assert_relative_eq!(raw.translation_m.min, 3.0, epsilon = 1e-12);
        assert_relative_eq!(raw.translation_m.max, 3.0, epsilon = 1e-12);
        assert_relative_eq!(raw.translation_m.rmse, 3.0, epsilon = 1e-12);
        assert!(raw.rotation_deg.max < 1e-9);
        assert_eq!(raw.alignment, None);
        // A world rotation of 10° about z: every orientation is off by exactly 10°.
        let turn = pose([5.0, -3.0, 1.0], 0.0, 0.0, 10f64.to_radians());
        let est: Vec<_> = reference.iter().map(|p| turn * p).collect();
        let raw = ape(&est, &reference, Alignment::None).expect("same length");
        assert_relative_eq!(raw.rotation_deg.min, 10.0, epsilon = 1e-9);
        assert_relative_eq!(raw.rotation_deg.max, 10.0, epsilon = 1e-9);
        let aligned = ape(&est, &reference, Alignment::Se3).expect("well-posed");
        assert!(aligned.translation_m.max < 1e-9);
        assert!(aligned.rotation_deg.max < 1e-6);
        assert_eq!(
            ape(&est[1..], &reference, Alignment::None),
            Err(MetricsError::LengthMismatch {
                estimate: 39,
                reference: 40
            })
        );
    }

    #[test]
    fn ape_of_a_half_scale_estimate_needs_sim3() {
        let reference = helix(40);
        let est: Vec<_> = reference
            .iter()
            .map(|p| Pose::from_parts((0.5 * p.translation.vector).into(), p.rotation))
            .collect();
        let se3 = ape(&est, &reference, Alignment::Se3).expect("well-posed");
        assert!(se3.translation_m.rmse > 1.0);
        let sim3 = ape(&est, &reference, Alignment::Sim3).expect("well-posed");
        assert!(sim3.translation_m.max < 1e-9);
        assert!(sim3.rotation_deg.max < 1e-6);
        assert_relative_eq!(sim3.alignment.expect("aligned").scale, 2.0, epsilon = 1e-9);
    }

    /// Chains `steps` from the identity.
    fn chain(steps: impl Iterator<Item = Pose>) -> Vec<Pose> {
        let mut out = vec![Pose::identity()];
        for s in steps {
            let last = out[out.len() - 1];
            out.push(last * s);
        }
        out
    }

    #[test]
    fn rpe_of_known_per_step_biases() {
        let yaw = |i: usize| 0.1 * (i as f64 * 0.5).sin();
        let reference = chain((0..30).map(|i| pose([1.0, 0.0, 0.0], 0.0, 0.0, yaw(i))));
        let longer = chain((0..30).map(|i| pose([1.1, 0.0, 0.0], 0.0, 0.0, yaw(i))));
        let r = rpe(&longer, &reference, Delta::Frames(1)).expect("pairs");
        assert_eq!(r.pairs, 30);
        assert_relative_eq!(r.translation_m.min, 0.1, epsilon = 1e-9);
        assert_relative_eq!(r.translation_m.max, 0.1, epsilon = 1e-9);
        assert!(r.rotation_deg.max < 1e-9);
        let bias = 1f64.to_radians();
        let turning = chain((0..30).map(|i| pose([1.0, 0.0, 0.0], 0.0, 0.0, yaw(i) + bias)));
        let r = rpe(&turning, &reference, Delta::Frames(1)).expect("pairs");
        assert_relative_eq!(r.rotation_deg.min, 1.0, epsilon = 1e-9);
        assert_relative_eq!(r.rotation_deg.max, 1.0, epsilon = 1e-9);
        assert!(r.translation_m.max < 1e-9);
        assert!(matches!(
            rpe(&reference, &reference, Delta::Frames(0)),
            Err(MetricsError::InvalidDelta(_))
        ));
        assert_eq!(
            rpe(&reference, &reference, Delta::Frames(31)),
            Err(MetricsError::TooFewPoses { needed: 32, got: 31 })
        );
    }

    #[test]
    fn rpe_metres_picks_the_first_frame_past_the_distance() {
        // Reference 1 m apart on a line, estimate 2 m apart: |t(E)| = j − i.
        let line = |k: f64| (0..20).map(move |i| pose([k * i as f64, 0.0, 0.0], 0.0, 0.0, 0.0));
        let (reference, est): (Vec<_>, Vec<_>) = (line(1.0).collect(), line(2.0).collect());
        let delta = |distance_m, tolerance| Delta::Metres {
            distance_m,
            tolerance,
        };
        let r = rpe(&est, &reference, delta(5.0, 0.1)).expect("pairs");
        assert_eq!(r.pairs, 15);
        assert_relative_eq!(r.translation_m.min, 5.0, epsilon = 1e-12);
        assert_relative_eq!(r.translation_m.max, 5.0, epsilon = 1e-12);
        // 4.5 m: the first frame past it is 5 m away, outside 10 % but inside 15 %.
        assert_eq!(rpe(&est, &reference, delta(4.5, 0.1)), Err(MetricsError::NoPairs));
        let r = rpe(&est, &reference, delta(4.5, 0.15)).expect("pairs");
        assert_eq!(r.pairs, 15);
        assert_relative_eq!(r.translation_m.mean, 5.0, epsilon = 1e-12);
        assert!(matches!(
            rpe(&est, &reference, delta(-1.0, 0.1)),
            Err(MetricsError::InvalidDelta(_))
        ));
    }

    #[test]
    fn kitti_segments_on_a_straight_line() {
        // Frames 1 m apart along z; `k` scales the positions, `roll` turns about z per frame.
        let line = |k: f64, roll: f64, n: usize| -> Vec<Pose> {
            (0..=n)
                .map(|i| pose([0.0, 0.0, k * i as f64], 0.0, 0.0, roll * i as f64))
                .collect()
        };
        let reference = line(1.0, 0.0, 1000);
        // The devkit ends a segment at the first frame *beyond* L, here L + 1 m away, and divides
        // by L. Starts 0, 10, … with first + L + 1 ≤ 1000.
        let scaled = kitti_segment_errors(&line(1.01, 0.0, 1000), &reference).expect("long");
        let rolled = kitti_segment_errors(&line(1.0, 0.01f64.to_radians(), 1000), &reference);
        let rolled = rolled.expect("long");
        assert_eq!(scaled.per_length.len(), 8);
        let (mut sum, mut total) = (0.0, 0);
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "segment lengths of 100 to 800 m, whole and positive"
        )]
        for (&(len, t, r, count), &(_, t_rolled, r_rolled, _)) in
            scaled.per_length.iter().zip(&rolled.per_length)
        {
            let ratio = (len + 1.0) / len;
            assert_eq!(count, (999 - len as usize) / 10 + 1);
            assert_relative_eq!(t, ratio, max_relative = 1e-9); // 1 % of L + 1 m
            assert_relative_eq!(r_rolled, 0.01 * ratio, max_relative = 1e-9); // 0.01° per metre
            assert!(r.abs() < 1e-9 && t_rolled.abs() < 1e-9);
            sum += t * count as f64;
            total += count;
        }
        assert_eq!(scaled.segments, total);
        assert_relative_eq!(scaled.translation_percent, sum / total as f64, epsilon = 1e-9);
        assert!((scaled.translation_percent - 1.0).abs() < 0.01);
        assert!(scaled.rotation_deg_per_m.abs() < 1e-9);
        let short = line(1.0, 0.0, 50);
        assert_eq!(
            kitti_segment_errors(&short, &short),
            Err(MetricsError::TooShort { path_length_m: 50.0 })
        );
    }

    #[test]
    fn planar_step_errors_read_the_heading_change_and_chord_and_wrap_the_yaw() {
        // ISO axes (x forward, z up): steps of 1 m turning left by 0.5°; the estimate turns by
        // 0.7° and drives 1.1 m. Pitch and roll of the estimate do not count.
        let step =
            |len: f64, yaw_deg: f64, pitch: f64| pose([len, 0.0, 0.0], 0.0, pitch, yaw_deg.to_radians());
        let chain = |s: Pose, n: usize| -> Vec<Pose> {
            let mut p = pose([3.0, 4.0, 1.0], 0.0, 0.0, 2.0);
            (0..n)
                .map(|_| {
                    let out = p;
                    p *= s;
                    out
                })
                .collect()
        };
        let truth = chain(step(1.0, 0.5, 0.0), 12);
        let est = chain(step(1.1, 0.7, 0.01), 12);
        let e = planar_step_errors(&est, &truth, crate::AxisConvention::Iso8855).expect("two poses or more");
        assert_eq!(e.yaw_deg.count, 11);
        assert_relative_eq!(e.yaw_deg.rmse, 0.2, max_relative = 1e-9);
        assert_relative_eq!(e.chord_m.mean, 0.1, max_relative = 1e-9);
        let same =
            planar_step_errors(&truth, &truth, crate::AxisConvention::Iso8855).expect("two poses or more");
        assert!(same.yaw_deg.rmse < 1e-12 && same.chord_m.rmse < 1e-12);
        // A U-turn step estimated as −179.9° where the truth says +179.9°: 0.2° apart, not 359.8°.
        let a = chain(step(1.0, 179.9, 0.0), 2);
        let b = chain(step(1.0, -179.9, 0.0), 2);
        assert_relative_eq!(
            planar_step_errors(&a, &b, crate::AxisConvention::Iso8855)
                .expect("two poses or more")
                .yaw_deg
                .rmse,
            0.2,
            max_relative = 1e-6
        );
        assert!(matches!(
            planar_step_errors(&truth[..3], &truth, crate::AxisConvention::Iso8855),
            Err(MetricsError::LengthMismatch { .. })
        ));
        assert!(planar_step_errors(&truth[..1], &truth[..1], crate::AxisConvention::Iso8855).is_err());
    }

    proptest! {
        #[test]
        fn se3_alignment_removes_any_rigid_transform(
            angles in prop::array::uniform3(-3.1f64..3.1),
            t in prop::array::uniform3(-100.0f64..100.0),
        ) {
            let transform = pose(t, angles[0], angles[1], angles[2]);
            let reference = helix(30);
            let est: Vec<_> = reference.iter().map(|p| transform * p).collect();
            let r = ape(&est, &reference, Alignment::Se3).expect("well-posed");
            prop_assert!(r.translation_m.rmse < 1e-6);
            prop_assert!(r.rotation_deg.rmse < 1e-6);
        }
    }
}
