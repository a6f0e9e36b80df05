//! CDR messages: the golden PointCloud2 bytes, round trips of every type in every encoding,
//! cloud layouts a real driver may send, and random bytes that must never panic a decoder.

#![expect(
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "fixtures encode known test values into each field type"
)]

mod common;

use std::fmt::Debug;

use common::{GOLDEN_STAMP, golden_cloud_bytes, golden_scan};
use dataset::LidarScan;
use dataset_mcap::{
    CdrError, CloudFields, CompressedImage, Encapsulation, Header, Image, InstructionMsg, Odometry,
    PointCloud2, PointField, PoseStamped, PoseWithCovarianceStamped, RosMessage, RosPose, RosTime, Steering,
    TfMessage, TransformStamped, TwistStamped, cloud_from_scan, datatype, peek_header_stamp, scan_from_cloud,
};
use proptest::prelude::*;
use spatial::AxisConvention;

fn header(frame_id: &str) -> Header {
    Header::new(GOLDEN_STAMP, frame_id).expect("in range")
}

fn read(cloud: &PointCloud2) -> dataset_mcap::DecodedCloud {
    scan_from_cloud(cloud, &CloudFields::default(), AxisConvention::Iso8855).expect("decodes")
}

#[test]
fn point_cloud2_matches_the_golden_vector_byte_for_byte() {
    let golden = golden_cloud_bytes();
    assert_eq!(golden.len(), 173);
    let cloud = cloud_from_scan(header("lidar"), &golden_scan()).expect("fits");
    let bytes = cloud.to_cdr().expect("fits");
    assert_eq!(bytes, golden, "encoded:\n{bytes:02x?}");
    // The documented offsets.
    assert_eq!(bytes[124], 0, "is_bigendian");
    assert_eq!(bytes[128..132], 16u32.to_le_bytes(), "point_step");
    assert_eq!(bytes[136..140], 32u32.to_le_bytes(), "data length");
    assert_eq!(bytes[172], 1, "is_dense");
    // And back.
    let decoded = PointCloud2::from_cdr(&golden).expect("decodes");
    assert_eq!(decoded, cloud);
    assert_eq!(peek_header_stamp(&golden), Ok(GOLDEN_STAMP));
    let back = read(&decoded);
    assert_eq!(back.scan, golden_scan());
    assert_eq!(back.skipped_non_finite, 0);
}

fn round_trip<T: RosMessage + PartialEq + Debug>(msg: &T) {
    for enc in [
        Encapsulation::CdrLe,
        Encapsulation::CdrBe,
        Encapsulation::Cdr2Le,
        Encapsulation::Cdr2Be,
    ] {
        let bytes = msg.to_cdr_with(enc).expect("fits");
        assert_eq!(bytes[1], enc.kind());
        assert_eq!(
            T::from_cdr(&bytes).as_ref(),
            Ok(msg),
            "{} in {enc:?}",
            T::TYPE_NAME
        );
        // Every strict prefix fails cleanly (no panic, no partial message).
        for cut in 0..bytes.len() {
            let short = T::from_cdr(&bytes[..cut]);
            // A message may end in a bool/u8 that the cut still leaves readable only if the cut
            // removes nothing; so every strict prefix must fail.
            assert!(
                short.is_err(),
                "{} cut at {cut} of {} decoded",
                T::TYPE_NAME,
                bytes.len()
            );
        }
    }
}

fn pose(k: f64) -> RosPose {
    let q = nalgebra::UnitQuaternion::from_euler_angles(0.1 * k, -0.2, 0.3);
    RosPose {
        position: [1.0 * k, -2.0, 3.5],
        orientation_xyzw: [q.i, q.j, q.k, q.w],
    }
}

fn covariance(k: f64) -> [f64; 36] {
    std::array::from_fn(|i| i as f64 * k)
}

