//! Planar polylines with arc-length stations: lane centres, road edges, routes.
//!
//! The plane is the world's x (east) / y (north); headings are counter-clockwise from +x;
//! a lateral offset is positive to the **right** of the direction of travel.

use nalgebra::Vector2;

/// A planar point or vector, metres.
pub(crate) type V2 = Vector2<f64>;

/// The unit vector pointing right of the unit direction `d` (z up).
#[must_use]
pub(crate) fn right_of(d: V2) -> V2 {
    V2::new(d.y, -d.x)
}

/// The unit direction of heading `yaw_rad` (counter-clockwise from +x).
#[must_use]
pub(crate) fn unit_from_yaw(yaw_rad: f64) -> V2 {
    V2::new(yaw_rad.cos(), yaw_rad.sin())
}

/// Wraps an angle into `(-π, π]`.
#[must_use]
pub(crate) fn wrap_angle(a: f64) -> f64 {
    let w = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + std::f64::consts::TAU
    } else {
        w
    }
}

/// Where a point lies relative to a polyline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Projection {
    /// Station of the foot point, metres from the start.
    pub station_m: f64,
    /// Signed offset, positive to the right of the direction of travel, metres.
    pub lateral_right_m: f64,
    /// Unsigned distance to the polyline, metres.
    pub distance_m: f64,
}

/// A polyline with cumulative stations; at least two distinct points.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Polyline {
    points: Vec<V2>,
    stations: Vec<f64>,
}

impl Polyline {
    /// A polyline through `points`; consecutive points closer than 1 mm are merged.
    /// Returns `None` with fewer than two distinct points.
    #[must_use]
    pub(crate) fn new(points: Vec<V2>) -> Option<Self> {
        let mut kept: Vec<V2> = Vec::with_capacity(points.len());
        for p in points {
            if kept.last().is_none_or(|q| (p - q).norm() > 1e-3) {
                kept.push(p);
            }
        }
        if kept.len() < 2 {
            return None;
        }
        let mut stations = Vec::with_capacity(kept.len());
        let mut s = 0.0;
        stations.push(0.0);
        for w in kept.windows(2) {
            s += (w[1] - w[0]).norm();
            stations.push(s);
        }
        Some(Self {
            points: kept,
            stations,
        })
    }

    /// The vertices.
    #[must_use]
    pub(crate) fn points(&self) -> &[V2] {
        &self.points
    }

    /// The station of each vertex.
    #[must_use]
    pub(crate) fn stations(&self) -> &[f64] {
        &self.stations
    }

    /// Total length, metres.
    #[must_use]
    pub(crate) fn length_m(&self) -> f64 {
        self.stations[self.stations.len() - 1]
    }

    /// First vertex.
    #[must_use]
    pub(crate) fn start(&self) -> V2 {
        self.points[0]
    }

    /// Last vertex.
    #[must_use]
    pub(crate) fn end(&self) -> V2 {
        self.points[self.points.len() - 1]
    }

    /// The segment index containing station `s` (clamped).
    fn segment_at(&self, s: f64) -> usize {
        let n = self.points.len() - 1;
        match self
            .stations
            .binary_search_by(|x| x.partial_cmp(&s).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i.min(n - 1),
            Err(i) => i.saturating_sub(1).min(n - 1),
        }
    }

    /// The point at station `s` (clamped to the ends).
    #[must_use]
    pub(crate) fn point_at(&self, s: f64) -> V2 {
        let i = self.segment_at(s);
        let (a, b) = (self.points[i], self.points[i + 1]);
        let len = self.stations[i + 1] - self.stations[i];
        let t = ((s - self.stations[i]) / len).clamp(0.0, 1.0);
        a + (b - a) * t
    }

    /// The unit direction of the segment containing station `s`.
    #[must_use]
    pub(crate) fn direction_at(&self, s: f64) -> V2 {
        let i = self.segment_at(s);
        (self.points[i + 1] - self.points[i]).normalize()
    }

    /// A smoothed unit direction: the chord from `s - h` to `s + h` (h = 1 m), so headings do
    /// not jump at the vertices of a sampled curve.
    #[must_use]
    pub(crate) fn smooth_direction_at(&self, s: f64) -> V2 {
        let h = 1.0;
        let d = self.point_at(s + h) - self.point_at(s - h);
        if d.norm() > 1e-6 {
            d.normalize()
        } else {
            self.direction_at(s)
        }
    }

    /// Heading at station `s`, radians counter-clockwise from +x (smoothed).
    #[must_use]
    pub(crate) fn heading_at(&self, s: f64) -> f64 {
        let d = self.smooth_direction_at(s);
        d.y.atan2(d.x)
    }

    /// Signed curvature at station `s`, 1/m, positive for a **right** turn, from the heading
    /// change over ±`half_window_m`.
    #[must_use]
    pub(crate) fn curvature_right_at(&self, s: f64, half_window_m: f64) -> f64 {
        let s0 = (s - half_window_m).max(0.0);
        let s1 = (s + half_window_m).min(self.length_m());
        if s1 - s0 < 1e-6 {
            return 0.0;
        }
        let d0 = self.smooth_direction_at(s0);
        let d1 = self.smooth_direction_at(s1);
        let dpsi = wrap_angle(d1.y.atan2(d1.x) - d0.y.atan2(d0.x));
        -dpsi / (s1 - s0)
    }

