//! The sensor-fusion bus signals (`bus/<seqid>_bus_signals.json`; datasets.md §2.6, §2.7).

use serde::Deserialize;
use serde_json::Number;

use crate::A2d2Error;

/// `steering_angle_calculated` value meaning "initialising" (degrees).
pub const STEERING_INIT_DEG: f64 = 614.10;
/// `steering_angle_calculated` value meaning "error" (degrees).
pub const STEERING_ERROR_DEG: f64 = 614.25;

/// How far a lookup may reach: interpolation between two valid samples at most `max_gap_us`
/// apart, otherwise the nearest sample if it is at most `max_offset_us` away (this also covers
/// times just before the first or after the last sample).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tolerance {
    /// Largest gap between two samples that is interpolated across, µs.
    pub max_gap_us: i64,
    /// Largest distance to the nearest sample when not interpolating, µs.
    pub max_offset_us: i64,
}

impl Tolerance {
    /// No limit: interpolate everywhere inside the span, and clamp to the ends outside it.
    pub const UNLIMITED: Self = Self {
        max_gap_us: i64::MAX,
        max_offset_us: i64::MAX,
    };
}

/// Samples `(µs, value)` in time order; `None` marks an invalid sample (a sentinel).
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Series {
    times_us: Vec<i64>,
    values: Vec<Option<f64>>,
}

impl Series {
    /// Sorts the samples by time (stably).
    pub(crate) fn new(mut samples: Vec<(i64, Option<f64>)>) -> Self {
        samples.sort_by_key(|s| s.0);
        let (times_us, values) = samples.into_iter().unzip();
        Self { times_us, values }
    }

    /// The nearest sample within `max_offset_us` (the earlier one on a tie), and its value.
    fn nearest(&self, t_us: i64, max_offset_us: i64) -> Option<Option<f64>> {
        let after = self.times_us.partition_point(|&s| s < t_us);
        let candidates = [after.checked_sub(1), Some(after)];
        let (i, d) = candidates
            .into_iter()
            .flatten()
            .filter_map(|i| self.times_us.get(i).map(|&s| (i, s.abs_diff(t_us))))
            .min_by_key(|&(_, d)| d)?;
        (d <= max_offset_us.unsigned_abs()).then(|| self.values[i])
    }

    /// The value at `t_us`: a sample at exactly that time; else linear between the two samples
    /// around it when both are valid and at most `max_gap_us` apart; else the nearest sample
    /// within `max_offset_us`. `None` when that sample is invalid or nothing is near.
    pub(crate) fn at(&self, t_us: i64, tol: Tolerance) -> Option<f64> {
        let after = self.times_us.partition_point(|&s| s < t_us);
        if self.times_us.get(after) == Some(&t_us) {
            return self.values[after];
        }
        if after > 0 && after < self.times_us.len() {
            let (t0, t1) = (self.times_us[after - 1], self.times_us[after]);
            if let (Some(v0), Some(v1)) = (self.values[after - 1], self.values[after])
                && t1.abs_diff(t0) <= tol.max_gap_us.unsigned_abs()
            {
                let w = (t_us as f64 - t0 as f64) / (t1 as f64 - t0 as f64);
                return Some(v0 + w * (v1 - v0));
            }
        }
        self.nearest(t_us, tol.max_offset_us).flatten()
    }

    /// The held or nearest value (no interpolation), for discrete signals.
    pub(crate) fn nearest_value(&self, t_us: i64, max_offset_us: i64) -> Option<f64> {
        self.nearest(t_us, max_offset_us).flatten()
    }

    pub(crate) fn span_us(&self) -> Option<(i64, i64)> {
        Some((*self.times_us.first()?, *self.times_us.last()?))
    }

    pub(crate) fn invalid(&self) -> usize {
        self.values.iter().filter(|v| v.is_none()).count()
    }
}

#[derive(Deserialize)]
struct RawSignal {
    #[serde(default)]
    unit: Option<String>,
    values: Vec<(Number, Number)>,
}

#[derive(Deserialize)]
struct RawBus {
    #[serde(default)]
    steering_angle_calculated: Option<RawSignal>,
    #[serde(default)]
    steering_angle_calculated_sign: Option<RawSignal>,
    #[serde(default)]
    vehicle_speed: Option<RawSignal>,
    #[serde(default)]
    angular_velocity_omega_z: Option<RawSignal>,
}

