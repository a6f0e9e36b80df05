//! Building one drive (scene) when the dataset is opened: the sidecars, the files they name,
//! the bus signals at each frame, and the instructions from dead reckoning.

use std::fs;
use std::path::{Path, PathBuf};

use dataset::{Instruction, SceneTable};
use spatial::Pose;

use crate::{
    A2d2Config, A2d2Error, BusSignals, CameraFrame, DeadReckoning, SensorConfig, Tolerance,
    parse_bus_signals, parse_camera_frame,
};

/// One frame, resolved at open.
#[derive(Debug, Clone)]
pub(crate) struct FrameRecord {
    pub sidecar: CameraFrame,
    pub image_path: PathBuf,
    pub npz_path: PathBuf,
    pub steering_rad: Option<f64>,
    pub speed_mps: Option<f64>,
    pub instruction: Option<Instruction>,
}

/// One drive, ready to serve frames (its frame records are kept beside it, in the
/// [`dataset::SceneTable`]).
#[derive(Debug, Clone)]
pub(crate) struct SceneData {
    /// `vehicle_from_view` of the camera view with the vehicle in SSIL axes.
    pub ssil_from_view: Pose,
    pub bus_error: Option<(PathBuf, String)>,
    pub dead_reckoning: Option<DeadReckoning>,
}

pub(crate) fn read_text(path: &Path) -> Result<String, A2d2Error> {
    fs::read_to_string(path).map_err(|cause| {
        if cause.kind() == std::io::ErrorKind::NotFound {
            A2d2Error::Missing {
                path: path.to_owned(),
            }
        } else {
            A2d2Error::Io {
                path: path.to_owned(),
                cause,
            }
        }
    })
}

fn list(dir: &Path, ext: &str) -> Result<Vec<PathBuf>, A2d2Error> {
    let io = |cause| A2d2Error::Io {
        path: dir.to_owned(),
        cause,
    };
    let mut out = Vec::new();
    for entry in fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if path.is_file() && path.extension().and_then(|e| e.to_str()) == Some(ext) {
            out.push(path);
        }
    }
    out.sort();
    Ok(out)
}

fn first_missing(what: &str, missing: &[&Path], total: usize) -> Option<String> {
    let first = missing.first()?;
    Some(format!(
        "{} of {total} {what} files are missing (first: {}); those frames fail to load",
        missing.len(),
        first.display()
    ))
}

/// `bus/<seqid>_bus_signals.json`, else the only `*_bus_signals.json` in `bus/`.
fn find_bus(scene_dir: &Path, name: &str) -> Option<PathBuf> {
    let bus = scene_dir.join("bus");
    let exact = bus.join(format!("{}_bus_signals.json", name.replace('_', "")));
    if exact.is_file() {
        return Some(exact);
    }
    let others: Vec<PathBuf> = list(&bus, "json")
        .ok()?
        .into_iter()
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with("_bus_signals.json"))
        })
        .collect();
    match others.as_slice() {
        [one] => Some(one.clone()),
        _ => None,
    }
}

fn same_view(a: &crate::View, b: &crate::View) -> bool {
    let close = |x: &[f64; 3], y: &[f64; 3]| x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 1e-6);
    close(&a.origin, &b.origin) && close(&a.x_axis, &b.x_axis) && close(&a.y_axis, &b.y_axis)
}

/// The sidecars of a camera folder, parsed and sorted by `cam_tstamp`; unreadable ones are
/// reported in `warnings`.
fn sidecars(camera_dir: &Path, warnings: &mut Vec<String>) -> Result<Vec<(PathBuf, CameraFrame)>, A2d2Error> {
    let mut out = Vec::new();
    let mut bad = Vec::new();
    for path in list(camera_dir, "json")? {
        match read_text(&path).and_then(|t| parse_camera_frame(&t).map_err(|e| e.in_file(&path))) {
            Ok(frame) => out.push((path, frame)),
            Err(e) => bad.push(e),
        }
    }
    if let Some(first) = bad.first() {
        warnings.push(format!(
            "{} camera frame JSON files cannot be read and are left out (first: {first})",
            bad.len()
        ));
    }
    out.sort_by(|a, b| (a.1.cam_tstamp_us, &a.0).cmp(&(b.1.cam_tstamp_us, &b.0)));
    Ok(out)
}

