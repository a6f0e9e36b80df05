//! The PID-controller pseudo-labeller of the paper's Table IV (TransFuser's lateral PID,
//! methods.md §D.3).
//!
//! For frame `i`: an aim point is taken from the future trajectory, the heading error
//! `e = degrees(atan2(aim_right, aim_forward)) / 90` is fed to a PID whose state carries over the
//! whole drive, and the clipped output `u ∈ [-1, 1]` is a normalised command. It becomes a wheel
//! angle through the vehicle's stated maximum wheel angle: `δ = u · max_wheel_angle_rad`.
//! Window, gains and the "frames, not seconds" time base follow TransFuser's 2022 agent; at a
//! dataset's frame rate the integral and derivative have a different time constant than in
//! CARLA's 20 Hz loop (methods.md §H.7).

use std::collections::VecDeque;

use spatial::{AxisConvention, Trajectory};

use crate::error::{ConfigReason, LabelError};
use crate::geometry::{WheelAngleModel, curvature_from_wheel_angle};
use crate::label::{Label, LabelStatus, dt_s};
use crate::vehicle::VehicleParams;

/// TransFuser's PID: the integral is the mean of the last `window` errors (the window starts
/// full of zeros), the derivative is the last difference, both per control step.
#[derive(Debug, Clone, PartialEq)]
pub struct PidController {
    k_p: f64,
    k_i: f64,
    k_d: f64,
    window: VecDeque<f64>,
}

impl PidController {
    /// A controller with gains and a window of `n ≥ 2` errors, pre-filled with zeros.
    #[must_use]
    pub fn new(k_p: f64, k_i: f64, k_d: f64, n: usize) -> Self {
        let n = n.max(2);
        Self {
            k_p,
            k_i,
            k_d,
            window: std::iter::repeat_n(0.0, n).collect(),
        }
    }

    /// One step with error `e`; returns the unclipped control.
    pub fn step(&mut self, e: f64) -> f64 {
        self.window.pop_front();
        self.window.push_back(e);
        let n = self.window.len();
        let integral = self.window.iter().sum::<f64>() / n as f64;
        let derivative = self.window[n - 1] - self.window[n - 2];
        self.k_p * e + self.k_i * integral + self.k_d * derivative
    }
}

/// Where the PID aims.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AimPoint {
    /// The first future pose farther than this from the current one (TransFuser's autopilot
    /// route planner: 3.5 m in 2022, 4.0 m in 2021). Needs no times.
    Distance {
        /// Minimum distance ahead, metres.
        min_distance_m: f64,
    },
    /// The mean of the positions `near_s` and `far_s` seconds ahead (linearly interpolated),
    /// as TransFuser's learned agent averages its 0.5 s and 1.0 s waypoints. Needs times.
    Horizon {
        /// Nearer horizon, seconds.
        near_s: f64,
        /// Farther horizon, seconds.
        far_s: f64,
    },
}

/// Settings of the PID labeller.
#[derive(Debug, Clone, PartialEq)]
pub struct PidConfig {
    /// Proportional gain (TransFuser turn controller: 1.25).
    pub k_p: f64,
    /// Integral gain (0.75).
    pub k_i: f64,
    /// Derivative gain (0.3).
    pub k_d: f64,
    /// Window of the integral, in frames (20 in the 2022 agent, 40 in 2021).
    pub window: usize,
    /// The aim point.
    pub aim: AimPoint,
    /// A frame whose step to the next frame is shorter than this counts as stopped: the error
    /// is zeroed (as the agent does below 0.01 m/s, against integral wind-up) and the label is
    /// `Stationary`.
    pub min_step_m: f64,
}

impl Default for PidConfig {
    fn default() -> Self {
        Self {
            k_p: 1.25,
            k_i: 0.75,
            k_d: 0.3,
            window: 20,
            aim: AimPoint::Distance { min_distance_m: 3.5 },
            min_step_m: 0.1,
        }
    }
}

impl PidConfig {
    /// Checks the settings against `trajectory` (a time-horizon aim point needs times).
    fn validate(&self, trajectory: &Trajectory) -> Result<(), LabelError> {
        if self.window < 2 {
            return Err(LabelError::config(
                "window",
                ConfigReason::TooSmall {
                    value: self.window,
                    min: 2,
                },
            ));
        }
        match self.aim {
            AimPoint::Distance { min_distance_m }
                if !(min_distance_m > 0.0 && min_distance_m.is_finite()) =>
            {
                Err(LabelError::config(
                    "aim.min_distance_m",
                    ConfigReason::NotPositive {
                        value: min_distance_m,
                    },
                ))
            }
            AimPoint::Horizon { near_s, far_s }
                if !(near_s > 0.0 && far_s >= near_s && far_s.is_finite()) =>
            {
                Err(match (near_s > 0.0, far_s.is_finite()) {
                    (false, _) => {
                        LabelError::config("aim.near_s", ConfigReason::NotPositive { value: near_s })
                    }
                    (true, false) => {
                        LabelError::config("aim.far_s", ConfigReason::NotFinite { value: far_s })
                    }
                    (true, true) => LabelError::config(
                        "aim.far_s",
                        ConfigReason::Relation {
                            value: far_s,
                            rule: "at least",
                            other: "aim.near_s",
                            other_value: near_s,
                        },
                    ),
                })
            }
            AimPoint::Horizon { near_s, .. } if trajectory.timestamps().is_none() => Err(LabelError::config(
                "aim.near_s",
                ConfigReason::NeedsTimes { value: near_s },
            )),
            _ => Ok(()),
        }
    }
}