/// The bus signals this crate uses, each on its own time base (µs, master clock).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BusSignals {
    steering_deg: Option<Series>,
    steering_sign: Option<Series>,
    speed_kmh: Option<Series>,
    yaw_rate_dps: Option<Series>,
}

/// The names of the signals read, as in the file.
pub const SIGNALS: [&str; 4] = [
    "steering_angle_calculated",
    "steering_angle_calculated_sign",
    "vehicle_speed",
    "angular_velocity_omega_z",
];

/// A timestamp: an integer is µs; a float is seconds (accepted defensively, as TUM does).
fn time_us(n: &Number, signal: &str, index: usize) -> Result<i64, A2d2Error> {
    if let Some(us) = n.as_i64() {
        return Ok(us);
    }
    let secs = n.as_f64().filter(|s| s.is_finite() && n.as_u64().is_none());
    match secs.map(|s| (s * 1e6).round()) {
        #[expect(clippy::cast_possible_truncation, reason = "range-checked")]
        Some(us) if us.abs() < 9.2e18 => Ok(us as i64),
        _ => Err(A2d2Error::field(
            format!("{signal}.values[{index}][0]"),
            format!("timestamp {n} is neither µs (an integer) nor seconds in range"),
        )),
    }
}

fn series(
    raw: Option<RawSignal>,
    signal: &'static str,
    unit: Option<&'static str>,
    valid: fn(f64) -> bool,
) -> Result<Option<Series>, A2d2Error> {
    let Some(raw) = raw else {
        return Ok(None);
    };
    if let Some(expected) = unit
        && raw.unit.as_deref() != Some(expected)
    {
        return Err(A2d2Error::Unit {
            signal,
            expected,
            found: raw.unit,
        });
    }
    let samples = raw
        .values
        .iter()
        .enumerate()
        .map(|(i, (t, v))| {
            let value = v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                A2d2Error::field(
                    format!("{signal}.values[{i}][1]"),
                    format!("{v} is not a finite number"),
                )
            })?;
            Ok((time_us(t, signal, i)?, valid(value).then_some(value)))
        })
        .collect::<Result<Vec<_>, A2d2Error>>()?;
    Ok(Some(Series::new(samples)))
}

/// A steering magnitude that is a real angle: in `[0, 614.10)`, i.e. not a sentinel.
fn steering_valid(deg: f64) -> bool {
    (0.0..STEERING_INIT_DEG - 1e-6).contains(&deg)
}

/// Parses the bus signal JSON: a top-level object keyed by signal name, each
/// `{"unit": …, "values": [[timestamp_us, value], …]}`. Only the signals in [`SIGNALS`] are
/// read; any of them may be absent. Steering magnitudes at or above [`STEERING_INIT_DEG`]
/// (the 614.10 and 614.25 sentinels) or below 0, and sign values other than 0 and 1, are kept
/// as invalid samples: a lookup that lands on them gives `None`.
///
/// # Errors
/// [`A2d2Error::Json`] for malformed JSON or a mistyped field; [`A2d2Error::Unit`] when a
/// signal's unit is not A2D2's (`Unit_DegreOfArc`, `Unit_KiloMeterPerHour`,
/// `Unit_DegreOfArcPerSecon`); [`A2d2Error::Field`] for a timestamp or value that is not a
/// usable number.
pub fn parse_bus_signals(text: &str) -> Result<BusSignals, A2d2Error> {
    let raw: RawBus = serde_json::from_str(text)?;
    Ok(BusSignals {
        steering_deg: series(
            raw.steering_angle_calculated,
            SIGNALS[0],
            Some("Unit_DegreOfArc"),
            steering_valid,
        )?,
        steering_sign: series(raw.steering_angle_calculated_sign, SIGNALS[1], None, |s| {
            s == 0.0 || s == 1.0
        })?,
        speed_kmh: series(
            raw.vehicle_speed,
            SIGNALS[2],
            Some("Unit_KiloMeterPerHour"),
            |v| v >= 0.0,
        )?,
        yaw_rate_dps: series(
            raw.angular_velocity_omega_z,
            SIGNALS[3],
            Some("Unit_DegreOfArcPerSecon"),
            |_| true,
        )?,
    })
}