#[test]
fn every_message_type_round_trips_in_every_encoding() {
    round_trip(&header("base_link"));
    round_trip(&cloud_from_scan(header("lidar"), &golden_scan()).expect("fits"));
    round_trip(&CompressedImage {
        header: header("camera"),
        format: "png".into(),
        data: vec![1, 2, 3, 4, 5],
    });
    round_trip(&Image {
        header: header("camera"),
        height: 2,
        width: 1,
        encoding: "bgr8".into(),
        is_bigendian: 0,
        step: 3,
        data: vec![9, 8, 7, 6, 5, 4],
    });
    round_trip(&Odometry {
        header: header("map"),
        child_frame_id: "base_link".into(),
        pose: pose(1.0),
        pose_covariance: covariance(0.5),
        linear: [1.0, 2.0, 3.0],
        angular: [-0.1, 0.2, -0.3],
        twist_covariance: covariance(-0.25),
    });
    round_trip(&PoseStamped {
        header: header("map"),
        pose: pose(2.0),
    });
    round_trip(&PoseWithCovarianceStamped {
        header: header("map"),
        pose: pose(3.0),
        covariance: covariance(2.0),
    });
    round_trip(&TwistStamped {
        header: header("base_link"),
        linear: [4.0, 0.0, -1.0],
        angular: [0.0, 0.5, 0.25],
    });
    let transform = |child: &str, k: f64| TransformStamped {
        header: header("base_link"),
        child_frame_id: child.into(),
        transform: pose(k),
    };
    round_trip(&transform("lidar", 4.0));
    round_trip(&TfMessage {
        transforms: vec![transform("lidar", 1.0), transform("camera", 2.0)],
    });
    round_trip(&TfMessage {
        transforms: Vec::new(),
    });
    round_trip(&Steering {
        header: header("base_link"),
        steering_wheel_angle_rad: -1.25,
        wheel_angle_rad: 0.0625,
    });
    round_trip(&InstructionMsg {
        header: header("base_link"),
        command: InstructionMsg::RIGHT,
    });
}

#[test]
fn steering_nan_survives_the_wire() {
    let msg = Steering {
        header: header("base_link"),
        steering_wheel_angle_rad: 0.5,
        wheel_angle_rad: f64::NAN,
    };
    let back = Steering::from_cdr(&msg.to_cdr().expect("fits")).expect("decodes");
    assert_eq!(back.steering_wheel_angle_rad, 0.5);
    assert!(back.wheel_angle_rad.is_nan());
}

fn field(name: &str, offset: u32, datatype: u8) -> PointField {
    PointField {
        name: name.into(),
        offset,
        datatype,
        count: 1,
    }
}

/// Writes `value` as `datatype` at `at`, big- or little-endian.
fn put(data: &mut [u8], at: usize, datatype: u8, value: f64, big: bool) {
    let bytes: Vec<u8> = match (datatype, big) {
        (datatype::FLOAT32, false) => (value as f32).to_le_bytes().to_vec(),
        (datatype::FLOAT32, true) => (value as f32).to_be_bytes().to_vec(),
        (datatype::FLOAT64, false) => value.to_le_bytes().to_vec(),
        (datatype::FLOAT64, true) => value.to_be_bytes().to_vec(),
        (datatype::UINT16, false) => (value as u16).to_le_bytes().to_vec(),
        (datatype::UINT16, true) => (value as u16).to_be_bytes().to_vec(),
        (datatype::UINT8, _) => vec![value as u8],
        (datatype::INT32, false) => (value as i32).to_le_bytes().to_vec(),
        (datatype::UINT32, false) => (value as u32).to_le_bytes().to_vec(),
        (datatype::UINT32, true) => (value as u32).to_be_bytes().to_vec(),
        other => panic!("test helper lacks {other:?}"),
    };
    data[at..at + bytes.len()].copy_from_slice(&bytes);
}

#[test]
fn big_endian_cloud_in_a_big_endian_message() {
    // x, y, z, intensity float32, ring uint16, t float32: the writer's 24-byte layout, BE data.
    let fields = vec![
        field("x", 0, datatype::FLOAT32),
        field("y", 4, datatype::FLOAT32),
        field("z", 8, datatype::FLOAT32),
        field("intensity", 12, datatype::FLOAT32),
        field("ring", 16, datatype::UINT16),
        field("t", 20, datatype::FLOAT32),
    ];
    let points = [
        [1.5, -2.0, 0.25, 9.0, 513.0, -0.03125],
        [4.0, 5.0, 6.0, 0.0, 2.0, 0.0],
    ];
    let mut data = vec![0u8; 48];
    for (i, p) in points.iter().enumerate() {
        for (f, v) in fields.iter().zip(p) {
            put(&mut data, i * 24 + f.offset as usize, f.datatype, *v, true);
        }
    }
    let cloud = PointCloud2 {
        header: header("lidar"),
        height: 1,
        width: 2,
        fields,
        is_bigendian: true,
        point_step: 24,
        row_step: 48,
        data,
        is_dense: true,
    };
    let bytes = cloud.to_cdr_with(Encapsulation::CdrBe).expect("fits");
    assert_eq!(bytes[1], 0x00, "CDR_BE");
    let decoded = PointCloud2::from_cdr(&bytes).expect("decodes");
    assert_eq!(decoded, cloud);
    let scan = read(&decoded).scan;
    assert_eq!(scan.points_m(), &[[1.5, -2.0, 0.25], [4.0, 5.0, 6.0]]);
    assert_eq!(scan.intensity(), Some([9.0, 0.0].as_slice()));
    assert_eq!(scan.ring(), Some([513, 2].as_slice()));
    assert_eq!(scan.time_offset_s(), Some([-0.03125, 0.0].as_slice()));
    assert_eq!(scan.timestamp(), Some(GOLDEN_STAMP));
}

