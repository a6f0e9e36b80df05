//! The ego vehicle: Ackermann steering through a rate-limited, lagging actuator, and planar
//! single-track (bicycle) dynamics with saturating linear tyres.
//!
//! At speed the tyres slip, so the car turns less than the kinematic bicycle predicts: the
//! understeer gradient `K = (m / L)(b / C_f − a / C_r)` makes the steady-state curvature
//! `tan δ / (L + K v²)`, and the default tyres are chosen so that the steering needed at 25 m/s is
//! 1.35× the kinematic value (real logs show 1.3–1.4× at highway speed). Below 1 m/s the model
//! blends into the kinematic bicycle (the dynamic equations are singular at rest).
//!
//! Frames: the state's position is the rear-axle centre on the ground, in the world plane
//! (x east, y north); headings are counter-clockwise from +x; wheel and steering-wheel angles
//! use SSIL's sign (positive = right).

use ackermann_geometry::{LabelError, VehicleParams};
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use spatial::Pose;

use crate::SimError;
use crate::terrain::Terrain;

const GRAVITY_MPS2: f64 = 9.81;
/// Below this speed the model is purely kinematic; the blend ends 2 m/s higher.
const KINEMATIC_BELOW_MPS: f64 = 1.0;
/// Largest integration step of the tyre dynamics, seconds.
const MAX_SUBSTEP_S: f64 = 0.002;

/// The outer dimensions of a vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleBody {
    /// Bumper to bumper, metres.
    pub length_m: f64,
    /// Width without mirrors, metres.
    pub width_m: f64,
    /// Roof height, metres.
    pub height_m: f64,
    /// Rear bumper to rear axle, metres.
    pub rear_overhang_m: f64,
    /// Underbody above the ground (kerbs lower than this do not collide), metres.
    pub ground_clearance_m: f64,
}

/// Everything about the ego vehicle's geometry, tyres and actuators.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleConfig {
    /// Wheelbase, steering ratio and steering lock (from `ackermann-geometry`).
    pub params: VehicleParams,
    /// Outer dimensions.
    pub body: VehicleBody,
    /// Mass, kg.
    pub mass_kg: f64,
    /// Distance from the centre of gravity back to the rear axle (`b`), metres.
    pub cg_to_rear_axle_m: f64,
    /// Yaw moment of inertia, kg m².
    pub yaw_inertia_kg_m2: f64,
    /// Cornering stiffness of the front axle, N/rad.
    pub front_cornering_stiffness_n_per_rad: f64,
    /// Cornering stiffness of the rear axle, N/rad.
    pub rear_cornering_stiffness_n_per_rad: f64,
    /// Tyre–road friction coefficient (the lateral force saturates at `μ F_z`).
    pub friction_coefficient: f64,
    /// Largest steering-wheel rate, rad/s.
    pub max_steering_wheel_rate_rad_s: f64,
    /// Time constant of the steering actuator's first-order lag, seconds.
    pub steering_lag_s: f64,
    /// Largest acceleration, m/s².
    pub max_acceleration_mps2: f64,
    /// Largest deceleration (positive), m/s².
    pub max_deceleration_mps2: f64,
}

/// The understeer ratio the default tyres give at [`REFERENCE_SPEED_MPS`]: steering needed over
/// the kinematic bicycle's.
pub const REFERENCE_UNDERSTEER_RATIO: f64 = 1.35;
/// The speed at which [`REFERENCE_UNDERSTEER_RATIO`] holds, m/s (90 km/h).
pub const REFERENCE_SPEED_MPS: f64 = 25.0;

