//! Moving traffic: cars that follow lanes, choose turns at random, keep their distance with the
//! intelligent driver model (IDM), slow for curves, and take turns through junctions.
//!
//! Junctions are arbitrated by [`Junctions`]: an actor (a traffic car or the ego) may enter a
//! connector only when no actor holds a conflicting connector of the same node and the exit lane
//! has room. Requests are served in a fixed order each step (the ego first, then cars by id), so
//! runs are deterministic.

use std::collections::VecDeque;

use rand::RngExt as _;
use rand_chacha::ChaCha8Rng;

use crate::objects::{CAR_LENGTH_M, CAR_WIDTH_M};
use crate::polyline::{V2, unit_from_yaw};
use crate::road_graph::{LaneId, LaneKind, NodeId, RoadGraph};

/// Who holds a junction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Actor {
    /// The ego vehicle.
    Ego,
    /// Traffic car `id`.
    Car(u32),
}

/// The holders of every junction.
#[derive(Debug, Clone)]
pub(crate) struct Junctions {
    holders: Vec<Vec<(Actor, LaneId)>>,
}

impl Junctions {
    pub(crate) fn new(graph: &RoadGraph) -> Self {
        Self {
            holders: vec![Vec::new(); graph.nodes.len()],
        }
    }

    /// Whether `actor` holds `connector`.
    pub(crate) fn holds(&self, node: NodeId, actor: Actor, connector: LaneId) -> bool {
        self.holders[node].contains(&(actor, connector))
    }

    /// Grants `connector` of `node` to `actor` if nothing conflicting is held (and `exit_free`).
    pub(crate) fn request(
        &mut self,
        graph: &RoadGraph,
        node: NodeId,
        actor: Actor,
        connector: LaneId,
        exit_free: bool,
    ) -> bool {
        if self.holds(node, actor, connector) {
            return true;
        }
        if !exit_free {
            return false;
        }
        let blocked = self.holders[node]
            .iter()
            .any(|&(a, c)| a != actor && c != connector && graph.connectors_conflict(c, connector));
        if blocked {
            return false;
        }
        self.holders[node].push((actor, connector));
        true
    }

    /// Releases everything `actor` holds at `node`.
    pub(crate) fn release(&mut self, node: NodeId, actor: Actor) {
        self.holders[node].retain(|(a, _)| *a != actor);
    }
}

/// Something other cars must not drive into.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Obstacle {
    pub(crate) actor: Actor,
    /// Centre of the footprint.
    pub(crate) centre: V2,
    pub(crate) yaw_rad: f64,
    pub(crate) speed_mps: f64,
    pub(crate) half_length_m: f64,
    pub(crate) half_width_m: f64,
}

/// IDM parameters of the traffic cars.
const IDM_ACCEL_MPS2: f64 = 1.5;
const IDM_DECEL_MPS2: f64 = 2.5;
const IDM_HEADWAY_S: f64 = 1.3;
const IDM_MIN_GAP_M: f64 = 2.5;
const MAX_BRAKE_MPS2: f64 = 8.0;
/// Lateral acceleration the traffic accepts in curves, m/s².
const TRAFFIC_LATERAL_MPS2: f64 = 2.0;
const LOOKAHEAD_M: f64 = 45.0;

/// The intelligent driver model's acceleration for speed `v`, desired `v0`, and a leader at
/// bumper gap `gap` moving at `v_lead` (none: free road).
#[must_use]
pub(crate) fn idm_accel(v: f64, v0: f64, leader: Option<(f64, f64)>, headway_s: f64, min_gap_m: f64) -> f64 {
    let free = 1.0 - (v / v0.max(0.1)).powi(4);
    let interaction = leader.map_or(0.0, |(gap, v_lead)| {
        let s_star = min_gap_m
            + (v * headway_s + v * (v - v_lead) / (2.0 * (IDM_ACCEL_MPS2 * IDM_DECEL_MPS2).sqrt())).max(0.0);
        (s_star / gap.max(0.1)).powi(2)
    });
    (IDM_ACCEL_MPS2 * (free - interaction)).clamp(-MAX_BRAKE_MPS2, IDM_ACCEL_MPS2)
}

