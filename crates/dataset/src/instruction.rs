//! The VAD / UniAD instruction rule: a high-level [`Instruction`] from where the vehicle will be
//! a fixed time ahead (datasets.md §4).
//!
//! VAD (`vad_nuscenes_converter.py`) takes the pose 6 keyframes (3.0 s at 2 Hz) ahead, moves it
//! into the current LIDAR_TOP frame (x right, y forward) and reads its lateral coordinate `x_T`:
//! `x_T ≥ 2 m` → right, `x_T ≤ −2 m` → left, otherwise straight. UniAD uses the same ±2 m rule on
//! its last valid step. When the drive ends before the horizon, VAD repeats the last pose and
//! UniAD uses the last valid step: both amount to taking the last pose, which this rule does too
//! and reports through [`FutureInstruction::full_horizon`].
//!
//! The rule works on any body frame whose axes are SSIL's (X right, Y forward, Z up): the SSIL
//! vehicle frame, or nuScenes' LIDAR_TOP frame to replicate VAD exactly. It never returns
//! [`Instruction::FollowLane`]: VAD and UniAD have no such class, and how SSIL splits "no turn"
//! into straight and follow-lane is left to the caller.

use spatial::{Pose, Timestamp, Trajectory};

use crate::Instruction;

/// The parameters of the rule. [`InstructionRule::vad`] gives VAD's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InstructionRule {
    /// How far ahead the future pose is taken, seconds (VAD: 6 keyframes at 2 Hz = 3.0 s).
    pub horizon_s: f64,
    /// Lateral offset at or beyond which the instruction is a turn, metres (VAD: 2.0).
    pub lateral_threshold_m: f64,
    /// A future that ends more than this before the horizon is reported as not full, seconds
    /// (default: half a nuScenes keyframe interval, 0.25 s).
    pub horizon_tolerance_s: f64,
}

impl Default for InstructionRule {
    fn default() -> Self {
        Self::vad()
    }
}

/// The instruction of one frame with what it was computed from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FutureInstruction {
    /// The instruction.
    pub instruction: Instruction,
    /// Lateral coordinate of the future body origin in the current body frame, metres,
    /// positive = right.
    pub lateral_m: f64,
    /// Index of the future pose used.
    pub future_index: usize,
    /// Whether the drive reached the horizon; `false` when the last pose was used instead
    /// (VAD's `fut_valid_flag == False`).
    pub full_horizon: bool,
}

/// Input the rule cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InstructionError {
    /// The trajectory has no timestamps, so there is no horizon to look up.
    #[error("the trajectory has no timestamps")]
    NoTimestamps,
    /// A rule parameter is negative or not finite.
    #[error("instruction rule parameter {name} = {value} must be finite and non-negative")]
    BadRule {
        /// The parameter's name.
        name: &'static str,
        /// Its value.
        value: f64,
    },
}

impl InstructionRule {
    /// VAD's rule: 3.0 s ahead, ±2.0 m, 0.25 s tolerance on the horizon.
    #[must_use]
    pub const fn vad() -> Self {
        Self {
            horizon_s: 3.0,
            lateral_threshold_m: 2.0,
            horizon_tolerance_s: 0.25,
        }
    }

    /// Classifies a lateral offset (metres, positive = right): `≥ threshold` → right,
    /// `≤ −threshold` → left, otherwise straight. `None` when the offset is not finite.
    #[must_use]
    pub fn classify_lateral(&self, lateral_right_m: f64) -> Option<Instruction> {
        if !lateral_right_m.is_finite() {
            None
        } else if lateral_right_m >= self.lateral_threshold_m {
            Some(Instruction::Right)
        } else if lateral_right_m <= -self.lateral_threshold_m {
            Some(Instruction::Left)
        } else {
            Some(Instruction::Straight)
        }
    }

    /// The lateral offset (positive = right) of the future body origin seen from the current
    /// body frame: the X component of `world_from_now⁻¹ · world_from_future`. Both bodies use
    /// SSIL axes (X right, Y forward, Z up).
    #[must_use]
    pub fn lateral_m(world_from_now: &Pose, world_from_future: &Pose) -> f64 {
        (world_from_now.inverse() * world_from_future)
            .translation
            .vector
            .x
    }

    /// Classifies the future pose `world_from_future` seen from `world_from_now` (SSIL axes for
    /// both bodies). `None` when a pose is not finite.
    #[must_use]
    pub fn classify(&self, world_from_now: &Pose, world_from_future: &Pose) -> Option<Instruction> {
        self.classify_lateral(Self::lateral_m(world_from_now, world_from_future))
    }

    fn check(&self) -> Result<(), InstructionError> {
        for (name, value) in [
            ("horizon_s", self.horizon_s),
            ("lateral_threshold_m", self.lateral_threshold_m),
            ("horizon_tolerance_s", self.horizon_tolerance_s),
        ] {
            if !value.is_finite() || value < 0.0 {
                return Err(InstructionError::BadRule { name, value });
            }
        }
        Ok(())
    }

