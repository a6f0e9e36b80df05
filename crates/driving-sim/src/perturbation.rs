//! CIL-style steering perturbations for data collection: at random times the expert's
//! steering-wheel command is offset by a smooth, temporally correlated pulse lasting a few
//! seconds, and the expert keeps correcting, so the recording holds recoveries from the
//! lateral and heading errors the pulse caused (Codevilla et al., "End-to-end driving via
//! conditional imitation learning", 2018, §V: triangular impulse noise).
//!
//! The schedule depends only on the configuration and a seed, never on the drive, so a
//! perturbed recording is reproducible and its perturbed frames are known in advance. The
//! frames inside a pulse are the ones a trainer leaves out: their motion is the noise, not a
//! driver's intent. The frames after it, where the expert steers back, are kept.

use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

/// When and how strongly to perturb.
#[derive(Debug, Clone, PartialEq)]
pub struct PerturbationConfig {
    /// No pulse starts before this time, seconds (the start from standstill stays clean).
    pub warm_up_s: f64,
    /// Gap between the end of one pulse and the start of the next, seconds: uniform in
    /// `[min, max]`. It leaves room for the recovery.
    pub gap_s: [f64; 2],
    /// Length of a pulse, seconds: uniform in `[min, max]`.
    pub duration_s: [f64; 2],
    /// Peak steering-wheel offset, rad: uniform in `[min, max]`, with a random sign.
    pub amplitude_rad: [f64; 2],
}

impl Default for PerturbationConfig {
    /// Pulses of 0.6–1.5 s peaking at 0.6–1.4 rad of steering wheel (2.5–5.5° at the wheels of a
    /// 15.8:1 car), every 4–8 s after the first 3 s.
    fn default() -> Self {
        Self {
            warm_up_s: 3.0,
            gap_s: [4.0, 8.0],
            duration_s: [0.6, 1.5],
            amplitude_rad: [0.6, 1.4],
        }
    }
}

/// One pulse.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pulse {
    /// Start, seconds from the start of the drive.
    pub start_s: f64,
    /// Length, seconds.
    pub duration_s: f64,
    /// Peak steering-wheel offset, rad, positive = right.
    pub amplitude_rad: f64,
}

impl Pulse {
    /// The offset at time `t_s`: a triangle rising from 0 at the start to the peak half-way and
    /// back to 0 at the end; 0 outside.
    #[must_use]
    pub fn offset_rad(&self, t_s: f64) -> f64 {
        let u = (t_s - self.start_s) / self.duration_s;
        if (0.0..1.0).contains(&u) {
            self.amplitude_rad * (1.0 - (2.0 * u - 1.0).abs())
        } else {
            0.0
        }
    }

    /// End, seconds.
    #[must_use]
    pub fn end_s(&self) -> f64 {
        self.start_s + self.duration_s
    }
}

/// The pulses of one drive.
#[derive(Debug, Clone, PartialEq)]
pub struct Perturbations {
    pulses: Vec<Pulse>,
}

impl Perturbations {
    /// The pulses starting before `horizon_s`, drawn from `seed`.
    ///
    /// # Panics
    /// Never for a valid configuration; ranges with `min > max` are read as `[max, min]`.
    #[must_use]
    pub fn new(config: &PerturbationConfig, seed: u64, horizon_s: f64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5045_5254_5552_4221);
        let mut draw = |[a, b]: [f64; 2]| {
            let (lo, hi) = (a.min(b), a.max(b));
            if hi > lo { rng.random_range(lo..hi) } else { lo }
        };
        let mut pulses = Vec::new();
        let mut t = config.warm_up_s + draw(config.gap_s) * 0.5;
        while t < horizon_s {
            let duration_s = draw(config.duration_s).max(1e-3);
            let magnitude = draw(config.amplitude_rad);
            let sign = if draw([0.0, 1.0]) < 0.5 { -1.0 } else { 1.0 };
            let p = Pulse {
                start_s: t,
                duration_s,
                amplitude_rad: sign * magnitude,
            };
            t = p.end_s() + draw(config.gap_s).max(0.0);
            pulses.push(p);
        }
        Self { pulses }
    }

    /// The pulses, in time order.
    #[must_use]
    pub fn pulses(&self) -> &[Pulse] {
        &self.pulses
    }

    /// The steering-wheel offset at `t_s`, rad.
    #[must_use]
    pub fn offset_rad(&self, t_s: f64) -> f64 {
        self.pulses.iter().map(|p| p.offset_rad(t_s)).sum()
    }

    /// Whether `t_s` lies inside a pulse.
    #[must_use]
    pub fn is_active(&self, t_s: f64) -> bool {
        self.pulses.iter().any(|p| (p.start_s..p.end_s()).contains(&t_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedule_is_deterministic_by_seed_and_respects_its_ranges() {
        let c = PerturbationConfig::default();
        let a = Perturbations::new(&c, 7, 120.0);
        assert_eq!(a, Perturbations::new(&c, 7, 120.0));
        assert_ne!(a, Perturbations::new(&c, 8, 120.0));
        let p = a.pulses();
        // 120 s with 0.6–1.5 s pulses every 4–8 s: between 12 and 22 pulses.
        assert!((12..=22).contains(&p.len()), "{}", p.len());
        assert!(p[0].start_s >= c.warm_up_s);
        for w in p.windows(2) {
            let gap = w[1].start_s - w[0].end_s();
            assert!((c.gap_s[0]..=c.gap_s[1]).contains(&gap), "gap {gap}");
        }
        for q in p {
            assert!((c.duration_s[0]..=c.duration_s[1]).contains(&q.duration_s));
            assert!((c.amplitude_rad[0]..=c.amplitude_rad[1]).contains(&q.amplitude_rad.abs()));
        }
        assert!(p.iter().any(|q| q.amplitude_rad > 0.0) && p.iter().any(|q| q.amplitude_rad < 0.0));
    }

    #[test]
    fn a_pulse_is_a_triangle_and_zero_outside() {
        let q = Pulse {
            start_s: 10.0,
            duration_s: 2.0,
            amplitude_rad: -1.0,
        };
        let p = Perturbations { pulses: vec![q] };
        assert!(p.offset_rad(9.99).abs() < 1e-12 && p.offset_rad(12.0).abs() < 1e-12);
        assert!((p.offset_rad(11.0) + 1.0).abs() < 1e-12, "peak half-way");
        assert!((p.offset_rad(10.5) + 0.5).abs() < 1e-12, "linear rise");
        assert!(p.is_active(10.0) && p.is_active(11.99) && !p.is_active(12.0) && !p.is_active(9.9));
    }
}
