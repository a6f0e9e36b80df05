//! KISS-ICP's adaptive correspondence threshold (methods.md §B.2).

use spatial::Pose;

/// σ = sqrt(model_sse / samples), where each sample is the deviation of a registration result
/// from its constant-velocity prediction, `|t| + 2 r_max sin(θ/2)`, counted when above the
/// minimum motion.
#[derive(Debug, Clone, PartialEq)]
pub struct AdaptiveThreshold {
    model_sse: f64,
    num_samples: usize,
    min_motion_m: f64,
    max_range_m: f64,
}

impl AdaptiveThreshold {
    /// Starts at `initial_threshold_m`.
    #[must_use]
    pub fn new(initial_threshold_m: f64, min_motion_m: f64, max_range_m: f64) -> Self {
        Self {
            model_sse: initial_threshold_m * initial_threshold_m,
            num_samples: 1,
            min_motion_m,
            max_range_m,
        }
    }

    /// The current σ, metres.
    #[must_use]
    pub fn sigma_m(&self) -> f64 {
        (self.model_sse / self.num_samples as f64).sqrt()
    }

    /// Adds the deviation `predicted⁻¹ · registered`.
    pub fn update(&mut self, model_deviation: &Pose) {
        let theta = model_deviation.rotation.angle();
        let err = model_deviation.translation.vector.norm() + 2.0 * self.max_range_m * (theta / 2.0).sin();
        if err > self.min_motion_m {
            self.model_sse += err * err;
            self.num_samples += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_at_sigma0_and_tracks_errors() {
        let mut t = AdaptiveThreshold::new(2.0, 0.1, 100.0);
        assert_eq!(t.sigma_m(), 2.0);
        t.update(&Pose::translation(0.05, 0.0, 0.0)); // below the minimum motion: ignored
        assert_eq!(t.sigma_m(), 2.0);
        t.update(&Pose::translation(0.0, 1.0, 0.0));
        assert!((t.sigma_m() - (5.0f64 / 2.0).sqrt()).abs() < 1e-12);
    }
}
