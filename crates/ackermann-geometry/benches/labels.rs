//! Labels per second on a 100 000-pose trajectory (a slalom of arcs), Ackermann and PID.
#![allow(missing_docs)]
#![expect(clippy::cast_possible_wrap, reason = "timestamps from small frame indices")]

use std::hint::black_box;

use ackermann_geometry::{
    AckermannConfig, PidConfig, VehicleParams, ackermann_labels, arc_motion, pid_labels,
};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use spatial::{AxisConvention, Pose, Timestamp, Trajectory};

fn slalom(n: usize) -> Trajectory {
    let mut poses = Vec::with_capacity(n);
    let mut world_from_sensor = Pose::translation(512.0, -2048.0, 3.0);
    for i in 0..n {
        poses.push(world_from_sensor);
        let kappa = 0.05 * ((i as f64) * 0.01).sin();
        world_from_sensor *= arc_motion(kappa, 1.0);
    }
    let stamps = (0..n)
        .map(|i| Timestamp::from_nanos(i as i64 * 100_000_000))
        .collect();
    Trajectory::new(poses, Some(stamps)).expect("finite, increasing")
}

fn bench(c: &mut Criterion) {
    let traj = slalom(100_000);
    let q7 = VehicleParams::audi_q7_etron();
    let mut group = c.benchmark_group("labels_100k");
    group.throughput(Throughput::Elements(traj.len() as u64));
    group.sample_size(20);
    group.bench_function("ackermann_k1", |b| {
        let cfg = AckermannConfig::default();
        b.iter(|| ackermann_labels(black_box(&traj), AxisConvention::Ssil, &q7, &cfg));
    });
    group.bench_function("ackermann_k8", |b| {
        let cfg = AckermannConfig {
            k: 8,
            ..AckermannConfig::default()
        };
        b.iter(|| ackermann_labels(black_box(&traj), AxisConvention::Ssil, &q7, &cfg));
    });
    group.bench_function("pid", |b| {
        let cfg = PidConfig::default();
        b.iter(|| pid_labels(black_box(&traj), AxisConvention::Ssil, &q7, &cfg));
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
