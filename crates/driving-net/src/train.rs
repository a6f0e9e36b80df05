//! The training loop: AdamW, a learning-rate schedule, seeded shuffling, validation every epoch,
//! best-model checkpoints, and exact resume after an interruption.
//!
//! The library never prints: progress comes out as [`Event`]s through a callback, which may
//! also stop training (returning [`ControlFlow::Break`]); the trainer then writes a checkpoint
//! (when it has a directory) from which [`Trainer::resume`] continues bit-identically.
//!
//! Checkpoint directory layout:
//! * `last.safetensors` — everything needed to resume: parameters (`param.<name>`), AdamW moments
//!   (`adam_m.<name>`, `adam_v.<name>`), and in the metadata the network and training
//!   configurations and the loop state (epoch, step, shuffling RNG position, history).
//!   With [`TrainConfig::ema_decay`] it also holds the moving average (`ema.<name>`).
//! * `model.safetensors` — the latest weights alone ([`Model::load`], Python `safetensors`): the
//!   moving average where there is one.
//! * `best.safetensors` — the weights of the epoch with the lowest validation MSE (the average's,
//!   where there is one: that is what is validated).
//!
//! Training runs on the model's device ([`Model::device`]): batches are copied there, and off
//! the CPU every custom op and the AdamW update run their composite fallbacks.

use std::collections::{BTreeMap, HashMap};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::checkpoint::{self, KIND_KEY, NET_CONFIG_KEY};
use crate::ema::WeightAverage;
use crate::model::Model;
use crate::net::NetConfig;
use crate::optim::{AdamW, AdamWConfig};
use crate::sample::{SampleSource, load_batch_on};
use crate::schedule::LrSchedule;
use crate::{ConfigReason, Error, Result};

/// The training configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Passes over the training set.
    pub epochs: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// Optimizer hyper-parameters (`lr` is the base rate).
    pub optimizer: AdamWConfig,
    /// Learning-rate schedule.
    pub schedule: LrSchedule,
    /// Seeds the weights and the shuffling.
    pub seed: u64,
    /// Weight each sample's squared error by its [`crate::Labels::weight`] (else all count 1).
    pub use_sample_weights: bool,
    /// Drop the last incomplete batch of every epoch.
    pub drop_last: bool,
    /// Also write `last.safetensors` every this many steps (it is always written at the end of
    /// an epoch and on interruption).
    pub checkpoint_every_steps: Option<u64>,
    /// Batch size for validation.
    pub eval_batch_size: usize,
    /// Only the variables whose names start with one of these prefixes are updated (e.g.
    /// `["head."]` to fit a new head on frozen features); `None`: all.
    #[serde(default)]
    pub trainable: Option<Vec<String>>,
    /// Keep an exponential moving average of the weights with this decay (per step) and
    /// validate, keep as best and save as `model.safetensors` the average instead of the raw
    /// weights; `None`: the raw weights.
    #[serde(default)]
    pub ema_decay: Option<f64>,
}

impl TrainConfig {
    /// The paper's run: lr 1e-5, batch 512, 100 epochs (no schedule given: constant).
    #[must_use]
    pub fn paper() -> Self {
        Self {
            epochs: 100,
            batch_size: 512,
            optimizer: AdamWConfig {
                lr: 1e-5,
                ..AdamWConfig::default()
            },
            schedule: LrSchedule::Constant,
            seed: 0,
            use_sample_weights: true,
            drop_last: false,
            checkpoint_every_steps: None,
            eval_batch_size: 512,
            trainable: None,
            ema_decay: None,
        }
    }

    /// A short CPU run: lr 1e-4 with warm-up and cosine decay, batch 32, 10 epochs.
    #[must_use]
    pub fn quick() -> Self {
        Self {
            epochs: 10,
            batch_size: 32,
            optimizer: AdamWConfig {
                lr: 1e-4,
                ..AdamWConfig::default()
            },
            schedule: LrSchedule::WarmupCosine {
                warmup_steps: 100,
                final_fraction: 0.05,
            },
            seed: 0,
            use_sample_weights: true,
            drop_last: false,
            checkpoint_every_steps: Some(500),
            eval_batch_size: 64,
            trainable: None,
            ema_decay: None,
        }
    }
}

