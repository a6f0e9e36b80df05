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

/// A standard normal number from one hash (Box–Muller on two derived uniforms).
#[must_use]
pub(crate) fn gaussian(h: u64) -> f64 {
    gaussian_pair(h).0
}

/// Two independent standard normal numbers from one hash: both outputs of Box–Muller, for
/// the price of one logarithm and one `sin_cos`. The first is [`gaussian`]`(h)`.
#[must_use]
pub(crate) fn gaussian_pair(h: u64) -> (f64, f64) {
    let u1 = unit(mix64(h ^ 0x5151)).max(1e-300);
    let u2 = unit(mix64(h ^ 0xA7A7));
    let r = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    (r * c, r * s)
}

/// Smooth value noise in `[0, 1)` on a unit lattice (bilinear with a smoothstep), for textures.
#[must_use]
pub(crate) fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (xi, yi) = (floor_i64(x), floor_i64(y));
    #[allow(clippy::cast_precision_loss)] // lattice coordinates of a town are far below 2^53
    let (xf, yf) = (xi as f64, yi as f64);
    let (tx, ty) = (smooth(x - xf), smooth(y - yf));
    let at = |i: i64, j: i64| unit(hash3(seed, i as u64, j as u64));
    let a = at(xi, yi) + (at(xi + 1, yi) - at(xi, yi)) * tx;
    let b = at(xi, yi + 1) + (at(xi + 1, yi + 1) - at(xi, yi + 1)) * tx;
    a + (b - a) * ty
}

/// `x.floor()` as an integer without the libm call that `f64::floor` is on baseline x86-64
/// (the truncation toward zero is one instruction; it is one too high for negative non-integers).
#[allow(clippy::cast_possible_truncation, clippy::cast_precision_loss)] // town coordinates fit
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
            #[allow(clippy::cast_possible_truncation)]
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