    /// The nearest point of the polyline to `p`, searching the vertices with stations in
    /// `[s_min, s_max]` (the whole line for an infinite window).
    #[must_use]
    pub(crate) fn project_window(&self, p: V2, s_min: f64, s_max: f64) -> Projection {
        let i0 = self.segment_at(s_min);
        let i1 = self.segment_at(s_max);
        let mut best = Projection {
            station_m: 0.0,
            lateral_right_m: 0.0,
            distance_m: f64::INFINITY,
        };
        for i in i0..=i1 {
            let (a, b) = (self.points[i], self.points[i + 1]);
            let ab = b - a;
            let len = self.stations[i + 1] - self.stations[i];
            let t = ((p - a).dot(&ab) / (len * len)).clamp(0.0, 1.0);
            let foot = a + ab * t;
            let dist = (p - foot).norm();
            if dist < best.distance_m {
                let dir = ab / len;
                best = Projection {
                    station_m: self.stations[i] + t * len,
                    lateral_right_m: (p - foot).dot(&right_of(dir)),
                    distance_m: dist,
                };
            }
        }
        best
    }

    /// The nearest point of the whole polyline to `p`.
    #[must_use]
    #[cfg(test)]
    pub(crate) fn project(&self, p: V2) -> Projection {
        self.project_window(p, 0.0, f64::INFINITY)
    }

    /// The part between stations `s0 < s1` (clamped), with the cut points interpolated.
    #[must_use]
    pub(crate) fn slice(&self, s0: f64, s1: f64) -> Option<Self> {
        let (s0, s1) = (s0.max(0.0), s1.min(self.length_m()));
        if s1 - s0 < 1e-3 {
            return None;
        }
        let mut pts = vec![self.point_at(s0)];
        for (p, s) in self.points.iter().zip(&self.stations) {
            if *s > s0 && *s < s1 {
                pts.push(*p);
            }
        }
        pts.push(self.point_at(s1));
        Self::new(pts)
    }

    /// The same line travelled the other way.
    #[must_use]
    pub(crate) fn reversed(&self) -> Self {
        let mut pts = self.points.clone();
        pts.reverse();
        // Reversing keeps at least two distinct points.
        Self::new(pts).unwrap_or_else(|| self.clone())
    }

    /// The parallel line `offset_right_m` to the right (mitred at the vertices). Exact for
    /// straight lines and circular arcs whose radius exceeds the offset.
    #[must_use]
    pub(crate) fn offset_right(&self, offset_right_m: f64) -> Self {
        let n = self.points.len();
        let mut pts = Vec::with_capacity(n);
        for i in 0..n {
            let d_in = if i > 0 {
                (self.points[i] - self.points[i - 1]).normalize()
            } else {
                (self.points[1] - self.points[0]).normalize()
            };
            let d_out = if i + 1 < n {
                (self.points[i + 1] - self.points[i]).normalize()
            } else {
                d_in
            };
            let bis = d_in + d_out;
            let dir = if bis.norm() > 1e-9 { bis.normalize() } else { d_in };
            let cos_half = dir.dot(&d_out).max(0.3);
            pts.push(self.points[i] + right_of(dir) * (offset_right_m / cos_half));
        }
        Self::new(pts).unwrap_or_else(|| self.clone())
    }

    /// Points every at most `step_m` along the line (the vertices included).
    #[must_use]
    pub(crate) fn resampled(&self, step_m: f64) -> Self {
        let mut pts = vec![self.points[0]];
        for i in 0..self.points.len() - 1 {
            let len = self.stations[i + 1] - self.stations[i];
            #[expect(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                reason = "positive, small"
            )]
            let k = (len / step_m).ceil().max(1.0) as usize;
            for j in 1..=k {
                let t = j as f64 / k as f64;
                pts.push(self.points[i] + (self.points[i + 1] - self.points[i]) * t);
            }
        }
        Self::new(pts).unwrap_or_else(|| self.clone())
    }

    /// Appends `other`, skipping its first point when it coincides with this line's end.
    pub(crate) fn extend(&mut self, other: &Self) {
        let mut pts = std::mem::take(&mut self.points);
        pts.extend_from_slice(other.points());
        if let Some(line) = Self::new(pts) {
            *self = line;
        }
    }
}

