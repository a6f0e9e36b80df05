//! Closed-form checks of the Ackermann and PID labellers on generated trajectories.
#![allow(missing_docs, clippy::unwrap_used)]
#![expect(clippy::cast_possible_wrap, reason = "timestamps from small frame indices")]

use ackermann_geometry::{
    AckermannConfig, AimPoint, ConfigReason, CurvatureForm, Estimator, Label, LabelError, LabelStatus,
    PidConfig, VehicleParams, ackermann_labels, arc_motion, kinematics, pid_labels,
};
use approx::assert_relative_eq;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use spatial::{AxisConvention, Pose, Timestamp, Trajectory};

const ALL: [AxisConvention; 3] = [
    AxisConvention::Ssil,
    AxisConvention::Iso8855,
    AxisConvention::KittiCamera,
];

/// A start pose (SSIL axes) far from the origin with an arbitrary heading and a slight tilt.
fn far_start() -> Pose {
    Pose::from_parts(
        Translation3::new(580.0, -320.0, 42.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 2.5),
    )
}

/// `n` frames at 10 Hz of a rear axle driving `step_m` per frame on an arc of curvature `kappa`,
/// observed by a sensor at `rear_from_sensor`, expressed in `axes` (world and sensor).
fn arc_trajectory(
    kappa: f64,
    step_m: f64,
    n: usize,
    rear_from_sensor: Pose,
    axes: AxisConvention,
) -> Trajectory {
    let to_axes = AxisConvention::Ssil.to_from_pose(axes);
    let poses = (0..n)
        .map(|i| {
            let world_from_sensor = far_start() * arc_motion(kappa, step_m * i as f64) * rear_from_sensor;
            to_axes * world_from_sensor * to_axes.inverse()
        })
        .collect();
    let stamps = (0..n)
        .map(|i| Timestamp::from_nanos(i as i64 * 100_000_000))
        .collect();
    Trajectory::new(poses, Some(stamps)).unwrap()
}

fn lidar_mount() -> Pose {
    // 1.2 m ahead of the rear axle, 1.8 m up, centred.
    Pose::translation(0.0, 1.2, 1.8)
}

fn valid(labels: &[Label]) -> impl Iterator<Item = &Label> {
    labels.iter().filter(|l| l.status.is_valid())
}

#[test]
fn arcs_of_known_radius_in_every_frame_far_from_the_origin() {
    let q7 = VehicleParams::audi_q7_etron();
    for axes in ALL {
        for radius_m in [20.0, -20.0, 7.5, -7.5, 150.0] {
            let kappa = 1.0 / radius_m;
            let traj = arc_trajectory(kappa, 1.0, 30, lidar_mount(), axes);
            for k in [1, 2, 4, 8] {
                let cfg = AckermannConfig {
                    k,
                    ..AckermannConfig::default()
                };
                let labels = ackermann_labels(&traj, axes, &q7, &cfg).unwrap();
                assert_eq!(labels.len(), 30);
                for l in &labels[..k] {
                    assert_eq!(l.status, LabelStatus::NoPredecessor { k });
                    assert_eq!(l.steering_wheel_angle_rad, None);
                }
                let expected_delta = (q7.wheelbase_m * kappa).atan();
                // The sensor rides on the radius sqrt(R² + a²) at the rear axle's 10 m/s · that / R.
                let expected_speed = 10.0 * (radius_m * radius_m + 1.2 * 1.2).sqrt() / radius_m.abs();
                assert_eq!(valid(&labels).count(), 30 - k, "{axes:?} r={radius_m} k={k}");
                for l in valid(&labels) {
                    assert_relative_eq!(l.curvature_per_m.unwrap(), kappa, max_relative = 1e-8);
                    assert_relative_eq!(l.wheel_angle_rad.unwrap(), expected_delta, max_relative = 1e-8);
                    assert_relative_eq!(
                        l.steering_wheel_angle_rad.unwrap(),
                        15.8 * expected_delta,
                        max_relative = 1e-8
                    );
                    assert_relative_eq!(l.speed_mps.unwrap(), expected_speed, max_relative = 1e-8);
                    // Right turns (positive radius) give positive labels.
                    assert_eq!(l.steering_wheel_angle_rad.unwrap() > 0.0, radius_m > 0.0);
                }
            }
        }
    }
}