impl VehicleConfig {
    /// A passenger car with `params`' geometry: body dimensions by preset name (a generic car
    /// for `custom`), a 52 % front weight split, and front tyres stiffened or softened so that
    /// the understeer ratio at 25 m/s is [`REFERENCE_UNDERSTEER_RATIO`].
    #[must_use]
    pub fn for_vehicle(params: VehicleParams) -> Self {
        let l = params.wheelbase_m;
        let (body, mass_kg) = match params.name.as_str() {
            "q7" => (
                VehicleBody {
                    length_m: 5.05,
                    width_m: 1.97,
                    height_m: 1.74,
                    rear_overhang_m: 1.10,
                    ground_clearance_m: 0.25,
                },
                2500.0,
            ),
            "zoe" | "zoe-paper" => (
                VehicleBody {
                    length_m: 4.09,
                    width_m: 1.73,
                    height_m: 1.56,
                    rear_overhang_m: 0.72,
                    ground_clearance_m: 0.25,
                },
                1500.0,
            ),
            "model3" => (
                VehicleBody {
                    length_m: 4.69,
                    width_m: 1.85,
                    height_m: 1.44,
                    rear_overhang_m: 0.85,
                    ground_clearance_m: 0.25,
                },
                1850.0,
            ),
            _ => (
                VehicleBody {
                    length_m: l + 1.9,
                    width_m: 1.85,
                    height_m: 1.5,
                    rear_overhang_m: 0.9,
                    ground_clearance_m: 0.25,
                },
                1700.0,
            ),
        };
        let b = 0.52 * l;
        let a = l - b;
        let rear = 68.0 * mass_kg; // N/rad per kg: a typical passenger-car rear axle
        let k = (REFERENCE_UNDERSTEER_RATIO - 1.0) * l / (REFERENCE_SPEED_MPS * REFERENCE_SPEED_MPS);
        let front = b / (k * l / mass_kg + a / rear);
        Self {
            params,
            body,
            mass_kg,
            cg_to_rear_axle_m: b,
            yaw_inertia_kg_m2: mass_kg * a * b,
            front_cornering_stiffness_n_per_rad: front,
            rear_cornering_stiffness_n_per_rad: rear,
            friction_coefficient: 0.9,
            max_steering_wheel_rate_rad_s: 6.0,
            steering_lag_s: 0.08,
            max_acceleration_mps2: 3.0,
            max_deceleration_mps2: 7.0,
        }
    }

    /// The A2D2 Audi Q7 e-tron.
    #[must_use]
    pub fn q7() -> Self {
        Self::for_vehicle(VehicleParams::audi_q7_etron())
    }

    /// `K = (m / L)(b / C_f − a / C_r)`, rad per m/s² of lateral acceleration.
    #[must_use]
    pub fn understeer_gradient_rad_per_mps2(&self) -> f64 {
        let l = self.params.wheelbase_m;
        let b = self.cg_to_rear_axle_m;
        let a = l - b;
        self.mass_kg / l
            * (b / self.front_cornering_stiffness_n_per_rad - a / self.rear_cornering_stiffness_n_per_rad)
    }

    /// The steady-state path curvature (1/m, positive = right) for a constant wheel angle at a
    /// constant speed, in the linear-tyre range: `tan δ / (L + K v²)`. Exact for the kinematic
    /// limit `v → 0`.
    #[must_use]
    pub fn steady_state_curvature_per_m(&self, wheel_angle_rad: f64, speed_mps: f64) -> f64 {
        wheel_angle_rad.tan()
            / (self.params.wheelbase_m + self.understeer_gradient_rad_per_mps2() * speed_mps * speed_mps)
    }

    /// The wheel angle (rad, positive = right) that holds curvature `curvature_per_m` at
    /// `speed_mps` in steady state: the inverse of
    /// [`VehicleConfig::steady_state_curvature_per_m`].
    #[must_use]
    pub fn wheel_angle_for_curvature_rad(&self, curvature_per_m: f64, speed_mps: f64) -> f64 {
        (curvature_per_m
            * (self.params.wheelbase_m + self.understeer_gradient_rad_per_mps2() * speed_mps * speed_mps))
            .atan()
    }

    /// Checks every value's domain.
    ///
    /// # Errors
    /// [`SimError::Config`] naming the field.
    pub fn validate(&self) -> Result<(), SimError> {
        self.params.validate().map_err(|e| match e {
            LabelError::InvalidVehicle { field, reason } => {
                SimError::config(&format!("vehicle.params.{field}"), reason.to_string())
            }
            other @ LabelError::InvalidConfig { .. } => SimError::config("vehicle.params", other.to_string()),
        })?;
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(SimError::config(field, format!("must be positive, got {v}")))
            }
        };
        positive("vehicle.body.length_m", self.body.length_m)?;
        positive("vehicle.body.width_m", self.body.width_m)?;
        positive("vehicle.body.height_m", self.body.height_m)?;
        positive("vehicle.mass_kg", self.mass_kg)?;
        positive("vehicle.yaw_inertia_kg_m2", self.yaw_inertia_kg_m2)?;
        positive(
            "vehicle.front_cornering_stiffness_n_per_rad",
            self.front_cornering_stiffness_n_per_rad,
        )?;
        positive(
            "vehicle.rear_cornering_stiffness_n_per_rad",
            self.rear_cornering_stiffness_n_per_rad,
        )?;
        positive("vehicle.friction_coefficient", self.friction_coefficient)?;
        positive(
            "vehicle.max_steering_wheel_rate_rad_s",
            self.max_steering_wheel_rate_rad_s,
        )?;
        positive("vehicle.max_acceleration_mps2", self.max_acceleration_mps2)?;
        positive("vehicle.max_deceleration_mps2", self.max_deceleration_mps2)?;
        if !(self.steering_lag_s.is_finite() && self.steering_lag_s >= 0.0) {
            return Err(SimError::config("vehicle.steering_lag_s", "must be ≥ 0"));
        }
        if !(self.cg_to_rear_axle_m > 0.0 && self.cg_to_rear_axle_m < self.params.wheelbase_m) {
            return Err(SimError::config(
                "vehicle.cg_to_rear_axle_m",
                "must lie between the axles",
            ));
        }
        if self.body.rear_overhang_m < 0.0
            || self.body.rear_overhang_m + self.params.wheelbase_m > self.body.length_m
        {
            return Err(SimError::config(
                "vehicle.body.rear_overhang_m",
                "the axles must lie within the body",
            ));
        }
        Ok(())
    }
}

