//! The local map: a voxel hash with bounded points per voxel and per-voxel normals.

use nalgebra::{Matrix3, SymmetricEigen};
use rayon::prelude::*;
use rustc_hash::FxHashMap;

use crate::Point;
use crate::preprocess::voxel_key;

#[derive(Debug, Clone)]
struct Voxel {
    points: Vec<Point>,
    /// Unit normal when the voxel's points are planar.
    normal: Option<Point>,
    dirty: bool,
}

/// The nearest map point to a query, with the normal of its voxel where planar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    /// The map point.
    pub point: Point,
    /// Its voxel's plane normal, if the voxel is planar.
    pub normal: Option<Point>,
}

/// Voxel hash map of points (KISS-ICP's `VoxelHashMap`, methods.md §B.5) with a plane normal
/// per voxel estimated from its points.
#[derive(Debug, Clone)]
pub struct VoxelMap {
    voxel_size_m: f64,
    inv_voxel_size: f64,
    max_points_per_voxel: usize,
    min_spacing_sq: f64,
    voxels: FxHashMap<[i32; 3], Voxel>,
    /// `offsets[r - 1]`: neighbour offsets within r voxels, nearest first.
    offsets: Vec<Vec<[i32; 3]>>,
    /// Whether to estimate per-voxel normals on update.
    normals: bool,
}

/// Largest neighbourhood searched, in voxels each way (1: the 27 voxels around the query, as
/// KISS-ICP; larger radii are handled by the coarse-map stage, not a wider search here).
const MAX_RING: i32 = 1;

/// Neighbour offsets within `ring` voxels, nearest first (own voxel first).
fn neighbour_offsets(ring: i32) -> Vec<[i32; 3]> {
    #[expect(
        clippy::cast_sign_loss,
        reason = "ring ≥ 1 at every call, so (2·ring + 1)³ is positive"
    )]
    let mut out = Vec::with_capacity(((2 * ring + 1).pow(3)) as usize);
    for dx in -ring..=ring {
        for dy in -ring..=ring {
            for dz in -ring..=ring {
                out.push([dx, dy, dz]);
            }
        }
    }
    out.sort_by_key(|o| (o[0] * o[0] + o[1] * o[1] + o[2] * o[2], *o));
    out
}

impl VoxelMap {
    /// An empty map. A new point is rejected when its voxel is full or a stored point is closer
    /// than `sqrt(v² / N_max)` (KISS-ICP's map resolution).
    #[must_use]
    pub fn new(voxel_size_m: f64, max_points_per_voxel: usize) -> Self {
        Self {
            voxel_size_m,
            inv_voxel_size: 1.0 / voxel_size_m,
            max_points_per_voxel,
            min_spacing_sq: voxel_size_m * voxel_size_m / max_points_per_voxel as f64,
            voxels: FxHashMap::default(),
            offsets: (1..=MAX_RING).map(neighbour_offsets).collect(),
            normals: true,
        }
    }

    /// A map that only stores points (no normals), e.g. for LOAM feature maps.
    #[must_use]
    pub fn points_only(voxel_size_m: f64, max_points_per_voxel: usize) -> Self {
        Self {
            normals: false,
            ..Self::new(voxel_size_m, max_points_per_voxel)
        }
    }

    /// All stored points, in a deterministic order (sorted by voxel).
    #[must_use]
    pub fn points(&self) -> Vec<Point> {
        let mut keys: Vec<&[i32; 3]> = self.voxels.keys().collect();
        keys.sort_unstable();
        keys.iter()
            .flat_map(|k| self.voxels[*k].points.iter().copied())
            .collect()
    }

