//! The train and open-loop stages: one model's training on SIL or SSIL targets, and its MSE on
//! the held-out test town.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context as _, bail};
use driving_net::{
    AdamWConfig, Device, EpochStats, Event, Labels, LrSchedule, Model, SampleSource as _, TrainConfig,
    Trainer, load_batch,
};
use serde::{Deserialize, Serialize};

use ackermann_geometry::{ViewOffset, view_label};

use super::config::{ModelSpec, Predictor, Supervision, TrainSettings};
use super::labels::Targets;
use super::predictions::{self, Prediction};
use super::samples::{ByteSamples, FrameTable, instruction_name};
use super::stage::StageCtx;
use crate::fsio::{progress_bar, write_atomic};

/// Where the networks train and run (`--device`): the CPU (the fused kernels), or CUDA device N
/// (every custom op's composite fallback; needs `ssil` built with `--features cuda`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ComputeDevice {
    /// The CPU.
    #[default]
    Cpu,
    /// CUDA device with this ordinal.
    Cuda(usize),
}

impl std::str::FromStr for ComputeDevice {
    type Err = String;

    /// `cpu`, `cuda` (device 0) or `cuda:N`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            other => other
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(|| format!("--device {s}: expected cpu, cuda or cuda:N")),
        }
    }
}

impl std::fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Cpu => write!(f, "cpu"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

impl ComputeDevice {
    /// Opens the device.
    ///
    /// # Errors
    /// When it cannot be opened, saying why (for CUDA: no driver or device, or an `ssil` built
    /// without the `cuda` feature).
    pub fn open(self) -> anyhow::Result<Device> {
        match self {
            Self::Cpu => Ok(Device::Cpu),
            Self::Cuda(n) => Device::new_cuda(n).map_err(|e| {
                anyhow::anyhow!(
                    "--device {self}: cannot open CUDA device {n}: {e} (an ssil built without the `cuda` feature \
                     has the CPU only: cargo build --release -p pipeline --features cuda, which needs nvcc and the \
                     CUDA headers)"
                )
            }),
        }
    }

    /// The stage-key part of the device: none on the CPU (so CPU runs keep their stages), its
    /// name elsewhere (its numerics differ in the last bits).
    #[must_use]
    pub fn key_input(self) -> Option<String> {
        (self != Self::Cpu).then(|| format!("device:{self}"))
    }
}

/// Set by Ctrl-C while a training runs: it stops at the next step and keeps its checkpoint.
pub static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// How many trainings are running (Ctrl-C then stops them gracefully; elsewhere it exits at
/// once: every output is written atomically and a stage without `stage.json` is never taken for
/// done).
pub static TRAINING: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Training steps left before the run stops as if interrupted (`u64::MAX`: never); for showing
/// and testing resume.
pub static STEPS_BEFORE_INTERRUPT: AtomicU64 = AtomicU64::new(u64::MAX);

/// One training drive as the train stage reads it.
pub struct TrainingDrive {
    /// Its frames.
    pub frames: FrameTable,
    /// Its pseudo labels (from its labels stage).
    pub targets: Targets,
}

/// The train stage's summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Training samples.
    pub train_samples: usize,
    /// Validation samples (from the ends of the training drives).
    pub val_samples: usize,
    /// Frames without a usable target (invalid pseudo label or no expert label).
    pub skipped_frames: usize,
    /// Frames left out because a perturbation pulse shaped their target (recordings with
    /// recoveries).
    #[serde(default)]
    pub perturbed_frames: usize,
    /// The training targets' mean per instruction (follow, left, right, straight), rad: the
    /// image-blind baseline the networks must beat.
    #[serde(default)]
    pub instruction_mean_rad: [Option<f64>; 4],
    /// Training samples flagged degenerate (down-weighted by `degenerate_weight`).
    pub degenerate_samples: usize,
    /// Training samples that are extra views off the recorded pose (`simulate.views`).
    #[serde(default)]
    pub view_samples: usize,
    /// Targets are divided by this for training (the training targets' standard deviation), rad.
    pub target_scale_rad: f64,
    /// Per-epoch statistics (losses in scaled units).
    pub history: Vec<EpochStats>,
    /// Best validation epoch and its MSE in rad² (against the model's own kind of labels).
    pub best_epoch: Option<usize>,
    /// Validation MSE of the kept model, rad².
    pub val_mse_rad2: Option<f64>,
    /// Whether this run resumed an interrupted one.
    pub resumed_from_step: Option<u64>,
    /// Median step time of this run, ms.
    pub median_step_ms: f64,
}