/// After every step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    /// Epoch (0-based).
    pub epoch: usize,
    /// Step within the epoch (1-based: steps done so far in this epoch).
    pub step_in_epoch: usize,
    /// Steps per epoch.
    pub steps_per_epoch: usize,
    /// Steps done since the start of training.
    pub global_step: u64,
    /// This batch's (weighted) loss.
    pub loss: f64,
    /// The learning rate used.
    pub lr: f64,
}

/// After every epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// Epoch (0-based).
    pub epoch: usize,
    /// Mean training loss over the epoch's samples.
    pub train_loss: f64,
    /// Unweighted MSE on the validation set, when there is one.
    pub val_mse: Option<f64>,
    /// Whether this epoch's weights are the best so far (written to `best.safetensors`).
    pub best: bool,
    /// Learning rate of the epoch's last step.
    pub lr: f64,
}

/// What the callback sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// A step finished.
    Step(StepStats),
    /// An epoch finished (after validation and checkpointing).
    Epoch(EpochStats),
}

/// The outcome of [`Trainer::fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// `false` when the callback stopped training early.
    pub completed: bool,
    /// One entry per finished epoch (including epochs before a resume).
    pub history: Vec<EpochStats>,
    /// The lowest validation MSE and its epoch.
    pub best: Option<(usize, f64)>,
    /// Steps done since the start of training.
    pub global_step: u64,
}

/// The loop state saved in checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct LoopState {
    epoch: usize,
    step_in_epoch: usize,
    global_step: u64,
    /// Word position of the shuffling RNG at the start of the current epoch (decimal string:
    /// u128 does not fit JSON numbers everywhere).
    epoch_rng_pos: String,
    loss_sum: f64,
    loss_count: u64,
    history: Vec<EpochStats>,
    best: Option<(usize, f64)>,
}

const STATE_KIND: &str = "driving-net/train-state";
const TRAIN_CONFIG_KEY: &str = "ssil.train_config";
const LOOP_STATE_KEY: &str = "ssil.loop_state";

/// Trains a [`Model`].
#[derive(Debug)]
pub struct Trainer {
    model: Model,
    optimizer: AdamW,
    config: TrainConfig,
    state: LoopState,
    rng: ChaCha8Rng,
    dir: Option<PathBuf>,
    ema: Option<WeightAverage>,
}

fn shuffle_rng(seed: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(0x5551_4c00);
    rng
}

/// A uniform index below `n` (rejection sampling; stable across crate versions).
fn below(rng: &mut ChaCha8Rng, n: usize) -> usize {
    let n = n as u64;
    let zone = u64::MAX - u64::MAX % n;
    loop {
        let r = rng.next_u64();
        if r < zone {
            #[expect(clippy::cast_possible_truncation, reason = "below n, which came from a usize")]
            return (r % n) as usize;
        }
    }
}

fn permutation(rng: &mut ChaCha8Rng, n: usize) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        p.swap(i, below(rng, i + 1));
    }
    p
}

/// `Σ wᵢ (predᵢ − targetᵢ)² / Σ wᵢ` (0 when every weight is 0).
fn weighted_mse(pred: &Tensor, targets: &Tensor, weights: &[f32]) -> Result<Tensor> {
    let b = weights.len();
    let total: f64 = weights.iter().map(|&w| f64::from(w)).sum();
    let w = Tensor::from_slice(weights, (b, 1), pred.device())?;
    let sq = (pred - targets)?.sqr()?;
    let scale = if total > 0.0 { 1.0 / total } else { 0.0 };
    Ok(((sq * w)?.sum_all()? * scale)?)
}

/// The unweighted mean squared error of `model` on `source` (batches on the model's device).
///
/// # Errors
/// When a sample cannot be read or the network fails.
pub fn evaluate_mse(model: &Model, source: &dyn SampleSource, batch_size: usize) -> Result<f64> {
    let n = source.len();
    if n == 0 {
        return Err(Error::EmptySet { what: "evaluation" });
    }
    let mut sum = 0.0;
    let indices: Vec<usize> = (0..n).collect();
    for chunk in indices.chunks(batch_size.max(1)) {
        let batch = load_batch_on(source, chunk, model.device())?;
        let pred = model.net().forward(&batch.images, &batch.instructions)?;
        let se = (pred.detach() - &batch.targets)?.sqr()?.sum_all()?;
        sum += f64::from(se.to_scalar::<f32>()?);
    }
    Ok(sum / n as f64)
}

