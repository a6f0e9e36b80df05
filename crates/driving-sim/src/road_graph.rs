//! The road network: nodes (junctions and bends), two-lane edges, and the directed lane graph
//! with its connectors through every node.
//!
//! Traffic drives on the right. A junction is a node with three or more roads (T or X); a bend
//! is a node with two, joined by a curve of the spec's corner radius. Every lane is a polyline
//! (`path`); a connector is a cubic curve from an incoming lane's end to an outgoing lane's start
//! that is a circular arc for symmetric turns.

use std::collections::VecDeque;

use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::error::{LayoutDefect, SimError};
use crate::polyline::{Polyline, V2, arc, connector, wrap_angle};
use crate::town::{LayoutKind, TownSpec};

/// Index of a node of a [`RoadGraph`].
pub type NodeId = usize;
/// Index of an edge (a two-lane road between two nodes) of a [`RoadGraph`].
pub type EdgeId = usize;
/// Index of a lane (a directed path) of a [`RoadGraph`].
pub type LaneId = usize;

/// What a connector does at its node.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Turn {
    /// Through a bend (a node of two roads): no choice, "follow lane".
    Follow,
    /// Left at a junction.
    Left,
    /// Right at a junction.
    Right,
    /// Straight on at a junction.
    Straight,
}

/// A lane's role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaneKind {
    /// One direction of an edge: `forward` runs from the edge's node `a` to `b`.
    Road {
        /// The edge.
        edge: EdgeId,
        /// Direction along the edge.
        forward: bool,
    },
    /// A path through a node from one road lane to another.
    Connector {
        /// The node.
        node: NodeId,
        /// The manoeuvre.
        turn: Turn,
    },
}

/// One directed lane.
#[derive(Debug, Clone)]
pub struct Lane {
    /// Role of the lane.
    pub kind: LaneKind,
    pub(crate) path: Polyline,
    /// Lanes that may follow this one.
    pub successors: Vec<LaneId>,
    /// Lanes that may precede this one.
    pub predecessors: Vec<LaneId>,
}

impl Lane {
    /// Length of the lane's centre path, metres.
    #[must_use]
    pub fn length_m(&self) -> f64 {
        self.path.length_m()
    }

    /// The node a connector passes through.
    #[must_use]
    pub fn connector_node(&self) -> Option<NodeId> {
        match self.kind {
            LaneKind::Connector { node, .. } => Some(node),
            LaneKind::Road { .. } => None,
        }
    }
}

/// A node: a junction (3–4 roads) or a bend (2 roads).
#[derive(Debug, Clone)]
pub struct Node {
    /// World position (x east, y north), metres.
    pub position_m: [f64; 2],
    /// Incident edges.
    pub edges: Vec<EdgeId>,
    /// Distance from the node at which the incident lanes end, metres.
    pub trim_m: f64,
}

impl Node {
    /// Whether the node is a junction (three or more roads).
    #[must_use]
    pub fn is_junction(&self) -> bool {
        self.edges.len() >= 3
    }
}

/// A two-lane road between two nodes.
#[derive(Debug, Clone)]
pub struct Edge {
    /// Start node.
    pub a: NodeId,
    /// End node.
    pub b: NodeId,
    pub(crate) centreline: Polyline,
    /// The centreline between the two nodes' trims (where markings are painted).
    pub(crate) trimmed: Polyline,
    /// The lanes `[a → b, b → a]`.
    pub lanes: [LaneId; 2],
}

/// The road network of a town.
#[derive(Debug, Clone)]
pub struct RoadGraph {
    /// Nodes.
    pub nodes: Vec<Node>,
    /// Edges.
    pub edges: Vec<Edge>,
    /// Lanes: road lanes `2e` (forward) and `2e + 1` (backward) first, then connectors.
    pub lanes: Vec<Lane>,
    /// For each connector lane, the connectors of the same node it conflicts with (sorted).
    pub(crate) conflicts: Vec<Vec<LaneId>>,
    /// Lane width, metres.
    pub lane_width_m: f64,
    /// Half width of the paved road, metres.
    pub road_half_width_m: f64,
}