#[test]
fn lateral_sensor_offset_is_corrected_by_the_mid_heading_form_only() {
    let zoe = VehicleParams::renault_zoe();
    let kappa = 1.0 / 12.0;
    let mount = Pose::translation(0.6, 1.5, 1.8);
    let traj = arc_trajectory(kappa, 1.5, 10, mount, AxisConvention::Ssil);
    let exact = AckermannConfig {
        sensor_offset_right_m: 0.6,
        ..AckermannConfig::default()
    };
    for l in valid(&ackermann_labels(&traj, AxisConvention::Ssil, &zoe, &exact).unwrap()) {
        assert_relative_eq!(l.curvature_per_m.unwrap(), kappa, max_relative = 1e-9);
    }
    // Ignoring the offset reads the sensor's own radius R - b: biased by b/R = 5 %.
    let naive = AckermannConfig::default();
    for l in valid(&ackermann_labels(&traj, AxisConvention::Ssil, &zoe, &naive).unwrap()) {
        assert_relative_eq!(
            l.curvature_per_m.unwrap(),
            1.0 / (12.0 - 0.6),
            max_relative = 1e-9
        );
    }
    // The end-heading form (methods.md §0.2) is biased by the forward lever arm as well.
    let end = AckermannConfig {
        curvature_form: CurvatureForm::EndHeading,
        ..AckermannConfig::default()
    };
    let l = &ackermann_labels(&traj, AxisConvention::Ssil, &zoe, &end).unwrap()[5];
    assert!((l.curvature_per_m.unwrap() - kappa).abs() > 1e-4);
}

#[test]
fn straight_lines_give_zero_and_stops_give_invalid_labels() {
    let model3 = VehicleParams::tesla_model3_carla();
    let mut poses: Vec<Pose> = (0..10)
        .map(|i| far_start() * Pose::translation(0.0, f64::from(i), 0.0))
        .collect();
    // A stop: three identical poses, then a creep of 2 cm.
    let last = *poses.last().unwrap();
    poses.extend([last, last, last * Pose::translation(0.0, 0.02, 0.0)]);
    let traj = Trajectory::new(poses, None).unwrap();
    let labels = ackermann_labels(&traj, AxisConvention::Ssil, &model3, &AckermannConfig::default()).unwrap();
    for l in &labels[1..10] {
        assert_eq!(l.status, LabelStatus::Valid);
        assert!(l.curvature_per_m.unwrap().abs() < 1e-12);
        assert_eq!(l.speed_mps, None, "no times, no speed");
    }
    for l in &labels[10..] {
        assert!(
            matches!(l.status, LabelStatus::Stationary { .. }),
            "{:?}",
            l.status
        );
        assert!(!l.status.is_valid());
        assert_eq!(l.wheel_angle_rad, None);
        assert!(!l.status.to_string().is_empty());
    }
    // Straight in SSIL axes with exact poses: exactly zero.
    let exact = Trajectory::new(vec![Pose::identity(), Pose::translation(0.0, 1.0, 0.0)], None).unwrap();
    let l = &ackermann_labels(&exact, AxisConvention::Ssil, &model3, &AckermannConfig::default()).unwrap()[1];
    assert_eq!(l.curvature_per_m, Some(0.0));
}

#[test]
fn sideways_and_too_tight_motion_are_flagged() {
    let q7 = VehicleParams::audi_q7_etron();
    let traj = Trajectory::new(vec![Pose::identity(), Pose::translation(1.0, 0.1, 0.0)], None).unwrap();
    let l = &ackermann_labels(&traj, AxisConvention::Ssil, &q7, &AckermannConfig::default()).unwrap()[1];
    assert!(matches!(l.status, LabelStatus::Sideways { .. }));
    // A 2 m radius is shorter than the wheelbase: clamped, flagged, still finite.
    let tight = arc_trajectory(0.5, 1.0, 3, Pose::identity(), AxisConvention::Ssil);
    let l = &ackermann_labels(&tight, AxisConvention::Ssil, &q7, &AckermannConfig::default()).unwrap()[1];
    assert!(matches!(l.status, LabelStatus::Clamped { .. }), "{:?}", l.status);
    assert!(l.status.is_valid());
    assert_relative_eq!(
        l.wheel_angle_rad.unwrap(),
        std::f64::consts::FRAC_PI_4,
        epsilon = 1e-12
    );
    assert!(l.status.to_string().starts_with("clamped"));
}