/// The nearest obstacle ahead along `pieces` (lane, start station, station offset from me),
/// as (bumper gap, its speed along my path).
pub(crate) fn leader_along(
    graph: &RoadGraph,
    pieces: &[(LaneId, f64, f64)],
    me: V2,
    my_half_length_m: f64,
    lateral_limit_m: f64,
    obstacles: &[Obstacle],
    skip: Actor,
) -> Option<(f64, f64)> {
    let mut best: Option<(f64, f64)> = None;
    for o in obstacles {
        if o.actor == skip || (o.centre - me).norm() > LOOKAHEAD_M + 10.0 {
            continue;
        }
        for &(lane, s0, offset) in pieces {
            let path = &graph.lanes[lane].path;
            let proj = path.project_window(o.centre, s0, s0 + LOOKAHEAD_M);
            if proj.station_m < s0 - 0.01 || proj.distance_m > lateral_limit_m + o.half_width_m {
                continue;
            }
            if proj.station_m >= path.length_m() - 0.01 && lane != pieces[pieces.len() - 1].0 {
                continue; // beyond this piece: the next one sees it
            }
            let along = offset + proj.station_m - s0;
            if along <= 0.0 {
                continue;
            }
            let gap = along - my_half_length_m - o.half_length_m;
            let dir = path.smooth_direction_at(proj.station_m);
            let v_along = (o.speed_mps * unit_from_yaw(o.yaw_rad).dot(&dir)).max(0.0);
            if best.is_none_or(|(g, _)| gap < g) {
                best = Some((gap, v_along));
            }
            break;
        }
    }
    best
}

/// One traffic car.
#[derive(Debug, Clone)]
pub(crate) struct Car {
    pub(crate) id: u32,
    pub(crate) lane: LaneId,
    /// Station of the car's centre on `lane`.
    pub(crate) s_m: f64,
    pub(crate) speed_mps: f64,
    pub(crate) desired_mps: f64,
    /// The lanes after `lane`.
    pub(crate) plan: VecDeque<LaneId>,
    /// The junction node whose grant the car holds, if any.
    pub(crate) holding: Option<NodeId>,
}

impl Car {
    /// Centre and heading.
    pub(crate) fn pose(&self, graph: &RoadGraph) -> (V2, f64) {
        let path = &graph.lanes[self.lane].path;
        (path.point_at(self.s_m), path.heading_at(self.s_m))
    }

    pub(crate) fn obstacle(&self, graph: &RoadGraph) -> Obstacle {
        let (centre, yaw_rad) = self.pose(graph);
        Obstacle {
            actor: Actor::Car(self.id),
            centre,
            yaw_rad,
            speed_mps: self.speed_mps,
            half_length_m: CAR_LENGTH_M / 2.0,
            half_width_m: CAR_WIDTH_M / 2.0,
        }
    }

    /// `(lane, start station, distance from my centre)` pieces up to the lookahead.
    fn pieces(&self, graph: &RoadGraph) -> Vec<(LaneId, f64, f64)> {
        let mut out = vec![(self.lane, self.s_m, 0.0)];
        let mut acc = graph.lanes[self.lane].length_m() - self.s_m;
        for &l in &self.plan {
            if acc > LOOKAHEAD_M {
                break;
            }
            out.push((l, 0.0, acc));
            acc += graph.lanes[l].length_m();
        }
        out
    }
}

/// All traffic of a simulation.
#[derive(Debug, Clone)]
pub(crate) struct Traffic {
    pub(crate) cars: Vec<Car>,
    rng: ChaCha8Rng,
}

fn random_successor(graph: &RoadGraph, lane: LaneId, rng: &mut ChaCha8Rng) -> LaneId {
    let s = &graph.lanes[lane].successors;
    s[rng.random_range(0..s.len())]
}

/// Whether the first `room_m` of `lane` are free of obstacles.
pub(crate) fn lane_start_free(
    graph: &RoadGraph,
    lane: LaneId,
    room_m: f64,
    obstacles: &[Obstacle],
    skip: Actor,
) -> bool {
    let path = &graph.lanes[lane].path;
    obstacles.iter().all(|o| {
        if o.actor == skip || (o.centre - path.start()).norm() > room_m + 10.0 {
            return true;
        }
        let p = path.project_window(o.centre, 0.0, room_m + 5.0);
        !(p.distance_m < 1.8 && p.station_m - o.half_length_m < room_m)
    })
}