impl BusSignals {
    /// Whether each of [`SIGNALS`] is present, in that order.
    #[must_use]
    pub fn present(&self) -> [bool; 4] {
        [
            self.steering_deg.is_some(),
            self.steering_sign.is_some(),
            self.speed_kmh.is_some(),
            self.yaw_rate_dps.is_some(),
        ]
    }

    /// Number of invalid samples of `steering_angle_calculated` (sentinels) and of its sign.
    #[must_use]
    pub fn invalid_steering_samples(&self) -> (usize, usize) {
        (
            self.steering_deg.as_ref().map_or(0, Series::invalid),
            self.steering_sign.as_ref().map_or(0, Series::invalid),
        )
    }

    /// First and last sample time of a signal of [`SIGNALS`], µs.
    #[must_use]
    pub fn span_us(&self, signal: &str) -> Option<(i64, i64)> {
        let s = match signal {
            "steering_angle_calculated" => &self.steering_deg,
            "steering_angle_calculated_sign" => &self.steering_sign,
            "vehicle_speed" => &self.speed_kmh,
            "angular_velocity_omega_z" => &self.yaw_rate_dps,
            _ => &None,
        };
        s.as_ref()?.span_us()
    }

    /// The signed steering-wheel angle in A2D2's convention, degrees, **positive = left**:
    /// `value · (sign == 1 ? −1 : +1)`. The magnitude is interpolated; the sign is the nearest
    /// sample's (never interpolated across a sign change). `None` when either is missing, out
    /// of reach, or a sentinel.
    #[must_use]
    pub fn steering_left_deg_at(&self, t_us: i64, tol: Tolerance) -> Option<f64> {
        let magnitude = self.steering_deg.as_ref()?.at(t_us, tol)?;
        let sign = self
            .steering_sign
            .as_ref()?
            .nearest_value(t_us, tol.max_offset_us)?;
        Some(if sign == 1.0 { -magnitude } else { magnitude })
    }

    /// The steering-wheel angle in SSIL's convention: radians, **positive = right**
    /// (the negative of [`BusSignals::steering_left_deg_at`] in radians).
    #[must_use]
    pub fn steering_wheel_angle_rad_at(&self, t_us: i64, tol: Tolerance) -> Option<f64> {
        self.steering_left_deg_at(t_us, tol).map(|deg| -deg.to_radians())
    }

    /// `vehicle_speed` in m/s (km/h ÷ 3.6).
    #[must_use]
    pub fn speed_mps_at(&self, t_us: i64, tol: Tolerance) -> Option<f64> {
        self.speed_kmh.as_ref()?.at(t_us, tol).map(|v| v / 3.6)
    }

