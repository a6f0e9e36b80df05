//! Per-sweep odometry time on ray-cast sweeps of the synthetic street (64 × 1024 beams), for the
//! default (point-to-plane) and the KISS-ICP presets. The peer comparison on real scans is
//! `cargo xtask bench odometry --peer kiss-icp`.
#![allow(missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use criterion::{Criterion, criterion_group, criterion_main};
use lidar_odometry::{DeskewMode, Odometry, OdometryConfig};
use spatial::Pose;

fn bench(c: &mut Criterion) {
    let world = common::street();
    let sweeps: Vec<_> = (0..12)
        .map(|i| {
            common::scan(
                &world,
                &Pose::translation(-20.0 + f64::from(i), 0.2, 0.0),
                64,
                1024,
            )
        })
        .collect();
    let mut group = c.benchmark_group("odometry_sweep_64x1024");
    group.sample_size(10);
    for (name, cfg) in [
        ("point_to_plane", OdometryConfig::point_to_plane()),
        ("kiss_icp", OdometryConfig::kiss_icp()),
    ] {
        let cfg = OdometryConfig {
            deskew: DeskewMode::Off,
            ..cfg
        };
        // Warm the map with the first ten sweeps; time the next two.
        group.bench_function(name, |b| {
            b.iter_batched(
                || {
                    let mut odom = Odometry::new(cfg.clone()).expect("valid preset");
                    sweeps[..10].iter().for_each(|s| {
                        odom.register(s);
                    });
                    odom
                },
                |mut odom| {
                    odom.register(&sweeps[10]);
                    odom.register(&sweeps[11])
                },
                criterion::BatchSize::LargeInput,
            );
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
