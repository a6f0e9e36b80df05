//! The networks of `train_step.rs`, timed exactly as the PyTorch peer (`peers/torch_bench.py`)
//! times them: 3 warm-up steps, then `--steps N` (default 20) steps each timed on its own, and
//! the median and minimum per network printed as one JSON object. `cargo xtask bench net --peer
//! torch` compares these with the peer's, so both sides use the same statistic (criterion's
//! estimate averages iterations within a sample, which a noisy machine inflates).
//!
//! ```text
//! RAYON_NUM_THREADS=2 cargo bench -p driving-net --bench steps -- --steps 20
//! ```

#![allow(
    clippy::unwrap_used,
    clippy::print_stdout,
    missing_docs,
    reason = "benchmark harness"
)]

mod common;

use std::collections::BTreeMap;
use std::time::Instant;

/// The allocator the `ssil` binary uses (see `train_step.rs`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use candle_core::Module;
use common::{mse, randn};
use cross_attention::{BlockConfig, CrossAttentionBlock, Linear, SelfAttentionBlock};
use driving_net::{AdamW, AdamWConfig, ConditioningConfig, Model, NetConfig, ParamStore};

const WARMUP: usize = 3;

/// Milliseconds of each of `steps` calls of `f` after the warm-up.
fn time(steps: usize, mut f: impl FnMut()) -> Vec<f64> {
    let mut out = Vec::with_capacity(steps);
    for i in 0..steps + WARMUP {
        let t0 = Instant::now();
        f();
        if i >= WARMUP {
            out.push(t0.elapsed().as_secs_f64() * 1e3);
        }
    }
    out
}

fn main() {
    // `cargo bench` appends `--bench`; the only option here is `--steps N`.
    let args: Vec<String> = std::env::args().collect();
    let steps = args.iter().position(|a| a == "--steps").map_or(20, |i| {
        args.get(i + 1).and_then(|s| s.parse().ok()).expect("--steps N")
    });
    let mut samples: BTreeMap<&str, Vec<f64>> = BTreeMap::new();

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
    samples.insert(
        "pilotnet_train_step_b32",
        time(steps, || {
            let grads = mse(&model.net().forward(&x, &instr).unwrap(), &y)
                .backward()
                .unwrap();
            opt.step(&grads, 1e-4).unwrap();
        }),
    );
    samples.insert(
        "pilotnet_forward_b32",
        time(steps, || {
            model.net().forward(&x, &instr).unwrap();
        }),
    );

    let cfg = BlockConfig {
        d_model: 256,
        n_heads: 4,
        mlp_hidden: 1024,
    };
    let x = randn(&[32, 64, 256], 3);
    let ctx = randn(&[32, 64, 256], 4);
    let y = randn(&[32, 64, 1], 5);
    {
        let store = ParamStore::new(0);
        let vb = store.var_builder();
        let block = SelfAttentionBlock::new(&cfg, vb.pp("block")).unwrap();
        let head = Linear::new(256, 1, vb.pp("head")).unwrap();
        let mut opt = AdamW::new(store.vars().unwrap(), AdamWConfig::default());
        samples.insert(
            "self_block_step_b32",
            time(steps, || {
                let out = head.forward(&block.forward(&x).unwrap()).unwrap();
                opt.step(&mse(&out, &y).backward().unwrap(), 1e-4).unwrap();
            }),
        );
    }
    {
        let store = ParamStore::new(0);
        let vb = store.var_builder();
        let block = CrossAttentionBlock::new(&cfg, vb.pp("block")).unwrap();
        let head = Linear::new(256, 1, vb.pp("head")).unwrap();
        let mut opt = AdamW::new(store.vars().unwrap(), AdamWConfig::default());
        samples.insert(
            "cross_block_step_b32",
            time(steps, || {
                let out = head.forward(&block.forward(&x, &ctx).unwrap()).unwrap();
                opt.step(&mse(&out, &y).backward().unwrap(), 1e-4).unwrap();
            }),
        );
    }

    // the networks the quick preset trains, at its batch size
    for (name, cfg) in [
        (
            "pilotnet_cpu_caca_train_step_b32",
            NetConfig::pilotnet_cpu(ConditioningConfig::caca()),
        ),
        (
            "transfuser_cpu_caca_train_step_b32",
            NetConfig::transfuser_cpu(ConditioningConfig::caca()),
        ),
    ] {
        let model = Model::new(&cfg, 0).unwrap();
        let mut opt = AdamW::new(model.params().vars().unwrap(), AdamWConfig::default());
        let s = cfg.backbone.input();
        let x = randn(&[32, s.channels, s.height, s.width], 7);
        let y = randn(&[32, 1], 8);
        let instr: Vec<usize> = (0..32).map(|i| i % 4).collect();
        samples.insert(
            name,
            time(steps, || {
                let grads = mse(&model.net().forward(&x, &instr).unwrap(), &y)
                    .backward()
                    .unwrap();
                opt.step(&grads, 1e-4).unwrap();
            }),
        );
    }

    let cfg = NetConfig::pilotnet_bench();
    let model = Model::new(&cfg, 0).unwrap();
    let s = cfg.backbone.input();
    let x1 = randn(&[1, s.channels, s.height, s.width], 6);
    samples.insert(
        "pilotnet_b1",
        time(5 * steps, || {
            model.predict(&x1, &[1]).unwrap();
        }),
    );

    // as Python's `statistics.median`: the mean of the two middle values of an even count
    let median = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let out = serde_json::json!({
        "side": "ours",
        "threads": rayon::current_num_threads(),
        "steps": steps,
        "median_ms": samples.iter().map(|(k, v)| (k.to_string(), median(v))).collect::<BTreeMap<_, _>>(),
        "min_ms": samples.iter().map(|(k, v)| (k.to_string(), min(v))).collect::<BTreeMap<_, _>>(),
    });
    println!("{}", serde_json::to_string_pretty(&out).unwrap());
}
