//! `ssil label`: pseudo steering labels from a pose file, or from a dataset scene through LiDAR
//! odometry (h1 then h2) or the dataset's ground-truth poses.

use std::path::{Path, PathBuf};

use ackermann_geometry::{
    AckermannConfig, AimPoint, CurvatureForm, Estimator, Label, PidConfig, VehicleParams, WheelAngleModel,
    ackermann_labels, pid_labels,
};
use anyhow::{Context as _, bail};
use clap::{Args, ValueEnum};
use spatial::{AxisConvention, Trajectory};

use crate::fsio::write_atomic;
use crate::labels_csv;
use crate::scene_odometry;
use crate::source::{
    Axes, PoseFormat, ScanDataset, SourceOptions, Vehicle, open_driving, read_trajectory, scene_index,
    vehicle_from_flags,
};
use lidar_odometry::OdometryConfig;

/// Labelling methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Method {
    /// Ackermann geometry on the relative pose of frames i-k and i (SSIL's h2).
    Ackermann,
    /// TransFuser's lateral PID on the future trajectory (the paper's Table IV baseline).
    Pid,
}

/// Curvature formulas.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Curvature {
    /// Exact rear-axle curvature from the mid-step heading (default).
    MidHeading,
    /// `d_X / (t·d)` with the final heading (methods.md §0.2).
    EndHeading,
}

/// Wheel-angle models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WheelModel {
    /// `atan(l_wb κ)`, rear-axle curvature (default).
    Atan,
    /// `asin(l_wb κ)`, the paper's form.
    Asin,
}

/// Which motion labels frame i (docs/labels.md, "Estimators").
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EstimatorArg {
    /// The motion i-k → i: the steering that acted during the last k steps (the paper's).
    Backward,
    /// The motion i-k → i+k, centred on the frame.
    Centred,
    /// The motion i → i+k: the steering that shapes the next k steps.
    Forward,
}

impl From<EstimatorArg> for Estimator {
    fn from(e: EstimatorArg) -> Self {
        match e {
            EstimatorArg::Backward => Self::Backward,
            EstimatorArg::Centred => Self::Centred,
            EstimatorArg::Forward => Self::Forward,
        }
    }
}

/// Where the poses of a `--dataset` scene come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PosesFrom {
    /// LiDAR odometry over the scene's sweeps (SSIL's h1; needs no ground truth).
    Odometry,
    /// The dataset's own ego poses with the LiDAR extrinsic (nuScenes `ego_pose`, the bags'
    /// odometry/TF); an error where a frame has none.
    Truth,
}

