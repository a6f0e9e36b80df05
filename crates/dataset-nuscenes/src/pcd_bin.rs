//! LIDAR_TOP `.pcd.bin` sweeps and CAM_FRONT JPEG images.

use dataset::LidarScan;
use spatial::AxisConvention;

use crate::NuscenesError;

/// Bytes per point in a `.pcd.bin`: five little-endian `f32` (x, y, z, intensity, ring).
pub const BYTES_PER_POINT: usize = 20;

fn f32_at(chunk: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([chunk[i], chunk[i + 1], chunk[i + 2], chunk[i + 3]])
}

/// Parses a nuScenes LiDAR sweep (`samples/LIDAR_TOP/*.pcd.bin`, also the sweeps): a headerless
/// stream of `size / 20` points of x, y, z (metres), intensity (0..255) and ring index (0..31
/// for the 32-beam LIDAR_TOP), each a little-endian `f32`.
///
/// The points are in the LIDAR_TOP frame, whose axes are about SSIL's (x right, y forward,
/// z up; datasets.md §1), so the scan is tagged [`AxisConvention::Ssil`]. The exact relation to
/// the vehicle is the calibrated extrinsic, which [`crate::NuscenesDataset`] puts in
/// [`dataset::Frame::vehicle_from_lidar`](::dataset::Frame::vehicle_from_lidar). The scan has no timestamp; the dataset adds the
/// `sample_data` one.
///
/// # Errors
/// [`NuscenesError::PcdBinSize`] when the size is not a multiple of 20,
/// [`NuscenesError::PcdRing`] when a ring is not a whole number in `0..=65535`,
/// [`NuscenesError::Scan`] when a coordinate or intensity is not finite.
pub fn parse_pcd_bin(bytes: &[u8]) -> Result<LidarScan, NuscenesError> {
    if !bytes.len().is_multiple_of(BYTES_PER_POINT) {
        return Err(NuscenesError::PcdBinSize { size: bytes.len() });
    }
    let n = bytes.len() / BYTES_PER_POINT;
    let mut points = Vec::with_capacity(n);
    let mut intensity = Vec::with_capacity(n);
    let mut ring = Vec::with_capacity(n);
    for (index, chunk) in bytes.chunks_exact(BYTES_PER_POINT).enumerate() {
        points.push([f32_at(chunk, 0), f32_at(chunk, 4), f32_at(chunk, 8)]);
        intensity.push(f32_at(chunk, 12));
        let value = f32_at(chunk, 16);
        if !(value.is_finite() && value.fract() == 0.0 && (0.0..=65535.0).contains(&value)) {
            return Err(NuscenesError::PcdRing { index, value });
        }
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "whole, in range"
        )]
        ring.push(value as u16);
    }
    Ok(LidarScan::new(None, points, AxisConvention::Ssil)?
        .with_intensity(intensity)?
        .with_ring(ring)?)
}

/// Decodes a JPEG (CAM_FRONT, 1600×900 in nuScenes) into 8-bit RGB.
///
/// # Errors
/// [`NuscenesError::Image`] when the bytes are not a decodable JPEG.
pub fn parse_jpeg(bytes: &[u8]) -> Result<image::RgbImage, NuscenesError> {
    Ok(image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)?.to_rgb8())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn encode(points: &[[f32; 5]]) -> Vec<u8> {
        points
            .iter()
            .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
            .collect()
    }

    #[test]
    fn exact_values_round_trip() {
        let pts = [
            [1.5, -2.25, 0.125, 17.0, 0.0],
            [-75.0625, 3.0e-3, -1.73, 255.0, 31.0],
        ];
        let scan = parse_pcd_bin(&encode(&pts)).expect("valid");
        assert_eq!(scan.len(), 2);
        assert_eq!(scan.axes(), AxisConvention::Ssil);
        assert_eq!(scan.timestamp(), None);
        for (i, p) in pts.iter().enumerate() {
            assert_eq!(scan.points_m()[i], [p[0], p[1], p[2]]);
            assert_eq!(scan.intensity().map(|v| v[i]), Some(p[3]));
        }
        assert_eq!(scan.ring(), Some([0, 31].as_slice()));
        assert!(parse_pcd_bin(&[]).expect("empty is valid").is_empty());
    }

    #[test]
    fn bad_size_ring_or_nan_is_an_error() {
        let mut bytes = encode(&[[1.0, 2.0, 3.0, 0.5, 1.0]]);
        bytes.push(0);
        assert!(matches!(
            parse_pcd_bin(&bytes),
            Err(NuscenesError::PcdBinSize { size: 21 })
        ));
        // The KITTI layout (16 bytes a point) is not accepted by accident.
        assert!(matches!(
            parse_pcd_bin(&[0; 16]),
            Err(NuscenesError::PcdBinSize { size: 16 })
        ));
        for ring in [1.5, -1.0, 70_000.0, f32::NAN] {
            let err = parse_pcd_bin(&encode(&[[0.0; 5], [1.0, 2.0, 3.0, 0.5, ring]]));
            assert!(
                matches!(err, Err(NuscenesError::PcdRing { index: 1, .. })),
                "ring {ring}: {err:?}"
            );
        }
        let nan = encode(&[[1.0, f32::NAN, 3.0, 0.5, 0.0]]);
        assert!(matches!(
            parse_pcd_bin(&nan),
            Err(NuscenesError::Scan(dataset::ScanError::NonFinitePoint {
                index: 0,
                ..
            }))
        ));
    }

    #[test]
    fn jpeg_round_trips_its_size_and_garbage_is_an_error() {
        let img = image::RgbImage::from_pixel(8, 4, image::Rgb([200, 30, 90]));
        let mut bytes = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95)
            .encode_image(&img)
            .expect("encode");
        let back = parse_jpeg(&bytes).expect("decode");
        assert_eq!(back.dimensions(), (8, 4));
        assert!(matches!(parse_jpeg(b"not a jpeg"), Err(NuscenesError::Image(_))));
    }

    proptest! {
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = parse_pcd_bin(&bytes);
            let _ = parse_jpeg(&bytes);
        }
    }
}
