//! `velodyne/NNNNNN.bin` scans.

use dataset::LidarScan;
use spatial::AxisConvention;

use crate::KittiError;

/// Bytes per point in a velodyne scan: four little-endian `f32` (x, y, z, reflectance).
pub const BYTES_PER_POINT: usize = 16;

fn f32_at(chunk: &[u8], i: usize) -> f32 {
    let b = [chunk[i], chunk[i + 1], chunk[i + 2], chunk[i + 3]];
    f32::from_le_bytes(b)
}

/// Parses a velodyne scan: `size / 16` points of x, y, z (metres, velodyne frame:
/// [`AxisConvention::Iso8855`]) and reflectance (the scan's intensity column). The scan has no
/// timestamp; [`crate::KittiSequence::read_scan`] adds the one from `times.txt`.
///
/// # Errors
/// [`KittiError::BinSize`] when the size is not a multiple of 16, [`KittiError::Scan`] when a
/// value is not finite.
pub fn parse_velodyne_bin(bytes: &[u8]) -> Result<LidarScan, KittiError> {
    if !bytes.len().is_multiple_of(BYTES_PER_POINT) {
        return Err(KittiError::BinSize { size: bytes.len() });
    }
    let n = bytes.len() / BYTES_PER_POINT;
    let mut points = Vec::with_capacity(n);
    let mut reflectance = Vec::with_capacity(n);
    for chunk in bytes.chunks_exact(BYTES_PER_POINT) {
        points.push([f32_at(chunk, 0), f32_at(chunk, 4), f32_at(chunk, 8)]);
        reflectance.push(f32_at(chunk, 12));
    }
    Ok(LidarScan::new(None, points, AxisConvention::Iso8855)?.with_intensity(reflectance)?)
}

/// The vertical-angle error of KITTI's HDL-64 calibration, degrees: scans are rotated up by
/// this about `p × z`, as KISS-ICP's KITTI loader does (methods.md §B.3).
pub const VERTICAL_OFFSET_DEG: f64 = 0.205;

/// Rotates every point by `offset_rad` about `p × ẑ` (raising it towards +z), correcting the
/// vertical-angle bias of the KITTI velodyne calibration. Points on the z axis are unchanged.
///
/// # Errors
/// Never for a finite scan; the `Result` is [`LidarScan::with_points_m`]'s.
pub fn correct_vertical_angle(scan: LidarScan, offset_rad: f64) -> Result<LidarScan, KittiError> {
    let (s, c) = offset_rad.sin_cos();
    let points = scan
        .points_m()
        .iter()
        .map(|p| {
            let (x, y, z) = (f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let rho = x.hypot(y);
            if rho < 1e-9 {
                return *p;
            }
            // In the vertical plane through p: rotate (rho, z) by +offset.
            let (rho2, z2) = (rho * c - z * s, rho * s + z * c);
            let k = rho2 / rho;
            #[expect(clippy::cast_possible_truncation, reason = "back to the scan's f32")]
            [(x * k) as f32, (y * k) as f32, z2 as f32]
        })
        .collect();
    Ok(scan.with_points_m(points)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[expect(
        clippy::cast_possible_truncation,
        reason = "the expected values are computed in f64 and compared in the scan's f32"
    )]
    fn vertical_correction_raises_points_by_the_offset() {
        let scan = LidarScan::new(
            None,
            vec![[10.0, 0.0, 0.0], [0.0, -3.0, 4.0], [0.0, 0.0, 2.0]],
            AxisConvention::Iso8855,
        )
        .expect("finite");
        let out = correct_vertical_angle(scan, 0.01).expect("finite");
        let p = out.points_m();
        assert!((p[0][2] - (10.0 * 0.01f64.sin()) as f32).abs() < 1e-6);
        assert!((p[0][0] - (10.0 * 0.01f64.cos()) as f32).abs() < 1e-5);
        // Elevation of the second point grows by 0.01 rad, range unchanged.
        let elev = |q: [f32; 3]| f64::from(q[2]).atan2(f64::from(q[0]).hypot(f64::from(q[1])));
        assert!((elev(p[1]) - (4f64.atan2(3.0) + 0.01)).abs() < 1e-6);
        assert_eq!(p[2], [0.0, 0.0, 2.0]);
    }

    fn encode(points: &[[f32; 4]]) -> Vec<u8> {
        points
            .iter()
            .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
            .collect()
    }

    #[test]
    fn exact_values_round_trip() {
        let pts = [[1.5, -2.25, 0.125, 0.5], [-75.0625, 3.0e-3, -1.73, 0.0]];
        let scan = parse_velodyne_bin(&encode(&pts)).expect("valid");
        assert_eq!(scan.len(), 2);
        assert_eq!(scan.axes(), AxisConvention::Iso8855);
        assert_eq!(scan.timestamp(), None);
        for (i, p) in pts.iter().enumerate() {
            assert_eq!(scan.points_m()[i], [p[0], p[1], p[2]]);
            assert_eq!(scan.intensity().map(|r| r[i]), Some(p[3]));
        }
        assert!(parse_velodyne_bin(&[]).expect("empty is valid").is_empty());
    }

    #[test]
    fn bad_size_or_nan_is_an_error() {
        let mut bytes = encode(&[[1.0, 2.0, 3.0, 0.5]]);
        bytes.push(0);
        assert!(matches!(
            parse_velodyne_bin(&bytes),
            Err(KittiError::BinSize { size: 17 })
        ));
        let nan = encode(&[[1.0, f32::NAN, 3.0, 0.5]]);
        assert!(matches!(
            parse_velodyne_bin(&nan),
            Err(KittiError::Scan(dataset::ScanError::NonFinitePoint {
                index: 0,
                ..
            }))
        ));
    }
}
