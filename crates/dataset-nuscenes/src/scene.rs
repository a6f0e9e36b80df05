//! Building the frames of one scene from the tables: the sample chain, the sweeps, the
//! transform chain, the CAN bus association and the instructions.

use std::fs;
use std::path::{Path, PathBuf};

use dataset::{Instruction, SceneTable};
use spatial::{AxisConvention, Pose, Timestamp, Trajectory};

use crate::config::{FrameSelection, InstructionBody};
use crate::series::Series;
use crate::tables::NuscenesTables;
use crate::{NuscenesConfig, NuscenesError, Tolerance, can};

/// Scenes the devkit lists as having no CAN bus data (`can_blacklist` in `can_bus_api.py`).
pub const CAN_BLACKLIST: [u16; 21] = [
    161, 162, 163, 164, 165, 166, 167, 168, 170, 171, 172, 173, 174, 175, 176, 309, 310, 311, 312, 313, 314,
];

const LIDAR: &str = "LIDAR_TOP";
const CAMERA: &str = "CAM_FRONT";

/// A sensor file of a frame.
#[derive(Debug, Clone)]
pub(crate) struct FileRef {
    pub path: PathBuf,
    pub timestamp: Timestamp,
}

/// Everything about one frame except the sensor payloads, resolved when the dataset is opened.
#[derive(Debug, Clone)]
pub(crate) struct FrameRecord {
    pub timestamp: Timestamp,
    pub lidar: Option<FileRef>,
    pub camera: Option<FileRef>,
    pub vehicle_from_lidar: Option<Pose>,
    pub world_from_vehicle: Option<Pose>,
    pub steering_left_rad: Option<f64>,
    pub speed_mps: Option<f64>,
    pub instruction: Option<Instruction>,
}

/// One scene, ready to serve frames (its frame records are kept beside it, in the
/// [`dataset::SceneTable`]).
#[derive(Debug, Clone)]
pub(crate) struct SceneData {
    pub location: String,
    /// A CAN bus file that exists but could not be read: every frame reports it.
    pub can_error: Option<(PathBuf, String)>,
}

fn scene_number(name: &str) -> Option<u16> {
    name.strip_prefix("scene-")?.parse().ok()
}

/// The sample indices of a scene, following `first_sample_token` and `next`.
fn sample_chain(t: &NuscenesTables, scene: usize) -> Result<Vec<usize>, NuscenesError> {
    let rec = &t.scenes[scene];
    let chain_err = |reason: String| NuscenesError::Chain {
        scene: rec.name.clone(),
        reason,
    };
    let mut out = Vec::new();
    let mut token = rec.first_sample_token.as_str();
    while !token.is_empty() {
        let s = *t.sample_by_token.get(token).ok_or_else(|| {
            chain_err(format!(
                "sample token {token:?} (first_sample_token or next) names no sample"
            ))
        })?;
        if t.sample_scene[s] != scene {
            return Err(chain_err(format!("sample {token:?} belongs to another scene")));
        }
        if out.len() >= t.samples.len() {
            return Err(chain_err("the sample chain loops".to_owned()));
        }
        out.push(s);
        token = &t.samples[s].next;
    }
    Ok(out)
}

/// All `sample_data` records of one sensor in a scene, in chain order, starting from any one of
/// them: `prev` back to the start, then `next` to the end. The walk stops where the chain ends
/// or enters another scene.
fn sensor_chain(t: &NuscenesTables, scene: usize, start: usize) -> Result<Vec<usize>, NuscenesError> {
    let name = &t.scenes[scene].name;
    let channel = t.channel_of(start).to_owned();
    let chain_err = |reason: String| NuscenesError::Chain {
        scene: name.clone(),
        reason,
    };
    let step = |sd: usize, backwards: bool| -> Result<Option<usize>, NuscenesError> {
        let rec = &t.sample_data[sd];
        let token = if backwards { &rec.prev } else { &rec.next };
        if token.is_empty() {
            return Ok(None);
        }
        let next = *t.sd_by_token.get(token.as_str()).ok_or_else(|| {
            chain_err(format!(
                "sample_data {:?} links to unknown token {token:?}",
                rec.token
            ))
        })?;
        if t.sample_scene[t.sd_sample[next]] != scene {
            return Ok(None);
        }
        if t.channel_of(next) != channel {
            return Err(chain_err(format!(
                "sample_data {:?} ({channel}) links to {token:?} of {}",
                rec.token,
                t.channel_of(next)
            )));
        }
        Ok(Some(next))
    };
    let limit = t.sample_data.len();
    let mut back = vec![start];
    while let Some(p) = step(back[back.len() - 1], true)? {
        if back.len() > limit {
            return Err(chain_err(format!("the {channel} chain loops")));
        }
        back.push(p);
    }
    back.reverse();
    let mut cur = start;
    while let Some(n) = step(cur, false)? {
        if back.len() > limit {
            return Err(chain_err(format!("the {channel} chain loops")));
        }
        back.push(n);
        cur = n;
    }
    Ok(back)
}