/// SplitMix64: a deterministic, seedable noise source for the tests.
struct SplitMix(u64);
impl SplitMix {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

#[test]
fn noisy_poses_give_bounded_label_error() {
    let q7 = VehicleParams::audi_q7_etron();
    let kappa = 1.0 / 20.0;
    let clean = arc_trajectory(kappa, 1.0, 200, Pose::identity(), AxisConvention::Ssil);
    let (max_t, max_yaw) = (0.005, 0.005f64.to_radians());
    let mut rng = SplitMix(7);
    let noisy: Vec<Pose> = clean
        .poses()
        .iter()
        .map(|p| {
            let n = Pose::from_parts(
                Translation3::new(max_t * rng.uniform(), max_t * rng.uniform(), 0.0),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), max_yaw * rng.uniform()),
            );
            p * n
        })
        .collect();
    let noisy = Trajectory::new(noisy, clean.timestamps().map(<[_]>::to_vec)).unwrap();
    let labels = ackermann_labels(&noisy, AxisConvention::Ssil, &q7, &AckermannConfig::default()).unwrap();
    // First-order bound for a 1 m step: |Δκ| ≤ |Δθ| + |κ| (|Δt| + |Δθ|/2), with Δθ ≤ 2·max_yaw
    // and |Δt| ≤ 2·√2·max_t, plus 50 % for second-order terms.
    let d_theta = 2.0 * max_yaw;
    let bound = 1.5 * (d_theta + kappa * (2.0 * 2f64.sqrt() * max_t + d_theta / 2.0));
    let mut worst: f64 = 0.0;
    for l in valid(&labels) {
        worst = worst.max((l.curvature_per_m.unwrap() - kappa).abs());
    }
    assert_eq!(valid(&labels).count(), 199);
    assert!(worst < bound, "worst {worst} ≥ bound {bound}");
    assert!(worst > 0.0);
}

#[test]
fn kinematics_of_constant_acceleration_are_exact() {
    // s = v0 t + a t²/2 along a straight line, v0 = 2 m/s, a = 1.5 m/s², 10 Hz.
    let (v0, a) = (2.0, 1.5);
    let n = 20;
    let poses = (0..n)
        .map(|i| {
            let t = f64::from(i) * 0.1;
            far_start() * Pose::translation(0.0, v0 * t + 0.5 * a * t * t, 0.0)
        })
        .collect();
    let stamps = (0..n)
        .map(|i| Timestamp::from_nanos(i64::from(i) * 100_000_000))
        .collect();
    let traj = Trajectory::new(poses, Some(stamps)).unwrap();
    for k in [1, 2] {
        let kin = kinematics(&traj, AxisConvention::Ssil, k).unwrap();
        for (i, kv) in kin.iter().enumerate() {
            let mid = (i as f64 - k as f64 / 2.0) * 0.1;
            match kv.speed_mps {
                Some(v) => assert_relative_eq!(v, v0 + a * mid, epsilon = 1e-9),
                None => assert!(i < k),
            }
            match kv.accel_mps2 {
                Some(acc) => assert_relative_eq!(acc, a, epsilon = 1e-6),
                None => assert!(i < 2 * k),
            }
        }
    }
    assert_eq!(
        kinematics(&traj, AxisConvention::Ssil, 0).unwrap_err(),
        LabelError::InvalidConfig {
            field: "k",
            reason: ConfigReason::TooSmall { value: 0, min: 1 }
        }
    );
}

