//! `ssil odometry`: LiDAR odometry over a dataset's sweeps, and `ssil odometry-eval`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use ackermann_geometry::{AckermannConfig, Label, VehicleParams, ackermann_labels, label_rmse};
use anyhow::{Context as _, bail};
use clap::{Args, ValueEnum};
use dataset::LidarScan;
use dataset_kitti::KittiSequence;
use dataset_pcd::PcdDir;
use lidar_odometry::{DeskewMode, FrameResult, Odometry, OdometryConfig, Residual};
use serde::{Deserialize, Serialize};
use spatial::metrics::{Delta, planar_step_errors, rpe};
use spatial::{AxisConvention, Pose, Timestamp, Trajectory, text};

use crate::fsio::{progress_bar, read_text, write_atomic};
use crate::source::{
    Axes, PoseFormat, ScanDataset, SourceOptions, Vehicle, open_driving, scene_index, vehicle_from_flags,
};

/// A switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OnOff {
    /// Enabled.
    On,
    /// Disabled.
    Off,
}

/// Arguments of `ssil odometry`.
#[derive(Debug, Args)]
pub struct OdometryArgs {
    /// Dataset kind.
    #[arg(long, value_enum)]
    pub dataset: ScanDataset,
    /// Dataset folder (a KITTI sequence folder, or the folder of PCD files).
    #[arg(long)]
    pub root: PathBuf,
    /// Output pose file: the sensor pose in the frame of the first sweep, sensor axes.
    #[arg(long)]
    pub out: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value = "kitti")]
    pub format: PoseFormat,
    /// TOML file of settings (`preset = "point-to-plane" | "kiss-icp" | "loam"` and any field of the
    /// odometry configuration).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Per-scan statistics (timings, iterations, degeneracy) as JSON.
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// Axes of PCD files (they do not say).
    #[arg(long, value_enum, default_value = "iso")]
    pub pcd_frame: Axes,
    /// KITTI: rotate each point up by 0.205° about `p × z`, correcting the HDL-64 calibration's
    /// vertical-angle bias (as KISS-ICP's KITTI loader does).
    #[arg(long, value_enum, default_value = "on")]
    pub kitti_vertical_correction: OnOff,
    /// Scene (name or 0-based index) for multi-scene datasets (nuscenes, a2d2, mcap, synthetic).
    #[arg(long, default_value = "0")]
    pub scene: String,
    /// Reader settings (nuScenes version, MCAP topics).
    #[command(flatten)]
    pub source: SourceOptions,
    /// Use only the first N scans.
    #[arg(long)]
    pub max_scans: Option<usize>,
    /// Register only every N-th scan (0, N, 2N, … of the first `--max-scans`): 10 Hz sweeps
    /// subsampled to keyframes, e.g. `--every 5` for 2 Hz. The outputs hold those scans only.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
    /// Multi-scene datasets with ground truth (synthetic, mcap, nuscenes): also write the
    /// ground-truth `first_from_sensor` of the registered scans (same axes and format as `--out`).
    #[arg(long)]
    pub truth_out: Option<PathBuf>,
    /// Also write each registered scan to DIR/NNNNNN.bin as float32 `x, y, z, time_offset_s`
    /// (sensor axes; the time is 0 where the scan has none), for running a peer on the same points.
    #[arg(long)]
    pub scans_out: Option<PathBuf>,
}

/// Settings file: a preset and overrides.
#[derive(Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    preset: Option<String>,
    max_range_m: Option<f64>,
    min_range_m: Option<f64>,
    voxel_size_m: Option<f64>,
    max_points_per_voxel: Option<usize>,
    map_downsample_factor: Option<f64>,
    source_downsample_factor: Option<f64>,
    initial_threshold_m: Option<f64>,
    min_motion_m: Option<f64>,
    kernel_floor_m: Option<f64>,
    point_weight: Option<f64>,
    max_iterations: Option<usize>,
    loam_beams: Option<u16>,
    convergence: Option<f64>,
    coarse_stage: Option<bool>,
    forward_search_m: Option<f64>,
    deskew_passes: Option<usize>,
    /// `"off"` or `"auto"`.
    deskew: Option<String>,
    sweep_period_s: Option<f64>,
}

