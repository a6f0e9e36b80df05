//! Range crop and voxel downsampling.

use rustc_hash::FxHashMap;

use crate::Point;

/// The voxel index of a point for a voxel size.
#[must_use]
#[inline]
pub fn voxel_key(p: &Point, inv_voxel_size: f64) -> [i32; 3] {
    [
        floor_i32(p.x * inv_voxel_size),
        floor_i32(p.y * inv_voxel_size),
        floor_i32(p.z * inv_voxel_size),
    ]
}

/// `x.floor() as i32` without the libm call that `f64::floor` compiles to on baseline x86-64
/// (no SSE4.1 `roundsd`): truncate, then step down for negative non-integers. Saturating like
/// `as` for values outside `i32` (points are range-cropped, so those do not occur).
#[inline]
#[expect(
    clippy::cast_possible_truncation,
    reason = "saturating like `as` on purpose; points are range-cropped, so values stay inside i32"
)]
fn floor_i32(x: f64) -> i32 {
    let t = x as i32;
    if f64::from(t) > x { t - 1 } else { t }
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
    // Voxel → slot in `chosen` (first-seen order), so the result needs no second lookup.
    let mut slot: FxHashMap<[i32; 3], usize> =
        FxHashMap::with_capacity_and_hasher(points.len() / 2, Default::default());
    let mut chosen: Vec<(usize, f64)> = Vec::with_capacity(points.len() / 2);
    for (i, p) in points.iter().enumerate() {
        let key = voxel_key(p, inv);
        let centre = Point::new(
            (f64::from(key[0]) + 0.5) * voxel_size_m,
            (f64::from(key[1]) + 0.5) * voxel_size_m,
            (f64::from(key[2]) + 0.5) * voxel_size_m,
        );
        let d = (p - centre).norm_squared();
        match slot.entry(key) {
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(chosen.len());
                chosen.push((i, d));
            }
            std::collections::hash_map::Entry::Occupied(e) => {
                let c = &mut chosen[*e.get()];
                if d < c.1 {
                    *c = (i, d);
                }
            }
        }
    }
    chosen.iter().map(|&(i, _)| points[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_floor_matches_f64_floor() {
        for x in [
            -2.5_f64,
            -2.0,
            -1.0000001,
            -1.0,
            -0.5,
            -1e-12,
            -0.0,
            0.0,
            1e-12,
            0.5,
            0.999_999_9,
            1.0,
            2.5,
            1e6 + 0.5,
            -1e6 - 0.5,
        ] {
            #[expect(
                clippy::cast_possible_truncation,
                reason = "the reference: saturating `as`, like floor_i32"
            )]
            let want = x.floor() as i32;
            assert_eq!(floor_i32(x), want, "{x}");
        }
    }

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
