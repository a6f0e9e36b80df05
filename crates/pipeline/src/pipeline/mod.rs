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

pub mod config;
pub mod drive;
mod labels;
pub mod learn;
mod plots;
mod report;
mod samples;
pub mod stage;

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Instant;

use ackermann_geometry::VehicleParams;
use anyhow::Context as _;
use clap::Args;
use dataset_mcap::Reference;
use driving_sim::World;
use serde::Serialize;

use driving_net::ImageShape;

use self::config::{PipelineConfig, Supervision};
use self::labels::LabelsSummary;
use self::learn::{INTERRUPTED, Policy, STEPS_BEFORE_INTERRUPT, TrainingDrive};
use self::samples::{FrameIndexSummary, FrameTable};
use self::stage::Done;
use crate::fsio::{read_text, write_atomic};
use crate::odometry_cmd::{ScanDataset, SourceOptions, open_driving};
use crate::simulate_cmd::{RunSummary, SimulateArgs, sim_vehicle, simulate, town_spec};

/// Arguments of `ssil pipeline`.
#[derive(Debug, Args)]
pub struct PipelineArgs {
    /// Preset: `smoke` (seconds; what CI runs), `quick` (≤ 20 min on 2 cores: both backbones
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
    /// Stop as if interrupted after this many training steps (shows and tests resuming).
    #[arg(long, hide = true)]
    pub interrupt_after_steps: Option<u64>,
}

/// The input size of every pipeline network (both CPU presets): 3 × 64 × 256.
const INPUT: ImageShape = ImageShape {
    channels: 3,
    height: 64,
    width: 256,
};

/// What the data stages produced.
struct Prepared {
    /// Per training drive or scene: its name, labels stage and frames stage.
    train: Vec<(String, Done<LabelsSummary>, Done<FrameIndexSummary>)>,
    /// The test frames stages.
    test: Vec<Done<FrameIndexSummary>>,
    /// The test town, for the closed loop (synthetic data only).
    world: Option<World>,
    /// Vehicle of the labels.
    vehicle: VehicleParams,
    /// One line on where the data came from.
    source: String,
}

/// One line per stage on stderr, and the same in the log.
fn say<T>(stage: &str, done: &Done<T>, line: &str) {
    let tag = if done.cached { "cached" } else { "done" };
    tracing::info!(stage, cached = done.cached, "{line}");
    #[allow(clippy::print_stderr)] // the pipeline's stage summaries
    {
        eprintln!("[{tag:>6}] {stage}: {line}");
    }
}