/// A candidate edge before geometry: endpoints and sagitta.
struct EdgeDraft {
    a: NodeId,
    b: NodeId,
    sagitta_right_m: f64,
}

const SAMPLE_STEP_M: f64 = 1.0;
const MIN_JUNCTION_GAP_RAD: f64 = 50.0 * std::f64::consts::PI / 180.0;
const MIN_BEND_GAP_RAD: f64 = 60.0 * std::f64::consts::PI / 180.0;
const MIN_LANE_LENGTH_M: f64 = 12.0;
const STRAIGHT_LIMIT_RAD: f64 = 35.0 * std::f64::consts::PI / 180.0;
const MAX_ATTEMPTS: usize = 60;

impl RoadGraph {
    /// Generates the network of `spec` from `rng`, retrying until it is valid.
    ///
    /// # Errors
    /// [`SimError::Layout`] when no valid network was found.
    pub(crate) fn generate(spec: &TownSpec, rng: &mut ChaCha8Rng) -> Result<Self, SimError> {
        let attempt = |rng: &mut ChaCha8Rng| {
            let (positions, drafts) = match spec.layout.kind {
                LayoutKind::Grid => grid_drafts(spec, rng),
                LayoutKind::Radial => radial_drafts(spec, rng),
            };
            let drafts = drop_edges(positions.len(), drafts, spec.layout.drop_edge_probability, rng);
            Self::build(spec, &positions, &drafts)
        };
        let mut last = attempt(rng);
        for _ in 1..MAX_ATTEMPTS {
            if last.is_ok() {
                break;
            }
            last = attempt(rng);
        }
        last.map_err(|reason| SimError::Layout {
            town: spec.name.clone(),
            attempts: MAX_ATTEMPTS,
            reason,
        })
    }

