//! The CARLA leaderboard's scores (methods.md §G, `leaderboard-1.0`): per route the route
//! completion RC, the infraction penalty `P = Π coefficients · (1 − outside-lanes % / 100)` and the
//! driving score `DS = max(RC · P, 0)`; over routes the means of DS, RC and P (DS is **not**
//! mean(RC) · mean(P)), and infractions per driven kilometre.

use spatial::Timestamp;

/// An infraction type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum InfractionKind {
    /// Collision with a vehicle (traffic or parked): ×0.60.
    CollisionVehicle,
    /// Collision with a static object (building, wall, pole, tree): ×0.65.
    CollisionStatic,
    /// The vehicle centre left the drivable area. Logged with no factor of its own: the route
    /// driven off-road counts towards [`InfractionKind::OutsideRouteLanes`].
    LeftDrivableArea,
    /// Driving outside the route's lanes (wrong lane or off-road): one entry per route whose
    /// `percent` is the share of the route driven so, factor `1 − percent / 100`.
    OutsideRouteLanes,
    /// Too far from the route (30 m, or 15 m for 30 % of it): the route ends, no factor.
    RouteDeviation,
    /// Slower than 0.1 m/s for 180 s: the route ends, no factor.
    AgentBlocked,
    /// Over the route's time budget `0.8 s/m · length + 5 s`: the route ends, no factor.
    RouteTimeout,
}

impl InfractionKind {
    /// All kinds, in report order.
    pub const ALL: [Self; 7] = [
        Self::CollisionVehicle,
        Self::CollisionStatic,
        Self::LeftDrivableArea,
        Self::OutsideRouteLanes,
        Self::RouteDeviation,
        Self::AgentBlocked,
        Self::RouteTimeout,
    ];

    /// The penalty coefficient of one event (1 for kinds without a factor; the outside-lanes
    /// factor depends on its percentage, see [`Infraction::coefficient`]).
    #[must_use]
    pub fn coefficient(self) -> f64 {
        match self {
            Self::CollisionVehicle => 0.60,
            Self::CollisionStatic => 0.65,
            _ => 1.0,
        }
    }

    /// Whether the event ends the route.
    #[must_use]
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            Self::RouteDeviation | Self::AgentBlocked | Self::RouteTimeout
        )
    }

    /// A short snake-case name for reports.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::CollisionVehicle => "collision_vehicle",
            Self::CollisionStatic => "collision_static",
            Self::LeftDrivableArea => "left_drivable_area",
            Self::OutsideRouteLanes => "outside_route_lanes",
            Self::RouteDeviation => "route_deviation",
            Self::AgentBlocked => "agent_blocked",
            Self::RouteTimeout => "route_timeout",
        }
    }
}

/// One infraction event.
#[derive(Debug, Clone, PartialEq)]
pub struct Infraction {
    /// Its type.
    pub kind: InfractionKind,
    /// When it happened (simulation time).
    pub timestamp: Timestamp,
    /// Where the ego was (world x, y), metres.
    pub position_m: [f64; 2],
    /// For [`InfractionKind::OutsideRouteLanes`]: the share of the route, percent; else 0.
    pub percent: f64,
    /// For collisions: what was hit (`vehicle 3`, `building 120`, …).
    pub other: Option<String>,
}

impl Infraction {
    /// This event's penalty coefficient.
    #[must_use]
    pub fn coefficient(&self) -> f64 {
        match self.kind {
            InfractionKind::OutsideRouteLanes => (1.0 - self.percent / 100.0).clamp(0.0, 1.0),
            k => k.coefficient(),
        }
    }
}

/// How a route ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RouteStatus {
    /// Still being driven.
    Running,
    /// RC > 99 % and within 10 m of the end.
    Completed,
    /// Ended by a terminal infraction.
    Failed(InfractionKind),
}

/// The score of one route.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteScore {
    /// Route length, metres.
    pub route_length_m: f64,
    /// Route completion, percent.
    pub route_completion_pct: f64,
    /// Every infraction, in time order (the outside-lanes entry last, if any).
    pub infractions: Vec<Infraction>,
    /// `Π` coefficients.
    pub infraction_penalty: f64,
    /// `max(RC · P, 0)`, percent.
    pub driving_score_pct: f64,
    /// How the route ended.
    pub status: RouteStatus,
    /// Simulated time, seconds.
    pub duration_s: f64,
}

/// The product of the events' coefficients.
#[must_use]
pub fn infraction_penalty(infractions: &[Infraction]) -> f64 {
    infractions.iter().map(Infraction::coefficient).product()
}

/// `max(RC · P, 0)` with RC in percent.
#[must_use]
pub fn driving_score(route_completion_pct: f64, penalty: f64) -> f64 {
    (route_completion_pct * penalty).max(0.0)
}