impl Trainer {
    /// A fresh trainer on the CPU: the network is built with weights seeded by `config.seed`.
    ///
    /// # Errors
    /// When the network configuration is inconsistent or the batch size is 0.
    pub fn new(net: &NetConfig, config: TrainConfig) -> Result<Self> {
        Self::new_on(net, config, &Device::Cpu)
    }

    /// [`Self::new`] with the network on `device` (and training there).
    ///
    /// # Errors
    /// When the network configuration is inconsistent, the batch size is 0 or a tensor cannot
    /// be created on `device`.
    pub fn new_on(net: &NetConfig, config: TrainConfig, device: &Device) -> Result<Self> {
        let model = Model::new_on(net, config.seed, device)?;
        Self::from_model(model, config)
    }

    /// A fresh trainer around an existing model (e.g. loaded weights to fine-tune), training
    /// on the model's device.
    ///
    /// # Errors
    /// When the batch size is 0 or no variable matches `config.trainable`.
    pub fn from_model(model: Model, config: TrainConfig) -> Result<Self> {
        for (field, value) in [
            ("batch_size", config.batch_size),
            ("eval_batch_size", config.eval_batch_size),
        ] {
            if value == 0 {
                return Err(Error::config(field, ConfigReason::TooSmall { value, min: 1 }));
            }
        }
        let mut vars = model.params().vars()?;
        if let Some(prefixes) = &config.trainable {
            vars.retain(|(name, _)| prefixes.iter().any(|p| name.starts_with(p.as_str())));
            if vars.is_empty() {
                return Err(Error::config(
                    "trainable",
                    ConfigReason::NoMatch {
                        prefixes: prefixes.clone(),
                    },
                ));
            }
        }
        let optimizer = AdamW::new(vars, config.optimizer);
        let rng = shuffle_rng(config.seed);
        let ema = config
            .ema_decay
            .map(|d| WeightAverage::new(model.params(), d))
            .transpose()?;
        Ok(Self {
            model,
            optimizer,
            state: LoopState {
                epoch: 0,
                step_in_epoch: 0,
                global_step: 0,
                epoch_rng_pos: rng.get_word_pos().to_string(),
                loss_sum: 0.0,
                loss_count: 0,
                history: Vec::new(),
                best: None,
            },
            rng,
            config,
            dir: None,
            ema,
        })
    }

    /// Writes checkpoints into `dir` (created when needed).
    #[must_use]
    pub fn with_checkpoint_dir(mut self, dir: impl Into<PathBuf>) -> Self {
        self.dir = Some(dir.into());
        self
    }

    /// Continues from `dir/last.safetensors` on the CPU, with checkpoints going on into `dir`.
    ///
    /// # Errors
    /// On IO failure or a file that is not a training checkpoint.
    pub fn resume(dir: &Path) -> Result<Self> {
        Self::resume_on(dir, &Device::Cpu)
    }

    /// [`Self::resume`] with the network and the optimizer state on `device` (a checkpoint
    /// written on any device resumes on any other).
    ///
    /// # Errors
    /// On IO failure, a file that is not a training checkpoint or a tensor that cannot be
    /// created on `device`.
    pub fn resume_on(dir: &Path, device: &Device) -> Result<Self> {
        let path = dir.join("last.safetensors");
        let bad = |reason: String| Error::Checkpoint {
            path: path.clone(),
            reason,
        };
        let (tensors, meta) = checkpoint::read_safetensors_on(&path, device)?;
        if meta.get(KIND_KEY).map(String::as_str) != Some(STATE_KIND) {
            return Err(bad("not a driving-net training checkpoint".into()));
        }
        let net = checkpoint::net_config_of(&path, &meta)?;
        let parse = |key: &str| {
            meta.get(key)
                .ok_or_else(|| bad(format!("no {key} in the metadata")))
        };
        let config: TrainConfig = serde_json::from_str(parse(TRAIN_CONFIG_KEY)?)
            .map_err(|e| bad(format!("{TRAIN_CONFIG_KEY}: {e}")))?;
        let state: LoopState = serde_json::from_str(parse(LOOP_STATE_KEY)?)
            .map_err(|e| bad(format!("{LOOP_STATE_KEY}: {e}")))?;
        let model = Model::new_on(&net, config.seed, device)?;
        let params: HashMap<String, Tensor> = tensors
            .iter()
            .filter_map(|(k, t)| k.strip_prefix("param.").map(|n| (n.to_string(), t.clone())))
            .collect();
        model.params().assign(&params).map_err(|e| bad(e.to_string()))?;
        let mut trainer = Self::from_model(model, config)?;
        trainer
            .optimizer
            .load_state(&tensors, state.global_step)
            .map_err(|e| bad(e.to_string()))?;
        if let Some(d) = trainer.config.ema_decay {
            let values: BTreeMap<String, Tensor> = tensors
                .iter()
                .filter_map(|(k, t)| k.strip_prefix("ema.").map(|n| (n.to_string(), t.clone())))
                .collect();
            let names = model_names(&trainer.model)?;
            if values.keys().ne(names.iter()) {
                return Err(bad(format!(
                    "ema_decay {d} but {} of {} ema.<name> tensors",
                    values.len(),
                    names.len()
                )));
            }
            trainer.ema = Some(WeightAverage::from_values(values, d)?);
        }
        trainer.state = state;
        trainer.dir = Some(dir.to_path_buf());
        Ok(trainer)
    }