/// The target of every extracted frame of `drive` (`None`: no usable label).
fn targets_of(spec: &ModelSpec, drive: &TrainingDrive) -> anyhow::Result<Vec<Option<f64>>> {
    let frames = &drive.frames.index.frames;
    Ok(match spec.supervision {
        Supervision::Sil => frames.iter().map(|f| f.expert_sw_rad).collect(),
        Supervision::Ssil => {
            let name = match spec.predictor {
                Predictor::Ackermann => format!("ackermann_k{}", spec.k),
                Predictor::Pid => "pid".to_owned(),
            };
            let labels = drive
                .targets
                .steering_wheel_rad
                .get(&name)
                .with_context(|| format!("no {name} labels: add {} to labels.k", spec.k))?;
            let vehicle = match drive.targets.vehicle {
                Some(v) => Some(v.params()?),
                None => None,
            };
            frames
                .iter()
                .map(|f| {
                    let recorded = labels.get(f.index).copied().flatten()?;
                    let Some([right_m, yaw_right_rad]) = f.view else {
                        return Some(recorded);
                    };
                    // A view off the recorded pose: the steering back to the odometry's path.
                    let target = drive.targets.lookahead_m.get(f.index).copied().flatten()?;
                    let offset = ViewOffset {
                        right_m,
                        yaw_right_rad,
                    };
                    Some(view_label(recorded, target, offset, vehicle.as_ref()?))
                })
                .collect()
        }
    })
}

/// `own` targets kept only where the `twin`'s are usable too (`None`: no twin labels, all kept).
///
/// SIL against SSIL is a paired comparison: trained on the same samples, in the same batches and
/// with the same augmentation draws, the two models differ only in their targets. Without it SIL
/// also trains on the frames h2 cannot label (the car at rest, the last look-ahead of a drive),
/// a few per cent more samples, and every batch after the first such frame differs.
#[must_use]
pub fn paired(own: Vec<Option<f64>>, twin: Option<&[Option<f64>]>) -> Vec<Option<f64>> {
    let Some(twin) = twin else { return own };
    own.into_iter()
        .enumerate()
        .map(|(i, t)| t.filter(|_| twin.get(i).copied().flatten().is_some()))
        .collect()
}

/// The SSIL model (k = 1, Ackermann) that a SIL model is compared with.
fn ssil_twin(spec: &ModelSpec) -> ModelSpec {
    ModelSpec {
        supervision: Supervision::Ssil,
        k: 1,
        predictor: Predictor::Ackermann,
        ..*spec
    }
}

/// The frames whose applied steering shapes the SSIL target of `frame`: the target is the
/// label of frame `frame + lead` (`lead` = the actuator's lag in frames, plus k / 2 for the
/// Ackermann label of interval k), the motion over frames `frame + lead − k … frame + lead`, and
/// that motion still answers, through the same lag, the steering applied up to twice the lag
/// before it. A frame whose window holds a perturbed frame learns the pulse, not the expert: it
/// is left out. (Measured on the quick preset's drives, k = 1 with a 2-frame lag, against the
/// expert's command: the SSIL target's MSE is 0.044 rad² one frame after a pulse, 0.011 two
/// frames after, 0.007 three after, and 0.003–0.005 elsewhere.)
#[must_use]
pub fn shaped_by(frame: usize, lead: usize, k: usize) -> std::ops::RangeInclusive<usize> {
    let lag = lead.saturating_sub(k / 2);
    (frame + lead).saturating_sub(k + 2 * lag).min(frame)..=frame + lead
}

/// Whether frame `i` of a drive of `n` frames is held out for validation: the drive is cut into
/// stretches of `n / 20` frames (5 to 50), and a `fraction` of them, spread evenly over the
/// drive, is held out, so validation sees every part of it (its instructions in proportion)
/// rather than only its end.
#[must_use]
pub fn is_validation(i: usize, n: usize, fraction: f64) -> bool {
    let stretch = (n / 20).clamp(5, 50);
    let j = (i / stretch) as f64;
    // Stretch j is held out when the running count of held-out stretches steps up at it; the
    // half offset puts the first one near the drive's first 1 / (2 fraction) stretches.
    ((j + 1.0) * fraction + 0.5).floor() > (j * fraction + 0.5).floor()
}

/// Start from trained weights and update only some of them (Table V: a new head on frozen
/// features).
pub struct FineTune {
    /// `model.safetensors` to start from.
    pub init: PathBuf,
    /// Name prefixes of the variables to train (`head.`).
    pub trainable: Vec<String>,
}