/// Resolves the configuration: preset, then the dataset's default deskew (off for KITTI; over
/// `dataset_sweep_period_s` where the dataset knows its sweep, else 0.1 s), then the file.
pub fn resolve_config(
    file: Option<&Path>,
    dataset: ScanDataset,
    dataset_sweep_period_s: Option<f64>,
) -> anyhow::Result<OdometryConfig> {
    let parsed: ConfigFile = match file {
        Some(path) => toml::from_str(&read_text(path)?)
            .with_context(|| format!("{}: invalid odometry settings", path.display()))?,
        None => ConfigFile::default(),
    };
    let at = |m: String| {
        anyhow::anyhow!(
            "{}: {m}",
            file.map_or_else(String::new, |p| p.display().to_string())
        )
    };
    let mut cfg = match parsed.preset.as_deref() {
        None | Some("point-to-plane") => OdometryConfig::point_to_plane(),
        Some("kiss-icp") => OdometryConfig::kiss_icp(),
        Some("loam") => OdometryConfig::loam(),
        Some(other) => {
            return Err(at(format!(
                "unknown preset `{other}` (point-to-plane, kiss-icp, loam)"
            )));
        }
    };
    // KITTI odometry scans are already motion-compensated.
    if dataset == ScanDataset::Kitti {
        cfg.deskew = DeskewMode::Off;
    }
    macro_rules! set {
        ($($f:ident),*) => { $(if let Some(v) = parsed.$f { cfg.$f = v; })* };
    }
    set!(
        max_range_m,
        min_range_m,
        voxel_size_m,
        max_points_per_voxel,
        initial_threshold_m,
        min_motion_m
    );
    set!(
        max_iterations,
        convergence,
        map_downsample_factor,
        source_downsample_factor,
        kernel_floor_m,
        point_weight,
        coarse_stage,
        forward_search_m,
        deskew_passes
    );
    let period = parsed.sweep_period_s.or(dataset_sweep_period_s).unwrap_or(0.1);
    match parsed.deskew.as_deref() {
        None => {
            if let DeskewMode::Auto { sweep_period_s } = &mut cfg.deskew {
                *sweep_period_s = period;
            }
        }
        Some("off") => cfg.deskew = DeskewMode::Off,
        Some("auto") => {
            cfg.deskew = DeskewMode::Auto {
                sweep_period_s: period,
            }
        }
        Some(other) => return Err(at(format!("deskew must be \"off\" or \"auto\", not `{other}`"))),
    }
    cfg.validate().map_err(|e| at(e.to_string()))?;
    Ok(cfg)
}

/// A source of sweeps.
enum Source {
    Kitti(Box<KittiSequence>, bool),
    Pcd(PcdDir),
    Driving(Box<dyn dataset::DrivingDataset>, usize),
}

impl Source {
    fn open(args: &OdometryArgs) -> anyhow::Result<Self> {
        Ok(match args.dataset {
            ScanDataset::Kitti => Self::Kitti(
                Box::new(KittiSequence::open(&args.root)?),
                args.kitti_vertical_correction == OnOff::On,
            ),
            ScanDataset::PcdDir => {
                let axes = AxisConvention::from(args.pcd_frame);
                Self::Pcd(PcdDir::open(&args.root, axes)?)
            }
            ScanDataset::Nuscenes | ScanDataset::A2d2 | ScanDataset::Mcap | ScanDataset::Synthetic => {
                let ds = open_driving(args.dataset, &args.root, &args.source)?;
                let scene = scene_index(ds.as_ref(), &args.scene, &args.root)?;
                for w in &ds.scenes()[scene].warnings {
                    tracing::warn!(scene = %ds.scenes()[scene].name, "{w}");
                }
                Self::Driving(ds, scene)
            }
        })
    }
    fn len(&self) -> usize {
        match self {
            Self::Kitti(s, _) => s.len(),
            Self::Pcd(d) => d.len(),
            Self::Driving(ds, scene) => ds.scenes()[*scene].frames,
        }
    }
    /// Sweep `i`, and the number of non-finite points the reader dropped.
    fn read(&self, i: usize) -> anyhow::Result<(LidarScan, usize)> {
        Ok(match self {
            Self::Kitti(s, false) => (s.read_scan(i)?, 0),
            Self::Kitti(s, true) => {
                let offset = dataset_kitti::VERTICAL_OFFSET_DEG.to_radians();
                (dataset_kitti::correct_vertical_angle(s.read_scan(i)?, offset)?, 0)
            }
            Self::Pcd(d) => {
                let c = d.read(i)?;
                (c.scan, c.dropped_non_finite)
            }
            Self::Driving(ds, scene) => {
                let frame = ds
                    .frame_without_camera(*scene, i)
                    .map_err(|e| anyhow::anyhow!("scene {scene}, frame {i}: {e}"))?;
                let Some(scan) = frame.lidar else {
                    bail!("scene {scene}, frame {i}: no LiDAR sweep");
                };
                (scan, 0)
            }
        })
    }
}

