//! A scalar signal sampled at its own times, looked up at another sensor's time.

/// How far a lookup may reach: interpolation between two samples at most `max_gap_us` apart,
/// otherwise the nearest sample if it is at most `max_offset_us` away (this also covers times
/// just before the first or after the last sample).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tolerance {
    /// Largest gap between two samples that is interpolated across, µs.
    pub max_gap_us: i64,
    /// Largest distance to the nearest sample when not interpolating, µs.
    pub max_offset_us: i64,
}

/// Samples `(utime µs, value)` in time order.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Series {
    times_us: Vec<i64>,
    values: Vec<f64>,
}

impl Series {
    /// Builds a series, sorting the samples by time (stably: equal times keep file order).
    pub(crate) fn new(mut samples: Vec<(i64, f64)>) -> Self {
        samples.sort_by_key(|s| s.0);
        let (times_us, values) = samples.into_iter().unzip();
        Self { times_us, values }
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.times_us.is_empty()
    }

    /// The value at `t_us`: linear between the two samples around it when they are at most
    /// `max_gap_us` apart, else the nearest sample within `max_offset_us`, else `None`.
    pub(crate) fn at(&self, t_us: i64, tol: Tolerance) -> Option<f64> {
        let after = self.times_us.partition_point(|&s| s < t_us);
        if let Some(&ta) = self.times_us.get(after)
            && ta == t_us
        {
            return Some(self.values[after]);
        }
        if after > 0 && after < self.times_us.len() {
            let (t0, t1) = (self.times_us[after - 1], self.times_us[after]);
            if t1.abs_diff(t0) <= tol.max_gap_us.unsigned_abs() {
                let w = (t_us as f64 - t0 as f64) / (t1 as f64 - t0 as f64);
                return Some(self.values[after - 1] + w * (self.values[after] - self.values[after - 1]));
            }
        }
        let before = after.checked_sub(1).map(|i| (i, t_us.abs_diff(self.times_us[i])));
        let next = (after < self.times_us.len()).then(|| (after, self.times_us[after].abs_diff(t_us)));
        let nearest = match (before, next) {
            (Some(b), Some(n)) => Some(if n.1 <= b.1 { n } else { b }),
            (b, n) => b.or(n),
        }?;
        (nearest.1 <= tol.max_offset_us.unsigned_abs()).then(|| self.values[nearest.0])
    }

    /// First and last sample time, if any.
    pub(crate) fn span_us(&self) -> Option<(i64, i64)> {
        Some((*self.times_us.first()?, *self.times_us.last()?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL: Tolerance = Tolerance {
        max_gap_us: 100,
        max_offset_us: 20,
    };

    #[test]
    fn interpolates_inside_and_reaches_a_little_outside() {
        let s = Series::new(vec![(1_000, 1.0), (1_100, 3.0), (1_500, 10.0)]);
        assert_eq!(s.at(1_000, TOL), Some(1.0));
        assert_eq!(s.at(1_050, TOL), Some(2.0));
        assert_eq!(s.at(985, TOL), Some(1.0));
        assert_eq!(s.at(979, TOL), None);
        assert_eq!(s.at(1_519, TOL), Some(10.0));
        assert_eq!(s.at(1_521, TOL), None);
        // A gap wider than 100 µs: nearest within 20 µs only.
        assert_eq!(s.at(1_110, TOL), Some(3.0));
        assert_eq!(s.at(1_490, TOL), Some(10.0));
        assert_eq!(s.at(1_300, TOL), None);
        assert_eq!(s.span_us(), Some((1_000, 1_500)));
        assert_eq!(Series::default().at(0, TOL), None);
    }

    #[test]
    fn unsorted_input_is_sorted() {
        let s = Series::new(vec![(2, 20.0), (1, 10.0)]);
        assert_eq!(s.span_us(), Some((1, 2)));
        assert_eq!(s.at(1, TOL), Some(10.0));
    }
}