/// A circular arc from `a` to `b` bulging `sagitta_right_m` to the right of the chord
/// (negative: to the left), sampled every at most `step_m`. A zero sagitta gives the segment.
#[must_use]
pub(crate) fn arc(a: V2, b: V2, sagitta_right_m: f64, step_m: f64) -> Option<Polyline> {
    let chord = b - a;
    let c = chord.norm();
    if c < 1e-6 {
        return None;
    }
    if sagitta_right_m.abs() < 1e-6 {
        return Polyline::new(vec![a, b]);
    }
    let u = chord / c;
    let n_r = right_of(u);
    let s = sagitta_right_m;
    let radius = (c * c / 4.0 + s * s) / (2.0 * s.abs());
    let mid = (a + b) * 0.5;
    let centre = mid + n_r * (s - s.signum() * radius);
    let ang = |p: V2| (p.y - centre.y).atan2(p.x - centre.x);
    let bulge = mid + n_r * s;
    let (ta, tq, tb) = (ang(a), ang(bulge), ang(b));
    let sweep = wrap_angle(tq - ta) + wrap_angle(tb - tq);
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "positive, small"
    )]
    let k = ((radius * sweep.abs()) / step_m).ceil().max(2.0) as usize;
    let pts = (0..=k)
        .map(|i| {
            let t = ta + sweep * (i as f64 / k as f64);
            centre + V2::new(t.cos(), t.sin()) * radius
        })
        .collect();
    Polyline::new(pts)
}

/// A cubic Bézier from `p0` heading `d0` to `p3` heading `d3` (unit directions) whose handles
/// make it a circular arc when the two poses are symmetric, sampled every at most `step_m`.
#[must_use]
pub(crate) fn connector(p0: V2, d0: V2, p3: V2, d3: V2, step_m: f64) -> Option<Polyline> {
    let c = (p3 - p0).norm();
    if c < 1e-6 {
        return None;
    }
    let phi = wrap_angle(d3.y.atan2(d3.x) - d0.y.atan2(d0.x)).abs();
    let h = if phi < 1e-3 {
        c / 3.0
    } else {
        let radius = c / (2.0 * (phi / 2.0).sin());
        4.0 / 3.0 * (phi / 4.0).tan() * radius
    };
    let (p1, p2) = (p0 + d0 * h, p3 - d3 * h);
    let approx_len = c + h;
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "positive, small"
    )]
    let k = (approx_len / step_m).ceil().max(4.0) as usize;
    let pts = (0..=k)
        .map(|i| {
            let t = i as f64 / k as f64;
            let u = 1.0 - t;
            p0 * (u * u * u) + p1 * (3.0 * u * u * t) + p2 * (3.0 * u * t * t) + p3 * (t * t * t)
        })
        .collect();
    Polyline::new(pts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn projection_is_signed_right_positive() {
        let line = Polyline::new(vec![V2::new(0.0, 0.0), V2::new(10.0, 0.0)]).expect("line");
        let p = line.project(V2::new(3.0, -2.0));
        assert_relative_eq!(p.station_m, 3.0);
        assert_relative_eq!(p.lateral_right_m, 2.0);
        assert_relative_eq!(line.offset_right(1.5).start(), V2::new(0.0, -1.5));
    }

    #[test]
    fn arc_has_the_radius_and_curvature_of_its_sagitta() {
        // Chord 40 m, sagitta 5 m: radius (400 + 25) / 10 = 42.5 m, bulging right = a left turn.
        let a = arc(V2::new(0.0, 0.0), V2::new(40.0, 0.0), 5.0, 0.5).expect("arc");
        let mid = a.point_at(a.length_m() / 2.0);
        assert_relative_eq!(mid, V2::new(20.0, -5.0), epsilon = 1e-2);
        let k = a.curvature_right_at(a.length_m() / 2.0, 3.0);
        assert_relative_eq!(k, -1.0 / 42.5, max_relative = 1e-2);
        // Offsetting to the left (towards the centre) shrinks the radius by the offset.
        let off = a.offset_right(-2.0);
        let centre = V2::new(20.0, 37.5);
        for p in off.points() {
            assert!(((p - centre).norm() - 40.5).abs() < 1e-2);
        }
    }

    #[test]
    fn connector_of_a_right_angle_is_nearly_a_quarter_circle() {
        let c = connector(
            V2::new(0.0, 0.0),
            V2::new(1.0, 0.0),
            V2::new(10.0, -10.0),
            V2::new(0.0, -1.0),
            0.2,
        )
        .expect("connector");
        let centre = V2::new(0.0, -10.0);
        for p in c.points() {
            assert!(((p - centre).norm() - 10.0).abs() < 0.03);
        }
        assert_relative_eq!(
            c.length_m(),
            10.0 * std::f64::consts::FRAC_PI_2,
            max_relative = 1e-3
        );
    }

    #[test]
    fn slice_and_reverse_keep_geometry() {
        let line =
            Polyline::new(vec![V2::new(0.0, 0.0), V2::new(10.0, 0.0), V2::new(10.0, 10.0)]).expect("line");
        let s = line.slice(5.0, 15.0).expect("slice");
        assert_relative_eq!(s.length_m(), 10.0);
        assert_relative_eq!(s.start(), V2::new(5.0, 0.0));
        assert_relative_eq!(s.end(), V2::new(10.0, 5.0));
        let r = line.reversed();
        assert_relative_eq!(r.start(), V2::new(10.0, 10.0));
        assert_relative_eq!(wrap_angle(3.0 * std::f64::consts::PI), std::f64::consts::PI);
    }
}