/// The nearest record of `chain` in time to `t_us`, within `tol_us`.
fn nearest(t: &NuscenesTables, chain: &[usize], t_us: i64, tol_us: i64) -> Option<usize> {
    let i = chain.partition_point(|&sd| t.sample_data[sd].timestamp < t_us);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|k| chain.get(k).copied())
        .map(|sd| (sd, t.sample_data[sd].timestamp.abs_diff(t_us)))
        .filter(|&(_, d)| d <= tol_us.unsigned_abs())
        .min_by_key(|&(_, d)| d)
        .map(|(sd, _)| sd)
}

/// `(lidar sd, camera sd, fallback time µs)` per frame.
type FrameSources = Vec<(Option<usize>, Option<usize>, i64)>;

fn frame_sources(
    t: &NuscenesTables,
    scene: usize,
    samples: &[usize],
    config: &NuscenesConfig,
) -> Result<FrameSources, NuscenesError> {
    match config.frames {
        FrameSelection::KeyFrames => Ok(samples
            .iter()
            .map(|&s| {
                (
                    t.key_data[s].get(LIDAR).copied(),
                    t.key_data[s].get(CAMERA).copied(),
                    t.samples[s].timestamp,
                )
            })
            .collect()),
        FrameSelection::Sweeps => {
            let first = |channel: &str| samples.iter().find_map(|&s| t.key_data[s].get(channel).copied());
            let Some(lidar0) = first(LIDAR) else {
                return Ok(Vec::new());
            };
            let lidar = sensor_chain(t, scene, lidar0)?;
            let camera = match first(CAMERA) {
                Some(c) => sensor_chain(t, scene, c)?,
                None => Vec::new(),
            };
            Ok(lidar
                .into_iter()
                .map(|sd| {
                    let ts = t.sample_data[sd].timestamp;
                    (Some(sd), nearest(t, &camera, ts, config.camera_tolerance_us), ts)
                })
                .collect())
        }
    }
}

/// A short list of paths for a warning: the count and the first one.
fn missing_warning(what: &str, missing: &[PathBuf], total: usize) -> Option<String> {
    let first = missing.first()?;
    Some(format!(
        "{} of {total} {what} files are missing (first: {}); those frames fail to load",
        missing.len(),
        first.display()
    ))
}

/// The CAN bus series of one scene.
#[derive(Default)]
struct SceneCan {
    steering: Option<Series>,
    speed_pose: Option<Series>,
    speed_monitor: Option<Series>,
    error: Option<(PathBuf, String)>,
}

fn read_can<T>(
    path: &Path,
    parse: fn(&str) -> Result<Vec<T>, NuscenesError>,
    error: &mut Option<(PathBuf, String)>,
    warnings: &mut Vec<String>,
) -> Option<Vec<T>> {
    if !path.is_file() {
        return None;
    }
    let result = fs::read_to_string(path)
        .map_err(|cause| NuscenesError::Io {
            path: path.to_owned(),
            cause,
        })
        .and_then(|text| parse(&text).map_err(|e| e.in_file(path)));
    match result {
        Ok(v) => Some(v),
        Err(e) => {
            warnings.push(format!(
                "CAN bus file cannot be read, every frame reports it: {e}"
            ));
            if error.is_none() {
                *error = Some((path.to_owned(), e.to_string()));
            }
            None
        }
    }
}

