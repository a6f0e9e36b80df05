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

#[cfg(test)]
mod tests {
    use super::*;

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
