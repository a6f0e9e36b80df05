//! The ground's height: a smooth undulation plus a constant slope, analytic so the vehicle, the
//! kerbs and the physics heightfield agree.

use std::f64::consts::TAU;

use rand::RngExt as _;
use rand_chacha::ChaCha8Rng;

use crate::town::TerrainSpec;

/// Ground height `z(x, y)` in metres over the world plane.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Terrain {
    amplitude_m: f64,
    k1: [f64; 2],
    k2: [f64; 2],
    phase: [f64; 3],
    slope: [f64; 2],
    grid: Option<Grid>,
}

/// The terrain sampled every [`GRID_STEP_M`] and interpolated bilinearly (no trigonometry per
/// lookup; 2 mm from the analytic surface for the specs' wavelengths), with the analytic
/// gradient at the same nodes for smooth shading normals.
#[derive(Debug, Clone, PartialEq)]
struct Grid {
    x0: f64,
    y0: f64,
    nx: usize,
    ny: usize,
    heights: std::sync::Arc<[f32]>,
    gradients: std::sync::Arc<[[f32; 2]]>,
}

/// Spacing of the sampled terrain, metres.
const GRID_STEP_M: f64 = 1.0;

impl Terrain {
    /// A terrain with random phases and directions drawn from `rng`.
    pub(crate) fn new(spec: &TerrainSpec, rng: &mut ChaCha8Rng) -> Self {
        let k = TAU / spec.wavelength_m;
        let a1: f64 = rng.random_range(0.0..TAU);
        let a2: f64 = rng.random_range(0.0..TAU);
        Self {
            amplitude_m: spec.amplitude_m,
            k1: [k * a1.cos(), k * a1.sin()],
            k2: [1.7 * k * a2.cos(), 1.7 * k * a2.sin()],
            phase: [
                rng.random_range(0.0..TAU),
                rng.random_range(0.0..TAU),
                rng.random_range(0.0..TAU),
            ],
            slope: spec.slope,
            grid: None,
        }
    }

    /// The same terrain, sampled over `[lo, hi]` for fast lookups (outside it stays analytic).
    #[must_use]
    pub(crate) fn sampled(mut self, lo: [f64; 2], hi: [f64; 2]) -> Self {
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "positive, bounded by the town"
        )]
        let (nx, ny) = (
            ((hi[0] - lo[0]) / GRID_STEP_M).ceil().max(1.0) as usize + 1,
            ((hi[1] - lo[1]) / GRID_STEP_M).ceil().max(1.0) as usize + 1,
        );
        let mut heights = Vec::with_capacity(nx * ny);
        let mut gradients = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let (h, [gx, gy]) =
                    self.analytic(lo[0] + i as f64 * GRID_STEP_M, lo[1] + j as f64 * GRID_STEP_M);
                #[expect(clippy::cast_possible_truncation, reason = "metres of height, slopes")]
                {
                    heights.push(h as f32);
                    gradients.push([gx as f32, gy as f32]);
                }
            }
        }
        self.grid = Some(Grid {
            x0: lo[0],
            y0: lo[1],
            nx,
            ny,
            heights: heights.into(),
            gradients: gradients.into(),
        });
        self
    }

    /// Flat ground at height 0 (for analytic test scenes).
    #[cfg(test)]
    pub(crate) fn flat() -> Self {
        Self {
            amplitude_m: 0.0,
            k1: [0.0, 0.0],
            k2: [0.0, 0.0],
            phase: [0.0; 3],
            slope: [0.0, 0.0],
            grid: None,
        }
    }

    /// An upper bound of the second derivative of the height along any line, 1/m (the
    /// sampled surface's kinks aside).
    #[must_use]
    fn max_curvature(&self) -> f64 {
        let k1 = self.k1[0] * self.k1[0] + self.k1[1] * self.k1[1];
        let k2 = self.k2[0] * self.k2[0] + self.k2[1] * self.k2[1];
        self.amplitude_m * (2.4 * k1 + 0.4 * k2)
    }

    /// Height at `(x, y)`, metres.
    #[must_use]
    pub(crate) fn height_m(&self, x: f64, y: f64) -> f64 {
        self.height_and_gradient(x, y).0
    }

    /// The gradient `(∂z/∂x, ∂z/∂y)`.
    #[must_use]
    pub(crate) fn gradient(&self, x: f64, y: f64) -> [f64; 2] {
        self.height_and_gradient(x, y).1
    }

    /// The unit upward normal at `(x, y)`.
    #[must_use]
    pub(crate) fn normal(&self, x: f64, y: f64) -> nalgebra::Vector3<f64> {
        let [gx, gy] = self.gradient(x, y);
        nalgebra::Vector3::new(-gx, -gy, 1.0).normalize()
    }
}

