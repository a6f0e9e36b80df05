//! Labels for camera views away from the recorded pose (PilotNet's shifted and rotated views),
//! from the trajectory alone.
//!
//! A view is the recorded vehicle moved `right_m` to the right and turned `yaw_right_rad`
//! clockwise about its rear axle ([`ViewOffset`]). The steering that brings it back onto the
//! recorded path is that of the circular arc, tangent to the view's heading, through the
//! recorded path's rear-axle position a look-ahead distance ahead (pure pursuit):
//!
//! ```text
//! target in the view's planar SSIL axes (x right, y forward): (x, y)
//! κ = 2 x / (x² + y²)                  (positive = right)
//! δ = atan(l_wb κ),  steering-wheel angle = ratio · δ
//! ```
//!
//! [`lookahead_points`] finds the target of every frame on a `world_from_sensor` trajectory
//! (the odometry's), so a view's label needs no recorded steering at all. [`view_label`] adds
//! the difference between the view's arc and the recorded pose's own arc to the recorded
//! frame's label, so that at zero offset it is that label exactly.
//!
//! What this module does not do: render views (the simulator does), read files.

use spatial::{AxisConvention, Trajectory};

use crate::vehicle::VehicleParams;

/// A view's pose relative to the recorded vehicle: a lateral shift and a yaw about the rear
/// axle, SSIL signs (positive = right, clockwise).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ViewOffset {
    /// Lateral shift of the rear axle, metres, positive = right.
    pub right_m: f64,
    /// Heading change, radians, positive = clockwise (turned to the right).
    pub yaw_right_rad: f64,
}

impl ViewOffset {
    /// A point in the recorded vehicle's planar SSIL axes (x right, y forward, origin the rear
    /// axle), in the view's.
    #[must_use]
    pub fn to_view(&self, point_m: [f64; 2]) -> [f64; 2] {
        let (dx, dy) = (point_m[0] - self.right_m, point_m[1]);
        // The view's forward is (sin ψ, cos ψ) and its right (cos ψ, −sin ψ) in vehicle axes.
        let (s, c) = self.yaw_right_rad.sin_cos();
        [dx * c - dy * s, dx * s + dy * c]
    }
}

/// Curvature of the arc tangent to the heading at the origin through `target_m` (planar SSIL
/// axes: x right, y forward), 1/m, positive = right; 0 for a target at the origin.
#[must_use]
pub fn pursuit_curvature(target_m: [f64; 2]) -> f64 {
    let d2 = target_m[0].mul_add(target_m[0], target_m[1] * target_m[1]);
    if d2 < 1e-12 { 0.0 } else { 2.0 * target_m[0] / d2 }
}

/// How far ahead the target lies, as the expert's pure pursuit chooses it: `time_s · v +
/// min_m`, clamped to `[min_m, max_m]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lookahead {
    /// Seconds of travel at the frame's speed.
    pub time_s: f64,
    /// Shortest look-ahead, metres.
    pub min_m: f64,
    /// Longest look-ahead, metres.
    pub max_m: f64,
}

impl Default for Lookahead {
    /// The simulator expert's: 0.6 s, 4.5–14 m.
    fn default() -> Self {
        Self {
            time_s: 0.6,
            min_m: 4.5,
            max_m: 14.0,
        }
    }
}

impl Lookahead {
    /// The look-ahead distance at `speed_mps`, metres.
    #[must_use]
    pub fn distance_m(&self, speed_mps: f64) -> f64 {
        self.time_s
            .mul_add(speed_mps.max(0.0), self.min_m)
            .clamp(self.min_m, self.max_m.max(self.min_m))
    }
}