    /// `angular_velocity_omega_z` in rad/s, positive = counter-clockwise seen from above
    /// (a left turn; z is up in A2D2's vehicle frame and in SSIL's).
    #[must_use]
    pub fn yaw_rate_radps_at(&self, t_us: i64, tol: Tolerance) -> Option<f64> {
        self.yaw_rate_dps.as_ref()?.at(t_us, tol).map(f64::to_radians)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const TOL: Tolerance = Tolerance {
        max_gap_us: 100_000,
        max_offset_us: 50_000,
    };

    fn bus(steer: &str, sign: &str) -> String {
        format!(
            r#"{{"steering_angle_calculated": {{"unit": "Unit_DegreOfArc", "values": {steer}}},
                "steering_angle_calculated_sign": {{"unit": null, "values": {sign}}},
                "vehicle_speed": {{"unit": "Unit_KiloMeterPerHour", "values": [[0, 36.0], [1000000, 72.0]]}},
                "angular_velocity_omega_z": {{"unit": "Unit_DegreOfArcPerSecon", "values": [[0, -5.0], [1000000, 5.0]]}},
                "brake_pressure": {{"unit": "Unit_Bar", "values": [[0, 1.5]]}}}}"#
        )
    }

    #[test]
    fn signed_steering_and_its_conversion_to_ssil() {
        let b = parse_bus_signals(&bus(
            "[[0, 10.5], [40000, 614.25], [80000, 12.0]]",
            "[[0, 1], [40000, 0], [80000, 0]]",
        ))
        .expect("valid");
        // Sign 1 = right: −10.5° in A2D2's left-positive degrees, +10.5° = +0.1833 rad in SSIL.
        assert_eq!(b.steering_left_deg_at(0, TOL), Some(-10.5));
        let ssil = b.steering_wheel_angle_rad_at(0, TOL).expect("valid");
        assert!((ssil - 10.5f64.to_radians()).abs() < 1e-15 && ssil > 0.0);
        // The error sentinel is no angle, and neither is an interpolation towards it.
        assert_eq!(b.steering_left_deg_at(40_000, TOL), None);
        assert_eq!(b.steering_left_deg_at(30_000, TOL), None);
        assert_eq!(b.steering_left_deg_at(10_000, TOL), Some(-10.5));
        assert_eq!(b.steering_left_deg_at(80_000, TOL), Some(12.0));
        // Outside the span by more than the tolerance.
        assert_eq!(b.steering_left_deg_at(-60_000, TOL), None);
        assert_eq!(b.steering_left_deg_at(200_000, TOL), None);
        assert_eq!(b.invalid_steering_samples(), (1, 0));
        assert_eq!(
            b.speed_mps_at(500_000, TOL),
            None,
            "a 1 s gap is not interpolated"
        );
        assert_eq!(b.speed_mps_at(500_000, Tolerance::UNLIMITED), Some(15.0));
        assert_eq!(b.yaw_rate_radps_at(500_000, Tolerance::UNLIMITED), Some(0.0));
        assert_eq!(b.span_us("vehicle_speed"), Some((0, 1_000_000)));
        assert_eq!(b.present(), [true; 4]);
    }

    #[test]
    fn the_init_sentinel_and_a_bad_sign_are_invalid() {
        let b = parse_bus_signals(&bus("[[0, 614.1], [10000, 3.0]]", "[[0, 0], [10000, 7]]")).expect("valid");
        assert_eq!(b.steering_left_deg_at(0, TOL), None);
        assert_eq!(b.steering_left_deg_at(10_000, TOL), None);
        assert_eq!(b.invalid_steering_samples(), (1, 1));
    }

    #[test]
    fn interpolates_the_magnitude_and_holds_the_sign() {
        let b = parse_bus_signals(&bus(
            "[[0, 2.0], [20000, 0.0], [40000, 2.0]]",
            "[[0, 0], [20000, 1], [40000, 1]]",
        ))
        .expect("valid");
        assert_eq!(b.steering_left_deg_at(10_000, TOL), Some(1.0));
        assert_eq!(b.steering_left_deg_at(30_000, TOL), Some(-1.0));
    }

    #[test]
    fn float_timestamps_are_seconds_and_units_are_checked() {
        let b = parse_bus_signals(&bus("[[1.5, 2.0]]", "[[1.5, 0]]")).expect("valid");
        assert_eq!(b.steering_left_deg_at(1_500_000, TOL), Some(2.0));
        let wrong = bus("[]", "[]").replace("Unit_KiloMeterPerHour", "km/h");
        assert_eq!(
            parse_bus_signals(&wrong).map(|_| ()).map_err(|e| e.to_string()),
            Err("signal `vehicle_speed`: unit Some(\"km/h\"), expected \"Unit_KiloMeterPerHour\"".to_owned())
        );
        let err = parse_bus_signals(&bus("[[1e300, 2.0]]", "[]"));
        assert!(err.is_err_and(|e| {
            e.to_string()
                .starts_with("field `steering_angle_calculated.values[0][0]`")
        }));
        let b = parse_bus_signals("{}").expect("all signals are optional");
        assert_eq!(b.present(), [false; 4]);
        assert_eq!(b.steering_wheel_angle_rad_at(0, TOL), None);
    }

    proptest! {
        #[test]
        fn random_text_never_panics(text in "\\PC{0,200}") {
            let _ = parse_bus_signals(&text);
        }

        #[test]
        fn random_values_never_panic(t in any::<i64>(), v in -1e6f64..1e6, q in any::<i64>()) {
            let text = bus(&format!("[[{t}, {v}], [{q}, 1.0]]"), &format!("[[{t}, 1], [{q}, 0]]"));
            if let Ok(b) = parse_bus_signals(&text) {
                let _ = b.steering_wheel_angle_rad_at(t, TOL);
                let _ = b.steering_wheel_angle_rad_at(q.wrapping_add(7), TOL);
                let _ = b.speed_mps_at(i64::MIN, TOL);
            }
        }
    }
}