impl Source {
    /// The ground-truth `world_from_sensor` of sweep `i` (sensor axes), where the dataset has one.
    fn truth(&self, i: usize) -> anyhow::Result<Option<Pose>> {
        let Self::Driving(ds, scene) = self else {
            bail!("--truth-out needs a multi-scene dataset (synthetic, mcap, nuscenes, a2d2)");
        };
        let frame = ds
            .frame_without_camera(*scene, i)
            .map_err(|e| anyhow::anyhow!("scene {scene}, frame {i}: {e}"))?;
        Ok(match (frame.world_from_vehicle, frame.vehicle_from_lidar) {
            (Some(w), Some(v)) => Some(w * v),
            _ => None,
        })
    }
}

/// One sweep as float32 `x, y, z, time_offset_s` per point, little-endian.
fn write_scan_bin(path: &Path, scan: &LidarScan) -> anyhow::Result<()> {
    let times = scan.time_offset_s();
    let mut bytes = Vec::with_capacity(16 * scan.len());
    for (j, p) in scan.points_m().iter().enumerate() {
        let t = times.map_or(0.0, |t| t[j]);
        for v in [p[0], p[1], p[2], t] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_atomic(path, &bytes)
}

#[derive(Debug, Serialize)]
struct FrameStats {
    index: usize,
    timestamp_s: Option<f64>,
    time_ms: f64,
    iterations: usize,
    converged: bool,
    input_points: usize,
    dropped_non_finite: usize,
    source_points: usize,
    correspondences: usize,
    sigma_m: f64,
    translation_min_eig: f64,
    rotation_min_eig_m2: f64,
    weakest_translation_axis: [f64; 3],
    degenerate: bool,
    warning: Option<String>,
}

#[derive(Debug, Serialize)]
struct Stats {
    dataset: String,
    root: String,
    scans: usize,
    residual: String,
    deskew: String,
    median_time_ms: f64,
    mean_time_ms: f64,
    threads: usize,
    frames: Vec<FrameStats>,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// Runs `ssil odometry`.
pub fn run(args: &OdometryArgs) -> anyhow::Result<()> {
    let source = Source::open(args)?;
    let sweep = match &source {
        Source::Driving(ds, _) => ds.lidar_sweep_period_s(),
        Source::Kitti(..) | Source::Pcd(_) => None,
    };
    let cfg = resolve_config(args.config.as_deref(), args.dataset, sweep)?;
    let n = args.max_scans.map_or(source.len(), |m| m.min(source.len()));
    if n == 0 {
        bail!("{}: no scans", args.root.display());
    }
    let mut odom = Odometry::new(cfg.clone())?;
    let every = usize::try_from(args.every).unwrap_or(usize::MAX);
    let used: Vec<usize> = (0..n).step_by(every).collect();
    let bar = progress_bar(used.len(), "scans", "odometry".to_owned());
    let mut poses: Vec<Pose> = Vec::with_capacity(used.len());
    let mut truth: Vec<Pose> = Vec::with_capacity(used.len());
    let mut stamps: Vec<Option<Timestamp>> = Vec::with_capacity(used.len());
    let mut frames = Vec::with_capacity(used.len());
    if let Some(dir) = &args.scans_out {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    for &i in &used {
        let (scan, dropped) = source.read(i)?;
        if args.truth_out.is_some() {
            // Checked before registering: a scan without truth fails the run at once.
            truth.push(source.truth(i)?.with_context(|| {
                format!(
                    "--truth-out: {} has no ground-truth pose for scan {i}",
                    args.root.display()
                )
            })?);
        }
        if let Some(dir) = &args.scans_out {
            write_scan_bin(&dir.join(format!("{:06}.bin", poses.len())), &scan)?;
        }
        let t0 = Instant::now();
        let r: FrameResult = odom.register(&scan);
        let time_ms = t0.elapsed().as_secs_f64() * 1e3;
        if let Some(w) = r.warning {
            tracing::warn!(scan = i, ?w, "odometry warning");
        }
        frames.push(FrameStats {
            index: i,
            timestamp_s: scan.timestamp().map(Timestamp::as_secs_f64),
            time_ms,
            iterations: r.iterations,
            converged: r.converged,
            input_points: scan.len(),
            dropped_non_finite: dropped,
            source_points: r.source_points,
            correspondences: r.correspondences,
            sigma_m: r.sigma_m,
            translation_min_eig: r.degeneracy.translation_min_eig,
            rotation_min_eig_m2: r.degeneracy.rotation_min_eig_m2,
            weakest_translation_axis: r.degeneracy.weakest_translation_axis,
            degenerate: i > 0 && r.degeneracy.is_degenerate(),
            warning: r.warning.map(|w| format!("{w:?}")),
        });
        poses.push(r.first_from_sensor);
        stamps.push(scan.timestamp());
        bar.inc(1);
    }
    bar.finish_and_clear();
    let timestamps: Option<Vec<Timestamp>> = stamps.into_iter().collect();
    // --out and --truth-out in the format asked for.
    let pose_text = |poses: &[Pose]| -> anyhow::Result<String> {
        Ok(match args.format {
            PoseFormat::Kitti => text::write_kitti_poses(poses),
            PoseFormat::Tum => {
                let Some(ts) = timestamps.clone() else {
                    bail!(
                        "--format tum needs a timestamp for every scan; {} has none",
                        args.root.display()
                    );
                };
                text::write_tum(
                    &Trajectory::new(poses.to_vec(), Some(ts)).context("scan times do not increase")?,
                )
            }
        })
    };
    write_atomic(&args.out, pose_text(&poses)?.as_bytes())?;
    if let (Some(path), Some(first)) = (&args.truth_out, truth.first()) {
        let first_inv = first.inverse();
        let rel: Vec<Pose> = truth.iter().map(|p| first_inv * p).collect();
        write_atomic(path, pose_text(&rel)?.as_bytes())?;
    }
    let times: Vec<f64> = frames.iter().skip(1).map(|f| f.time_ms).collect();
    let stats = Stats {
        dataset: format!("{:?}", args.dataset),
        root: args.root.display().to_string(),
        scans: used.len(),
        residual: match cfg.residual {
            Residual::PointToPoint => "point-to-point",
            Residual::PointToPlane => "point-to-plane",
            Residual::LoamFeatures => "loam-features",
        }
        .to_owned(),
        deskew: format!("{:?}", cfg.deskew),
        median_time_ms: median(&times),
        mean_time_ms: times.iter().sum::<f64>() / times.len().max(1) as f64,
        threads: rayon::current_num_threads(),
        frames,
    };
    if let Some(path) = &args.stats {
        write_atomic(path, serde_json::to_string_pretty(&stats)?.as_bytes())?;
    }
    let degenerate = stats.frames.iter().filter(|f| f.degenerate).count();
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "odometry: {} scans, median {:.1} ms/scan ({} threads, {}, deskew {}), {degenerate} degenerate; wrote {}",
            used.len(),
            stats.median_time_ms,
            stats.threads,
            stats.residual,
            stats.deskew,
            args.out.display()
        );
    }
    Ok(())
}

/// Arguments of `ssil odometry-eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Estimated poses (KITTI format).
    #[arg(long)]
    pub estimate: PathBuf,
    /// Reference poses (KITTI format).
    #[arg(long)]
    pub reference: PathBuf,
    /// KITTI `calib.txt`: the reference is camera-0 ground truth, mapped to the velodyne frame with `Tr`.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Evaluate from this frame on (KITTI 00's ground truth is off for frames 0–14).
    #[arg(long, default_value_t = 0)]
    pub from: usize,
    /// Axes of the (mapped) sensor frame of both files: what the per-step yaw, chord and label
    /// errors are measured in (KITTI velodyne and our odometry: iso).
    #[arg(long, value_enum, default_value = "iso")]
    pub frame: Axes,
    /// The vehicle whose labels (backward Ackermann, interval `--k`) are compared.
    #[arg(long, value_enum, default_value = "q7")]
    pub vehicle: Vehicle,
    /// Temporal interval of the compared labels.
    #[arg(long, default_value_t = 1)]
    pub k: usize,
    /// The estimate holds every N-th scan (`ssil odometry --every N`): compare it with reference
    /// poses 0, N, 2N, …; `--from` still counts reference frames.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub every: u64,
}