/// Per frame of a `world_from_sensor` trajectory (sensor axes `axes`), the rear-axle position
/// of the recorded path [`Lookahead::distance_m`] of path ahead, in that frame's planar SSIL
/// rear-axle axes (x right, y forward); `None` where the trajectory ends first.
///
/// `sensor_right_m` and `sensor_forward_m` place the sensor relative to the rear-axle centre
/// (SSIL vehicle axes); its axes are taken as parallel to the vehicle's in the ground plane.
/// The speed of frame i is the path length from frame `i − 1` to `i + 1` over their time (the
/// look-ahead's minimum where the trajectory has no times).
#[must_use]
pub fn lookahead_points(
    trajectory: &Trajectory,
    axes: AxisConvention,
    sensor_right_m: f64,
    sensor_forward_m: f64,
    lookahead: &Lookahead,
) -> Vec<Option<[f64; 2]>> {
    let poses = trajectory.poses();
    let n = poses.len();
    // Rear axle = sensor pose · sensor_from_rear; the offset is in SSIL axes, the pose in `axes`.
    let rear_in_sensor =
        axes.ssil_from_self().inverse() * nalgebra::Vector3::new(-sensor_right_m, -sensor_forward_m, 0.0);
    let rear: Vec<nalgebra::Point3<f64>> = poses
        .iter()
        .map(|p| p * nalgebra::Point3::from(rear_in_sensor))
        .collect();
    // Cumulative path length of the rear axle.
    let mut s = vec![0.0; n];
    for j in 1..n {
        s[j] = s[j - 1] + (rear[j] - rear[j - 1]).norm();
    }
    let times = trajectory.timestamps();
    (0..n)
        .map(|i| {
            let speed = match times {
                Some(ts) if n > 1 => {
                    let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
                    let dt = (ts[b] - ts[a]) as f64 * 1e-9;
                    if dt > 0.0 { (s[b] - s[a]) / dt } else { 0.0 }
                }
                _ => 0.0,
            };
            let goal = s[i] + lookahead.distance_m(speed);
            let j = (i + 1..n).find(|&j| s[j] >= goal)?;
            let in_i = |k: usize| {
                // Frame k's rear axle in frame i's rear-axle planar axes.
                let rel = poses[i].inverse() * rear[k];
                let base = poses[i].inverse() * rear[i];
                let ssil = axes.ssil_from_self() * (rel - base);
                [ssil.x, ssil.y]
            };
            let (a, b) = (in_i(j - 1), in_i(j));
            let seg = s[j] - s[j - 1];
            let f = if seg > 0.0 { (goal - s[j - 1]) / seg } else { 1.0 };
            Some([a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])])
        })
        .collect()
}

