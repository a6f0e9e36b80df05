//! The closed-loop stage: a trained network (or the expert, as the reference) steers through
//! the test town's evaluation routes while the simulator controls the speed; the CARLA
//! leaderboard's RC, infraction penalty and DS per route; a trace of every drive for the map
//! plot, and optionally the first drive as MCAP.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use anyhow::{Context as _, bail};
use dataset_mcap::{BackgroundWriter, ExpertLabel, WriterConfig};
use driving_sim::{Leaderboard, RouteScore, RouteStatus, SimConfig, Simulation, VehicleConfig, World};
use serde::{Deserialize, Serialize};

use super::config::ClosedLoopSettings;
use super::learn::{INTERRUPTED, Policy};
use super::samples::{fit_to, normalise_into};
use crate::fsio::{progress_bar, write_atomic};

/// One route's outcome.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RouteResult {
    /// Route length, m.
    pub route_length_m: f64,
    /// Route completion, %.
    pub route_completion_pct: f64,
    /// Product of the infraction coefficients.
    pub infraction_penalty: f64,
    /// RC × penalty, %.
    pub driving_score_pct: f64,
    /// `completed`, `running` (the time cap ended the drive) or the terminal infraction.
    pub status: String,
    /// Every infraction: (kind, x, y).
    pub infractions: Vec<(String, f64, f64)>,
    /// Simulated seconds.
    pub duration_s: f64,
}

/// The closed-loop stage's summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClosedLoopSummary {
    /// Per route.
    pub routes: Vec<RouteResult>,
    /// Mean RC, %.
    pub route_completion_pct: f64,
    /// Mean DS, %.
    pub driving_score_pct: f64,
    /// Mean infraction penalty.
    pub infraction_score: f64,
    /// Infractions per km, by kind.
    pub per_km: Vec<(String, f64)>,
}

/// One drive's path for the map: route polyline and the ego's positions (world x, y).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Trace {
    /// The route's centre line.
    pub route_xy: Vec<[f64; 2]>,
    /// The ego's rear-axle positions.
    pub ego_xy: Vec<[f64; 2]>,
    /// The steering-wheel angle commanded per frame, rad.
    pub steering_rad: Vec<f64>,
}

fn result_of(s: &RouteScore) -> RouteResult {
    RouteResult {
        route_length_m: s.route_length_m,
        route_completion_pct: s.route_completion_pct,
        infraction_penalty: s.infraction_penalty,
        driving_score_pct: s.driving_score_pct,
        status: match s.status {
            RouteStatus::Running => "running".into(),
            RouteStatus::Completed => "completed".into(),
            RouteStatus::Failed(k) => k.name().into(),
        },
        infractions: s
            .infractions
            .iter()
            .map(|i| (i.kind.name().to_owned(), i.position_m[0], i.position_m[1]))
            .collect(),
        duration_s: s.duration_s,
    }
}

