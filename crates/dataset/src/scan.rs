//! [`LidarScan`] and its checks.

use std::fmt;

use spatial::{AxisConvention, Timestamp};

/// One of the optional per-point columns of a [`LidarScan`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Column {
    /// [`LidarScan::intensity`].
    Intensity,
    /// [`LidarScan::ring`].
    Ring,
    /// [`LidarScan::time_offset_s`].
    TimeOffset,
    /// The points themselves ([`LidarScan::with_points_m`]).
    Points,
}

impl fmt::Display for Column {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Intensity => "intensity",
            Self::Ring => "ring",
            Self::TimeOffset => "time offset",
            Self::Points => "points",
        })
    }
}

/// A scan that breaks an invariant of [`LidarScan`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScanError {
    /// A point has a NaN or infinite coordinate.
    #[error("point {index} is not finite: {point:?}")]
    NonFinitePoint {
        /// 0-based index of the point.
        index: usize,
        /// Its coordinates.
        point: [f32; 3],
    },
    /// A column does not have one value per point.
    #[error("{column} column has {found} values for {points} points")]
    ColumnLength {
        /// The column.
        column: Column,
        /// Number of points.
        points: usize,
        /// Number of values in the column.
        found: usize,
    },
    /// A float column holds NaN or infinity.
    #[error("{column} of point {index} is not finite ({value})")]
    NonFiniteValue {
        /// The column.
        column: Column,
        /// 0-based index of the point.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// One LiDAR sweep in the sensor frame.
///
/// Invariants (checked by [`LidarScan::new`] and the `with_*` methods): every coordinate is
/// finite; every optional column has exactly one value per point; intensity and time offsets are
/// finite.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarScan {
    timestamp: Option<Timestamp>,
    points_m: Vec<[f32; 3]>,
    intensity: Option<Vec<f32>>,
    ring: Option<Vec<u16>>,
    time_offset_s: Option<Vec<f32>>,
    axes: AxisConvention,
}

fn check_len(column: Column, points: usize, found: usize) -> Result<(), ScanError> {
    if found == points {
        Ok(())
    } else {
        Err(ScanError::ColumnLength {
            column,
            points,
            found,
        })
    }
}

