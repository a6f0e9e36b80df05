//! Simulation steps per second on the held-out town: the full step (physics, a 32 × 1024
//! LiDAR sweep, the 256 × 64 camera), LiDAR only, camera only and physics only. rayon uses all
//! cores (set `RAYON_NUM_THREADS` to pin it).

#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use driving_sim::{CameraConfig, LidarConfig, SimConfig, Simulation, TownSpec, World};

fn bench_steps(c: &mut Criterion) {
    let spec = TownSpec::builtin("town10").expect("builtin town");
    let world = World::new(&spec, 1).expect("world");
    let route = world.sample_route(0, 800.0, 3000.0).expect("route");
    let full = SimConfig {
        lidar: Some(LidarConfig::hdl32e().with_columns(1024)),
        camera: Some(CameraConfig::front_256x64()),
        ..SimConfig::default_q7()
    };
    let cases = [
        ("full_step_lidar32x1024_camera256x64", full.clone()),
        (
            "lidar_only_32x1024",
            SimConfig {
                camera: None,
                ..full.clone()
            },
        ),
        (
            "camera_only_256x64",
            SimConfig {
                lidar: None,
                ..full.clone()
            },
        ),
        ("physics_only", full.clone().without_sensors()),
    ];
    let mut group = c.benchmark_group("simulation_step");
    group.sample_size(30);
    for (name, config) in cases {
        let mut sim = Simulation::new(&world, route.clone(), config.clone()).expect("simulation");
        // Drive off the start first so the measured frames are in motion.
        for _ in 0..30 {
            let _ = sim.step().expect("step");
        }
        group.bench_function(name, |b| {
            b.iter(|| {
                if sim.is_finished() {
                    sim = Simulation::new(&world, route.clone(), config.clone()).expect("simulation");
                }
                black_box(sim.step().expect("step"))
            });
        });
    }
    group.finish();
}

criterion_group!(benches, bench_steps);
criterion_main!(benches);