#[test]
fn padded_point_step_32_with_fields_in_any_order_and_type() {
    // Ouster-like: intensity first, f64 coordinates out of order, ring uint8, t uint32 ns,
    // 32-byte points with padding the reader must skip.
    let fields = vec![
        field("intensity", 0, datatype::FLOAT32),
        field("z", 4, datatype::FLOAT32),
        field("x", 8, datatype::FLOAT64),
        field("y", 16, datatype::FLOAT32),
        field("ring", 20, datatype::UINT8),
        field("t", 24, datatype::UINT32),
    ];
    let points = [
        // intensity, z, x, y, ring, t ns
        [100.0, 3.0, 1.0, 2.0, 5.0, 50_000_000.0],
        [7.0, -0.5, -8.25, 0.125, 127.0, 0.0],
    ];
    let mut data = vec![0xEEu8; 64];
    for (i, p) in points.iter().enumerate() {
        for (f, v) in fields.iter().zip(p) {
            put(&mut data, i * 32 + f.offset as usize, f.datatype, *v, false);
        }
    }
    let cloud = PointCloud2 {
        header: header("os_lidar"),
        height: 1,
        width: 2,
        fields,
        is_bigendian: false,
        point_step: 32,
        row_step: 64,
        data,
        is_dense: true,
    };
    let cloud = PointCloud2::from_cdr(&cloud.to_cdr().expect("fits")).expect("decodes");
    let scan = read(&cloud).scan;
    assert_eq!(scan.points_m(), &[[1.0, 2.0, 3.0], [-8.25, 0.125, -0.5]]);
    assert_eq!(scan.intensity(), Some([100.0, 7.0].as_slice()));
    assert_eq!(scan.ring(), Some([5, 127].as_slice()));
    assert_eq!(scan.time_offset_s(), Some([0.05, 0.0].as_slice()));
}

