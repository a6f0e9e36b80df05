//! `ssil drive`: a trained network steers through a town's evaluation routes (closed loop; the
//! simulator controls the speed), scored with the CARLA leaderboard's RC, infraction penalty
//! and DS; optionally the first drive recorded as MCAP.

use std::path::PathBuf;

use anyhow::{Context as _, bail};
use clap::Args;
use driving_sim::World;

use crate::fsio::{read_text, write_atomic};
use crate::pipeline::drive::{self, EvalPlan};
use crate::pipeline::learn::{Policy, PolicyInfo};
use crate::simulate_cmd::{sim_vehicle, town_spec};

/// Arguments of `ssil drive`.
#[derive(Debug, Args)]
pub struct DriveArgs {
    /// A `model.safetensors` written by the pipeline (its `policy.json` beside it gives the
    /// output scale), or `expert` to score the expert driver.
    #[arg(long)]
    pub model: String,
    /// Where the network runs: `cpu`, `cuda` or `cuda:N` (CUDA needs an `ssil` built with
    /// `--features cuda`).
    #[arg(long, default_value = "cpu", value_name = "DEVICE")]
    pub device: crate::pipeline::learn::ComputeDevice,
    /// Output × this = steering-wheel angle in rad, for a model without `policy.json`.
    #[arg(long)]
    pub target_scale: Option<f64>,
    /// Town: a built-in name (town10 is the held-out test town) or a TOML spec file.
    #[arg(long, default_value = "town10")]
    pub town: String,
    /// Episode seed (traffic, weather, noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How many of the town's evaluation routes to drive; each ends when completed, failed or
    /// at the CARLA route timeout (0.8 s/m + 5 s).
    #[arg(long, default_value_t = 3)]
    pub routes: usize,
    /// Draw the routes between these lengths, m (`MIN,MAX`; default: the town's
    /// `[evaluation]` lengths).
    #[arg(long, value_delimiter = ',', value_name = "MIN,MAX")]
    pub route_length_m: Option<Vec<f64>>,
    /// The weather (default: the one the seed draws from the town's list).
    #[arg(long)]
    pub weather: Option<String>,
    /// End a drive whose route completion has not grown for this long, seconds (default: only
    /// the CARLA criteria end it).
    #[arg(long)]
    pub stall_time_s: Option<f64>,
    /// The ego vehicle preset.
    #[arg(long, default_value = "q7")]
    pub vehicle: String,
    /// Horizontal field of view of the camera, degrees: the one the model was trained on
    /// (`ssil simulate --camera-fov-deg`, the pipeline's `simulate.camera_fov_deg`).
    #[arg(long, default_value_t = driving_sim::CameraConfig::DEFAULT_HORIZONTAL_FOV_DEG)]
    pub camera_fov_deg: f64,
    /// Also record the first drive as `drive.mcap`.
    #[arg(long)]
    pub record: bool,
    /// Output folder for `scores.json`, `traces.json` (and `drive.mcap`).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `ssil drive`.
pub fn run(args: &DriveArgs) -> anyhow::Result<()> {
    // First: a device that cannot open fails before any work.
    let device = args.device.open()?;
    crate::simulate_cmd::front_camera(args.camera_fov_deg, "--camera-fov-deg")?;
    let route_length_m = match args.route_length_m.as_deref() {
        Some(&[lo, hi]) if lo > 0.0 && hi >= lo && hi.is_finite() => Some([lo, hi]),
        Some(_) => bail!("--route-length-m must be MIN,MAX with 0 < MIN ≤ MAX"),
        None => None,
    };
    if let Some(t) = args.stall_time_s
        && !(t > 0.0 && t.is_finite())
    {
        bail!("--stall-time-s must be positive");
    }
    if let Some(w) = &args.weather
        && driving_sim::Weather::by_name(w).is_none()
    {
        bail!(
            "--weather {w}: unknown ({})",
            driving_sim::Weather::NAMES.join(", ")
        );
    }
    let policy = if args.model == "expert" {
        None
    } else {
        let path = PathBuf::from(&args.model);
        let info = path.with_file_name("policy.json");
        let scale = match (args.target_scale, info.is_file()) {
            (Some(s), _) => s,
            (None, true) => {
                let p: PolicyInfo = serde_json::from_str(&read_text(&info)?)
                    .with_context(|| format!("{}: malformed", info.display()))?;
                p.target_scale_rad
            }
            (None, false) => bail!(
                "{}: no policy.json beside the model; give --target-scale (the training targets' scale, rad)",
                path.display()
            ),
        };
        Some(Policy::load_on(&path, scale, &device)?)
    };
    let world = World::new(&town_spec(&args.town)?, args.seed)?;
    let weather = args
        .weather
        .clone()
        .unwrap_or_else(|| world.weather().name.to_owned());
    let vehicle = sim_vehicle(&args.vehicle)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let plan = EvalPlan {
        town: args.town.clone(),
        routes: args.routes,
        route_length_m,
        episodes: vec![(weather, args.seed)],
        stall_time_s: args.stall_time_s,
        episodes_in_turn: false,
        camera_fov_deg: args.camera_fov_deg,
    };
    let (summary, _) = drive::run(
        &plan,
        &vehicle,
        policy.as_ref(),
        args.record,
        &args.model,
        &args.out,
    )?;
    write_atomic(
        &args.out.join("scores.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    #[allow(clippy::print_stdout)] // the command's result
    {
        println!("route  length m   RC %   penalty   DS %   outcome");
        for (i, r) in summary.routes.iter().enumerate() {
            println!(
                "{i:>5} {:>9.0} {:>6.1} {:>9.3} {:>6.1}   {}",
                r.route_length_m,
                r.route_completion_pct,
                r.infraction_penalty,
                r.driving_score_pct,
                r.outcome()
            );
        }
        println!(
            "mean            {:>6.1} {:>9.3} {:>6.1}",
            summary.route_completion_pct, summary.infraction_score, summary.driving_score_pct
        );
        println!("wrote {}", args.out.join("scores.json").display());
    }
    Ok(())
}
