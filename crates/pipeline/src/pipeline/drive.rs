//! The closed-loop stage: a trained network (or the expert, as the reference) steers through
//! the test town's evaluation routes while the simulator controls the speed; the CARLA
//! leaderboard's RC, infraction penalty and DS per route; a trace of every drive for the map
//! plot, and optionally the first drive as MCAP.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use anyhow::{Context as _, bail};
use dataset_mcap::ExpertLabel;
use driving_sim::{Leaderboard, RouteScore, RouteStatus, SimConfig, Simulation, VehicleConfig, World};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::learn::{INTERRUPTED, Policy};
use super::samples::{fit_to, normalise_into};
use super::stage::{Done, Runner, say};
use crate::fsio::{progress_bar, write_atomic};
use crate::simulate_cmd::{bag_writer, finish_bag, sim_vehicle, town_spec};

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
    /// `completed`, `stalled` (no progress for `closed_loop.stall_time_s`), `running` (the
    /// frame cap ended the drive) or the terminal infraction (`route_timeout`,
    /// `route_deviation`, `agent_blocked`, …).
    pub status: String,
    /// Every infraction: (kind, x, y).
    pub infractions: Vec<(String, f64, f64)>,
    /// Simulated seconds.
    pub duration_s: f64,
    /// The weather it was driven in.
    #[serde(default)]
    pub weather: String,
    /// The episode seed (traffic, sensor noise).
    #[serde(default)]
    pub seed: u64,
}

impl RouteResult {
    /// `completed`, `timed out`, or `failed: <why>`, for the report.
    #[must_use]
    pub fn outcome(&self) -> String {
        match self.status.as_str() {
            "completed" => "completed".into(),
            "route_timeout" => "timed out".into(),
            "stalled" => "stalled".into(),
            "running" => "cut short".into(),
            other => format!("failed: {}", other.replace('_', " ")),
        }
    }
}

/// The scores in one weather.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct WeatherScore {
    /// The weather.
    pub weather: String,
    /// Routes driven in it.
    pub routes: usize,
    /// Mean RC, %.
    pub route_completion_pct: f64,
    /// Mean DS, %.
    pub driving_score_pct: f64,
}

/// The closed-loop stage's summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClosedLoopSummary {
    /// The town driven.
    #[serde(default)]
    pub town: String,
    /// Per route and weather.
    pub routes: Vec<RouteResult>,
    /// Mean RC over every drive (each weather the same routes), %.
    pub route_completion_pct: f64,
    /// Mean DS, %.
    pub driving_score_pct: f64,
    /// Mean infraction penalty.
    pub infraction_score: f64,
    /// Infractions per km, by kind.
    pub per_km: Vec<(String, f64)>,
    /// Per weather.
    #[serde(default)]
    pub per_weather: Vec<WeatherScore>,
}

/// Where and how a closed loop drives: a town, its evaluation routes and the episodes (a
/// weather and a seed each) that drive all of them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalPlan {
    /// Town name or spec file.
    pub town: String,
    /// How many evaluation routes.
    pub routes: usize,
    /// Their lengths, m (`None`: the town's `[evaluation]`).
    pub route_length_m: Option<[f64; 2]>,
    /// One episode per (weather, seed).
    pub episodes: Vec<(String, u64)>,
    /// `false`: every route is driven in every episode. `true`: route `i` is driven once, in
    /// episode `i mod episodes` (its `i`-th route there), so `routes` drives cover as many
    /// places as there are drives and the episodes take turns.
    pub episodes_in_turn: bool,
    /// End a drive whose route completion has not grown for this long, seconds, as `stalled`
    /// (`None`: only the CARLA criteria end it).
    pub stall_time_s: Option<f64>,
    /// Horizontal field of view of the network's camera, degrees: the camera it was trained on.
    pub camera_fov_deg: f64,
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