    fn build(spec: &TownSpec, positions: &[V2], drafts: &[EdgeDraft]) -> Result<Self, LayoutDefect> {
        let lw = spec.road.lane_width_m;
        let w = spec.road_half_width_m();
        let mut nodes: Vec<Node> = positions
            .iter()
            .map(|p| Node {
                position_m: [p.x, p.y],
                edges: Vec::new(),
                trim_m: 0.0,
            })
            .collect();
        let mut lines = Vec::with_capacity(drafts.len());
        for (e, d) in drafts.iter().enumerate() {
            let line = arc(positions[d.a], positions[d.b], d.sagitta_right_m, SAMPLE_STEP_M)
                .ok_or(LayoutDefect::CoincidentNodes { edge: e })?;
            nodes[d.a].edges.push(e);
            nodes[d.b].edges.push(e);
            lines.push(line);
        }
        // Outgoing tangent of edge `e` at node `n`.
        let out_dir = |e: EdgeId, n: NodeId| -> V2 {
            let line: &Polyline = &lines[e];
            if drafts[e].a == n {
                line.direction_at(0.0)
            } else {
                -line.direction_at(line.length_m())
            }
        };
        for (n, node) in nodes.iter_mut().enumerate() {
            let deg = node.edges.len();
            if deg < 2 {
                return Err(LayoutDefect::DeadEnd { node: n });
            }
            let mut angles: Vec<f64> = node
                .edges
                .iter()
                .map(|&e| {
                    let d = out_dir(e, n);
                    d.y.atan2(d.x)
                })
                .collect();
            angles.sort_by(f64::total_cmp);
            let gaps: Vec<f64> = (0..deg)
                .map(|i| {
                    let next = if i + 1 < deg {
                        angles[i + 1]
                    } else {
                        angles[0] + std::f64::consts::TAU
                    };
                    next - angles[i]
                })
                .collect();
            let min_gap = gaps.iter().copied().fold(f64::INFINITY, f64::min);
            if deg >= 3 {
                if min_gap < MIN_JUNCTION_GAP_RAD {
                    return Err(LayoutDefect::NarrowJunction {
                        node: n,
                        gap_rad: min_gap,
                    });
                }
                let need = gaps
                    .iter()
                    .map(|g| {
                        if *g >= std::f64::consts::PI {
                            0.0
                        } else {
                            w / (g / 2.0).tan()
                        }
                    })
                    .fold(w, f64::max);
                node.trim_m = need + spec.road.junction_margin_m;
            } else {
                if min_gap < MIN_BEND_GAP_RAD {
                    return Err(LayoutDefect::SharpBend {
                        node: n,
                        gap_rad: min_gap,
                    });
                }
                let turn = std::f64::consts::PI - min_gap;
                node.trim_m = if turn < 3f64.to_radians() {
                    2.0
                } else {
                    spec.layout.corner_radius_m * (turn / 2.0).tan()
                };
            }
        }
        let mut edges = Vec::with_capacity(drafts.len());
        let mut lanes: Vec<Lane> = Vec::new();
        for (e, d) in drafts.iter().enumerate() {
            let line = &lines[e];
            let (ta, tb) = (nodes[d.a].trim_m, nodes[d.b].trim_m);
            if line.length_m() - ta - tb < MIN_LANE_LENGTH_M {
                return Err(LayoutDefect::ShortEdge {
                    edge: e,
                    length_m: line.length_m(),
                    needed_m: ta + tb + MIN_LANE_LENGTH_M,
                });
            }
            let trimmed = line
                .slice(ta, line.length_m() - tb)
                .ok_or(LayoutDefect::VanishedEdge { edge: e })?;
            let fwd = trimmed.offset_right(lw / 2.0);
            let bwd = trimmed.reversed().offset_right(lw / 2.0);
            lanes.push(Lane {
                kind: LaneKind::Road {
                    edge: e,
                    forward: true,
                },
                path: fwd,
                successors: Vec::new(),
                predecessors: Vec::new(),
            });
            lanes.push(Lane {
                kind: LaneKind::Road {
                    edge: e,
                    forward: false,
                },
                path: bwd,
                successors: Vec::new(),
                predecessors: Vec::new(),
            });
            edges.push(Edge {
                a: d.a,
                b: d.b,
                centreline: line.clone(),
                trimmed,
                lanes: [2 * e, 2 * e + 1],
            });
        }
        // Connectors through every node.
        let n_road_lanes = lanes.len();
        for (n, node) in nodes.iter().enumerate() {
            let incoming: Vec<LaneId> = node
                .edges
                .iter()
                .map(|&e| {
                    if edges[e].b == n {
                        edges[e].lanes[0]
                    } else {
                        edges[e].lanes[1]
                    }
                })
                .collect();
            let outgoing: Vec<LaneId> = node
                .edges
                .iter()
                .map(|&e| {
                    if edges[e].a == n {
                        edges[e].lanes[0]
                    } else {
                        edges[e].lanes[1]
                    }
                })
                .collect();
            for (i, &lin) in incoming.iter().enumerate() {
                for (j, &lout) in outgoing.iter().enumerate() {
                    if i == j {
                        continue; // no U-turns
                    }
                    let pin = &lanes[lin].path;
                    let pout = &lanes[lout].path;
                    let d0 = pin.direction_at(pin.length_m());
                    let d3 = pout.direction_at(0.0);
                    let path = connector(pin.end(), d0, pout.start(), d3, 1.0)
                        .ok_or(LayoutDefect::DegenerateConnector { node: n })?;
                    let phi = wrap_angle(d3.y.atan2(d3.x) - d0.y.atan2(d0.x));
                    let turn = if !node.is_junction() {
                        Turn::Follow
                    } else if phi.abs() < STRAIGHT_LIMIT_RAD {
                        Turn::Straight
                    } else if phi > 0.0 {
                        Turn::Left
                    } else {
                        Turn::Right
                    };
                    let id = lanes.len();
                    lanes.push(Lane {
                        kind: LaneKind::Connector { node: n, turn },
                        path,
                        successors: vec![lout],
                        predecessors: vec![lin],
                    });
                    lanes[lin].successors.push(id);
                    lanes[lout].predecessors.push(id);
                }
            }
        }
        let conflicts = connector_conflicts(&lanes, n_road_lanes);
        Ok(Self {
            nodes,
            edges,
            lanes,
            conflicts,
            lane_width_m: lw,
            road_half_width_m: w,
        })
    }

