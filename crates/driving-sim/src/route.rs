//! Routes on the lane graph: Dijkstra between lanes, the dense route polyline, and CIL's
//! high-level instructions along it.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use dataset::Instruction;

use crate::polyline::Polyline;
use crate::road_graph::{LaneId, LaneKind, RoadGraph, Turn};

/// How far ahead of a junction the turn instruction is issued, metres of route.
pub const INSTRUCTION_LEAD_M: f64 = 20.0;

/// Where a route starts on its first lane, metres from the lane's start.
const START_STATION_M: f64 = 2.0;

/// One sample of a route.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoutePoint {
    /// World position (x east, y north), metres.
    pub position_m: [f64; 2],
    /// Heading, radians counter-clockwise from +x.
    pub heading_rad: f64,
    /// Distance along the route, metres.
    pub station_m: f64,
    /// The instruction in force here.
    pub instruction: Instruction,
}

/// A route: a lane sequence and its centre path.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    lanes: Vec<LaneId>,
    /// `(lane, route station where it starts, station on the lane at that point)`.
    pieces: Vec<(LaneId, f64, f64)>,
    line: Polyline,
    /// `(start, end, instruction)` station intervals of the turn instructions.
    commands: Vec<(f64, f64, Instruction)>,
    points: Vec<RoutePoint>,
}

/// The instruction a connector's turn asks for.
#[must_use]
pub fn instruction_of(turn: Turn) -> Instruction {
    match turn {
        Turn::Follow => Instruction::FollowLane,
        Turn::Left => Instruction::Left,
        Turn::Right => Instruction::Right,
        Turn::Straight => Instruction::Straight,
    }
}

impl Route {
    /// The route along `lanes` (each a successor of the one before), from 2 m into the first
    /// lane to `end_fraction` of the last lane's length.
    ///
    /// Returns `None` for an empty or disconnected sequence.
    #[must_use]
    pub fn along(graph: &RoadGraph, lanes: &[LaneId], end_fraction: f64) -> Option<Self> {
        let (&first, &last) = (lanes.first()?, lanes.last()?);
        for w in lanes.windows(2) {
            if !graph.lanes[w[0]].successors.contains(&w[1]) {
                return None;
            }
        }
        let mut line: Option<Polyline> = None;
        let mut pieces = Vec::with_capacity(lanes.len());
        let mut commands = Vec::new();
        let mut station = 0.0;
        for (i, &lane) in lanes.iter().enumerate() {
            let path = &graph.lanes[lane].path;
            let s0 = if i == 0 {
                START_STATION_M.min(path.length_m() / 2.0)
            } else {
                0.0
            };
            let s1 = if lane == last && i + 1 == lanes.len() {
                (path.length_m() * end_fraction.clamp(0.05, 1.0))
                    .max(s0 + 1.0)
                    .min(path.length_m())
            } else {
                path.length_m()
            };
            let piece = path.slice(s0, s1)?;
            pieces.push((lane, station, s0));
            if let LaneKind::Connector { node, turn } = graph.lanes[lane].kind
                && graph.nodes[node].is_junction()
            {
                commands.push((
                    (station - INSTRUCTION_LEAD_M).max(0.0),
                    station + piece.length_m(),
                    instruction_of(turn),
                ));
            }
            station += piece.length_m();
            match &mut line {
                None => line = Some(piece),
                Some(l) => l.extend(&piece),
            }
        }
        let _ = first;
        let line = line?.resampled(1.0);
        let mut route = Self {
            lanes: lanes.to_vec(),
            pieces,
            line,
            commands,
            points: Vec::new(),
        };
        route.points = route
            .line
            .points()
            .iter()
            .zip(route.line.stations())
            .map(|(p, &s)| RoutePoint {
                position_m: [p.x, p.y],
                heading_rad: route.line.heading_at(s),
                station_m: s,
                instruction: route.instruction_at(s),
            })
            .collect();
        Some(route)
    }

    /// The lanes travelled, in order.
    #[must_use]
    pub fn lanes(&self) -> &[LaneId] {
        &self.lanes
    }

    /// The dense samples (about one per metre).
    #[must_use]
    pub fn points(&self) -> &[RoutePoint] {
        &self.points
    }