/// Drives the first `settings.routes` evaluation routes of `world` in `vehicle` with `policy`
/// (`None`: the expert) for at most `settings.max_seconds_per_route` each. Writes `traces.json` and, when `record` is set, the first
/// drive as `drive.mcap`.
///
/// # Errors
/// On simulator, network or IO failures, or an interruption.
pub fn run(
    world: &World,
    vehicle: &VehicleConfig,
    policy: Option<&Policy>,
    settings: &ClosedLoopSettings,
    record: bool,
    label: &str,
    dir: &Path,
) -> anyhow::Result<(ClosedLoopSummary, Vec<PathBuf>)> {
    let mut config = SimConfig::default_q7();
    config.vehicle = vehicle.clone();
    config.lidar = None;
    if policy.is_none() {
        config.camera = None;
    }
    let (routes, max_seconds) = (settings.routes, settings.max_seconds_per_route);
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss
    )]
    let max_frames = (max_seconds * 1e9 / config.frame_period_ns as f64).ceil() as usize;
    let all = world.evaluation_routes()?;
    let chosen: Vec<_> = all.into_iter().take(routes.max(1)).collect();
    let bar = progress_bar(
        chosen.len() * max_frames,
        "frames",
        format!("closed loop {label}"),
    );
    let mut scores = Vec::new();
    let mut traces = Vec::new();
    let mut files = Vec::new();
    let mut pixels = policy.map(|p| vec![0f32; p.model.config().backbone.input().len()]);
    for (r, route) in chosen.into_iter().enumerate() {
        let mut trace = Trace {
            route_xy: route.points().iter().map(|p| p.position_m).collect(),
            ..Trace::default()
        };
        let mut sim = Simulation::new(world, route, config.clone())?;
        let mut writer = if record && r == 0 {
            let tmp = dir.join("drive.mcap.tmp");
            let file = File::create(&tmp).with_context(|| format!("{}: cannot create", tmp.display()))?;
            Some((
                BackgroundWriter::new(BufWriter::new(file), WriterConfig::default())?,
                tmp,
            ))
        } else {
            None
        };
        let mut cmd = 0.0;
        for _ in 0..max_frames {
            if INTERRUPTED.load(Ordering::Relaxed) {
                bail!("interrupted");
            }
            let rec = match policy {
                None => sim.step()?,
                Some(_) => sim.step_with_steering(cmd)?,
            };
            let Some(rec) = rec else { break };
            bar.inc(1);
            if let Some(p) = rec.frame.world_from_vehicle {
                trace.ego_xy.push([p.translation.x, p.translation.y]);
            }
            trace.steering_rad.push(rec.applied_steering_wheel_angle_rad);
            if let (Some(p), Some(buf)) = (policy, pixels.as_mut()) {
                let cam = rec
                    .frame
                    .camera
                    .as_ref()
                    .context("the simulator rendered no camera image")?;
                let img = fit_to(cam.image.clone(), p.model.config().backbone.input());
                normalise_into(img.as_raw(), buf);
                let instruction = rec.frame.instruction.map_or(0, dataset::Instruction::index);
                let y = p.model.predict_pixels(buf, &[instruction])?;
                cmd = f64::from(y[0]) * p.target_scale_rad;
                if !cmd.is_finite() {
                    bail!("the network steered {cmd}");
                }
            }
            // Last: the frame moves to the writing thread.
            if let Some((w, tmp)) = writer.as_mut() {
                let label = ExpertLabel {
                    steering_wheel_angle_rad: rec.expert.steering_wheel_angle_rad,
                    wheel_angle_rad: rec.expert.wheel_angle_rad,
                };
                w.write_frame(rec.frame, Some(label))
                    .with_context(|| format!("{}: cannot write", tmp.display()))?;
            }
        }
        if let Some((w, tmp)) = writer {
            let mut sink = w
                .finish()
                .with_context(|| format!("{}: cannot write", tmp.display()))?;
            std::io::Write::flush(&mut sink).with_context(|| format!("{}: cannot write", tmp.display()))?;
            drop(sink);
            let bag = dir.join("drive.mcap");
            std::fs::rename(&tmp, &bag)
                .with_context(|| format!("{}: cannot move into place", bag.display()))?;
            files.push(bag);
        }
        scores.push(sim.score());
        traces.push(trace);
    }
    bar.finish_and_clear();
    let board = Leaderboard::from_routes(&scores);
    let file = dir.join("traces.json");
    write_atomic(&file, serde_json::to_string(&traces)?.as_bytes())?;
    files.push(file);
    Ok((
        ClosedLoopSummary {
            routes: scores.iter().map(result_of).collect(),
            route_completion_pct: board.route_completion_pct,
            driving_score_pct: board.driving_score_pct,
            infraction_score: board.infraction_score,
            per_km: board
                .per_km
                .iter()
                .map(|(k, v)| (k.name().to_owned(), *v))
                .collect(),
        },
        files,
    ))
}
