//! LiDAR odometry over one scene of a [`DrivingDataset`], keeping what the later stages need.

use anyhow::Context as _;

use crate::fsio::progress_bar;
use dataset::DrivingDataset;
use lidar_odometry::{DeskewMode, Odometry, OdometryConfig};
use spatial::{AxisConvention, Pose, Trajectory};

/// `config` with the dataset's sweep period where it knows one and the odometry deskews.
#[must_use]
pub fn with_dataset_sweep(mut config: OdometryConfig, ds: &dyn DrivingDataset) -> OdometryConfig {
    if let (DeskewMode::Auto { sweep_period_s }, Some(p)) = (&mut config.deskew, ds.lidar_sweep_period_s()) {
        *sweep_period_s = p;
    }
    config
}

/// Odometry of one scene, with the measured values of the same frames.
pub struct SceneOdometry {
    /// `first_from_lidar` per frame, LiDAR axes, with the frames' times.
    pub estimate: Trajectory,
    /// Ground truth `first_from_lidar` (same axes), where every frame has one.
    pub truth: Option<Trajectory>,
    /// Axes of the LiDAR frame.
    pub axes: AxisConvention,
    /// The LiDAR extrinsic (vehicle frame in SSIL axes), where known.
    pub vehicle_from_lidar: Option<Pose>,
    /// Measured steering-wheel angle per frame, rad, positive = right.
    pub measured_steering_rad: Vec<Option<f64>>,
    /// Frames flagged degenerate by the odometry.
    pub degenerate: Vec<bool>,
}

/// Runs odometry over scene `scene` of `ds`, with a progress bar. A sweep period the dataset
/// knows ([`DrivingDataset::lidar_sweep_period_s`]) replaces the configuration's.
pub fn run(ds: &dyn DrivingDataset, scene: usize, config: OdometryConfig) -> anyhow::Result<SceneOdometry> {
    let info = ds.scenes().get(scene).context("no such scene")?;
    let n = info.frames;
    let mut odom = Odometry::new(with_dataset_sweep(config, ds))?;
    let bar = progress_bar(n, "sweeps", format!("odometry {}", info.name));
    let (mut est, mut truth, mut stamps, mut measured, mut degenerate) =
        (vec![], vec![], vec![], vec![], vec![]);
    let (mut axes, mut vehicle_from_lidar) = (None, None);
    let mut all_truth = true;
    for i in 0..n {
        let frame = ds
            .frame_without_camera(scene, i)
            .map_err(|e| anyhow::anyhow!("{}: frame {i}: {e}", info.name))?;
        let scan = frame
            .lidar
            .as_ref()
            .with_context(|| format!("{}: frame {i} has no LiDAR sweep", info.name))?;
        axes.get_or_insert(scan.axes());
        let r = odom.register(scan);
        est.push(r.first_from_sensor);
        degenerate.push(i > 0 && r.degeneracy.is_degenerate());
        vehicle_from_lidar = frame.vehicle_from_lidar.or(vehicle_from_lidar);
        match (frame.world_from_vehicle, vehicle_from_lidar) {
            (Some(w), Some(v)) => truth.push(w * v),
            _ => all_truth = false,
        }
        stamps.push(frame.timestamp);
        measured.push(frame.steering_wheel_angle_rad);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let truth = if all_truth && !truth.is_empty() {
        let first_inv = truth[0].inverse();
        let poses = truth.iter().map(|p| first_inv * p).collect();
        Some(Trajectory::new(poses, Some(stamps.clone())).context("ground-truth poses")?)
    } else {
        None
    };
    Ok(SceneOdometry {
        estimate: Trajectory::new(est, Some(stamps))
            .with_context(|| format!("{}: frame times", info.name))?,
        truth,
        axes: axes.unwrap_or(AxisConvention::Iso8855),
        vehicle_from_lidar,
        measured_steering_rad: measured,
        degenerate,
    })
}