/// The ego's dynamic state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// Rear-axle centre, world x (east), metres.
    pub x_m: f64,
    /// Rear-axle centre, world y (north), metres.
    pub y_m: f64,
    /// Heading, radians counter-clockwise from +x.
    pub yaw_rad: f64,
    /// Longitudinal speed, m/s (never negative: the simulator does not reverse).
    pub speed_mps: f64,
    /// Lateral velocity of the centre of gravity, m/s, positive to the **left**.
    pub lateral_velocity_mps: f64,
    /// Yaw rate, rad/s, positive counter-clockwise (to the left).
    pub yaw_rate_rad_s: f64,
    /// Actual front-wheel angle, rad, positive = right.
    pub wheel_angle_rad: f64,
    /// The rate-limited wheel-angle target the lag follows, rad, positive = right.
    wheel_target_rad: f64,
}

impl VehicleState {
    /// At rest at the given rear-axle position and heading, wheels straight.
    #[must_use]
    pub fn at_rest(x_m: f64, y_m: f64, yaw_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            yaw_rad,
            speed_mps: 0.0,
            lateral_velocity_mps: 0.0,
            yaw_rate_rad_s: 0.0,
            wheel_angle_rad: 0.0,
            wheel_target_rad: 0.0,
        }
    }

    /// The same state moving at `speed_mps` (for tests and warm starts).
    #[must_use]
    pub fn with_speed(mut self, speed_mps: f64) -> Self {
        self.speed_mps = speed_mps.max(0.0);
        self
    }
}