/// Accuracy of an estimate against a reference, from frame `from` on.
#[derive(Debug, Serialize)]
pub struct EvalResult {
    /// Frames compared.
    pub frames: usize,
    /// RPE translation RMSE per frame step, metres.
    pub rpe_translation_m: f64,
    /// RPE rotation RMSE per frame step, degrees.
    pub rpe_rotation_deg: f64,
    /// RMSE of the per-step heading change's error (the planar yaw h2 uses), degrees.
    pub rpe_yaw_deg: f64,
    /// RMSE of the per-step planar chord length's error (the other input of h2), metres.
    pub chord_error_m: f64,
    /// RMSE of the front-wheel angle of the labels from the estimate against the labels from
    /// the reference (`--vehicle`, `--k`, frames where both are valid), degrees.
    /// `null` when no frame has two valid labels.
    pub label_wheel_rmse_deg: Option<f64>,
    /// The same for the steering-wheel angle, degrees.
    pub label_steering_rmse_deg: Option<f64>,
    /// Frames whose two labels were both valid.
    pub label_frames: usize,
    /// End-point error after re-anchoring at `from`, in % of the reference path length.
    pub drift_percent: f64,
    /// Reference path length, metres.
    pub distance_m: f64,
}

fn read_kitti(path: &Path) -> anyhow::Result<Vec<Pose>> {
    text::parse_kitti_poses(&read_text(path)?)
        .map_err(|e| anyhow::anyhow!("{}:{}: {}", path.display(), e.line, e.cause))
}