impl RouteScore {
    /// A score from its parts, computing the penalty and DS.
    #[must_use]
    pub fn new(
        route_length_m: f64,
        route_completion_pct: f64,
        infractions: Vec<Infraction>,
        status: RouteStatus,
        duration_s: f64,
    ) -> Self {
        let infraction_penalty = infraction_penalty(&infractions);
        Self {
            route_length_m,
            route_completion_pct,
            driving_score_pct: driving_score(route_completion_pct, infraction_penalty),
            infraction_penalty,
            infractions,
            status,
            duration_s,
        }
    }

    /// How many events of `kind`.
    #[must_use]
    pub fn count(&self, kind: InfractionKind) -> usize {
        self.infractions.iter().filter(|i| i.kind == kind).count()
    }
}

/// The leaderboard's global scores over routes.
#[derive(Debug, Clone, PartialEq)]
pub struct Leaderboard {
    /// Mean of the routes' driving scores, percent.
    pub driving_score_pct: f64,
    /// Mean route completion, percent.
    pub route_completion_pct: f64,
    /// Mean infraction penalty.
    pub infraction_score: f64,
    /// Number of routes.
    pub routes: usize,
    /// Events per kilometre driven, per kind (routes with RC = 0 are skipped).
    pub per_km: Vec<(InfractionKind, f64)>,
}

impl Leaderboard {
    /// The global scores of `routes`.
    #[must_use]
    pub fn from_routes(routes: &[RouteScore]) -> Self {
        let n = routes.len().max(1) as f64;
        let mean = |f: &dyn Fn(&RouteScore) -> f64| routes.iter().map(f).sum::<f64>() / n;
        let km: f64 = routes
            .iter()
            .filter(|r| r.route_completion_pct > 0.0)
            .map(|r| r.route_completion_pct / 100.0 * r.route_length_m / 1000.0)
            .sum();
        let per_km = InfractionKind::ALL
            .iter()
            .map(|&k| {
                let count: usize = routes
                    .iter()
                    .filter(|r| r.route_completion_pct > 0.0)
                    .map(|r| r.count(k))
                    .sum();
                (k, if km > 0.0 { count as f64 / km } else { 0.0 })
            })
            .collect();
        Self {
            driving_score_pct: mean(&|r| r.driving_score_pct),
            route_completion_pct: mean(&|r| r.route_completion_pct),
            infraction_score: mean(&|r| r.infraction_penalty),
            routes: routes.len(),
            per_km,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn event(kind: InfractionKind, percent: f64) -> Infraction {
        Infraction {
            kind,
            timestamp: Timestamp(0),
            position_m: [0.0, 0.0],
            percent,
            other: None,
        }
    }

    #[test]
    fn penalties_multiply_per_event() {
        use InfractionKind::*;
        let events = vec![
            event(CollisionVehicle, 0.0),
            event(CollisionStatic, 0.0),
            event(CollisionStatic, 0.0),
            event(LeftDrivableArea, 0.0),
            event(OutsideRouteLanes, 10.0),
        ];
        let p = infraction_penalty(&events);
        assert_relative_eq!(p, 0.60 * 0.65 * 0.65 * 0.9, epsilon = 1e-12);
        let s = RouteScore::new(500.0, 80.0, events, RouteStatus::Failed(RouteTimeout), 100.0);
        assert_relative_eq!(s.driving_score_pct, 80.0 * p, epsilon = 1e-9);
        assert_eq!(s.count(CollisionStatic), 2);
        assert_relative_eq!(infraction_penalty(&[]), 1.0);
        assert_eq!(driving_score(50.0, -0.1), 0.0);
        assert!(RouteDeviation.is_terminal() && !CollisionVehicle.is_terminal());
    }

    #[test]
    fn global_driving_score_is_the_mean_of_route_scores_not_the_product_of_means() {
        use InfractionKind::*;
        // Route A: complete, one vehicle collision (DS 60). Route B: half done, clean (DS 50).
        let a = RouteScore::new(
            1000.0,
            100.0,
            vec![event(CollisionVehicle, 0.0)],
            RouteStatus::Completed,
            60.0,
        );
        let b = RouteScore::new(1000.0, 50.0, vec![], RouteStatus::Failed(AgentBlocked), 300.0);
        let lb = Leaderboard::from_routes(&[a, b]);
        assert_relative_eq!(lb.driving_score_pct, 55.0, epsilon = 1e-12);
        assert_relative_eq!(lb.route_completion_pct, 75.0, epsilon = 1e-12);
        assert_relative_eq!(lb.infraction_score, 0.8, epsilon = 1e-12);
        // mean(RC) · mean(P) would be 60, not 55.
        assert!((lb.route_completion_pct * lb.infraction_score - lb.driving_score_pct).abs() > 1.0);
        // One collision over 1.5 km driven; the blocked route's own event counts too.
        let per_km: std::collections::HashMap<_, _> = lb.per_km.into_iter().collect();
        assert_relative_eq!(per_km[&CollisionVehicle], 1.0 / 1.5, epsilon = 1e-12);
        assert_relative_eq!(per_km[&RouteTimeout], 0.0);
        assert_eq!(lb.routes, 2);
    }
}