/// Per instruction (follow, left, right, straight), from the sample `counts` of each, the loss
/// weight factor `n / (c · n_i)` for `n` samples of `c` instructions present, `n_i` of
/// instruction `i` (0 for an absent one): every present instruction's samples then sum to
/// `n / c`, and the mean factor over the samples is 1 (`train.balance_instructions`).
#[must_use]
pub fn instruction_balance(counts: [usize; 4]) -> [f32; 4] {
    let n: usize = counts.iter().sum();
    let present = counts.iter().filter(|&&c| c > 0).count();
    counts.map(|c| {
        if c == 0 {
            0.0
        } else {
            #[expect(
                clippy::cast_possible_truncation,
                reason = "f64 → f32 on purpose: a loss weight factor of the network's f32 samples"
            )]
            let f = (n as f64 / (present * c) as f64) as f32;
            f
        }
    })
}

/// One model's samples: the training and validation sets and what was left out.
struct SampleSets {
    train: ByteSamples,
    val: ByteSamples,
    skipped: usize,
    degenerate: usize,
    perturbed_frames: usize,
    view_samples: usize,
    /// Training targets' sum and count per instruction (follow, left, right, straight).
    sums: [f64; 4],
    counts: [usize; 4],
}

/// A training sample before its weight is final.
type Pending<'a> = (&'a FrameTable, usize, Labels);

impl SampleSets {
    /// The training targets' mean per instruction, rad.
    fn instruction_means(&self) -> [Option<f64>; 4] {
        std::array::from_fn(|j| (self.counts[j] > 0).then(|| self.sums[j] / self.counts[j] as f64))
    }
}

/// `(k, predictor name)` of the labels that shape a model's targets: its own for SSIL, the
/// k = 1 Ackermann twin's for SIL (which leaves out the same frames, [`shaped_by`]).
fn shaping_labels(spec: &ModelSpec) -> (usize, String) {
    match (spec.supervision, spec.predictor) {
        (Supervision::Ssil, Predictor::Ackermann) => (spec.k, format!("ackermann_k{}", spec.k)),
        (Supervision::Ssil, Predictor::Pid) => (1, "pid".to_owned()),
        (Supervision::Sil, _) => (1, "ackermann_k1".to_owned()),
    }
}

/// Splits one drive's frames into validation samples (pushed to `sets.val`) and pending
/// training samples; counts what is left out.
fn drive_samples<'a>(
    spec: &ModelSpec,
    settings: &TrainSettings,
    d: &'a TrainingDrive,
    sets: &mut SampleSets,
    train_pending: &mut Vec<Pending<'a>>,
) -> anyhow::Result<()> {
    let (k, predictor) = shaping_labels(spec);
    // Validation stretches are cut over the recorded frames; an extra view shares its
    // recorded frame's split (and is left out when that is validation: a view of a
    // validation frame would leak it into training, and its label is not recorded).
    let recorded: Vec<usize> = d
        .frames
        .index
        .frames
        .iter()
        .filter(|f| f.view.is_none())
        .map(|f| f.index)
        .collect();
    let n = recorded.len();
    let position = |index: usize| {
        recorded
            .binary_search(&index)
            .unwrap_or_else(|p| p.min(n.saturating_sub(1)))
    };
    let lead = d.targets.lead_frames.get(&predictor).copied().unwrap_or(0);
    let perturbed: Vec<usize> = d
        .frames
        .index
        .frames
        .iter()
        .filter(|f| f.perturbed)
        .map(|f| f.index)
        .collect();
    // SIL trains on exactly the frames its SSIL twin (k = 1) has a target for ([`paired`]).
    let own = targets_of(spec, d)?;
    let targets = match spec.supervision {
        Supervision::Sil => paired(own, targets_of(&ssil_twin(spec), d).ok().as_deref()),
        Supervision::Ssil => own,
    };
    for (i, target) in targets.into_iter().enumerate() {
        let frame = d.frames.index.frames[i].index;
        let window = shaped_by(frame, lead, k);
        if perturbed.iter().any(|p| window.contains(p)) {
            sets.perturbed_frames += 1;
            continue;
        }
        let Some(target) = target else {
            sets.skipped += 1;
            continue;
        };
        let flagged = spec.supervision == Supervision::Ssil
            && d.targets.degenerate.get(frame).copied().unwrap_or(false);
        #[expect(
            clippy::cast_possible_truncation,
            reason = "f64 → f32 on purpose: the network trains on f32 targets"
        )]
        let labels = Labels {
            instruction: d.frames.index.frames[i].instruction,
            target: target as f32,
            weight: if flagged { settings.degenerate_weight } else { 1.0 },
        };
        let view = d.frames.index.frames[i].view.is_some();
        if is_validation(position(frame), n, settings.validation_fraction) {
            if view {
                continue;
            }
            sets.val.push(&d.frames, i, labels)?;
        } else {
            sets.view_samples += usize::from(view);
            sets.degenerate += usize::from(flagged);
            let instruction = labels.instruction.min(3);
            sets.sums[instruction] += target;
            sets.counts[instruction] += 1;
            train_pending.push((&d.frames, i, labels));
        }
    }
    Ok(())
}