/// Arguments of `ssil label`.
#[derive(Debug, Args)]
pub struct LabelArgs {
    /// Pose file: `world_from_sensor` per frame (or give `--dataset` and `--root`).
    #[arg(long, required_unless_present = "dataset", conflicts_with = "dataset")]
    pub poses: Option<PathBuf>,
    /// Label a scene of a dataset instead of a pose file: nuscenes, a2d2, mcap or synthetic.
    #[arg(long, value_enum, requires = "root")]
    pub dataset: Option<ScanDataset>,
    /// Dataset root (or bag), with `--dataset`.
    #[arg(long, requires = "dataset")]
    pub root: Option<PathBuf>,
    /// Scene name or 0-based index, with `--dataset`.
    #[arg(long, default_value = "0")]
    pub scene: String,
    /// Label every scene of shard I of N (0-based; scene j belongs to shard j mod N) instead of
    /// one: `--out` is then a directory that receives `<scene>.csv` per scene. Shards write
    /// disjoint files, so they can run at once into one directory (see `docs/scale.md`).
    #[arg(long, value_name = "I/N", requires = "dataset", conflicts_with = "scene")]
    pub shard: Option<crate::pipeline::shard::Shard>,
    /// Reader settings (nuScenes version, MCAP topics).
    #[command(flatten)]
    pub source: SourceOptions,
    /// Poses of a `--dataset` scene: LiDAR odometry or the dataset's ground truth.
    #[arg(long, value_enum, default_value = "odometry")]
    pub poses_from: PosesFrom,
    /// Format of the pose file.
    #[arg(long, value_enum, default_value = "kitti")]
    pub format: PoseFormat,
    /// Times in seconds, one per pose (KITTI `times.txt`); enables timestamps and speeds.
    #[arg(long)]
    pub times: Option<PathBuf>,
    /// Axis convention of the poses (with `--dataset`: the LiDAR's, known to the reader).
    #[arg(
        long,
        value_enum,
        required_unless_present = "dataset",
        conflicts_with = "dataset"
    )]
    pub frame: Option<Axes>,
    /// Vehicle preset.
    #[arg(long, value_enum)]
    pub vehicle: Vehicle,
    /// Wheelbase in metres (custom vehicle only).
    #[arg(long)]
    pub wheelbase_m: Option<f64>,
    /// Steering ratio (custom vehicle only).
    #[arg(long)]
    pub steering_ratio: Option<f64>,
    /// Maximum front-wheel angle in degrees, for the PID baseline's scaling (default: the preset's, 35 for custom).
    #[arg(long)]
    pub max_wheel_angle_deg: Option<f64>,
    /// Temporal interval k: frame i is labelled from poses i-k and i (see --estimator).
    #[arg(long, default_value_t = 1)]
    pub k: usize,
    /// Which motion labels frame i (Ackermann only): i-k → i, i-k → i+k or i → i+k.
    #[arg(long, value_enum, default_value = "backward")]
    pub estimator: EstimatorArg,
    /// Actuator lag, seconds (Ackermann only; needs times): frame i is labelled from the motion
    /// that starts this long after it.
    #[arg(long, default_value_t = 0.0)]
    pub lag_s: f64,
    /// Labelling method.
    #[arg(long, value_enum, default_value = "ackermann")]
    pub method: Method,
    /// Steps shorter than this (metres) give invalid "stationary" labels.
    #[arg(long, default_value_t = 0.1)]
    pub min_step_m: f64,
    /// Lateral position of the pose reference right of the vehicle centreline, metres (default
    /// 0; with `--dataset`, the LiDAR extrinsic's where the dataset has one).
    #[arg(long, allow_negative_numbers = true)]
    pub sensor_offset_right_m: Option<f64>,
    /// Curvature formula.
    #[arg(long, value_enum, default_value = "mid-heading")]
    pub curvature: Curvature,
    /// Wheel-angle model.
    #[arg(long, value_enum, default_value = "atan")]
    pub wheel_model: WheelModel,
    /// PID aim point: the first future pose farther than this, metres.
    #[arg(long, default_value_t = 3.5)]
    pub pid_aim_m: f64,
    /// Output CSV (with `--shard`: the directory of one CSV per scene).
    #[arg(long)]
    pub out: PathBuf,
}

/// Builds the vehicle from the preset and the custom flags.
pub fn vehicle_params(args: &LabelArgs) -> anyhow::Result<VehicleParams> {
    vehicle_from_flags(
        args.vehicle,
        args.wheelbase_m,
        args.steering_ratio,
        args.max_wheel_angle_deg,
    )
}

/// Computes labels for parsed arguments from `trajectory` in `axes` (`sensor_offset_right_m`:
/// the pose reference's lateral offset when the user gave none).
pub fn labels_for(
    args: &LabelArgs,
    trajectory: &Trajectory,
    axes: AxisConvention,
    sensor_offset_right_m: f64,
) -> anyhow::Result<Vec<Label>> {
    let vehicle = vehicle_params(args)?;
    let labels = match args.method {
        Method::Ackermann => {
            let cfg = AckermannConfig {
                k: args.k,
                min_step_m: args.min_step_m,
                sensor_offset_right_m: args.sensor_offset_right_m.unwrap_or(sensor_offset_right_m),
                curvature_form: match args.curvature {
                    Curvature::MidHeading => CurvatureForm::MidHeading,
                    Curvature::EndHeading => CurvatureForm::EndHeading,
                },
                wheel_model: match args.wheel_model {
                    WheelModel::Atan => WheelAngleModel::RearAtan,
                    WheelModel::Asin => WheelAngleModel::PaperAsin,
                },
                estimator: args.estimator.into(),
                lag_s: args.lag_s,
                ..AckermannConfig::default()
            };
            ackermann_labels(trajectory, axes, &vehicle, &cfg)?
        }
        Method::Pid => {
            if args.estimator != EstimatorArg::Backward || args.lag_s != 0.0 {
                bail!(
                    "--estimator and --lag-s are for --method ackermann; the PID baseline aims at future poses itself"
                );
            }
            let cfg = PidConfig {
                aim: AimPoint::Distance {
                    min_distance_m: args.pid_aim_m,
                },
                min_step_m: args.min_step_m,
                ..PidConfig::default()
            };
            pid_labels(trajectory, axes, &vehicle, &cfg)?
        }
    };
    Ok(labels)
}

