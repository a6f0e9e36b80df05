//! Simulation steps per second on the held-out town: the full step recorded as MCAP the way
//! `ssil simulate` records it (physics, a 32 × 1024 LiDAR sweep, the 256 × 64 camera; CDR
//! encoding, PNG and zstd chunks on the writing thread, into memory), the same step unrecorded, LiDAR only, camera only
//! and physics only. rayon uses all cores (set `RAYON_NUM_THREADS` to pin it).

#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use dataset_mcap::{BackgroundWriter, BagWriter, ExpertLabel, WriterConfig};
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
    record_steps(&mut group, &world, &route, &full);
    group.finish();
}

/// The expert's label of a simulated frame, as `ssil simulate` records it.
fn label_of(rec: &driving_sim::Record) -> ExpertLabel {
    ExpertLabel {
        steering_wheel_angle_rad: rec.expert.steering_wheel_angle_rad,
        wheel_angle_rad: rec.expert.wheel_angle_rad,
    }
}

/// The target: a full step including its MCAP recording (and, printed once, the bag
/// size per frame, so a change of compression shows its cost in bytes too). The bag is restarted every
/// 200 frames so memory stays bounded (restarts are part of the measured time, as file
/// rotation would be).
#[allow(clippy::print_stderr)] // the bag size is for the reader of the bench output
fn record_steps(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    world: &World,
    route: &driving_sim::Route,
    config: &SimConfig,
) {
    let new_writer =
        || BagWriter::new(std::io::Cursor::new(Vec::new()), WriterConfig::default()).expect("writer");
    let mut sim = Simulation::new(world, route.clone(), config.clone()).expect("simulation");
    for _ in 0..30 {
        let _ = sim.step().expect("step");
    }
    // The recording alone: 50 simulated frames written into a fresh bag per pass.
    let records: Vec<_> = (0..50).map_while(|_| sim.step().expect("step")).collect();
    let mut sizing = new_writer();
    for rec in &records {
        let label = label_of(rec);
        sizing.write_frame(&rec.frame, Some(&label)).expect("frame");
    }
    let bytes = sizing.finish().expect("finish").into_inner().len();
    eprintln!(
        "recorded bag: {} frames, {:.0} KiB per frame",
        records.len(),
        bytes as f64 / records.len() as f64 / 1024.0
    );
    group.bench_function("mcap_recording_only", |b| {
        let mut writer = new_writer();
        let mut i = 0;
        b.iter(|| {
            if i == records.len() {
                black_box(
                    std::mem::replace(&mut writer, new_writer())
                        .finish()
                        .expect("finish"),
                );
                i = 0;
            }
            let rec = &records[i];
            let label = label_of(rec);
            writer.write_frame(&rec.frame, Some(&label)).expect("frame");
            i += 1;
        });
    });
    // As `ssil simulate` records: the frame moves to a writing thread.
    let new_background =
        || BackgroundWriter::new(std::io::Cursor::new(Vec::new()), WriterConfig::default()).expect("writer");
    let mut writer = new_background();
    let mut frames = 0;
    group.bench_function("full_step_recorded_as_mcap", |b| {
        b.iter(|| {
            if sim.is_finished() {
                sim = Simulation::new(world, route.clone(), config.clone()).expect("simulation");
            }
            if frames == 200 {
                black_box(
                    std::mem::replace(&mut writer, new_background())
                        .finish()
                        .expect("finish"),
                );
                frames = 0;
            }
            if let Some(rec) = sim.step().expect("step") {
                let label = label_of(&rec);
                writer.write_frame(rec.frame, Some(label)).expect("frame");
                frames += 1;
            }
        });
    });
}

criterion_group!(benches, bench_steps);
criterion_main!(benches);