    /// The node a road lane leads into, if it is a road lane.
    #[must_use]
    pub fn lane_end_node(&self, lane: LaneId) -> Option<NodeId> {
        match self.lanes[lane].kind {
            LaneKind::Road { edge, forward } => Some(if forward {
                self.edges[edge].b
            } else {
                self.edges[edge].a
            }),
            LaneKind::Connector { .. } => None,
        }
    }

    /// Whether connectors `a` and `b` (of the same node) may not be used at the same time.
    #[must_use]
    pub fn connectors_conflict(&self, a: LaneId, b: LaneId) -> bool {
        self.conflicts.get(a).is_some_and(|c| c.binary_search(&b).is_ok())
    }

    /// Total length of the road lanes' centre paths (both directions), metres.
    #[must_use]
    pub fn road_length_m(&self) -> f64 {
        self.edges.iter().map(|e| e.centreline.length_m()).sum()
    }

    /// The connector from `from` to its successor `to` when `from` is a road lane.
    #[must_use]
    pub fn connector_between(&self, from: LaneId, to: LaneId) -> Option<LaneId> {
        self.lanes[from]
            .successors
            .iter()
            .copied()
            .find(|&c| self.lanes[c].successors.contains(&to))
    }
}

fn connector_conflicts(lanes: &[Lane], first_connector: usize) -> Vec<Vec<LaneId>> {
    let mut out = vec![Vec::new(); lanes.len()];
    for a in first_connector..lanes.len() {
        for b in (a + 1)..lanes.len() {
            let (la, lb) = (&lanes[a], &lanes[b]);
            if la.connector_node() != lb.connector_node() {
                continue;
            }
            if la.predecessors == lb.predecessors {
                continue; // same entry: ordered by car following
            }
            let merge = la.successors == lb.successors;
            let close = merge || {
                let pb = lb.path.resampled(0.5);
                la.path
                    .resampled(0.5)
                    .points()
                    .iter()
                    .any(|p| pb.points().iter().any(|q| (p - q).norm() < 2.6))
            };
            if close {
                out[a].push(b);
                out[b].push(a);
            }
        }
    }
    for v in &mut out {
        v.sort_unstable();
    }
    out
}

fn uniform(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..r[1])
    } else {
        r[0]
    }
}

fn curved_sagitta(spec: &TownSpec, chord_m: f64, rng: &mut ChaCha8Rng) -> f64 {
    if rng.random_bool(spec.layout.curved_edge_probability) {
        let s = uniform(rng, spec.layout.sagitta_m).min(0.12 * chord_m);
        if rng.random_bool(0.5) { s } else { -s }
    } else {
        0.0
    }
}

fn grid_drafts(spec: &TownSpec, rng: &mut ChaCha8Rng) -> (Vec<V2>, Vec<EdgeDraft>) {
    let [bx, by] = spec.layout.blocks;
    let mut xs = vec![0.0];
    for _ in 0..bx {
        let last = xs[xs.len() - 1];
        xs.push(last + uniform(rng, spec.layout.block_size_m));
    }
    let mut ys = vec![0.0];
    for _ in 0..by {
        let last = ys[ys.len() - 1];
        ys.push(last + uniform(rng, spec.layout.block_size_m));
    }
    let (cx, cy) = (xs[bx] / 2.0, ys[by] / 2.0);
    let j = spec.layout.jitter_m;
    let id = |i: usize, k: usize| k * (bx + 1) + i;
    let mut positions = Vec::with_capacity((bx + 1) * (by + 1));
    for &y in &ys {
        for &x in &xs {
            let (jx, jy) = if j > 0.0 {
                (rng.random_range(-j..j), rng.random_range(-j..j))
            } else {
                (0.0, 0.0)
            };
            positions.push(V2::new(x - cx + jx, y - cy + jy));
        }
    }
    let mut drafts = Vec::new();
    for k in 0..=by {
        for i in 0..=bx {
            if i < bx {
                let (a, b) = (id(i, k), id(i + 1, k));
                let s = curved_sagitta(spec, (positions[b] - positions[a]).norm(), rng);
                drafts.push(EdgeDraft {
                    a,
                    b,
                    sagitta_right_m: s,
                });
            }
            if k < by {
                let (a, b) = (id(i, k), id(i, k + 1));
                let s = curved_sagitta(spec, (positions[b] - positions[a]).norm(), rng);
                drafts.push(EdgeDraft {
                    a,
                    b,
                    sagitta_right_m: s,
                });
            }
        }
    }
    (positions, drafts)
}

