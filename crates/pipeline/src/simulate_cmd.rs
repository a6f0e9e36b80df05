//! `ssil simulate`: drive the expert through a synthetic town and record the runs as MCAP.

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use atomic_file::AtomicFile;
use clap::Args;
use dataset_mcap::{BackgroundWriter, ExpertLabel, WriterConfig};
use driving_sim::{
    CameraConfig, LidarConfig, PerturbationConfig, Perturbations, RouteScore, SimConfig, Simulation,
    TownSpec, World,
};
use serde::{Deserialize, Serialize};

use crate::fsio::{progress_bar, read_text, write_atomic};

/// Arguments of `ssil simulate` (serialisable: the pipeline keys its simulate stages by them).
#[derive(Debug, Clone, Args, Serialize)]
pub struct SimulateArgs {
    /// Town: a built-in name (town01…town05 for training, town10 held out) or a TOML spec file.
    #[arg(long, default_value = "town01")]
    pub town: String,
    /// Episode seed (traffic, weather, noise, sampled routes).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Number of routes to drive.
    #[arg(long, default_value_t = 1)]
    pub routes: u64,
    /// Longest drive per route, minutes.
    #[arg(long, default_value_t = 1.0)]
    pub minutes: f64,
    /// LiDAR beams (16, 32 or 64; 0: no LiDAR, camera-only drives).
    #[arg(long, default_value_t = 32)]
    pub lidar_beams: u32,
    /// LiDAR columns per sweep.
    #[arg(long, default_value_t = 1024)]
    pub lidar_columns: usize,
    /// The ego vehicle: a preset of `datasets/vehicles.toml` (wheelbase, steering ratio, lock).
    #[arg(long, default_value = "q7")]
    pub vehicle: String,
    /// Perturb the expert's steering with CIL-style pulses (0.6–1.5 s, every 4–8 s) so the
    /// drives hold recoveries; the pulses' frames are listed in
    /// `<town>-s<seed>-r<route>.perturbation.json` beside the bag.
    #[arg(long)]
    pub perturb: bool,
    /// Extra camera views per augmented frame, rendered off the recorded pose (0.3–1.0 m
    /// left or right, up to ±6° of yaw), each with the expert's command from there; view `j` of
    /// every augmented frame goes into `<town>-s<seed>-r<route>.views/view<j>.mcap` and
    /// `<…>.views.json` lists their frames and offsets. 0: none.
    #[arg(long, default_value_t = 0)]
    #[serde(skip_serializing_if = "is_zero")]
    pub views: usize,
    /// Every this many frames gets the extra views.
    #[arg(long, default_value_t = 2)]
    #[serde(skip_serializing_if = "is_two")]
    pub view_every: usize,
    /// Horizontal field of view of the front camera (a 4:1 image), degrees. A network must be
    /// driven (`ssil drive --camera-fov-deg`) with the camera it was trained on.
    #[arg(long, default_value_t = CameraConfig::DEFAULT_HORIZONTAL_FOV_DEG)]
    #[serde(skip_serializing_if = "is_default_fov_deg")]
    pub camera_fov_deg: f64,
    /// Output folder for `<town>-s<seed>-r<route>.mcap` and `simulate.json`.
    #[arg(long)]
    pub out: PathBuf,
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's signature
const fn is_zero(n: &usize) -> bool {
    *n == 0
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's signature
const fn is_two(n: &usize) -> bool {
    *n == 2
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's signature
fn is_default_fov_deg(fov_deg: &f64) -> bool {
    fov_deg.to_bits() == CameraConfig::DEFAULT_HORIZONTAL_FOV_DEG.to_bits()
}

/// The front camera of the recorded drives and of closed loop, with `fov_deg` of horizontal
/// field of view.
///
/// # Errors
/// When `fov_deg` is not in (10°, 170°): `flag` names the setting.
pub fn front_camera(fov_deg: f64, flag: &str) -> anyhow::Result<CameraConfig> {
    if !(fov_deg > 10.0 && fov_deg < 170.0) {
        bail!("{flag} must be in (10, 170) degrees, got {fov_deg}");
    }
    let camera = CameraConfig::front_256x64().with_horizontal_fov_deg(fov_deg);
    camera.validate()?;
    Ok(camera)
}

/// What one simulated route produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// The MCAP file.
    pub bag: PathBuf,
    /// Frames recorded.
    pub frames: usize,
    /// Route length, metres.
    pub route_length_m: f64,
    /// The expert's route completion, percent.
    pub route_completion_pct: f64,
    /// The expert's driving score, percent.
    pub driving_score_pct: f64,
    /// The weather of the drive.
    #[serde(default)]
    pub weather: String,
    /// `<bag stem>.perturbation.json` when the drive was perturbed.
    #[serde(default)]
    pub perturbation: Option<PathBuf>,
    /// Frames recorded inside a perturbation pulse.
    #[serde(default)]
    pub perturbed_frames: usize,
    /// `<bag stem>.views.json` when the drive has extra views ([`ViewsFile`]).
    #[serde(default)]
    pub views: Option<PathBuf>,
}

/// `<bag stem>.views.json`: the extra views of a drive. Bag `bags[j]` (a path relative to this
/// file's folder, `<bag stem>.views/view<j>.mcap`) holds view `j` of every
/// augmented frame, as camera-only frames at the recorded frame's time with the expert's
/// command from the view's pose; `frames[n]` is the recorded frame of the bags' `n`-th frame
/// and `offsets[j][n]` its view's offset.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ViewsFile {
    /// The view bags (paths relative to this file's folder).
    pub bags: Vec<String>,
    /// The recorded frame (index in the drive's bag) of each view frame.
    pub frames: Vec<usize>,
    /// Per bag, per view frame: `[right_m, yaw_right_rad]` (positive = right, clockwise).
    pub offsets: Vec<Vec<[f64; 2]>>,
}

/// `<bag stem>.perturbation.json`: the pulses of a perturbed drive and the frames inside them.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PerturbationFile {
    /// Frame period, seconds.
    pub frame_period_s: f64,
    /// Each pulse: start and length in seconds, peak steering-wheel offset in rad (positive =
    /// right).
    pub pulses: Vec<[f64; 3]>,
    /// Indices of the frames whose steering command carried an offset (in recording order).
    pub perturbed_frames: Vec<usize>,
}

