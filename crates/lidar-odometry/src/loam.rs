//! The LOAM-style feature variant (A-LOAM, methods.md §A): edge and plane features per ring,
//! matched against an edge map and a plane map by point-to-line and point-to-plane residuals.
//!
//! Feature extraction follows A-LOAM's `scanRegistration`: per ring (in firing order), the
//! curvature `c_i = |Σ_{j=-5..5, j≠0} p_{i+j} − 10 p_i|²`; each ring in 6 sub-regions; up to 20
//! points with `c > 0.1` are edges, the rest (with `c < 0.1` picked first) are plane points;
//! neighbours of a pick are suppressed until a gap of more than √0.05 m. Registration follows
//! `laserMapping`: 5 nearest map points (the 5th within 1 m); a line where the largest
//! eigenvalue exceeds 3× the middle one; a plane where all 5 lie within 0.2 m of it; Huber 0.1.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Matrix6, SymmetricEigen, Translation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;
use spatial::Pose;

use crate::Point;
use crate::registration::{Degeneracy, Registration, degeneracy};

/// Edge and plane features of one sweep (sensor frame).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Features {
    /// Points on sharp edges (A-LOAM's "less sharp" set).
    pub edges: Vec<Point>,
    /// Points on smooth surfaces (A-LOAM's "less flat" set, before downsampling).
    pub planes: Vec<Point>,
}

/// The ring of a point from its elevation, by A-LOAM's formulas for 16-, 32- and 64-beam
/// Velodynes (x forward, y left, z up); `None` outside the sensor's beams.
#[must_use]
pub fn ring_from_elevation(p: &Point, beams: u16) -> Option<u16> {
    let angle = p.z.atan2(p.x.hypot(p.y)).to_degrees();
    let ring = match beams {
        16 => ((angle + 15.0) / 2.0 + 0.5).floor(),
        32 => ((angle + 92.0 / 3.0) * 3.0 / 4.0).floor(),
        64 => {
            if !(-24.33..=2.0).contains(&angle) {
                return None;
            }
            if angle >= -8.83 {
                ((2.0 - angle) * 3.0 + 0.5).floor()
            } else {
                32.0 + ((-8.83 - angle) * 2.0 + 0.5).floor()
            }
        }
        _ => return None,
    };
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "range-checked below"
    )]
    (ring >= 0.0 && ring < f64::from(beams.min(51))).then_some(ring as u16)
}

/// Extracts features from points grouped by `rings[i]`. Within a ring, points are taken in
/// azimuth order (clockwise from the front, as a Velodyne fires), whatever the input order.
#[must_use]
pub fn extract_features(points: &[Point], rings: &[u16]) -> Features {
    let max_ring = rings.iter().copied().max().map_or(0, usize::from);
    let mut by_ring: Vec<Vec<usize>> = vec![Vec::new(); max_ring + 1];
    for (i, &r) in rings.iter().enumerate() {
        by_ring[usize::from(r)].push(i);
    }
    let per_ring: Vec<Features> = by_ring
        .par_iter_mut()
        .map(|idx| {
            idx.sort_by(|&a, &b| {
                let az = |p: &Point| -p.y.atan2(p.x);
                az(&points[a]).total_cmp(&az(&points[b])).then(a.cmp(&b))
            });
            ring_features(&idx.iter().map(|&i| points[i]).collect::<Vec<_>>())
        })
        .collect();
    let mut out = Features::default();
    for f in per_ring {
        out.edges.extend(f.edges);
        out.planes.extend(f.planes);
    }
    out
}

