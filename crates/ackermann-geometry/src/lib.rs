//! h2 of SSIL: from the poses of frames `i - k` and `i` to a pseudo steering label.
//!
//! ```text
//! world_from_sensor[i-k], world_from_sensor[i]
//!   → prev_from_curr = world_from_sensor[i-k]⁻¹ · world_from_sensor[i]     (methods.md §0.1)
//!   → planar motion in SSIL axes: chord t = (t_X, t_Y), clockwise heading change θ
//!   → rear-axle curvature κ                                                 (§0.2, see below)
//!   → front-wheel angle δ = atan(l_wb · κ)                                  (§0.3)
//!   → steering-wheel angle = steering_ratio · δ
//! ```
//! Sign convention (SSIL): positive curvature, wheel angle and steering-wheel angle = turn to the
//! **right** (instantaneous centre of rotation on +X of the X-right / Y-forward / Z-up frame).
//!
//! # Which curvature, and why
//! The paper prints `r = t_Y d_X / d_Y + t_X` and a pose product that is only right for
//! world-to-sensor poses; both are wrong as printed (methods.md §0). For a rigid body in planar
//! motion the centre of rotation `c` solves `t = (I − R(θ)) c`, which gives, for the rear-axle
//! midpoint of a vehicle whose pose reference (the LiDAR) sits `b` metres to the right of the
//! centreline and anywhere along it,
//!
//! ```text
//! κ_rear = 2 sin(θ/2) / (t · m + 2 b sin(θ/2)),   m = (sin(θ/2), cos(θ/2))  (the mid-step heading)
//! ```
//! [`CurvatureForm::MidHeading`] (the default) is this formula. It is exact on any circular arc,
//! exactly 0 when θ = 0, and — because the forward lever arm drops out — it is the **rear-axle**
//! curvature whatever the sensor's position along the car. That is why the default wheel-angle
//! model is the kinematic-bicycle `δ = atan(l_wb κ_rear)`, exact for a kinematic Ackermann vehicle
//! at any radius. [`CurvatureForm::EndHeading`] is methods.md §0.2's `κ = d_X / (t · d)` with
//! `d` the final heading: identical on an arc when the sensor is on the rear axle, first-order
//! biased (`a·tan(θ/2)` on the radius) when it sits `a` metres ahead of it.
//! [`WheelAngleModel::PaperAsin`] keeps the paper's `δ = asin(l_wb κ)`, which is exact only when
//! κ is the front-axle curvature; with a rear-axle κ it over-steers by `(l_wb κ)³/2`.
//!
//! # Which motion: the estimator
//! The paper labels frame `i` from the motion `i − k → i` ([`Estimator::Backward`]): the
//! steering that acted during the last `k` steps, which trails the command of frame `i` by the
//! actuator's lag. Offline the later poses are there: [`Estimator::Centred`] uses `i − k → i + k`,
//! [`Estimator::Forward`] `i → i + k`, and [`AckermannConfig::lag_s`] moves the motion's start a
//! given time after the frame. Every estimator is exact on a circular arc; they differ where the
//! curvature changes.
//!
//! # Guards
//! Labels are values with a [`LabelStatus`]: a step shorter than
//! [`AckermannConfig::min_step_m`] is `Stationary` (heading noise would dominate), a frame with
//! no predecessor is `NoPredecessor` (one whose motion runs past the trajectory's end
//! `NoSuccessor`), a chord far off the heading is `Sideways` (not a rolling
//! car: an odometry glitch), and `|l_wb κ| > 1` is clamped and flagged `Clamped` (still usable,
//! but suspicious). No label is NaN; non-finite input is an error.
//!
//! # Views away from the recorded pose
//! [`view_label`] labels a camera view shifted and turned off the recorded pose (PilotNet's
//! augmentation) from the trajectory alone: the pure-pursuit arc from the view to the recorded
//! path a look-ahead ahead ([`lookahead_points`]); see `docs/labels.md`.
//!
//! What this crate does not do: no IO, no odometry, no dataset formats, no printing.

mod error;
mod geometry;
mod kinematics;
mod label;
mod pid;
mod recovery;
mod vehicle;

pub use error::{ConfigReason, LabelError};
pub use geometry::{
    CurvatureForm, WheelAngleModel, arc_motion, curvature_from_motion, curvature_from_wheel_angle,
    wheel_angle_from_curvature,
};
pub use kinematics::{Kinematics, kinematics};
pub use label::{AckermannConfig, Estimator, Label, LabelRmse, LabelStatus, ackermann_labels, label_rmse};
pub use pid::{AimPoint, PidConfig, PidController, pid_labels};
pub use recovery::{Lookahead, ViewOffset, lookahead_points, pursuit_curvature, view_label};
pub use vehicle::{SteeringOutput, VehicleParams};