/// Every training drive's samples, with the instruction balance applied when set.
fn gather_samples(
    spec: &ModelSpec,
    settings: &TrainSettings,
    seed: u64,
    drives: &[TrainingDrive],
) -> anyhow::Result<SampleSets> {
    let shape = spec.net_config().backbone.input();
    let mut train = ByteSamples::new(shape);
    if settings.augment {
        train = train.with_augmentation(seed);
    }
    let mut sets = SampleSets {
        train,
        val: ByteSamples::new(shape),
        skipped: 0,
        degenerate: 0,
        perturbed_frames: 0,
        view_samples: 0,
        sums: [0.0; 4],
        counts: [0; 4],
    };
    // The training samples, pushed once their weights are final.
    let mut train_pending = Vec::new();
    for d in drives {
        drive_samples(spec, settings, d, &mut sets, &mut train_pending)?;
    }
    if settings.balance_instructions {
        // `counts` holds each instruction's training samples (the views included).
        let factors = instruction_balance(sets.counts);
        for p in &mut train_pending {
            p.2.weight *= factors[p.2.instruction.min(3)];
        }
    }
    for (frames, i, labels) in train_pending {
        sets.train.push(frames, i, labels)?;
    }
    if sets.train.len() < settings.batch_size.min(2) {
        bail!("{}: only {} training samples", spec.name(), sets.train.len());
    }
    Ok(sets)
}

/// The training targets' standard deviation (at least 0.05 rad): both sets are divided by it.
fn scale_targets(sets: &mut SampleSets) -> f64 {
    let targets: Vec<f64> = sets.train.labels().iter().map(|l| f64::from(l.target)).collect();
    let mean = targets.iter().sum::<f64>() / targets.len() as f64;
    let std = (targets.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / targets.len() as f64).sqrt();
    let scale = std.max(0.05);
    #[expect(
        clippy::cast_possible_truncation,
        reason = "f64 → f32 on purpose: the network's targets are f32"
    )]
    {
        sets.train.scale_targets(scale as f32);
        sets.val.scale_targets(scale as f32);
    }
    scale
}

/// The trainer's settings for `spec` under `settings` (its own `epochs` where it has them).
fn train_config(
    spec: &ModelSpec,
    settings: &TrainSettings,
    seed: u64,
    fine_tune: Option<&FineTune>,
) -> TrainConfig {
    TrainConfig {
        epochs: spec.epochs.unwrap_or(settings.epochs),
        batch_size: settings.batch_size,
        optimizer: AdamWConfig {
            lr: settings.lr,
            ..AdamWConfig::default()
        },
        schedule: LrSchedule::WarmupCosine {
            warmup_steps: settings.warmup_steps,
            final_fraction: 0.05,
        },
        seed,
        use_sample_weights: true,
        drop_last: false,
        checkpoint_every_steps: Some(settings.checkpoint_every_steps),
        eval_batch_size: 64,
        trainable: fine_tune.map(|f| f.trainable.clone()),
        ema_decay: settings.ema_decay,
    }
}

/// The trainer: resumed from the stage's checkpoint when this run resumes one (then also the
/// step it resumes from), else from `fine_tune`'s weights, else freshly initialised.
fn start_trainer(
    spec: &ModelSpec,
    config: &TrainConfig,
    fine_tune: Option<&FineTune>,
    device: &Device,
    ctx: &StageCtx,
    ckpt: &Path,
) -> anyhow::Result<(Trainer, Option<u64>)> {
    let net = spec.net_config();
    if ctx.resuming && ckpt.join("last.safetensors").is_file() {
        let t = Trainer::resume_on(ckpt, device)?;
        if t.config() != config || t.model().config() != &net {
            bail!("{}: checkpoint of another configuration", ckpt.display());
        }
        let step = t.global_step();
        return Ok((t, Some(step)));
    }
    let trainer = if let Some(f) = fine_tune {
        let model =
            Model::load_on(&f.init, device).with_context(|| format!("{}: cannot load", f.init.display()))?;
        if model.config() != &net {
            bail!("{}: a different network than {}", f.init.display(), spec.name());
        }
        Trainer::from_model(model, config.clone())?
    } else {
        Trainer::new_on(&net, config.clone(), device)?
    };
    Ok((trainer.with_checkpoint_dir(ckpt), None))
}