/// KITTI sequences and PCD folders are one sequence each: their poses are labelled with `--poses`.
fn check_has_scenes(kind: ScanDataset) -> anyhow::Result<()> {
    if matches!(kind, ScanDataset::Kitti | ScanDataset::PcdDir) {
        bail!(
            "--dataset {}: a sequence without scenes; label its pose file with --poses (KITTI's \
             poses.txt, or the output of `ssil odometry --dataset {0}`)",
            kind.to_possible_value()
                .map(|v| v.get_name().to_owned())
                .unwrap_or_default()
        );
    }
    Ok(())
}

/// The poses of a `--dataset` scene: `(trajectory, axes, lateral offset, frames whose label
/// rests on a degenerate registration)`.
fn dataset_trajectory(
    args: &LabelArgs,
    ds: &dyn dataset::DrivingDataset,
    root: &Path,
    scene: &str,
) -> anyhow::Result<(Trajectory, AxisConvention, f64, Vec<bool>)> {
    let scene = scene_index(ds, scene, root)?;
    let name = ds.scenes()[scene].name.clone();
    let so = scene_odometry::run(ds, scene, OdometryConfig::default())?;
    let offset = so.vehicle_from_lidar.map_or(0.0, |v| v.translation.x);
    let (trajectory, degenerate) = match args.poses_from {
        PosesFrom::Odometry => (so.estimate, so.degenerate),
        PosesFrom::Truth => {
            let truth = so.truth.with_context(|| {
                format!(
                    "{}: scene {name} lacks a ground-truth pose (or the LiDAR extrinsic) for some \
                     frame; use --poses-from odometry",
                    root.display()
                )
            })?;
            let n = truth.len();
            (truth, vec![false; n])
        }
    };
    Ok((trajectory, so.axes, offset, degenerate))
}

/// Runs `ssil label`.
pub fn run(args: &LabelArgs) -> anyhow::Result<()> {
    match (args.shard, args.dataset, &args.root) {
        (Some(shard), Some(kind), Some(root)) => run_shard(args, shard, kind, root),
        (None, Some(kind), Some(root)) => {
            check_has_scenes(kind)?;
            let ds = open_driving(kind, root, &args.source)?;
            label_into(args, Some(ds.as_ref()), &args.scene, &args.out)
        }
        _ => label_into(args, None, &args.scene, &args.out),
    }
}

/// `--shard I/N`: every scene of the shard into `<out>/<scene>.csv`.
fn run_shard(
    args: &LabelArgs,
    shard: crate::pipeline::shard::Shard,
    kind: ScanDataset,
    root: &Path,
) -> anyhow::Result<()> {
    check_has_scenes(kind)?;
    // Opened once for every scene of the shard (a nuScenes index takes seconds to read).
    let ds = open_driving(kind, root, &args.source)?;
    let names: Vec<String> = ds.scenes().iter().map(|s| s.name.clone()).collect();
    let files =
        scene_files(&names).with_context(|| format!("{}: cannot shard its scenes", root.display()))?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let mine: Vec<usize> = (0..names.len()).filter(|&j| shard.owns(j)).collect();
    for &j in &mine {
        label_into(args, Some(ds.as_ref()), &j.to_string(), &args.out.join(&files[j]))?;
    }
    #[allow(clippy::print_stderr)] // a summary for the user
    {
        eprintln!(
            "shard {shard}: labelled {} of the {} scenes of {} into {}",
            mine.len(),
            names.len(),
            root.display(),
            args.out.display()
        );
    }
    Ok(())
}

