//! Counter-based random numbers: a value is a pure function of its coordinates.
//!
//! Sensor noise is drawn per ray from `hash(seed, frame, ray)`, so the result does not depend on
//! how rayon splits the work or in which order threads finish. Sequential choices (layout,
//! traffic) use ChaCha8 streams instead.

/// SplitMix64's finaliser: a bijective 64-bit mix.
#[must_use]
pub(crate) fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A hash of three words.
#[must_use]
pub(crate) fn hash3(a: u64, b: u64, c: u64) -> u64 {
    mix64(mix64(mix64(a) ^ b) ^ c)
}

/// A uniform number in `[0, 1)` from the top 53 bits of `h`.
#[must_use]
pub(crate) fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A standard normal number from one hash: the inverse normal CDF of a uniform in `(0, 1)`.
#[must_use]
pub(crate) fn gaussian(h: u64) -> f64 {
    inverse_normal_cdf(open_unit(mix64(h ^ 0x5151)))
}

/// Two independent standard normal numbers from one hash. The first is [`gaussian`]`(h)`.
#[must_use]
pub(crate) fn gaussian_pair(h: u64) -> (f64, f64) {
    (gaussian(h), inverse_normal_cdf(open_unit(mix64(h ^ 0xA7A7))))
}

/// A uniform number in `(0, 1)` (never 0 or 1) from the top 52 bits of `h` (with 53, the
/// half step would round the largest to 1).
#[must_use]
fn open_unit(h: u64) -> f64 {
    ((h >> 12) as f64 + 0.5) * (1.0 / (1u64 << 52) as f64)
}

/// The standard normal quantile `Φ⁻¹(p)` for `p ∈ (0, 1)` by P. J. Acklam's rational
/// approximation (relative error below 1.15e-9): a ratio of polynomials in the central 95 %,
/// so a noise sample costs no logarithm or trigonometry there (Box–Muller's `ln` and `sin_cos`
/// were ~2.5 % of a simulation step); the tails take one `ln` and a square root.
#[must_use]
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.024_25;
    let tail = |q: f64| {
        let r = (-2.0 * q.ln()).sqrt();
        (((((C[0] * r + C[1]) * r + C[2]) * r + C[3]) * r + C[4]) * r + C[5])
            / ((((D[0] * r + D[1]) * r + D[2]) * r + D[3]) * r + 1.0)
    };
    if p < P_LOW {
        tail(p)
    } else if p > 1.0 - P_LOW {
        -tail(1.0 - p)
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Smooth value noise in `[0, 1)` on a unit lattice (bilinear with a smoothstep), for textures.
#[must_use]
pub(crate) fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xi, yi) = (floor_i64(x), floor_i64(y));
    let (xf, yf) = (xi as f64, yi as f64);
    let (tx, ty) = (smooth(x - xf), smooth(y - yf));
    #[expect(
        clippy::cast_sign_loss,
        reason = "the lattice coordinates' bits are hashed: negative ones wrap on purpose"
    )]
    let at = |i: i64, j: i64| unit(hash3(seed, i as u64, j as u64));
    let a = at(xi, yi) + (at(xi + 1, yi) - at(xi, yi)) * tx;
    let b = at(xi, yi + 1) + (at(xi + 1, yi + 1) - at(xi, yi + 1)) * tx;
    a + (b - a) * ty
}

/// `x.floor()` as an integer without the libm call that `f64::floor` is on baseline x86-64
/// (the truncation toward zero is one instruction; it is one too high for negative non-integers).
#[expect(clippy::cast_possible_truncation, reason = "town coordinates fit")]
fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x { t - 1 } else { t }
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_and_gaussian_have_the_right_moments() {
        let n = 20_000u64;
        let (mut su, mut sg, mut sg2) = (0.0, 0.0, 0.0);
        for i in 0..n {
            let u = unit(hash3(1, 2, i));
            assert!((0.0..1.0).contains(&u));
            su += u;
            let g = gaussian(hash3(3, 4, i));
            sg += g;
            sg2 += g * g;
        }
        let nf = n as f64;
        assert!((su / nf - 0.5).abs() < 0.01);
        assert!((sg / nf).abs() < 0.03);
        assert!((sg2 / nf - 1.0).abs() < 0.05);
    }

    #[test]
    fn the_normal_quantile_matches_reference_values() {
        // Φ⁻¹ of these p, to 1e-15 (from the error function's series).
        for (p, x) in [
            (0.5, 0.0),
            (0.841_344_746_068_542_9, 1.0),
            (0.975, 1.959_963_984_540_054),
            (0.001, -3.090_232_306_167_813_5),
            (0.02, -2.053_748_910_631_823),
            (1e-12, -7.034_483_825_301_131),
            (0.999_999, 4.753_424_308_822_899),
        ] {
            let got = inverse_normal_cdf(p);
            assert!(
                (got - x).abs() <= 1.2e-9 * x.abs().max(1.0),
                "Φ⁻¹({p}) = {got}, not {x}"
            );
        }
        // Odd symmetry and monotonicity across the region boundaries.
        let mut last = f64::NEG_INFINITY;
        for i in 1..20_000 {
            let p = f64::from(i) / 20_000.0;
            let x = inverse_normal_cdf(p);
            assert!(
                (x + inverse_normal_cdf(1.0 - p)).abs() < 1e-8 && x > last,
                "at {p}"
            );
            last = x;
        }
        assert!(open_unit(0) > 0.0 && open_unit(u64::MAX) < 1.0);
    }

    #[test]
    fn gaussian_pairs_are_standard_normal_and_uncorrelated() {
        let n = 200_000;
        let (mut s, mut ss, mut t, mut tt, mut st) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..n {
            let (a, b) = gaussian_pair(hash3(3, i, 0));
            assert_eq!(a, gaussian(hash3(3, i, 0)));
            (s, ss, t, tt, st) = (s + a, ss + a * a, t + b, tt + b * b, st + a * b);
        }
        let nf = n as f64;
        for (mean, var) in [(s / nf, ss / nf), (t / nf, tt / nf)] {
            assert!(mean.abs() < 0.01, "mean {mean}");
            assert!((var - 1.0).abs() < 0.015, "variance {var}");
        }
        assert!((st / nf).abs() < 0.01, "covariance {}", st / nf);
    }

    #[test]
    fn floor_matches_the_float_floor() {
        for x in [
            -3.5, -3.0, -2.999, -0.5, -0.0, 0.0, 1e-12, 0.5, 2.0, 7.25, -1e-12, 12345.678,
        ] {
            #[expect(
                clippy::cast_possible_truncation,
                reason = "the reference for floor_i64: small test values"
            )]
            let want = f64::floor(x) as i64;
            assert_eq!(floor_i64(x), want, "{x}");
        }
    }

    #[test]
    fn value_noise_is_continuous_and_bounded() {
        for i in 0..1000 {
            let x = f64::from(i) * 0.037 - 11.0;
            let v = value_noise(x, 0.3 * x, 9);
            assert!((0.0..1.0).contains(&v));
            assert!((value_noise(x + 1e-6, 0.3 * x, 9) - v).abs() < 1e-4);
        }
    }
}