/// Computes [`EvalResult`].
pub fn evaluate(args: &EvalArgs) -> anyhow::Result<EvalResult> {
    let est = read_kitti(&args.estimate)?;
    let mut reference = read_kitti(&args.reference)?;
    if let Some(calib) = &args.calib {
        let c =
            dataset_kitti::parse_calib(&read_text(calib)?).with_context(|| calib.display().to_string())?;
        let traj = Trajectory::new(reference, None).context("reference poses")?;
        reference = traj.conjugate(&c.cam0_from_velo).poses().to_vec();
    }
    let every = usize::try_from(args.every).unwrap_or(usize::MAX);
    let reference: Vec<Pose> = reference.into_iter().step_by(every).collect();
    let from = args.from.div_ceil(every);
    if est.len() != reference.len() {
        bail!(
            "{} has {} poses, {} has {}",
            args.estimate.display(),
            est.len(),
            args.reference.display(),
            reference.len()
        );
    }
    if from + 2 > est.len() {
        bail!("--from {} leaves fewer than 2 frames", args.from);
    }
    let vehicle = vehicle_from_flags(args.vehicle, None, None, None)?;
    evaluate_poses(
        &est[from..],
        &reference[from..],
        args.frame.into(),
        &vehicle,
        args.k,
    )
}

/// [`EvalResult`] of `e` against `g` (equal lengths ≥ 2, `world_from_sensor` in `axes`), with
/// the labels of `vehicle` at interval `k`.
pub fn evaluate_poses(
    e: &[Pose],
    g: &[Pose],
    axes: AxisConvention,
    vehicle: &VehicleParams,
    k: usize,
) -> anyhow::Result<EvalResult> {
    let r = rpe(e, g, Delta::Frames(1))?;
    let steps = planar_step_errors(e, g, axes)?;
    let cfg = AckermannConfig {
        k,
        ..AckermannConfig::default()
    };
    let labels = |poses: &[Pose], what: &str| -> anyhow::Result<Vec<Label>> {
        let traj = Trajectory::new(poses.to_vec(), None).with_context(|| format!("{what} poses"))?;
        Ok(ackermann_labels(&traj, axes, vehicle, &cfg)?)
    };
    let agreement = label_rmse(&labels(e, "estimated")?, &labels(g, "reference")?);
    let last = e.len() - 1;
    let err = (e[0].inverse() * e[last]).inverse() * (g[0].inverse() * g[last]);
    let distance_m: f64 = g
        .windows(2)
        .map(|w| (w[1].translation.vector - w[0].translation.vector).norm())
        .sum();
    Ok(EvalResult {
        frames: e.len(),
        rpe_translation_m: r.translation_m.rmse,
        rpe_rotation_deg: r.rotation_deg.rmse,
        rpe_yaw_deg: steps.yaw_deg.rmse,
        chord_error_m: steps.chord_m.rmse,
        label_wheel_rmse_deg: agreement.map(|a| a.wheel_rad.to_degrees()),
        label_steering_rmse_deg: agreement.map(|a| a.steering_rad.to_degrees()),
        label_frames: agreement.map_or(0, |a| a.frames),
        drift_percent: 100.0 * err.translation.vector.norm() / distance_m.max(1e-9),
        distance_m,
    })
}