impl Terrain {
    /// Height and gradient together: from the samples where there are some, else analytic.
    #[must_use]
    pub(crate) fn height_and_gradient(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        if let Some((g, k, tx, ty)) = self.locate(x, y) {
            let h00 = f64::from(g.heights[k]);
            let h10 = f64::from(g.heights[k + 1]);
            let h01 = f64::from(g.heights[k + g.nx]);
            let h11 = f64::from(g.heights[k + g.nx + 1]);
            let h0 = h00 + (h10 - h00) * tx;
            let h1 = h01 + (h11 - h01) * tx;
            let gx = ((h10 - h00) * (1.0 - ty) + (h11 - h01) * ty) / GRID_STEP_M;
            let gy = (h1 - h0) / GRID_STEP_M;
            return (h0 + (h1 - h0) * ty, [gx, gy]);
        }
        self.analytic(x, y)
    }

    /// The grid cell holding `(x, y)`: the grid, the index of the cell's lower corner and the
    /// position inside the cell in `[0, 1)²`; `None` outside the sampled area.
    fn locate(&self, x: f64, y: f64) -> Option<(&Grid, usize, f64, f64)> {
        let g = self.grid.as_ref()?;
        let (fx, fy) = ((x - g.x0) / GRID_STEP_M, (y - g.y0) / GRID_STEP_M);
        if !(fx >= 0.0 && fy >= 0.0) {
            return None; // also NaN
        }
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "non-negative, checked"
        )]
        let (i, j) = (fx as usize, fy as usize);
        (i + 1 < g.nx && j + 1 < g.ny).then(|| (g, j * g.nx + i, fx - i as f64, fy - j as f64))
    }

    /// The unit upward normal for shading at `(x, y)`: the analytic gradient, interpolated
    /// bilinearly from the grid's nodes where there are some (smooth across cells, unlike the
    /// sampled surface's own facets; within 1 mrad of the analytic normal for a 60 m
    /// wavelength, tested).
    #[must_use]
    fn shading_normal(&self, x: f64, y: f64) -> nalgebra::Vector3<f64> {
        let [gx, gy] = self
            .locate(x, y)
            .map(|(g, k, tx, ty)| {
                let n = |k: usize, a: usize| f64::from(g.gradients[k][a]);
                let lerp2 = |a: usize| {
                    let g0 = n(k, a) + (n(k + 1, a) - n(k, a)) * tx;
                    let g1 = n(k + g.nx, a) + (n(k + g.nx + 1, a) - n(k + g.nx, a)) * tx;
                    g0 + (g1 - g0) * ty
                };
                [lerp2(0), lerp2(1)]
            })
            .unwrap_or_else(|| self.analytic(x, y).1);
        nalgebra::Vector3::new(-gx, -gy, 1.0).normalize()
    }

    /// The analytic height and gradient (shares the trigonometry).
    #[must_use]
    fn analytic(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        let u = self.k1[0] * x + self.k1[1] * y + self.phase[0];
        let v = self.k1[1] * x - self.k1[0] * y + self.phase[1];
        let w = self.k2[0] * x + self.k2[1] * y + self.phase[2];
        let ((su, cu), (sv, cv), (sw, cw)) = (u.sin_cos(), v.sin_cos(), w.sin_cos());
        let a = self.amplitude_m;
        let h = a * (0.6 * su * cv + 0.4 * sw) + self.slope[0] * x + self.slope[1] * y;
        let (du, dv, dw) = (0.6 * cu * cv, -0.6 * su * sv, 0.4 * cw);
        (
            h,
            [
                a * (du * self.k1[0] + dv * self.k1[1] + dw * self.k2[0]) + self.slope[0],
                a * (du * self.k1[1] - dv * self.k1[0] + dw * self.k2[1]) + self.slope[1],
            ],
        )
    }

    /// The first intersection of the ray `origin + t · dir` (unit `dir`) with the ground for
    /// `t ≤ max_t`: `(t, upward unit normal)`.
    ///
    /// The undulation lies between the planes `slope · (x, y) ± amplitude`, so the search is
    /// confined to where the ray is between them; there it marches with Newton-like steps from
    /// the height above ground and the local slope (at most 8 m, so a bump narrower than that
    /// could be missed; the undulation's wavelengths are tens of metres), then refines the
    /// bracketed crossing by regula falsi to 1 mm.
    #[must_use]
    pub(crate) fn ray_hit(
        &self,
        origin: &nalgebra::Vector3<f64>,
        dir: &nalgebra::Vector3<f64>,
        max_t: f64,
    ) -> Option<(f64, nalgebra::Vector3<f64>)> {
        // Height of the ray above the slope plane, and its rate along the ray.
        let plane0 = origin.z - (self.slope[0] * origin.x + self.slope[1] * origin.y);
        let plane_rate = dir.z - (self.slope[0] * dir.x + self.slope[1] * dir.y);
        let a = self.amplitude_m + 0.01;
        // Where the ray is above the ceiling (plane + a) no hit is possible.
        let (t_enter, t_leave) = if plane_rate.abs() < 1e-12 {
            if plane0 > a { return None } else { (0.0, max_t) }
        } else if plane_rate < 0.0 {
            (
                ((plane0 - a) / -plane_rate).max(0.0),
                ((plane0 + a) / -plane_rate).max(0.0),
            )
        } else {
            if plane0 > a {
                return None;
            }
            (0.0, ((a - plane0) / plane_rate).min(max_t))
        };
        let t_leave = t_leave.min(max_t);
        if t_enter > t_leave {
            return None;
        }
        let at = |t: f64| {
            let p = origin + dir * t;
            let (h, g) = self.height_and_gradient(p.x, p.y);
            (p.z - h, g)
        };
        let curvature = self.max_curvature().max(1e-9);
        let (mut t0, (mut f0, mut g0)) = (t_enter, at(t_enter));
        if f0 <= 0.0 {
            return None; // starts below ground
        }
        for _ in 0..200 {
            // Rate at which the height above ground falls along the ray, locally. Aim 20 cm
            // below the ground, but no further than the curvature bound allows: then the step
            // ends under the ground whenever the ray meets it (one crossing, bracketed), and a
            // step that predicts no crossing cannot pass through a crest.
            let fall = -dir.z + (g0[0] * dir.x + g0[1] * dir.y);
            let safe = if fall > 1e-6 {
                (2.0 * AIM_BELOW_M / curvature).sqrt()
            } else {
                (2.0 * f0 / curvature).sqrt()
            };
            let aim = if fall > 1e-6 {
                (f0 + AIM_BELOW_M) / fall
            } else {
                MAX_MARCH_M
            };
            let step = aim.min(safe).clamp(0.02, MAX_MARCH_M);
            let t1 = (t0 + step).min(t_leave);
            let (f1, g1) = at(t1);
            if f1 <= 0.0 {
                // Regula falsi between (t0, f0 > 0) and (t1, f1 ≤ 0).
                let (mut lo, mut flo, mut hi, mut fhi) = (t0, f0, t1, f1);
                let mut t = hi;
                for _ in 0..30 {
                    t = lo + (hi - lo) * flo / (flo - fhi);
                    let (ft, _) = at(t);
                    if ft.abs() < 1e-3 {
                        break;
                    }
                    if ft > 0.0 {
                        (lo, flo) = (t, ft);
                    } else {
                        (hi, fhi) = (t, ft);
                    }
                }
                let p = origin + dir * t;
                return Some((t, self.shading_normal(p.x, p.y)));
            }
            if t1 >= t_leave {
                return None;
            }
            (t0, f0, g0) = (t1, f1, g1);
        }
        None
    }
}

