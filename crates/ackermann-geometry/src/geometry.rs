//! Planar rigid motion ↔ curvature ↔ wheel angle, in SSIL axes (X right, Y forward, Z up).

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use spatial::Pose;

/// How curvature is computed from one planar step (see the crate docs for the derivation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CurvatureForm {
    /// `κ = 2 sin(θ/2) / (t·m + 2 b sin(θ/2))` with `m` the mid-step heading: the exact
    /// rear-axle curvature of a rigid planar motion, for a pose reference anywhere along the
    /// centreline and `b` metres to its right.
    #[default]
    MidHeading,
    /// `κ = d_X / (t·d)` with `d` the final heading (methods.md §0.2). Exact on an arc only when
    /// the pose reference is on the rear axle; ignores the lateral offset.
    EndHeading,
}

/// How a curvature becomes a front-wheel angle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WheelAngleModel {
    /// `δ = atan(l_wb κ)`: kinematic bicycle with κ the rear-axle curvature. Exact for a
    /// kinematic Ackermann vehicle with [`CurvatureForm::MidHeading`].
    #[default]
    RearAtan,
    /// `δ = asin(l_wb κ)`: the paper's form, exact when κ is the front-axle curvature.
    PaperAsin,
}

/// The curvature (1/m, positive = right) of one planar step with chord `(t_x_m, t_y_m)` and
/// clockwise heading change `yaw_cw_rad`, for a pose reference `lateral_offset_right_m` to the
/// right of the vehicle centreline.
///
/// Returns `None` when the step is degenerate for the chosen form (the denominator vanishes: a
/// pure sideways or zero motion), never NaN for finite input. Exactly `0.0` when
/// `yaw_cw_rad == 0`.
#[must_use]
pub fn curvature_from_motion(
    t_x_m: f64,
    t_y_m: f64,
    yaw_cw_rad: f64,
    form: CurvatureForm,
    lateral_offset_right_m: f64,
) -> Option<f64> {
    let (num, den) = match form {
        CurvatureForm::MidHeading => {
            let (s, c) = (0.5 * yaw_cw_rad).sin_cos();
            let num = 2.0 * s;
            (num, t_x_m * s + t_y_m * c + lateral_offset_right_m * num)
        }
        CurvatureForm::EndHeading => {
            let (s, c) = yaw_cw_rad.sin_cos();
            (s, t_x_m * s + t_y_m * c)
        }
    };
    if num == 0.0 {
        return (den != 0.0).then_some(0.0);
    }
    let kappa = num / den;
    kappa.is_finite().then_some(kappa)
}

/// The front-wheel angle (rad, positive = right) for a curvature, and whether `|l_wb κ|` had to
/// be clamped to 1. `atan` and `asin` agree to first order; `|l_wb κ| > 1` means a radius shorter
/// than the wheelbase, beyond any road vehicle's steering lock.
#[must_use]
pub fn wheel_angle_from_curvature(
    curvature_per_m: f64,
    wheelbase_m: f64,
    model: WheelAngleModel,
) -> (f64, bool) {
    let x = wheelbase_m * curvature_per_m;
    let clamped = x.abs() > 1.0;
    let x = x.clamp(-1.0, 1.0);
    let delta = match model {
        WheelAngleModel::RearAtan => x.atan(),
        WheelAngleModel::PaperAsin => x.asin(),
    };
    (delta, clamped)
}

/// The inverse of [`wheel_angle_from_curvature`] (unclamped domain).
#[must_use]
pub fn curvature_from_wheel_angle(wheel_angle_rad: f64, wheelbase_m: f64, model: WheelAngleModel) -> f64 {
    match model {
        WheelAngleModel::RearAtan => wheel_angle_rad.tan() / wheelbase_m,
        WheelAngleModel::PaperAsin => wheel_angle_rad.sin() / wheelbase_m,
    }
}

/// The motion `start_from_end` (SSIL axes) of a frame that travels `arc_length_m` along a
/// circle of curvature `curvature_per_m` (positive = right) with its Y axis tangent to it.
///
/// This is the closed-form truth the tests and the synthetic world are built on.
#[must_use]
pub fn arc_motion(curvature_per_m: f64, arc_length_m: f64) -> Pose {
    let theta = curvature_per_m * arc_length_m;
    let (t_x, t_y) = if theta.abs() < 1e-9 {
        (0.5 * curvature_per_m * arc_length_m * arc_length_m, arc_length_m)
    } else {
        let half = 0.5 * theta;
        (
            2.0 * half.sin() * half.sin() / curvature_per_m,
            theta.sin() / curvature_per_m,
        )
    };
    Pose::from_parts(
        Translation3::new(t_x, t_y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -theta),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use spatial::planar_yaw_rad;

    #[test]
    fn both_forms_are_exact_on_a_rear_axle_arc() {
        for kappa in [1.0 / 20.0, -1.0 / 20.0, 1.0 / 7.5, -0.3, 1e-4] {
            for s in [0.5, 2.0, 9.0] {
                let (tx, ty, yaw) = planar_yaw_rad(&arc_motion(kappa, s), spatial::AxisConvention::Ssil);
                for form in [CurvatureForm::MidHeading, CurvatureForm::EndHeading] {
                    let got = curvature_from_motion(tx, ty, yaw, form, 0.0).expect("defined");
                    assert_relative_eq!(got, kappa, max_relative = 1e-9);
                }
            }
        }
    }

    #[test]
    fn straight_is_exactly_zero() {
        assert_eq!(
            curvature_from_motion(0.0, 1.3, 0.0, CurvatureForm::MidHeading, 0.4),
            Some(0.0)
        );
        assert_eq!(
            curvature_from_motion(0.01, 1.3, 0.0, CurvatureForm::EndHeading, 0.0),
            Some(0.0)
        );
        assert_eq!(
            curvature_from_motion(0.0, 0.0, 0.0, CurvatureForm::MidHeading, 0.0),
            None
        );
        assert_eq!(
            curvature_from_motion(1.0, 0.0, 0.0, CurvatureForm::MidHeading, 0.0),
            None
        );
    }

    #[test]
    fn wheel_angle_round_trip_and_clamp() {
        for model in [WheelAngleModel::RearAtan, WheelAngleModel::PaperAsin] {
            for delta in [-0.6, -0.1, 0.0, 0.05, 0.5] {
                let k = curvature_from_wheel_angle(delta, 2.994, model);
                let (back, clamped) = wheel_angle_from_curvature(k, 2.994, model);
                assert!(!clamped);
                assert_relative_eq!(back, delta, epsilon = 1e-12);
            }
            let (d, clamped) = wheel_angle_from_curvature(0.5, 2.994, model);
            assert!(clamped);
            assert!(d.is_finite() && d > 0.0);
        }
        // The paper's asin over-steers a rear-axle curvature by about x³/2.
        let x: f64 = 0.3;
        let (atan, _) = wheel_angle_from_curvature(x, 1.0, WheelAngleModel::RearAtan);
        let (asin, _) = wheel_angle_from_curvature(x, 1.0, WheelAngleModel::PaperAsin);
        assert_relative_eq!(asin - atan, x.powi(3) / 2.0, max_relative = 0.15);
    }
}