/// Runs `ssil odometry-eval`: prints the result as JSON.
pub fn run_eval(args: &EvalArgs) -> anyhow::Result<()> {
    let r = evaluate(args)?;
    #[allow(clippy::print_stdout)]
    {
        println!("{}", serde_json::to_string(&r)?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    #[allow(clippy::unwrap_used)]
    fn a_datasets_sweep_period_sets_the_deskew_unless_the_file_does() {
        let period = |c: &OdometryConfig| match c.deskew {
            DeskewMode::Auto { sweep_period_s } => Some(sweep_period_s),
            DeskewMode::Off => None,
        };
        let c = resolve_config(None, ScanDataset::Nuscenes, Some(0.05)).unwrap();
        assert_eq!(period(&c), Some(0.05));
        assert_eq!(
            period(&resolve_config(None, ScanDataset::Mcap, None).unwrap()),
            Some(0.1)
        );
        assert_eq!(
            period(&resolve_config(None, ScanDataset::Kitti, None).unwrap()),
            None
        );
        let file = std::env::temp_dir().join(format!("ssil-sweep-{}.toml", std::process::id()));
        std::fs::write(&file, "sweep_period_s = 0.08\n").unwrap();
        let c = resolve_config(Some(&file), ScanDataset::Nuscenes, Some(0.05));
        std::fs::remove_file(&file).unwrap();
        assert_eq!(period(&c.unwrap()), Some(0.08), "the user's setting wins");
    }

    /// `n` poses whose every step is `step` (ISO axes: x forward, z up).
    fn chain(step: Pose, n: usize) -> Vec<Pose> {
        let mut p = Pose::from_parts(
            Translation3::new(120.0, -40.0, 3.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
        );
        (0..n)
            .map(|_| {
                let out = p;
                p *= step;
                out
            })
            .collect()
    }

    fn step(forward_m: f64, yaw_left_rad: f64) -> Pose {
        Pose::from_parts(
            Translation3::new(forward_m, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_left_rad),
        )
    }

    #[test]
    fn a_perfect_estimate_of_a_rigid_motion_has_no_per_step_or_label_error() {
        let q7 = VehicleParams::audi_q7_etron();
        let truth = chain(step(1.1, 0.04), 30);
        let r = evaluate_poses(&truth, &truth, AxisConvention::Iso8855, &q7, 1).expect("evaluates");
        assert_eq!(r.frames, 30);
        assert!(r.rpe_yaw_deg < 1e-9 && r.chord_error_m < 1e-9, "{r:?}");
        assert!(
            r.label_wheel_rmse_deg.expect("labels") < 1e-9
                && r.label_steering_rmse_deg.expect("labels") < 1e-9,
            "{r:?}"
        );
        assert_eq!(r.label_frames, 29);
    }

    #[test]
    fn a_constant_yaw_bias_gives_the_predicted_label_error() {
        let q7 = VehicleParams::audi_q7_etron();
        let (s, eps) = (1.0, 0.2f64.to_radians());
        let truth = chain(step(s, 0.0), 40);
        // The estimate turns left by eps every step while the truth drives straight.
        let estimate = chain(step(s, eps), 40);
        let r = evaluate_poses(&estimate, &truth, AxisConvention::Iso8855, &q7, 1).expect("evaluates");
        assert_relative_eq!(r.rpe_yaw_deg, 0.2, max_relative = 1e-9);
        assert!(r.chord_error_m < 1e-9, "{r:?}");
        // The mid-heading curvature of a step of chord s turning by eps: 2 tan(eps/2) / s.
        let wheel = (q7.wheelbase_m * 2.0 * (eps / 2.0).tan() / s).atan();
        assert_relative_eq!(
            r.label_wheel_rmse_deg.expect("labels"),
            wheel.to_degrees(),
            max_relative = 1e-9
        );
        assert_relative_eq!(
            r.label_steering_rmse_deg.expect("labels"),
            (q7.steering_ratio * wheel).to_degrees(),
            max_relative = 1e-9
        );
        // A chord that is 2 % long does not change the straight labels.
        let long = chain(step(1.02 * s, 0.0), 40);
        let r = evaluate_poses(&long, &truth, AxisConvention::Iso8855, &q7, 1).expect("evaluates");
        assert_relative_eq!(r.chord_error_m, 0.02 * s, max_relative = 1e-9);
        assert!(r.label_wheel_rmse_deg.expect("labels") < 1e-9);
    }
}