/// How far below the ground a march step of [`Terrain::ray_hit`] aims, metres.
const AIM_BELOW_M: f64 = 0.2;

/// Longest march step of [`Terrain::ray_hit`], metres.
const MAX_MARCH_M: f64 = 8.0;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng as _;

    #[test]
    fn gradient_matches_finite_differences() {
        let spec0 = TerrainSpec {
            amplitude_m: 0.9,
            wavelength_m: 50.0,
            slope: [0.03, 0.01],
        };
        let t0 = Terrain::new(&spec0, &mut ChaCha8Rng::seed_from_u64(1));
        let (h, g) = t0.height_and_gradient(12.0, -7.0);
        assert!((h - t0.height_m(12.0, -7.0)).abs() < 1e-12);
        assert!(
            (g[0] - t0.gradient(12.0, -7.0)[0]).abs() < 1e-12
                && (g[1] - t0.gradient(12.0, -7.0)[1]).abs() < 1e-12
        );
        let spec = TerrainSpec {
            amplitude_m: 1.3,
            wavelength_m: 70.0,
            slope: [0.01, -0.02],
        };
        let t = Terrain::new(&spec, &mut ChaCha8Rng::seed_from_u64(5));
        for (x, y) in [(0.0, 0.0), (13.0, -40.0), (-120.0, 77.0)] {
            let h = 1e-4;
            let gx = (t.height_m(x + h, y) - t.height_m(x - h, y)) / (2.0 * h);
            let gy = (t.height_m(x, y + h) - t.height_m(x, y - h)) / (2.0 * h);
            let g = t.gradient(x, y);
            assert!((g[0] - gx).abs() < 1e-6 && (g[1] - gy).abs() < 1e-6);
        }
        assert_eq!(Terrain::flat().height_m(3.0, 4.0), 0.0);
    }

    #[test]
    fn rays_hit_the_ground_where_the_height_function_says() {
        use nalgebra::Vector3;
        let flat = Terrain::flat();
        let o = Vector3::new(1.0, 2.0, 2.0);
        let d = Vector3::new(1.0, 0.0, -0.5).normalize();
        let (t, n) = flat.ray_hit(&o, &d, 100.0).expect("hit");
        assert!((t - 2.0 * 5f64.sqrt()).abs() < 1e-3 && (n.z - 1.0).abs() < 1e-12);
        assert!(
            flat.ray_hit(&o, &Vector3::new(1.0, 0.0, 0.01).normalize(), 100.0)
                .is_none()
        );
        assert!(flat.ray_hit(&o, &d, 3.0).is_none());
        let spec = TerrainSpec {
            amplitude_m: 1.5,
            wavelength_m: 60.0,
            slope: [0.02, -0.01],
        };
        let analytic = Terrain::new(&spec, &mut ChaCha8Rng::seed_from_u64(9));
        let sampled = analytic.clone().sampled([-200.0, -200.0], [200.0, 200.0]);
        for (x, y) in [(0.3, 0.7), (-150.2, 33.9), (77.0, -1.5)] {
            assert!((sampled.height_m(x, y) - analytic.height_m(x, y)).abs() < 5e-3);
        }
        for i in 0..2000 {
            let (x, y) = (-190.0 + f64::from(i) * 0.1931, 150.0 - f64::from(i) * 0.1377);
            let (a, s) = (analytic.shading_normal(x, y), sampled.shading_normal(x, y));
            assert!(
                a.angle(&s) < 1e-3,
                "normal at ({x}, {y}) off by {} rad",
                a.angle(&s)
            );
            assert!((a - analytic.normal(x, y)).norm() < 1e-12);
        }
        for t in [analytic, sampled] {
            for i in 0..400 {
                let az = f64::from(i) * 0.157;
                let el = -0.005 - 0.0015 * f64::from(i % 50);
                let o = Vector3::new(10.0, -3.0, t.height_m(10.0, -3.0) + 1.9);
                let d = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                if let Some((s, _)) = t.ray_hit(&o, &d, 150.0) {
                    let p = o + d * s;
                    assert!((p.z - t.height_m(p.x, p.y)).abs() < 2e-3);
                    // No earlier crossing: the ray stays above the ground before the hit.
                    for k in 1..200 {
                        let q = o + d * (s * f64::from(k) / 200.0 - 0.01);
                        assert!(
                            q.z - t.height_m(q.x, q.y) > -2e-3,
                            "ray {i} dips under the ground before its hit"
                        );
                    }
                }
            }
        }
    }
}
