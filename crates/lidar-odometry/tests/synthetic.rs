//! Odometry against closed-form truth: ray-cast scans of analytic scenes.
#![allow(missing_docs, clippy::unwrap_used)]

mod common;

use common::{Shape, distorted_scan, error, scan, single_wall, street, tunnel};
use lidar_odometry::preprocess::voxel_downsample;
use lidar_odometry::registration::register;
use lidar_odometry::{
    ConfigReason, Odometry, OdometryConfig, OdometryError, Point, RegistrationParams, Residual, VoxelMap,
};
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use spatial::Pose;

fn motion() -> Pose {
    // 0.9 m forward, 0.15 m left, 2 cm up, yaw 2° left, a little pitch and roll.
    Pose::from_parts(
        Translation3::new(0.9, 0.15, 0.02),
        UnitQuaternion::from_euler_angles(0.003, -0.004, 0.035),
    )
}

fn two_scans(world: &[Shape], cfg: OdometryConfig) -> (Pose, lidar_odometry::FrameResult) {
    let mut odom = Odometry::new(cfg).unwrap();
    let start = Pose::translation(0.0, 0.3, 0.0);
    odom.register(&scan(world, &start, 64, 1024));
    let truth = motion();
    let r = odom.register(&scan(world, &(start * truth), 64, 1024));
    (truth, r)
}