#[test]
fn organized_cloud_reads_rows_with_row_padding_and_counts_nan_points() {
    // 3 rows × 2 columns, point_step 12, row_step 28 (4 bytes of padding per row), two NaN
    // returns (an organized cloud is not dense).
    let fields = vec![
        field("x", 0, datatype::FLOAT32),
        field("y", 4, datatype::FLOAT32),
        field("z", 8, datatype::FLOAT32),
    ];
    let nan = f64::NAN;
    let rows = [
        [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
        [[nan, nan, nan], [3.0, 1.0, 0.0]],
        [[4.0, 2.0, 0.0], [5.0, f64::INFINITY, 0.0]],
    ];
    let mut data = vec![0u8; 3 * 28];
    for (r, row) in rows.iter().enumerate() {
        for (c, p) in row.iter().enumerate() {
            for (f, v) in fields.iter().zip(p) {
                put(
                    &mut data,
                    r * 28 + c * 12 + f.offset as usize,
                    f.datatype,
                    *v,
                    false,
                );
            }
        }
    }
    let cloud = PointCloud2 {
        header: header("lidar"),
        height: 3,
        width: 2,
        fields,
        is_bigendian: false,
        point_step: 12,
        row_step: 28,
        data,
        is_dense: false,
    };
    let decoded = read(&cloud);
    assert_eq!(decoded.skipped_non_finite, 2);
    assert_eq!(
        decoded.scan.points_m(),
        &[[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 1.0, 0.0], [4.0, 2.0, 0.0]]
    );
    assert_eq!(decoded.scan.intensity(), None);
}

#[test]
fn bad_layouts_are_refused_naming_the_field() {
    let good = cloud_from_scan(header("lidar"), &golden_scan()).expect("fits");
    let fields = CloudFields::default();
    let decode = |c: &PointCloud2| scan_from_cloud(c, &fields, AxisConvention::Iso8855);
    let field_of = |r: Result<_, CdrError>| match r {
        Err(CdrError::InvalidValue { field, .. }) => field,
        other => panic!("expected InvalidValue, got {other:?}"),
    };

    let mut c = good.clone();
    c.fields.retain(|f| f.name != "y");
    assert_eq!(field_of(decode(&c)), "fields");

    let mut c = good.clone();
    c.fields[3].offset = 14; // intensity overruns the 16-byte point
    assert_eq!(field_of(decode(&c)), "fields.offset");

    let mut c = good.clone();
    c.fields[0].datatype = 9;
    assert_eq!(field_of(decode(&c)), "fields.datatype");

    let mut c = good.clone();
    c.data.truncate(31);
    assert_eq!(field_of(decode(&c)), "data");

    let mut c = good.clone();
    c.height = 2;
    c.width = 1;
    c.row_step = 8; // rows would overlap
    assert_eq!(field_of(decode(&c)), "row_step");

    let mut c = good.clone();
    c.fields.push(field("ring", 12, datatype::INT32));
    c.fields.remove(3);
    put(&mut c.data, 12, datatype::INT32, 70_000.0, false);
    assert_eq!(field_of(decode(&c)), "data");

    // A sequence count beyond the message never allocates.
    let mut bytes = good.to_cdr().expect("fits");
    bytes[32..36].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(matches!(
        PointCloud2::from_cdr(&bytes),
        Err(CdrError::SequenceTooLong { field: "fields", .. })
    ));
}

#[test]
fn ros_time_limits() {
    assert_eq!(
        Header::new(
            spatial::Timestamp(i64::from(i32::MAX) * 1_000_000_000 + 999_999_999),
            "x"
        )
        .map(|h| h.stamp),
        Some(RosTime {
            sec: i32::MAX,
            nanosec: 999_999_999
        })
    );
    assert_eq!(
        Header::new(spatial::Timestamp((i64::from(i32::MAX) + 1) * 1_000_000_000), "x"),
        None
    );
}

/// Runs every decoder on `bytes`; only the absence of a panic is asserted.
fn decode_everything(bytes: &[u8]) {
    let _ = peek_header_stamp(bytes);
    let _ = Header::from_cdr(bytes);
    if let Ok(cloud) = PointCloud2::from_cdr(bytes) {
        let _ = scan_from_cloud(&cloud, &CloudFields::default(), AxisConvention::Iso8855);
    }
    if let Ok(img) = CompressedImage::from_cdr(bytes) {
        let _ = dataset_mcap::rgb_from_compressed(&img);
    }
    if let Ok(img) = Image::from_cdr(bytes) {
        let _ = dataset_mcap::rgb_from_image(&img);
    }
    if let Ok(o) = Odometry::from_cdr(bytes) {
        let _ = o.pose.to_pose("pose");
    }
    let _ = PoseStamped::from_cdr(bytes);
    let _ = PoseWithCovarianceStamped::from_cdr(bytes);
    let _ = TwistStamped::from_cdr(bytes);
    let _ = TransformStamped::from_cdr(bytes);
    let _ = TfMessage::from_cdr(bytes);
    let _ = Steering::from_cdr(bytes);
    if let Ok(i) = InstructionMsg::from_cdr(bytes) {
        let _ = i.instruction();
    }
}

proptest! {
    #[test]
    fn random_bytes_never_panic_a_decoder(
        kind in prop::sample::select(vec![0u8, 1, 2, 6, 7, 0x10, 0x11, 0x15]),
        body in prop::collection::vec(any::<u8>(), 0..600),
    ) {
        let mut bytes = vec![0, kind, 0, 0];
        bytes.extend_from_slice(&body);
        decode_everything(&bytes);
        decode_everything(&body);
    }

    #[test]
    fn mutated_golden_clouds_never_panic(
        flips in prop::collection::vec((0usize..173, any::<u8>()), 1..6),
        cut in 0usize..=173,
    ) {
        let mut bytes = golden_cloud_bytes();
        for (at, v) in flips {
            bytes[at] = v;
        }
        bytes.truncate(cut);
        decode_everything(&bytes);
    }

    #[test]
    fn scans_round_trip_exactly_through_cloud_bytes(
        points in prop::collection::vec(
            (-1e4f32..1e4, -1e4f32..1e4, -1e3f32..1e3, 0f32..1e3, any::<u16>(), -0.1f32..0.1),
            0..40,
        ),
        columns in 0u8..8,
        big_endian_message in any::<bool>(),
    ) {
        let xyz = points.iter().map(|p| [p.0, p.1, p.2]).collect();
        let mut scan = LidarScan::new(Some(GOLDEN_STAMP), xyz, AxisConvention::Iso8855)
            .expect("finite");
        if columns & 1 != 0 {
            scan = scan.with_intensity(points.iter().map(|p| p.3).collect()).expect("len");
        }
        if columns & 2 != 0 {
            scan = scan.with_ring(points.iter().map(|p| p.4).collect()).expect("len");
        }
        if columns & 4 != 0 {
            scan = scan.with_time_offset_s(points.iter().map(|p| p.5).collect()).expect("len");
        }
        let enc = if big_endian_message { Encapsulation::CdrBe } else { Encapsulation::CdrLe };
        let bytes = cloud_from_scan(header("lidar"), &scan)
            .and_then(|c| c.to_cdr_with(enc))
            .expect("fits");
        let back = read(&PointCloud2::from_cdr(&bytes).expect("decodes"));
        prop_assert_eq!(back.skipped_non_finite, 0);
        prop_assert_eq!(back.scan, scan);
    }
}
