//! Ackermann pseudo labels for a whole trajectory.

use std::fmt;

use spatial::{AxisConvention, Timestamp, Trajectory, planar_yaw_rad};

use crate::error::{ConfigReason, LabelError};
use crate::geometry::{CurvatureForm, WheelAngleModel, curvature_from_motion, wheel_angle_from_curvature};
use crate::vehicle::VehicleParams;

/// Settings of the Ackermann labeller (h2).
#[derive(Debug, Clone, PartialEq)]
pub struct AckermannConfig {
    /// Temporal interval k: the label of frame `i` uses poses `i - k` and `i` (paper default 1;
    /// ablation 1, 2, 4, 8).
    pub k: usize,
    /// Steps whose planar chord is shorter than this are `Stationary` (metres). At 10 Hz the
    /// default 0.1 m is 1 m/s; below it, a 0.05° heading error already moves the wheel angle by
    /// more than a degree.
    pub min_step_m: f64,
    /// Steps whose chord points more than this far off the mid-step heading are `Sideways`
    /// (radians). A rolling car's side-slip stays far below the default 45°.
    pub max_slip_rad: f64,
    /// Curvature formula.
    pub curvature_form: CurvatureForm,
    /// Wheel-angle model.
    pub wheel_model: WheelAngleModel,
    /// How far the pose reference (the LiDAR) sits to the right of the vehicle centreline,
    /// metres (positive = right). Its position along the car does not matter for
    /// [`CurvatureForm::MidHeading`].
    pub sensor_offset_right_m: f64,
    /// Which motion labels frame `i` (the paper: [`Estimator::Backward`]).
    pub estimator: Estimator,
    /// Actuator lag, seconds: the label of frame `i` is taken from the motion that starts this
    /// long after it (the frame nearest in time to `t_i + lag_s`). 0 = none; needs times.
    pub lag_s: f64,
}

/// Which motion the label of frame `i` describes (docs/labels.md, "Estimators").
///
/// A backward label describes the steering that was acting during the last `k` steps, itself
/// the command of an earlier frame passed through the actuator's lag. Offline, the later poses
/// are there, so the label can describe the motion that the command of frame `i` shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Estimator {
    /// The motion `i − k → i` (the paper's h2).
    #[default]
    Backward,
    /// The motion `i − k → i + k`, centred on the frame.
    Centred,
    /// The motion `i → i + k`.
    Forward,
}

impl Estimator {
    /// Every estimator, in the order reports list them.
    pub const ALL: [Self; 3] = [Self::Backward, Self::Centred, Self::Forward];

    /// `backward`, `centred` or `forward`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Backward => "backward",
            Self::Centred => "centred",
            Self::Forward => "forward",
        }
    }

    /// The frames `(before, after)` the anchor frame that the motion spans.
    fn span(self, k: usize) -> (usize, usize) {
        match self {
            Self::Backward => (k, 0),
            Self::Centred => (k, k),
            Self::Forward => (0, k),
        }
    }
}

impl Default for AckermannConfig {
    fn default() -> Self {
        Self {
            k: 1,
            min_step_m: 0.1,
            max_slip_rad: 45f64.to_radians(),
            curvature_form: CurvatureForm::MidHeading,
            wheel_model: WheelAngleModel::RearAtan,
            sensor_offset_right_m: 0.0,
            estimator: Estimator::Backward,
            lag_s: 0.0,
        }
    }
}

impl AckermannConfig {
    /// The paper's labeller as printed, with its two errors corrected (methods.md §0):
    /// final-heading curvature and `asin`.
    #[must_use]
    pub fn paper() -> Self {
        Self {
            curvature_form: CurvatureForm::EndHeading,
            wheel_model: WheelAngleModel::PaperAsin,
            ..Self::default()
        }
    }
}