fn load_bus(
    scene_dir: &Path,
    name: &str,
    warnings: &mut Vec<String>,
) -> (Option<BusSignals>, Option<(PathBuf, String)>) {
    let Some(path) = find_bus(scene_dir, name) else {
        warnings.push(format!(
            "no bus signals ({}): steering, speed and instruction are None",
            scene_dir
                .join("bus")
                .join(format!("{}_bus_signals.json", name.replace('_', "")))
                .display()
        ));
        return (None, None);
    };
    match read_text(&path).and_then(|t| parse_bus_signals(&t).map_err(|e| e.in_file(&path))) {
        Ok(bus) => {
            let missing: Vec<&str> = crate::bus::SIGNALS
                .iter()
                .zip(bus.present())
                .filter(|(_, present)| !present)
                .map(|(s, _)| *s)
                .collect();
            if !missing.is_empty() {
                warnings.push(format!("{} has no {}", path.display(), missing.join(", ")));
            }
            let (sentinels, bad_signs) = bus.invalid_steering_samples();
            if sentinels + bad_signs > 0 {
                warnings.push(format!(
                    "{sentinels} steering samples are sentinels (614.10 / 614.25) and {bad_signs} sign samples are \
                     not 0 or 1: frames that land on them have no steering"
                ));
            }
            (Some(bus), None)
        }
        Err(e) => {
            warnings.push(format!(
                "the bus signals cannot be read, every frame reports it: {e}"
            ));
            (None, Some((path, e.to_string())))
        }
    }
}

/// Dead-reckons speed and yaw rate over the frames' span (plus the horizon) inside the bus
/// span.
fn dead_reckon(bus: &BusSignals, frames: &[FrameRecord], config: &A2d2Config) -> Option<DeadReckoning> {
    let first = frames
        .first()?
        .sidecar
        .cam_tstamp_us
        .saturating_add(config.bus_time_offset_us);
    let last = frames
        .last()?
        .sidecar
        .cam_tstamp_us
        .saturating_add(config.bus_time_offset_us);
    let (s0, s1) = bus.span_us("vehicle_speed")?;
    let (w0, w1) = bus.span_us("angular_velocity_omega_z")?;
    let horizon_us = (config.instruction.horizon_s * 1e6).round();
    #[expect(clippy::cast_possible_truncation, reason = "clamped to ±1e15 µs (31 years)")]
    let horizon_us = horizon_us.clamp(0.0, 1e15) as i64;
    let start = first.max(s0).max(w0);
    let end = last.saturating_add(horizon_us).min(s1).min(w1);
    DeadReckoning::integrate(
        start,
        end,
        config.dead_reckoning_step_us,
        |t| bus.speed_mps_at(t, Tolerance::UNLIMITED),
        |t| bus.yaw_rate_radps_at(t, Tolerance::UNLIMITED),
    )
}

fn instruction_at(dr: &DeadReckoning, t_us: i64, config: &A2d2Config) -> Option<Instruction> {
    let now = dr.world_from_vehicle(t_us)?;
    let horizon_us = (config.instruction.horizon_s * 1e6).round();
    #[expect(clippy::cast_possible_truncation, reason = "clamped")]
    let target = t_us.saturating_add(horizon_us.clamp(0.0, 1e15) as i64);
    let future = dr.world_from_vehicle(target.min(dr.end_us()))?;
    config.instruction.classify(&now, &future)
}