fn load_can(root: &Path, name: &str, warnings: &mut Vec<String>) -> SceneCan {
    let dir = root.join("can_bus");
    let file = |message: &str| dir.join(format!("{name}_{message}.json"));
    let (p_steer, p_pose, p_vm) = (file("steeranglefeedback"), file("pose"), file("vehicle_monitor"));
    let blacklisted = scene_number(name).is_some_and(|n| CAN_BLACKLIST.contains(&n));
    let note = if blacklisted {
        " (the devkit lists this scene as having no CAN bus data)"
    } else {
        ""
    };
    if !(p_steer.is_file() || p_pose.is_file() || p_vm.is_file()) {
        warnings.push(format!(
            "no CAN bus data ({}/{name}_*.json){note}: steering and speed are None",
            dir.display()
        ));
        return SceneCan::default();
    }
    let mut can = SceneCan::default();
    let mut error = None;
    if let Some(msgs) = read_can(&p_steer, can::parse_steer_angle_feedback, &mut error, warnings) {
        can.steering = Some(Series::new(
            msgs.iter().map(|m| (m.utime_us, m.angle_left_rad)).collect(),
        ));
    } else if !p_steer.is_file() {
        warnings.push(format!(
            "{} is missing{note}: steering is None",
            p_steer.display()
        ));
    }
    if let Some(msgs) = read_can(&p_pose, can::parse_can_pose, &mut error, warnings) {
        can.speed_pose = Some(Series::new(
            msgs.iter().map(|m| (m.utime_us, m.vel_mps[0])).collect(),
        ));
    } else if !p_pose.is_file() {
        warnings.push(format!(
            "{} is missing: speed comes from vehicle_monitor if present",
            p_pose.display()
        ));
    }
    if let Some(msgs) = read_can(&p_vm, can::parse_vehicle_monitor, &mut error, warnings) {
        can.speed_monitor = Some(Series::new(
            msgs.iter()
                .map(|m| (m.utime_us, m.vehicle_speed_kmh / 3.6))
                .collect(),
        ));
    } else if !p_vm.is_file() {
        warnings.push(format!("{} is missing (vehicle_monitor)", p_vm.display()));
    }
    can.error = error;
    can
}

fn lookup(series: Option<&Series>, t_us: i64, tol: Tolerance) -> Option<f64> {
    series.and_then(|s| s.at(t_us, tol))
}