fn points(s: &dataset::LidarScan) -> Vec<Point> {
    s.points_m()
        .iter()
        .map(|p| Point::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
        .collect()
}

/// A local map of the street from five sweeps at known poses (as after a few frames of driving).
fn street_map() -> VoxelMap {
    let world = street();
    let mut map = VoxelMap::new(1.0, 20);
    for i in 0..5 {
        let at = Pose::translation(-0.8 * f64::from(i), 0.1 * f64::from(i % 2), 0.0);
        let world_pts: Vec<Point> = voxel_downsample(&points(&scan(&world, &at, 64, 1024)), 0.5)
            .iter()
            .map(|p| (at * nalgebra::Point3::from(*p)).coords)
            .collect();
        map.update(&world_pts, &at.translation.vector, 100.0);
    }
    map
}

#[test]
fn recovers_a_known_rigid_motion_in_a_street() {
    let map = street_map();
    let truth = motion();
    let source = voxel_downsample(
        &voxel_downsample(&points(&scan(&street(), &truth, 64, 1024)), 0.5),
        1.0,
    );
    for (residual, max_t, max_r) in [
        (Residual::PointToPlane, 0.01, 0.05),
        (Residual::PointToPoint, 0.05, 0.25),
    ] {
        let params = RegistrationParams {
            max_correspondence_m: 6.0,
            kernel_scale: 2.0,
            kernel_floor: 0.5,
            point_weight: 0.3,
            residual,
            max_iterations: 500,
            convergence: 1e-4,
        };
        let r = register(&source, &map, &Pose::identity(), &params);
        let (dt, dr) = error(&truth, &r.map_from_sensor);
        assert!(r.converged, "{residual:?}: {r:?}");
        // Point-to-point is biased by the different sampling of map and sweep.
        assert!(
            dt < max_t && dr < max_r,
            "{residual:?}: error {dt:.4} m, {dr:.4} deg after {} iterations",
            r.iterations
        );
        assert!(!r.degeneracy.is_degenerate(), "{:?}", r.degeneracy);
    }
}

/// One sweep per step along `start · step^k` (64×1024 or as given); the worst translation and
/// rotation error of the estimates against the truth.
fn drive(
    cfg: OdometryConfig,
    start: Pose,
    step: Pose,
    sweeps: usize,
    beams: usize,
    columns: usize,
) -> (f64, f64) {
    let mut odom = Odometry::new(cfg).unwrap();
    let world = street();
    let mut truth = Pose::identity();
    let mut worst: (f64, f64) = (0.0, 0.0);
    for i in 0..sweeps {
        let r = odom.register(&scan(&world, &(start * truth), beams, columns));
        let (dt, dr) = error(&truth, &r.first_from_sensor);
        worst = (worst.0.max(dt), worst.1.max(dr));
        assert!(i == 0 || r.correspondences > 100, "sweep {i}: {r:?}");
        truth *= step;
    }
    worst
}

/// The error of the first registered step alone, from a zero-velocity guess.
fn first_step_error(cfg: OdometryConfig, start: Pose, step: Pose, beams: usize, columns: usize) -> f64 {
    let world = street();
    let mut odom = Odometry::new(cfg).unwrap();
    odom.register(&scan(&world, &start, beams, columns));
    error(
        &step,
        &odom
            .register(&scan(&world, &(start * step), beams, columns))
            .first_from_sensor,
    )
    .0
}

/// 1 m along an arc of radius 40 m to the left.
fn arc_step() -> Pose {
    let r = 40.0_f64;
    Pose::from_parts(
        Translation3::new(r * (1.0 / r).sin(), r * (1.0 - (1.0 / r).cos()), 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.0 / r),
    )
}

fn no_deskew(cfg: OdometryConfig) -> OdometryConfig {
    OdometryConfig {
        deskew: lidar_odometry::DeskewMode::Off,
        ..cfg
    }
}

#[test]
fn a_curved_sequence_stays_on_the_known_trajectory() {
    // 20 sweeps, 20 m on a 40 m radius: under 0.4 % drift.
    let start = Pose::translation(-10.0, 0.0, 0.0);
    let worst = drive(
        no_deskew(OdometryConfig::default()),
        start,
        arc_step(),
        20,
        32,
        720,
    );
    assert!(
        worst.0 < 0.08 && worst.1 < 0.1,
        "worst error {:.4} m, {:.4} deg",
        worst.0,
        worst.1
    );
    // KISS-ICP's single-stage kernel: the first 1 m step from a zero-velocity guess already leaves
    // a decimetre.
    assert!(first_step_error(no_deskew(OdometryConfig::kiss_icp()), start, arc_step(), 32, 720) > 0.1);
}

#[test]
fn degeneracy_flags_a_single_wall_and_a_tunnel_but_not_a_street() {
    let cfg = || OdometryConfig {
        deskew: lidar_odometry::DeskewMode::Off,
        ..OdometryConfig::default()
    };
    let (_, wall) = two_scans(&single_wall(), cfg());
    assert!(wall.degeneracy.is_degenerate(), "{:?}", wall.degeneracy);
    // The unconstrained direction is along the wall (x).
    assert!(
        wall.degeneracy.weakest_translation_axis[0].abs() > 0.9,
        "{:?}",
        wall.degeneracy
    );
    let (_, tube) = two_scans(&tunnel(), cfg());
    assert!(tube.degeneracy.is_degenerate(), "{:?}", tube.degeneracy);
    assert!(
        tube.degeneracy.weakest_translation_axis[0].abs() > 0.9,
        "{:?}",
        tube.degeneracy
    );
    let (_, street) = two_scans(&street(), cfg());
    assert!(street.degeneracy.translation_min_eig > 10.0 * wall.degeneracy.translation_min_eig.max(1e-4));
}

#[test]
fn empty_scans_give_a_typed_warning_and_the_prediction() {
    let mut odom = Odometry::new(OdometryConfig::default()).unwrap();
    let empty = dataset::LidarScan::new(None, vec![], spatial::AxisConvention::Iso8855).unwrap();
    let r = odom.register(&empty);
    assert_eq!(r.warning, Some(lidar_odometry::FrameWarning::EmptyScan));
    assert_eq!(r.first_from_sensor, Pose::identity());
    let err = Odometry::new(OdometryConfig {
        voxel_size_m: -1.0,
        ..OdometryConfig::default()
    })
    .unwrap_err();
    assert_eq!(
        err,
        OdometryError::InvalidConfig {
            field: "voxel_size_m",
            reason: ConfigReason::NotPositive { value: -1.0 }
        }
    );
    assert_eq!(
        err.to_string(),
        "invalid odometry setting: voxel_size_m must be positive, got -1"
    );
}

#[test]
fn each_bad_setting_is_named_with_its_value() {
    let check = |config: OdometryConfig, field: &'static str, reason: ConfigReason| {
        assert_eq!(
            config.validate(),
            Err(OdometryError::InvalidConfig { field, reason })
        );
    };
    let base = OdometryConfig::default;
    check(
        OdometryConfig {
            min_range_m: 120.0,
            max_range_m: 100.0,
            ..base()
        },
        "min_range_m",
        ConfigReason::Relation {
            value: 120.0,
            rule: "below",
            other: "max_range_m",
            other_value: 100.0,
        },
    );
    check(
        OdometryConfig {
            max_range_m: 0.0,
            ..base()
        },
        "max_range_m",
        ConfigReason::NotPositive { value: 0.0 },
    );
    check(
        OdometryConfig {
            source_downsample_factor: 0.0,
            ..base()
        },
        "source_downsample_factor",
        ConfigReason::NotPositive { value: 0.0 },
    );
    check(
        OdometryConfig {
            max_points_per_voxel: 0,
            ..base()
        },
        "max_points_per_voxel",
        ConfigReason::TooSmall { value: 0, min: 1 },
    );
    check(
        OdometryConfig {
            forward_search_m: 60.0,
            ..base()
        },
        "forward_search_m",
        ConfigReason::OutOfRange {
            value: 60.0,
            range: "[0, 50]",
        },
    );
    check(
        OdometryConfig {
            loam_beams: 48,
            ..base()
        },
        "loam_beams",
        ConfigReason::NotOneOf {
            value: 48,
            allowed: &[16, 32, 64],
        },
    );
    check(
        OdometryConfig {
            deskew_passes: 0,
            ..base()
        },
        "deskew_passes",
        ConfigReason::TooSmall { value: 0, min: 1 },
    );
    check(
        OdometryConfig {
            max_iterations: 0,
            ..base()
        },
        "max_iterations",
        ConfigReason::TooSmall { value: 0, min: 1 },
    );
    let infinite_floor = OdometryConfig {
        kernel_floor_m: f64::INFINITY,
        ..base()
    };
    assert_eq!(infinite_floor.validate(), Ok(()), "infinity disables annealing");
}