fn result_of(s: &RouteScore, weather: &str, seed: u64) -> RouteResult {
    RouteResult {
        weather: weather.to_owned(),
        seed,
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

/// Drives every evaluation route of `plan` in each of its episodes with `policy` (`None`: the
/// expert), each until it completes, fails or reaches the CARLA route timeout
/// (`timeout_s_per_m` × length + `timeout_initial_s`, 0.8 s/m + 5 s). Writes `traces.json`
/// and, when `record` is set, the first drive as `drive.mcap`.
///
/// # Errors
/// On simulator, network or IO failures, or an interruption.
pub fn run(
    plan: &EvalPlan,
    vehicle: &VehicleConfig,
    policy: Option<&Policy>,
    record: bool,
    label: &str,
    dir: &Path,
) -> anyhow::Result<(ClosedLoopSummary, Vec<PathBuf>)> {
    let mut config = SimConfig::default_q7();
    config.vehicle = vehicle.clone();
    config.lidar = None;
    config.camera = match policy {
        Some(_) => Some(crate::simulate_cmd::front_camera(
            plan.camera_fov_deg,
            "camera_fov_deg",
        )?),
        None => None,
    };
    let spec = town_spec(&plan.town)?;
    let mut worlds = Vec::new();
    for (weather, seed) in &plan.episodes {
        worlds.push((World::new(&spec, *seed)?, weather.clone(), *seed));
    }
    let drives = drives_of(plan, &worlds)?;
    let total: usize = drives
        .iter()
        .map(|(r, ..)| frames_for(&config, r.length_m()))
        .sum();
    let episode_of: Vec<(String, u64)> = drives.iter().map(|(_, _, w, s)| (w.clone(), *s)).collect();
    let bar = progress_bar(total, "frames", format!("closed loop {label}"));
    // Routes at once over the rayon pool: one route's loop (physics, a camera frame, a batch-1
    // forward pass) keeps the cores only partly busy. Every route owns its simulation and
    // buffers, and the kernels split their work by the pool's size alone, so no result depends
    // on which routes run together.
    let outcomes: Vec<DriveOutcome> = drives
        .into_par_iter()
        .enumerate()
        .map(|(r, (route, world, weather, _))| {
            let episode = Episode {
                world,
                weather: &weather,
            };
            let mcap = (record && r == 0).then(|| dir.join("drive.mcap"));
            drive_route(
                route,
                &episode,
                &config,
                policy,
                plan.stall_time_s,
                mcap.as_deref(),
                &bar,
            )
        })
        .collect::<anyhow::Result<_>>()?;
    let mut scores = Vec::new();
    let mut stalled_routes = Vec::new();
    let mut traces = Vec::new();
    let mut files = Vec::new();
    for (outcome, (weather, seed)) in outcomes.into_iter().zip(episode_of) {
        if outcome.stalled && outcome.score.status == RouteStatus::Running {
            stalled_routes.push(scores.len());
        }
        files.extend(outcome.mcap);
        scores.push((outcome.score, weather, seed));
        traces.push(outcome.trace);
    }
    bar.finish_and_clear();
    let plain: Vec<RouteScore> = scores.iter().map(|(s, _, _)| s.clone()).collect();
    let board = Leaderboard::from_routes(&plain);
    let file = dir.join("traces.json");
    write_atomic(&file, serde_json::to_string(&traces)?.as_bytes())?;
    files.push(file);
    let mut routes: Vec<RouteResult> = scores.iter().map(|(s, w, seed)| result_of(s, w, *seed)).collect();
    for i in stalled_routes {
        routes[i].status = "stalled".into();
    }
    let mut per_weather: Vec<WeatherScore> = Vec::new();
    for (weather, _) in &plan.episodes {
        let of: Vec<&RouteResult> = routes.iter().filter(|r| r.weather == *weather).collect();
        if of.is_empty() || per_weather.iter().any(|w| w.weather == *weather) {
            continue;
        }
        let n = of.len() as f64;
        per_weather.push(WeatherScore {
            weather: weather.clone(),
            routes: of.len(),
            route_completion_pct: of.iter().map(|r| r.route_completion_pct).sum::<f64>() / n,
            driving_score_pct: of.iter().map(|r| r.driving_score_pct).sum::<f64>() / n,
        });
    }
    Ok((
        ClosedLoopSummary {
            town: plan.town.clone(),
            routes,
            route_completion_pct: board.route_completion_pct,
            driving_score_pct: board.driving_score_pct,
            infraction_score: board.infraction_score,
            per_km: board
                .per_km
                .iter()
                .map(|(k, v)| (k.name().to_owned(), *v))
                .collect(),
            per_weather,
        },
        files,
    ))
}

/// Every (route, town, weather, seed) of `plan`: episode by episode, or with
/// [`EvalPlan::episodes_in_turn`] route by route, each in the next episode.
fn drives_of<'w>(
    plan: &EvalPlan,
    worlds: &'w [(World, String, u64)],
) -> anyhow::Result<Vec<(driving_sim::Route, &'w World, String, u64)>> {
    let mut drives = Vec::new();
    for (k, (world, weather, seed)) in worlds.iter().enumerate() {
        let routes = match plan.route_length_m {
            Some(len) => world.evaluation_routes_with(plan.routes, len)?,
            None => world.evaluation_routes()?.into_iter().take(plan.routes).collect(),
        };
        drives.extend(
            routes
                .into_iter()
                .enumerate()
                .filter(|(i, _)| !plan.episodes_in_turn || i % worlds.len() == k)
                .map(|(i, r)| (i, (r, world, weather.clone(), *seed))),
        );
    }
    // Route order: the drives of one route set stay together, in turn by route index.
    if plan.episodes_in_turn {
        drives.sort_by_key(|(i, _)| *i);
    }
    Ok(drives.into_iter().map(|(_, d)| d).collect())
}

/// Where one route is driven: the town (built with the episode's seed) and the weather.
struct Episode<'a> {
    world: &'a World,
    weather: &'a str,
}