fn radial_drafts(spec: &TownSpec, rng: &mut ChaCha8Rng) -> (Vec<V2>, Vec<EdgeDraft>) {
    let l = &spec.layout;
    let (rings, spokes) = (l.rings, l.spokes);
    let id = |k: usize, j: usize| k * spokes + j;
    let dtheta = std::f64::consts::TAU / spokes as f64;
    let mut positions = Vec::with_capacity(rings * spokes);
    for k in 0..rings {
        let r = l.inner_radius_m + k as f64 * l.ring_spacing_m;
        for j in 0..spokes {
            let t = j as f64 * dtheta;
            positions.push(V2::new(r * t.cos(), r * t.sin()));
        }
    }
    let mut drafts = Vec::new();
    for k in 0..rings {
        let r = l.inner_radius_m + k as f64 * l.ring_spacing_m;
        for j in 0..spokes {
            // Counter-clockwise along the ring: outward is to the right of the chord.
            drafts.push(EdgeDraft {
                a: id(k, j),
                b: id(k, (j + 1) % spokes),
                sagitta_right_m: r * (1.0 - (dtheta / 2.0).cos()),
            });
            if k + 1 < rings {
                let (a, b) = (id(k, j), id(k + 1, j));
                let s = curved_sagitta(spec, (positions[b] - positions[a]).norm(), rng);
                drafts.push(EdgeDraft {
                    a,
                    b,
                    sagitta_right_m: s,
                });
            }
        }
    }
    (positions, drafts)
}

/// Removes edges at random, never leaving a node with fewer than two roads or splitting the
/// network.
fn drop_edges(n_nodes: usize, drafts: Vec<EdgeDraft>, p: f64, rng: &mut ChaCha8Rng) -> Vec<EdgeDraft> {
    if p <= 0.0 {
        return drafts;
    }
    let mut alive = vec![true; drafts.len()];
    let mut degree = vec![0usize; n_nodes];
    for d in &drafts {
        degree[d.a] += 1;
        degree[d.b] += 1;
    }
    let mut order: Vec<usize> = (0..drafts.len()).collect();
    // Fisher–Yates with the seeded stream.
    for i in (1..order.len()).rev() {
        let k = rng.random_range(0..=i);
        order.swap(i, k);
    }
    for e in order {
        let d = &drafts[e];
        if !rng.random_bool(p) || degree[d.a] < 3 || degree[d.b] < 3 {
            continue;
        }
        alive[e] = false;
        if connected(n_nodes, &drafts, &alive) {
            degree[d.a] -= 1;
            degree[d.b] -= 1;
        } else {
            alive[e] = true;
        }
    }
    drafts
        .into_iter()
        .zip(alive)
        .filter_map(|(d, a)| a.then_some(d))
        .collect()
}

fn connected(n_nodes: usize, drafts: &[EdgeDraft], alive: &[bool]) -> bool {
    let mut adj = vec![Vec::new(); n_nodes];
    for (d, &a) in drafts.iter().zip(alive) {
        if a {
            adj[d.a].push(d.b);
            adj[d.b].push(d.a);
        }
    }
    let mut seen = vec![false; n_nodes];
    let mut queue = VecDeque::from([0]);
    seen[0] = true;
    while let Some(n) = queue.pop_front() {
        for &m in &adj[n] {
            if !seen[m] {
                seen[m] = true;
                queue.push_back(m);
            }
        }
    }
    seen.iter().all(|&s| s)
}