/// Builds scene `name` in `scene_dir` with the sensor configuration `sensors` and appends it,
/// with its warnings and [`SceneData`], to `scenes`.
pub(crate) fn build_scene(
    scene_dir: &Path,
    name: &str,
    sensors: &SensorConfig,
    sensors_path: &Path,
    config: &A2d2Config,
    scenes: &mut SceneTable<SceneData, FrameRecord>,
) -> Result<(), A2d2Error> {
    let mut warnings = Vec::new();
    let folder = format!("cam_{}", config.camera);
    let camera_dir = scene_dir.join("camera").join(&folder);
    let lidar_dir = scene_dir.join("lidar").join(&folder);
    let ssil_from_view = sensors
        .ssil_vehicle_from_camera(&config.camera)
        .map_err(|e| e.in_file(sensors_path))?;
    let entries = if camera_dir.is_dir() {
        sidecars(&camera_dir, &mut warnings)?
    } else {
        warnings.push(format!(
            "{} is missing: the scene has no frames",
            camera_dir.display()
        ));
        Vec::new()
    };
    let camera_view = sensors.cameras.get(&config.camera).map(|c| c.view);
    let (mut other_camera, mut other_view) = (0usize, 0usize);
    let mut frames: Vec<FrameRecord> = Vec::with_capacity(entries.len());
    for (_, sidecar) in entries {
        other_camera += usize::from(sidecar.cam_name != config.camera);
        other_view +=
            usize::from(matches!((&sidecar.pcld_view, &camera_view), (Some(a), Some(b)) if !same_view(a, b)));
        frames.push(FrameRecord {
            image_path: camera_dir.join(&sidecar.image_png),
            npz_path: lidar_dir.join(&sidecar.pcld_npz),
            sidecar,
            steering_rad: None,
            speed_mps: None,
            instruction: None,
        });
    }
    let n = frames.len();
    if other_camera > 0 {
        warnings.push(format!(
            "{other_camera} of {n} sidecars name another camera than {}",
            config.camera
        ));
    }
    if other_view > 0 {
        warnings.push(format!(
            "{other_view} of {n} sidecars have a pcld_view that differs from cameras.{}.view in {}; the points are \
             transformed with the latter",
            config.camera,
            sensors_path.display()
        ));
    }
    let missing_png: Vec<&Path> = frames
        .iter()
        .map(|f| f.image_path.as_path())
        .filter(|p| !p.is_file())
        .collect();
    let missing_npz: Vec<&Path> = frames
        .iter()
        .map(|f| f.npz_path.as_path())
        .filter(|p| !p.is_file())
        .collect();
    warnings.extend(first_missing("image", &missing_png, n));
    warnings.extend(first_missing("LiDAR npz", &missing_npz, n));

    let (bus, bus_error) = load_bus(scene_dir, name, &mut warnings);
    let dead_reckoning = bus.as_ref().and_then(|b| dead_reckon(b, &frames, config));
    if let Some(bus) = &bus {
        for f in &mut frames {
            let t = f.sidecar.cam_tstamp_us.saturating_add(config.bus_time_offset_us);
            f.steering_rad = bus.steering_wheel_angle_rad_at(t, config.steering);
            f.speed_mps = bus.speed_mps_at(t, config.speed);
            f.instruction = dead_reckoning
                .as_ref()
                .and_then(|dr| instruction_at(dr, t, config));
        }
        let count = |pred: fn(&FrameRecord) -> bool| frames.iter().filter(|f| pred(f)).count();
        for (what, k) in [
            ("steering", count(|f| f.steering_rad.is_none())),
            ("speed", count(|f| f.speed_mps.is_none())),
            ("instruction", count(|f| f.instruction.is_none())),
        ] {
            if k > 0 {
                warnings.push(format!(
                    "{k} of {n} frames have no {what} (outside the bus signals' span, a sentinel, or no data)"
                ));
            }
        }
    }
    let data = SceneData {
        ssil_from_view,
        bus_error,
        dead_reckoning,
    };
    scenes.push(name, warnings, data, frames);
    Ok(())
}