/// One drive's result.
struct DriveOutcome {
    score: RouteScore,
    /// Ended by `closed_loop.stall_time_s` without progress.
    stalled: bool,
    trace: Trace,
    /// The drive as MCAP, when it was recorded.
    mcap: Option<PathBuf>,
}

/// Drives `route` of `episode` with `policy` (`None`: the expert) until it completes, fails,
/// stalls or reaches the route timeout; records it as MCAP at `mcap` when given.
fn drive_route(
    route: driving_sim::Route,
    episode: &Episode<'_>,
    config: &SimConfig,
    policy: Option<&Policy>,
    stall_time_s: Option<f64>,
    mcap: Option<&Path>,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<DriveOutcome> {
    let mut trace = Trace {
        route_xy: route.points().iter().map(|p| p.position_m).collect(),
        ..Trace::default()
    };
    let mut config = config.clone();
    config.weather = Some(episode.weather.to_owned());
    let max_frames = frames_for(&config, route.length_m());
    let frame_period_ns = config.frame_period_ns;
    let mut sim = Simulation::new(episode.world, route, config)?;
    // Streamed into a temporary file beside the bag, put in place once finished; dropped on an
    // error, which removes it.
    let mut writer = match mcap {
        Some(bag) => Some((bag_writer(bag)?, bag)),
        None => None,
    };
    let mut pixels = policy.map(|p| vec![0f32; p.model.config().backbone.input().len()]);
    let mut cmd = 0.0;
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "stall_time_s is positive and finite (validated): a count of frames"
    )]
    let stall_frames = stall_time_s.map(|s| (s * 1e9 / frame_period_ns as f64).ceil() as usize);
    let (mut best_rc, mut since_progress, mut stalled) = (0.0f64, 0usize, false);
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
        if let Some(limit) = stall_frames {
            let rc = sim.score().route_completion_pct;
            if rc > best_rc + 1e-9 {
                (best_rc, since_progress) = (rc, 0);
            } else {
                since_progress += 1;
            }
            if since_progress >= limit {
                stalled = true;
                break;
            }
        }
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
        if let Some((w, bag)) = writer.as_mut() {
            let label = ExpertLabel {
                steering_wheel_angle_rad: rec.expert.steering_wheel_angle_rad,
                wheel_angle_rad: rec.expert.wheel_angle_rad,
            };
            w.write_frame(rec.frame, Some(label))
                .with_context(|| format!("{}: cannot write", bag.display()))?;
        }
    }
    let mcap = match writer {
        Some((w, bag)) => {
            finish_bag(w, bag)?;
            Some(bag.to_path_buf())
        }
        None => None,
    };
    Ok(DriveOutcome {
        score: sim.score(),
        stalled,
        trace,
        mcap,
    })
}

