//! `ssil pipeline`: SIL vs SSIL end to end on the embedded synthetic world.
//!
//! Stages, each cached by a content hash of its inputs and configuration ([`stage`]) under
//! `<out>/<stage>/…`:
//! 1. `simulate/<town>`: the expert drives each training town (LiDAR + camera, MCAP) and the
//!    held-out test town (camera only);
//! 2. `labels/<drive>`: LiDAR odometry (h1) on the recorded sweeps, pseudo labels (h2) for every
//!    k and the PID baseline, scored against the measured steering;
//! 3. `frames/<drive>`: the camera frames and recorded values, extracted once;
//! 4. `train/<model>`: each model on the expert's labels (SIL) or the pseudo labels (SSIL),
//!    validation on the ends of the training drives, resumable;
//! 5. `open-loop/<model>`: MSE against the expert on the test town;
//! 6. `closed-loop/<model>` (and `closed-loop/expert`): RC and DS on the test town's routes;
//! 7. the report (`report.md`, `report.json`, plots), rebuilt every run.
//!
//! The test town is never used for model selection: the kept checkpoint is the one with the
//! lowest validation MSE on the training towns.
//!
//! On recorded data (`--dataset nuscenes|a2d2|mcap|synthetic --root PATH`) stages 2–5 run on the
//! dataset's scenes instead: SIL learns the measured steering (or a bag's expert channel), the
//! test scenes come from the paper's split (or `data.test_scenes`), and there is no closed loop.
//! The first stages' keys there hold the dataset's path and scene identity rather than a hash
//! of gigabytes of sensor files; every later key is content-based.

mod code;
pub mod config;
pub mod drive;
pub mod labels;
pub mod learn;
mod plots;
mod predictions;
mod report;
mod samples;
pub mod shard;
mod simulate;
pub mod stage;

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

use ackermann_geometry::VehicleParams;
use anyhow::Context as _;
use clap::Args;
use dataset_mcap::Reference;

use self::config::{PipelineConfig, Supervision};
use self::drive::EvalPlan;
use self::labels::LabelsSummary;
use self::learn::{INTERRUPTED, Policy, STEPS_BEFORE_INTERRUPT, TrainingDrive};
use self::samples::{FrameIndexSummary, FrameTable};
use self::shard::{Shard, ShardPlan};
use self::stage::{Done, Rebuild, Runner, say};
use crate::fsio::{read_text, write_atomic};
use crate::simulate_cmd::{SimulateArgs, town_spec};
use crate::source::{ScanDataset, SourceOptions, open_driving};
use driving_sim::World;

