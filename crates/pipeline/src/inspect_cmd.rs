//! `ssil inspect FILE`: what a reader makes of one file, as JSON (for checks on real data);
//! `ssil inspect --dataset D --root R [--scene S]`: a dataset's scenes, and what the frames of
//! one scene carry.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use clap::{Args, ValueEnum as _};
use dataset::{Frame, LidarScan};
use serde_json::{Value, json};
use spatial::AxisConvention;

use crate::source::{ScanDataset, SourceOptions, open_driving, scene_index};

/// Arguments of `ssil inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// A nuScenes `.pcd.bin`, a KITTI velodyne `.bin`, a `.pcd`, a `.jpg`/`.png` image, an `.mcap`
    /// bag, or A2D2's `cams_lidars.json` (every sensor's `vehicle_from_sensor`).
    #[arg(required_unless_present = "dataset", conflicts_with = "dataset")]
    pub file: Option<PathBuf>,
    /// Summarise a dataset instead of a file: nuscenes, a2d2, mcap or synthetic.
    #[arg(long, value_enum, requires = "root")]
    pub dataset: Option<ScanDataset>,
    /// Dataset root (or bag), with `--dataset`.
    #[arg(long, requires = "dataset")]
    pub root: Option<PathBuf>,
    /// With `--dataset`: also load the first, middle and last frame of this scene (name or
    /// 0-based index) and say what each carries.
    #[arg(long, requires = "dataset")]
    pub scene: Option<String>,
    /// Reader settings (nuScenes version, MCAP topics).
    #[command(flatten)]
    pub source: SourceOptions,
}

/// What one loaded frame carries.
fn frame_summary(f: &Frame) -> Value {
    json!({
        "timestamp_s": f.timestamp.to_string(),
        "lidar": f.lidar.as_ref().map(|l| json!({
            "points": l.len(),
            "axes": format!("{:?}", l.axes()),
            "ring": l.ring().is_some(),
            "per_point_time": l.time_offset_s().is_some(),
            "intensity": l.intensity().is_some(),
        })),
        "camera": f.camera.as_ref().map(|c| json!({ "width": c.image.width(), "height": c.image.height() })),
        "vehicle_from_lidar": f.vehicle_from_lidar.is_some(),
        "steering_wheel_angle_rad": f.steering_wheel_angle_rad,
        "speed_mps": f.speed_mps,
        "instruction": f.instruction.map(|i| i.name()),
        "world_from_vehicle": f.world_from_vehicle.is_some(),
    })
}

/// The dataset summary; `Err` after printing when a probed frame did not load.
fn inspect_dataset(args: &InspectArgs, kind: ScanDataset, root: &Path) -> anyhow::Result<(Value, usize)> {
    if matches!(kind, ScanDataset::Kitti | ScanDataset::PcdDir) {
        let name = kind
            .to_possible_value()
            .map(|v| v.get_name().to_owned())
            .unwrap_or_default();
        bail!(
            "--dataset {name}: a sequence of scans without scenes; inspect one scan with `ssil inspect FILE`"
        );
    }
    let ds = open_driving(kind, root, &args.source)?;
    let scenes: Vec<Value> = ds
        .scenes()
        .iter()
        .map(|s| json!({ "name": s.name, "frames": s.frames, "warnings": s.warnings }))
        .collect();
    let mut v = json!({
        "dataset": ds.kind(),
        "root": root.display().to_string(),
        "scenes": scenes,
        "frames": ds.scenes().iter().map(|s| s.frames).sum::<usize>(),
    });
    let mut failed = 0;
    if let Some(scene) = &args.scene {
        let i = scene_index(ds.as_ref(), scene, root)?;
        let n = ds.scenes()[i].frames;
        let mut probes: Vec<usize> = [0, n / 2, n.saturating_sub(1)]
            .into_iter()
            .filter(|&f| f < n)
            .collect();
        probes.dedup();
        let frames: Vec<Value> = probes
            .iter()
            .map(|&f| match ds.frame(i, f) {
                Ok(frame) => {
                    let mut s = frame_summary(&frame);
                    s["frame"] = json!(f);
                    s
                }
                Err(e) => {
                    failed += 1;
                    json!({ "frame": f, "error": e.to_string() })
                }
            })
            .collect();
        v["scene"] = json!({ "name": ds.scenes()[i].name, "probed_frames": frames });
    }
    Ok((v, failed))
}

fn scan_summary(scan: &LidarScan) -> Value {
    let ring = scan.ring().map(|r| {
        let mut seen = [false; 65_536];
        r.iter().for_each(|&v| seen[usize::from(v)] = true);
        json!({
            "min": r.iter().min(),
            "max": r.iter().max(),
            "distinct": seen.iter().filter(|s| **s).count(),
        })
    });
    let intensity = scan.intensity().map(|i| {
        json!({
            "min": i.iter().copied().fold(f32::INFINITY, f32::min),
            "max": i.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        })
    });
    json!({ "kind": "lidar", "points": scan.len(), "ring": ring, "intensity": intensity })
}

