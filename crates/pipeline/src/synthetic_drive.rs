//! A seeded kinematic-bicycle drive: the interim embedded default data source of the pipeline.
//!
//! It stands in for the rapier world of `driving-sim` (not built yet): an expert steers a
//! bicycle model through straights, turns of several radii, lane changes and a stop, with a
//! steering-rate limit and first-order actuator lag, integrated at 100 Hz and sampled at the
//! LiDAR's 10 Hz. The recorded wheel angle is SIL's ground truth; the "odometry" poses are the
//! true ones corrupted by a seeded random walk of per-step errors, as LiDAR odometry drifts.

use ackermann_geometry::{VehicleParams, arc_motion};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, Normal};
use spatial::{Pose, Timestamp};

/// Settings of one drive.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveConfig {
    /// Seed of every random choice.
    pub seed: u64,
    /// Length of the drive, seconds.
    pub duration_s: f64,
    /// LiDAR (label) rate, Hz.
    pub frame_rate_hz: f64,
    /// Fastest wheel-angle change the steering actuator allows, rad/s.
    pub max_wheel_rate_rad_s: f64,
    /// Time constant of the steering actuator, seconds.
    pub actuator_lag_s: f64,
    /// Standard deviation of the odometry's per-frame translation error, metres.
    pub odom_sigma_m: f64,
    /// Standard deviation of the odometry's per-frame heading error, radians.
    pub odom_sigma_yaw_rad: f64,
    /// Where the LiDAR sits relative to the rear-axle midpoint (SSIL axes).
    pub rear_from_lidar: Pose,
}

impl DriveConfig {
    /// Two minutes at 10 Hz with odometry errors typical of KISS-ICP on KITTI
    /// (≈1 cm and 0.01° per frame).
    #[must_use]
    pub fn quick(seed: u64) -> Self {
        Self {
            seed,
            duration_s: 120.0,
            frame_rate_hz: 10.0,
            max_wheel_rate_rad_s: 0.6,
            actuator_lag_s: 0.1,
            odom_sigma_m: 0.01,
            odom_sigma_yaw_rad: 0.01f64.to_radians(),
            rear_from_lidar: Pose::translation(0.0, 1.3, 1.8),
        }
    }
}

/// One recorded drive.
#[derive(Debug, Clone)]
pub struct Drive {
    /// Frame times.
    pub timestamps: Vec<Timestamp>,
    /// True LiDAR poses (SSIL axes).
    pub world_from_lidar_true: Vec<Pose>,
    /// Drifting odometry estimate of the same poses, relative to the first frame.
    pub world_from_lidar_odom: Vec<Pose>,
    /// The expert's front-wheel angle at each frame time, rad, positive = right.
    pub wheel_angle_rad: Vec<f64>,
}

/// A manoeuvre of the expert: a target wheel angle held (or shaped) for a while.
#[derive(Debug, Clone, Copy)]
enum Manoeuvre {
    Straight {
        until_s: f64,
    },
    Turn {
        wheel_rad: f64,
        until_s: f64,
    },
    LaneChange {
        amplitude_rad: f64,
        start_s: f64,
        period_s: f64,
    },
    Stop {
        until_s: f64,
    },
}

fn next_manoeuvre(rng: &mut ChaCha8Rng, now_s: f64, vehicle: &VehicleParams, speed_mps: f64) -> Manoeuvre {
    match rng.random_range(0..10) {
        0..=2 => Manoeuvre::Straight {
            until_s: now_s + rng.random_range(2.0..6.0),
        },
        3..=6 => {
            let radius_m: f64 = rng.random_range(12.0..80.0);
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let angle = rng.random_range(0.5..1.8); // heading change, rad
            Manoeuvre::Turn {
                wheel_rad: sign * (vehicle.wheelbase_m / radius_m).atan(),
                until_s: now_s + angle * radius_m / speed_mps.max(1.0),
            }
        }
        7 | 8 => Manoeuvre::LaneChange {
            amplitude_rad: rng.random_range(0.02..0.06) * if rng.random_bool(0.5) { 1.0 } else { -1.0 },
            start_s: now_s,
            period_s: rng.random_range(2.5..4.0),
        },
        _ => Manoeuvre::Stop {
            until_s: now_s + rng.random_range(1.0..3.0),
        },
    }
}

