//! The leaderboard's route criteria, evaluated every physics step: route completion, outside
//! route lanes, route deviation, agent blocked, route timeout and collisions (methods.md §G.2).

use spatial::Timestamp;

use crate::objects::ObjectKind;
use crate::polyline::V2;
use crate::route::Route;
use crate::scene::Tag;
use crate::scoring::{Infraction, InfractionKind, RouteScore, RouteStatus};

/// Thresholds of the criteria (CARLA's values by default).
#[derive(Debug, Clone, PartialEq)]
pub struct CriteriaConfig {
    /// Route deviation ends the route at this distance from the route, metres.
    pub deviation_max_m: f64,
    /// Beyond this distance the route driven counts towards the deviation share, metres.
    pub deviation_min_m: f64,
    /// Share of the route that may be driven beyond `deviation_min_m`.
    pub deviation_max_fraction: f64,
    /// "Blocked" means slower than this, m/s ...
    pub blocked_speed_mps: f64,
    /// ... for longer than this, seconds.
    pub blocked_time_s: f64,
    /// Time budget per metre of route, seconds.
    pub timeout_s_per_m: f64,
    /// Time budget added to every route, seconds.
    pub timeout_initial_s: f64,
    /// The vehicle centre may stray this far beyond the route lane's edge before it counts as
    /// outside the route lanes, metres.
    pub lane_tolerance_m: f64,
    /// A repeated hit of the same object within this time is not a new collision, seconds.
    pub collision_memory_s: f64,
    /// ... or within this distance of its first registration, metres.
    pub collision_memory_m: f64,
    /// The route is complete within this distance of its end once RC > 99 %, metres.
    pub completion_distance_m: f64,
}

impl Default for CriteriaConfig {
    fn default() -> Self {
        Self {
            deviation_max_m: 30.0,
            deviation_min_m: 15.0,
            deviation_max_fraction: 0.3,
            blocked_speed_mps: 0.1,
            blocked_time_s: 180.0,
            timeout_s_per_m: 0.8,
            timeout_initial_s: 5.0,
            lane_tolerance_m: 0.5,
            collision_memory_s: 5.0,
            collision_memory_m: 5.0,
            completion_distance_m: 10.0,
        }
    }
}

/// Route points checked for passing each update (CARLA checks 2 ahead at 20 Hz; more here,
/// because a physics step can cover more than one 1 m point at speed).
const PASS_WINDOW: usize = 8;

/// The running evaluation of one route.
#[derive(Debug, Clone)]
pub(crate) struct RouteMonitor {
    config: CriteriaConfig,
    lane_half_width_m: f64,
    route_length_m: f64,
    /// Index of the last passed route point.
    passed: usize,
    outside_m: f64,
    far_m: f64,
    slow_since_s: Option<f64>,
    was_drivable: bool,
    collisions: Vec<(Tag, f64, V2)>,
    infractions: Vec<Infraction>,
    status: RouteStatus,
    elapsed_s: f64,
}

fn describe(tag: Tag) -> String {
    match tag {
        Tag::Traffic(id) => format!("vehicle {id}"),
        Tag::Object(kind, id) => format!("{kind:?} {id}").to_lowercase(),
        t => format!("{t:?}").to_lowercase(),
    }
}

impl RouteMonitor {
    pub(crate) fn new(route: &Route, lane_width_m: f64, config: CriteriaConfig) -> Self {
        Self {
            config,
            lane_half_width_m: lane_width_m / 2.0,
            route_length_m: route.length_m(),
            passed: 0,
            outside_m: 0.0,
            far_m: 0.0,
            slow_since_s: None,
            was_drivable: true,
            collisions: Vec::new(),
            infractions: Vec::new(),
            status: RouteStatus::Running,
            elapsed_s: 0.0,
        }
    }

    pub(crate) fn status(&self) -> RouteStatus {
        self.status
    }

    /// Route completion so far, percent.
    pub(crate) fn completion_pct(&self, route: &Route) -> f64 {
        if self.status == RouteStatus::Completed {
            return 100.0;
        }
        100.0 * route.points()[self.passed].station_m / self.route_length_m.max(1e-9)
    }