#[test]
fn pid_baseline_on_a_hand_computed_lane_shift() {
    // Straight along +Y in SSIL axes, then shifted 1 m to the right from frame 4 on.
    let xs = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];
    let poses = xs
        .iter()
        .enumerate()
        .map(|(i, &x)| Pose::translation(x, i as f64, 0.0))
        .collect();
    let traj = Trajectory::new(poses, None).unwrap();
    let q7 = VehicleParams::audi_q7_etron();
    let labels = pid_labels(&traj, AxisConvention::Ssil, &q7, &PidConfig::default()).unwrap();
    // Frame 0 aims at (1, 4) (the first pose farther than 3.5 m); frame 1 at (1, 5).
    let e = 1f64.atan2(4.0).to_degrees() / 90.0;
    let u0 = e * (1.25 + 0.75 / 20.0 + 0.3);
    let u1 = e * (1.25 + 0.75 * 2.0 / 20.0);
    assert_relative_eq!(
        labels[0].wheel_angle_rad.unwrap(),
        u0 * 35f64.to_radians(),
        epsilon = 1e-12
    );
    assert_relative_eq!(
        labels[1].wheel_angle_rad.unwrap(),
        u1 * 35f64.to_radians(),
        epsilon = 1e-12
    );
    assert_relative_eq!(
        labels[1].steering_wheel_angle_rad.unwrap(),
        15.8 * labels[1].wheel_angle_rad.unwrap()
    );
    assert!(labels[0].wheel_angle_rad.unwrap() > 0.0, "the path moves right");
    // The last frames have nothing 3.5 m ahead.
    assert_eq!(labels[9].status, LabelStatus::NoAimPoint);
    assert_eq!(labels[5].status, LabelStatus::Valid);
    assert_eq!(labels[6].status, LabelStatus::NoAimPoint);
    // The same drive in KITTI camera axes gives the same labels.
    let kitti = traj.convert_axes(AxisConvention::Ssil, AxisConvention::KittiCamera);
    let again = pid_labels(&kitti, AxisConvention::KittiCamera, &q7, &PidConfig::default()).unwrap();
    for (a, b) in labels.iter().zip(&again) {
        assert_eq!(a.status, b.status);
        if let (Some(x), Some(y)) = (a.wheel_angle_rad, b.wheel_angle_rad) {
            assert_relative_eq!(x, y, epsilon = 1e-12);
        }
    }
    let horizon = PidConfig {
        aim: AimPoint::Horizon {
            near_s: 0.5,
            far_s: 1.0,
        },
        ..PidConfig::default()
    };
    assert_eq!(
        pid_labels(&traj, AxisConvention::Ssil, &q7, &horizon).unwrap_err(),
        LabelError::InvalidConfig {
            field: "aim.near_s",
            reason: ConfigReason::NeedsTimes { value: 0.5 }
        },
        "needs times"
    );
    let backwards = PidConfig {
        aim: AimPoint::Horizon {
            near_s: 1.0,
            far_s: 0.5,
        },
        ..PidConfig::default()
    };
    assert_eq!(
        pid_labels(&traj, AxisConvention::Ssil, &q7, &backwards)
            .unwrap_err()
            .to_string(),
        "invalid labeller setting: aim.far_s must be at least aim.near_s (1), got 0.5"
    );
    let narrow = PidConfig {
        window: 1,
        ..PidConfig::default()
    };
    assert_eq!(
        pid_labels(&traj, AxisConvention::Ssil, &q7, &narrow).unwrap_err(),
        LabelError::InvalidConfig {
            field: "window",
            reason: ConfigReason::TooSmall { value: 1, min: 2 }
        }
    );
}

#[test]
fn bad_settings_are_errors() {
    let traj = arc_trajectory(0.05, 1.0, 3, Pose::identity(), AxisConvention::Ssil);
    let q7 = VehicleParams::audi_q7_etron();
    let k0 = AckermannConfig {
        k: 0,
        ..AckermannConfig::default()
    };
    let err = ackermann_labels(&traj, AxisConvention::Ssil, &q7, &k0).unwrap_err();
    assert_eq!(
        err,
        LabelError::InvalidConfig {
            field: "k",
            reason: ConfigReason::TooSmall { value: 0, min: 1 }
        }
    );
    assert_eq!(
        err.to_string(),
        "invalid labeller setting: k must be at least 1, got 0"
    );
    let mut bad_vehicle = q7.clone();
    bad_vehicle.wheelbase_m = -1.0;
    assert_eq!(
        ackermann_labels(
            &traj,
            AxisConvention::Ssil,
            &bad_vehicle,
            &AckermannConfig::default()
        )
        .unwrap_err(),
        LabelError::InvalidVehicle {
            field: "wheelbase_m",
            reason: ConfigReason::NotPositive { value: -1.0 }
        }
    );
}

