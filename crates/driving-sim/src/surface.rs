//! What the ground is at a point: road, lane marking, sidewalk or open ground.
//!
//! The road surface is the union of strips around polylines: each edge's trimmed centreline
//! (with markings), the stubs from a junction's centre to its lanes' ends, the connectors
//! through junctions (widened lanes), and the curve through each bend (with markings). Lookups
//! go through a uniform grid of segment lists, so a camera or LiDAR hit costs a handful of
//! point-to-segment distances — and most hits none: a 25 cm raster built with the town stores
//! the kind of every fine cell that no boundary (road edge, sidewalk edge, a painted line's
//! band) can cross, proved with the distance's Lipschitz bound, and only points in the other
//! cells (about one in ten near the roads of the test town) take the exact segment test.

use crate::polyline::{Polyline, V2};
use crate::road_graph::{LaneKind, RoadGraph};
use crate::town::{CentreLine, TownSpec};

/// The kind of ground at a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SurfaceKind {
    /// Asphalt.
    Road,
    /// Centre-line paint.
    CentreLine,
    /// Edge-line paint (between a lane and the shoulder).
    EdgeLine,
    /// Sidewalk (raised, beyond the kerb) or a junction's corner.
    Sidewalk,
    /// Open ground.
    Ground,
}

impl SurfaceKind {
    /// Whether a vehicle may drive here.
    #[must_use]
    pub fn is_drivable(self) -> bool {
        matches!(self, Self::Road | Self::CentreLine | Self::EdgeLine)
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Strip {
    pub(crate) line: Polyline,
    pub(crate) half_width_m: f64,
    pub(crate) markings: bool,
}

#[derive(Debug, Clone, Copy)]
struct Segment {
    a: V2,
    b: V2,
    s0: f64,
    strip: u32,
    /// `b − a` over its squared length.
    ab_over_len2: V2,
    len: f64,
    /// The strip's half width (its sidewalk reaches `sidewalk` further).
    half_width_m: f64,
    lo: V2,
    hi: V2,
}

/// Half width of painted lines, metres.
const LINE_HALF_WIDTH_M: f64 = 0.06;
const CELL_M: f64 = 8.0;
/// Fine raster cells per coarse cell and axis (`CELL_M / FINE` = 0.25 m).
const FINE: usize = 32;
/// A fine cell whose kind the segment test must decide.
const UNSURE: u8 = u8::MAX;

/// The ground classification of a town.
#[derive(Debug, Clone)]
pub(crate) struct SurfaceMap {
    strips: Vec<Strip>,
    segments: Vec<Segment>,
    origin: V2,
    nx: usize,
    ny: usize,
    cell_start: Vec<u32>,
    cell_items: Vec<u32>,
    /// Per coarse cell: the index of its block of `FINE × FINE` fine cells in `fine`, or
    /// `u32::MAX` for a cell no strip reaches (all open ground).
    fine_block: std::sync::Arc<[u32]>,
    /// The kind of each fine cell as a [`SurfaceKind`] discriminant, or [`UNSURE`].
    fine: std::sync::Arc<[u8]>,
    lane_width_m: f64,
    sidewalk_width_m: f64,
    centre_line: CentreLine,
}

impl SurfaceMap {
    /// The surface of `graph` with `spec`'s cross-section.
    pub(crate) fn new(graph: &RoadGraph, spec: &TownSpec) -> Self {
        let w = spec.road_half_width_m();
        let lw = spec.road.lane_width_m;
        let mut strips = Vec::new();
        for e in &graph.edges {
            strips.push(Strip {
                line: e.trimmed.clone(),
                half_width_m: w,
                markings: true,
            });
        }
        for (n, node) in graph.nodes.iter().enumerate() {
            if node.is_junction() {
                for &e in &node.edges {
                    let edge = &graph.edges[e];
                    let len = edge.centreline.length_m();
                    let stub = if edge.a == n {
                        edge.centreline.slice(0.0, node.trim_m + 0.5)
                    } else {
                        edge.centreline.slice(len - node.trim_m - 0.5, len)
                    };
                    if let Some(line) = stub {
                        strips.push(Strip {
                            line,
                            half_width_m: w,
                            markings: false,
                        });
                    }
                }
            } else if let [e0, e1] = node.edges[..] {
                // The centre curve of a bend, from one edge's trimmed end to the other's.
                let end_of = |e: usize| {
                    let t = &graph.edges[e].trimmed;
                    if graph.edges[e].a == n {
                        (t.start(), -t.direction_at(0.0))
                    } else {
                        (t.end(), t.direction_at(t.length_m()))
                    }
                };
                let (p0, d0) = end_of(e0);
                let (p3, d3) = end_of(e1);
                if let Some(line) = crate::polyline::connector(p0, d0, p3, -d3, 0.5) {
                    strips.push(Strip {
                        line,
                        half_width_m: w,
                        markings: true,
                    });
                }
            }
        }
        for lane in &graph.lanes {
            if let LaneKind::Connector { node, .. } = lane.kind
                && graph.nodes[node].is_junction()
            {
                strips.push(Strip {
                    line: lane.path.clone(),
                    half_width_m: lw / 2.0 + 1.0,
                    markings: false,
                });
            }
        }
        Self::from_strips(strips, lw, spec.road.sidewalk_width_m, spec.road.centre_line)
    }

    pub(crate) fn from_strips(
        strips: Vec<Strip>,
        lane_width_m: f64,
        sidewalk_width_m: f64,
        centre_line: CentreLine,
    ) -> Self {
        let mut segments = Vec::new();
        let mut lo = V2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for (i, s) in strips.iter().enumerate() {
            let pts = s.line.points();
            let st = s.line.stations();
            for k in 0..pts.len() - 1 {
                let (a, b) = (pts[k], pts[k + 1]);
                let len = (b - a).norm();
                #[expect(clippy::cast_possible_truncation, reason = "strips of a town fit in u32")]
                segments.push(Segment {
                    a,
                    b,
                    s0: st[k],
                    strip: i as u32,
                    ab_over_len2: (b - a) / (len * len),
                    len,
                    half_width_m: s.half_width_m,
                    lo: a.inf(&b),
                    hi: a.sup(&b),
                });
                lo = lo.inf(&pts[k]);
                hi = hi.sup(&pts[k]);
            }
            lo = lo.inf(&s.line.end());
            hi = hi.sup(&s.line.end());
        }
        let reach = strips.iter().map(|s| s.half_width_m).fold(0.0, f64::max) + sidewalk_width_m + 0.5;
        let origin = lo - V2::new(reach + CELL_M, reach + CELL_M);
        let span = hi - origin + V2::new(reach + CELL_M, reach + CELL_M);
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "positive, bounded by the town"
        )]
        let (nx, ny) = (
            ((span.x / CELL_M).ceil() as usize).max(1),
            ((span.y / CELL_M).ceil() as usize).max(1),
        );
        let mut lists: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (i, seg) in segments.iter().enumerate() {
            let own_reach = seg.half_width_m + sidewalk_width_m + 0.5;
            let (c0, c1) = Self::cell_range_of(origin, nx, ny, seg.lo, seg.hi, own_reach);
            for cy in c0.1..=c1.1 {
                for cx in c0.0..=c1.0 {
                    #[expect(clippy::cast_possible_truncation, reason = "segments of a town fit in u32")]
                    lists[cy * nx + cx].push(i as u32);
                }
            }
        }
        let mut cell_start = Vec::with_capacity(nx * ny + 1);
        let mut cell_items = Vec::new();
        for l in &lists {
            #[expect(
                clippy::cast_possible_truncation,
                reason = "items of a town's cells fit in u32"
            )]
            cell_start.push(cell_items.len() as u32);
            cell_items.extend_from_slice(l);
        }
        #[expect(
            clippy::cast_possible_truncation,
            reason = "items of a town's cells fit in u32"
        )]
        cell_start.push(cell_items.len() as u32);
        let mut map = Self {
            strips,
            segments,
            origin,
            nx,
            ny,
            cell_start,
            cell_items,
            fine_block: std::sync::Arc::from(Vec::new()),
            fine: std::sync::Arc::from(Vec::new()),
            lane_width_m,
            sidewalk_width_m,
            centre_line,
        };
        map.build_fine_raster();
        map
    }

    /// Fills the fine raster: per fine cell, each candidate segment's distance over the cell
    /// lies within `d(centre) ± half diagonal`; where that interval crosses no threshold of
    /// [`Self::classify_exact`] for any segment, the cell's kind is the one at its centre.
    fn build_fine_raster(&mut self) {
        use rayon::prelude::*;
        let mut fine_block = vec![u32::MAX; self.nx * self.ny];
        let mut occupied = Vec::new();
        for (c, b) in fine_block.iter_mut().enumerate() {
            if self.cell_start[c] < self.cell_start[c + 1] {
                #[expect(clippy::cast_possible_truncation, reason = "cells of a town fit in u32")]
                {
                    *b = occupied.len() as u32;
                }
                occupied.push(c);
            }
        }
        let mut fine = vec![0u8; occupied.len() * FINE * FINE];
        fine.par_chunks_mut(FINE * FINE)
            .zip(occupied.par_iter())
            .for_each(|(block, &c)| self.fill_block(c, block));
        self.fine_block = fine_block.into();
        self.fine = fine.into();
    }

    fn fill_block(&self, c: usize, block: &mut [u8]) {
        let corner = self.origin + V2::new((c % self.nx) as f64, (c / self.nx) as f64) * CELL_M;
        let step = CELL_M / FINE as f64;
        let h = step * std::f64::consts::FRAC_1_SQRT_2 + 1e-9; // half diagonal, rounding aside
        let sidewalk = self.sidewalk_width_m;
        let (lw, lhw) = (self.lane_width_m, LINE_HALF_WIDTH_M);
        let items = &self.cell_items[self.cell_start[c] as usize..self.cell_start[c + 1] as usize];
        for (k, out) in block.iter_mut().enumerate() {
            let p = corner + V2::new((k % FINE) as f64 + 0.5, (k / FINE) as f64 + 0.5) * step;
            // Bounds over the cell of what `classify_cell` decides from: whether some strip
            // contains the point, whether some sidewalk does, and the distance to the nearest
            // marked strip containing it.
            let (mut inside_sure, mut outside_sure) = (false, true);
            let (mut near_sure, mut far_sure) = (false, true);
            let (mut marked_maybe, mut mark_lo, mut mark_hi) = (false, f64::INFINITY, f64::INFINITY);
            for &i in items {
                let seg = &self.segments[i as usize];
                let (w, r) = (seg.half_width_m, seg.half_width_m + sidewalk);
                let ap = p - seg.a;
                let t = ap.dot(&seg.ab_over_len2).clamp(0.0, 1.0);
                let d = (p - (seg.a + (seg.b - seg.a) * t)).norm();
                let (lo, hi) = (d - h, d + h);
                inside_sure |= hi < w;
                outside_sure &= lo > w;
                near_sure |= hi < r;
                far_sure &= lo >= r;
                if self.strips[seg.strip as usize].markings && lo <= w {
                    marked_maybe = true;
                    mark_lo = mark_lo.min(lo);
                    if hi < w {
                        mark_hi = mark_hi.min(hi);
                    }
                }
            }
            let sure = if inside_sure {
                // Road unless the nearest marked strip's distance may reach a painted band.
                !marked_maybe
                    || (mark_hi.is_finite() && mark_lo > lhw && !(mark_lo <= lw + lhw && mark_hi >= lw - lhw))
            } else {
                outside_sure && (near_sure || far_sure)
            };
            // The discriminant (`classify` reads it back); painted kinds are never sure.
            *out = if sure {
                self.classify_cell(p, c % self.nx, c / self.nx) as u8
            } else {
                UNSURE
            };
        }
    }

    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "clamped to the grid"
    )]
    fn cell_range_of(
        origin: V2,
        nx: usize,
        ny: usize,
        lo: V2,
        hi: V2,
        pad: f64,
    ) -> ((usize, usize), (usize, usize)) {
        let f = |v: f64, n: usize| (v / CELL_M).floor().clamp(0.0, (n - 1) as f64) as usize;
        (
            (f(lo.x - pad - origin.x, nx), f(lo.y - pad - origin.y, ny)),
            (f(hi.x + pad - origin.x, nx), f(hi.y + pad - origin.y, ny)),
        )
    }

    fn cell_items(&self, cx: usize, cy: usize) -> &[u32] {
        let c = cy * self.nx + cx;
        &self.cell_items[self.cell_start[c] as usize..self.cell_start[c + 1] as usize]
    }

    /// The corners of the area the strips (and their sidewalks) cover.
    pub(crate) fn bounds(&self) -> (V2, V2) {
        let mut lo = V2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for s in &self.segments {
            lo = lo.inf(&s.a.inf(&s.b));
            hi = hi.sup(&s.a.sup(&s.b));
        }
        (lo, hi)
    }

    /// The strips (for kerbs and placement).
    pub(crate) fn strips(&self) -> &[Strip] {
        &self.strips
    }

    /// The coarse cell `(cx, cy)` holding `p`, or `None` outside the grid (open ground).
    fn coarse_cell(&self, p: V2) -> Option<(usize, usize)> {
        let rel = p - self.origin;
        if !(rel.x >= 0.0 && rel.y >= 0.0) {
            return None;
        }
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "non-negative, checked below"
        )]
        let (cx, cy) = ((rel.x / CELL_M) as usize, (rel.y / CELL_M) as usize);
        (cx < self.nx && cy < self.ny).then_some((cx, cy))
    }

    /// The fine raster's entry for `p` in coarse cell `(cx, cy)`: a [`SurfaceKind`]
    /// discriminant or [`UNSURE`]; `None` where no strip reaches the cell (open ground).
    fn fine_entry(&self, p: V2, (cx, cy): (usize, usize)) -> Option<u8> {
        let block = self.fine_block[cy * self.nx + cx];
        if block == u32::MAX {
            return None;
        }
        let rel = p - self.origin;
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "non-negative; clamped into the block against rounding at its far edge"
        )]
        let (fx, fy) = (
            (((rel.x - cx as f64 * CELL_M) * (FINE as f64 / CELL_M)) as usize).min(FINE - 1),
            (((rel.y - cy as f64 * CELL_M) * (FINE as f64 / CELL_M)) as usize).min(FINE - 1),
        );
        Some(self.fine[block as usize * FINE * FINE + fy * FINE + fx])
    }

    /// Classifies the ground at `p`: from the fine raster where it is sure, else by
    /// [`Self::classify_exact`] (the same answer, tested).
    #[must_use]
    pub(crate) fn classify(&self, p: V2) -> SurfaceKind {
        let Some(cell) = self.coarse_cell(p) else {
            return SurfaceKind::Ground;
        };
        match self.fine_entry(p, cell) {
            None => SurfaceKind::Ground,
            Some(k) if k == SurfaceKind::Road as u8 => SurfaceKind::Road,
            Some(k) if k == SurfaceKind::Sidewalk as u8 => SurfaceKind::Sidewalk,
            Some(k) if k == SurfaceKind::Ground as u8 => SurfaceKind::Ground,
            Some(_) => self.classify_cell(p, cell.0, cell.1),
        }
    }

    /// Classifies the ground at `p` by the point-to-segment distances alone.
    #[cfg(test)]
    #[must_use]
    pub(crate) fn classify_exact(&self, p: V2) -> SurfaceKind {
        self.coarse_cell(p)
            .map_or(SurfaceKind::Ground, |(cx, cy)| self.classify_cell(p, cx, cy))
    }

    /// [`Self::classify_exact`] for a point in coarse cell `(cx, cy)`.
    fn classify_cell(&self, p: V2, cx: usize, cy: usize) -> SurfaceKind {
        // Squared distances throughout: a candidate costs no square root (one for the marking
        // at the end).
        let mut inside = false;
        let mut near = false; // within some strip's half width + the sidewalk
        let mut mark: Option<(f64, f64)> = None; // (squared distance, station) to the nearest marked strip
        let sidewalk = self.sidewalk_width_m;
        for &i in self.cell_items(cx, cy) {
            let seg = &self.segments[i as usize];
            // Cheap rejection: outside the segment's box grown by its reach.
            let r = seg.half_width_m + sidewalk;
            if p.x < seg.lo.x - r || p.x > seg.hi.x + r || p.y < seg.lo.y - r || p.y > seg.hi.y + r {
                continue;
            }
            let ap = p - seg.a;
            let t = ap.dot(&seg.ab_over_len2).clamp(0.0, 1.0);
            let foot = seg.a + (seg.b - seg.a) * t;
            let d2 = (p - foot).norm_squared();
            if d2 <= seg.half_width_m * seg.half_width_m {
                inside = true;
                if self.strips[seg.strip as usize].markings && mark.is_none_or(|(md2, _)| d2 < md2) {
                    mark = Some((d2, seg.s0 + t * seg.len));
                }
            } else if d2 < r * r {
                near = true;
            }
        }
        if inside {
            if let Some((d2, s)) = mark {
                let d = d2.sqrt();
                if d < LINE_HALF_WIDTH_M {
                    let painted = match self.centre_line {
                        CentreLine::Solid => true,
                        CentreLine::Dashed => s.rem_euclid(9.0) < 3.0,
                    };
                    if painted {
                        return SurfaceKind::CentreLine;
                    }
                } else if (d - self.lane_width_m).abs() < LINE_HALF_WIDTH_M {
                    return SurfaceKind::EdgeLine;
                }
            }
            SurfaceKind::Road
        } else if near {
            SurfaceKind::Sidewalk
        } else {
            SurfaceKind::Ground
        }
    }

    /// Whether the convex polygon `corners` keeps at least `clearance_m` beyond the half width
    /// of every strip.
    #[must_use]
    pub(crate) fn polygon_is_clear(&self, corners: &[V2], clearance_m: f64) -> bool {
        let mut lo = corners[0];
        let mut hi = corners[0];
        for c in corners {
            lo = lo.inf(c);
            hi = hi.sup(c);
        }
        let centre = (lo + hi) * 0.5;
        let radius = (hi - lo).norm() * 0.5;
        let (c0, c1) = Self::cell_range_of(self.origin, self.nx, self.ny, lo, hi, clearance_m + 0.1);
        for cy in c0.1..=c1.1 {
            for cx in c0.0..=c1.0 {
                for &i in self.cell_items(cx, cy) {
                    let seg = &self.segments[i as usize];
                    let need = self.strips[seg.strip as usize].half_width_m + clearance_m;
                    // Cheap rejection with the polygon's bounding circle.
                    if point_segment_distance(centre, seg.a, seg.b) - radius >= need {
                        continue;
                    }
                    if segment_polygon_distance(seg.a, seg.b, corners) < need {
                        return false;
                    }
                }
            }
        }
        true
    }
}