/// Runs the training with a progress bar, stopping gracefully on Ctrl-C (or the test hook's
/// step budget). Returns the report and every step's wall time, ms.
fn fit_with_progress(
    spec: &ModelSpec,
    trainer: &mut Trainer,
    sets: &SampleSets,
    total: usize,
    resumed_from_step: Option<u64>,
    ckpt: &Path,
) -> anyhow::Result<(driving_net::TrainReport, Vec<f64>)> {
    let bar = progress_bar(total, "steps", format!("train {}", spec.name()));
    bar.set_position(resumed_from_step.unwrap_or(0).min(total as u64));
    let mut step_ms = Vec::new();
    let mut last = std::time::Instant::now();
    let mut on_event = |e: &Event| {
        match e {
            Event::Step(s) => {
                step_ms.push(last.elapsed().as_secs_f64() * 1e3);
                bar.inc(1);
                bar.set_message(format!("loss {:.4}", s.loss));
                tracing::debug!(model = %spec.name(), step = s.global_step, loss = s.loss, lr = s.lr);
            }
            Event::Epoch(s) => {
                tracing::info!(model = %spec.name(), epoch = s.epoch, train_loss = s.train_loss, val = ?s.val_mse);
            }
        }
        last = std::time::Instant::now();
        let budget = STEPS_BEFORE_INTERRUPT.load(Ordering::Relaxed);
        if matches!(e, Event::Step(_)) && budget != u64::MAX {
            STEPS_BEFORE_INTERRUPT.store(budget.saturating_sub(1), Ordering::Relaxed);
        }
        if INTERRUPTED.load(Ordering::Relaxed) || STEPS_BEFORE_INTERRUPT.load(Ordering::Relaxed) == 0 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    };
    let val = (!sets.val.is_empty()).then_some(&sets.val as &dyn driving_net::SampleSource);
    TRAINING.fetch_add(1, Ordering::SeqCst);
    let report = trainer.fit(&sets.train, val, &mut on_event);
    TRAINING.fetch_sub(1, Ordering::SeqCst);
    let report = report?;
    bar.finish_and_clear();
    if !report.completed {
        bail!(
            "interrupted at step {} of {total}; the checkpoint in {} is kept and a rerun resumes from it",
            report.global_step,
            ckpt.display()
        );
    }
    step_ms.sort_by(f64::total_cmp);
    Ok((report, step_ms))
}

/// Trains `spec` on `drives` in the stage directory (from `fine_tune`'s weights when given); resumes an interrupted run of the same
/// stage. Returns the summary and the files to keep (`model.safetensors`, `history.json`, `policy.json`).
///
/// # Errors
/// On empty sets, network failures, IO failures, or an interruption (then the checkpoint is
/// kept and a rerun resumes).
pub fn train(
    spec: &ModelSpec,
    settings: &TrainSettings,
    seed: u64,
    drives: &[TrainingDrive],
    fine_tune: Option<&FineTune>,
    device: &Device,
    ctx: &StageCtx,
) -> anyhow::Result<(TrainSummary, Vec<PathBuf>)> {
    let mut sets = gather_samples(spec, settings, seed, drives)?;
    let scale = scale_targets(&mut sets);
    let config = train_config(spec, settings, seed, fine_tune);
    let ckpt = ctx.dir.join("checkpoints");
    let (mut trainer, resumed_from_step) = start_trainer(spec, &config, fine_tune, device, ctx, &ckpt)?;
    let total = sets.train.len().div_ceil(settings.batch_size) * config.epochs;
    let (report, step_ms) = fit_with_progress(spec, &mut trainer, &sets, total, resumed_from_step, &ckpt)?;
    let kept = if !sets.val.is_empty() && ckpt.join("best.safetensors").is_file() {
        ckpt.join("best.safetensors")
    } else {
        ckpt.join("model.safetensors")
    };
    let model_file = ctx.dir.join("model.safetensors");
    std::fs::copy(&kept, &model_file)
        .with_context(|| format!("{} → {}: cannot copy", kept.display(), model_file.display()))?;
    let history_file = ctx.dir.join("history.json");
    write_atomic(
        &history_file,
        serde_json::to_string_pretty(&report.history)?.as_bytes(),
    )?;
    let policy_file = ctx.dir.join("policy.json");
    write_atomic(
        &policy_file,
        serde_json::to_string_pretty(&PolicyInfo {
            target_scale_rad: scale,
            ..PolicyInfo::default()
        })?
        .as_bytes(),
    )?;
    Ok((
        TrainSummary {
            train_samples: sets.train.len(),
            val_samples: sets.val.len(),
            skipped_frames: sets.skipped,
            perturbed_frames: sets.perturbed_frames,
            instruction_mean_rad: sets.instruction_means(),
            degenerate_samples: sets.degenerate,
            view_samples: sets.view_samples,
            target_scale_rad: scale,
            best_epoch: report.best.map(|b| b.0),
            val_mse_rad2: report.best.map(|b| b.1 * scale * scale),
            history: report.history,
            resumed_from_step,
            median_step_ms: step_ms.get(step_ms.len() / 2).copied().unwrap_or(0.0),
        },
        vec![model_file, history_file, policy_file],
    ))
}

