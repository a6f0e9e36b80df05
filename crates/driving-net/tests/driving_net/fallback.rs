//! The composite fallbacks (what runs off the CPU) against the CPU kernels, forced on the CPU:
//! AdamW, whole networks and a training run (the convolution ops' own are `tensor-kernels`'
//! tests); and the device-taking API.

#![expect(
    clippy::cast_possible_truncation,
    reason = "test images are built in f64 and fed to the networks as f32"
)]

use std::collections::HashMap;
use std::ops::ControlFlow;

use candle_core::{DType, Device, Tensor, Var};
use driving_net::fallback::with_composite_ops;
use driving_net::{
    AdamW, AdamWConfig, ConditioningConfig, Event, InMemorySamples, Labels, LrSchedule, Model, NetConfig,
    SampleSource, TrainConfig, Trainer, load_batch, load_batch_on,
};

use crate::common::*;
use crate::nets::{images, tiny_conditionings, tiny_config, tiny_pilotnet};

/// Three variables of a few shapes, the same values for the same seed.
fn adam_vars(seed: u64, dtype: DType) -> Vec<(String, Var)> {
    [vec![4, 3], vec![7], vec![2, 3, 2]]
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let t = random(s, seed + i as u64, dtype);
            (format!("v{i}"), Var::from_tensor(&t).unwrap())
        })
        .collect()
}

/// The gradients of `Σ wᵢ ⊙ vᵢ³` (a different gradient at every step).
fn adam_grads(vars: &[(String, Var)]) -> candle_core::backprop::GradStore {
    let mut loss: Option<Tensor> = None;
    for (i, (_, v)) in vars.iter().enumerate() {
        let cube = (v.as_tensor().sqr().unwrap() * v.as_tensor()).unwrap();
        let term = weighted_sum(&cube, 90 + i as u64);
        loss = Some(match loss {
            Some(l) => (l + term).unwrap(),
            None => term,
        });
    }
    loss.unwrap().backward().unwrap()
}

fn assert_vars_close(a: &[(String, Var)], b: &[(String, Var)], tol: f64, what: &str) {
    for ((name, x), (_, y)) in a.iter().zip(b) {
        assert_close(
            &flat(x.as_tensor()),
            &flat(y.as_tensor()),
            tol,
            &format!("{what}: {name}"),
        );
    }
}

fn assert_states_close(a: &AdamW, b: &AdamW, tol: f64, what: &str) {
    let (sa, sb) = (a.state_tensors().unwrap(), b.state_tensors().unwrap());
    assert_eq!(
        sa.keys().collect::<Vec<_>>(),
        sb.keys().collect::<Vec<_>>(),
        "{what}"
    );
    for (k, t) in &sa {
        assert_close(&flat(t), &flat(&sb[k]), tol, &format!("{what}: {k}"));
    }
}

/// AdamW's composite update (tensor ops, moments as tensors) against the in-place kernel over
/// four steps with weight decay: the same variables and moments; alternating the two paths
/// (the moments move between host buffers and tensors) and restoring a saved state give the
/// same too; and f64 variables, which the kernel rejects, go through the composite.
#[test]
fn composite_adamw_matches_the_kernel() {
    let config = AdamWConfig {
        lr: 1e-2,
        weight_decay: 0.05,
        ..AdamWConfig::default()
    };
    let (va, vb, vc) = (
        adam_vars(80, DType::F32),
        adam_vars(80, DType::F32),
        adam_vars(80, DType::F32),
    );
    let (mut fused, mut composite, mut mixed) = (
        AdamW::new(va.clone(), config),
        AdamW::new(vb.clone(), config),
        AdamW::new(vc.clone(), config),
    );
    for step in 0..4 {
        let lr = 1e-2 * (1.0 + step as f64);
        fused.step(&adam_grads(&va), lr).unwrap();
        let gb = adam_grads(&vb);
        with_composite_ops(|| composite.step(&gb, lr)).unwrap();
        let gc = adam_grads(&vc);
        if step % 2 == 0 {
            with_composite_ops(|| mixed.step(&gc, lr)).unwrap();
        } else {
            mixed.step(&gc, lr).unwrap();
        }
        assert_vars_close(&va, &vb, 1e-6, &format!("step {step}, composite"));
        assert_vars_close(&va, &vc, 1e-6, &format!("step {step}, alternating"));
        assert_states_close(&fused, &composite, 1e-6, &format!("step {step}, composite"));
        assert_states_close(&fused, &mixed, 1e-6, &format!("step {step}, alternating"));
    }
    // a saved state restored into a fresh optimizer continues alike on both paths
    let state: HashMap<String, Tensor> = fused.state_tensors().unwrap().into_iter().collect();
    let vd = adam_vars(80, DType::F32);
    for ((_, d), (_, a)) in vd.iter().zip(&va) {
        d.set(&a.as_tensor().copy().unwrap()).unwrap();
    }
    let mut restored = AdamW::new(vd.clone(), config);
    restored.load_state(&state, fused.step_count()).unwrap();
    fused.step(&adam_grads(&va), 3e-2).unwrap();
    let gd = adam_grads(&vd);
    with_composite_ops(|| restored.step(&gd, 3e-2)).unwrap();
    assert_vars_close(&va, &vd, 1e-6, "after a restored state");
    // f64 variables: rejected by the kernel, updated by the composite
    let v64 = adam_vars(81, DType::F64);
    let before = flat(v64[0].1.as_tensor());
    let mut opt = AdamW::new(v64.clone(), config);
    let g = adam_grads(&v64);
    assert!(opt.step(&g, 1e-2).is_err());
    let mut opt = AdamW::new(v64.clone(), config);
    with_composite_ops(|| opt.step(&g, 1e-2)).unwrap();
    assert_ne!(
        flat(v64[0].1.as_tensor()),
        before,
        "the composite left an f64 variable alone"
    );
}

