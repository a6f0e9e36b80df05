//! The expert driver: pure-pursuit steering on the route with understeer compensation, and a
//! speed controller (curve-speed profile, car following, junction stop lines) in IDM form.
//!
//! The expert knows the vehicle model, so it steers `δ = atan(κ (L + K v²))` for the pure-pursuit
//! curvature `κ`: its recorded steering-wheel angle is what a driver of the understeering car
//! applies, not the kinematic bicycle's angle (the gap pseudo labels must live with).

use crate::polyline::{V2, right_of, unit_from_yaw};
use crate::route::Route;
use crate::traffic::idm_accel;
use crate::vehicle::{VehicleConfig, VehicleState};

/// Tuning of the expert.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertConfig {
    /// Pure-pursuit lookahead per m/s of speed, seconds.
    pub lookahead_time_s: f64,
    /// Shortest lookahead, metres.
    pub min_lookahead_m: f64,
    /// Longest lookahead, metres.
    pub max_lookahead_m: f64,
    /// Whether to add the understeer term `K v² κ` to the wheel angle.
    pub compensate_understeer: bool,
    /// Lateral acceleration accepted in curves, m/s².
    pub max_lateral_accel_mps2: f64,
    /// Deceleration used to plan for curves and stops, m/s².
    pub comfort_decel_mps2: f64,
    /// Time gap kept to a leader, seconds.
    pub time_headway_s: f64,
    /// Bumper gap kept at standstill, metres.
    pub min_gap_m: f64,
    /// How far ahead the speed profile looks, metres.
    pub preview_m: f64,
}

impl Default for ExpertConfig {
    fn default() -> Self {
        Self {
            lookahead_time_s: 0.6,
            min_lookahead_m: 4.5,
            max_lookahead_m: 14.0,
            compensate_understeer: true,
            max_lateral_accel_mps2: 2.2,
            comfort_decel_mps2: 2.0,
            time_headway_s: 1.5,
            min_gap_m: 3.5,
            preview_m: 45.0,
        }
    }
}

/// The expert's decision at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExpertCommand {
    /// Steering-wheel angle, rad, positive = right (SSIL's label).
    pub steering_wheel_angle_rad: f64,
    /// Front-wheel angle, rad, positive = right.
    pub wheel_angle_rad: f64,
    /// The speed the expert aims for now, m/s.
    pub target_speed_mps: f64,
}

/// The pure-pursuit wheel angle (rad, positive = right) for a vehicle at `state` whose rear
/// axle projects to `progress_m` on the route.
#[must_use]
pub fn pure_pursuit_wheel_angle(
    config: &ExpertConfig,
    vehicle: &VehicleConfig,
    state: &VehicleState,
    route: &Route,
    progress_m: f64,
) -> f64 {
    let v = state.speed_mps;
    let ld = (config.lookahead_time_s * v + config.min_lookahead_m)
        .clamp(config.min_lookahead_m, config.max_lookahead_m);
    let me = V2::new(state.x_m, state.y_m);
    let target = route.line().point_at(progress_m + ld);
    let fwd = unit_from_yaw(state.yaw_rad);
    let rel = target - me;
    let (x_fwd, y_right) = (rel.dot(&fwd), rel.dot(&right_of(fwd)));
    let dist = rel.norm().max(1e-3);
    let alpha = y_right.atan2(x_fwd);
    let kappa = 2.0 * alpha.sin() / dist;
    let wheel = if config.compensate_understeer {
        vehicle.wheel_angle_for_curvature_rad(kappa, v)
    } else {
        (vehicle.params.wheelbase_m * kappa).atan()
    };
    let lock = vehicle.params.max_wheel_angle_rad;
    wheel.clamp(-lock, lock)
}

/// The speed allowed now by the curves ahead and the speed limit, for a vehicle whose front is
/// at route station `front_m` (the preview starts at the rear axle, `progress_m`).
#[must_use]
pub fn curve_speed_mps(
    config: &ExpertConfig,
    route: &Route,
    progress_m: f64,
    front_m: f64,
    speed_limit_mps: f64,
) -> f64 {
    let line = route.line();
    let mut v = speed_limit_mps;
    let mut s = progress_m;
    while s < (front_m + config.preview_m).min(line.length_m()) {
        let k = line.curvature_right_at(s, 2.5).abs();
        if k > 1e-4 {
            let v_curve = (config.max_lateral_accel_mps2 / k).sqrt();
            let d = (s - front_m).max(0.0);
            v = v.min((v_curve * v_curve + 2.0 * config.comfort_decel_mps2 * d).sqrt());
        }
        s += 1.0;
    }
    v
}

/// The acceleration towards `target_speed_mps` behind an optional leader `(gap, speed)`.
#[must_use]
pub fn expert_accel(
    config: &ExpertConfig,
    speed_mps: f64,
    target_speed_mps: f64,
    leader: Option<(f64, f64)>,
) -> f64 {
    idm_accel(
        speed_mps,
        target_speed_mps,
        leader,
        config.time_headway_s,
        config.min_gap_m,
    )
}