/// The town of `--town`: a built-in name, a variant of one (`town01-v3`, see
/// [`TownSpec::builtin_or_variant`]) or a TOML spec file.
///
/// # Errors
/// When it is none of these, or the file is unreadable or invalid.
pub fn town_spec(town: &str) -> anyhow::Result<TownSpec> {
    let path = Path::new(town);
    if !path.is_file() {
        return TownSpec::builtin_or_variant(town).with_context(|| {
            format!(
                "--town {town}: neither a built-in town ({}), a variant of one (`town01-v3`), nor a file",
                TownSpec::BUILTIN_NAMES.join(", ")
            )
        });
    }
    TownSpec::from_toml(&read_text(path)?).with_context(|| path.display().to_string())
}

/// The simulated vehicle of a preset name.
///
/// # Errors
/// For an unknown preset.
pub fn sim_vehicle(name: &str) -> anyhow::Result<driving_sim::VehicleConfig> {
    let params = ackermann_geometry::VehicleParams::preset(name).with_context(|| {
        format!(
            "--vehicle {name}: unknown preset ({})",
            ackermann_geometry::VehicleParams::PRESETS.join(", ")
        )
    })?;
    Ok(driving_sim::VehicleConfig::for_vehicle(params))
}

/// A bag being recorded: frames are encoded on a thread of their own into a temporary file
/// beside `bag`, which [`finish_bag`] puts in place (dropped on an error, it is removed).
///
/// # Errors
/// When the temporary file cannot be created or the bag's header cannot be written (naming
/// the bag).
pub fn bag_writer(bag: &Path) -> anyhow::Result<BackgroundWriter<BufWriter<AtomicFile>>> {
    BackgroundWriter::new(BufWriter::new(AtomicFile::create(bag)?), WriterConfig::default())
        .with_context(|| format!("{}: cannot write", bag.display()))
}

/// Writes what is queued and the summary of a bag of [`bag_writer`], then puts it in place at
/// `bag` (synced, renamed, its directory synced).
///
/// # Errors
/// When a frame, the summary or the file fails (naming the bag).
pub fn finish_bag(writer: BackgroundWriter<BufWriter<AtomicFile>>, bag: &Path) -> anyhow::Result<()> {
    writer
        .finish()
        .with_context(|| format!("{}: cannot write", bag.display()))?
        .into_inner()
        .map_err(std::io::IntoInnerError::into_error)
        .with_context(|| format!("{}: cannot write", bag.display()))?
        .commit()?;
    Ok(())
}

