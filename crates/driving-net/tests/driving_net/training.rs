//! The training loop: overfitting, determinism, resume, weights, best checkpoint, events.

use std::ops::ControlFlow;
use std::path::PathBuf;

use driving_net::{
    BackboneConfig, ConditioningConfig, ConfigReason, Error, Event, ImageShape, InMemorySamples, Labels,
    LrSchedule, Model, NetConfig, Readout, SampleSource, TrainConfig, Trainer, evaluate_mse,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

use crate::nets::{tiny_conditionings, tiny_config, tiny_pilotnet, tiny_transfuser};

fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `n` random images; the target depends on the image's mean brightness and the instruction.
fn dataset(shape: ImageShape, n: usize, seed: u64) -> InMemorySamples {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = InMemorySamples::new(shape);
    for i in 0..n {
        let img: Vec<f32> = (0..shape.len())
            .map(|_| rng.next_u32() as f32 / u32::MAX as f32 - 0.5)
            .collect();
        let mean = img.iter().sum::<f32>() / img.len() as f32;
        let instruction = i % 4;
        let target = 4.0 * mean + [0.0, -0.5, 0.5, 0.2][instruction];
        s.push(
            &img,
            Labels {
                instruction,
                target,
                weight: 1.0,
            },
        )
        .unwrap();
    }
    s
}

fn config(epochs: usize, batch: usize, lr: f64) -> TrainConfig {
    let mut c = TrainConfig::quick();
    c.epochs = epochs;
    c.batch_size = batch;
    c.optimizer.lr = lr;
    c.optimizer.weight_decay = 0.0;
    c.schedule = LrSchedule::Constant;
    c.checkpoint_every_steps = None;
    c.eval_batch_size = 8;
    c
}

fn caca_net() -> NetConfig {
    tiny_config(tiny_pilotnet(), tiny_conditionings()[3].1.clone())
}

fn bits(model: &Model) -> Vec<(String, Vec<u32>)> {
    tensor_bits(&model.params().tensors().unwrap())
}

fn no_events(_: &Event) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

#[test]
fn overfits_a_tiny_dataset() {
    let net = caca_net();
    let data = dataset(net.backbone.input(), 16, 1);
    let mut trainer = Trainer::new(&net, config(60, 8, 2e-3)).unwrap();
    let before = evaluate_mse(trainer.model(), &data, 16).unwrap();
    let report = trainer.fit(&data, Some(&data), &mut no_events).unwrap();
    let after = evaluate_mse(trainer.model(), &data, 16).unwrap();
    assert!(report.completed);
    assert_eq!(report.global_step, 120);
    assert!(after < 0.01 && after < before / 10.0, "mse {before} → {after}");
}

/// `n` noise images with a bright vertical bar at a random column; the target is the bar's
/// column (−1 left … 1 right) plus an offset per instruction: only *where* something is in the
/// image tells the target.
fn bar_dataset(shape: ImageShape, n: usize, seed: u64) -> InMemorySamples {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut s = InMemorySamples::new(shape);
    let (h, w) = (shape.height, shape.width);
    for i in 0..n {
        let col = (rng.next_u32() as usize) % (w - 2);
        let mut img = vec![0f32; shape.len()];
        for c in 0..shape.channels {
            for y in 0..h {
                for x in 0..w {
                    let noise = rng.next_u32() as f32 / u32::MAX as f32 * 0.2 - 0.6;
                    img[(c * h + y) * w + x] = if (col..col + 2).contains(&x) { 0.8 } else { noise };
                }
            }
        }
        let instruction = i % 4;
        let target = 2.0 * col as f32 / (w - 2) as f32 - 1.0 + [0.0, -0.3, 0.3, 0.1][instruction];
        s.push(
            &img,
            Labels {
                instruction,
                target,
                weight: 1.0,
            },
        )
        .unwrap();
    }
    s
}

/// Latent TransFuser with CACA, read out as the pipeline's CPU preset builds it (flatten),
/// fits a target that only the image's layout tells (the tiny network fits it with the mean
/// pool too: this test guards the backbone's image path, not the choice of readout).
#[test]
fn transfuser_learns_where_things_are_in_the_image() {
    let BackboneConfig::LatentTransFuser(mut tf) = tiny_transfuser() else {
        unreachable!()
    };
    tf.image_anchors = (1, 4);
    let net = NetConfig {
        readout: Readout::Flatten,
        ..tiny_config(
            BackboneConfig::LatentTransFuser(tf),
            tiny_conditionings()[3].1.clone(),
        )
    };
    let data = bar_dataset(net.backbone.input(), 24, 5);
    let variance = {
        let t: Vec<f32> = (0..data.len())
            .map(|i| {
                data.read(i, &mut vec![0.0; net.backbone.input().len()])
                    .unwrap()
                    .target
            })
            .collect();
        let m = t.iter().sum::<f32>() / t.len() as f32;
        t.iter().map(|x| (x - m).powi(2)).sum::<f32>() / t.len() as f32
    };
    let mut trainer = Trainer::new(&net, config(80, 8, 2e-3)).unwrap();
    trainer.fit(&data, None, &mut no_events).unwrap();
    let after = evaluate_mse(trainer.model(), &data, 24).unwrap();
    assert!(
        f64::from(variance) > 0.2 && after < 0.05 * f64::from(variance),
        "MSE {after} against the targets' variance {variance}"
    );
    assert_eq!(
        NetConfig::transfuser_cpu(ConditioningConfig::caca()).readout,
        Readout::Flatten
    );
}

#[test]
fn same_seed_trains_to_the_same_weights() {
    let net = caca_net();
    let data = dataset(net.backbone.input(), 12, 2);
    let run = |seed: u64| {
        let mut c = config(2, 4, 1e-3);
        c.seed = seed;
        let mut t = Trainer::new(&net, c).unwrap();
        t.fit(&data, None, &mut no_events).unwrap();
        bits(t.model())
    };
    let a = run(5);
    assert_eq!(a, run(5));
    assert_ne!(a, run(6));
}

#[test]
fn resume_after_interruption_continues_identically() {
    let net = tiny_config(tiny_pilotnet(), ConditioningConfig::Selection);
    let data = dataset(net.backbone.input(), 10, 3);
    let val = dataset(net.backbone.input(), 6, 4);
    let mut cfg = config(3, 4, 1e-3);
    cfg.schedule = LrSchedule::WarmupCosine {
        warmup_steps: 2,
        final_fraction: 0.1,
    };
    cfg.optimizer.weight_decay = 0.01;
    cfg.checkpoint_every_steps = Some(2);

    let mut full = Trainer::new(&net, cfg.clone()).unwrap();
    let full_report = full.fit(&data, Some(&val), &mut no_events).unwrap();

    let dir = tmp("driving-net-resume");
    let mut first = Trainer::new(&net, cfg).unwrap().with_checkpoint_dir(&dir);
    // 3 steps per epoch: stop in the middle of the second epoch
    let mut stop_at_5 = |e: &Event| match e {
        Event::Step(s) if s.global_step == 5 => ControlFlow::Break(()),
        _ => ControlFlow::Continue(()),
    };
    let partial = first.fit(&data, Some(&val), &mut stop_at_5).unwrap();
    assert!(!partial.completed);
    assert_eq!(partial.global_step, 5);
    drop(first);

    let mut resumed = Trainer::resume(&dir).unwrap();
    let report = resumed.fit(&data, Some(&val), &mut no_events).unwrap();
    assert!(report.completed);
    assert_eq!(report.global_step, full_report.global_step);
    assert_eq!(report.history, full_report.history);
    assert_eq!(bits(resumed.model()), bits(full.model()));
    // the best epoch's weights are kept and reproduce its validation error
    let (best_epoch, best_mse) = report.best.unwrap();
    assert!(report.history[best_epoch].best);
    let best = Model::load(&dir.join("best.safetensors")).unwrap();
    let again = evaluate_mse(&best, &val, 8).unwrap();
    assert!(
        (again - best_mse).abs() <= 1e-9 * best_mse.max(1.0),
        "{again} vs {best_mse}"
    );
    assert_eq!(
        bits(&Model::load(&dir.join("model.safetensors")).unwrap()),
        bits(resumed.model())
    );
}

fn tensor_bits(tensors: &std::collections::BTreeMap<String, candle_core::Tensor>) -> Vec<(String, Vec<u32>)> {
    tensors
        .iter()
        .map(|(k, t)| {
            let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            (k.clone(), v.into_iter().map(f32::to_bits).collect())
        })
        .collect()
}

#[test]
fn the_moving_average_is_validated_saved_and_resumed() {
    let net = tiny_config(tiny_pilotnet(), ConditioningConfig::Selection);
    let data = dataset(net.backbone.input(), 10, 3);
    let val = dataset(net.backbone.input(), 6, 4);
    let mut cfg = config(3, 4, 3e-3);
    cfg.checkpoint_every_steps = Some(2);
    cfg.ema_decay = Some(0.8);

    // Without an average the raw weights are what is saved; with one they differ from it.
    let mut plain_cfg = cfg.clone();
    plain_cfg.ema_decay = None;
    let mut plain = Trainer::new(&net, plain_cfg).unwrap();
    plain.fit(&data, Some(&val), &mut no_events).unwrap();
    assert!(plain.averaged_model_tensors().is_none());

    let mut full = Trainer::new(&net, cfg.clone()).unwrap();
    let full_report = full.fit(&data, Some(&val), &mut no_events).unwrap();
    // The average does not change the raw trajectory.
    assert_eq!(bits(full.model()), bits(plain.model()));
    let averaged = tensor_bits(full.averaged_model_tensors().unwrap());
    assert_ne!(averaged, bits(full.model()));

    let dir = tmp("driving-net-ema");
    let mut first = Trainer::new(&net, cfg).unwrap().with_checkpoint_dir(&dir);
    let mut stop_at_4 = |e: &Event| match e {
        Event::Step(s) if s.global_step == 4 => ControlFlow::Break(()),
        _ => ControlFlow::Continue(()),
    };
    assert!(!first.fit(&data, Some(&val), &mut stop_at_4).unwrap().completed);
    drop(first);
    let mut resumed = Trainer::resume(&dir).unwrap();
    let report = resumed.fit(&data, Some(&val), &mut no_events).unwrap();
    assert_eq!(report.history, full_report.history);
    assert_eq!(tensor_bits(resumed.averaged_model_tensors().unwrap()), averaged);
    // model.safetensors holds the average, and best.safetensors the validated (averaged)
    // weights: loading it reproduces the best epoch's validation MSE.
    assert_eq!(
        bits(&Model::load(&dir.join("model.safetensors")).unwrap()),
        averaged
    );
    let (_, best_mse) = report.best.unwrap();
    let again = evaluate_mse(&Model::load(&dir.join("best.safetensors")).unwrap(), &val, 8).unwrap();
    assert!(
        (again - best_mse).abs() <= 1e-9 * best_mse.max(1.0),
        "{again} vs {best_mse}"
    );
    // The raw weights go on in the trainer's model.
    assert_eq!(bits(resumed.model()), bits(plain.model()));
}

#[test]
fn flagged_labels_count_less() {
    // the same image twice with contradicting targets: the weighted optimum is
    // (1·1 + 0.25·(−1)) / 1.25 = 0.6, the unweighted one 0
    let net = tiny_config(tiny_pilotnet(), ConditioningConfig::None);
    let shape = net.backbone.input();
    let img: Vec<f32> = (0..shape.len()).map(|i| (i % 7) as f32 / 7.0 - 0.5).collect();
    let mut data = InMemorySamples::new(shape);
    data.push(
        &img,
        Labels {
            instruction: 0,
            target: 1.0,
            weight: 1.0,
        },
    )
    .unwrap();
    data.push(
        &img,
        Labels {
            instruction: 0,
            target: -1.0,
            weight: 0.25,
        },
    )
    .unwrap();
    let predict = |use_weights: bool| {
        let mut c = config(150, 2, 3e-3);
        c.use_sample_weights = use_weights;
        let mut t = Trainer::new(&net, c).unwrap();
        t.fit(&data, None, &mut no_events).unwrap();
        t.model().predict_pixels(&img, &[0]).unwrap()[0]
    };
    let weighted = predict(true);
    let unweighted = predict(false);
    assert!((weighted - 0.6).abs() < 0.05, "weighted {weighted}");
    assert!(unweighted.abs() < 0.05, "unweighted {unweighted}");
}

#[test]
fn events_report_progress_and_errors_are_values() {
    let net = caca_net();
    let data = dataset(net.backbone.input(), 9, 5);
    let mut steps = 0;
    let mut epochs = Vec::new();
    let mut t = Trainer::new(&net, config(2, 4, 1e-3)).unwrap();
    let report = t
        .fit(&data, None, &mut |e| {
            match e {
                Event::Step(s) => {
                    steps += 1;
                    assert_eq!(s.steps_per_epoch, 3);
                    assert!(s.loss.is_finite());
                }
                Event::Epoch(s) => epochs.push(s.epoch),
            }
            ControlFlow::Continue(())
        })
        .unwrap();
    assert_eq!((steps, epochs), (6, vec![0, 1]));
    assert!(report.history.iter().all(|h| h.val_mse.is_none() && !h.best));
    let empty = InMemorySamples::new(net.backbone.input());
    assert!(matches!(
        t.fit(&empty, None, &mut no_events),
        Err(Error::NoBatch {
            samples: 0,
            batch_size: 4
        })
    ));
    assert!(matches!(
        evaluate_mse(t.model(), &empty, 8),
        Err(Error::EmptySet { what: "evaluation" })
    ));
    let err = Trainer::new(&net, config(1, 0, 1e-3)).err().unwrap();
    assert!(
        matches!(
            err,
            Error::Config {
                field: "batch_size",
                reason: ConfigReason::TooSmall { value: 0, min: 1 }
            }
        ),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        "invalid configuration: batch_size must be at least 1, got 0"
    );
    assert!(data.len() == 9 && !data.is_empty());
    let mut bad = InMemorySamples::new(net.backbone.input());
    assert!(
        bad.push(
            &[0.0; 3],
            Labels {
                instruction: 0,
                target: 0.0,
                weight: 1.0
            }
        )
        .is_err()
    );
    let img = vec![0.0; net.backbone.input().len()];
    assert!(
        bad.push(
            &img,
            Labels {
                instruction: 0,
                target: 0.0,
                weight: -1.0
            }
        )
        .is_err()
    );
}

#[test]
fn only_the_trainable_variables_change_and_a_bad_prefix_is_an_error() {
    let net = caca_net();
    let data = dataset(net.backbone.input(), 12, 3);
    let mut c = config(2, 4, 1e-3);
    c.trainable = Some(vec!["head.".into()]);
    let mut t = Trainer::new(&net, c.clone()).unwrap();
    let before = bits(t.model());
    t.fit(&data, None, &mut no_events).unwrap();
    let after = bits(t.model());
    let mut head_changed = false;
    for ((name, b), (_, a)) in before.iter().zip(&after) {
        if name.starts_with("head.") {
            head_changed |= a != b;
        } else {
            assert_eq!(a, b, "{name} is frozen but changed");
        }
    }
    assert!(head_changed, "the head did not train");
    c.trainable = Some(vec!["nope.".into()]);
    let err = Trainer::new(&net, c).err().unwrap();
    assert!(
        matches!(
            &err,
            Error::Config {
                field: "trainable",
                reason: ConfigReason::NoMatch { prefixes }
            } if prefixes == &["nope."]
        ),
        "{err:?}"
    );
}
