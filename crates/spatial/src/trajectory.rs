//! Sequences of sensor-to-world poses, optionally timestamped.

use crate::{AxisConvention, Pose, Timestamp};

/// A sequence of poses `world_from_sensor[i]`, one per frame, with an optional timestamp per
/// frame.
///
/// Invariants (checked by [`Trajectory::new`]): every pose is finite; when timestamps are present
/// there is exactly one per pose and they strictly increase.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    world_from_sensor: Vec<Pose>,
    timestamps: Option<Vec<Timestamp>>,
}

/// A trajectory that breaks an invariant of [`Trajectory`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TrajectoryError {
    /// Different numbers of poses and timestamps.
    #[error("{poses} poses but {timestamps} timestamps")]
    LengthMismatch {
        /// Number of poses.
        poses: usize,
        /// Number of timestamps.
        timestamps: usize,
    },
    /// Timestamps must strictly increase.
    #[error("timestamp of frame {index} ({current}) is not after that of frame {} ({previous})", index - 1)]
    NotIncreasing {
        /// 0-based frame index of the offending timestamp.
        index: usize,
        /// The timestamp before it.
        previous: Timestamp,
        /// The offending timestamp.
        current: Timestamp,
    },
    /// A pose holds NaN or infinity.
    #[error("pose of frame {index} is not finite")]
    NotFinite {
        /// 0-based frame index.
        index: usize,
    },
}

fn pose_is_finite(p: &Pose) -> bool {
    p.translation.vector.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite())
}

impl Trajectory {
    /// Builds a trajectory, checking its invariants.
    ///
    /// # Errors
    /// See [`TrajectoryError`].
    pub fn new(
        world_from_sensor: Vec<Pose>,
        timestamps: Option<Vec<Timestamp>>,
    ) -> Result<Self, TrajectoryError> {
        if let Some(index) = world_from_sensor.iter().position(|p| !pose_is_finite(p)) {
            return Err(TrajectoryError::NotFinite { index });
        }
        if let Some(ts) = &timestamps {
            if ts.len() != world_from_sensor.len() {
                return Err(TrajectoryError::LengthMismatch {
                    poses: world_from_sensor.len(),
                    timestamps: ts.len(),
                });
            }
            if let Some(i) = ts.windows(2).position(|w| w[1] <= w[0]) {
                return Err(TrajectoryError::NotIncreasing {
                    index: i + 1,
                    previous: ts[i],
                    current: ts[i + 1],
                });
            }
        }
        Ok(Self {
            world_from_sensor,
            timestamps,
        })
    }

    /// The poses, `world_from_sensor[i]`.
    #[must_use]
    pub fn poses(&self) -> &[Pose] {
        &self.world_from_sensor
    }

    /// The timestamps, if known.
    #[must_use]
    pub fn timestamps(&self) -> Option<&[Timestamp]> {
        self.timestamps.as_deref()
    }

    /// Number of frames.
    #[must_use]
    pub fn len(&self) -> usize {
        self.world_from_sensor.len()
    }

    /// Whether there are no frames.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.world_from_sensor.is_empty()
    }

    /// The pose of frame `curr` seen from frame `prev`: `prev_from_curr = world_from_prev⁻¹ ·
    /// world_from_curr` (methods.md §0.1). Independent of where the world origin is.
    ///
    /// # Panics
    /// If an index is out of range.
    #[must_use]
    pub fn relative(&self, prev: usize, curr: usize) -> Pose {
        self.world_from_sensor[prev].inverse() * self.world_from_sensor[curr]
    }

    /// Cumulative path length in metres of the sensor origin, one entry per frame (0 first).
    #[must_use]
    pub fn path_lengths_m(&self) -> Vec<f64> {
        let mut acc = 0.0;
        let mut out = Vec::with_capacity(self.len());
        for (i, p) in self.world_from_sensor.iter().enumerate() {
            if i > 0 {
                acc += (p.translation.vector - self.world_from_sensor[i - 1].translation.vector).norm();
            }
            out.push(acc);
        }
        out
    }

    /// The same motion with sensor and world axes re-expressed from `from` to `to`
    /// (see [`AxisConvention::convert_pose`]). Use it when the world frame is the first sensor
    /// frame, as for KITTI ground truth and odometry output.
    #[must_use]
    pub fn convert_axes(&self, from: AxisConvention, to: AxisConvention) -> Self {
        Self {
            world_from_sensor: self
                .world_from_sensor
                .iter()
                .map(|p| from.convert_pose(to, p))
                .collect(),
            timestamps: self.timestamps.clone(),
        }
    }

    /// Re-expresses the trajectory of one sensor as that of another rigidly attached one:
    /// `world'_from_b[i] = (a_from_b)⁻¹ · world_from_a[i] · a_from_b`, i.e. the world frame becomes
    /// the first `b` frame when it was the first `a` frame. KITTI ground truth of camera 0 becomes
    /// velodyne poses with `a_from_b = cam_from_velo = Tr` (`T_velo = Tr⁻¹ · T_cam · Tr`).
    #[must_use]
    pub fn conjugate(&self, a_from_b: &Pose) -> Self {
        let inv = a_from_b.inverse();
        Self {
            world_from_sensor: self
                .world_from_sensor
                .iter()
                .map(|p| inv * p * a_from_b)
                .collect(),
            timestamps: self.timestamps.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn rejects_bad_timestamps_and_poses() {
        let p = Pose::identity();
        let err = Trajectory::new(vec![p; 3], Some(vec![Timestamp(0), Timestamp(5), Timestamp(5)]));
        assert_eq!(
            err,
            Err(TrajectoryError::NotIncreasing {
                index: 2,
                previous: Timestamp(5),
                current: Timestamp(5)
            })
        );
        assert!(matches!(
            Trajectory::new(vec![p; 2], Some(vec![Timestamp(0)])),
            Err(TrajectoryError::LengthMismatch { .. })
        ));
        let mut bad = p;
        bad.translation.vector.x = f64::NAN;
        assert_eq!(
            Trajectory::new(vec![p, bad], None),
            Err(TrajectoryError::NotFinite { index: 1 })
        );
    }

    #[test]
    fn relative_pose_does_not_depend_on_the_world_origin() {
        let step = Pose::from_parts(
            Translation3::new(0.3, 1.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -0.05),
        );
        let far = Pose::from_parts(
            Translation3::new(580.0, -320.0, 12.0),
            UnitQuaternion::from_euler_angles(0.01, 0.02, 2.5),
        );
        let traj = Trajectory::new(vec![far, far * step], None).expect("valid");
        assert_relative_eq!(
            traj.relative(0, 1).to_homogeneous(),
            step.to_homogeneous(),
            epsilon = 1e-9
        );
    }

    #[test]
    fn conjugate_round_trips() {
        let a_from_b = Pose::from_parts(
            Translation3::new(0.2, -0.1, 0.5),
            UnitQuaternion::from_euler_angles(1.0, 0.0, 0.5),
        );
        let traj = Trajectory::new(
            vec![
                Pose::identity(),
                Pose::from_parts(
                    Translation3::new(1.0, 2.0, 3.0),
                    UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
                ),
            ],
            None,
        )
        .expect("valid");
        let back = traj.conjugate(&a_from_b).conjugate(&a_from_b.inverse());
        for (x, y) in back.poses().iter().zip(traj.poses()) {
            assert_relative_eq!(x.to_homogeneous(), y.to_homogeneous(), epsilon = 1e-12);
        }
        assert_relative_eq!(traj.path_lengths_m()[1], 14f64.sqrt(), epsilon = 1e-12);
    }
}
