//! Constant-velocity motion compensation of a sweep.
//!
//! A point measured `τ` seconds after the scan's reference time lies in the sensor frame of that
//! instant; under constant velocity that frame is `exp(τ/Δt · log(prev_from_curr))` relative to the
//! reference frame, so `p_ref = R(α) p + α t` with `α = τ / Δt` (rotation and translation
//! interpolated separately — equal to the screw motion to second order over one sweep).

use nalgebra::{Rotation3, UnitQuaternion};
use spatial::{AxisConvention, Pose};

use crate::Point;

/// Per-point times relative to the end of the sweep, from the azimuth of a sensor that spins
/// clockwise seen from above (Velodyne): `τ = (s − 1) · sweep_period_s`, `s = ½(−atan2(y, x)/π + 1)`
/// in ISO axes — KISS-ICP's rule for scans without times.
#[must_use]
pub fn azimuth_times(points: &[Point], axes: AxisConvention, sweep_period_s: f64) -> Vec<f64> {
    let iso_from_axes: Rotation3<f64> = axes.to_from(AxisConvention::Iso8855);
    points
        .iter()
        .map(|p| {
            let q = iso_from_axes * p;
            let s = 0.5 * (-q.y.atan2(q.x) / std::f64::consts::PI + 1.0);
            (s - 1.0) * sweep_period_s
        })
        .collect()
}

/// Moves every point to the sensor frame at the reference time (`τ = 0`), given the motion
/// `prev_from_curr` over `interval_s` seconds.
#[must_use]
pub fn deskew(points: &[Point], times_s: &[f64], prev_from_curr: &Pose, interval_s: f64) -> Vec<Point> {
    let omega = prev_from_curr.rotation.scaled_axis();
    let t = prev_from_curr.translation.vector;
    // Points of one firing share a time: the rotation is computed once per run of equal times.
    let mut last: Option<(f64, Rotation3<f64>)> = None;
    points
        .iter()
        .zip(times_s)
        .map(|(p, &tau)| {
            let a = tau / interval_s;
            let r = match last {
                Some((prev, r)) if prev.to_bits() == tau.to_bits() => r,
                _ => {
                    let r = UnitQuaternion::from_scaled_axis(omega * a).to_rotation_matrix();
                    last = Some((tau, r));
                    r
                }
            };
            r * p + t * a
        })
        .collect()
}

/// The motion over `current_interval_s` at the velocity of the sweep that ends the current step,
/// from the registered motions of the current and the previous step (`prev_from_curr` each),
/// each taken as its mean velocity at its midpoint and extrapolated linearly to the sweep's
/// midpoint (`sweep_span_s / 2` before its end): rotation vector and translation per second,
/// both in the body frame, where a vehicle's velocity varies slowly.
///
/// Where a step lasts one sweep (10 Hz) the sweep is the step and the current motion is
/// returned as it is; over a 0.5 s keyframe step the velocity at the sweep is the current
/// step's mean plus 0.4 of the change since the previous step.
#[must_use]
pub fn sweep_motion(
    current: &Pose,
    current_interval_s: f64,
    previous: &Pose,
    previous_interval_s: f64,
    sweep_span_s: f64,
) -> Pose {
    let lead = 0.5 * (current_interval_s - sweep_span_s).max(0.0);
    let gap = 0.5 * (current_interval_s + previous_interval_s);
    if lead <= 0.0 || gap <= 0.0 {
        return *current;
    }
    let f = lead / gap;
    let (w_cur, t_cur) = (
        current.rotation.scaled_axis() / current_interval_s,
        current.translation.vector / current_interval_s,
    );
    let (w_prev, t_prev) = (
        previous.rotation.scaled_axis() / previous_interval_s,
        previous.translation.vector / previous_interval_s,
    );
    let w = w_cur + f * (w_cur - w_prev);
    let t = t_cur + f * (t_cur - t_prev);
    Pose::from_parts(
        (t * current_interval_s).into(),
        UnitQuaternion::from_scaled_axis(w * current_interval_s),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn a_point_seen_earlier_is_moved_by_the_partial_motion() {
        // Moving 1 m forward (ISO x) per 0.1 s; a point seen 0.05 s before the reference time.
        let motion = Pose::translation(1.0, 0.0, 0.0);
        let out = deskew(&[Point::new(10.0, 0.0, 0.0)], &[-0.05], &motion, 0.1);
        // At -0.05 s the sensor was 0.5 m behind: the point is 0.5 m closer now.
        assert_relative_eq!(out[0], Point::new(9.5, 0.0, 0.0), epsilon = 1e-12);
    }

    #[test]
    fn the_sweep_velocity_is_extrapolated_linearly_from_two_steps() {
        // Yaw rate ω(t) = a + b·t and speed v(t) = c + d·t (rates that grow linearly): each step's
        // mean rate is the rate at its midpoint, so a linear extrapolation is exact.
        let (a, b, c, d) = (0.1, 0.4, 5.0, 2.0);
        let rate = |t: f64| (a + b * t, c + d * t);
        // Previous step over [0, 0.4] s, current over [0.4, 0.9] s; sweep [0.8, 0.9] s.
        let mean_step = |t0: f64, t1: f64| {
            let (w, v) = rate(0.5 * (t0 + t1));
            let dt = t1 - t0;
            Pose::from_parts(
                nalgebra::Translation3::new(v * dt, 0.0, 0.0),
                UnitQuaternion::from_scaled_axis(nalgebra::Vector3::z() * (w * dt)),
            )
        };
        let m = sweep_motion(&mean_step(0.4, 0.9), 0.5, &mean_step(0.0, 0.4), 0.4, 0.1);
        let (w, v) = rate(0.85);
        assert_relative_eq!(m.rotation.scaled_axis().z, w * 0.5, epsilon = 1e-12);
        assert_relative_eq!(m.translation.vector.x, v * 0.5, epsilon = 1e-12);
        // A step of one sweep: the sweep is the step.
        let cur = mean_step(0.8, 0.9);
        assert_eq!(sweep_motion(&cur, 0.1, &mean_step(0.7, 0.8), 0.1, 0.1), cur);
    }

    #[test]
    fn azimuth_times_span_one_sweep() {
        let pts = [
            Point::new(-1.0, 1e-9, 0.0),
            Point::new(1.0, 0.0, 0.0),
            Point::new(-1.0, -1e-9, 0.0),
        ];
        let t = azimuth_times(&pts, AxisConvention::Iso8855, 0.1);
        assert_relative_eq!(t[0], -0.1, epsilon = 1e-6);
        assert_relative_eq!(t[1], -0.05, epsilon = 1e-12);
        assert_relative_eq!(t[2], 0.0, epsilon = 1e-6);
    }
}