/// A seeded generator for the layout, independent of every other stream.
#[must_use]
pub(crate) fn layout_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0x4C41_594F_5554)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph(name: &str) -> RoadGraph {
        let spec = TownSpec::builtin(name).expect("builtin");
        RoadGraph::generate(&spec, &mut layout_rng(spec.layout_seed.unwrap_or(0))).expect("graph")
    }

    #[test]
    fn every_builtin_town_has_a_connected_lane_graph_with_junctions() {
        for name in TownSpec::BUILTIN_NAMES {
            let g = graph(name);
            assert!(g.nodes.iter().any(Node::is_junction), "{name}: no junction");
            for (i, lane) in g.lanes.iter().enumerate() {
                assert!(!lane.successors.is_empty(), "{name}: lane {i} is a dead end");
                for &s in &lane.successors {
                    let gap = (lane.path.end() - g.lanes[s].path.start()).norm();
                    assert!(gap < 1e-6, "{name}: lane {i} → {s} jumps {gap} m");
                }
            }
            // Every lane reaches every other lane (strongly connected).
            let mut seen = vec![false; g.lanes.len()];
            let mut stack = vec![0];
            while let Some(l) = stack.pop() {
                if !std::mem::replace(&mut seen[l], true) {
                    stack.extend(g.lanes[l].successors.iter().copied());
                }
            }
            assert!(
                seen.iter().all(|&s| s),
                "{name}: lane graph not strongly connected"
            );
        }
    }

    #[test]
    fn a_rejected_layout_names_its_defect() {
        let spec = TownSpec::builtin("town01").expect("builtin");
        let line = |a, b| EdgeDraft {
            a,
            b,
            sagitta_right_m: 0.0,
        };
        let row = [V2::new(0.0, 0.0), V2::new(100.0, 0.0), V2::new(200.0, 0.0)];
        assert_eq!(
            RoadGraph::build(&spec, &row, &[line(0, 1), line(1, 2)]).err(),
            Some(LayoutDefect::DeadEnd { node: 0 })
        );
        assert_eq!(
            RoadGraph::build(&spec, &[V2::zeros(), V2::zeros()], &[line(0, 1)]).err(),
            Some(LayoutDefect::CoincidentNodes { edge: 0 })
        );
        let bend = LayoutDefect::SharpBend {
            node: 3,
            gap_rad: 30f64.to_radians(),
        };
        assert_eq!(bend.to_string(), "bend 3 turns by 150°");
    }

    #[test]
    fn junction_turns_are_classified_by_heading_change() {
        let g = graph("town01");
        let mut seen = std::collections::HashSet::new();
        for lane in &g.lanes {
            if let LaneKind::Connector { turn, .. } = lane.kind {
                seen.insert(turn);
                let h0 = lane.path.heading_at(0.0);
                let h1 = lane.path.heading_at(lane.path.length_m());
                let phi = wrap_angle(h1 - h0);
                match turn {
                    Turn::Left => assert!(phi > 0.5),
                    Turn::Right => assert!(phi < -0.5),
                    Turn::Straight => assert!(phi.abs() < 0.7),
                    Turn::Follow => {}
                }
            }
        }
        for t in [Turn::Left, Turn::Right, Turn::Straight, Turn::Follow] {
            assert!(seen.contains(&t), "town01 has no {t:?} connector");
        }
    }

    #[test]
    fn crossing_connectors_conflict_and_same_entry_ones_do_not() {
        let g = graph("town01");
        let mut any = false;
        for (a, la) in g.lanes.iter().enumerate() {
            for &b in &g.conflicts[a] {
                any = true;
                assert_ne!(la.predecessors, g.lanes[b].predecessors);
                assert!(g.connectors_conflict(b, a));
            }
        }
        assert!(any);
    }
}
