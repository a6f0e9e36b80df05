//! Training-step and inference benchmarks of the driving networks (seeded inputs).
//!
//! * `pilotnet/train_step_b32` — PilotNet 3 × 128 × 256, flatten, head 256-128-64-1, batch 32:
//!   forward, MSE, backward, AdamW.
//! * `attention/self_block_step_b32` and `attention/cross_block_step_b32` — one pre-norm block,
//!   batch 32, 64 tokens (64 context tokens), d 256, 4 heads, MLP 1024 (ReLU), a linear head to
//!   one value per token, MSE, backward, AdamW.
//! * `inference/pilotnet_b1`, `inference/pilotnet_cpu_caca_b1`, `inference/transfuser_cpu_caca_b1`
//!   — one image.
//!
//! The PyTorch peer (`peers/torch_bench.py`) times the same networks. Thread count: set
//! `RAYON_NUM_THREADS` (the peer takes `--threads`).

#![allow(clippy::unwrap_used, missing_docs, reason = "benchmark harness")]

mod common;

use std::time::Duration;

/// The allocator the `ssil` binary uses (see ARCHITECTURE.md: glibc's returns the large
/// per-step buffers to the OS and refaults them, ~1.5× slower training steps).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use candle_core::Module;
use common::{mse, randn};
use criterion::{Criterion, criterion_group, criterion_main};
use cross_attention::{BlockConfig, CrossAttentionBlock, Linear, SelfAttentionBlock};
use driving_net::{AdamW, AdamWConfig, ConditioningConfig, Model, NetConfig, ParamStore};

fn pilotnet(c: &mut Criterion) {
    let model = Model::new(&NetConfig::pilotnet_bench(), 0).unwrap();
    let mut opt = AdamW::new(
        model.params().vars().unwrap(),
        AdamWConfig {
            lr: 1e-4,
            ..AdamWConfig::default()
        },
    );
    let x = randn(&[32, 3, 128, 256], 1);
    let y = randn(&[32, 1], 2);
    let instr = vec![0usize; 32];
    let mut g = c.benchmark_group("pilotnet");
    g.sample_size(10).measurement_time(Duration::from_secs(15));
    g.bench_function("train_step_b32", |b| {
        b.iter(|| {
            let loss = mse(&model.net().forward(&x, &instr).unwrap(), &y);
            let grads = loss.backward().unwrap();
            opt.step(&grads, 1e-4).unwrap();
        });
    });
    g.bench_function("forward_b32", |b| {
        b.iter(|| model.net().forward(&x, &instr).unwrap());
    });
    g.finish();
}

fn attention(c: &mut Criterion) {
    let cfg = BlockConfig {
        d_model: 256,
        n_heads: 4,
        mlp_hidden: 1024,
    };
    let x = randn(&[32, 64, 256], 3);
    let ctx = randn(&[32, 64, 256], 4);
    let y = randn(&[32, 64, 1], 5);
    let mut g = c.benchmark_group("attention");
    g.sample_size(10).measurement_time(Duration::from_secs(10));
    {
        let store = ParamStore::new(0);
        let vb = store.var_builder();
        let block = SelfAttentionBlock::new(&cfg, vb.pp("block")).unwrap();
        let head = Linear::new(256, 1, vb.pp("head")).unwrap();
        let mut opt = AdamW::new(store.vars().unwrap(), AdamWConfig::default());
        g.bench_function("self_block_step_b32", |b| {
            b.iter(|| {
                let out = head.forward(&block.forward(&x).unwrap()).unwrap();
                let grads = mse(&out, &y).backward().unwrap();
                opt.step(&grads, 1e-4).unwrap();
            });
        });
    }
    {
        let store = ParamStore::new(0);
        let vb = store.var_builder();
        let block = CrossAttentionBlock::new(&cfg, vb.pp("block")).unwrap();
        let head = Linear::new(256, 1, vb.pp("head")).unwrap();
        let mut opt = AdamW::new(store.vars().unwrap(), AdamWConfig::default());
        g.bench_function("cross_block_step_b32", |b| {
            b.iter(|| {
                let out = head.forward(&block.forward(&x, &ctx).unwrap()).unwrap();
                let grads = mse(&out, &y).backward().unwrap();
                opt.step(&grads, 1e-4).unwrap();
            });
        });
    }
    g.finish();
}

fn inference(c: &mut Criterion) {
    let mut g = c.benchmark_group("inference");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    for (name, cfg) in [
        ("pilotnet_b1", NetConfig::pilotnet_bench()),
        (
            "pilotnet_cpu_caca_b1",
            NetConfig::pilotnet_cpu(ConditioningConfig::caca()),
        ),
        (
            "transfuser_cpu_caca_b1",
            NetConfig::transfuser_cpu(ConditioningConfig::caca()),
        ),
    ] {
        let model = Model::new(&cfg, 0).unwrap();
        let s = cfg.backbone.input();
        let x = randn(&[1, s.channels, s.height, s.width], 6);
        g.bench_function(name, |b| b.iter(|| model.predict(&x, &[1]).unwrap()));
    }
    g.finish();
}

criterion_group!(benches, pilotnet, attention, inference);
criterion_main!(benches);