/// The open-loop stage's summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OpenLoopSummary {
    /// Test frames scored (those with an expert label).
    pub frames: usize,
    /// MSE of the steering-wheel angle against the expert's, rad².
    pub mse_rad2: f64,
    /// The same per instruction: (name, frames, MSE rad²).
    pub per_instruction: Vec<(String, usize, f64)>,
    /// MSE of always predicting 0 (the trivial baseline), rad².
    pub zero_baseline_mse_rad2: f64,
    /// MSE of predicting the training targets' mean for the frame's instruction, no image at
    /// all (the baseline a network must beat to show it uses the camera), rad².
    #[serde(default)]
    pub instruction_mean_baseline_mse_rad2: f64,
}

/// `policy.json` beside a trained `model.safetensors`: how to turn camera frames into its
/// input and its output into steering (`ssil drive` reads it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyInfo {
    /// The network's output × this = steering-wheel angle, rad (positive = right).
    pub target_scale_rad: f64,
    /// How pixels become inputs.
    pub input: String,
    /// Instruction indices.
    pub instructions: Vec<String>,
}

impl Default for PolicyInfo {
    fn default() -> Self {
        Self {
            target_scale_rad: 1.0,
            input: "RGB centre-cropped to the input aspect, resized, channel-major, value / 127.5 - 1".into(),
            instructions: ["follow", "left", "right", "straight"]
                .map(str::to_owned)
                .to_vec(),
        }
    }
}

/// A trained model and the scale of its output.
pub struct Policy {
    /// The network.
    pub model: Model,
    /// Multiplies the network's output to give radians.
    pub target_scale_rad: f64,
}

impl Policy {
    /// Loads `model.safetensors` of a train stage onto `device`.
    ///
    /// # Errors
    /// When the file cannot be read.
    pub fn load_on(path: &Path, target_scale_rad: f64, device: &Device) -> anyhow::Result<Self> {
        Ok(Self {
            model: Model::load_on(path, device)
                .with_context(|| format!("{}: cannot load", path.display()))?,
            target_scale_rad,
        })
    }
}