impl Traffic {
    /// `count` cars on random road lanes, at least 12 m apart and 35 m away from `keep_clear`.
    pub(crate) fn spawn(
        graph: &RoadGraph,
        count: usize,
        speed_range: [f64; 2],
        keep_clear: V2,
        mut rng: ChaCha8Rng,
    ) -> Self {
        let road_lanes: Vec<LaneId> = (0..graph.lanes.len())
            .filter(|&l| matches!(graph.lanes[l].kind, LaneKind::Road { .. }))
            .collect();
        let mut cars: Vec<Car> = Vec::with_capacity(count);
        let mut tries = 0;
        while cars.len() < count && tries < 50 * count.max(1) {
            tries += 1;
            let lane = road_lanes[rng.random_range(0..road_lanes.len())];
            let len = graph.lanes[lane].length_m();
            if len < 12.0 {
                continue;
            }
            let s = rng.random_range(4.0..len - 4.0);
            let p = graph.lanes[lane].path.point_at(s);
            if (p - keep_clear).norm() < 35.0 || cars.iter().any(|c| (c.pose(graph).0 - p).norm() < 12.0) {
                continue;
            }
            let desired = if speed_range[1] > speed_range[0] {
                rng.random_range(speed_range[0]..speed_range[1])
            } else {
                speed_range[0]
            };
            let mut plan = VecDeque::new();
            let mut last = lane;
            for _ in 0..4 {
                last = random_successor(graph, last, &mut rng);
                plan.push_back(last);
            }
            #[expect(clippy::cast_possible_truncation, reason = "at most 200 cars (validated)")]
            cars.push(Car {
                id: cars.len() as u32,
                lane,
                s_m: s,
                speed_mps: 0.0,
                desired_mps: desired,
                plan,
                holding: None,
            });
        }
        Self { cars, rng }
    }