/// Whether a label can be trained on, and why not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LabelStatus {
    /// A good label.
    Valid,
    /// `|l_wb κ|` exceeded 1 and was clamped: the value is usable but suspicious.
    Clamped {
        /// The unclamped `l_wb κ`.
        l_wb_kappa: f64,
    },
    /// Frame `i < k` has no pose `i - k`.
    NoPredecessor {
        /// The temporal interval.
        k: usize,
    },
    /// The trajectory ends before the motion the estimator (and the lag) asks for.
    NoSuccessor {
        /// The temporal interval.
        k: usize,
    },
    /// The step was too short for the heading change to mean anything.
    Stationary {
        /// Planar chord length of the step, metres.
        step_m: f64,
    },
    /// The chord points far off the heading: not the motion of a rolling car.
    Sideways {
        /// Angle between chord and heading, radians.
        slip_rad: f64,
    },
    /// The PID baseline found no future pose far enough ahead to aim at.
    NoAimPoint,
}

impl LabelStatus {
    /// Whether the label's values exist and may be trained on (`Valid` or `Clamped`).
    #[must_use]
    pub fn is_valid(&self) -> bool {
        matches!(self, Self::Valid | Self::Clamped { .. })
    }
}

impl fmt::Display for LabelStatus {
    /// The `reason` column of the label CSV: empty for a valid label.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Valid => Ok(()),
            Self::Clamped { l_wb_kappa } => write!(f, "clamped: |l_wb*kappa| = {:.3} > 1", l_wb_kappa.abs()),
            Self::NoPredecessor { k } => write!(f, "no predecessor: frame < k = {k}"),
            Self::NoSuccessor { k } => write!(
                f,
                "no successor: the trajectory ends within k = {k} (and the lag)"
            ),
            Self::Stationary { step_m } => write!(f, "stationary: step {step_m:.3} m below the minimum"),
            Self::Sideways { slip_rad } => {
                write!(
                    f,
                    "sideways: chord {:.1} deg off the heading",
                    slip_rad.to_degrees()
                )
            }
            Self::NoAimPoint => write!(f, "no aim point: trajectory ends too soon"),
        }
    }
}

/// One pseudo label. Angle values are `None` unless [`LabelStatus::is_valid`].
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    /// 0-based frame index `i`.
    pub frame: usize,
    /// Time of frame `i`, if the trajectory has times.
    pub timestamp: Option<Timestamp>,
    /// Rear-axle curvature, 1/m, positive = right.
    pub curvature_per_m: Option<f64>,
    /// Front-wheel angle, rad, positive = right.
    pub wheel_angle_rad: Option<f64>,
    /// Steering-wheel angle, rad, positive = right (the wheel angle for vehicles that output it).
    pub steering_wheel_angle_rad: Option<f64>,
    /// Signed speed of the pose reference along its arc over the step, m/s (negative when
    /// reversing); needs times and a predecessor.
    pub speed_mps: Option<f64>,
    /// Validity and reason.
    pub status: LabelStatus,
}

impl AckermannConfig {
    pub(crate) fn validate(&self) -> Result<(), LabelError> {
        if self.k == 0 {
            return Err(LabelError::config(
                "k",
                ConfigReason::TooSmall {
                    value: self.k,
                    min: 1,
                },
            ));
        }
        if !(self.min_step_m.is_finite() && self.min_step_m >= 0.0) {
            return Err(LabelError::config(
                "min_step_m",
                ConfigReason::OutOfRange {
                    value: self.min_step_m,
                    range: "[0, ∞)",
                },
            ));
        }
        if !(self.max_slip_rad > 0.0 && self.max_slip_rad <= std::f64::consts::FRAC_PI_2) {
            return Err(LabelError::config(
                "max_slip_rad",
                ConfigReason::OutOfRange {
                    value: self.max_slip_rad,
                    range: "(0, π/2]",
                },
            ));
        }
        if !self.sensor_offset_right_m.is_finite() {
            return Err(LabelError::config(
                "sensor_offset_right_m",
                ConfigReason::NotFinite {
                    value: self.sensor_offset_right_m,
                },
            ));
        }
        if !(self.lag_s.is_finite() && self.lag_s >= 0.0) {
            return Err(LabelError::config(
                "lag_s",
                ConfigReason::OutOfRange {
                    value: self.lag_s,
                    range: "[0, ∞)",
                },
            ));
        }
        Ok(())
    }
}