/// The steering-wheel angle of a view at `offset` of a recorded frame whose label is
/// `recorded_steering_rad` and whose look-ahead target is `target_m` (from
/// [`lookahead_points`]): the recorded label plus the change in the pursuit arc's steering,
/// `ratio · (atan(l_wb κ_view) − atan(l_wb κ_recorded))`, rad, positive = right. The result is
/// limited to the vehicle's lock.
#[must_use]
pub fn view_label(
    recorded_steering_rad: f64,
    target_m: [f64; 2],
    offset: ViewOffset,
    vehicle: &VehicleParams,
) -> f64 {
    let wheel = |kappa: f64| (vehicle.wheelbase_m * kappa).atan();
    let recorded = wheel(pursuit_curvature(target_m));
    let view = wheel(pursuit_curvature(offset.to_view(target_m)));
    let lock = vehicle
        .steering_from_wheel_angle(vehicle.max_wheel_angle_rad)
        .abs();
    (recorded_steering_rad + vehicle.steering_from_wheel_angle(view - recorded)).clamp(-lock, lock)
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use spatial::{Pose, Timestamp};

    /// A straight drive along ISO +x at `speed` m/s, 10 Hz, the sensor `forward` m ahead of
    /// the rear axle.
    fn straight(n: usize, speed: f64, forward: f64) -> Trajectory {
        let poses = (0..n)
            .map(|i| {
                Pose::from_parts(
                    Translation3::new(i as f64 * speed * 0.1 + forward, 0.0, 1.8),
                    UnitQuaternion::identity(),
                )
            })
            .collect();
        #[expect(clippy::cast_possible_wrap, reason = "a small frame count of the test")]
        let times = (0..n).map(|i| Timestamp(i as i64 * 100_000_000)).collect();
        Trajectory::new(poses, Some(times)).expect("trajectory")
    }

    #[test]
    fn a_point_ahead_lies_ahead_and_offsets_move_it_the_other_way() {
        let p = [0.0, 10.0];
        let right = ViewOffset {
            right_m: 1.0,
            yaw_right_rad: 0.0,
        };
        assert_relative_eq!(right.to_view(p)[0], -1.0);
        // Turned 90° right, a point straight ahead lies on the view's left.
        let turned = ViewOffset {
            right_m: 0.0,
            yaw_right_rad: std::f64::consts::FRAC_PI_2,
        };
        let q = turned.to_view(p);
        assert_relative_eq!(q[0], -10.0, epsilon = 1e-12);
        assert_relative_eq!(q[1], 0.0, epsilon = 1e-12);
    }

    #[test]
    fn pursuit_curvature_is_the_circle_through_the_target() {
        // A quarter circle of radius 5 to the right ends at (5, 5).
        assert_relative_eq!(pursuit_curvature([5.0, 5.0]), 0.2, epsilon = 1e-12);
        assert_relative_eq!(pursuit_curvature([-5.0, 5.0]), -0.2, epsilon = 1e-12);
        assert_relative_eq!(pursuit_curvature([0.0, 7.0]), 0.0);
        assert_relative_eq!(pursuit_curvature([0.0, 0.0]), 0.0);
    }

    #[test]
    fn on_a_straight_road_a_view_shifted_right_steers_left_by_the_look_ahead_arc() {
        let vehicle = VehicleParams::audi_q7_etron();
        let speed = 10.0;
        let look = Lookahead::default();
        let traj = straight(80, speed, 1.2);
        let points = lookahead_points(&traj, AxisConvention::Iso8855, 0.0, 1.2, &look);
        let target = points[10].expect("target");
        let l = look.distance_m(speed);
        assert_relative_eq!(target[0], 0.0, epsilon = 1e-9);
        assert_relative_eq!(target[1], l, epsilon = 1e-9);
        let d = 0.8;
        let label = view_label(
            0.0,
            target,
            ViewOffset {
                right_m: d,
                yaw_right_rad: 0.0,
            },
            &vehicle,
        );
        let kappa = -2.0 * d / (l * l + d * d);
        let expected = vehicle.steering_from_wheel_angle((vehicle.wheelbase_m * kappa).atan());
        assert!(label < 0.0, "a left turn: {label}");
        assert_relative_eq!(label, expected, epsilon = 1e-12);
        // The unshifted view keeps the recorded label.
        assert_relative_eq!(view_label(0.3, target, ViewOffset::default(), &vehicle), 0.3);
        // The last frames have no path far enough ahead.
        assert!(points[79].is_none());
    }

    #[test]
    fn on_a_circle_the_target_is_on_the_circle_and_the_recorded_arc_is_the_circle() {
        // Counter-clockwise (left) circle of radius 20 in ISO axes; the rear axle on it.
        let (r, n) = (20.0, 200);
        let poses: Vec<Pose> = (0..n)
            .map(|i| {
                let a = i as f64 * 0.02;
                let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a);
                Pose::from_parts(Translation3::new(r * a.sin(), r * (1.0 - a.cos()), 0.0), rot)
            })
            .collect();
        let traj = Trajectory::new(poses, None).expect("trajectory");
        let look = Lookahead::default();
        let points = lookahead_points(&traj, AxisConvention::Iso8855, 0.0, 0.0, &look);
        let t = points[5].expect("target");
        // On the circle centred 20 m to the left: (x + 20)² + y² = 20² (chord interpolation
        // cuts inside it by well under a centimetre).
        assert_relative_eq!((t[0] + r).hypot(t[1]), r, epsilon = 1e-3);
        assert_relative_eq!(pursuit_curvature(t), -1.0 / r, epsilon = 1e-4);
    }
}