#[test]
fn presets_match_datasets_vehicles_toml() {
    #[derive(serde::Deserialize)]
    struct Entry {
        wheelbase_m: f64,
        steering_ratio: f64,
        max_wheel_angle_deg: f64,
    }
    let text = include_str!("../../../datasets/vehicles.toml");
    let table: std::collections::BTreeMap<String, Entry> = toml::from_str(text).unwrap();
    assert_eq!(table.len(), VehicleParams::PRESETS.len());
    for name in VehicleParams::PRESETS {
        let v = VehicleParams::preset(name).unwrap();
        let e = &table[name];
        assert_eq!(v.wheelbase_m, e.wheelbase_m, "{name}");
        assert_eq!(v.steering_ratio, e.steering_ratio, "{name}");
        assert_relative_eq!(
            v.max_wheel_angle_rad.to_degrees(),
            e.max_wheel_angle_deg,
            epsilon = 1e-9
        );
    }
}

proptest! {
    /// steering → arc → steering, for any wheel angle, start pose, step and frame convention.
    #[test]
    fn steering_arc_steering_round_trip(
        delta in -0.6f64..0.6,
        step_m in 0.3f64..5.0,
        x in -1e4f64..1e4, y in -1e4f64..1e4, yaw in -3.1f64..3.1,
        axes_index in 0usize..3,
    ) {
        let q7 = VehicleParams::audi_q7_etron();
        let kappa = delta.tan() / q7.wheelbase_m;
        let start = Pose::from_parts(Translation3::new(x, y, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw));
        let axes = ALL[axes_index];
        let to_axes = AxisConvention::Ssil.to_from_pose(axes);
        let poses = [start, start * arc_motion(kappa, step_m)].map(|p| to_axes * p * to_axes.inverse());
        let traj = Trajectory::new(poses.to_vec(), None).unwrap();
        let l = &ackermann_labels(&traj, axes, &q7, &AckermannConfig::default()).unwrap()[1];
        prop_assert_eq!(l.status, LabelStatus::Valid);
        prop_assert!((l.wheel_angle_rad.unwrap() - delta).abs() < 1e-7);
        prop_assert!((l.steering_wheel_angle_rad.unwrap() - 15.8 * delta).abs() < 2e-6);
    }
}

/// `n` frames at 10 Hz of a rear axle driving `step_m` per frame: straight for `straight`
/// frames, then on an arc of curvature `kappa` (sensor at `lidar_mount`, SSIL axes).
fn straight_then_arc(kappa: f64, step_m: f64, straight: usize, n: usize) -> Trajectory {
    let entry = far_start() * arc_motion(0.0, step_m * straight as f64);
    let poses = (0..n)
        .map(|i| {
            let rear = if i <= straight {
                far_start() * arc_motion(0.0, step_m * i as f64)
            } else {
                entry * arc_motion(kappa, step_m * (i - straight) as f64)
            };
            rear * lidar_mount()
        })
        .collect();
    let stamps = (0..n)
        .map(|i| Timestamp::from_nanos(i as i64 * 100_000_000))
        .collect();
    Trajectory::new(poses, Some(stamps)).unwrap()
}

fn with(estimator: Estimator, k: usize, lag_s: f64) -> AckermannConfig {
    AckermannConfig {
        k,
        estimator,
        lag_s,
        ..AckermannConfig::default()
    }
}