/// A planar step between two frames, in SSIL axes.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Step {
    pub t_x_m: f64,
    pub t_y_m: f64,
    pub yaw_cw_rad: f64,
}

impl Step {
    pub(crate) fn chord_m(&self) -> f64 {
        self.t_x_m.hypot(self.t_y_m)
    }

    /// Signed arc length (negative when moving backwards) of the reference point.
    pub(crate) fn signed_arc_length_m(&self) -> f64 {
        let half = 0.5 * self.yaw_cw_rad;
        let arc_over_chord = if half.abs() < 1e-6 {
            1.0 + half * half / 6.0
        } else {
            half / half.sin()
        };
        let (s, c) = half.sin_cos();
        let sign = if self.t_x_m * s + self.t_y_m * c < 0.0 {
            -1.0
        } else {
            1.0
        };
        sign * self.chord_m() * arc_over_chord
    }

    /// Angle between the chord and the mid-step heading (or its reverse), radians in [0, π/2].
    fn slip_rad(&self) -> f64 {
        let (s, c) = (0.5 * self.yaw_cw_rad).sin_cos();
        let along = self.t_x_m * s + self.t_y_m * c;
        let across = self.t_x_m * c - self.t_y_m * s;
        across.abs().atan2(along.abs())
    }
}

/// The planar steps `i-k → i` of a trajectory, in SSIL axes (`None` for `i < k`).
pub(crate) fn steps(trajectory: &Trajectory, axes: AxisConvention, k: usize) -> Vec<Option<Step>> {
    let poses = trajectory.poses();
    (0..poses.len())
        .map(|i| i.checked_sub(k).map(|j| step_between(poses, axes, j, i)))
        .collect()
}

/// The planar step `from → to` of `poses`, in SSIL axes.
fn step_between(poses: &[spatial::Pose], axes: AxisConvention, from: usize, to: usize) -> Step {
    let (t_x_m, t_y_m, yaw_cw_rad) = planar_yaw_rad(&(poses[from].inverse() * poses[to]), axes);
    Step {
        t_x_m,
        t_y_m,
        yaw_cw_rad,
    }
}

/// Per frame `i`, the frame whose motion labels it: `i` itself without a lag, else the frame
/// nearest in time to `t_i + lag_s` (`None` past the trajectory's end, by more than half its
/// last frame period).
fn anchors(timestamps: Option<&[Timestamp]>, n: usize, lag_s: f64) -> Result<Vec<Option<usize>>, LabelError> {
    if lag_s == 0.0 {
        return Ok((0..n).map(Some).collect());
    }
    let ts = timestamps.ok_or(LabelError::config(
        "lag_s",
        ConfigReason::NeedsTimes { value: lag_s },
    ))?;
    #[expect(
        clippy::cast_possible_truncation,
        reason = "lag_s is finite and ≥ 0 (validated): seconds of lag lie far inside i64 nanoseconds"
    )]
    let lag_ns = (lag_s * 1e9).round() as i64;
    let half_last_ns = match ts {
        [.., a, b] => (*b - *a) / 2,
        _ => 0,
    };
    Ok((0..n)
        .map(|i| {
            let target = ts[i].as_nanos() + lag_ns;
            let after = ts.partition_point(|t| t.as_nanos() < target);
            if after == n {
                return (target - ts[n - 1].as_nanos() <= half_last_ns).then_some(n - 1);
            }
            // `after > i ≥ 0` since the lag is positive; pick the nearer of it and its predecessor.
            let before = after - 1;
            if target - ts[before].as_nanos() < ts[after].as_nanos() - target {
                Some(before)
            } else {
                Some(after)
            }
        })
        .collect())
}

/// Seconds between frames `j` and `i` of a trajectory, if it has times.
pub(crate) fn dt_s(timestamps: Option<&[Timestamp]>, j: usize, i: usize) -> Option<f64> {
    timestamps.map(|ts| (ts[i] - ts[j]) as f64 * 1e-9)
}