#[test]
fn metre_scale_steps_as_in_nuscenes_keyframes_are_tracked() {
    // 2 Hz keyframes at 7 m/s: 3.5 m per sweep, slowly curving right; 38 m, under 0.4 % drift.
    let start = Pose::translation(-30.0, 0.5, 0.0);
    let step = Pose::from_parts(
        Translation3::new(3.5, -0.05, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -0.01),
    );
    let worst = drive(no_deskew(OdometryConfig::default()), start, step, 12, 32, 1024);
    assert!(
        worst.0 < 0.15 && worst.1 < 0.3,
        "worst error {:.4} m, {:.4} deg",
        worst.0,
        worst.1
    );
    // Without the forward search, the zero-velocity guess of the second sweep locks onto the
    // ground and the walls: the odometry stands still.
    assert!(first_step_error(no_deskew(OdometryConfig::kiss_icp()), start, step, 32, 1024) > 1.0);
}

#[test]
fn the_loam_feature_variant_tracks_the_curved_sequence() {
    let cfg = no_deskew(OdometryConfig::loam());
    assert_eq!(cfg.residual, Residual::LoamFeatures);
    let worst = drive(cfg, Pose::translation(-10.0, 0.0, 0.0), arc_step(), 12, 64, 1024);
    assert!(
        worst.0 < 0.1 && worst.1 < 0.2,
        "worst error {:.4} m, {:.4} deg",
        worst.0,
        worst.1
    );
}

/// The per-step yaw errors (degrees) of a drive along `start · step^k`. The scans carry no
/// per-point times, and a timestamp `k · stamp_interval_s` where that is given.
fn per_step_yaw_errors_deg(
    start: Pose,
    step: Pose,
    sweeps: usize,
    stamp_interval_s: Option<f64>,
) -> Vec<f64> {
    let cfg = OdometryConfig::default();
    assert!(matches!(cfg.deskew, lidar_odometry::DeskewMode::Auto { .. }));
    let mut odom = Odometry::new(cfg).unwrap();
    let world = street();
    let mut truth = Pose::identity();
    let mut last: Option<Pose> = None;
    let mut errors = Vec::new();
    for k in 0..sweeps {
        let stamp =
            stamp_interval_s.map(|dt| spatial::Timestamp::try_from_secs_f64(10.0 + dt * k as f64).unwrap());
        let sweep = scan(&world, &(start * truth), 32, 1024).with_timestamp(stamp);
        let pose = odom.register(&sweep).first_from_sensor;
        if let Some(prev) = last {
            let est = prev.inverse() * pose;
            errors.push((est.rotation.euler_angles().2 - step.rotation.euler_angles().2).to_degrees());
        }
        last = Some(pose);
        truth *= step;
    }
    errors
}