/// Builds the frames of scene `scene` (an index into the tables) and appends them, with the
/// scene's name, warnings and [`SceneData`], to `scenes`.
pub(crate) fn build_scene(
    t: &NuscenesTables,
    scene: usize,
    root: &Path,
    config: &NuscenesConfig,
    scenes: &mut SceneTable<SceneData, FrameRecord>,
) -> Result<(), NuscenesError> {
    let name = t.scenes[scene].name.clone();
    let mut warnings = Vec::new();
    let samples = sample_chain(t, scene)?;
    if let Some(n) = t.scenes[scene].nbr_samples
        && n != samples.len()
    {
        warnings.push(format!(
            "nbr_samples is {n} but the sample chain has {}",
            samples.len()
        ));
    }
    let sources = frame_sources(t, scene, &samples, config)?;
    let ssil_from_iso = AxisConvention::Iso8855.to_from_pose(AxisConvention::Ssil);
    let iso_from_ssil = ssil_from_iso.inverse();

    let mut frames = Vec::with_capacity(sources.len());
    let mut bodies = Vec::with_capacity(sources.len());
    let (mut missing_lidar, mut missing_camera) = (Vec::new(), Vec::new());
    let (mut no_lidar, mut no_camera) = (0usize, 0usize);
    for &(lidar_sd, camera_sd, fallback_us) in &sources {
        let file = |sd: usize| FileRef {
            path: root.join(&t.sample_data[sd].filename),
            timestamp: Timestamp::from_micros(t.sample_data[sd].timestamp),
        };
        let lidar = lidar_sd.map(file);
        let camera = camera_sd.map(file);
        for (f, missing) in [(&lidar, &mut missing_lidar), (&camera, &mut missing_camera)] {
            if let Some(f) = f
                && !f.path.is_file()
            {
                missing.push(f.path.clone());
            }
        }
        no_lidar += usize::from(lidar.is_none());
        no_camera += usize::from(camera.is_none());
        // The ego pose of the LiDAR sweep, else of the image.
        let pose_sd = lidar_sd.or(camera_sd);
        let global_from_ego = pose_sd.map(|sd| t.global_from_ego_of(sd));
        let ego_from_lidar = lidar_sd.map(|sd| t.ego_from_sensor_of(sd));
        let body = match config.instruction_body {
            InstructionBody::LidarTop => global_from_ego.zip(ego_from_lidar).map(|(g, e)| g * e),
            InstructionBody::Vehicle => global_from_ego.map(|g| g * iso_from_ssil),
        };
        bodies.push(body);
        frames.push(FrameRecord {
            timestamp: lidar
                .as_ref()
                .map_or(Timestamp::from_micros(fallback_us), |f| f.timestamp),
            lidar,
            camera,
            vehicle_from_lidar: ego_from_lidar.map(|e| ssil_from_iso * e),
            world_from_vehicle: global_from_ego.map(|g| g * iso_from_ssil),
            steering_left_rad: None,
            speed_mps: None,
            instruction: None,
        });
    }
    let n = frames.len();
    if no_lidar > 0 {
        warnings.push(format!(
            "{no_lidar} of {n} frames have no {LIDAR} key frame: lidar is None"
        ));
    }
    if no_camera > 0 {
        warnings.push(format!(
            "{no_camera} of {n} frames have no {CAMERA} image: camera is None"
        ));
    }
    warnings.extend(missing_warning(LIDAR, &missing_lidar, n));
    warnings.extend(missing_warning(CAMERA, &missing_camera, n));

    label_instructions(config, &mut frames, &bodies, &mut warnings);

    let can = load_can(root, &name, &mut warnings);
    let (mut outside_steer, mut outside_speed) = (0usize, 0usize);
    for f in &mut frames {
        let t_us = f.timestamp.as_nanos() / 1_000;
        f.steering_left_rad = lookup(can.steering.as_ref(), t_us, config.can.steering);
        f.speed_mps = lookup(can.speed_pose.as_ref(), t_us, config.can.pose)
            .or_else(|| lookup(can.speed_monitor.as_ref(), t_us, config.can.vehicle_monitor));
        outside_steer += usize::from(can.steering.is_some() && f.steering_left_rad.is_none());
        outside_speed +=
            usize::from((can.speed_pose.is_some() || can.speed_monitor.is_some()) && f.speed_mps.is_none());
    }
    if outside_steer > 0 {
        let span = can.steering.as_ref().and_then(Series::span_us);
        warnings.push(format!(
            "{outside_steer} of {n} frames have no steeranglefeedback message within the tolerance \
             (messages span {span:?} µs): steering is None"
        ));
    }
    if outside_speed > 0 {
        warnings.push(format!(
            "{outside_speed} of {n} frames have no pose or vehicle_monitor message within the \
             tolerance: speed is None"
        ));
    }
    if can.steering.as_ref().is_some_and(Series::is_empty) {
        warnings.push("steeranglefeedback holds no messages".to_owned());
    }
    let data = SceneData {
        location: t.location_of(scene).to_owned(),
        can_error: can.error,
    };
    scenes.push(name, warnings, data, frames);
    Ok(())
}

/// Applies the instruction rule to the frames that have a body pose.
fn label_instructions(
    config: &NuscenesConfig,
    frames: &mut [FrameRecord],
    bodies: &[Option<Pose>],
    warnings: &mut Vec<String>,
) {
    let with_pose: Vec<usize> = (0..frames.len()).filter(|&i| bodies[i].is_some()).collect();
    let poses = with_pose.iter().filter_map(|&i| bodies[i]).collect();
    let times = with_pose.iter().map(|&i| frames[i].timestamp).collect();
    let labels = Trajectory::new(poses, Some(times))
        .map_err(|e| e.to_string())
        .and_then(|traj| config.instruction.label(&traj).map_err(|e| e.to_string()));
    match labels {
        Ok(labels) => {
            for (&i, l) in with_pose.iter().zip(labels) {
                frames[i].instruction = Some(l.instruction);
            }
        }
        Err(e) => warnings.push(format!("no instructions for this scene: {e}")),
    }
    let unlabelled = frames.iter().filter(|f| f.instruction.is_none()).count();
    if unlabelled > 0 && unlabelled < frames.len() {
        warnings.push(format!(
            "{unlabelled} of {} frames have no pose for the instruction rule: instruction is None",
            frames.len()
        ));
    }
}
