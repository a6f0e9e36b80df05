//! Everything that opens data for the commands and the pipeline: the dataset kinds and their
//! reader settings (`--dataset`, `--root`, `--mcap`, nuScenes options), scene lookup, pose files
//! and their axes, and the vehicle flags.
//!
//! What it does not do: run odometry or labelling, or write anything.

use std::path::Path;

use ackermann_geometry::VehicleParams;
use anyhow::{Context as _, bail};
use clap::{Args, ValueEnum};
use spatial::{AxisConvention, Trajectory, text};

use crate::fsio::read_text;

/// Datasets with LiDAR sweeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ScanDataset {
    /// KITTI odometry: `velodyne/*.bin`, `calib.txt`, `times.txt` (and `poses.txt`).
    Kitti,
    /// A folder of `N.pcd` files in numeric order.
    PcdDir,
    /// nuScenes (`--root` holds `v1.0-*/`, `samples/`, `sweeps/`); keyframes of `--scene`.
    Nuscenes,
    /// A2D2 camera_lidar (front-centre view's merged LiDARs); frames of `--scene`.
    A2d2,
    /// A ROS 2 MCAP bag (or a folder of bags); PointCloud2 on `/lidar/points` of `--scene`.
    Mcap,
    /// A folder written by `ssil simulate`: its MCAP bags, read as `mcap` (with the expert's
    /// steering, instructions and ground-truth poses on their own channels).
    Synthetic,
}

impl ScanDataset {
    /// Whether the dataset is read as ROS 2 MCAP bags.
    #[must_use]
    pub fn is_mcap(self) -> bool {
        matches!(self, Self::Mcap | Self::Synthetic)
    }
}

/// Which nuScenes LIDAR_TOP records become frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum NuscenesFrames {
    /// The annotated key frames, 2 Hz.
    Keyframes,
    /// Every sweep, ~20 Hz.
    Sweeps,
}

/// How the dataset readers are set up: the nuScenes version and frames, an MCAP bag's topics.
#[derive(Debug, Clone, Args)]
pub struct SourceOptions {
    /// nuScenes version folder (`--dataset nuscenes`).
    #[arg(long, default_value = "v1.0-trainval")]
    pub nuscenes_version: String,
    /// nuScenes frames (`--dataset nuscenes`): the annotated key frames (2 Hz, each with its own
    /// CAM_FRONT key frame) or every LIDAR_TOP sweep (~20 Hz, each with the CAM_FRONT image
    /// nearest in time within 50 ms).
    #[arg(long, value_enum, default_value = "keyframes")]
    pub nuscenes_frames: NuscenesFrames,
    /// An MCAP bag's stream topic or frame name, `KEY=VALUE`, repeatable (`--dataset mcap`).
    /// Topic keys: lidar (PointCloud2), camera (CompressedImage), camera-raw (Image),
    /// ground-truth (Odometry / PoseStamped / TF), steering, speed (TwistStamped / Odometry),
    /// instruction, expert, tf-static; an empty value leaves the stream unread. Frame keys:
    /// base-frame, world-frame. Defaults: what `ssil simulate` writes (`/lidar/points`,
    /// `/camera/front/compressed`, `/ground_truth/odom`, …, `base_link`, `map`).
    #[arg(long = "mcap", value_name = "KEY=VALUE")]
    pub mcap: Vec<String>,
}

impl SourceOptions {
    /// The MCAP reader's configuration: the project's defaults with `--mcap` applied.
    ///
    /// # Errors
    /// On an entry without `=` or an unknown key.
    pub fn mcap_config(&self) -> anyhow::Result<dataset_mcap::ReaderConfig> {
        let mut c = dataset_mcap::ReaderConfig::ssil();
        for entry in &self.mcap {
            let Some((key, value)) = entry.split_once('=') else {
                bail!("--mcap {entry}: expected KEY=VALUE");
            };
            let topic = (!value.is_empty()).then(|| value.to_owned());
            let t = &mut c.topics;
            match key {
                "lidar" => t.lidar = topic,
                "camera" => t.camera_compressed = topic,
                "camera-raw" => t.camera_raw = topic,
                "ground-truth" => t.ground_truth = topic,
                "steering" => t.steering = topic,
                "speed" => t.speed = topic,
                "instruction" => t.instruction = topic,
                "expert" => t.expert = topic,
                "tf-static" => t.tf_static = topic,
                "base-frame" => c.base_frame = value.to_owned(),
                "world-frame" => c.world_frame = value.to_owned(),
                other => bail!(
                    "--mcap {entry}: unknown key `{other}` (lidar, camera, camera-raw, ground-truth, \
                     steering, speed, instruction, expert, tf-static, base-frame, world-frame)"
                ),
            }
        }
        Ok(c)
    }
}