/// One CSV file name per scene, `<scene>.csv` (a bag's `.mcap` left out) with every character
/// but ASCII letters, digits, `.`, `_` and `-` replaced by `_`.
///
/// # Errors
/// When two scenes would share a file.
fn scene_files(names: &[String]) -> anyhow::Result<Vec<String>> {
    let files: Vec<String> = names
        .iter()
        .map(|n| {
            let safe: String = n
                .strip_suffix(".mcap")
                .unwrap_or(n)
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            format!("{safe}.csv")
        })
        .collect();
    let mut seen = std::collections::HashMap::new();
    for (j, f) in files.iter().enumerate() {
        if let Some(i) = seen.insert(f.as_str(), j) {
            bail!(
                "scenes {i} ({}) and {j} ({}) would both be written to {f}",
                names[i],
                names[j]
            );
        }
    }
    Ok(files)
}

/// Labels the pose file, or scene `scene` of the opened dataset `ds`, into `out`.
fn label_into(
    args: &LabelArgs,
    ds: Option<&dyn dataset::DrivingDataset>,
    scene: &str,
    out: &Path,
) -> anyhow::Result<()> {
    let (trajectory, axes, offset, degenerate) = match (&args.poses, ds, &args.root) {
        (Some(poses), None, None) => {
            let frame = args.frame.context("--poses needs --frame")?;
            let t = read_trajectory(poses, args.format, args.times.as_deref())?;
            let n = t.len();
            (t, AxisConvention::from(frame), 0.0, vec![false; n])
        }
        (None, Some(ds), Some(root)) => dataset_trajectory(args, ds, root, scene)?,
        _ => bail!("give either --poses (with --frame) or --dataset with --root"),
    };
    let labels = labels_for(args, &trajectory, axes, offset)?;
    write_atomic(out, labels_csv::to_csv(&labels).as_bytes())?;
    let valid = labels.iter().filter(|l| l.status.is_valid()).count();
    // a label of frame i rests on the registrations of frames i - k + 1 ..= i
    let k = args.k.max(1);
    let shaky: Vec<usize> = labels
        .iter()
        .filter(|l| l.status.is_valid())
        .map(|l| l.frame)
        .filter(|&i| (i.saturating_sub(k - 1)..=i).any(|j| degenerate.get(j).copied().unwrap_or(false)))
        .collect();
    tracing::info!(labels = labels.len(), valid, out = %out.display(), "labels written");
    #[allow(clippy::print_stderr)] // a summary for the user
    {
        eprintln!(
            "wrote {} labels ({} valid) to {}",
            labels.len(),
            valid,
            out.display()
        );
        if !shaky.is_empty() {
            eprintln!(
                "warning: {} valid labels rest on a registration the odometry flagged degenerate \
                 (frames {}); check them before training",
                shaky.len(),
                list_frames(&shaky)
            );
        }
    }
    Ok(())
}

/// `3, 4, 9, …` (the first eight).
fn list_frames(frames: &[usize]) -> String {
    let mut s: Vec<String> = frames.iter().take(8).map(ToString::to_string).collect();
    if frames.len() > 8 {
        s.push("…".into());
    }
    s.join(", ")
}

#[cfg(test)]
mod tests {
    #[test]
    fn scene_files_are_safe_names_and_never_shared() {
        let names = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
        assert_eq!(
            super::scene_files(&names(&["scene-0061", "drive 2/a.mcap", "x.mcap"])).expect("files"),
            ["scene-0061.csv", "drive_2_a.csv", "x.csv"]
        );
        let e = super::scene_files(&names(&["a b", "a/b"]))
            .expect_err("clash")
            .to_string();
        assert!(
            e.contains("scenes 0 (a b) and 1 (a/b)") && e.contains("a_b.csv"),
            "{e}"
        );
    }
}
