//! Speed and longitudinal acceleration labels from the same poses (the paper's future work).

use spatial::{AxisConvention, Trajectory};

use crate::error::{ConfigReason, LabelError};
use crate::label::{dt_s, steps};

/// Longitudinal kinematics of frame `i`, by backward differences over the temporal interval k.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Kinematics {
    /// Signed speed over `i-k → i` (negative when reversing), m/s; refers to the middle of
    /// that interval.
    pub speed_mps: Option<f64>,
    /// Change of that speed between the intervals `i-2k → i-k` and `i-k → i`, divided by the
    /// time between their middles, m/s².
    pub accel_mps2: Option<f64>,
}

/// Speed and acceleration labels, one per frame; `None` where there is no time or too few
/// predecessors (speed needs `i ≥ k`, acceleration `i ≥ 2k`).
///
/// # Errors
/// If `k == 0`.
pub fn kinematics(
    trajectory: &Trajectory,
    axes: AxisConvention,
    k: usize,
) -> Result<Vec<Kinematics>, LabelError> {
    if k == 0 {
        return Err(LabelError::config(
            "k",
            ConfigReason::TooSmall { value: k, min: 1 },
        ));
    }
    let ts = trajectory.timestamps();
    let speeds: Vec<Option<f64>> = steps(trajectory, axes, k)
        .into_iter()
        .enumerate()
        .map(|(i, step)| {
            let step = step?;
            dt_s(ts, i - k, i).map(|dt| step.signed_arc_length_m() / dt)
        })
        .collect();
    Ok((0..speeds.len())
        .map(|i| {
            let accel_mps2 = i.checked_sub(2 * k).and_then(|j| {
                let (v0, v1) = (speeds[i - k]?, speeds[i]?);
                // Middles of the two intervals are (t_i + t_{i-k})/2 and (t_{i-k} + t_j)/2.
                dt_s(ts, j, i).map(|span| (v1 - v0) / (0.5 * span))
            });
            Kinematics {
                speed_mps: speeds[i],
                accel_mps2,
            }
        })
        .collect())
}