/// PID-baseline labels, one per frame. Their curvature is the one the wheel angle implies,
/// `tan(δ)/l_wb`.
///
/// # Errors
/// Bad settings, or [`AimPoint::Horizon`] on a trajectory without times.
pub fn pid_labels(
    trajectory: &Trajectory,
    axes: AxisConvention,
    vehicle: &VehicleParams,
    config: &PidConfig,
) -> Result<Vec<Label>, LabelError> {
    vehicle.validate()?;
    config.validate(trajectory)?;
    // A signed permutation: exact, unlike the same rotation as a quaternion.
    let ssil_from_axes = axes.ssil_from_self();
    let poses = trajectory.poses();
    let ts = trajectory.timestamps();
    let n = poses.len();
    let mut pid = PidController::new(config.k_p, config.k_i, config.k_d, config.window);
    let mut labels = Vec::with_capacity(n);
    for i in 0..n {
        let here = poses[i].translation.vector;
        let stopped = i + 1 < n && (poses[i + 1].translation.vector - here).norm() < config.min_step_m;
        let aim_world = match config.aim {
            AimPoint::Distance { min_distance_m } => poses[i + 1..]
                .iter()
                .map(|p| p.translation.vector)
                .find(|p| (p - here).norm() > min_distance_m),
            AimPoint::Horizon { near_s, far_s } => ts.and_then(|ts| {
                let at = |h: f64| position_at(trajectory, ts, i, h);
                Some(0.5 * (at(near_s)? + at(far_s)?))
            }),
        };
        // Aim point in the sensor frame of i, then in SSIL axes (X right, Y forward).
        let aim = aim_world.map(|p| ssil_from_axes * poses[i].inverse_transform_point(&p.into()));
        let e = match aim {
            Some(a) if !stopped => a.x.atan2(a.y).to_degrees() / 90.0,
            _ => 0.0,
        };
        let u = pid.step(e).clamp(-1.0, 1.0);
        let mut label = Label {
            frame: i,
            timestamp: ts.map(|t| t[i]),
            curvature_per_m: None,
            wheel_angle_rad: None,
            steering_wheel_angle_rad: None,
            speed_mps: i
                .checked_sub(1)
                .and_then(|j| dt_s(ts, j, i).map(|dt| (here - poses[j].translation.vector).norm() / dt)),
            status: LabelStatus::Valid,
        };
        if aim.is_none() {
            label.status = LabelStatus::NoAimPoint;
        } else if stopped {
            label.status = LabelStatus::Stationary {
                step_m: (poses[i + 1].translation.vector - here).norm(),
            };
        } else {
            let delta = u * vehicle.max_wheel_angle_rad;
            label.wheel_angle_rad = Some(delta);
            label.curvature_per_m = Some(curvature_from_wheel_angle(
                delta,
                vehicle.wheelbase_m,
                WheelAngleModel::RearAtan,
            ));
            label.steering_wheel_angle_rad = Some(vehicle.steering_from_wheel_angle(delta));
        }
        labels.push(label);
    }
    Ok(labels)
}

/// World position `horizon_s` after frame `i`, linearly interpolated between frames.
fn position_at(
    trajectory: &Trajectory,
    ts: &[spatial::Timestamp],
    i: usize,
    horizon_s: f64,
) -> Option<nalgebra::Vector3<f64>> {
    let target = ts[i].as_secs_f64() + horizon_s;
    let j = (i + 1..ts.len()).find(|&j| ts[j].as_secs_f64() >= target)?;
    let (t0, t1) = (ts[j - 1].as_secs_f64(), ts[j].as_secs_f64());
    let w = (target - t0) / (t1 - t0);
    let (p0, p1) = (
        trajectory.poses()[j - 1].translation.vector,
        trajectory.poses()[j].translation.vector,
    );
    Some(p0 + (p1 - p0) * w)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn pid_matches_hand_computation() {
        // Window 3 → [0, 0, 0]. Errors 0.2, 0.2, -0.1 with gains 1.25 / 0.75 / 0.3.
        let mut pid = PidController::new(1.25, 0.75, 0.3, 3);
        // [0, 0, 0.2]: P 0.25, I 0.75·0.2/3 = 0.05, D 0.3·0.2 = 0.06.
        assert_relative_eq!(pid.step(0.2), 0.36, epsilon = 1e-12);
        // [0, 0.2, 0.2]: P 0.25, I 0.75·0.4/3 = 0.1, D 0.
        assert_relative_eq!(pid.step(0.2), 0.35, epsilon = 1e-12);
        // [0.2, 0.2, -0.1]: P -0.125, I 0.75·0.3/3 = 0.075, D 0.3·(-0.3) = -0.09.
        assert_relative_eq!(pid.step(-0.1), -0.14, epsilon = 1e-12);
    }
}
