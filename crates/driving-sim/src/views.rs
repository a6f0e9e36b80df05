//! Extra camera views at lateral and yaw offsets of the recorded pose (PilotNet's shifted and
//! rotated views), each with the expert's command from the offset pose.
//!
//! The car itself never leaves the recorded path: a view is only rendered, from the pose the
//! car would have if it stood [`ViewOffset::right_m`] to the right and turned
//! [`ViewOffset::yaw_right_rad`] clockwise about its rear axle. Offsets are drawn per frame
//! from the episode seed, so a drive's views are reproducible.

use ackermann_geometry::ViewOffset;
use dataset::CameraImage;
use spatial::Pose;

use crate::error::SimError;
use crate::expert::ExpertCommand;
use crate::noise::hash3;

/// Which frames get extra views and how far off they are.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewAugmentation {
    /// Views rendered at each augmented frame (each its own draw; the side alternates from
    /// view to view and from one augmented frame to the next, so left and right balance).
    pub views_per_frame: usize,
    /// Every this many frames gets views (frame 0, n, 2n, …).
    pub every_frames: usize,
    /// Lateral shifts are drawn from `[min_right_m, max_right_m]` in size.
    pub min_right_m: f64,
    /// Largest lateral shift, metres.
    pub max_right_m: f64,
    /// Yaw offsets are drawn from `[-max_yaw_rad, max_yaw_rad]`.
    pub max_yaw_rad: f64,
}

impl Default for ViewAugmentation {
    /// One view every second frame, 0.3–1.0 m off and up to ±6°.
    fn default() -> Self {
        Self {
            views_per_frame: 1,
            every_frames: 2,
            min_right_m: 0.3,
            max_right_m: 1.0,
            max_yaw_rad: 6f64.to_radians(),
        }
    }
}

impl ViewAugmentation {
    /// Checks the ranges.
    ///
    /// # Errors
    /// [`SimError::Config`] naming the setting.
    pub fn validate(&self) -> Result<(), SimError> {
        if !(1..=8).contains(&self.views_per_frame) {
            return Err(SimError::config("views.views_per_frame", "must be in 1..=8"));
        }
        if self.every_frames == 0 {
            return Err(SimError::config("views.every_frames", "must be at least 1"));
        }
        if !(0.0 <= self.min_right_m && self.min_right_m <= self.max_right_m && self.max_right_m <= 2.0) {
            return Err(SimError::config(
                "views.max_right_m",
                "need 0 ≤ min_right_m ≤ max_right_m ≤ 2 m",
            ));
        }
        if !(0.0..=0.5).contains(&self.max_yaw_rad) {
            return Err(SimError::config("views.max_yaw_rad", "must be in [0, 0.5] rad"));
        }
        Ok(())
    }

    /// The offsets of frame `frame_index` under episode seed `seed` (empty for frames without
    /// views).
    #[must_use]
    pub fn offsets(&self, seed: u64, frame_index: u64) -> Vec<ViewOffset> {
        if !frame_index.is_multiple_of(self.every_frames as u64) {
            return Vec::new();
        }
        (0..self.views_per_frame)
            .map(|j| {
                let h = hash3(seed, 0x7669_6577, frame_index.wrapping_mul(16) + j as u64);
                let u = |shift: u32| ((h >> shift) & 0xFF_FFFF) as f64 / f64::from(0xFF_FFFF);
                let slot = frame_index / self.every_frames as u64 + j as u64;
                let side = if slot.is_multiple_of(2) { 1.0 } else { -1.0 };
                ViewOffset {
                    right_m: side * (self.min_right_m + (self.max_right_m - self.min_right_m) * u(0)),
                    yaw_right_rad: self.max_yaw_rad * (2.0 * u(24) - 1.0),
                }
            })
            .collect()
    }
}

/// One extra view of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ShiftedView {
    /// Where it is relative to the recorded pose.
    pub offset: ViewOffset,
    /// The rendered image (the frame's time).
    pub camera: CameraImage,
    /// The expert's command from the offset pose (SIL's label of this view).
    pub expert: ExpertCommand,
    /// `world_from_vehicle` of the offset pose, SSIL axes.
    pub world_from_vehicle: Pose,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_are_reproducible_balanced_and_within_range() {
        let a = ViewAugmentation {
            views_per_frame: 2,
            ..ViewAugmentation::default()
        };
        a.validate().expect("valid");
        assert!(a.offsets(1, 1).is_empty());
        let o = a.offsets(1, 4);
        assert_eq!(o, a.offsets(1, 4));
        assert_ne!(o, a.offsets(2, 4));
        assert_eq!(o.len(), 2);
        assert!(o[0].right_m >= 0.3 && o[0].right_m <= 1.0, "{o:?}");
        assert!(o[1].right_m <= -0.3 && o[1].right_m >= -1.0, "{o:?}");
        // One view per frame: the side alternates from frame to frame.
        let one = ViewAugmentation::default();
        assert!(one.offsets(1, 4)[0].right_m * one.offsets(1, 6)[0].right_m < 0.0);
        for v in &o {
            assert!(v.yaw_right_rad.abs() <= a.max_yaw_rad);
        }
        let mean_yaw: f64 = (0..400)
            .flat_map(|f| a.offsets(3, f * 2))
            .map(|v| v.yaw_right_rad)
            .sum::<f64>()
            / 800.0;
        assert!(mean_yaw.abs() < 0.01, "yaw offsets centred: {mean_yaw}");
        assert!(
            ViewAugmentation {
                every_frames: 0,
                ..a.clone()
            }
            .validate()
            .is_err()
        );
        assert!(
            ViewAugmentation {
                max_right_m: 0.1,
                ..a
            }
            .validate()
            .is_err()
        );
    }
}