    /// Which pose lies the horizon ahead of frame `i`: the index whose time is nearest to
    /// `times[i] + horizon` (the later one on a tie), or the last index when the drive ends
    /// first. Returns the index and whether the horizon was reached (within the tolerance).
    ///
    /// `times` must be strictly increasing (as in a [`Trajectory`]); `i` past the end gives
    /// `None`.
    #[must_use]
    pub fn future_index(&self, times: &[Timestamp], i: usize) -> Option<(usize, bool)> {
        let now = *times.get(i)?;
        let last = times.len() - 1;
        let horizon_ns = Timestamp::try_from_secs_f64(self.horizon_s).ok()?.as_nanos();
        let tolerance_ns = Timestamp::try_from_secs_f64(self.horizon_tolerance_s)
            .ok()?
            .as_nanos();
        let target = now + horizon_ns;
        if times[last] < target {
            let full = times[last] >= target + tolerance_ns.saturating_neg();
            return Some((last, full));
        }
        // First index at or after the target; it exists because times[last] >= target.
        let after = times.partition_point(|t| *t < target);
        let before = after.saturating_sub(1).max(i);
        // i128: the differences of extreme times do not overflow.
        let gap = |a: Timestamp, b: Timestamp| i128::from(a.as_nanos()) - i128::from(b.as_nanos());
        let j = if gap(target, times[before]) < gap(times[after], target) {
            before
        } else {
            after
        };
        Some((j, true))
    }