/// Simulates one drive.
#[must_use]
pub fn simulate(config: &DriveConfig, vehicle: &VehicleParams) -> Drive {
    const SIM_HZ: f64 = 100.0;
    let dt = 1.0 / SIM_HZ;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let steps_per_frame = (SIM_HZ / config.frame_rate_hz).round().max(1.0) as usize;
    let n_frames = (config.duration_s * config.frame_rate_hz) as usize;

    let mut world_from_rear = Pose::identity();
    let (mut wheel, mut speed) = (0.0_f64, 8.0_f64);
    let mut cruise = 8.0_f64;
    let mut manoeuvre = Manoeuvre::Straight { until_s: 3.0 };
    let mut out = Drive {
        timestamps: Vec::with_capacity(n_frames),
        world_from_lidar_true: Vec::with_capacity(n_frames),
        world_from_lidar_odom: Vec::with_capacity(n_frames),
        wheel_angle_rad: Vec::with_capacity(n_frames),
    };
    let step_noise_t = Normal::new(0.0, config.odom_sigma_m.max(0.0)).ok();
    let step_noise_yaw = Normal::new(0.0, config.odom_sigma_yaw_rad.max(0.0)).ok();
    let mut odom = Pose::identity();
    for frame in 0..n_frames {
        let world_from_lidar = world_from_rear * config.rear_from_lidar;
        if let Some(prev) = out.world_from_lidar_true.last() {
            let mut step = prev.inverse() * world_from_lidar;
            if let (Some(nt), Some(ny)) = (step_noise_t, step_noise_yaw) {
                step *= Pose::from_parts(
                    Translation3::new(nt.sample(&mut rng), nt.sample(&mut rng), nt.sample(&mut rng)),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), ny.sample(&mut rng)),
                );
            }
            odom *= step;
        }
        out.timestamps.push(Timestamp::from_nanos(
            (frame as f64 * 1e9 / config.frame_rate_hz).round() as i64,
        ));
        out.world_from_lidar_true.push(world_from_lidar);
        out.world_from_lidar_odom.push(odom);
        out.wheel_angle_rad.push(wheel);

        for sub in 0..steps_per_frame {
            let now = (frame * steps_per_frame + sub) as f64 * dt;
            let (target_wheel, target_speed, done) = match manoeuvre {
                Manoeuvre::Straight { until_s } => (0.0, cruise, now >= until_s),
                Manoeuvre::Turn { wheel_rad, until_s } => (wheel_rad, cruise.min(9.0), now >= until_s),
                Manoeuvre::LaneChange {
                    amplitude_rad,
                    start_s,
                    period_s,
                } => {
                    let phase = (now - start_s) / period_s;
                    (
                        amplitude_rad * (std::f64::consts::TAU * phase).sin(),
                        cruise,
                        phase >= 1.0,
                    )
                }
                Manoeuvre::Stop { until_s } => (0.0, 0.0, now >= until_s && speed < 0.05),
            };
            if done {
                cruise = rng.random_range(5.0..12.0);
                manoeuvre = next_manoeuvre(&mut rng, now, vehicle, speed);
            }
            // Actuator: first-order lag towards the target, then the rate limit.
            let rate = ((target_wheel - wheel) / config.actuator_lag_s)
                .clamp(-config.max_wheel_rate_rad_s, config.max_wheel_rate_rad_s);
            wheel += rate * dt;
            speed += (target_speed - speed).clamp(-3.0 * dt, 1.5 * dt);
            speed = speed.max(0.0);
            let kappa = wheel.tan() / vehicle.wheelbase_m;
            world_from_rear *= arc_motion(kappa, speed * dt);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drives_are_deterministic_by_seed_and_move() {
        let q7 = VehicleParams::audi_q7_etron();
        let cfg = DriveConfig {
            duration_s: 20.0,
            ..DriveConfig::quick(3)
        };
        let (a, b) = (simulate(&cfg, &q7), simulate(&cfg, &q7));
        assert_eq!(a.wheel_angle_rad, b.wheel_angle_rad);
        assert_eq!(a.world_from_lidar_odom, b.world_from_lidar_odom);
        assert_eq!(a.timestamps.len(), 200);
        let c = simulate(&DriveConfig { seed: 4, ..cfg }, &q7);
        assert_ne!(a.wheel_angle_rad, c.wheel_angle_rad);
        let travelled = a.world_from_lidar_true[199].translation.vector.norm();
        assert!(travelled > 50.0, "{travelled}");
    }
}