fn ring_features(ring: &[Point]) -> Features {
    let n = ring.len();
    let mut out = Features::default();
    if n < 11 + 6 {
        return out;
    }
    let curvature: Vec<f64> = (0..n)
        .map(|i| {
            if i < 5 || i + 5 >= n {
                return f64::NAN;
            }
            let around: Point = ring[i - 5..=i + 5].iter().sum();
            (around - 11.0 * ring[i]).norm_squared()
        })
        .collect();
    let mut picked = vec![false; n];
    let mut label = vec![0i8; n]; // 1 edge, -1 flat
    let (start, end) = (5, n - 6);
    for region in 0..6 {
        let sp = start + (end - start) * region / 6;
        let ep = start + (end - start) * (region + 1) / 6;
        if ep <= sp {
            continue;
        }
        let mut order: Vec<usize> = (sp..ep).collect();
        order.sort_by(|&a, &b| curvature[a].total_cmp(&curvature[b]).then(a.cmp(&b)));
        let mut edges = 0;
        for &i in order.iter().rev() {
            if edges >= 20 {
                break;
            }
            if !picked[i] && curvature[i] > 0.1 {
                edges += 1;
                label[i] = 1;
                suppress(ring, &mut picked, i);
            }
        }
        let mut flats = 0;
        for &i in &order {
            if flats >= 4 {
                break;
            }
            if !picked[i] && curvature[i] < 0.1 {
                flats += 1;
                label[i] = -1;
                suppress(ring, &mut picked, i);
            }
        }
        for i in sp..ep {
            match label[i] {
                1 => out.edges.push(ring[i]),
                _ => out.planes.push(ring[i]),
            }
        }
    }
    out
}

/// Marks a pick and its neighbours up to 5 each way, stopping at a gap wider than √0.05 m.
fn suppress(ring: &[Point], picked: &mut [bool], i: usize) {
    picked[i] = true;
    for j in (i + 1)..=(i + 5).min(ring.len() - 1) {
        if (ring[j] - ring[j - 1]).norm_squared() > 0.05 {
            break;
        }
        picked[j] = true;
    }
    for j in (i.saturating_sub(5)..i).rev() {
        if (ring[j + 1] - ring[j]).norm_squared() > 0.05 {
            break;
        }
        picked[j] = true;
    }
}

/// A kd-tree over map feature points (rebuilt per sweep from the local map, as A-LOAM does).
pub struct FeatureTree {
    points: Vec<[f64; 3]>,
    tree: Option<ImmutableKdTree<f64, 3>>,
}

impl FeatureTree {
    /// Builds the tree.
    #[must_use]
    pub fn new(points: &[Point]) -> Self {
        let points: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        let tree = (points.len() >= 5)
            .then(|| ImmutableKdTree::new_from_slice(&points).ok())
            .flatten();
        Self { points, tree }
    }

    fn five_nearest(&self, q: &Point) -> Option<[Point; 5]> {
        let tree = self.tree.as_ref()?;
        let k = NonZero::new(5)?;
        let found = tree
            .query(&[q.x, q.y, q.z])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute();
        if found.len() < 5 || found[4].distance >= 1.0 {
            return None;
        }
        let mut out = [Point::zeros(); 5];
        for (o, r) in out.iter_mut().zip(&found) {
            let p = self.points[r.item as usize];
            *o = Point::new(p[0], p[1], p[2]);
        }
        Some(out)
    }
}

