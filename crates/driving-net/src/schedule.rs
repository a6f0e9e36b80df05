//! Learning-rate schedules.

use serde::{Deserialize, Serialize};

/// A multiplier on the base learning rate as training progresses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum LrSchedule {
    /// Always the base rate.
    Constant,
    /// Linear warm-up over `warmup_steps`, then cosine decay to `final_fraction` of the base at
    /// the last step.
    WarmupCosine {
        /// Steps of linear warm-up.
        warmup_steps: u64,
        /// Fraction of the base rate reached at the end.
        final_fraction: f64,
    },
    /// Multiply by `gamma` at each epoch in `milestones` (CIL++: halve at epochs 10 and 20).
    MultiStep {
        /// Epochs (0-based) from which the next factor applies.
        milestones: Vec<usize>,
        /// The factor.
        gamma: f64,
    },
}

impl LrSchedule {
    /// The multiplier at global step `step` (0-based) in `epoch`, out of `total_steps`.
    #[must_use]
    pub fn factor(&self, step: u64, epoch: usize, total_steps: u64) -> f64 {
        match self {
            Self::Constant => 1.0,
            &Self::WarmupCosine {
                warmup_steps,
                final_fraction,
            } => {
                if step < warmup_steps {
                    (step + 1) as f64 / warmup_steps as f64
                } else {
                    let span = total_steps.saturating_sub(warmup_steps).max(1);
                    let t = ((step - warmup_steps) as f64 / span as f64).min(1.0);
                    final_fraction + (1.0 - final_fraction) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
                }
            }
            Self::MultiStep { milestones, gamma } => {
                let passed = milestones.iter().filter(|&&m| epoch >= m).count();
                gamma.powi(i32::try_from(passed).unwrap_or(i32::MAX))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::LrSchedule;

    #[test]
    fn schedules_follow_their_definitions() {
        assert_eq!(LrSchedule::Constant.factor(123, 4, 1000), 1.0);
        let cos = LrSchedule::WarmupCosine {
            warmup_steps: 10,
            final_fraction: 0.1,
        };
        assert!((cos.factor(0, 0, 110) - 0.1).abs() < 1e-12);
        assert!((cos.factor(9, 0, 110) - 1.0).abs() < 1e-12);
        assert!((cos.factor(10, 0, 110) - 1.0).abs() < 1e-12);
        assert!((cos.factor(60, 0, 110) - 0.55).abs() < 1e-12);
        assert!((cos.factor(110, 0, 110) - 0.1).abs() < 1e-12);
        let steps = LrSchedule::MultiStep {
            milestones: vec![10, 20],
            gamma: 0.5,
        };
        assert_eq!(steps.factor(0, 9, 0), 1.0);
        assert_eq!(steps.factor(0, 10, 0), 0.5);
        assert_eq!(steps.factor(0, 25, 0), 0.25);
    }
}