    /// Whether the map holds no points.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.voxels.is_empty()
    }

    /// Number of occupied voxels.
    #[must_use]
    pub fn voxel_count(&self) -> usize {
        self.voxels.len()
    }

    /// Number of stored points.
    #[must_use]
    pub fn point_count(&self) -> usize {
        self.voxels.values().map(|v| v.points.len()).sum()
    }

    /// Adds points (map frame), drops voxels whose first point is `max_distance_m` or more from
    /// `origin`, and refreshes the normals of changed voxels.
    pub fn update(&mut self, points: &[Point], origin: &Point, max_distance_m: f64) {
        for p in points {
            let key = voxel_key(p, self.inv_voxel_size);
            let voxel = self.voxels.entry(key).or_insert_with(|| Voxel {
                points: Vec::with_capacity(self.max_points_per_voxel),
                normal: None,
                dirty: true,
            });
            if voxel.points.len() < self.max_points_per_voxel
                && voxel
                    .points
                    .iter()
                    .all(|q| (q - p).norm_squared() >= self.min_spacing_sq)
            {
                voxel.points.push(*p);
                voxel.dirty = true;
            }
        }
        let max_sq = max_distance_m * max_distance_m;
        self.voxels
            .retain(|_, v| (v.points[0] - origin).norm_squared() < max_sq);
        if !self.normals {
            return;
        }
        let dirty: Vec<[i32; 3]> = self
            .voxels
            .iter()
            .filter(|(_, v)| v.dirty)
            .map(|(k, _)| *k)
            .collect();
        let normals: Vec<Option<Point>> = dirty.par_iter().map(|k| self.neighbourhood_normal(k)).collect();
        for (k, n) in dirty.iter().zip(normals) {
            if let Some(v) = self.voxels.get_mut(k) {
                v.normal = n;
                v.dirty = false;
            }
        }
    }

    /// The plane normal at a voxel from the points of its 27-voxel neighbourhood within one voxel
    /// size of the voxel's mean (a single voxel holds too few points after one sweep).
    fn neighbourhood_normal(&self, key: &[i32; 3]) -> Option<Point> {
        let own = self.voxels.get(key)?;
        let centre = own.points.iter().sum::<Point>() / own.points.len() as f64;
        let r_sq = self.voxel_size_m * self.voxel_size_m;
        let mut pts: Vec<Point> = Vec::with_capacity(64);
        for off in &self.offsets[0] {
            if let Some(v) = self
                .voxels
                .get(&[key[0] + off[0], key[1] + off[1], key[2] + off[2]])
            {
                pts.extend(v.points.iter().filter(|p| (*p - centre).norm_squared() <= r_sq));
            }
        }
        plane_normal(&pts, self.voxel_size_m)
    }

    /// The nearest stored point within `max_distance_m` of `query`. The search covers the
    /// voxels around the query (27, as KISS-ICP), nearest voxel first; whole
    /// voxels farther than the best candidate are skipped.
    #[must_use]
    pub fn nearest(&self, query: &Point, max_distance_m: f64) -> Option<Neighbour> {
        let mut cache = None;
        self.nearest_cached(query, max_distance_m, &mut cache)
    }

    /// [`Self::nearest`], remembering in `cache` the occupied voxels around the query's voxel:
    /// while a query stays in the same voxel (the iterations of one registration move a point
    /// by centimetres) the hash lookups are not repeated. The map must not change while a cache
    /// is in use (the borrow enforces it).
    pub fn nearest_cached<'m>(
        &'m self,
        query: &Point,
        max_distance_m: f64,
        cache: &mut Option<Candidates<'m>>,
    ) -> Option<Neighbour> {
        let key = voxel_key(query, self.inv_voxel_size);
        if cache.as_ref().is_none_or(|c| c.key != key) {
            let voxels = self.offsets[(MAX_RING - 1) as usize]
                .iter()
                .filter_map(|off| {
                    self.voxels
                        .get(&[key[0] + off[0], key[1] + off[1], key[2] + off[2]])
                        .map(|v| (*off, v))
                })
                .collect();
            *cache = Some(Candidates { key, voxels });
        }
        let candidates = cache.as_ref()?;
        let v = self.voxel_size_m;
        // Position of the query inside its voxel, for pruning whole neighbour voxels.
        let local = [
            query.x - f64::from(key[0]) * v,
            query.y - f64::from(key[1]) * v,
            query.z - f64::from(key[2]) * v,
        ];
        let mut best_sq = max_distance_m * max_distance_m;
        let mut best: Option<(&Voxel, usize)> = None;
        for (off, voxel) in &candidates.voxels {
            // Squared distance from the query to the neighbour voxel's box.
            let mut gap_sq = 0.0;
            for a in 0..3 {
                let g = match off[a] {
                    0 => 0.0,
                    o if o < 0 => local[a] + f64::from(-o - 1) * v,
                    o => f64::from(o) * v - local[a],
                };
                gap_sq += g * g;
            }
            if gap_sq >= best_sq {
                continue;
            }
            for (i, p) in voxel.points.iter().enumerate() {
                let d = (p - query).norm_squared();
                if d < best_sq {
                    best_sq = d;
                    best = Some((voxel, i));
                }
            }
        }
        best.map(|(voxel, i)| Neighbour {
            point: voxel.points[i],
            normal: voxel.normal,
        })
    }
}

/// The occupied voxels around one voxel, nearest first (see [`VoxelMap::nearest_cached`]).
#[derive(Debug, Clone)]
pub struct Candidates<'m> {
    key: [i32; 3],
    voxels: Vec<([i32; 3], &'m Voxel)>,
}