/// Advances `state` by `dt_s` under a steering-wheel command (rad, positive = right) and a
/// longitudinal acceleration command (m/s², clamped to the vehicle's limits).
pub fn step_vehicle(
    config: &VehicleConfig,
    state: &mut VehicleState,
    dt_s: f64,
    steering_wheel_cmd_rad: f64,
    accel_cmd_mps2: f64,
) {
    if dt_s <= 0.0 {
        return;
    }
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "small positive count"
    )]
    let n = (dt_s / MAX_SUBSTEP_S).ceil().max(1.0) as usize;
    let h = dt_s / n as f64;
    let l = config.params.wheelbase_m;
    let b = config.cg_to_rear_axle_m;
    let a = l - b;
    let m = config.mass_kg;
    let ratio = match config.params.output {
        ackermann_geometry::SteeringOutput::SteeringWheel => config.params.steering_ratio,
        ackermann_geometry::SteeringOutput::WheelAngle => 1.0,
    };
    let max_wheel = config.params.max_wheel_angle_rad;
    let cmd_wheel = if steering_wheel_cmd_rad.is_finite() {
        (steering_wheel_cmd_rad / ratio).clamp(-max_wheel, max_wheel)
    } else {
        state.wheel_target_rad
    };
    let max_rate = config.max_steering_wheel_rate_rad_s / ratio;
    let lag = if config.steering_lag_s > 0.0 {
        1.0 - (-h / config.steering_lag_s).exp()
    } else {
        1.0
    };
    let accel = if accel_cmd_mps2.is_finite() {
        accel_cmd_mps2.clamp(-config.max_deceleration_mps2, config.max_acceleration_mps2)
    } else {
        0.0
    };
    let fz_front = m * GRAVITY_MPS2 * b / l;
    let fz_rear = m * GRAVITY_MPS2 * a / l;
    let mu = config.friction_coefficient;
    let tyre = |c: f64, alpha: f64, fz: f64| {
        let cap = mu * fz;
        cap * (c * alpha / cap).tanh()
    };
    for _ in 0..n {
        // Steering actuator: rate limit, then first-order lag.
        let step = (cmd_wheel - state.wheel_target_rad).clamp(-max_rate * h, max_rate * h);
        state.wheel_target_rad += step;
        state.wheel_angle_rad += (state.wheel_target_rad - state.wheel_angle_rad) * lag;
        let delta_left = -state.wheel_angle_rad;
        let v = state.speed_mps;
        // Kinematic reference.
        let r_kin = v * delta_left.tan() / l;
        let vy_kin = b * r_kin;
        let w = ((v - KINEMATIC_BELOW_MPS) / 2.0).clamp(0.0, 1.0);
        let (mut vy, mut r) = (state.lateral_velocity_mps, state.yaw_rate_rad_s);
        if w > 0.0 {
            let alpha_f = delta_left - (vy + a * r).atan2(v);
            let alpha_r = -(vy - b * r).atan2(v);
            let fyf = tyre(config.front_cornering_stiffness_n_per_rad, alpha_f, fz_front);
            let fyr = tyre(config.rear_cornering_stiffness_n_per_rad, alpha_r, fz_rear);
            let vy_dot = (fyf * delta_left.cos() + fyr) / m - v * r;
            let r_dot = (a * fyf * delta_left.cos() - b * fyr) / config.yaw_inertia_kg_m2;
            vy += h * vy_dot;
            r += h * r_dot;
        }
        state.lateral_velocity_mps = w * vy + (1.0 - w) * vy_kin;
        state.yaw_rate_rad_s = w * r + (1.0 - w) * r_kin;
        // Kinematics of the centre of gravity, then back to the rear axle.
        let (s0, c0) = state.yaw_rad.sin_cos();
        let cg_x = state.x_m + b * c0;
        let cg_y = state.y_m + b * s0;
        let vx_w = v * c0 - state.lateral_velocity_mps * s0;
        let vy_w = v * s0 + state.lateral_velocity_mps * c0;
        state.yaw_rad += h * state.yaw_rate_rad_s;
        let (s1, c1) = state.yaw_rad.sin_cos();
        state.x_m = cg_x + h * vx_w - b * c1;
        state.y_m = cg_y + h * vy_w - b * s1;
        state.speed_mps = (v + h * accel).max(0.0);
        if state.speed_mps == 0.0 {
            state.lateral_velocity_mps = 0.0;
            state.yaw_rate_rad_s = 0.0;
        }
    }
    state.yaw_rad = crate::polyline::wrap_angle(state.yaw_rad);
}

/// The measured steering-wheel angle of a state (rad, positive = right).
#[must_use]
pub fn steering_wheel_angle_rad(config: &VehicleConfig, state: &VehicleState) -> f64 {
    config.params.steering_from_wheel_angle(state.wheel_angle_rad)
}