fn check_finite(column: Column, values: &[f32]) -> Result<(), ScanError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(ScanError::NonFiniteValue {
            column,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

impl LidarScan {
    /// A scan with points only; add columns with the `with_*` methods.
    ///
    /// `points_m` are in metres in the sensor frame, whose axes are `axes`.
    ///
    /// # Errors
    /// [`ScanError::NonFinitePoint`] for the first point with a NaN or infinite coordinate.
    pub fn new(
        timestamp: Option<Timestamp>,
        points_m: Vec<[f32; 3]>,
        axes: AxisConvention,
    ) -> Result<Self, ScanError> {
        if let Some(index) = points_m.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(ScanError::NonFinitePoint {
                index,
                point: points_m[index],
            });
        }
        Ok(Self {
            timestamp,
            points_m,
            intensity: None,
            ring: None,
            time_offset_s: None,
            axes,
        })
    }

    /// Sets the intensity column (sensor units, e.g. KITTI reflectance in `[0, 1]`).
    ///
    /// # Errors
    /// A length other than [`LidarScan::len`], or a non-finite value.
    pub fn with_intensity(mut self, intensity: Vec<f32>) -> Result<Self, ScanError> {
        check_len(Column::Intensity, self.len(), intensity.len())?;
        check_finite(Column::Intensity, &intensity)?;
        self.intensity = Some(intensity);
        Ok(self)
    }

    /// Sets the ring (laser / beam index) column.
    ///
    /// # Errors
    /// A length other than [`LidarScan::len`].
    pub fn with_ring(mut self, ring: Vec<u16>) -> Result<Self, ScanError> {
        check_len(Column::Ring, self.len(), ring.len())?;
        self.ring = Some(ring);
        Ok(self)
    }

    /// Sets the per-point time column: seconds relative to [`LidarScan::timestamp`].
    ///
    /// # Errors
    /// A length other than [`LidarScan::len`], or a non-finite value.
    pub fn with_time_offset_s(mut self, time_offset_s: Vec<f32>) -> Result<Self, ScanError> {
        check_len(Column::TimeOffset, self.len(), time_offset_s.len())?;
        check_finite(Column::TimeOffset, &time_offset_s)?;
        self.time_offset_s = Some(time_offset_s);
        Ok(self)
    }

    /// Replaces the points (e.g. after a correction of the sensor model), keeping every column.
    ///
    /// # Errors
    /// A length other than [`LidarScan::len`], or a non-finite coordinate.
    pub fn with_points_m(mut self, points_m: Vec<[f32; 3]>) -> Result<Self, ScanError> {
        check_len(Column::Points, self.len(), points_m.len())?;
        if let Some(index) = points_m.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
            return Err(ScanError::NonFinitePoint {
                index,
                point: points_m[index],
            });
        }
        self.points_m = points_m;
        Ok(self)
    }

    /// Replaces the scan timestamp (e.g. with one read from a separate time table).
    #[must_use]
    pub fn with_timestamp(mut self, timestamp: Option<Timestamp>) -> Self {
        self.timestamp = timestamp;
        self
    }

    /// The scan time, if known; per-point times are relative to it.
    #[must_use]
    pub fn timestamp(&self) -> Option<Timestamp> {
        self.timestamp
    }

    /// The points in metres in the sensor frame.
    #[must_use]
    pub fn points_m(&self) -> &[[f32; 3]] {
        &self.points_m
    }

    /// Per-point intensity, if the source has it.
    #[must_use]
    pub fn intensity(&self) -> Option<&[f32]> {
        self.intensity.as_deref()
    }

    /// Per-point ring (beam) index, if the source has it.
    #[must_use]
    pub fn ring(&self) -> Option<&[u16]> {
        self.ring.as_deref()
    }

    /// Per-point time in seconds relative to [`LidarScan::timestamp`], if the source has it.
    #[must_use]
    pub fn time_offset_s(&self) -> Option<&[f32]> {
        self.time_offset_s.as_deref()
    }

    /// The axis convention of the sensor frame.
    #[must_use]
    pub fn axes(&self) -> AxisConvention {
        self.axes
    }

    /// Number of points.
    #[must_use]
    pub fn len(&self) -> usize {
        self.points_m.len()
    }

    /// Whether the scan has no points.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.points_m.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_points() -> Vec<[f32; 3]> {
        vec![[1.0, 2.0, 3.0], [-4.5, 0.0, 0.25]]
    }

    #[test]
    fn builds_with_all_columns() {
        let scan = LidarScan::new(Some(Timestamp(7)), two_points(), AxisConvention::Iso8855)
            .and_then(|s| s.with_intensity(vec![0.5, 1.0]))
            .and_then(|s| s.with_ring(vec![3, 60]))
            .and_then(|s| s.with_time_offset_s(vec![-0.1, 0.0]))
            .expect("valid");
        assert_eq!(scan.len(), 2);
        assert!(!scan.is_empty());
        assert_eq!(scan.timestamp(), Some(Timestamp(7)));
        assert_eq!(scan.points_m(), two_points().as_slice());
        assert_eq!(scan.intensity(), Some([0.5, 1.0].as_slice()));
        assert_eq!(scan.ring(), Some([3, 60].as_slice()));
        assert_eq!(scan.time_offset_s(), Some([-0.1, 0.0].as_slice()));
        assert_eq!(scan.axes(), AxisConvention::Iso8855);
        assert_eq!(scan.with_timestamp(None).timestamp(), None);
    }

    #[test]
    fn optional_columns_default_to_none() {
        let scan = LidarScan::new(None, Vec::new(), AxisConvention::Ssil).expect("valid");
        assert!(scan.is_empty());
        assert_eq!(scan.intensity(), None);
        assert_eq!(scan.ring(), None);
        assert_eq!(scan.time_offset_s(), None);
    }

    #[test]
    fn rejects_non_finite_points() {
        let mut pts = two_points();
        pts[1][2] = f32::NAN;
        assert!(matches!(
            LidarScan::new(None, pts, AxisConvention::Ssil),
            Err(ScanError::NonFinitePoint { index: 1, .. })
        ));
        let pts = vec![[f32::INFINITY, 0.0, 0.0]];
        assert!(matches!(
            LidarScan::new(None, pts, AxisConvention::Ssil),
            Err(ScanError::NonFinitePoint { index: 0, .. })
        ));
    }

    #[test]
    fn rejects_bad_columns() {
        let scan = LidarScan::new(None, two_points(), AxisConvention::Ssil).expect("valid");
        assert_eq!(
            scan.clone().with_intensity(vec![1.0]),
            Err(ScanError::ColumnLength {
                column: Column::Intensity,
                points: 2,
                found: 1
            })
        );
        assert_eq!(
            scan.clone().with_ring(vec![1, 2, 3]),
            Err(ScanError::ColumnLength {
                column: Column::Ring,
                points: 2,
                found: 3
            })
        );
        assert!(matches!(
            scan.clone().with_time_offset_s(vec![0.0, f32::NAN]),
            Err(ScanError::NonFiniteValue {
                column: Column::TimeOffset,
                index: 1,
                ..
            })
        ));
        let err = scan.with_intensity(vec![f32::NEG_INFINITY, 0.0]);
        assert_eq!(
            err.map_err(|e| e.to_string()),
            Err("intensity of point 0 is not finite (-inf)".to_owned())
        );
    }
}