    /// Length, metres.
    #[must_use]
    pub fn length_m(&self) -> f64 {
        self.line.length_m()
    }

    pub(crate) fn line(&self) -> &Polyline {
        &self.line
    }

    /// The instruction in force at route station `s`.
    #[must_use]
    pub fn instruction_at(&self, station_m: f64) -> Instruction {
        self.commands
            .iter()
            .find(|(a, b, _)| station_m >= *a && station_m <= *b)
            .map_or(Instruction::FollowLane, |c| c.2)
    }

    /// The lane at route station `s` and the station on that lane.
    #[must_use]
    pub fn lane_at(&self, station_m: f64) -> (LaneId, f64) {
        let i = self
            .pieces
            .partition_point(|p| p.1 <= station_m)
            .saturating_sub(1);
        let (lane, start, lane_s0) = self.pieces[i];
        (lane, lane_s0 + (station_m - start))
    }

    /// `(lane, route station where it starts)` for every piece.
    pub(crate) fn pieces(&self) -> impl Iterator<Item = (LaneId, f64)> + '_ {
        self.pieces.iter().map(|p| (p.0, p.1))
    }
}

/// The shortest lane sequence from `from` to `to` (Dijkstra on lane lengths).
#[must_use]
pub fn shortest_lanes(graph: &RoadGraph, from: LaneId, to: LaneId) -> Option<Vec<LaneId>> {
    let n = graph.lanes.len();
    if from >= n || to >= n {
        return None;
    }
    let mut dist = vec![u64::MAX; n];
    let mut prev = vec![usize::MAX; n];
    let mut heap = BinaryHeap::new();
    dist[from] = 0;
    heap.push(Reverse((0u64, from)));
    while let Some(Reverse((d, l))) = heap.pop() {
        if l == to {
            break;
        }
        if d > dist[l] {
            continue;
        }
        for &m in &graph.lanes[l].successors {
            #[expect(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                reason = "millimetres of a town"
            )]
            let nd = d + (graph.lanes[m].length_m() * 1000.0) as u64;
            if nd < dist[m] {
                dist[m] = nd;
                prev[m] = l;
                heap.push(Reverse((nd, m)));
            }
        }
    }
    if dist[to] == u64::MAX {
        return None;
    }
    let mut out = vec![to];
    let mut l = to;
    while l != from {
        l = prev[l];
        out.push(l);
    }
    out.reverse();
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::road_graph::layout_rng;
    use crate::town::TownSpec;

    #[test]
    fn planned_routes_are_continuous_and_carry_turn_instructions() {
        let spec = TownSpec::builtin("town01").expect("town");
        let g = RoadGraph::generate(&spec, &mut layout_rng(1)).expect("graph");
        let mut turns = 0;
        for (from, to) in [(0, 9), (3, 20), (12, 1)] {
            let lanes = shortest_lanes(&g, from, to).expect("route exists");
            assert_eq!((lanes[0], lanes[lanes.len() - 1]), (from, to));
            let r = Route::along(&g, &lanes, 0.5).expect("route");
            for w in r.points().windows(2) {
                let d = ((w[1].position_m[0] - w[0].position_m[0]).powi(2)
                    + (w[1].position_m[1] - w[0].position_m[1]).powi(2))
                .sqrt();
                assert!(d <= 1.0 + 1e-9, "gap of {d} m");
            }
            for (lane, start) in r.pieces() {
                if let LaneKind::Connector { node, turn } = g.lanes[lane].kind
                    && g.nodes[node].is_junction()
                {
                    turns += 1;
                    assert_eq!(r.instruction_at(start + 0.5), instruction_of(turn));
                    assert_eq!(
                        r.instruction_at(start - INSTRUCTION_LEAD_M + 1.0),
                        instruction_of(turn)
                    );
                }
            }
            let (lane, s) = r.lane_at(r.length_m() * 0.5);
            let p = g.lanes[lane].path.point_at(s);
            let q = r.line().point_at(r.length_m() * 0.5);
            assert!((p - q).norm() < 0.05);
        }
        assert!(turns > 0);
        assert!(Route::along(&g, &[0, 0], 0.5).is_none());
    }
}