/// Frames to simulate for a route of `length_m`: the CARLA route timeout of `config`'s
/// criteria, which ends the drive as `route_timeout`, and two frames more.
#[must_use]
pub fn frames_for(config: &SimConfig, length_m: f64) -> usize {
    let c = &config.criteria;
    let timeout_s = (c.timeout_s_per_m * length_m + c.timeout_initial_s).floor();
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "a route's time budget over the frame period: a count of frames (a negative one saturates to 0)"
    )]
    let frames = (timeout_s * 1e9 / config.frame_period_ns as f64).ceil() as usize;
    frames + 2
}

/// The closed-loop stage `closed-loop/<label>`: `policy` (the expert when `None`, keyed by
/// `model_hash`) drives `plan` with `vehicle`; `record` keeps the first drive as MCAP.
///
/// # Errors
/// As [`run`].
pub fn stage(
    runner: &Runner,
    label: &str,
    policy: Option<&Policy>,
    model_hash: &[String],
    plan: &EvalPlan,
    vehicle: &str,
    record: bool,
) -> anyhow::Result<Done<ClosedLoopSummary>> {
    let name = format!("closed-loop/{label}");
    let d = runner.run(&name, &(plan, vehicle, record), model_hash, |ctx| {
        let v = sim_vehicle(vehicle)?;
        run(plan, &v, policy, record, label, &ctx.dir)
    })?;
    let completed = d
        .summary
        .routes
        .iter()
        .filter(|r| r.status == "completed")
        .count();
    say(
        &name,
        &d,
        &format!(
            "{} drives in {} ({} weathers): RC {:.1} %, DS {:.1} %, {completed} completed",
            d.summary.routes.len(),
            d.summary.town,
            d.summary.per_weather.len(),
            d.summary.route_completion_pct,
            d.summary.driving_score_pct
        ),
    );
    Ok(d)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use driving_net::{ConditioningConfig, Model, NetConfig};

    use super::*;

    #[test]
    fn episodes_in_turn_drive_each_route_once_in_the_next_weather() {
        let spec = town_spec("town01").unwrap();
        let weathers = ["clear_noon", "wet_cloudy"];
        let worlds: Vec<_> = weathers
            .iter()
            .map(|w| (World::new(&spec, 1).unwrap(), (*w).to_owned(), 1))
            .collect();
        let mut plan = EvalPlan {
            town: "town01".into(),
            routes: 5,
            route_length_m: Some([100.0, 200.0]),
            episodes: weathers.iter().map(|w| ((*w).to_owned(), 1)).collect(),
            stall_time_s: None,
            episodes_in_turn: false,
            camera_fov_deg: 100.0,
        };
        let every: Vec<_> = drives_of(&plan, &worlds).unwrap();
        assert_eq!(every.len(), 10);
        plan.episodes_in_turn = true;
        let in_turn = drives_of(&plan, &worlds).unwrap();
        let got: Vec<&str> = in_turn.iter().map(|d| d.2.as_str()).collect();
        assert_eq!(
            got,
            [
                "clear_noon",
                "wet_cloudy",
                "clear_noon",
                "wet_cloudy",
                "clear_noon"
            ]
        );
        // Route i is the i-th route of its episode: five different routes, one drive each.
        for (i, d) in in_turn.iter().enumerate() {
            let same = &every[(i % 2) * 5 + i];
            assert_eq!(d.0.length_m().to_bits(), same.0.length_m().to_bits(), "route {i}");
        }
        let lengths: std::collections::BTreeSet<u64> =
            in_turn.iter().map(|d| d.0.length_m().to_bits()).collect();
        assert_eq!(lengths.len(), 5, "five distinct routes");
    }

    /// The routes run at once over the pool; each must score exactly as when driven alone.
    #[test]
    fn routes_driven_at_once_score_as_when_driven_one_by_one() {
        let town = "town10";
        let weathers = World::new(&town_spec(town).unwrap(), 1)
            .unwrap()
            .weather_names()
            .to_vec();
        #[expect(clippy::cast_possible_truncation, reason = "seeds 1 to 3")]
        let plan = EvalPlan {
            town: town.into(),
            routes: 1,
            route_length_m: Some([40.0, 100.0]),
            episodes: (1..=3_u64)
                .map(|s| (weathers[s as usize % weathers.len()].clone(), s))
                .collect(),
            stall_time_s: Some(3.0),
            episodes_in_turn: false,
            camera_fov_deg: 100.0,
        };
        let policy = Policy {
            model: Model::new(&NetConfig::pilotnet_cpu(ConditioningConfig::Selection), 7).unwrap(),
            // Small random steering: the drives last a while before they fail or complete.
            target_scale_rad: 0.3,
        };
        let vehicle = SimConfig::default_q7().vehicle;
        let dir = std::env::temp_dir().join(format!("ssil-drive-at-once-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (summary, _) = run(&plan, &vehicle, Some(&policy), false, "test", &dir).unwrap();
        let traces: Vec<Trace> =
            serde_json::from_str(&std::fs::read_to_string(dir.join("traces.json")).unwrap()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();

        let mut config = SimConfig::default_q7();
        config.vehicle = vehicle;
        config.lidar = None;
        let spec = town_spec(town).unwrap();
        let worlds: Vec<_> = plan
            .episodes
            .iter()
            .map(|(w, s)| (World::new(&spec, *s).unwrap(), w.clone(), *s))
            .collect();
        let drives = drives_of(&plan, &worlds).unwrap();
        assert_eq!(drives.len(), 3);
        assert_eq!(summary.routes.len(), 3);
        let bar = indicatif::ProgressBar::hidden();
        for (r, (route, world, weather, seed)) in drives.into_iter().enumerate() {
            let episode = Episode {
                world,
                weather: &weather,
            };
            let alone = drive_route(
                route,
                &episode,
                &config,
                Some(&policy),
                plan.stall_time_s,
                None,
                &bar,
            )
            .unwrap();
            let got = &summary.routes[r];
            assert_eq!(
                (got.weather.as_str(), got.seed),
                (weather.as_str(), seed),
                "route {r}"
            );
            assert!(alone.trace.ego_xy.len() > 10, "route {r} ended at once");
            assert_eq!(
                got.route_completion_pct.to_bits(),
                alone.score.route_completion_pct.to_bits(),
                "route {r}"
            );
            assert_eq!(
                got.duration_s.to_bits(),
                alone.score.duration_s.to_bits(),
                "route {r}"
            );
            // Through JSON as traces.json went (serde_json's parser may round the last bit).
            let alone: Trace = serde_json::from_str(&serde_json::to_string(&alone.trace).unwrap()).unwrap();
            assert_eq!(traces[r].ego_xy, alone.ego_xy, "route {r}");
            assert_eq!(traces[r].steering_rad, alone.steering_rad, "route {r}");
        }
    }
}