/// Scores `policy` on the test frames; writes `predictions.csv`.
///
/// # Errors
/// On network or IO failures, or a test drive without expert labels.
pub fn open_loop(
    policy: &Policy,
    test: &FrameTable,
    instruction_mean_rad: &[Option<f64>; 4],
    dir: &Path,
) -> anyhow::Result<(OpenLoopSummary, Vec<PathBuf>)> {
    let shape = policy.model.config().backbone.input();
    let mut set = ByteSamples::new(shape);
    let mut frames = Vec::new();
    for (i, f) in test.index.frames.iter().enumerate() {
        if let Some(t) = f.expert_sw_rad {
            #[expect(
                clippy::cast_possible_truncation,
                reason = "f64 → f32 on purpose: the network's targets are f32"
            )]
            set.push(
                test,
                i,
                Labels {
                    instruction: f.instruction,
                    target: t as f32,
                    weight: 1.0,
                },
            )?;
            frames.push(i);
        }
    }
    if set.is_empty() {
        bail!("the test drive has no expert labels");
    }
    let mut pred = Vec::with_capacity(set.len());
    let idx: Vec<usize> = (0..set.len()).collect();
    for chunk in idx.chunks(64) {
        let b = load_batch(&set, chunk)?;
        pred.extend(
            policy
                .model
                .predict(&b.images, &b.instructions)?
                .into_iter()
                .map(|p| f64::from(p) * policy.target_scale_rad),
        );
    }
    let mut rows = Vec::with_capacity(pred.len());
    let mut by_instr = [(0usize, 0f64); 4];
    let (mut se, mut se0, mut se_mean) = (0.0, 0.0, 0.0);
    for ((&i, l), p) in frames.iter().zip(set.labels()).zip(&pred) {
        let t = f64::from(l.target);
        se += (p - t).powi(2);
        se0 += t * t;
        se_mean += (instruction_mean_rad[l.instruction.min(3)].unwrap_or(0.0) - t).powi(2);
        let slot = &mut by_instr[l.instruction.min(3)];
        slot.0 += 1;
        slot.1 += (p - t).powi(2);
        let t_s = test.index.frames[i].t_ns as f64 * 1e-9;
        rows.push(Prediction {
            frame: i,
            t_s,
            instruction: instruction_name(l.instruction).to_owned(),
            expert_sw_rad: t,
            predicted_sw_rad: *p,
        });
    }
    let n = pred.len() as f64;
    let file = dir.join("predictions.csv");
    write_atomic(&file, predictions::to_csv(&rows).as_bytes())?;
    Ok((
        OpenLoopSummary {
            frames: pred.len(),
            mse_rad2: se / n,
            per_instruction: by_instr
                .iter()
                .enumerate()
                .filter(|(_, (c, _))| *c > 0)
                .map(|(k, (c, s))| (instruction_name(k).to_owned(), *c, s / *c as f64))
                .collect(),
            zero_baseline_mse_rad2: se0 / n,
            instruction_mean_baseline_mse_rad2: se_mean / n,
        },
        vec![file],
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sil_keeps_only_the_frames_its_ssil_twin_can_label() {
        let own = vec![Some(0.1), Some(0.2), None, Some(0.4), Some(0.5)];
        let twin = [None, Some(1.0), Some(1.0), Some(1.0)];
        // Frame 0: no twin label; 2: no own label; 4: past the twin's frames.
        assert_eq!(
            paired(own.clone(), Some(&twin)),
            vec![None, Some(0.2), None, Some(0.4), None]
        );
        assert_eq!(paired(own.clone(), None), own);
    }

    #[test]
    fn instruction_balance_gives_every_present_instruction_the_same_total_weight() {
        // 6 follow, 3 left, 1 straight, no right: each present instruction sums to 10 / 3.
        let codes = [0, 0, 0, 0, 0, 0, 1, 1, 1, 3];
        let f = instruction_balance([6, 3, 0, 1]);
        assert_eq!(f[2], 0.0, "an absent instruction gets no weight");
        for (i, n) in [(0, 6.0f32), (1, 3.0), (3, 1.0)] {
            assert!((f[i] * n - 10.0 / 3.0).abs() < 1e-5, "instruction {i}: {f:?}");
        }
        let mean: f32 = codes.iter().map(|&c| f[c]).sum::<f32>() / codes.len() as f32;
        assert!((mean - 1.0).abs() < 1e-6, "mean factor {mean}");
        // One instruction alone, or a balanced set, is left as it is.
        assert_eq!(instruction_balance([0, 0, 0, 2])[3], 1.0);
        assert_eq!(instruction_balance([5; 4]), [1.0; 4]);
    }
    use crate::pipeline::config::{Backbone, Conditioning};
    use crate::pipeline::labels::LabelVehicle;
    use crate::pipeline::samples::{FrameIndex, FrameMeta};
    use ackermann_geometry::{Lookahead, VehicleParams};

    fn meta(index: usize, expert: f64, view: Option<[f64; 2]>) -> FrameMeta {
        FrameMeta {
            index,
            t_ns: 0,
            instruction: 0,
            expert_sw_rad: Some(expert),
            measured_sw_rad: None,
            speed_mps: Some(10.0),
            perturbed: false,
            view,
        }
    }

    /// A straight drive: every recorded label 0, the look-ahead target straight ahead.
    #[test]
    fn a_view_shifted_right_on_a_straight_road_gets_the_look_ahead_arcs_left_turn() {
        let vehicle = VehicleParams::audi_q7_etron();
        let l = Lookahead::default().distance_m(10.0);
        let d = 0.7;
        let frames = FrameTable {
            index: FrameIndex {
                width: 1,
                height: 1,
                frames: vec![
                    meta(0, 0.0, None),
                    meta(1, 0.0, None),
                    meta(1, -0.4, Some([d, 0.0])),
                ],
                skipped: Vec::new(),
            },
            pixels: vec![0; 9],
        };
        let mut targets = Targets {
            lookahead_m: vec![Some([0.0, l]); 2],
            vehicle: Some(LabelVehicle::of(&vehicle)),
            ..Targets::default()
        };
        targets
            .steering_wheel_rad
            .insert("ackermann_k1".into(), vec![Some(0.0), Some(0.0)]);
        let drive = TrainingDrive { frames, targets };
        let ssil = ModelSpec::new(Backbone::Pilotnet, Conditioning::Caca, Supervision::Ssil);
        let t = targets_of(&ssil, &drive).expect("targets");
        let kappa = -2.0 * d / (l * l + d * d);
        let expected = vehicle.steering_from_wheel_angle((vehicle.wheelbase_m * kappa).atan());
        assert_eq!(t[0], Some(0.0));
        let view = t[2].expect("a view label");
        assert!(view < 0.0, "left turn: {view}");
        assert!((view - expected).abs() < 1e-12, "{view} vs {expected}");
        // SIL's label of the view is the expert's command from the view's pose.
        let sil = ModelSpec::new(Backbone::Pilotnet, Conditioning::Caca, Supervision::Sil);
        assert_eq!(targets_of(&sil, &drive).expect("targets")[2], Some(-0.4));
        // Without a look-ahead target (the drive's end) the view has no label.
        let mut end = drive;
        end.targets.lookahead_m[1] = None;
        assert_eq!(targets_of(&ssil, &end).expect("targets")[2], None);
    }

    #[test]
    fn devices_parse_and_only_a_non_cpu_one_joins_the_keys() {
        assert_eq!("cpu".parse::<ComputeDevice>(), Ok(ComputeDevice::Cpu));
        assert_eq!("cuda".parse::<ComputeDevice>(), Ok(ComputeDevice::Cuda(0)));
        assert_eq!("cuda:3".parse::<ComputeDevice>(), Ok(ComputeDevice::Cuda(3)));
        for bad in ["gpu", "cuda:", "cuda:x", "metal"] {
            let e = bad.parse::<ComputeDevice>().expect_err(bad);
            assert!(e.starts_with(&format!("--device {bad}")), "{e}");
        }
        assert_eq!(ComputeDevice::Cpu.key_input(), None);
        assert_eq!(
            ComputeDevice::Cuda(1).key_input().as_deref(),
            Some("device:cuda:1")
        );
        assert!(matches!(ComputeDevice::Cpu.open(), Ok(Device::Cpu)));
    }

    #[test]
    fn frames_shaped_by_a_pulse_through_the_lag_are_left_out() {
        // k = 1, lag 2 frames (lead 2): frame i's target is the motion i + 1 → i + 2, which the
        // steering applied from i − 3 on shapes.
        assert_eq!(shaped_by(10, 2, 1), 7..=12);
        let pulse = 20;
        let kept: Vec<usize> = (10..30)
            .filter(|&i| !shaped_by(i, 2, 1).contains(&pulse))
            .collect();
        assert_eq!(kept, [10, 11, 12, 13, 14, 15, 16, 17, 24, 25, 26, 27, 28, 29]);
        // k = 8 centred (lead 2 + 4): motion i − 2 → i + 6, shaped from i − 6 on.
        assert_eq!(shaped_by(10, 6, 8), 4..=16);
        // No lag, k = 1: the step into the frame.
        assert_eq!(shaped_by(10, 0, 1), 9..=10);
        assert_eq!(shaped_by(0, 2, 1), 0..=2);
    }

    #[test]
    fn validation_stretches_are_spread_over_the_drive_at_the_fraction() {
        let n = 1000;
        let held: Vec<bool> = (0..n).map(|i| is_validation(i, n, 0.15)).collect();
        let count = held.iter().filter(|h| **h).count();
        assert!((140..=160).contains(&count), "{count}");
        // Held out in every third of the drive (3 stretches of 20), not only at its end.
        for part in held.chunks(n.div_ceil(3)) {
            assert!(part.iter().any(|h| *h));
        }
        // Whole stretches: a held-out frame's stretch (50 frames) is held out entirely.
        assert!(
            held.chunks(50)
                .all(|c| c.iter().all(|h| *h) || c.iter().all(|h| !*h))
        );
    }
}