    /// Steps done so far (counting those before a resume).
    #[must_use]
    pub fn global_step(&self) -> u64 {
        self.state.global_step
    }

    /// The model being trained.
    #[must_use]
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The training configuration.
    #[must_use]
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// Consumes the trainer, returning the model (with its latest raw weights, not the moving
    /// average; see [`Self::averaged_model_tensors`]).
    #[must_use]
    pub fn into_model(self) -> Model {
        self.model
    }

    /// The moving average of the weights, by name, when [`TrainConfig::ema_decay`] is set.
    #[must_use]
    pub fn averaged_model_tensors(&self) -> Option<&BTreeMap<String, Tensor>> {
        self.ema.as_ref().map(WeightAverage::values)
    }

    /// Runs `f` with the moving average in the model's variables (the raw weights put back
    /// afterwards, also when `f` fails), or with the raw weights where there is no average.
    fn with_deployed_weights<T>(&self, f: impl FnOnce(&Model) -> Result<T>) -> Result<T> {
        let Some(ema) = &self.ema else {
            return f(&self.model);
        };
        let raw: HashMap<String, Tensor> = self.model.params().tensors()?.into_iter().collect();
        self.model.params().assign(&ema.to_map())?;
        let out = f(&self.model);
        self.model.params().assign(&raw)?;
        out
    }

    /// Writes `last.safetensors` and `model.safetensors` (no-op without a directory).
    ///
    /// # Errors
    /// On IO failure.
    pub fn save_checkpoint(&self) -> Result<()> {
        let Some(dir) = &self.dir else {
            return Ok(());
        };
        let mut tensors: BTreeMap<String, Tensor> = self
            .model
            .params()
            .tensors()?
            .into_iter()
            .map(|(k, t)| (format!("param.{k}"), t))
            .collect();
        tensors.extend(self.optimizer.state_tensors()?);
        if let Some(ema) = &self.ema {
            tensors.extend(ema.values().iter().map(|(k, t)| (format!("ema.{k}"), t.clone())));
        }
        let mut meta = checkpoint::model_metadata(self.model.config())?;
        meta.insert(KIND_KEY.into(), STATE_KIND.into());
        meta.insert(TRAIN_CONFIG_KEY.into(), to_json(&self.config)?);
        meta.insert(LOOP_STATE_KEY.into(), to_json(&self.state)?);
        debug_assert!(meta.contains_key(NET_CONFIG_KEY));
        checkpoint::write_safetensors(&dir.join("last.safetensors"), &tensors, meta)?;
        self.with_deployed_weights(|m| m.save(&dir.join("model.safetensors")))
    }

    fn steps_per_epoch(&self, n: usize) -> usize {
        let b = self.config.batch_size;
        if self.config.drop_last {
            n / b
        } else {
            n.div_ceil(b)
        }
    }

    fn report(&self, completed: bool) -> TrainReport {
        TrainReport {
            completed,
            history: self.state.history.clone(),
            best: self.state.best,
            global_step: self.state.global_step,
        }
    }