fn mean_and_cov(pts: &[Point; 5]) -> (Point, Matrix3<f64>) {
    let c = pts.iter().sum::<Point>() / 5.0;
    let mut cov = Matrix3::zeros();
    for p in pts {
        let d = p - c;
        cov += d * d.transpose();
    }
    (c, cov / 5.0)
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Scan-to-map registration of features (A-LOAM's `laserMapping`), starting from `guess`.
#[must_use]
pub fn register_features(
    features: &Features,
    edge_map: &FeatureTree,
    plane_map: &FeatureTree,
    guess: &Pose,
    max_iterations: usize,
    convergence: f64,
) -> Registration {
    const HUBER: f64 = 0.1;
    let huber = |r: f64| if r.abs() <= HUBER { 1.0 } else { HUBER / r.abs() };
    let mut pose = *guess;
    let mut result = Registration {
        map_from_sensor: pose,
        iterations: 0,
        converged: false,
        correspondences: 0,
        degeneracy: Degeneracy::default(),
    };
    for it in 0..max_iterations {
        type Acc = (Matrix6<f64>, Vector6<f64>, Matrix6<f64>, usize, usize);
        let zero = || -> Acc { (Matrix6::zeros(), Vector6::zeros(), Matrix6::zeros(), 0, 0) };
        let add = |a: Acc, b: Acc| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3, a.4 + b.4);
        let edges = features.edges.par_iter().fold(zero, |mut acc, p| {
            let s = (pose * nalgebra::Point3::from(*p)).coords;
            let Some(nn) = edge_map.five_nearest(&s) else {
                return acc;
            };
            let (c, cov) = mean_and_cov(&nn);
            let eig = SymmetricEigen::new(cov);
            let mut idx = [0, 1, 2];
            idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
            if eig.eigenvalues[idx[2]] <= 3.0 * eig.eigenvalues[idx[1]] {
                return acc;
            }
            let e: Vector3<f64> = eig.eigenvectors.column(idx[2]).into_owned();
            let proj = Matrix3::identity() - e * e.transpose();
            let r = proj * (s - c);
            let w = huber(r.norm());
            let mut j = nalgebra::Matrix3x6::zeros();
            j.fixed_view_mut::<3, 3>(0, 0).copy_from(&proj);
            j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-proj * skew(&s)));
            acc.0 += w * j.transpose() * j;
            acc.1 += w * j.transpose() * r;
            acc.3 += 1;
            acc
        });
        let planes = features.planes.par_iter().fold(zero, |mut acc, p| {
            let s = (pose * nalgebra::Point3::from(*p)).coords;
            let Some(nn) = plane_map.five_nearest(&s) else {
                return acc;
            };
            let (c, cov) = mean_and_cov(&nn);
            let eig = SymmetricEigen::new(cov);
            let (imin, _) = eig.eigenvalues.argmin();
            let n: Vector3<f64> = eig.eigenvectors.column(imin).into_owned();
            if nn.iter().any(|q| n.dot(&(q - c)).abs() > 0.2) {
                return acc;
            }
            let r = n.dot(&(s - c));
            let sxn = s.cross(&n);
            let j = Vector6::new(n.x, n.y, n.z, sxn.x, sxn.y, sxn.z);
            let w = huber(r);
            acc.0 += w * j * j.transpose();
            acc.1 += w * j * r;
            acc.2 += j * j.transpose();
            acc.3 += 1;
            acc.4 += 1;
            acc
        });
        let sys = add(edges.reduce(zero, add), planes.reduce(zero, add));
        result.iterations = it + 1;
        result.correspondences = sys.3;
        result.degeneracy = degeneracy(&sys.2, sys.4);
        if sys.3 < 10 {
            break;
        }
        let Some(chol) = sys.0.cholesky() else { break };
        let dx = -chol.solve(&sys.1);
        let step = Pose::from_parts(
            Translation3::new(dx[0], dx[1], dx[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(dx[3], dx[4], dx[5])),
        );
        pose = step * pose;
        if dx.norm() < convergence {
            result.converged = true;
            break;
        }
    }
    result.map_from_sensor = pose;
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rings_follow_a_loam_formulas() {
        let at = |deg: f64| Point::new(deg.to_radians().cos(), 0.0, deg.to_radians().sin());
        assert_eq!(ring_from_elevation(&at(-15.0), 16), Some(0));
        assert_eq!(ring_from_elevation(&at(15.0), 16), Some(15));
        assert_eq!(ring_from_elevation(&at(2.0), 64), Some(0));
        assert_eq!(ring_from_elevation(&at(-15.0), 64), Some(44));
        // A-LOAM drops HDL-64 rings above 50.
        assert_eq!(ring_from_elevation(&at(-24.0), 64), None);
        assert_eq!(ring_from_elevation(&at(3.0), 64), None);
    }

    #[test]
    fn a_corner_is_an_edge_and_a_wall_is_a_plane() {
        // One ring sweeping across two walls meeting at a right angle (x = 5 and y = 5).
        let mut ring = Vec::new();
        for i in 0..200 {
            let az = (f64::from(i) * 0.45).to_radians(); // 0..90°
            let d = Vector3::new(az.cos(), az.sin(), 0.0);
            let t = (5.0 / d.x.max(1e-9)).min(5.0 / d.y.max(1e-9));
            ring.push(d * t);
        }
        let f = ring_features(&ring);
        assert!(!f.edges.is_empty());
        assert!(
            f.edges
                .iter()
                .any(|p| (p - Point::new(5.0, 5.0, 0.0)).norm() < 0.3),
            "{:?}",
            f.edges
        );
        assert!(
            f.edges
                .iter()
                .all(|p| (p - Point::new(5.0, 5.0, 0.0)).norm() < 1.5)
        );
        assert!(f.planes.len() > 150);
    }
}