    /// Advances every car by `dt_s`; `ego` is the ego's footprint.
    pub(crate) fn step(&mut self, graph: &RoadGraph, junctions: &mut Junctions, ego: &Obstacle, dt_s: f64) {
        let mut obstacles: Vec<Obstacle> = self.cars.iter().map(|c| c.obstacle(graph)).collect();
        obstacles.push(*ego);
        let mut accels = Vec::with_capacity(self.cars.len());
        for car in &self.cars {
            let (me, _) = car.pose(graph);
            let pieces = car.pieces(graph);
            let mut leader = leader_along(
                graph,
                &pieces,
                me,
                CAR_LENGTH_M / 2.0,
                0.9,
                &obstacles,
                Actor::Car(car.id),
            );
            // Junction: the next connector, and whether we may take it.
            let to_end = graph.lanes[car.lane].length_m() - car.s_m;
            if let Some(&next) = car.plan.front()
                && let Some(node) = graph.lanes[next].connector_node()
                && graph.nodes[node].is_junction()
            {
                let approach = (car.speed_mps * car.speed_mps / (2.0 * IDM_DECEL_MPS2) + 10.0).max(14.0);
                let actor = Actor::Car(car.id);
                let holds = junctions.holds(node, actor, next);
                if !holds && to_end < approach {
                    let exit = graph.lanes[next].successors[0];
                    let free = lane_start_free(graph, exit, CAR_LENGTH_M + 3.0, &obstacles, actor);
                    if !junctions.request(graph, node, actor, next, free) {
                        let stop_gap = to_end - CAR_LENGTH_M / 2.0 - 1.0;
                        if leader.is_none_or(|(g, _)| stop_gap < g) {
                            leader = Some((stop_gap.max(0.05), 0.0));
                        }
                    }
                }
            }
            // Curves ahead.
            let mut v0 = car.desired_mps;
            for &(lane, s0, offset) in &pieces {
                let path = &graph.lanes[lane].path;
                let mut s = s0;
                while s < path.length_m() && offset + s - s0 < 30.0 {
                    let k = path.curvature_right_at(s, 2.0).abs();
                    if k > 1e-4 {
                        let v_curve = (TRAFFIC_LATERAL_MPS2 / k).sqrt();
                        let dist = (offset + s - s0).max(0.0);
                        v0 = v0.min((v_curve * v_curve + 2.0 * IDM_DECEL_MPS2 * dist).sqrt());
                    }
                    s += 2.0;
                }
            }
            accels.push(idm_accel(car.speed_mps, v0, leader, IDM_HEADWAY_S, IDM_MIN_GAP_M));
        }
        for (car, a) in self.cars.iter_mut().zip(accels) {
            car.speed_mps = (car.speed_mps + a * dt_s).max(0.0);
            car.s_m += car.speed_mps * dt_s;
            while car.s_m > graph.lanes[car.lane].length_m() {
                car.s_m -= graph.lanes[car.lane].length_m();
                let Some(next) = car.plan.pop_front() else { break };
                car.lane = next;
                let last = car.plan.back().copied().unwrap_or(next);
                car.plan.push_back(random_successor(graph, last, &mut self.rng));
                if let Some(node) = graph.lanes[next].connector_node()
                    && graph.nodes[node].is_junction()
                {
                    car.holding = Some(node);
                }
            }
            // Release the junction once the whole car is on the exit lane.
            if let Some(node) = car.holding
                && graph.lanes[car.lane].connector_node().is_none()
                && car.s_m > CAR_LENGTH_M / 2.0 + 0.5
            {
                junctions.release(node, Actor::Car(car.id));
                car.holding = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::road_graph::layout_rng;
    use crate::town::TownSpec;
    use rand::SeedableRng as _;

    #[test]
    fn idm_stops_behind_a_standing_leader_and_cruises_when_free() {
        assert!(idm_accel(0.0, 10.0, None, 1.3, 2.5) > 1.4);
        assert!(idm_accel(10.0, 10.0, None, 1.3, 2.5).abs() < 1e-9);
        assert!(idm_accel(10.0, 10.0, Some((5.0, 0.0)), 1.3, 2.5) <= -MAX_BRAKE_MPS2 + 1e-9);
        // Converges to standstill at about the minimum gap.
        let (mut v, mut gap) = (8.0f64, 60.0f64);
        for _ in 0..3000 {
            let a = idm_accel(v, 10.0, Some((gap, 0.0)), 1.3, 2.5);
            v = (v + a * 0.02).max(0.0);
            gap -= v * 0.02;
        }
        assert!(gap > 1.5 && gap < 3.0 && v < 0.05, "gap {gap} v {v}");
    }

    #[test]
    fn traffic_circulates_without_overlaps() {
        let spec = TownSpec::builtin("town01").expect("spec");
        let graph =
            RoadGraph::generate(&spec, &mut layout_rng(spec.layout_seed.unwrap_or(0))).expect("graph");
        let mut traffic = Traffic::spawn(
            &graph,
            16,
            [6.0, 9.0],
            V2::new(1e4, 1e4),
            ChaCha8Rng::seed_from_u64(3),
        );
        assert_eq!(traffic.cars.len(), 16);
        let mut junctions = Junctions::new(&graph);
        let far_ego = Obstacle {
            actor: Actor::Ego,
            centre: V2::new(1e4, 1e4),
            yaw_rad: 0.0,
            speed_mps: 0.0,
            half_length_m: 2.5,
            half_width_m: 1.0,
        };
        let mut travelled = vec![0.0; traffic.cars.len()];
        for _ in 0..(60 * 20) {
            let before: Vec<f64> = traffic.cars.iter().map(|c| c.s_m).collect();
            traffic.step(&graph, &mut junctions, &far_ego, 0.05);
            for (i, c) in traffic.cars.iter().enumerate() {
                travelled[i] += c.speed_mps * 0.05;
                let _ = before[i];
            }
            let poses: Vec<(V2, f64)> = traffic.cars.iter().map(|c| c.pose(&graph)).collect();
            for i in 0..poses.len() {
                for j in (i + 1)..poses.len() {
                    let a = crate::objects::rectangle(
                        poses[i].0,
                        poses[i].1,
                        CAR_LENGTH_M / 2.0 - 0.3,
                        CAR_WIDTH_M / 2.0 - 0.2,
                    );
                    let b = crate::objects::rectangle(
                        poses[j].0,
                        poses[j].1,
                        CAR_LENGTH_M / 2.0 - 0.3,
                        CAR_WIDTH_M / 2.0 - 0.2,
                    );
                    let overlap = a.iter().any(|p| crate::surface::point_in_convex(*p, &b))
                        || b.iter().any(|p| crate::surface::point_in_convex(*p, &a));
                    assert!(!overlap, "cars {i} and {j} overlap at {:?}", poses[i].0);
                }
            }
        }
        // In a minute every car moved, most of them far.
        assert!(travelled.iter().all(|&d| d > 20.0), "{travelled:?}");
        let mean = travelled.iter().sum::<f64>() / travelled.len() as f64;
        assert!(mean > 200.0, "mean distance {mean}");
    }
}