#[test]
fn keyframes_without_times_are_not_deskewed_with_a_guessed_interval() {
    // 2 Hz keyframes in a left turn: 3.5 m and 1.5° per step, ray-cast without motion
    // distortion and with no time at all, so the time since the last sweep is unknown.
    let start = Pose::translation(-20.0, -3.0, 0.0);
    let yaw = 1.5_f64.to_radians();
    let step = Pose::from_parts(
        Translation3::new(3.5 * (yaw / 2.0).cos(), 3.5 * (yaw / 2.0).sin(), 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    );
    let worst = |e: &[f64]| e.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    let timeless = per_step_yaw_errors_deg(start, step, 10, None);
    assert!(worst(&timeless) < 0.05, "per-step yaw errors {timeless:.3?} deg");
    // What assuming one sweep period (0.1 s) between them did: the whole step smeared over the
    // sweep by the deskew.
    let as_if_10hz = per_step_yaw_errors_deg(start, step, 10, Some(0.1));
    assert!(
        worst(&as_if_10hz) > 0.2,
        "per-step yaw errors {as_if_10hz:.3?} deg"
    );
}

/// A planar drive at 8 m/s whose yaw rate grows at a constant rate (entering a bend), sampled
/// at `t` seconds: the sensor pose in the world of the street (heading and position integrated
/// by the midpoint rule at 1 ms, the same numbers for the scans and the truth).
fn entering_a_bend(t: f64) -> Pose {
    let (speed, rate0, accel) = (8.0_f64, -0.05_f64, 0.12_f64); // m/s, rad/s, rad/s²
    let heading = |s: f64| rate0 * s + 0.5 * accel * s * s;
    let n = (t.abs() / 1e-3).ceil().max(1.0);
    let dt = t / n;
    let (mut x, mut y) = (-30.0, 0.3);
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "a small positive count"
    )]
    for i in 0..n as usize {
        let h = heading((i as f64 + 0.5) * dt);
        x += speed * h.cos() * dt;
        y += speed * h.sin() * dt;
    }
    Pose::from_parts(
        Translation3::new(x, y, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading(t)),
    )
}

/// The RMS per-step yaw error (degrees) of 2 Hz keyframes of [`entering_a_bend`]: motion-distorted
/// 0.1 s sweeps with per-point times, stamped 0.5 s apart. From the third sweep on: the first two
/// are never deskewed (no motion is known for them), the same under either setting.
fn keyframe_yaw_rmse_deg(cfg: OdometryConfig) -> f64 {
    let world = street();
    let mut odom = Odometry::new(cfg).unwrap();
    let (mut last, mut sq, mut n) = (None::<(Pose, Pose)>, 0.0, 0.0);
    for k in 0..9 {
        let t_end = 0.5 * f64::from(k);
        let sweep = distorted_scan(&world, &|tau| entering_a_bend(t_end + tau), 0.1, 32, 1024)
            .with_timestamp(Some(spatial::Timestamp::try_from_secs_f64(10.0 + t_end).unwrap()));
        let est = odom.register(&sweep).first_from_sensor;
        let truth = entering_a_bend(t_end);
        if let Some((e0, g0)) = last.filter(|_| k >= 2) {
            let yaw = |p: Pose| p.rotation.euler_angles().2;
            let err = yaw(e0.inverse() * est) - yaw(g0.inverse() * truth);
            sq += err.to_degrees().powi(2);
            n += 1.0;
        }
        last = Some((est, truth));
    }
    (sq / n).sqrt()
}

#[test]
fn keyframes_are_deskewed_with_their_own_motion() {
    // 2 Hz keyframes entering a bend: the yaw rate grows by 0.06 rad/s per step, so the
    // previous step's motion deskews each sweep with the wrong yaw rate (measured: 0.032° per
    // step with the step's own motion, 0.10° with the previous step's).
    let constant_velocity = keyframe_yaw_rmse_deg(OdometryConfig {
        deskew_passes: 1,
        ..OdometryConfig::default()
    });
    let refined = keyframe_yaw_rmse_deg(OdometryConfig::default());
    assert!(
        refined < 0.4 * constant_velocity && refined < 0.05,
        "per-step yaw RMSE {refined:.4} deg with the step's own motion, {constant_velocity:.4} deg with the previous step's"
    );
}