const VERSION: &str = env!("CARGO_PKG_VERSION");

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
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    write_atomic(&out.join("config.toml"), toml::to_string(&cfg)?.as_bytes())?;
    if let Some(n) = args.interrupt_after_steps {
        STEPS_BEFORE_INTERRUPT.store(n, Ordering::Relaxed);
    }
    // Ctrl-C during a training: stop at the next step with the checkpoint written (a second
    // Ctrl-C exits at once); anywhere else: exit at once (outputs are atomic, and a stage
    // without its `stage.json` is redone). A second handler cannot be installed: ignore that.
    let _ = ctrlc::set_handler(|| {
        if learn::TRAINING.load(Ordering::Relaxed) && !INTERRUPTED.swap(true, Ordering::Relaxed) {
            #[allow(clippy::print_stderr)]
            {
                eprintln!("\ninterrupt: stopping training at the next step (Ctrl-C again to quit now)");
            }
        } else {
            std::process::exit(130);
        }
    });
    let started = Instant::now();

    let data = match (args.dataset, &args.root) {
        (None, _) => synthetic(&cfg, &out)?,
        (Some(kind), Some(root)) => recorded(kind, root, &args.source, &cfg, &out)?,
        (Some(_), None) => anyhow::bail!("--dataset needs --root"),
    };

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
    let mut models = Vec::new();
    let mut recorded_mcap = false;
    let mut trained_files = Vec::new();
    for spec in &cfg.models {
        let name = format!("train/{}", spec.name());
        let mut inputs: Vec<String> = data.train.iter().flat_map(|(_, _, f)| f.hashes()).collect();
        if spec.supervision == Supervision::Ssil {
            inputs.extend(data.train.iter().flat_map(|(_, l, _)| {
                l.outputs
                    .iter()
                    .filter(|o| o.path == "targets.json")
                    .map(|o| o.blake3.clone())
                    .collect::<Vec<_>>()
            }));
        }
        let key = stage::key(
            &name,
            &(spec, spec.net_config(), &cfg.train, cfg.seed, VERSION),
            &inputs,
        )?;
        let trained = stage::run(&name, &out.join(&name), &key, |ctx| {
            learn::train(spec, &cfg.train, cfg.seed, &drives, None, ctx)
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
        let policy = Policy::load(&model_file, t.target_scale_rad)?;
        let model_hash = trained.hashes();

        let name = format!("open-loop/{}", spec.name());
        let key = stage::key(
            &name,
            &VERSION,
            &[model_hash.clone(), test_hashes.clone()].concat(),
        )?;
        let open = stage::run(&name, &out.join(&name), &key, |ctx| {
            learn::open_loop(&policy, &test_table, &ctx.dir)
        })?;
        say(
            &name,
            &open,
            &format!(
                "test MSE {:.4} rad² over {} frames (predicting 0: {:.4})",
                open.summary.mse_rad2, open.summary.frames, open.summary.zero_baseline_mse_rad2
            ),
        );

        let closed = match &data.world {
            Some(world) => {
                let record = !recorded_mcap && spec.supervision == Supervision::Ssil;
                recorded_mcap |= record;
                let vehicle = &data.vehicle.name;
                Some(
                    closed_loop_stage(
                        &out,
                        &spec.name(),
                        Some(&policy),
                        &model_hash,
                        &cfg,
                        world,
                        vehicle,
                        record,
                    )?
                    .summary,
                )
            }
            None => None,
        };
        trained_files.push((*spec, model_file.clone(), model_hash.clone()));
        models.push(report::ModelResult {
            spec: *spec,
            train: trained.summary,
            open_loop: open.summary,
            closed_loop: closed,
            model_file,
        });
    }
    let expert = match &data.world {
        Some(world) => Some(
            closed_loop_stage(&out, "expert", None, &[], &cfg, world, &data.vehicle.name, false)?.summary,
        ),
        None => None,
    };

    let feature_learning = match (&data.world, cfg.feature_learning.enabled) {
        (Some(world), true) => Some(feature_learning(&cfg, &out, world, &trained_files)?),
        _ => None,
    };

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
        feature_learning,
        seconds: started.elapsed().as_secs_f64(),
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

/// Stages 1–3 on the synthetic world.
fn synthetic(cfg: &PipelineConfig, out: &Path) -> anyhow::Result<Prepared> {
    let s = &cfg.simulate;
    // The simulated vehicle; its labels use the same parameters.
    let vehicle = VehicleParams::audi_q7_etron();
    let sim = |town: &str, routes: u64, seconds: f64, lidar_beams: u32| SimulateArgs {
        town: town.to_owned(),
        seed: cfg.seed,
        routes,
        minutes: seconds / 60.0,
        lidar_beams,
        lidar_columns: s.lidar_columns,
        vehicle: "q7".into(),
        out: PathBuf::new(),
    };
    let mut bags = Vec::new();
    for town in &s.train_towns {
        let d = sim_stage(
            out,
            &format!("simulate/{}", stem(town)),
            &sim(town, s.routes_per_town, s.seconds_per_route, s.lidar_beams),
        )?;
        for (r, hash) in d.summary.iter().zip(d.hashes()) {
            bags.push((r.bag.clone(), hash));
        }
    }
    let test = sim_stage(
        out,
        &format!("simulate/{}", stem(&s.test_town)),
        &sim(&s.test_town, 1, s.test_seconds, 0),
    )?;
    let test_bag = test
        .summary
        .first()
        .context("the test town recorded no drive")?
        .bag
        .clone();

    let mut train = Vec::new();
    for (bag, hash) in &bags {
        let drive = stem(&bag.to_string_lossy());
        let name = format!("labels/{drive}");
        let key = stage::key(
            &name,
            &(&cfg.labels, &vehicle.name, VERSION),
            std::slice::from_ref(hash),
        )?;
        let labels = stage::run(&name, &out.join(&name), &key, |ctx| {
            let ds = samples::open_bag(bag, Reference::Lidar, dataset_mcap::ReaderConfig::ssil())?;
            labels::run(&ds, 0, &cfg.labels.odometry, &cfg.labels.k, &vehicle, &ctx.dir)
        })?;
        say_labels(&name, &labels);
        let frames = bag_frames_stage(out, &drive, bag, hash, Reference::Lidar)?;
        train.push((drive, labels, frames));
    }
    let test_drive = stem(&test_bag.to_string_lossy());
    let test_hash = test.hashes()[0].clone();
    let test_frames = bag_frames_stage(out, &test_drive, &test_bag, &test_hash, Reference::Camera)?;
    let world = World::new(&town_spec(&s.test_town)?, cfg.seed)?;
    Ok(Prepared {
        train,
        test: vec![test_frames],
        world: Some(world),
        vehicle,
        source: format!(
            "Synthetic world, seed {}. Training towns {} ({} × {:.0} s each, LiDAR {} beams × {} columns); held-out test town {}",
            cfg.seed,
            s.train_towns.join(", "),
            s.routes_per_town,
            s.seconds_per_route,
            s.lidar_beams,
            s.lidar_columns,
            s.test_town
        ),
    })
}

/// A simulate stage: `args` (its `out` ignored) drive the expert and record MCAP into the
/// stage directory; the stage is keyed by the arguments.
fn sim_stage(out: &Path, name: &str, args: &SimulateArgs) -> anyhow::Result<Done<Vec<RunSummary>>> {
    let key = stage::key(name, &(args, VERSION), &[])?;
    let done = stage::run(name, &out.join(name), &key, |ctx| {
        let runs = simulate(&SimulateArgs {
            out: ctx.dir.clone(),
            ..args.clone()
        })?;
        let files = runs.iter().map(|r| r.bag.clone()).collect();
        Ok((runs, files))
    })?;
    let frames: usize = done.summary.iter().map(|r| r.frames).sum();
    #[allow(clippy::cast_precision_loss)]
    let rc =
        done.summary.iter().map(|r| r.route_completion_pct).sum::<f64>() / done.summary.len().max(1) as f64;
    say(
        name,
        &done,
        &format!(
            "{} drive(s), {frames} frames, vehicle {}, expert RC {rc:.1} %",
            done.summary.len(),
            args.vehicle
        ),
    );
    Ok(done)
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
    out: &Path,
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
    let mut prepared = Vec::new();
    for &i in &train {
        let scene = stem(&scenes[i]);
        let name = format!("labels/{scene}");
        let key = stage::key(&name, &(&cfg.labels, &vehicle.name, identity(i), VERSION), &[])?;
        let labels = stage::run(&name, &out.join(&name), &key, |ctx| {
            labels::run(
                ds.as_ref(),
                i,
                &cfg.labels.odometry,
                &cfg.labels.k,
                &vehicle,
                &ctx.dir,
            )
        })?;
        say_labels(&name, &labels);
        let frames = frames_stage(out, &scene, &identity(i), |dir| {
            samples::extract(ds.as_ref(), i, expert(i).as_ref(), INPUT, dir)
        })?;
        prepared.push((scene, labels, frames));
    }
    let mut test_stages = Vec::new();
    for &i in &test {
        let scene = stem(&scenes[i]);
        test_stages.push(frames_stage(out, &scene, &identity(i), |dir| {
            samples::extract(ds.as_ref(), i, expert(i).as_ref(), INPUT, dir)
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
        world: None,
        vehicle,
    })
}

fn say_labels(name: &str, d: &Done<LabelsSummary>) {
    let o = &d.summary.odometry;
    let k1 = d
        .summary
        .scores
        .iter()
        .find(|x| x.source == "odometry" && x.predictor == "ackermann_k1");
    say(
        name,
        d,
        &format!(
            "{} sweeps, APE {}, RPE {}, {} degenerate; k=1 label MSE {}",
            o.frames,
            o.ape_m.map_or("n/a".into(), |v| format!("{v:.3} m")),
            o.rpe_m.map_or("n/a".into(), |v| format!("{v:.4} m/frame")),
            o.degenerate,
            k1.map_or("n/a".into(), |x| format!("{:.5} rad²", x.mse_rad2))
        ),
    );
}

/// The file stem of a town name or path (`town01`, `my-town`).
fn stem(s: &str) -> String {
    Path::new(s)
        .file_stem()
        .map_or_else(|| s.to_owned(), |x| x.to_string_lossy().into_owned())
}

/// The frames stage of one of our simulated bags (content hash `hash`), SIL labels from its
/// expert channel; `reference` as in [`samples::open_bag`].
fn bag_frames_stage(
    out: &Path,
    scene: &str,
    bag: &Path,
    hash: &str,
    reference: Reference,
) -> anyhow::Result<Done<FrameIndexSummary>> {
    frames_stage(
        out,
        scene,
        &(hash, format!("{reference:?}").to_lowercase()),
        |dir| {
            let ds = samples::open_bag(bag, reference, dataset_mcap::ReaderConfig::ssil())?;
            let expert = |i| Ok(ds.expert_label(0, i)?.map(|e| e.steering_wheel_angle_rad));
            samples::extract(&ds, 0, &expert, INPUT, dir)
        },
    )
}

fn frames_stage(
    out: &Path,
    scene: &str,
    input: &impl Serialize,
    extract: impl FnOnce(&Path) -> anyhow::Result<(samples::FrameIndex, Vec<PathBuf>)>,
) -> anyhow::Result<Done<FrameIndexSummary>> {
    let name = format!("frames/{scene}");
    let key = stage::key(&name, &(input, INPUT, VERSION), &[])?;
    let d = stage::run(&name, &out.join(&name), &key, |ctx| {
        let (index, files) = extract(&ctx.dir)?;
        Ok((FrameIndexSummary::of(&index), files))
    })?;
    let skipped = if d.summary.skipped > 0 {
        format!(", {} left out (see frames.json)", d.summary.skipped)
    } else {
        String::new()
    };
    say(
        &name,
        &d,
        &format!(
            "{} frames of {}×{}{skipped}",
            d.summary.frames, d.summary.width, d.summary.height
        ),
    );
    Ok(d)
}

#[allow(clippy::too_many_arguments)] // the stage's inputs, each used once in its key
fn closed_loop_stage(
    out: &Path,
    label: &str,
    policy: Option<&Policy>,
    model_hash: &[String],
    cfg: &PipelineConfig,
    world: &World,
    vehicle: &str,
    record: bool,
) -> anyhow::Result<Done<drive::ClosedLoopSummary>> {
    let name = format!("closed-loop/{label}");
    let key = stage::key(
        &name,
        &(
            &cfg.closed_loop,
            &cfg.simulate.test_town,
            cfg.seed,
            vehicle,
            record,
            VERSION,
        ),
        model_hash,
    )?;
    let cl = &cfg.closed_loop;
    let d = stage::run(&name, &out.join(&name), &key, |ctx| {
        let v = sim_vehicle(vehicle)?;
        drive::run(world, &v, policy, cl, record, label, &ctx.dir)
    })?;
    say(
        &name,
        &d,
        &format!(
            "{} routes: RC {:.1} %, DS {:.1} %",
            d.summary.routes.len(),
            d.summary.route_completion_pct,
            d.summary.driving_score_pct
        ),
    );
    Ok(d)
}

/// Table V on the synthetic world: a small labelled drive with `feature_learning.vehicle`; SIL
/// on it alone against the SSIL features of the large pseudo-labelled set with a new head fitted
/// on it; both driven closed loop with that vehicle.
fn feature_learning(
    cfg: &PipelineConfig,
    out: &Path,
    world: &World,
    trained: &[(config::ModelSpec, PathBuf, Vec<String>)],
) -> anyhow::Result<report::FeatureLearningResult> {
    use self::config::{Conditioning, ModelSpec};
    let f = &cfg.feature_learning;
    let ssil = ModelSpec::new(f.backbone, Conditioning::Caca, Supervision::Ssil);
    let (_, features_file, features_hash) = trained
        .iter()
        .find(|(s, _, _)| *s == ssil)
        .with_context(|| format!("feature_learning: {} was not trained", ssil.name()))?;
    // A different episode seed: not a replay of a training drive.
    let seed = cfg.seed + 1000;
    let sim = sim_stage(
        out,
        &format!("simulate/{}-{}", stem(&f.town), f.vehicle),
        &SimulateArgs {
            town: f.town.clone(),
            seed,
            routes: 1,
            minutes: f.seconds / 60.0,
            lidar_beams: 0,
            lidar_columns: cfg.simulate.lidar_columns,
            vehicle: f.vehicle.clone(),
            out: PathBuf::new(),
        },
    )?;
    let bag = sim
        .summary
        .first()
        .context("no small labelled drive")?
        .bag
        .clone();
    let scene = format!("{}-{}", stem(&bag.to_string_lossy()), f.vehicle);
    let frames = bag_frames_stage(out, &scene, &bag, &sim.hashes()[0], Reference::Camera)?;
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
        let key = stage::key(
            &name,
            &(sil, &cfg.train, cfg.seed, fine_tune.is_some(), VERSION),
            &inputs,
        )?;
        let t = stage::run(&name, &out.join(&name), &key, |ctx| {
            learn::train(&sil, &cfg.train, cfg.seed, &small, fine_tune.as_ref(), ctx)
        })?;
        say(
            &name,
            &t,
            &format!(
                "{} train / {} val samples of the small set",
                t.summary.train_samples, t.summary.val_samples
            ),
        );
        let policy = Policy::load(&t.path("model.safetensors"), t.summary.target_scale_rad)?;
        let closed = closed_loop_stage(
            out,
            &label,
            Some(&policy),
            &t.hashes(),
            cfg,
            world,
            &f.vehicle,
            false,
        )?;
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
