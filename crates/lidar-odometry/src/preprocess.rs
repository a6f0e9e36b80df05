//! Range crop and voxel downsampling.

use rustc_hash::FxHashMap;

use crate::Point;

/// The voxel index of a point for a voxel size.
#[must_use]
#[inline]
pub fn voxel_key(p: &Point, inv_voxel_size: f64) -> [i32; 3] {
    // Saturating float→int casts: points are range-cropped, so the values are small.
    #[allow(clippy::cast_possible_truncation)]
    [
        (p.x * inv_voxel_size).floor() as i32,
        (p.y * inv_voxel_size).floor() as i32,
        (p.z * inv_voxel_size).floor() as i32,
    ]
}

/// Keeps the points with `min_range_m < |p| < max_range_m`, in order.
#[must_use]
pub fn crop(points: &[Point], min_range_m: f64, max_range_m: f64) -> Vec<Point> {
    let (lo, hi) = (min_range_m * min_range_m, max_range_m * max_range_m);
    points
        .iter()
        .filter(|p| {
            let r = p.norm_squared();
            r > lo && r < hi
        })
        .copied()
        .collect()
}

/// Keeps one point per voxel of size `voxel_size_m`: the one nearest the voxel's centre, in the
/// order the voxels are first met.
///
/// KISS-ICP keeps the first point met, and its output order is its hash map's; a scan ordered by
/// ring would then keep the same rings everywhere. The point nearest the centre is deterministic
/// and picks no ring over another.
#[must_use]
pub fn voxel_downsample(points: &[Point], voxel_size_m: f64) -> Vec<Point> {
    let inv = 1.0 / voxel_size_m;
    let mut best: FxHashMap<[i32; 3], (usize, f64)> =
        FxHashMap::with_capacity_and_hasher(points.len() / 2, Default::default());
    let mut order = Vec::with_capacity(points.len() / 2);
    for (i, p) in points.iter().enumerate() {
        let key = voxel_key(p, inv);
        let centre = Point::new(
            (f64::from(key[0]) + 0.5) * voxel_size_m,
            (f64::from(key[1]) + 0.5) * voxel_size_m,
            (f64::from(key[2]) + 0.5) * voxel_size_m,
        );
        let d = (p - centre).norm_squared();
        match best.entry(key) {
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert((i, d));
                order.push(key);
            }
            std::collections::hash_map::Entry::Occupied(mut e) => {
                if d < e.get().1 {
                    e.insert((i, d));
                }
            }
        }
    }
    order.iter().map(|k| points[best[k].0]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_keeps_the_point_nearest_the_centre() {
        let pts = [
            Point::new(0.1, 0.1, 0.1),
            Point::new(0.6, 0.4, 0.5),
            Point::new(1.1, 0.0, 0.0),
            Point::new(-0.1, 0.0, 0.0),
        ];
        let ds = voxel_downsample(&pts, 1.0);
        assert_eq!(ds, vec![pts[1], pts[2], pts[3]]);
        assert_eq!(crop(&pts, 0.5, 1.05), vec![pts[1]]);
    }
}