#[test]
fn every_estimator_is_exact_on_an_arc_with_or_without_a_lag() {
    let q7 = VehicleParams::audi_q7_etron();
    for radius_m in [15.0, -40.0] {
        let kappa = 1.0 / radius_m;
        let traj = arc_trajectory(kappa, 0.8, 40, lidar_mount(), AxisConvention::Iso8855);
        for estimator in Estimator::ALL {
            for k in [1, 2, 4] {
                for (lag_s, lag_frames) in [(0.0, 0), (0.2, 2), (0.31, 3)] {
                    let labels =
                        ackermann_labels(&traj, AxisConvention::Iso8855, &q7, &with(estimator, k, lag_s))
                            .unwrap();
                    let (before, after) = match estimator {
                        Estimator::Backward => (k, 0),
                        Estimator::Centred => (k, k),
                        Estimator::Forward => (0, k),
                    };
                    for l in &labels {
                        let anchor = l.frame + lag_frames;
                        let expected = if anchor + after >= 40 {
                            LabelStatus::NoSuccessor { k }
                        } else if anchor < before {
                            LabelStatus::NoPredecessor { k }
                        } else {
                            LabelStatus::Valid
                        };
                        assert_eq!(
                            l.status, expected,
                            "{estimator:?} k={k} lag={lag_s} frame {}",
                            l.frame
                        );
                    }
                    assert!(valid(&labels).count() >= 40 - (before + after + lag_frames));
                    for l in valid(&labels) {
                        assert_relative_eq!(l.curvature_per_m.unwrap(), kappa, max_relative = 1e-8);
                        assert_relative_eq!(
                            l.speed_mps.unwrap().abs(),
                            8.0 * (radius_m * radius_m + 1.44f64).sqrt() / radius_m.abs(),
                            max_relative = 1e-8
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn on_an_arc_entered_from_a_straight_forward_leads_backward_by_k_frames() {
    let q7 = VehicleParams::audi_q7_etron();
    let traj = straight_then_arc(1.0 / 18.0, 1.0, 15, 40);
    let label = |estimator, k, lag_s| {
        ackermann_labels(&traj, AxisConvention::Ssil, &q7, &with(estimator, k, lag_s))
            .unwrap()
            .into_iter()
            .map(|l| l.steering_wheel_angle_rad)
            .collect::<Vec<_>>()
    };
    for k in [1, 2, 4] {
        let backward = label(Estimator::Backward, k, 0.0);
        let forward = label(Estimator::Forward, k, 0.0);
        let centred = label(Estimator::Centred, k, 0.0);
        let backward_2k = label(Estimator::Backward, 2 * k, 0.0);
        for i in 0..40 - k {
            assert_eq!(forward[i], backward[i + k], "k={k} frame {i}");
        }
        for i in k..40 - k {
            assert_eq!(centred[i], backward_2k[i + k], "k={k} frame {i}");
        }
        // The backward label only starts turning once the arc is under way: at the entry frame
        // it still reads straight, where the forward label already turns.
        assert_relative_eq!(backward[15].unwrap(), 0.0, epsilon = 1e-9);
        assert!(forward[15].unwrap() > 0.1, "{:?}", forward[15]);
        // A lag of m frame periods is the same label m frames on.
        let lagged = label(Estimator::Forward, k, 0.3);
        for i in 0..40 - k - 3 {
            assert_eq!(lagged[i], forward[i + 3], "k={k} frame {i}");
        }
    }
}

#[test]
fn a_lag_needs_times_and_must_not_be_negative() {
    let q7 = VehicleParams::audi_q7_etron();
    let traj = arc_trajectory(0.05, 1.0, 10, lidar_mount(), AxisConvention::Ssil);
    let untimed = Trajectory::new(traj.poses().to_vec(), None).unwrap();
    let err = ackermann_labels(
        &untimed,
        AxisConvention::Ssil,
        &q7,
        &with(Estimator::Forward, 1, 0.2),
    )
    .unwrap_err();
    assert_eq!(
        err,
        LabelError::InvalidConfig {
            field: "lag_s",
            reason: ConfigReason::NeedsTimes { value: 0.2 }
        }
    );
    assert_eq!(
        err.to_string(),
        "invalid labeller setting: lag_s = 0.2 needs a trajectory with times"
    );
    assert!(
        ackermann_labels(
            &untimed,
            AxisConvention::Ssil,
            &q7,
            &with(Estimator::Forward, 1, 0.0)
        )
        .is_ok()
    );
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        let err = ackermann_labels(
            &traj,
            AxisConvention::Ssil,
            &q7,
            &with(Estimator::Backward, 1, bad),
        )
        .unwrap_err();
        assert!(
            matches!(
                err,
                LabelError::InvalidConfig {
                    field: "lag_s",
                    reason: ConfigReason::OutOfRange { value, range: "[0, ∞)" },
                } if value.to_bits() == bad.to_bits()
            ),
            "{err:?}"
        );
    }
}
