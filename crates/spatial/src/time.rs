//! Time as signed 64-bit nanoseconds.

use std::fmt;
use std::ops::{Add, Sub};

/// A point in time, in nanoseconds since an epoch that the data source defines
/// (sequence start for KITTI, Unix time for nuScenes and ROS bags).
///
/// `i64` nanoseconds cover ±292 years exactly; floating-point seconds would lose microseconds
/// at Unix-epoch magnitudes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Timestamp(pub i64);

/// A time that cannot be represented as a [`Timestamp`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimestampError {
    /// The value is NaN or infinite.
    #[error("time {0} s is not finite")]
    NotFinite(f64),
    /// The value lies outside ±292 years.
    #[error("time {0} s is out of the i64 nanosecond range")]
    OutOfRange(f64),
}

impl Timestamp {
    /// From nanoseconds.
    #[must_use]
    pub const fn from_nanos(ns: i64) -> Self {
        Self(ns)
    }

    /// From microseconds (nuScenes, A2D2), exactly; saturates beyond ±292 years.
    #[must_use]
    pub const fn from_micros(us: i64) -> Self {
        Self(us.saturating_mul(1_000))
    }

    /// From floating-point seconds, rounded to the nearest nanosecond.
    ///
    /// # Errors
    /// If `secs` is not finite or does not fit in `i64` nanoseconds.
    pub fn try_from_secs_f64(secs: f64) -> Result<Self, TimestampError> {
        if !secs.is_finite() {
            return Err(TimestampError::NotFinite(secs));
        }
        // 2^63, exactly representable: the i64 range is [-LIMIT, LIMIT).
        const LIMIT: f64 = 9_223_372_036_854_775_808.0;
        let ns = (secs * 1e9).round();
        if !(-LIMIT..LIMIT).contains(&ns) {
            return Err(TimestampError::OutOfRange(secs));
        }
        #[expect(clippy::cast_possible_truncation, reason = "bounded just above")]
        Ok(Self(ns as i64))
    }

    /// Nanoseconds.
    #[must_use]
    pub const fn as_nanos(self) -> i64 {
        self.0
    }

    /// Seconds as `f64` (for arithmetic on durations, not for storage).
    #[must_use]
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }
}

impl Sub for Timestamp {
    /// The signed difference in nanoseconds.
    type Output = i64;
    fn sub(self, rhs: Self) -> i64 {
        self.0 - rhs.0
    }
}

impl Add<i64> for Timestamp {
    type Output = Self;
    /// Saturates beyond ±292 years.
    fn add(self, rhs_ns: i64) -> Self {
        Self(self.0.saturating_add(rhs_ns))
    }
}

impl fmt::Display for Timestamp {
    /// Seconds with nanosecond precision, exact (no float formatting).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let sign = if self.0 < 0 { "-" } else { "" };
        let abs = self.0.unsigned_abs();
        write!(f, "{sign}{}.{:09}", abs / 1_000_000_000, abs % 1_000_000_000)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn micro_to_nano_is_exact() {
        assert_eq!(
            Timestamp::from_micros(1_532_402_927_647_951).as_nanos(),
            1_532_402_927_647_951_000
        );
    }

    #[test]
    fn seconds_round_to_nearest_nanosecond() {
        assert_eq!(
            Timestamp::try_from_secs_f64(0.103_735_9).map(Timestamp::as_nanos),
            Ok(103_735_900)
        );
        assert_eq!(
            Timestamp::try_from_secs_f64(-1.5).map(Timestamp::as_nanos),
            Ok(-1_500_000_000)
        );
        assert!(Timestamp::try_from_secs_f64(f64::NAN).is_err());
        assert!(Timestamp::try_from_secs_f64(1e11).is_err());
    }

    #[test]
    fn display_is_exact() {
        assert_eq!(
            Timestamp(1_532_402_927_647_951_000).to_string(),
            "1532402927.647951000"
        );
        assert_eq!(Timestamp(-1_500_000_000).to_string(), "-1.500000000");
        assert_eq!(Timestamp(5).to_string(), "0.000000005");
    }
}