/// Ackermann pseudo labels, one per frame of `trajectory`, whose poses are `world_from_sensor`
/// with sensor axes `axes`.
///
/// # Errors
/// If the configuration or the vehicle parameters are out of their domain. (A [`Trajectory`]
/// holds only finite poses and increasing times by construction.)
pub fn ackermann_labels(
    trajectory: &Trajectory,
    axes: AxisConvention,
    vehicle: &VehicleParams,
    config: &AckermannConfig,
) -> Result<Vec<Label>, LabelError> {
    config.validate()?;
    vehicle.validate()?;
    let timestamps = trajectory.timestamps();
    let anchors = anchors(timestamps, trajectory.len(), config.lag_s)?;
    let poses = trajectory.poses();
    let (before, after) = config.estimator.span(config.k);
    let labels = anchors
        .into_iter()
        .enumerate()
        .map(|(i, anchor)| {
            let mut label = Label {
                frame: i,
                timestamp: timestamps.map(|ts| ts[i]),
                curvature_per_m: None,
                wheel_angle_rad: None,
                steering_wheel_angle_rad: None,
                speed_mps: None,
                status: LabelStatus::NoSuccessor { k: config.k },
            };
            let Some(anchor) = anchor.filter(|a| a + after < poses.len()) else {
                return label;
            };
            let Some(from) = anchor.checked_sub(before) else {
                label.status = LabelStatus::NoPredecessor { k: config.k };
                return label;
            };
            let to = anchor + after;
            let step = step_between(poses, axes, from, to);
            label.speed_mps = dt_s(timestamps, from, to).map(|dt| step.signed_arc_length_m() / dt);
            let chord = step.chord_m();
            if chord < config.min_step_m {
                label.status = LabelStatus::Stationary { step_m: chord };
                return label;
            }
            let slip = step.slip_rad();
            let kappa = curvature_from_motion(
                step.t_x_m,
                step.t_y_m,
                step.yaw_cw_rad,
                config.curvature_form,
                config.sensor_offset_right_m,
            );
            let Some(kappa) = kappa.filter(|_| slip <= config.max_slip_rad) else {
                label.status = LabelStatus::Sideways { slip_rad: slip };
                return label;
            };
            let (delta, clamped) = wheel_angle_from_curvature(kappa, vehicle.wheelbase_m, config.wheel_model);
            label.curvature_per_m = Some(kappa);
            label.wheel_angle_rad = Some(delta);
            label.steering_wheel_angle_rad = Some(vehicle.steering_from_wheel_angle(delta));
            label.status = if clamped {
                LabelStatus::Clamped {
                    l_wb_kappa: vehicle.wheelbase_m * kappa,
                }
            } else {
                LabelStatus::Valid
            };
            label
        })
        .collect();
    Ok(labels)
}

/// How far two label sequences of the same frames are apart (for example the labels of an
/// odometry estimate against those of the ground truth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelRmse {
    /// Front-wheel angle RMSE, rad.
    pub wheel_rad: f64,
    /// Steering-wheel angle RMSE, rad.
    pub steering_rad: f64,
    /// Frames where both labels are valid.
    pub frames: usize,
}

/// The RMSE of `a` against `b` over the frames where both are valid, paired by position;
/// `None` when no frame is.
#[must_use]
pub fn label_rmse(a: &[Label], b: &[Label]) -> Option<LabelRmse> {
    let (mut wheel, mut steering, mut frames) = (0.0, 0.0, 0usize);
    for (x, y) in a.iter().zip(b) {
        if let (Some(wx), Some(wy), Some(sx), Some(sy)) = (
            x.wheel_angle_rad,
            y.wheel_angle_rad,
            x.steering_wheel_angle_rad,
            y.steering_wheel_angle_rad,
        ) {
            wheel += (wx - wy).powi(2);
            steering += (sx - sy).powi(2);
            frames += 1;
        }
    }
    (frames > 0).then(|| LabelRmse {
        wheel_rad: (wheel / frames as f64).sqrt(),
        steering_rad: (steering / frames as f64).sqrt(),
        frames,
    })
}
