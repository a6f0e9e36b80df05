//! End-to-end checks of the public API: determinism, frame conventions, the expert's scores on
//! the held-out town, and closed-loop scoring of a policy.

use driving_sim::{
    CameraConfig, InfractionKind, Leaderboard, LidarConfig, RouteStatus, SimConfig, Simulation, Split,
    TownSpec, World, drive, drive_expert,
};
use nalgebra::Vector3;
use spatial::AxisConvention;

fn test_town() -> World {
    let spec = TownSpec::builtin_split(Split::Test)
        .expect("test split")
        .remove(0);
    World::new(&spec, 11).expect("world")
}

#[test]
fn same_seed_gives_identical_frames_and_another_seed_does_not() {
    let spec = TownSpec::builtin("town03").expect("spec");
    let run = |seed: u64| {
        let world = World::new(&spec, seed).expect("world");
        let route = world.sample_route(0, 150.0, 400.0).expect("route");
        // Smaller sensors than the default keep the debug build fast; determinism does not
        // depend on the resolution.
        let mut config = SimConfig::default_q7();
        config.lidar = Some(LidarConfig::hdl32e().with_columns(256));
        config.camera = Some(CameraConfig::front_4_to_1(128));
        let mut sim = Simulation::new(&world, route, config).expect("sim");
        (0..3)
            .map(|_| sim.step().expect("step").expect("frame"))
            .collect::<Vec<_>>()
    };
    let a = run(5);
    let b = run(5);
    assert_eq!(a, b);
    let c = run(6);
    assert_ne!(a[2].frame.lidar, c[2].frame.lidar);
    assert_ne!(a[2].frame.camera, c[2].frame.camera);
}

#[test]
fn frames_carry_sensors_in_the_documented_frames() {
    let world = test_town();
    let route = world.sample_route(1, 150.0, 400.0).expect("route");
    let start = route.points()[0];
    let mut sim = Simulation::new(&world, route, SimConfig::default_q7()).expect("sim");
    let mut last_t = None;
    for i in 0..3 {
        let rec = sim.step().expect("step").expect("frame");
        let f = &rec.frame;
        assert_eq!(f.timestamp.as_nanos(), i * 100_000_000);
        if let Some(t) = last_t {
            assert!(f.timestamp > t);
        }
        last_t = Some(f.timestamp);
        let scan = f.lidar.as_ref().expect("lidar");
        assert_eq!(scan.axes(), AxisConvention::Iso8855);
        assert_eq!(scan.timestamp(), Some(f.timestamp));
        assert!(scan.len() > 12_000, "only {} points", scan.len());
        assert!(scan.ring().expect("ring").iter().all(|&r| r < 32));
        let cam = f.camera.as_ref().expect("camera");
        assert_eq!(cam.image.dimensions(), (256, 64));
        assert_eq!(cam.timestamp, f.timestamp);
        let vfl = f.vehicle_from_lidar.expect("extrinsic");
        // The sensor's x (forward) is the vehicle's Y (forward) in SSIL axes.
        assert!((vfl.rotation * Vector3::x() - Vector3::y()).norm() < 1e-12);
        let wfv = f.world_from_vehicle.expect("pose");
        if i == 0 {
            // SSIL vehicle axes: Y forward along the route's start heading.
            let fwd = wfv.rotation * Vector3::y();
            let heading = fwd.y.atan2(fwd.x);
            assert!((heading - start.heading_rad).abs() < 0.02);
            assert!((wfv.translation.x - start.position_m[0]).abs() < 1e-9);
            assert_eq!(f.speed_mps, Some(0.0));
        }
        assert!(f.instruction.is_some() && f.steering_wheel_angle_rad.is_some());
        assert!(rec.expert.steering_wheel_angle_rad.is_finite());
    }
}

#[test]
fn the_expert_completes_a_short_test_town_route() {
    let world = test_town();
    let route = world.sample_route(2, 250.0, 400.0).expect("route");
    let score = drive_expert(&world, &route, &SimConfig::default_q7().without_sensors()).expect("drive");
    assert_eq!(score.status, RouteStatus::Completed, "{score:?}");
    assert!(
        score.route_completion_pct >= 95.0,
        "RC {}",
        score.route_completion_pct
    );
    assert!(
        score.driving_score_pct >= 90.0,
        "DS {} ({:?})",
        score.driving_score_pct,
        score.infractions
    );
}

#[test]
fn a_policy_that_ignores_the_road_scores_badly_and_the_formulas_hold() {
    let world = test_town();
    let route = world.sample_route(3, 200.0, 400.0).expect("route");
    let mut config = SimConfig::default_q7().without_sensors();
    config.criteria.blocked_time_s = 10.0;
    // Drives straight ahead whatever the road does.
    let mut straight = |_: &dataset::Frame| 0.0;
    let bad = drive(&world, &route, &mut straight, &config).expect("drive");
    let good = drive_expert(&world, &route, &config).expect("drive");
    assert!(bad.driving_score_pct < good.driving_score_pct);
    assert!(
        bad.count(InfractionKind::RouteDeviation)
            + bad.count(InfractionKind::AgentBlocked)
            + bad.count(InfractionKind::RouteTimeout)
            <= 1
    );
    let p: f64 = bad
        .infractions
        .iter()
        .map(driving_sim::Infraction::coefficient)
        .product();
    assert!((bad.infraction_penalty - p).abs() < 1e-12);
    assert!((bad.driving_score_pct - (bad.route_completion_pct * p).max(0.0)).abs() < 1e-9);
    let board = Leaderboard::from_routes(&[bad.clone(), good.clone()]);
    assert!((board.driving_score_pct - (bad.driving_score_pct + good.driving_score_pct) / 2.0).abs() < 1e-9);
}