    /// Labels every frame of a timestamped trajectory of `world_from_body` poses (SSIL axes for
    /// the body) with the instruction the horizon ahead.
    ///
    /// # Errors
    /// [`InstructionError::NoTimestamps`] for a trajectory without times;
    /// [`InstructionError::BadRule`] for a negative or non-finite parameter.
    pub fn label(&self, trajectory: &Trajectory) -> Result<Vec<FutureInstruction>, InstructionError> {
        self.check()?;
        let times = trajectory.timestamps().ok_or(InstructionError::NoTimestamps)?;
        let poses = trajectory.poses();
        let mut out = Vec::with_capacity(poses.len());
        for i in 0..poses.len() {
            // `i` is in range and the rule was checked, so both lookups succeed; the fallbacks
            // are never taken.
            let (j, full_horizon) = self.future_index(times, i).unwrap_or((i, false));
            let lateral_m = Self::lateral_m(&poses[i], &poses[j]);
            let instruction = self.classify_lateral(lateral_m).unwrap_or(Instruction::Straight);
            out.push(FutureInstruction {
                instruction,
                lateral_m,
                future_index: j,
                full_horizon,
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rigid transform from a translation and a yaw about +Z (counter-clockwise = left).
    fn planar(x: f64, y: f64, yaw: f64) -> Pose {
        Pose::new([x, y, 0.0].into(), [0.0, 0.0, yaw].into())
    }

    fn close(a: f64, b: f64, eps: f64) -> bool {
        (a - b).abs() <= eps
    }

    /// `n` poses at 2 Hz of a body driving at `speed` m/s along its +Y with a constant yaw rate
    /// (rad/s, positive = left, i.e. counter-clockwise about Z), starting at `world_from_start`.
    fn arc(world_from_start: Pose, n: usize, speed: f64, yaw_rate: f64) -> Trajectory {
        let dt = 0.5;
        let mut poses = Vec::new();
        let mut times = Vec::new();
        for k in 0..n {
            let t = k as f64 * dt;
            let yaw = yaw_rate * t;
            // Forward is +Y; a left turn bends towards −X.
            let (x, y) = if yaw_rate == 0.0 {
                (0.0, speed * t)
            } else {
                let r = speed / yaw_rate;
                (-r * (1.0 - yaw.cos()), r * yaw.sin())
            };
            poses.push(world_from_start * planar(x, y, yaw));
            #[expect(clippy::cast_possible_wrap, reason = "a small frame count of the test")]
            times.push(Timestamp::from_micros(1_532_402_927_647_951 + k as i64 * 500_000));
        }
        Trajectory::new(poses, Some(times)).expect("valid trajectory")
    }

    #[test]
    fn left_right_and_straight_arcs() {
        let rule = InstructionRule::vad();
        for (yaw_rate, expected) in [
            (0.25, Instruction::Left),
            (-0.25, Instruction::Right),
            (0.0, Instruction::Straight),
            // 5 m/s, 0.02 rad/s: about 0.45 m off after 3 s, below the threshold.
            (0.02, Instruction::Straight),
        ] {
            let traj = arc(planar(411.3, 1180.9, 2.3), 10, 5.0, yaw_rate);
            let labels = rule.label(&traj).expect("labels");
            assert_eq!(labels.len(), 10);
            assert_eq!(labels[0].instruction, expected, "yaw rate {yaw_rate}");
            assert_eq!(labels[0].future_index, 6);
            assert!(labels[0].full_horizon);
            // Closed form of the lateral offset after 3 s.
            let yaw = yaw_rate * 3.0;
            let x = if yaw_rate == 0.0 {
                0.0
            } else {
                -(5.0 / yaw_rate) * (1.0 - yaw.cos())
            };
            assert!(
                close(labels[0].lateral_m, x, 1e-9),
                "{} vs {x}",
                labels[0].lateral_m
            );
        }
    }

    #[test]
    fn thresholds_are_inclusive() {
        let rule = InstructionRule::vad();
        assert_eq!(rule.classify_lateral(2.0), Some(Instruction::Right));
        assert_eq!(rule.classify_lateral(-2.0), Some(Instruction::Left));
        assert_eq!(rule.classify_lateral(1.999), Some(Instruction::Straight));
        assert_eq!(rule.classify_lateral(-1.999), Some(Instruction::Straight));
        assert_eq!(rule.classify_lateral(f64::NAN), None);
        assert_eq!(
            rule.classify(&planar(5.0, 5.0, 0.0), &planar(2.5, 30.0, 0.4)),
            Some(Instruction::Left)
        );
    }

    #[test]
    fn the_end_of_a_drive_uses_the_last_pose() {
        let rule = InstructionRule::vad();
        let traj = arc(Pose::identity(), 8, 5.0, 0.3);
        let labels = rule.label(&traj).expect("labels");
        // Frame 1 reaches 3.0 s exactly at index 7; frame 2 does not.
        assert_eq!((labels[1].future_index, labels[1].full_horizon), (7, true));
        assert_eq!((labels[2].future_index, labels[2].full_horizon), (7, false));
        assert_eq!((labels[7].future_index, labels[7].full_horizon), (7, false));
        assert_eq!(labels[7].instruction, Instruction::Straight);
        assert_eq!(labels[7].lateral_m, 0.0);
    }

    #[test]
    fn the_nearest_time_to_the_horizon_is_taken() {
        let rule = InstructionRule::vad();
        // Keyframes slightly under 0.5 s apart: 6 steps end 1 ms short of 3 s.
        let times: Vec<Timestamp> = (0..10).map(|k| Timestamp(k * 499_833_333)).collect();
        assert_eq!(rule.future_index(&times, 0), Some((6, true)));
        assert_eq!(rule.future_index(&times, 3), Some((9, true)));
        // 4 + 6 = 10 is past the end, but index 9 is only 0.5 s short: not full.
        assert_eq!(rule.future_index(&times, 4), Some((9, false)));
        assert_eq!(rule.future_index(&times, 10), None);
        // Within the tolerance of the horizon counts as full.
        let times = [Timestamp(0), Timestamp(2_900_000_000)];
        assert_eq!(rule.future_index(&times, 0), Some((1, true)));
    }

    #[test]
    fn rejects_bad_input() {
        let traj = Trajectory::new(vec![Pose::identity()], None).expect("valid");
        assert_eq!(
            InstructionRule::vad().label(&traj),
            Err(InstructionError::NoTimestamps)
        );
        let rule = InstructionRule {
            horizon_s: f64::NAN,
            ..InstructionRule::vad()
        };
        let traj = arc(Pose::identity(), 3, 1.0, 0.0);
        assert!(matches!(
            rule.label(&traj),
            Err(InstructionError::BadRule {
                name: "horizon_s",
                ..
            })
        ));
    }

    /// Mirroring a drive left-right swaps left and right and keeps straight, for any start
    /// heading, speed and yaw rate (a deterministic sweep).
    #[test]
    fn mirroring_swaps_left_and_right() {
        let rule = InstructionRule::vad();
        for heading in [-3.1, -1.0, 0.0, 0.7, 2.9] {
            for speed in [0.0, 0.4, 3.0, 9.5, 14.0] {
                for yaw_rate in [-0.6, -0.21, -0.05, 0.0, 0.013, 0.2, 0.55] {
                    let start = planar(-50.0, 20.0, heading);
                    let a = rule.label(&arc(start, 8, speed, yaw_rate)).expect("labels");
                    let b = rule.label(&arc(start, 8, speed, -yaw_rate)).expect("labels");
                    for (x, y) in a.iter().zip(&b) {
                        assert!(close(x.lateral_m, -y.lateral_m, 1e-6));
                        let mirrored = match x.instruction {
                            Instruction::Left => Instruction::Right,
                            Instruction::Right => Instruction::Left,
                            other => other,
                        };
                        if (x.lateral_m.abs() - rule.lateral_threshold_m).abs() > 1e-6 {
                            assert_eq!(mirrored, y.instruction);
                        }
                    }
                }
            }
        }
    }
}