/// Both paths give every variable a gradient, and per variable the largest difference is at
/// most `tol` times the largest gradient of that variable, and never needs to be below
/// `tol · 1e-4` times the network's largest gradient (≈ one f32 rounding step of it, with
/// `tol` 1e-3): a few gradients are rounding noise on both paths, such as the attention key
/// biases' (adding one vector to every key shifts each query's scores equally, which the
/// softmax ignores, so their true gradient is zero).
fn assert_grads_close(
    model: &Model,
    fused: &candle_core::backprop::GradStore,
    composite: &candle_core::backprop::GradStore,
    tol: f64,
    what: &str,
) {
    let vars = model.params().vars().unwrap();
    assert!(vars.len() > 20, "{what}: {} variables", vars.len());
    let max_abs = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let grads: Vec<(String, Vec<f64>, Vec<f64>)> = vars
        .into_iter()
        .map(|(name, var)| {
            let (Some(a), Some(b)) = (fused.get(var.as_tensor()), composite.get(var.as_tensor())) else {
                panic!("{what}: {name} lacks a gradient on one path");
            };
            (name, flat(a), flat(b))
        })
        .collect();
    let network_scale = grads.iter().fold(0.0f64, |m, (_, a, _)| m.max(max_abs(a)));
    assert!(network_scale > 0.0, "{what}: no gradient at all");
    for (name, a, b) in &grads {
        let scale = max_abs(a).max(1e-4 * network_scale);
        let diff = a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(
            diff <= tol * scale,
            "{what}: {name}: difference {diff} for gradients up to {scale}"
        );
    }
}

/// A whole PilotNet and a whole Latent TransFuser (CPU presets) with CACA, forward and backward
/// on one small batch: the composite path gives the fused path's loss and gradients for every
/// variable.
#[test]
fn full_networks_match_under_the_composite_ops() {
    for (what, cfg) in [
        (
            "PilotNet + CACA",
            NetConfig::pilotnet_cpu(ConditioningConfig::caca()),
        ),
        (
            "TransFuser + CACA",
            NetConfig::transfuser_cpu(ConditioningConfig::caca()),
        ),
    ] {
        let model = Model::new(&cfg, 21).unwrap();
        let x = images(cfg.backbone.input(), 2, 22);
        let targets = random(&[2, 1], 23, DType::F32);
        let loss = || {
            let y = model.net().forward(&x, &[1, 2]).unwrap();
            (y - &targets).unwrap().sqr().unwrap().mean_all().unwrap()
        };
        let (lf, lc) = (loss(), with_composite_ops(loss));
        let (a, b) = (scalar(&lf), scalar(&lc));
        assert!(
            (a - b).abs() <= 1e-5 * a.abs().max(1e-6),
            "{what}: loss {a} vs {b}"
        );
        let (gf, gc) = (lf.backward().unwrap(), lc.backward().unwrap());
        assert_grads_close(&model, &gf, &gc, 1e-3, what);
    }
}

