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

pub mod config;
mod drive;
mod labels;
mod learn;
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

use self::config::{PipelineConfig, Supervision};
use self::learn::{INTERRUPTED, Policy, STEPS_BEFORE_INTERRUPT, TrainingDrive};
use self::samples::FrameTable;
use self::stage::Done;
use crate::fsio::write_atomic;
use crate::simulate_cmd::{RunSummary, SimulateArgs, simulate, town_spec};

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
    /// Stop as if interrupted after this many training steps (shows and tests resuming).
    #[arg(long, hide = true)]
    pub interrupt_after_steps: Option<u64>,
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

/// The vehicle the simulator drives (its labels must use the same parameters).
fn sim_vehicle() -> VehicleParams {
    VehicleParams::audi_q7_etron()
}

#[derive(Serialize)]
struct SimKey<'a> {
    town: &'a str,
    seed: u64,
    routes: u64,
    seconds: f64,
    lidar_beams: u32,
    lidar_columns: usize,
    version: &'a str,
}

/// Runs the pipeline.
pub fn run(args: &PipelineArgs) -> anyhow::Result<()> {
    let cfg = PipelineConfig::load(&args.preset, args.config.as_deref())?;
    let out = args
        .out_dir
        .clone()
        .unwrap_or_else(|| Path::new("target/ssil").join(&args.preset));
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    write_atomic(&out.join("config.toml"), toml::to_string(&cfg)?.as_bytes())?;
    if let Some(n) = args.interrupt_after_steps {
        STEPS_BEFORE_INTERRUPT.store(n, Ordering::Relaxed);
    }
    // Ctrl-C: stop at the next training step or frame, keeping the checkpoint. A second
    // handler cannot be installed (tests call `run` more than once): ignore that.
    let _ = ctrlc::set_handler(|| INTERRUPTED.store(true, Ordering::Relaxed));
    let started = Instant::now();
    let version = env!("CARGO_PKG_VERSION");
    let vehicle = sim_vehicle();
    let s = &cfg.simulate;

    // 1. Simulate.
    let sim_stage =
        |town: &str, routes: u64, seconds: f64, beams: u32| -> anyhow::Result<Done<Vec<RunSummary>>> {
            let key_cfg = SimKey {
                town,
                seed: cfg.seed,
                routes,
                seconds,
                lidar_beams: beams,
                lidar_columns: s.lidar_columns,
                version,
            };
            let name = format!("simulate/{}", stem(town));
            let dir = out.join(&name);
            let key = stage::key(&name, &key_cfg, &[])?;
            let done = stage::run(&name, &dir, &key, |ctx| {
                let runs = simulate(&SimulateArgs {
                    town: town.to_owned(),
                    seed: cfg.seed,
                    routes,
                    minutes: seconds / 60.0,
                    lidar_beams: beams,
                    lidar_columns: s.lidar_columns,
                    out: ctx.dir.clone(),
                })?;
                let files = runs.iter().map(|r| r.bag.clone()).collect();
                Ok((runs, files))
            })?;
            let frames: usize = done.summary.iter().map(|r| r.frames).sum();
            let rc = done.summary.iter().map(|r| r.route_completion_pct).sum::<f64>()
                / done.summary.len().max(1) as f64;
            say(
                &name,
                &done,
                &format!(
                    "{} drive(s), {frames} frames, expert RC {rc:.1} %",
                    done.summary.len()
                ),
            );
            Ok(done)
        };
    let mut train_bags = Vec::new();
    for town in &s.train_towns {
        let d = sim_stage(town, s.routes_per_town, s.seconds_per_route, s.lidar_beams)?;
        for (i, r) in d.summary.iter().enumerate() {
            let hash = d.hashes()[i].clone();
            train_bags.push((r.bag.clone(), hash));
        }
    }
    let test = sim_stage(&s.test_town, 1, s.test_seconds, 0)?;
    let test_bag = test
        .summary
        .first()
        .context("the test town recorded no drive")?
        .bag
        .clone();

    // 2. Odometry and labels; 3. frames.
    let mut label_stages = Vec::new();
    let mut frame_stages = Vec::new();
    for (bag, hash) in &train_bags {
        let drive = stem(&bag.to_string_lossy());
        let name = format!("labels/{drive}");
        let key = stage::key(
            &name,
            &(&cfg.labels, &vehicle.name, version),
            std::slice::from_ref(hash),
        )?;
        let d = stage::run(&name, &out.join(&name), &key, |ctx| {
            labels::run(bag, &cfg.labels.odometry, &cfg.labels.k, &vehicle, &ctx.dir)
        })?;
        let o = &d.summary.odometry;
        let k1 = d
            .summary
            .scores
            .iter()
            .find(|x| x.source == "odometry" && x.predictor == "ackermann_k1");
        say(
            &name,
            &d,
            &format!(
                "{} sweeps, APE {:.3} m, RPE {:.4} m/frame, {} degenerate; k=1 label MSE {}",
                o.frames,
                o.ape_m,
                o.rpe_m,
                o.degenerate,
                k1.map_or("n/a".into(), |x| format!("{:.5} rad²", x.mse_rad2))
            ),
        );
        label_stages.push(d);
        frame_stages.push(frames_stage(&out, bag, hash, Reference::Lidar, version)?);
    }
    let test_frames = frames_stage(&out, &test_bag, &test.hashes()[0], Reference::Camera, version)?;

    // 4. Train; 5. open loop; 6. closed loop.
    let drives: Vec<TrainingDrive> = frame_stages
        .iter()
        .zip(&label_stages)
        .map(|(f, l)| {
            Ok(TrainingDrive {
                frames: FrameTable::load(&f.dir)?,
                targets: serde_json::from_str(&crate::fsio::read_text(&l.path("targets.json"))?)
                    .context("targets.json")?,
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let test_table = FrameTable::load(&test_frames.dir)?;
    let test_spec = town_spec(&s.test_town)?;
    let test_world = World::new(&test_spec, cfg.seed)?;
    let mut models = Vec::new();
    let mut recorded = false;
    for spec in &cfg.models {
        let name = format!("train/{}", spec.name());
        let mut inputs: Vec<String> = frame_stages.iter().flat_map(Done::hashes).collect();
        if spec.supervision == Supervision::Ssil {
            inputs.extend(label_stages.iter().flat_map(|l| {
                l.outputs
                    .iter()
                    .filter(|o| o.path == "targets.json")
                    .map(|o| o.blake3.clone())
                    .collect::<Vec<_>>()
            }));
        }
        let key = stage::key(
            &name,
            &(spec, spec.net_config(), &cfg.train, cfg.seed, version),
            &inputs,
        )?;
        let trained = stage::run(&name, &out.join(&name), &key, |ctx| {
            learn::train(spec, &cfg.train, cfg.seed, &drives, ctx)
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
            &version,
            &[model_hash.clone(), test_frames.hashes()].concat(),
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

        let record = !recorded && spec.supervision == Supervision::Ssil;
        recorded |= record;
        let closed = closed_loop_stage(
            &out,
            &spec.name(),
            Some(&policy),
            &model_hash,
            &cfg,
            &test_world,
            record,
        )?;
        models.push(report::ModelResult {
            spec: *spec,
            train: trained.summary,
            open_loop: open.summary,
            closed_loop: closed.summary,
            model_file,
        });
    }
    let expert = closed_loop_stage(&out, "expert", None, &[], &cfg, &test_world, false)?;

    // 7. Report.
    let report = report::Report {
        preset: args.preset.clone(),
        config: cfg.clone(),
        vehicle: vehicle.name.clone(),
        labels: label_stages
            .iter()
            .map(|l| (stem(&l.dir.to_string_lossy()), l.summary.clone()))
            .collect(),
        test_frames: test_table.index.frames.len(),
        models,
        expert: expert.summary,
        seconds: started.elapsed().as_secs_f64(),
    };
    let written = report::write(
        &report,
        &out,
        &drives,
        &label_stages.iter().map(|l| l.dir.clone()).collect::<Vec<_>>(),
    )?;
    #[allow(clippy::print_stdout)] // the pipeline's report is its output
    {
        println!("{}", report::summary_lines(&report));
        for w in written {
            println!("wrote {}", w.display());
        }
    }
    Ok(())
}

/// The file stem of a town name or path (`town01`, `my-town`).
fn stem(s: &str) -> String {
    Path::new(s)
        .file_stem()
        .map_or_else(|| s.to_owned(), |x| x.to_string_lossy().into_owned())
}

fn frames_stage(
    out: &Path,
    bag: &Path,
    hash: &str,
    reference: Reference,
    version: &str,
) -> anyhow::Result<Done<samples::FrameIndexSummary>> {
    let name = format!("frames/{}", stem(&bag.to_string_lossy()));
    let key = stage::key(&name, &(format!("{reference:?}"), version), &[hash.to_owned()])?;
    let d = stage::run(&name, &out.join(&name), &key, |ctx| {
        let (index, files) = samples::extract(bag, reference, &ctx.dir)?;
        Ok((samples::FrameIndexSummary::of(&index), files))
    })?;
    say(
        &name,
        &d,
        &format!(
            "{} frames of {}×{}",
            d.summary.frames, d.summary.width, d.summary.height
        ),
    );
    Ok(d)
}

fn closed_loop_stage(
    out: &Path,
    label: &str,
    policy: Option<&Policy>,
    model_hash: &[String],
    cfg: &PipelineConfig,
    world: &World,
    record: bool,
) -> anyhow::Result<Done<drive::ClosedLoopSummary>> {
    let name = format!("closed-loop/{label}");
    let key = stage::key(
        &name,
        &(
            &cfg.closed_loop,
            &cfg.simulate.test_town,
            cfg.seed,
            record,
            env!("CARGO_PKG_VERSION"),
        ),
        model_hash,
    )?;
    let cl = &cfg.closed_loop;
    let d = stage::run(&name, &out.join(&name), &key, |ctx| {
        drive::run(
            world,
            policy,
            cl.routes,
            cl.max_seconds_per_route,
            record,
            label,
            &ctx.dir,
        )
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