/// `world_from_vehicle` of a body standing on the terrain at rear-axle position `(x, y)` with
/// heading `yaw`, vehicle frame in **SSIL** axes (X right, Y forward, Z up), origin on the
/// ground under the rear-axle centre. Pitch and roll follow the terrain normal half a
/// wheelbase ahead.
#[must_use]
pub(crate) fn world_from_vehicle_ssil(terrain: &Terrain, x: f64, y: f64, yaw: f64, wheelbase_m: f64) -> Pose {
    let (s, c) = yaw.sin_cos();
    let mid = (x + 0.5 * wheelbase_m * c, y + 0.5 * wheelbase_m * s);
    let up = terrain.normal(mid.0, mid.1);
    let flat = Vector3::new(c, s, 0.0);
    let forward = (flat - up * flat.dot(&up)).normalize();
    let right = forward.cross(&up);
    let m = Matrix3::from_columns(&[right, forward, up]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Pose::from_parts(Translation3::new(x, y, terrain.height_m(x, y)), rot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// Radius of the circle through the points (algebraic least squares, Kåsa).
    fn fit_radius(pts: &[(f64, f64)]) -> f64 {
        let n = pts.len() as f64;
        let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
        let (mut suu, mut svv, mut suv, mut suuu, mut svvv, mut suvv, mut svuu) =
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for &(x, y) in pts {
            let (u, v) = (x - mx, y - my);
            suu += u * u;
            svv += v * v;
            suv += u * v;
            suuu += u * u * u;
            svvv += v * v * v;
            suvv += u * v * v;
            svuu += v * u * u;
        }
        let rhs1 = 0.5 * (suuu + suvv);
        let rhs2 = 0.5 * (svvv + svuu);
        let det = suu * svv - suv * suv;
        let uc = (rhs1 * svv - rhs2 * suv) / det;
        let vc = (suu * rhs2 - suv * rhs1) / det;
        (uc * uc + vc * vc + (suu + svv) / n).sqrt()
    }

    fn drive_circle(config: &VehicleConfig, speed: f64, wheel_angle: f64) -> (f64, f64) {
        let mut st = VehicleState::at_rest(10.0, -5.0, 0.3).with_speed(speed);
        let cmd = config.params.steering_from_wheel_angle(wheel_angle);
        let mut pts = Vec::new();
        let dt = 0.01;
        let settle = 20.0;
        let total = settle
            + 2.0 * std::f64::consts::PI
                / (speed * config.steady_state_curvature_per_m(wheel_angle, speed).abs())
                * 1.2;
        let mut t = 0.0;
        let mut yaw_rate = 0.0;
        while t < total {
            step_vehicle(config, &mut st, dt, cmd, 0.0);
            t += dt;
            if t > settle {
                pts.push((st.x_m, st.y_m));
                yaw_rate = st.yaw_rate_rad_s;
            }
        }
        (fit_radius(&pts), yaw_rate)
    }

    #[test]
    fn constant_steering_traces_the_predicted_circle_at_low_speed() {
        let config = VehicleConfig::q7();
        for wheel in [0.1, -0.2, 0.35] {
            let speed = 2.0;
            let (radius, yaw_rate) = drive_circle(&config, speed, wheel);
            let predicted = 1.0 / config.steady_state_curvature_per_m(wheel, speed).abs();
            assert_relative_eq!(radius, predicted, max_relative = 0.01);
            // Kinematic radius L / tan δ within 1 % too at walking pace.
            assert_relative_eq!(
                radius,
                config.params.wheelbase_m / wheel.tan().abs(),
                max_relative = 0.01
            );
            // A right (positive) wheel angle turns clockwise.
            assert_eq!(yaw_rate < 0.0, wheel > 0.0);
        }
    }

    #[test]
    fn understeer_at_highway_speed_matches_real_logs() {
        let config = VehicleConfig::q7();
        let speed = REFERENCE_SPEED_MPS;
        let wheel = 0.02;
        let (radius, _) = drive_circle(&config, speed, wheel);
        // The kinematic bicycle would need atan(L / R) for the radius the car actually drove.
        let kinematic = (config.params.wheelbase_m / radius).atan();
        let ratio = wheel / kinematic;
        assert!((1.3..=1.4).contains(&ratio), "understeer ratio {ratio}");
        assert_relative_eq!(
            config.understeer_gradient_rad_per_mps2() * speed * speed / config.params.wheelbase_m + 1.0,
            REFERENCE_UNDERSTEER_RATIO,
            max_relative = 1e-9
        );
    }

    #[test]
    fn steering_is_rate_limited_and_lags() {
        let config = VehicleConfig::q7();
        let mut st = VehicleState::at_rest(0.0, 0.0, 0.0).with_speed(5.0);
        let big = config.params.steering_from_wheel_angle(0.4);
        step_vehicle(&config, &mut st, 0.1, big, 0.0);
        let max_wheel_step = config.max_steering_wheel_rate_rad_s / config.params.steering_ratio * 0.1;
        assert!(st.wheel_angle_rad > 0.0 && st.wheel_angle_rad < max_wheel_step);
        for _ in 0..50 {
            step_vehicle(&config, &mut st, 0.1, big, 0.0);
        }
        assert_relative_eq!(st.wheel_angle_rad, 0.4, epsilon = 1e-3);
        assert_relative_eq!(steering_wheel_angle_rad(&config, &st), big, max_relative = 1e-3);
        // Steering beyond the lock is clamped.
        step_vehicle(&config, &mut st, 5.0, 1e3, 0.0);
        assert_relative_eq!(
            st.wheel_angle_rad,
            config.params.max_wheel_angle_rad,
            epsilon = 1e-6
        );
        config.validate().expect("valid");
        let mut bad = config.clone();
        bad.params.wheelbase_m = 0.0;
        assert_eq!(
            bad.validate(),
            Err(SimError::Config {
                field: "vehicle.params.wheelbase_m".into(),
                reason: "must be positive, got 0".into(),
            })
        );
    }

    #[test]
    fn pose_axes_are_ssil() {
        let t = Terrain::flat();
        let pose = world_from_vehicle_ssil(&t, 1.0, 2.0, std::f64::consts::FRAC_PI_2, 3.0);
        // Heading north: forward (SSIL +Y) is world +y, right (SSIL +X) is world +x.
        assert_relative_eq!(pose.rotation * Vector3::y(), Vector3::y(), epsilon = 1e-12);
        assert_relative_eq!(pose.rotation * Vector3::x(), Vector3::x(), epsilon = 1e-12);
        assert_relative_eq!(pose.translation.vector, Vector3::new(1.0, 2.0, 0.0));
    }
}