/// Arguments of `ssil pipeline`.
#[derive(Debug, Args)]
pub struct PipelineArgs {
    /// Preset: `smoke` (seconds; what CI runs), `quick` (about 20 min on 2 cores: both backbones
    /// with CACA under SIL and SSIL) or `paper` (every comparison of the paper).
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// TOML file overriding any setting of the preset (unknown keys are errors).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Directory of the run (default `target/ssil/<preset>`); completed stages found there are
    /// reused, an interrupted training resumes.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Run on recorded data instead of the synthetic world (no closed loop there).
    #[arg(long, value_enum)]
    pub dataset: Option<ScanDataset>,
    /// The dataset's folder (or a bag / folder of bags for `mcap`).
    #[arg(long, requires = "dataset")]
    pub root: Option<PathBuf>,
    /// Reader settings (nuScenes version, MCAP topics).
    #[command(flatten)]
    pub source: SourceOptions,
    /// Force a stage and everything that reads its outputs: `all`, a kind of stage (`train`)
    /// or one stage (`train/pilotnet-caca-sil`).
    #[arg(long, value_name = "STAGE|all")]
    pub rebuild: Option<String>,
    /// Run nothing: list every stage as cached, stale (and why) or not yet run.
    #[arg(long, visible_alias = "list")]
    pub dry_run: bool,
    /// Run only shard I of N (0-based) of the data stages (simulation, labels, frames: a
    /// synthetic run's towns, a recorded run's scenes, item j in shard j mod N) and stop. Every
    /// shard writes into the same run directory; a run without `--shard` there then reuses
    /// their outputs, trains and reports (see `docs/scale.md`).
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Where the networks train and run: `cpu`, `cuda` or `cuda:N` (CUDA needs an `ssil` built
    /// with `--features cuda`). A non-CPU device joins the training and evaluation stages' keys.
    #[arg(long, default_value = "cpu", value_name = "DEVICE")]
    pub device: learn::ComputeDevice,
    /// Stop as if interrupted after this many training steps (shows and tests resuming).
    #[arg(long, hide = true)]
    pub interrupt_after_steps: Option<u64>,
}

/// What the data stages produced.
struct Prepared {
    /// Per training drive or scene: its name, labels stage and frames stage.
    train: Vec<(String, Done<LabelsSummary>, Done<FrameIndexSummary>)>,
    /// The test frames stages.
    test: Vec<Done<FrameIndexSummary>>,
    /// The closed-loop plans (synthetic data only): the test town's, and the training-town
    /// diagnostic's when asked for.
    plans: Option<(EvalPlan, Option<EvalPlan>)>,
    /// Vehicle of the labels.
    vehicle: VehicleParams,
    /// One line on where the data came from.
    source: String,
}

/// Runs the pipeline.
pub fn run(args: &PipelineArgs) -> anyhow::Result<()> {
    let cfg = PipelineConfig::load(&args.preset, args.config.as_deref())?;
    let out = args.out_dir.clone().unwrap_or_else(|| {
        let run = match args.dataset {
            None => args.preset.clone(),
            Some(kind) => format!("{}-{kind:?}", args.preset).to_lowercase(),
        };
        Path::new("target/ssil").join(run)
    });
    let rebuild = args.rebuild.as_deref().map(Rebuild::parse).transpose()?;
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    if !args.dry_run {
        write_atomic(&out.join("config.toml"), toml::to_string(&cfg)?.as_bytes())?;
    }
    if let (Some(shard), false) = (args.shard, args.dry_run) {
        shard::claim_plan(&out, shard, &shard_plan(args, &cfg, shard)?)?;
    }
    let runner = Runner::new(out.clone(), code::embedded().clone(), rebuild, args.dry_run);
    match run_stages(args, &cfg, &runner) {
        Err(e) if args.dry_run && e.downcast_ref::<stage::NotYetRun>().is_some() => {
            #[allow(clippy::print_stderr)]
            {
                eprintln!("dry run ends: {e}, and the stages after it need its outputs");
            }
        }
        other => other?,
    }
    if !runner.rebuild_matched() {
        anyhow::bail!(
            "--rebuild {}: no stage of this run has that name",
            args.rebuild.as_deref().unwrap_or_default()
        );
    }
    if args.shard.is_none() && !args.dry_run {
        // Every shard's outputs are in: the next sharded run of this directory starts afresh.
        shard::finish_plan(&out)?;
    }
    Ok(())
}

/// What every shard of a run must agree on: the settings, the data's identity and the code.
fn shard_plan(args: &PipelineArgs, cfg: &PipelineConfig, shard: Shard) -> anyhow::Result<ShardPlan> {
    let mut h = blake3::Hasher::new();
    h.update(b"ssil-shard-plan-v1\0");
    h.update(toml::to_string(cfg)?.as_bytes());
    h.update(b"\0");
    h.update(code::program_fingerprint(code::embedded()).hex.as_bytes());
    if let (Some(kind), Some(root)) = (args.dataset, &args.root) {
        let root = std::fs::canonicalize(root).unwrap_or_else(|_| root.clone());
        h.update(format!("\0{kind:?}\0{}\0{:?}", root.display(), args.source).as_bytes());
    }
    Ok(ShardPlan {
        count: shard.count,
        key: h.finalize().to_hex().to_string(),
    })
}

/// Every stage, then the report (not in a dry run).
fn run_stages(args: &PipelineArgs, cfg: &PipelineConfig, runner: &Runner) -> anyhow::Result<()> {
    let cfg = cfg.clone();
    let out = runner.out.clone();
    if let Some(n) = args.interrupt_after_steps {
        STEPS_BEFORE_INTERRUPT.store(n, Ordering::Relaxed);
    }
    // Ctrl-C during a training: stop at the next step with the checkpoint written (a second
    // Ctrl-C exits at once); anywhere else: exit at once (outputs are atomic, and a stage
    // without its `stage.json` is redone). A second handler cannot be installed: ignore that.
    let _ = ctrlc::set_handler(|| {
        if learn::TRAINING.load(Ordering::SeqCst) > 0 && !INTERRUPTED.swap(true, Ordering::Relaxed) {
            #[allow(clippy::print_stderr)]
            {
                eprintln!("\ninterrupt: stopping training at the next step (Ctrl-C again to quit now)");
            }
        } else {
            std::process::exit(130);
        }
    });
    let started = Instant::now();

    // First: a device that cannot open fails before any work (a dry run needs none).
    let compute = Compute {
        device: if args.dry_run {
            driving_net::Device::Cpu
        } else {
            args.device.open()?
        },
        key: args.device.key_input(),
    };
    let data = match (args.dataset, &args.root) {
        (None, _) => synthetic(&cfg, runner, args.shard)?,
        (Some(kind), Some(root)) => recorded(kind, root, &args.source, &cfg, runner, args.shard)?,
        (Some(_), None) => anyhow::bail!("--dataset needs --root"),
    };
    if let Some(shard) = args.shard {
        crate::fsio::say_line(&format!(
            "shard {shard}: its data stages are done ({} training {} and {} test {} of this run's); run without \
             --shard on {} to gather every shard's, train and report",
            data.train.len(),
            if args.dataset.is_some() {
                "scene(s)"
            } else {
                "drive(s)"
            },
            data.test.len(),
            if args.dataset.is_some() {
                "scene(s)"
            } else {
                "drive(s)"
            },
            out.display()
        ));
        return Ok(());
    }

    // Train, open loop, closed loop.
    let drives: Vec<TrainingDrive> = data
        .train
        .iter()
        .map(|(_, l, f)| {
            Ok(TrainingDrive {
                frames: FrameTable::load(&f.dir)?,
                targets: serde_json::from_str(&read_text(&l.path("targets.json"))?)
                    .context("targets.json")?,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let test_tables = data
        .test
        .iter()
        .map(|t| FrameTable::load(&t.dir))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let test_table = FrameTable::concat(&test_tables)?;
    let test_hashes: Vec<String> = data.test.iter().flat_map(Done::hashes).collect();
    // One chain per model (train → open loop → closed loop), one after another: run two at once
    // on 2 cores, each PilotNet step took 4× as long (495 against 125 ms). The drive MCAP is
    // recorded for the first SSIL model.
    let first_ssil = cfg.models.iter().position(|m| m.supervision == Supervision::Ssil);
    let ctx = ModelCtx {
        cfg: &cfg,
        compute: &compute,
        runner,
        data: &data,
        drives: &drives,
        test_table: &test_table,
        test_hashes: &test_hashes,
    };
    let mut models = Vec::new();
    let mut trained_files = Vec::new();
    for i in 0..cfg.models.len() {
        let m = model_chain(&ctx, i, first_ssil == Some(i))?;
        trained_files.push((m.spec, m.model_file.clone(), m.model_hash.clone()));
        models.push(m.result);
    }
    let (expert, expert_training_town) = match &data.plans {
        Some(plans) => {
            let (test, diag) = closed_loops(runner, "expert", None, &[], plans, &data.vehicle.name, false)?;
            (Some(test), diag)
        }
        None => (None, None),
    };

    let feature_learning = match (&data.plans, cfg.feature_learning.enabled) {
        (Some((test_plan, _)), true) => Some(feature_learning(
            &cfg,
            runner,
            &compute,
            test_plan,
            &trained_files,
        )?),
        _ => None,
    };

    if runner.dry_run() {
        return Ok(());
    }
    // Report.
    let report = report::Report {
        preset: args.preset.clone(),
        source: data.source.clone(),
        config: cfg.clone(),
        vehicle: data.vehicle.name.clone(),
        labels: data
            .train
            .iter()
            .map(|(n, l, _)| (n.clone(), l.summary.clone()))
            .collect(),
        test_frames: test_table.index.frames.len(),
        models,
        expert,
        expert_training_town,
        feature_learning,
        seconds: started.elapsed().as_secs_f64(),
        stage_times: runner.times(),
        code: report::CodeInfo {
            ssil_version: env!("CARGO_PKG_VERSION").to_owned(),
            fingerprint: code::program_fingerprint(code::embedded()).hex,
            git: stage::git_describe(),
            rustc: code::RUSTC.to_owned(),
        },
    };
    let label_dirs: Vec<PathBuf> = data.train.iter().map(|(_, l, _)| l.dir.clone()).collect();
    let written = report::write(&report, &out, &drives, &label_dirs)?;
    #[allow(clippy::print_stdout)] // the pipeline's report is its output
    {
        println!("{}", report::summary_lines(&report));
        for w in written {
            println!("wrote {}", w.display());
        }
    }
    Ok(())
}

/// What every model chain reads.
struct ModelCtx<'a> {
    cfg: &'a PipelineConfig,
    compute: &'a Compute,
    runner: &'a Runner,
    data: &'a Prepared,
    drives: &'a [TrainingDrive],
    test_table: &'a FrameTable,
    test_hashes: &'a [String],
}

/// The device the networks train and run on, and its part of the stage keys (none on the CPU).
struct Compute {
    device: driving_net::Device,
    key: Option<String>,
}

/// One trained and evaluated model.
struct ModelDone {
    spec: config::ModelSpec,
    model_file: PathBuf,
    model_hash: Vec<String>,
    result: report::ModelResult,
}

/// Model `i` of the configuration: train, open loop, closed loop (recording the drive MCAP
/// when `record`).
fn model_chain(c: &ModelCtx<'_>, i: usize, record: bool) -> anyhow::Result<ModelDone> {
    let (cfg, runner, data) = (c.cfg, c.runner, c.data);
    let spec = &cfg.models[i];
    let name = format!("train/{}", spec.name());
    let mut inputs: Vec<String> = data.train.iter().flat_map(|(_, _, f)| f.hashes()).collect();
    if spec.supervision == Supervision::Ssil {
        for (_, l, _) in &data.train {
            inputs.push(l.hash_of("targets.json")?);
        }
    }
    inputs.extend(c.compute.key.clone());
    let key_config = (spec, spec.net_config(), &cfg.train, cfg.seed);
    let trained = runner.run(&name, &key_config, &inputs, |ctx| {
        learn::train(
            spec,
            &cfg.train,
            spec.seed.or(cfg.train.seed).unwrap_or(cfg.seed),
            c.drives,
            None,
            &c.compute.device,
            ctx,
        )
    })?;
    let t = &trained.summary;
    say(
        &name,
        &trained,
        &format!(
            "{} train / {} val samples, {} epochs, val MSE {}, {:.0} ms/step{}",
            t.train_samples,
            t.val_samples,
            t.history.len(),
            t.val_mse_rad2.map_or("n/a".into(), |v| format!("{v:.4} rad²")),
            t.median_step_ms,
            t.resumed_from_step
                .map_or(String::new(), |s| format!(", resumed from step {s}"))
        ),
    );
    let model_file = trained.path("model.safetensors");
    let policy = Policy::load_on(&model_file, t.target_scale_rad, &c.compute.device)?;
    let mut model_hash = trained.hashes();
    model_hash.extend(c.compute.key.clone());

    let name = format!("open-loop/{}", spec.name());
    let open_inputs = [model_hash.clone(), c.test_hashes.to_vec()].concat();
    let means = t.instruction_mean_rad;
    let open = runner.run(&name, &means, &open_inputs, |ctx| {
        learn::open_loop(&policy, c.test_table, &means, &ctx.dir)
    })?;
    say(
        &name,
        &open,
        &format!(
            "test MSE {:.4} rad² over {} frames (predicting 0: {:.4}, the per-instruction mean: {:.4})",
            open.summary.mse_rad2,
            open.summary.frames,
            open.summary.zero_baseline_mse_rad2,
            open.summary.instruction_mean_baseline_mse_rad2
        ),
    );

    let (closed, closed_training_town) = match &data.plans {
        Some(plans) => {
            let (test, diag) = closed_loops(
                runner,
                &spec.name(),
                Some(&policy),
                &model_hash,
                plans,
                &data.vehicle.name,
                record,
            )?;
            (Some(test), diag)
        }
        None => (None, None),
    };
    Ok(ModelDone {
        spec: *spec,
        model_file: model_file.clone(),
        model_hash,
        result: report::ModelResult {
            spec: *spec,
            train: trained.summary,
            open_loop: open.summary,
            closed_loop: closed,
            closed_loop_training_town: closed_training_town,
            model_file,
        },
    })
}

/// Stages 1–3 on the synthetic world.
fn synthetic(cfg: &PipelineConfig, runner: &Runner, shard: Option<Shard>) -> anyhow::Result<Prepared> {
    let s = &cfg.simulate;
    // The simulated vehicle; its labels use the same parameters.
    let vehicle = VehicleParams::audi_q7_etron();
    let sim = |town: &str, routes: u64, seconds: f64, lidar_beams: u32, training: bool| SimulateArgs {
        town: town.to_owned(),
        seed: cfg.seed,
        routes,
        minutes: seconds / 60.0,
        lidar_beams,
        lidar_columns: s.lidar_columns,
        vehicle: "q7".into(),
        perturb: training && s.perturb,
        views: if training { s.views } else { 0 },
        view_every: s.view_every,
        camera_fov_deg: s.camera_fov_deg,
        out: PathBuf::new(),
    };
    // One after another: the simulator and the odometry already keep every core busy (run two
    // at once on 2 cores, each took twice as long).
    // The work items (`--shard`): each training town, then the test town.
    let owns = |item: usize| shard.is_none_or(|s| s.owns(item));
    let mut train = Vec::new();
    for (item, town) in s.train_towns.iter().enumerate() {
        if !owns(item) {
            continue;
        }
        let args = sim(town, s.routes_per_town, s.seconds_per_route, s.lidar_beams, true);
        let d = simulate::stage(runner, &format!("simulate/{}", stem(town)), &args)?;
        for drive in &simulate::drives(&d)? {
            let scene = stem(&drive.bag.to_string_lossy());
            let labels = labels::bag_stage(runner, &format!("labels/{scene}"), drive, &cfg.labels, &vehicle)?;
            let frames = samples::bag_frames_stage(runner, &scene, drive, Reference::Lidar)?;
            train.push((scene, labels, frames));
        }
    }
    let mut test_frames = Vec::new();
    if owns(s.train_towns.len()) {
        let test = simulate::stage(
            runner,
            &format!("simulate/{}", stem(&s.test_town)),
            &sim(&s.test_town, 1, s.test_seconds, 0, false),
        )?;
        let test_drive = simulate::drives(&test)?
            .into_iter()
            .next()
            .context("the test town recorded no drive")?;
        let test_scene = stem(&test_drive.bag.to_string_lossy());
        test_frames.push(samples::bag_frames_stage(
            runner,
            &test_scene,
            &test_drive,
            Reference::Camera,
        )?);
    }
    let plans = closed_loop_plans(cfg)?;
    Ok(Prepared {
        train,
        test: test_frames,
        plans: Some(plans),
        vehicle,
        source: format!(
            "Synthetic world, seed {}. Training towns {} ({} × {:.0} s each, LiDAR {} beams × {} columns{}{}); held-out test town {}",
            cfg.seed,
            s.train_towns.join(", "),
            s.routes_per_town,
            s.seconds_per_route,
            s.lidar_beams,
            s.lidar_columns,
            if s.perturb {
                ", perturbed with recoveries"
            } else {
                ""
            },
            if s.views > 0 {
                format!(
                    ", {} extra camera view(s) off the recorded pose every {} frames",
                    s.views, s.view_every
                )
            } else {
                String::new()
            },
            s.test_town
        ),
    })
}

/// The paper's test split of a dataset, as shipped in `datasets/`.
fn default_test_scenes(kind: ScanDataset) -> Option<Vec<String>> {
    let text = match kind {
        ScanDataset::Nuscenes => include_str!("../../../../datasets/nuscenes/ssil-test.txt"),
        ScanDataset::A2d2 => include_str!("../../../../datasets/a2d2/test.txt"),
        _ => return None,
    };
    Some(
        text.lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(str::to_owned)
            .collect(),
    )
}

/// Stages 2–3 on recorded data.
fn recorded(
    kind: ScanDataset,
    root: &Path,
    source: &SourceOptions,
    cfg: &PipelineConfig,
    runner: &Runner,
    shard: Option<Shard>,
) -> anyhow::Result<Prepared> {
    let ds = open_driving(kind, root, source)?;
    let mcap = kind
        .is_mcap()
        .then(|| samples::open_bag(root, Reference::Lidar, source.mcap_config()?))
        .transpose()?;
    let vehicle_name = cfg.data.vehicle.clone().unwrap_or_else(|| {
        if kind == ScanDataset::Nuscenes {
            "zoe"
        } else {
            "q7"
        }
        .to_owned()
    });
    let vehicle = VehicleParams::preset(&vehicle_name).with_context(|| {
        format!(
            "data.vehicle: unknown preset `{vehicle_name}` ({})",
            VehicleParams::PRESETS.join(", ")
        )
    })?;
    let scenes: Vec<String> = ds.scenes().iter().map(|s| s.name.clone()).collect();
    let test_names = match (&cfg.data.test_scenes, default_test_scenes(kind)) {
        (Some(t), _) => t.clone(),
        (None, Some(t)) => t,
        (None, None) => scenes.last().cloned().into_iter().collect(),
    };
    let test: Vec<usize> = (0..scenes.len())
        .filter(|&i| test_names.contains(&scenes[i]))
        .collect();
    let mut train: Vec<usize> = (0..scenes.len()).filter(|i| !test.contains(i)).collect();
    if let Some(m) = cfg.data.max_train_scenes {
        train.truncate(m);
    }
    if test.is_empty() || train.is_empty() {
        anyhow::bail!(
            "{}: {} scenes, {} of them test scenes: need at least one of each (set data.test_scenes)",
            root.display(),
            scenes.len(),
            test.len()
        );
    }
    let root_id = std::fs::canonicalize(root).unwrap_or_else(|_| root.to_path_buf());
    let identity = |i: usize| {
        (
            format!("{kind:?}"),
            root_id.display().to_string(),
            // every reader setting, so a new one cannot be left out of the key
            format!("{source:?}"),
            scenes[i].clone(),
            ds.scenes()[i].frames,
        )
    };
    let expert = |i: usize| -> Box<dyn Fn(usize) -> anyhow::Result<Option<f64>> + '_> {
        match &mcap {
            Some(bag) => Box::new(move |f| Ok(bag.expert_label(i, f)?.map(|e| e.steering_wheel_angle_rad))),
            None => Box::new(|_| Ok(None)),
        }
    };
    // The work items (`--shard`): the training scenes in order, then the test scenes.
    let owns = |item: usize| shard.is_none_or(|s| s.owns(item));
    let mut prepared = Vec::new();
    for (_, &i) in train.iter().enumerate().filter(|(item, _)| owns(*item)) {
        let scene = stem(&scenes[i]);
        let name = format!("labels/{scene}");
        let labels = labels::scene_stage(runner, &name, ds.as_ref(), i, &identity(i), &cfg.labels, &vehicle)?;
        let frames = samples::frames_stage(runner, &scene, &identity(i), |dir| {
            samples::extract(ds.as_ref(), i, expert(i).as_ref(), &[], samples::INPUT, dir)
        })?;
        prepared.push((scene, labels, frames));
    }
    let mut test_stages = Vec::new();
    for (_, &i) in test
        .iter()
        .enumerate()
        .filter(|(item, _)| owns(train.len() + item))
    {
        let scene = stem(&scenes[i]);
        test_stages.push(samples::frames_stage(runner, &scene, &identity(i), |dir| {
            samples::extract(ds.as_ref(), i, expert(i).as_ref(), &[], samples::INPUT, dir)
        })?);
    }
    Ok(Prepared {
        source: format!(
            "{kind:?} at {}: {} training scene(s), {} test scene(s) ({})",
            root.display(),
            train.len(),
            test.len(),
            test.iter()
                .map(|&i| scenes[i].as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        train: prepared,
        test: test_stages,
        plans: None,
        vehicle,
    })
}

/// The file stem of a town name or path (`town01`, `my-town`).
fn stem(s: &str) -> String {
    Path::new(s)
        .file_stem()
        .map_or_else(|| s.to_owned(), |x| x.to_string_lossy().into_owned())
}

/// The closed-loop stages of one policy (`None`: the expert): the test town's plan, recorded as
/// MCAP when `record`, and the training-town diagnostic's (`<label>-in-<town>`) when there is one.
fn closed_loops(
    runner: &Runner,
    label: &str,
    policy: Option<&Policy>,
    model_hash: &[String],
    (test_plan, diagnostic): &(EvalPlan, Option<EvalPlan>),
    vehicle: &str,
    record: bool,
) -> anyhow::Result<(drive::ClosedLoopSummary, Option<drive::ClosedLoopSummary>)> {
    let test = drive::stage(runner, label, policy, model_hash, test_plan, vehicle, record)?;
    let diag = match diagnostic {
        Some(plan) => Some(
            drive::stage(
                runner,
                &format!("{label}-in-{}", stem(&plan.town)),
                policy,
                model_hash,
                plan,
                vehicle,
                false,
            )?
            .summary,
        ),
        None => None,
    };
    Ok((test.summary, diag))
}

/// The closed loop's plans: the test town in each weather (each with its episode seed), and the
/// first training town in each weather of its training drives when the diagnostic is on.
fn closed_loop_plans(cfg: &PipelineConfig) -> anyhow::Result<(EvalPlan, Option<EvalPlan>)> {
    let c = &cfg.closed_loop;
    let test_world = World::new(&town_spec(&cfg.simulate.test_town)?, cfg.seed)?;
    let weathers = c
        .weathers
        .clone()
        .unwrap_or_else(|| test_world.weather_names().to_vec());
    let test = EvalPlan {
        town: cfg.simulate.test_town.clone(),
        routes: c.routes,
        route_length_m: c.route_length_m,
        episodes: weathers.into_iter().zip(cfg.seed..).collect(),
        stall_time_s: c.stall_time_s,
        episodes_in_turn: false,
        camera_fov_deg: cfg.simulate.camera_fov_deg,
    };
    let diagnostic = match (c.training_town_diagnostic, cfg.simulate.train_towns.first()) {
        (true, Some(town)) => {
            let world = World::new(&town_spec(town)?, cfg.seed)?;
            // Every weather it was trained in, with the same seed as its training drives (so
            // the same town layout), taking turns route by route: as many different routes as
            // drives, since one failed junction would otherwise cost a route in every weather.
            let weathers = crate::simulate_cmd::drive_weathers(&world, cfg.simulate.routes_per_town);
            Some(EvalPlan {
                town: town.clone(),
                routes: c.diagnostic_routes.unwrap_or(c.routes * weathers.len()),
                route_length_m: c.route_length_m,
                episodes: weathers.into_iter().map(|w| (w, cfg.seed)).collect(),
                stall_time_s: c.stall_time_s,
                episodes_in_turn: true,
                camera_fov_deg: cfg.simulate.camera_fov_deg,
            })
        }
        _ => None,
    };
    Ok((test, diagnostic))
}

/// Table V on the synthetic world: a small labelled drive with `feature_learning.vehicle`; SIL
/// on it alone against the SSIL features of the large pseudo-labelled set with a new head fitted
/// on it; both driven closed loop with that vehicle.
fn feature_learning(
    cfg: &PipelineConfig,
    runner: &Runner,
    compute: &Compute,
    plan: &EvalPlan,
    trained: &[(config::ModelSpec, PathBuf, Vec<String>)],
) -> anyhow::Result<report::FeatureLearningResult> {
    use self::config::{Conditioning, ModelSpec};
    let f = &cfg.feature_learning;
    let ssil = ModelSpec::new(f.backbone, Conditioning::Caca, Supervision::Ssil);
    let (_, features_file, features_hash) = trained
        .iter()
        // The first such model, whatever its own training seed or epochs (as `validate` accepts).
        .find(|(s, _, _)| {
            ModelSpec {
                seed: None,
                epochs: None,
                ..*s
            } == ssil
        })
        .with_context(|| format!("feature_learning: {} was not trained", ssil.name()))?;
    // A different episode seed: not a replay of a training drive.
    let seed = cfg.seed + 1000;
    let sim = simulate::stage(
        runner,
        &format!("simulate/{}-{}", stem(&f.town), f.vehicle),
        &SimulateArgs {
            town: f.town.clone(),
            seed,
            routes: 1,
            minutes: f.seconds / 60.0,
            lidar_beams: 0,
            lidar_columns: cfg.simulate.lidar_columns,
            vehicle: f.vehicle.clone(),
            perturb: false,
            views: 0,
            view_every: 2,
            camera_fov_deg: cfg.simulate.camera_fov_deg,
            out: PathBuf::new(),
        },
    )?;
    let drive = simulate::drives(&sim)?
        .into_iter()
        .next()
        .context("no small labelled drive")?;
    let scene = format!("{}-{}", stem(&drive.bag.to_string_lossy()), f.vehicle);
    let frames = samples::bag_frames_stage(runner, &scene, &drive, Reference::Camera)?;
    let small = [TrainingDrive {
        frames: FrameTable::load(&frames.dir)?,
        targets: labels::Targets::default(),
    }];
    let sil = ModelSpec::new(f.backbone, Conditioning::Caca, Supervision::Sil);
    let mut results = Vec::new();
    for (label, fine_tune) in [
        (format!("fl-{}-small", sil.name()), None),
        (
            format!("fl-{}-features-new-head", ssil.name()),
            Some(learn::FineTune {
                init: features_file.clone(),
                trainable: vec!["head.".into()],
            }),
        ),
    ] {
        let name = format!("train/{label}");
        let mut inputs = frames.hashes();
        if fine_tune.is_some() {
            inputs.extend(features_hash.iter().cloned());
        }
        inputs.extend(compute.key.clone());
        let key_config = (sil, &cfg.train, cfg.seed, fine_tune.is_some());
        let t = runner.run(&name, &key_config, &inputs, |ctx| {
            learn::train(
                &sil,
                &cfg.train,
                cfg.train.seed.unwrap_or(cfg.seed),
                &small,
                fine_tune.as_ref(),
                &compute.device,
                ctx,
            )
        })?;
        say(
            &name,
            &t,
            &format!(
                "{} train / {} val samples of the small set",
                t.summary.train_samples, t.summary.val_samples
            ),
        );
        let policy = Policy::load_on(
            &t.path("model.safetensors"),
            t.summary.target_scale_rad,
            &compute.device,
        )?;
        let mut hashes = t.hashes();
        hashes.extend(compute.key.clone());
        let closed = drive::stage(runner, &label, Some(&policy), &hashes, plan, &f.vehicle, false)?;
        results.push((label, t.summary, closed.summary));
    }
    let mut it = results.into_iter();
    let (sil_small, ssil_head) = (it.next().context("sil")?, it.next().context("ssil")?);
    Ok(report::FeatureLearningResult {
        vehicle: f.vehicle.clone(),
        small_frames: small[0].frames.index.frames.len(),
        sil_small,
        ssil_features_new_head: ssil_head,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_training_camera_drives_every_closed_loop_plan() {
        let mut cfg = PipelineConfig::preset("quick").unwrap();
        cfg.simulate.camera_fov_deg = 120.0;
        let (test, diagnostic) = closed_loop_plans(&cfg).unwrap();
        let diagnostic = diagnostic.expect("the quick preset drives the training-town diagnostic");
        assert_eq!(test.camera_fov_deg.to_bits(), 120f64.to_bits());
        assert_eq!(diagnostic.camera_fov_deg.to_bits(), 120f64.to_bits());
    }
}