/// Every backbone × conditioning passes a non-zero gradient to every variable through the
/// composite ops too (none of them drops gradients, unlike candle_nn's softmax and layer norm).
#[test]
fn every_variable_of_every_network_gets_a_gradient_through_the_composite_ops() {
    with_composite_ops(crate::nets::every_variable_of_every_network_gets_a_gradient);
}

/// `n` random images with a target that depends on their brightness and instruction.
fn samples(n: usize, seed: u64) -> InMemorySamples {
    let shape = tiny_pilotnet().input();
    let mut s = InMemorySamples::new(shape);
    let pixels = flat(&images(shape, n, seed));
    for (i, img) in pixels.chunks(shape.len()).enumerate() {
        let img: Vec<f32> = img.iter().map(|&v| v as f32).collect();
        let mean = img.iter().sum::<f32>() / img.len() as f32;
        let labels = Labels {
            instruction: i % 4,
            target: 3.0 * mean + 0.2 * (i % 4) as f32,
            weight: 1.0,
        };
        s.push(&img, labels).unwrap();
    }
    s
}

/// The device-taking constructors on `Device::Cpu` build, save, load, batch and train as the
/// plain ones; and a short training run forced onto the composite ops (convolutions, blocks,
/// AdamW) follows the fused run's losses and weights.
#[test]
fn models_and_trainers_on_a_device_match_the_cpu_defaults_and_train_on_the_composite_ops() {
    let net = tiny_config(tiny_pilotnet(), tiny_conditionings()[3].1.clone());
    let cpu = Device::Cpu;
    let (a, b) = (
        Model::new(&net, 5).unwrap(),
        Model::new_on(&net, 5, &cpu).unwrap(),
    );
    assert!(b.device().is_cpu());
    let (ta, tb) = (a.params().tensors().unwrap(), b.params().tensors().unwrap());
    for (k, t) in &ta {
        assert_eq!(flat(t), flat(&tb[k]), "{k}");
    }
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("driving-net-fallback");
    let path = dir.join("model.safetensors");
    b.save(&path).unwrap();
    let loaded = Model::load_on(&path, &cpu).unwrap();
    let x = images(net.backbone.input(), 2, 6);
    assert_eq!(
        a.predict(&x, &[0, 3]).unwrap(),
        loaded.predict(&x, &[0, 3]).unwrap()
    );
    let data = samples(12, 7);
    let (plain, on) = (
        load_batch(&data, &[3, 1, 4]).unwrap(),
        load_batch_on(&data, &[3, 1, 4], &cpu).unwrap(),
    );
    assert_eq!(flat(&plain.images), flat(&on.images));
    assert_eq!(flat(&plain.targets), flat(&on.targets));
    assert_eq!(data.len(), 12);

    let mut config = TrainConfig::quick();
    config.epochs = 2;
    config.batch_size = 4;
    config.optimizer.lr = 1e-3;
    config.schedule = LrSchedule::Constant;
    config.checkpoint_every_steps = None;
    config.eval_batch_size = 6;
    let run = |trainer: &mut Trainer| -> Vec<f64> {
        let mut losses = Vec::new();
        let mut on_event = |e: &Event| {
            if let Event::Step(s) = e {
                losses.push(s.loss);
            }
            ControlFlow::Continue(())
        };
        trainer.fit(&data, Some(&data), &mut on_event).unwrap();
        losses
    };
    let mut fused = Trainer::new(&net, config.clone()).unwrap();
    let mut composite = Trainer::new_on(&net, config.clone(), &cpu).unwrap();
    let fused_losses = run(&mut fused);
    let composite_losses = with_composite_ops(|| run(&mut composite));
    assert_eq!(fused_losses.len(), 6);
    assert_close(&fused_losses, &composite_losses, 1e-4, "step losses");
    let (wf, wc) = (
        fused.model().params().tensors().unwrap(),
        composite.model().params().tensors().unwrap(),
    );
    for (k, t) in &wf {
        assert_close(&flat(t), &flat(&wc[k]), 1e-4, k);
    }
    // a checkpoint written by the composite run resumes onto a device
    let ckpt = dir.join("ckpt");
    let _ = std::fs::remove_dir_all(&ckpt);
    let trainer = composite.with_checkpoint_dir(&ckpt);
    trainer.save_checkpoint().unwrap();
    let resumed = Trainer::resume_on(&ckpt, &cpu).unwrap();
    assert_eq!(resumed.global_step(), 6);
    assert!(resumed.model().device().is_cpu());
    let _ = std::fs::remove_dir_all(&dir);
}