/// Opens a multi-scene dataset for `--dataset nuscenes|a2d2|mcap|synthetic`.
pub fn open_driving(
    kind: ScanDataset,
    root: &Path,
    source: &SourceOptions,
) -> anyhow::Result<Box<dyn dataset::DrivingDataset>> {
    Ok(match kind {
        ScanDataset::Nuscenes => {
            let mut config = dataset_nuscenes::NuscenesConfig::new(&source.nuscenes_version);
            config.frames = match source.nuscenes_frames {
                NuscenesFrames::Keyframes => dataset_nuscenes::FrameSelection::KeyFrames,
                NuscenesFrames::Sweeps => dataset_nuscenes::FrameSelection::Sweeps,
            };
            Box::new(dataset_nuscenes::NuscenesDataset::open(root, config)?)
        }
        ScanDataset::A2d2 => Box::new(dataset_a2d2::A2d2Dataset::open(
            root,
            dataset_a2d2::A2d2Config::new(),
        )?),
        ScanDataset::Mcap | ScanDataset::Synthetic => {
            Box::new(dataset_mcap::McapDataset::open(root, source.mcap_config()?)?)
        }
        other => bail!(
            "--dataset {other:?} has no scenes of driving frames (use nuscenes, a2d2, mcap or synthetic)"
        ),
    })
}

/// The scene index for `--scene` (a name or a 0-based index).
pub fn scene_index(ds: &dyn dataset::DrivingDataset, scene: &str, root: &Path) -> anyhow::Result<usize> {
    let scenes = ds.scenes();
    if let Some(i) = scenes.iter().position(|s| s.name == scene) {
        return Ok(i);
    }
    match scene.parse::<usize>() {
        Ok(i) if i < scenes.len() => Ok(i),
        _ => bail!("{}: no scene `{scene}` ({} scenes)", root.display(), scenes.len()),
    }
}

/// Pose file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PoseFormat {
    /// 12 numbers per line, row-major 3×4 `world_from_sensor` (KITTI `poses.txt`); times from `--times`.
    Kitti,
    /// `t tx ty tz qx qy qz qw` per line, `#` comments allowed.
    Tum,
}

/// Axis conventions of the pose file's sensor (and world) frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Axes {
    /// X right, Y forward, Z up.
    Ssil,
    /// ISO 8855 / ROS / KITTI velodyne: x forward, y left, z up.
    Iso,
    /// KITTI camera: x right, y down, z forward.
    KittiCam,
}

impl From<Axes> for AxisConvention {
    fn from(f: Axes) -> Self {
        match f {
            Axes::Ssil => Self::Ssil,
            Axes::Iso => Self::Iso8855,
            Axes::KittiCam => Self::KittiCamera,
        }
    }
}

/// Vehicle presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Vehicle {
    /// Audi Q7 e-tron (A2D2): 2.994 m, ratio 15.8.
    Q7,
    /// Renault Zoe (nuScenes), manufacturer's wheelbase 2.588 m, ratio 15.2.
    Zoe,
    /// Renault Zoe as printed in the paper: 2.924 m, ratio 15.2.
    ZoePaper,
    /// Tesla Model 3 as in CARLA: 3.005 m, wheel angle output.
    Model3,
    /// Give --wheelbase-m and --steering-ratio.
    Custom,
}

/// A preset, or a custom vehicle from `--wheelbase-m` and `--steering-ratio`; presets refuse
/// those flags (they are fixed); `--max-wheel-angle-deg` overrides either.
pub fn vehicle_from_flags(
    vehicle: Vehicle,
    wheelbase_m: Option<f64>,
    steering_ratio: Option<f64>,
    max_wheel_angle_deg: Option<f64>,
) -> anyhow::Result<VehicleParams> {
    let mut v = match vehicle {
        Vehicle::Custom => {
            let (Some(wb), Some(ratio)) = (wheelbase_m, steering_ratio) else {
                bail!("--vehicle custom needs --wheelbase-m and --steering-ratio");
            };
            VehicleParams::custom(wb, ratio, 35f64.to_radians())?
        }
        preset => {
            if wheelbase_m.is_some() || steering_ratio.is_some() {
                bail!("--wheelbase-m and --steering-ratio are for --vehicle custom; presets are fixed");
            }
            let name = preset
                .to_possible_value()
                .map(|p| p.get_name().to_owned())
                .unwrap_or_default();
            VehicleParams::preset(&name).with_context(|| format!("unknown preset {name}"))?
        }
    };
    if let Some(deg) = max_wheel_angle_deg {
        v.max_wheel_angle_rad = deg.to_radians();
    }
    v.validate()?;
    Ok(v)
}

/// Reads the trajectory of `--poses` (and `--times`), errors as `file:line: cause`.
pub fn read_trajectory(poses: &Path, format: PoseFormat, times: Option<&Path>) -> anyhow::Result<Trajectory> {
    let at = |path: &Path, e: text::ParseError| anyhow::anyhow!("{}:{}: {}", path.display(), e.line, e.cause);
    match format {
        PoseFormat::Tum => {
            if times.is_some() {
                bail!("--times is for KITTI pose files; a TUM file carries its own times");
            }
            text::parse_tum(&read_text(poses)?).map_err(|e| at(poses, e))
        }
        PoseFormat::Kitti => {
            let world_from_sensor = text::parse_kitti_poses(&read_text(poses)?).map_err(|e| at(poses, e))?;
            let stamps = match times {
                Some(path) => {
                    let ts = text::parse_times(&read_text(path)?).map_err(|e| at(path, e))?;
                    if ts.len() != world_from_sensor.len() {
                        bail!(
                            "{}: {} times for {} poses in {}",
                            path.display(),
                            ts.len(),
                            world_from_sensor.len(),
                            poses.display()
                        );
                    }
                    Some(ts)
                }
                None => None,
            };
            Trajectory::new(world_from_sensor, stamps)
                .map_err(|e| anyhow::anyhow!("{}: {e}", times.unwrap_or(poses).display()))
        }
    }
}