/// The unit normal of a neighbourhood's points when they are planar: at least 6 points, the smallest
/// covariance eigenvalue below a tenth of the middle one, and spread over at least a fifth of the
/// voxel in the plane (so a line of points is not taken for a plane).
fn plane_normal(points: &[Point], voxel_size_m: f64) -> Option<Point> {
    if points.len() < 6 {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().sum::<Point>() / n;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        cov += d * d.transpose();
    }
    cov /= n;
    let eig = SymmetricEigen::new(cov);
    let mut idx = [0, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (l0, l1) = (eig.eigenvalues[idx[0]], eig.eigenvalues[idx[1]]);
    let min_spread = 0.2 * voxel_size_m;
    (l0 < 0.1 * l1 && l1 > min_spread * min_spread / 12.0)
        .then(|| eig.eigenvectors.column(idx[0]).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbour_order_starts_with_own_voxel() {
        let n = neighbour_offsets(1);
        assert_eq!(n.len(), 27);
        assert_eq!(n[0], [0, 0, 0]);
        assert_eq!(
            n[1..7]
                .iter()
                .filter(|o| o.iter().map(|c| c.abs()).sum::<i32>() == 1)
                .count(),
            6
        );
        assert_eq!(neighbour_offsets(3).len(), 343);
    }

    #[test]
    fn nearest_matches_brute_force() {
        let mut map = VoxelMap::new(1.0, 20);
        let pts: Vec<Point> = (0..400)
            .map(|i| {
                let f = f64::from(i);
                Point::new(
                    (f * 0.37).sin() * 4.0,
                    (f * 0.91).cos() * 4.0,
                    (f * 0.13).sin() * 2.0,
                )
            })
            .collect();
        map.update(&pts, &Point::zeros(), 100.0);
        let stored: Vec<Point> = map
            .voxels
            .values()
            .flat_map(|v| v.points.iter().copied())
            .collect();
        for i in 0..200 {
            let f = f64::from(i);
            let q = Point::new(
                (f * 1.7).sin() * 4.5,
                (f * 0.3).cos() * 4.5,
                (f * 0.77).sin() * 2.5,
            );
            for radius in [0.3, 1.0, 2.5] {
                let brute = stored
                    .iter()
                    .map(|p| (p, (p - q).norm()))
                    .filter(|(_, d)| *d < radius)
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(p, _)| *p);
                assert_eq!(
                    map.nearest(&q, radius).map(|n| n.point),
                    brute,
                    "query {q:?} radius {radius}"
                );
            }
        }
    }

    #[test]
    fn nearest_searches_neighbour_voxels_and_respects_the_radius() {
        let mut map = VoxelMap::new(1.0, 20);
        map.update(
            &[Point::new(1.05, 0.5, 0.5), Point::new(3.5, 0.5, 0.5)],
            &Point::zeros(),
            100.0,
        );
        let q = Point::new(0.95, 0.5, 0.5);
        assert_eq!(
            map.nearest(&q, 1.0).map(|n| n.point),
            Some(Point::new(1.05, 0.5, 0.5))
        );
        assert_eq!(map.nearest(&q, 0.05), None);
        assert_eq!(
            map.nearest(&Point::new(3.4, 0.5, 0.5), 1.0).map(|n| n.point),
            Some(Point::new(3.5, 0.5, 0.5))
        );
        // Far voxels are dropped.
        map.update(&[], &Point::new(100.0, 0.0, 0.0), 50.0);
        assert!(map.is_empty());
    }

    #[test]
    fn planar_voxels_get_normals() {
        let mut map = VoxelMap::new(1.0, 20);
        let plane: Vec<Point> = (0..16)
            .map(|i| Point::new(0.1 + 0.25 * f64::from(i % 4), 0.1 + 0.25 * f64::from(i / 4), 0.5))
            .collect();
        map.update(&plane, &Point::zeros(), 100.0);
        let n = map
            .nearest(&Point::new(0.4, 0.4, 0.6), 1.0)
            .and_then(|n| n.normal)
            .expect("planar");
        assert!((n.z.abs() - 1.0).abs() < 1e-9);
        let line: Vec<Point> = (0..5)
            .map(|i| Point::new(0.05 + 0.23 * f64::from(i), 2.5, 0.5))
            .collect();
        let mut map = VoxelMap::new(1.0, 20);
        map.update(&line, &Point::zeros(), 100.0);
        assert_eq!(
            map.nearest(&Point::new(0.5, 2.5, 0.5), 1.0)
                .and_then(|n| n.normal),
            None
        );
    }
}