    /// Registers collisions with `contacts`; returns the new infractions' count.
    pub(crate) fn collide(&mut self, contacts: &[Tag], timestamp: Timestamp, position: V2) -> usize {
        let t = timestamp.as_secs_f64();
        let mut new = 0;
        for &tag in contacts {
            let remembered = self.collisions.iter().any(|&(other, t0, p0)| {
                other == tag
                    && (t - t0 < self.config.collision_memory_s
                        || (position - p0).norm() < self.config.collision_memory_m)
            });
            if remembered {
                continue;
            }
            self.collisions.push((tag, t, position));
            let kind = match tag {
                Tag::Traffic(_) | Tag::Object(ObjectKind::ParkedCar, _) => InfractionKind::CollisionVehicle,
                _ => InfractionKind::CollisionStatic,
            };
            self.infractions.push(Infraction {
                kind,
                timestamp,
                position_m: [position.x, position.y],
                percent: 0.0,
                other: Some(describe(tag)),
            });
            new += 1;
        }
        new
    }

    /// Advances the criteria by `dt_s` with the vehicle centre at `centre`, moving at
    /// `speed_mps`, on drivable ground or not.
    pub(crate) fn update(
        &mut self,
        route: &Route,
        timestamp: Timestamp,
        dt_s: f64,
        centre: V2,
        speed_mps: f64,
        drivable: bool,
    ) {
        if self.status != RouteStatus::Running {
            return;
        }
        self.elapsed_s += dt_s;
        let pts = route.points();
        let before = pts[self.passed].station_m;
        // Route completion: a point is passed once the vehicle is beyond it along its heading.
        let last = pts.len() - 1;
        let mut i = self.passed;
        let window = (self.passed + 1)..=(self.passed + PASS_WINDOW).min(last);
        for (k, wp) in pts
            .iter()
            .enumerate()
            .take(*window.end() + 1)
            .skip(*window.start())
        {
            let p = V2::new(wp.position_m[0], wp.position_m[1]);
            let fwd = crate::polyline::unit_from_yaw(wp.heading_rad);
            if (centre - p).dot(&fwd) > 0.0 {
                i = k;
            }
        }
        self.passed = i;
        let advanced = pts[self.passed].station_m - before;
        // Outside the route lanes, distance to the route.
        let s = pts[self.passed].station_m;
        let proj = route.line().project_window(centre, (s - 10.0).max(0.0), s + 10.0);
        let outside = !drivable || proj.distance_m > self.lane_half_width_m + self.config.lane_tolerance_m;
        if outside {
            self.outside_m += advanced;
        }
        let pos = [centre.x, centre.y];
        if self.was_drivable && !drivable {
            self.infractions.push(Infraction {
                kind: InfractionKind::LeftDrivableArea,
                timestamp,
                position_m: pos,
                percent: 0.0,
                other: None,
            });
        }
        self.was_drivable = drivable;
        let end = V2::new(pts[last].position_m[0], pts[last].position_m[1]);
        let fail = |me: &mut Self, kind: InfractionKind| {
            me.infractions.push(Infraction {
                kind,
                timestamp,
                position_m: pos,
                percent: 0.0,
                other: None,
            });
            me.status = RouteStatus::Failed(kind);
        };
        if 100.0 * s / self.route_length_m.max(1e-9) > 99.0
            && (centre - end).norm() < self.config.completion_distance_m
        {
            self.status = RouteStatus::Completed;
            return;
        }
        if proj.distance_m >= self.config.deviation_min_m {
            self.far_m += advanced.max(0.0);
        }
        if proj.distance_m >= self.config.deviation_max_m
            || self.far_m > self.config.deviation_max_fraction * self.route_length_m
        {
            fail(self, InfractionKind::RouteDeviation);
            return;
        }
        if speed_mps < self.config.blocked_speed_mps {
            let since = *self.slow_since_s.get_or_insert(self.elapsed_s);
            if self.elapsed_s - since > self.config.blocked_time_s {
                fail(self, InfractionKind::AgentBlocked);
                return;
            }
        } else {
            self.slow_since_s = None;
        }
        let budget =
            (self.config.timeout_s_per_m * self.route_length_m + self.config.timeout_initial_s).floor();
        if self.elapsed_s > budget {
            fail(self, InfractionKind::RouteTimeout);
        }
    }

    /// The route's score so far (final once the status is not `Running`).
    pub(crate) fn score(&self, route: &Route) -> RouteScore {
        let mut infractions = self.infractions.clone();
        if self.outside_m > 0.0 {
            let last = infractions.last().map_or(Timestamp(0), |i| i.timestamp);
            infractions.push(Infraction {
                kind: InfractionKind::OutsideRouteLanes,
                timestamp: last,
                position_m: [0.0, 0.0],
                percent: (100.0 * self.outside_m / self.route_length_m.max(1e-9)).min(100.0),
                other: None,
            });
        }
        RouteScore::new(
            self.route_length_m,
            self.completion_pct(route),
            infractions,
            self.status,
            self.elapsed_s,
        )
    }
}