    /// Trains until `config.epochs` epochs are done or `on_event` breaks.
    ///
    /// # Errors
    /// On an empty training set, a sample that cannot be read, a network failure or IO failure.
    pub fn fit(
        &mut self,
        train: &dyn SampleSource,
        val: Option<&dyn SampleSource>,
        on_event: &mut dyn FnMut(&Event) -> ControlFlow<()>,
    ) -> Result<TrainReport> {
        let n = train.len();
        let steps_per_epoch = self.steps_per_epoch(n);
        if steps_per_epoch == 0 {
            return Err(Error::NoBatch {
                samples: n,
                batch_size: self.config.batch_size,
            });
        }
        let total_steps = (steps_per_epoch * self.config.epochs) as u64;
        let base_lr = self.config.optimizer.lr;
        let mut lr = base_lr;
        while self.state.epoch < self.config.epochs {
            let epoch = self.state.epoch;
            train.start_epoch(epoch);
            let pos: u128 = self
                .state
                .epoch_rng_pos
                .parse()
                .map_err(|_| Error::CorruptState {
                    field: "epoch_rng_pos",
                    value: self.state.epoch_rng_pos.clone(),
                })?;
            self.rng.set_word_pos(pos);
            let order = permutation(&mut self.rng, n);
            while self.state.step_in_epoch < steps_per_epoch {
                let s = self.state.step_in_epoch;
                let idx = &order[s * self.config.batch_size..((s + 1) * self.config.batch_size).min(n)];
                let batch = load_batch_on(train, idx, self.model.device())?;
                lr = base_lr
                    * self
                        .config
                        .schedule
                        .factor(self.state.global_step, epoch, total_steps);
                let weights = if self.config.use_sample_weights {
                    batch.weights.clone()
                } else {
                    vec![1.0; idx.len()]
                };
                let pred = self.model.net().forward(&batch.images, &batch.instructions)?;
                let loss = weighted_mse(&pred, &batch.targets, &weights)?;
                let grads = loss.backward()?;
                self.optimizer.step(&grads, lr)?;
                if let Some(ema) = &mut self.ema {
                    ema.update(self.model.params())?;
                }
                let loss = f64::from(loss.to_scalar::<f32>()?);
                self.state.loss_sum += loss * idx.len() as f64;
                self.state.loss_count += idx.len() as u64;
                self.state.step_in_epoch += 1;
                self.state.global_step += 1;
                let flow = on_event(&Event::Step(StepStats {
                    epoch,
                    step_in_epoch: self.state.step_in_epoch,
                    steps_per_epoch,
                    global_step: self.state.global_step,
                    loss,
                    lr,
                }));
                let periodic = self
                    .config
                    .checkpoint_every_steps
                    .is_some_and(|k| k > 0 && self.state.global_step.is_multiple_of(k));
                if flow.is_break() {
                    self.save_checkpoint()?;
                    return Ok(self.report(false));
                }
                if periodic && self.state.step_in_epoch < steps_per_epoch {
                    self.save_checkpoint()?;
                }
            }
            let batch = self.config.eval_batch_size;
            let val_mse = match val {
                Some(v) => Some(self.with_deployed_weights(|m| evaluate_mse(m, v, batch))?),
                None => None,
            };
            let best = match (val_mse, self.state.best) {
                (Some(m), Some((_, b))) => m < b,
                (Some(_), None) => true,
                (None, _) => false,
            };
            if best && let Some(m) = val_mse {
                self.state.best = Some((epoch, m));
                if let Some(dir) = &self.dir {
                    self.with_deployed_weights(|m| m.save(&dir.join("best.safetensors")))?;
                }
            }
            let stats = EpochStats {
                epoch,
                train_loss: self.state.loss_sum / self.state.loss_count.max(1) as f64,
                val_mse,
                best,
                lr,
            };
            self.state.history.push(stats);
            self.state.epoch += 1;
            self.state.step_in_epoch = 0;
            self.state.loss_sum = 0.0;
            self.state.loss_count = 0;
            self.state.epoch_rng_pos = self.rng.get_word_pos().to_string();
            self.save_checkpoint()?;
            if on_event(&Event::Epoch(stats)).is_break() {
                return Ok(self.report(self.state.epoch >= self.config.epochs));
            }
        }
        Ok(self.report(true))
    }
}

/// The model's variable names, in order.
fn model_names(model: &Model) -> Result<Vec<String>> {
    Ok(model.params().vars()?.into_iter().map(|(k, _)| k).collect())
}

fn to_json<T: Serialize>(value: &T) -> Result<String> {
    serde_json::to_string(value).map_err(Error::Json)
}