/// Simulates and records; returns one summary per route.
pub fn simulate(args: &SimulateArgs) -> anyhow::Result<Vec<RunSummary>> {
    let spec = town_spec(&args.town)?;
    let world = World::new(&spec, args.seed)?;
    let lidar = match args.lidar_beams {
        0 => None,
        16 => Some(LidarConfig::vlp16()),
        32 => Some(LidarConfig::hdl32e()),
        64 => Some(LidarConfig::hdl64e()),
        other => bail!("--lidar-beams must be 0, 16, 32 or 64, got {other}"),
    };
    let mut config = SimConfig::default_q7();
    config.camera = Some(front_camera(args.camera_fov_deg, "--camera-fov-deg")?);
    config.vehicle = sim_vehicle(&args.vehicle)?;
    config.lidar = lidar.map(|l| l.with_columns(args.lidar_columns));
    if args.views > 0 {
        config.views = Some(driving_sim::ViewAugmentation {
            views_per_frame: args.views,
            every_frames: args.view_every.max(1),
            ..driving_sim::ViewAugmentation::default()
        });
    }
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "minutes → frames, bounded below"
    )]
    let max_frames = (args.minutes.max(0.0) * 60e9 / config.frame_period_ns as f64) as usize;
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let name = Path::new(&args.town)
        .file_stem()
        .map_or_else(|| args.town.clone(), |s| s.to_string_lossy().into_owned());
    let mut out = Vec::new();
    let weathers = drive_weathers(&world, args.routes);
    for (r, weather) in (0..args.routes).zip(weathers) {
        let route = world.sample_route(r, 200.0, 5000.0)?;
        config.weather = Some(weather.clone());
        let horizon_s = max_frames as f64 * config.frame_period_ns as f64 * 1e-9;
        let pulses = args.perturb.then(|| {
            Perturbations::new(
                &PerturbationConfig::default(),
                args.seed.wrapping_mul(1_000_003).wrapping_add(r),
                horizon_s,
            )
        });
        let mut perturbed = Vec::new();
        let bag = args.out.join(format!("{name}-s{}-r{r}.mcap", args.seed));
        // Encoding and compressing frame n overlaps with simulating frame n + 1. Each bag is
        // streamed into a temporary file beside it, put in place once finished (removed when
        // dropped on an error).
        let mut writer = bag_writer(&bag)?;
        // In a folder of their own, so that a folder of drives read as a dataset
        // (`--dataset synthetic --root OUT`) holds only the drives.
        let view_dir_name = format!("{name}-s{}-r{r}.views", args.seed);
        let view_bags: Vec<PathBuf> = (0..args.views)
            .map(|j| args.out.join(&view_dir_name).join(format!("view{j}.mcap")))
            .collect();
        if args.views > 0 {
            let dir = args.out.join(&view_dir_name);
            std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
        }
        let mut view_writers = view_bags
            .iter()
            .map(|b| Ok((b, bag_writer(b)?)))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let mut views = ViewsFile {
            bags: (0..args.views)
                .map(|j| format!("{view_dir_name}/view{j}.mcap"))
                .collect(),
            frames: Vec::new(),
            offsets: vec![Vec::new(); args.views],
        };
        let mut sim = Simulation::new(&world, route, config.clone())?;
        let bar = progress_bar(max_frames, "frames", format!("simulate route {r}"));
        let mut frames = 0;
        let mut command = None;
        while frames < max_frames {
            let stepped = match command {
                None => sim.step()?,
                Some(c) => sim.step_with_steering(c)?,
            };
            let Some(rec) = stepped else { break };
            if let Some(p) = &pulses {
                // The command issued at this frame, held until the next: the expert's plus the
                // pulse's offset at this frame's time.
                let t_s = rec.frame.timestamp.0 as f64 * 1e-9;
                let offset = p.offset_rad(t_s);
                if p.is_active(t_s) {
                    perturbed.push(frames);
                }
                command = Some(rec.expert.steering_wheel_angle_rad + offset);
            }
            let label = ExpertLabel {
                steering_wheel_angle_rad: rec.expert.steering_wheel_angle_rad,
                wheel_angle_rad: rec.expert.wheel_angle_rad,
            };
            if !rec.views.is_empty() {
                views.frames.push(frames);
                for ((v, (vbag, w)), offsets) in rec
                    .views
                    .into_iter()
                    .zip(&mut view_writers)
                    .zip(&mut views.offsets)
                {
                    offsets.push([v.offset.right_m, v.offset.yaw_right_rad]);
                    let frame = dataset::Frame {
                        timestamp: rec.frame.timestamp,
                        camera: Some(v.camera),
                        instruction: rec.frame.instruction,
                        speed_mps: rec.frame.speed_mps,
                        world_from_vehicle: Some(v.world_from_vehicle),
                        ..dataset::Frame::default()
                    };
                    let label = ExpertLabel {
                        steering_wheel_angle_rad: v.expert.steering_wheel_angle_rad,
                        wheel_angle_rad: v.expert.wheel_angle_rad,
                    };
                    w.write_frame(frame, Some(label))
                        .with_context(|| format!("{}: cannot write", vbag.display()))?;
                }
            }
            writer
                .write_frame(rec.frame, Some(label))
                .with_context(|| format!("{}: cannot write", bag.display()))?;
            frames += 1;
            bar.inc(1);
        }
        bar.finish_and_clear();
        finish_bag(writer, &bag)?;
        for (vbag, w) in view_writers {
            finish_bag(w, vbag)?;
        }
        let views = if args.views > 0 {
            let file = bag.with_extension("views.json");
            write_atomic(&file, serde_json::to_string(&views)?.as_bytes())?;
            Some(file)
        } else {
            None
        };
        let perturbation = match &pulses {
            Some(p) => {
                let file = bag.with_extension("perturbation.json");
                let record = PerturbationFile {
                    frame_period_s: config.frame_period_ns as f64 * 1e-9,
                    pulses: p
                        .pulses()
                        .iter()
                        .map(|q| [q.start_s, q.duration_s, q.amplitude_rad])
                        .collect(),
                    perturbed_frames: perturbed.clone(),
                };
                write_atomic(&file, serde_json::to_string(&record)?.as_bytes())?;
                Some(file)
            }
            None => None,
        };
        let score: RouteScore = sim.score();
        out.push(RunSummary {
            bag,
            frames,
            route_length_m: score.route_length_m,
            route_completion_pct: score.route_completion_pct,
            driving_score_pct: score.driving_score_pct,
            weather,
            perturbation,
            perturbed_frames: perturbed.len(),
            views,
        });
    }
    write_atomic(
        &args.out.join("simulate.json"),
        serde_json::to_string_pretty(&out)?.as_bytes(),
    )?;
    Ok(out)
}

