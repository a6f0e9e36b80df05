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
    points
        .iter()
        .zip(times_s)
        .map(|(p, &tau)| {
            let a = tau / interval_s;
            UnitQuaternion::from_scaled_axis(omega * a) * p + t * a
        })
        .collect()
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
