//! A planar trajectory from speed and yaw rate, for the instruction rule: A2D2 ships no pose
//! table (datasets.md §2.8).

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use spatial::{AxisConvention, Pose};

/// The most grid steps [`DeadReckoning::integrate`] takes (27 hours at 10 ms).
pub const MAX_STEPS: usize = 10_000_000;

/// A dead-reckoned planar track on a fixed time grid. The world frame is the vehicle frame at
/// the start (ISO 8855 axes: x forward, y left, z up); headings are counter-clockwise.
#[derive(Debug, Clone, PartialEq)]
pub struct DeadReckoning {
    start_us: i64,
    step_us: i64,
    /// `(x, y, heading)` at `start_us + k · step_us`.
    states: Vec<[f64; 3]>,
}

impl DeadReckoning {
    /// Integrates `speed_mps(t)` and `yaw_rate_radps(t)` (counter-clockwise positive) from
    /// `start_us` to `end_us` in steps of `step_us`, with the midpoint rule (exact headings, and
    /// positions within O(step³) of the arc per step). The track stops early at the first step
    /// where either signal gives `None`. `None` when `step_us` is not positive, `end_us` is
    /// before `start_us`, or the span needs more than [`MAX_STEPS`] steps.
    pub fn integrate(
        start_us: i64,
        end_us: i64,
        step_us: i64,
        speed_mps: impl Fn(i64) -> Option<f64>,
        yaw_rate_radps: impl Fn(i64) -> Option<f64>,
    ) -> Option<Self> {
        if step_us <= 0 || end_us < start_us {
            return None;
        }
        let steps = (i128::from(end_us) - i128::from(start_us)) / i128::from(step_us);
        let steps = usize::try_from(steps).ok().filter(|&n| n <= MAX_STEPS)?;
        let dt = step_us as f64 * 1e-6;
        let mut states = Vec::with_capacity(steps + 1);
        states.push([0.0, 0.0, 0.0]);
        let mut t = start_us;
        for _ in 0..steps {
            let mid = t.saturating_add(step_us / 2);
            let (Some(v), Some(w)) = (speed_mps(mid), yaw_rate_radps(mid)) else {
                break;
            };
            let [x, y, psi] = states[states.len() - 1];
            let psi_mid = psi + 0.5 * w * dt;
            states.push([
                x + v * dt * psi_mid.cos(),
                y + v * dt * psi_mid.sin(),
                psi + w * dt,
            ]);
            t = t.saturating_add(step_us);
        }
        Some(Self {
            start_us,
            step_us,
            states,
        })
    }

    /// First time of the track, µs.
    #[must_use]
    pub fn start_us(&self) -> i64 {
        self.start_us
    }

    /// Last time of the track, µs.
    #[must_use]
    pub fn end_us(&self) -> i64 {
        let n = i64::try_from(self.states.len() - 1).unwrap_or(i64::MAX);
        self.start_us.saturating_add(n.saturating_mul(self.step_us))
    }

    /// `(x, y, heading)` at `t_us`, interpolated between grid points; `None` outside the track.
    #[must_use]
    pub fn state_at(&self, t_us: i64) -> Option<[f64; 3]> {
        if t_us < self.start_us || t_us > self.end_us() {
            return None;
        }
        let offset = (i128::from(t_us) - i128::from(self.start_us)) as f64 / self.step_us as f64;
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "in 0..len by the check"
        )]
        let k = (offset.floor() as usize).min(self.states.len() - 1);
        let w = offset - k as f64;
        let a = self.states[k];
        let b = self.states.get(k + 1).copied().unwrap_or(a);
        Some([0, 1, 2].map(|i| a[i] + w * (b[i] - a[i])))
    }

    /// `world_from_vehicle` at `t_us` with the vehicle in **SSIL** axes (X right, Y forward,
    /// Z up); `None` outside the track.
    #[must_use]
    pub fn world_from_vehicle(&self, t_us: i64) -> Option<Pose> {
        let [x, y, psi] = self.state_at(t_us)?;
        let world_from_iso = Pose::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), psi),
        );
        Some(world_from_iso * AxisConvention::Ssil.to_from_pose(AxisConvention::Iso8855))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn a_constant_turn_follows_the_circle() {
        // 10 m/s, +0.2 rad/s (left) for 5 s: radius 50 m.
        let dr = DeadReckoning::integrate(1_000_000, 6_000_000, 10_000, |_| Some(10.0), |_| Some(0.2))
            .expect("track");
        assert_eq!(dr.end_us(), 6_000_000);
        let [x, y, psi] = dr.state_at(4_000_000).expect("inside");
        assert_relative_eq!(psi, 0.6, epsilon = 1e-12);
        assert_relative_eq!(x, 50.0 * 0.6f64.sin(), epsilon = 1e-4);
        assert_relative_eq!(y, 50.0 * (1.0 - 0.6f64.cos()), epsilon = 1e-4);
        // In SSIL axes the vehicle's forward (+Y) points along the heading, and left is −X.
        let p = dr.world_from_vehicle(4_000_000).expect("inside");
        assert_relative_eq!(
            p.rotation * Vector3::y(),
            Vector3::new(0.6f64.cos(), 0.6f64.sin(), 0.0),
            epsilon = 1e-12
        );
        let now = dr.world_from_vehicle(1_000_000).expect("start");
        let lateral = (now.inverse() * p).translation.vector.x;
        assert_relative_eq!(lateral, -50.0 * (1.0 - 0.6f64.cos()), epsilon = 1e-4);
        assert_eq!(dr.state_at(999_999), None);
        assert_eq!(dr.state_at(6_000_001), None);
    }

    #[test]
    fn stops_where_a_signal_ends() {
        let dr = DeadReckoning::integrate(
            0,
            1_000_000,
            10_000,
            |t| (t < 500_000).then_some(1.0),
            |_| Some(0.0),
        )
        .expect("track");
        assert_eq!(dr.end_us(), 500_000);
        assert_relative_eq!(dr.state_at(500_000).expect("end")[0], 0.5, epsilon = 1e-12);
        assert_eq!(
            DeadReckoning::integrate(0, 10, 0, |_| Some(1.0), |_| Some(0.0)),
            None
        );
        assert_eq!(
            DeadReckoning::integrate(10, 0, 1, |_| Some(1.0), |_| Some(0.0)),
            None
        );
        assert_eq!(
            DeadReckoning::integrate(i64::MIN, i64::MAX, 1, |_| Some(1.0), |_| Some(0.0)),
            None
        );
    }
}