fn inspect(path: &Path) -> anyhow::Result<Value> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if name.ends_with(".mcap") {
        let s = dataset_mcap::BagSummary::read(path)?;
        let topics: serde_json::Map<String, Value> = s
            .topics
            .iter()
            .map(|t| {
                let v = json!({ "schema": t.schema_name, "encoding": t.message_encoding, "messages": t.message_count });
                (t.topic.clone(), v)
            })
            .collect();
        return Ok(json!({
            "format": "mcap",
            "kind": "bag",
            "profile": s.profile,
            "chunks": s.chunks,
            "messages": s.topics.iter().map(|t| t.message_count).sum::<u64>(),
            "undefined_channel_messages": s.undefined_channel_messages,
            "topics": topics,
        }));
    }
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let at = |e: &dyn std::fmt::Display| anyhow::anyhow!("{}: {e}", path.display());
    let v = if name.ends_with(".pcd.bin") {
        summary_with(
            "nuscenes-pcd-bin",
            scan_summary(&dataset_nuscenes::parse_pcd_bin(&bytes).map_err(|e| at(&e))?),
        )
    } else if name.ends_with(".bin") {
        summary_with(
            "kitti-bin",
            scan_summary(&dataset_kitti::parse_velodyne_bin(&bytes).map_err(|e| at(&e))?),
        )
    } else if name.ends_with(".pcd") {
        let cloud = dataset_pcd::parse_pcd(&bytes, AxisConvention::Iso8855).map_err(|e| at(&e))?;
        let mut v = summary_with("pcd", scan_summary(&cloud.scan));
        v["dropped_non_finite"] = json!(cloud.dropped_non_finite);
        v
    } else if name.ends_with(".json") {
        let text = String::from_utf8(bytes).map_err(|e| at(&e))?;
        let config = dataset_a2d2::parse_cams_lidars(&text)
            .map_err(|e| anyhow::anyhow!("{}: not an A2D2 cams_lidars.json: {e}", path.display()))?;
        sensor_config_summary(&config).map_err(|e| at(&e))?
    } else if name.ends_with(".jpg") || name.ends_with(".jpeg") || name.ends_with(".png") {
        let img = image::load_from_memory(&bytes).map_err(|e| at(&e))?;
        json!({ "format": "image", "kind": "image", "width": img.width(), "height": img.height() })
    } else {
        bail!(
            "{}: unknown file kind (expected .pcd.bin, .bin, .pcd, .jpg, .png, .mcap or A2D2's cams_lidars.json)",
            path.display()
        );
    };
    Ok(v)
}

/// One pose as JSON: translation (m), unit quaternion (w, x, y, z), roll/pitch/yaw (deg, the
/// z-y'-x'' Tait-Bryan angles of the rotation) and where the sensor's own x axis points.
fn pose_summary(pose: &spatial::Pose) -> Value {
    let t = pose.translation.vector;
    let q = pose.rotation;
    let (roll, pitch, yaw) = q.euler_angles();
    let x_axis = q * nalgebra::Vector3::x();
    json!({
        "translation_m": [t.x, t.y, t.z],
        "quaternion_wxyz": [q.w, q.i, q.j, q.k],
        "roll_pitch_yaw_deg": [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()],
        "x_axis_in_vehicle": [x_axis.x, x_axis.y, x_axis.z],
    })
}

/// `cams_lidars.json`: every sensor's `vehicle_from_sensor` and the cameras' lens data.
fn sensor_config_summary(config: &dataset_a2d2::SensorConfig) -> Result<Value, dataset_a2d2::A2d2Error> {
    use dataset_a2d2::SensorKind;
    let mut cameras = serde_json::Map::new();
    let mut lidars = serde_json::Map::new();
    for pose in config.sensor_poses()? {
        let v = pose_summary(&pose.vehicle_from_sensor);
        match pose.kind {
            SensorKind::Lidar => {
                lidars.insert(pose.name, json!({ "vehicle_from_sensor": v }));
            }
            SensorKind::Camera => {
                let c = &config.cameras[&pose.name];
                let intrinsics = c.cam_matrix.map(
                    |m| json!({ "fx_px": m[0][0], "fy_px": m[1][1], "cx_px": m[0][2], "cy_px": m[1][2] }),
                );
                cameras.insert(
                    pose.name,
                    json!({
                        "vehicle_from_sensor": v,
                        "lens": c.lens,
                        "resolution": c.resolution,
                        "tstamp_delay_us": c.tstamp_delay_us,
                        "intrinsics": intrinsics,
                    }),
                );
            }
            SensorKind::CameraSecondView => {
                if let Some(c) = cameras.get_mut(&pose.name) {
                    c["second_view_vehicle_from_sensor"] = v;
                }
            }
        }
    }
    Ok(json!({
        "format": "a2d2-cams-lidars",
        "kind": "calibration",
        "vehicle_frame": "A2D2 vehicle.view (ISO 8855: x forward, y left, z up), metres",
        "cameras": cameras,
        "lidars": lidars,
    }))
}

fn summary_with(format: &str, mut v: Value) -> Value {
    v["format"] = json!(format);
    v
}

/// Runs `ssil inspect`.
pub fn run(args: &InspectArgs) -> anyhow::Result<()> {
    let (v, failed) = match (&args.file, args.dataset, &args.root) {
        (Some(file), None, None) => (inspect(file)?, 0),
        (None, Some(kind), Some(root)) => inspect_dataset(args, kind, root)?,
        _ => bail!("give either FILE or --dataset with --root"),
    };
    #[allow(clippy::print_stdout)]
    {
        println!("{v}");
    }
    if failed > 0 {
        bail!("{failed} probed frames did not load (see their \"error\")");
    }
    Ok(())
}