/// Runs `ssil simulate`.
pub fn run(args: &SimulateArgs) -> anyhow::Result<()> {
    for s in simulate(args)? {
        #[allow(clippy::print_stderr)]
        {
            eprintln!(
                "{}: {} frames, route {:.0} m, expert RC {:.1} % DS {:.1} %",
                s.bag.display(),
                s.frames,
                s.route_length_m,
                s.route_completion_pct,
                s.driving_score_pct
            );
        }
    }
    Ok(())
}

/// The weathers of a town's first `routes` recorded drives: route r drives the town's weathers
/// in turn, from the one the seed draws. The pipeline's training-town diagnostic drives the same.
#[must_use]
pub fn drive_weathers(world: &World, routes: u64) -> Vec<String> {
    let weathers = world.weather_names();
    let first = weathers
        .iter()
        .position(|w| *w == world.weather().name)
        .unwrap_or(0);
    (0..routes)
        .map(|r| {
            let i = (first as u64 + r) % weathers.len().max(1) as u64;
            #[expect(
                clippy::cast_possible_truncation,
                reason = "`i` is below `weathers.len()` (taken modulo it), so it fits usize"
            )]
            weathers[i as usize].clone()
        })
        .collect()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_front_camera_takes_its_field_of_view_and_refuses_a_degenerate_one() {
        for fov_deg in [60.0, 100.0, 120.0] {
            let c = front_camera(fov_deg, "--camera-fov-deg").unwrap();
            let half = (fov_deg / 2.0_f64).to_radians();
            // A pinhole: the image edge (128 px from the centre) is at half the field of view.
            assert!((c.focal_px() - 128.0 / half.tan()).abs() < 1e-9, "{fov_deg}°");
            assert_eq!((c.width_px, c.height_px), (256, 64));
        }
        for bad in [0.0, 10.0, 170.0, f64::NAN, -90.0] {
            let e = front_camera(bad, "simulate.camera_fov_deg")
                .unwrap_err()
                .to_string();
            assert!(e.contains("simulate.camera_fov_deg"), "{e}");
        }
    }

    #[test]
    fn drives_take_the_towns_weathers_in_turn_from_the_seeds() {
        for seed in [1, 2, 3] {
            let world = World::new(&town_spec("town01").unwrap(), seed).unwrap();
            let names = world.weather_names().to_vec();
            assert!(names.len() >= 2, "town01 has {} weathers", names.len());
            let routes = names.len() as u64 + 1;
            let got = drive_weathers(&world, routes);
            assert_eq!(got.len(), names.len() + 1);
            assert_eq!(
                got[0],
                world.weather().name,
                "seed {seed}: the first drive is the seed's weather"
            );
            // Every weather once before any repeats, then the cycle starts over.
            let mut first_round = got[..names.len()].to_vec();
            first_round.sort();
            let mut all = names.clone();
            all.sort();
            assert_eq!(first_round, all, "seed {seed}");
            assert_eq!(got[names.len()], got[0]);
        }
    }
}
