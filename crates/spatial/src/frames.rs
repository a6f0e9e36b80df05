//! Axis conventions and the rotations between them.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use crate::Pose;

/// The axis convention of a body (sensor or vehicle) frame.
///
/// All three are right-handed. SSIL's labels are defined in [`AxisConvention::Ssil`]:
/// a positive turning curvature, wheel angle or steering-wheel angle is a turn to the **right**.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AxisConvention {
    /// SSIL vehicle frame: X right, Y forward, Z up.
    Ssil,
    /// ISO 8855 / ROS REP-103 / KITTI velodyne: x forward, y left, z up.
    Iso8855,
    /// KITTI camera 0 (and the optical frame of most cameras): x right, y down, z forward.
    KittiCamera,
}

impl AxisConvention {
    /// The rotation that maps coordinates given in `self`'s axes to SSIL axes:
    /// `p_ssil = ssil_from_self() * p_self`.
    #[must_use]
    pub fn ssil_from_self(self) -> Rotation3<f64> {
        // Rows are the SSIL axes expressed in `self`'s axes.
        let m = match self {
            Self::Ssil => Matrix3::identity(),
            // X_S = -y_V, Y_S = x_V, Z_S = z_V.
            Self::Iso8855 => Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            // X_S = x_C, Y_S = z_C, Z_S = -y_C.
            Self::KittiCamera => Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0),
        };
        Rotation3::from_matrix_unchecked(m)
    }

    /// The rotation `to_from_self`: `p_to = to_from(to) * p_self`.
    #[must_use]
    pub fn to_from(self, to: Self) -> Rotation3<f64> {
        to.ssil_from_self().inverse() * self.ssil_from_self()
    }

    /// Re-expresses a transform whose source **and** target frames both use `self`'s axes so that
    /// both use `to`'s axes (a change of basis, `R T Rᵀ`). The physical motion is unchanged.
    ///
    /// This is the conversion for relative poses (`prev_from_curr`) and for whole trajectories
    /// whose world frame is the first sensor frame (KITTI `poses.txt`, KISS-ICP output).
    #[must_use]
    pub fn convert_pose(self, to: Self, a_from_b: &Pose) -> Pose {
        let r_iso = self.to_from_pose(to);
        r_iso * a_from_b * r_iso.inverse()
    }

    /// [`AxisConvention::to_from`] as a pure-rotation [`Pose`], for converting many poses with
    /// one precomputed change of basis (`r · a_from_b · r⁻¹`).
    #[must_use]
    pub fn to_from_pose(self, to: Self) -> Pose {
        let r = UnitQuaternion::from_rotation_matrix(&self.to_from(to));
        Pose::from_parts(nalgebra::Translation3::identity(), r)
    }
}

/// The planar part of a relative motion `prev_from_curr` whose frames use `axes`, expressed in
/// SSIL axes: `(t_x_right_m, t_y_forward_m, yaw_cw_rad)`, where `yaw_cw_rad` is the clockwise
/// (rightward) heading change `atan2(d_X, d_Y)` of the forward vector `d = R·[0, 1, 0]ᵀ`.
///
/// The change of axes is applied with the signed permutation matrix, so it is exact: a straight
/// motion in any convention gives a yaw of exactly 0. Only the X/Y components are used, so a pitch
/// or roll of the mount or a road slope does not leak into the heading change (methods.md §0.3).
#[must_use]
pub fn planar_yaw_rad(prev_from_curr: &Pose, axes: AxisConvention) -> (f64, f64, f64) {
    let p = axes.ssil_from_self().into_inner();
    let r = p * prev_from_curr.rotation.to_rotation_matrix().into_inner() * p.transpose();
    let t = p * prev_from_curr.translation.vector;
    (t.x, t.y, r[(0, 1)].atan2(r[(1, 1)]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, Vector3};

    const ALL: [AxisConvention; 3] = [
        AxisConvention::Ssil,
        AxisConvention::Iso8855,
        AxisConvention::KittiCamera,
    ];

    #[test]
    fn forward_right_up_map_to_ssil_axes() {
        // (forward, right, up) unit vectors in each convention.
        let cases = [
            (AxisConvention::Iso8855, Vector3::x(), -Vector3::y(), Vector3::z()),
            (
                AxisConvention::KittiCamera,
                Vector3::z(),
                Vector3::x(),
                -Vector3::y(),
            ),
            (AxisConvention::Ssil, Vector3::y(), Vector3::x(), Vector3::z()),
        ];
        for (conv, fwd, right, up) in cases {
            let r = conv.ssil_from_self();
            assert_relative_eq!(r * fwd, Vector3::y());
            assert_relative_eq!(r * right, Vector3::x());
            assert_relative_eq!(r * up, Vector3::z());
            assert_relative_eq!(r.matrix().determinant(), 1.0);
        }
    }

    #[test]
    fn conversions_compose_and_invert() {
        let pose = Pose::from_parts(
            Translation3::new(1.0, -2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
        );
        for a in ALL {
            for b in ALL {
                let there = a.convert_pose(b, &pose);
                let back = b.convert_pose(a, &there);
                assert_relative_eq!(back.to_homogeneous(), pose.to_homogeneous(), epsilon = 1e-12);
                for c in ALL {
                    let via = b.convert_pose(c, &there);
                    assert_relative_eq!(
                        via.to_homogeneous(),
                        a.convert_pose(c, &pose).to_homogeneous(),
                        epsilon = 1e-12
                    );
                }
            }
        }
    }

    #[test]
    fn a_right_turn_has_positive_yaw_in_every_convention() {
        // One metre forward and a 0.1 rad turn to the right, built in ISO axes (yaw about +z is left).
        let iso = Pose::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -0.1),
        );
        for conv in ALL {
            let native = AxisConvention::Iso8855.convert_pose(conv, &iso);
            let (tx, ty, yaw) = planar_yaw_rad(&native, conv);
            assert_relative_eq!(tx, 0.0, epsilon = 1e-12);
            assert_relative_eq!(ty, 1.0, epsilon = 1e-12);
            assert_relative_eq!(yaw, 0.1, epsilon = 1e-12);
        }
    }

    #[test]
    fn straight_motion_has_exactly_zero_yaw_in_every_convention() {
        for (conv, forward) in [
            (AxisConvention::Ssil, Vector3::y()),
            (AxisConvention::Iso8855, Vector3::x()),
            (AxisConvention::KittiCamera, Vector3::z()),
        ] {
            let (tx, ty, yaw) = planar_yaw_rad(
                &Pose::from_parts(Translation3::from(1.7 * forward), UnitQuaternion::identity()),
                conv,
            );
            assert_eq!((tx, ty, yaw), (0.0, 1.7, 0.0));
        }
    }
}