fn point_segment_distance(p: V2, a: V2, b: V2) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    if len2 < 1e-18 {
        return (p - a).norm();
    }
    let t = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

fn cross(a: V2, b: V2) -> f64 {
    a.x * b.y - a.y * b.x
}

fn segments_intersect(a: V2, b: V2, c: V2, d: V2) -> bool {
    let d1 = cross(b - a, c - a);
    let d2 = cross(b - a, d - a);
    let d3 = cross(d - c, a - c);
    let d4 = cross(d - c, b - c);
    d1 * d2 < 0.0 && d3 * d4 < 0.0
}

/// The distance from segment `ab` to the convex polygon `poly` (0 when they overlap).
#[must_use]
pub(crate) fn segment_polygon_distance(a: V2, b: V2, poly: &[V2]) -> f64 {
    if point_in_convex(a, poly) || point_in_convex(b, poly) {
        return 0.0;
    }
    let n = poly.len();
    let mut best = f64::INFINITY;
    for i in 0..n {
        let (c, d) = (poly[i], poly[(i + 1) % n]);
        if segments_intersect(a, b, c, d) {
            return 0.0;
        }
        best = best
            .min(point_segment_distance(a, c, d))
            .min(point_segment_distance(b, c, d))
            .min(point_segment_distance(c, a, b));
    }
    best
}

/// Whether `p` lies inside the convex polygon `poly` (either winding).
#[must_use]
pub(crate) fn point_in_convex(p: V2, poly: &[V2]) -> bool {
    let n = poly.len();
    let mut sign = 0.0;
    for i in 0..n {
        let c = cross(poly[(i + 1) % n] - poly[i], p - poly[i]);
        if c.abs() < 1e-12 {
            continue;
        }
        if sign == 0.0 {
            sign = c.signum();
        } else if c.signum() != sign {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight_road() -> SurfaceMap {
        let line = Polyline::new(vec![V2::new(0.0, 0.0), V2::new(100.0, 0.0)]).expect("line");
        SurfaceMap::from_strips(
            vec![Strip {
                line,
                half_width_m: 5.7,
                markings: true,
            }],
            3.5,
            3.0,
            CentreLine::Dashed,
        )
    }

    #[test]
    fn cross_section_of_a_straight_road() {
        let m = straight_road();
        assert_eq!(m.classify(V2::new(1.0, 0.0)), SurfaceKind::CentreLine);
        assert_eq!(m.classify(V2::new(5.0, 0.0)), SurfaceKind::Road); // in a dash gap
        assert_eq!(m.classify(V2::new(10.0, -3.5)), SurfaceKind::EdgeLine);
        assert_eq!(m.classify(V2::new(10.0, 1.75)), SurfaceKind::Road);
        assert_eq!(m.classify(V2::new(10.0, 7.0)), SurfaceKind::Sidewalk);
        assert_eq!(m.classify(V2::new(10.0, -9.0)), SurfaceKind::Ground);
        assert_eq!(m.classify(V2::new(-500.0, 0.0)), SurfaceKind::Ground);
        assert!(SurfaceKind::EdgeLine.is_drivable() && !SurfaceKind::Sidewalk.is_drivable());
    }

    /// The fine raster's answer is the segment test's everywhere: on a dense lattice offset
    /// from the raster (so points fall on all sides of cell edges) and on random points, over
    /// a whole town with junctions, bends and a dashed centre line.
    #[test]
    fn the_fine_raster_agrees_with_the_segment_test() {
        use rand::{RngExt as _, SeedableRng as _};
        let world = crate::World::new(&TownSpec::builtin("town10").expect("town"), 1).expect("world");
        let m = &world.surface;
        let (lo, hi) = m.bounds();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut in_blocks, mut sure, mut kinds) = (0usize, 0usize, std::collections::HashSet::new());
        let mut check = |p: V2| {
            let (fast, exact) = (m.classify(p), m.classify_exact(p));
            assert_eq!(fast, exact, "at ({}, {})", p.x, p.y);
            kinds.insert(exact);
            if let Some(entry) = m.coarse_cell(p).and_then(|cell| m.fine_entry(p, cell)) {
                in_blocks += 1;
                sure += usize::from(entry != UNSURE);
            }
        };
        let mut y = lo.y - 3.0;
        while y < hi.y + 3.0 {
            let mut x = lo.x - 3.0;
            while x < hi.x + 3.0 {
                check(V2::new(x, y));
                x += 0.37;
            }
            y += 1.13;
        }
        for _ in 0..200_000 {
            check(V2::new(
                rng.random_range(lo.x..hi.x),
                rng.random_range(lo.y..hi.y),
            ));
        }
        assert_eq!(kinds.len(), 5, "every kind met: {kinds:?}");
        // Most points near roads are answered by the raster (the point of it).
        assert!(sure * 20 > in_blocks * 17, "{sure} of {in_blocks} sure");
    }

    #[test]
    fn polygon_clearance_is_exact_for_a_box_beside_the_road() {
        let m = straight_road();
        let corners = [
            V2::new(40.0, 10.0),
            V2::new(50.0, 10.0),
            V2::new(50.0, 20.0),
            V2::new(40.0, 20.0),
        ];
        assert!(m.polygon_is_clear(&corners, 10.0 - 5.7 - 1e-9));
        assert!(!m.polygon_is_clear(&corners, 10.0 - 5.7 + 1e-9));
        let over = [
            V2::new(40.0, -1.0),
            V2::new(50.0, -1.0),
            V2::new(50.0, 1.0),
            V2::new(40.0, 1.0),
        ];
        assert!(!m.polygon_is_clear(&over, 0.0));
        assert!(m.polygon_is_clear(&corners.map(|c| c + V2::new(0.0, 500.0)), 5.0));
    }
}
