//! The odometry and labels stage of one training drive: h1 on the recorded LiDAR, h2 for every
//! k and the PID baseline (from the odometry and, as an oracle, from the true poses), scored
//! against the measured steering, with degeneracy-flagged frames scored separately.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ackermann_geometry::{
    AckermannConfig, Estimator, Label, Lookahead, PidConfig, VehicleParams, ackermann_labels, label_rmse,
    lookahead_points, pid_labels,
};
use anyhow::{Context as _, bail};
use dataset::DrivingDataset;
use lidar_odometry::OdometryConfig;
use serde::{Deserialize, Serialize};
use spatial::metrics::{Alignment, Delta, ape, kitti_segment_errors, planar_step_errors, rpe};
use spatial::{AxisConvention, Pose, Trajectory, text};

use super::config::LabelSettings;
use super::samples;
use super::simulate::Drive;
use super::stage::{Done, Runner, say};
use crate::fsio::write_atomic;
use crate::labels_csv;
use crate::scene_odometry;
use crate::simulate_cmd::PerturbationFile;

/// Per-frame targets for training, `targets.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Targets {
    /// Steering-wheel angle per frame (rad; `None` where the label is invalid), by predictor
    /// name (`ackermann_k1`, …, `pid`), all from the odometry.
    pub steering_wheel_rad: BTreeMap<String, Vec<Option<f64>>>,
    /// Frames the odometry flagged degenerate.
    pub degenerate: Vec<bool>,
    /// Per predictor, the targets' look-ahead in frames: the target of frame i is the label of
    /// frame i + this.
    #[serde(default)]
    pub lead_frames: BTreeMap<String, usize>,
    /// Per frame, the odometry path's rear-axle position a pure-pursuit look-ahead ahead, in
    /// that frame's planar SSIL axes (x right, y forward), metres: what labels a view off the
    /// recorded pose (`ackermann_geometry::view_label`). `None` near the drive's end.
    #[serde(default)]
    pub lookahead_m: Vec<Option<[f64; 2]>>,
    /// The vehicle the labels were made for.
    #[serde(default)]
    pub vehicle: Option<LabelVehicle>,
}

/// The vehicle geometry behind a drive's labels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LabelVehicle {
    /// Wheelbase, m.
    pub wheelbase_m: f64,
    /// Steering-wheel angle per front-wheel angle (1 for recordings that log the wheel angle).
    pub steering_ratio: f64,
    /// Front-wheel lock, rad.
    pub max_wheel_angle_rad: f64,
}

impl LabelVehicle {
    /// The parameters of `vehicle`.
    #[must_use]
    pub fn of(vehicle: &VehicleParams) -> Self {
        Self {
            wheelbase_m: vehicle.wheelbase_m,
            steering_ratio: vehicle.steering_from_wheel_angle(1.0),
            max_wheel_angle_rad: vehicle.max_wheel_angle_rad,
        }
    }

    /// As [`VehicleParams`].
    ///
    /// # Errors
    /// When the values are out of range (a damaged `targets.json`).
    pub fn params(&self) -> anyhow::Result<VehicleParams> {
        VehicleParams::custom(self.wheelbase_m, self.steering_ratio, self.max_wheel_angle_rad)
            .map_err(|e| anyhow::anyhow!("targets.json vehicle: {e}"))
    }
}

/// Scores of one predictor against the measured steering.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LabelScore {
    /// `ackermann_k1`, …, `pid`.
    pub predictor: String,
    /// `odometry` or `true poses`.
    pub source: String,
    /// Frames with a valid label and a measurement.
    pub valid: usize,
    /// Frames.
    pub total: usize,
    /// Mean squared error of the steering-wheel angle, rad².
    pub mse_rad2: f64,
    /// Sign agreement where the measurement exceeds 0.05 rad.
    pub sign_agreement: f64,
    /// MSE over the degeneracy-flagged frames alone (odometry source; `None` when there are none).
    pub mse_degenerate_rad2: Option<f64>,
    /// Number of degeneracy-flagged frames scored.
    pub degenerate_valid: usize,
}

/// The odometry's accuracy on one drive (the error fields need ground truth).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OdometryScore {
    /// Frames.
    pub frames: usize,
    /// Driven distance (ground truth, else the odometry's), m.
    pub distance_m: f64,
    /// APE translation RMSE after SE(3) alignment, m.
    pub ape_m: Option<f64>,
    /// RPE translation per frame, RMSE, m.
    pub rpe_m: Option<f64>,
    /// RPE rotation per frame, RMSE, degrees.
    pub rpe_deg: Option<f64>,
    /// KITTI segment translation error, % (drives ≥ 100 m).
    pub kitti_percent: Option<f64>,
    /// Per-step error of the planar heading change (what h2 reads), RMSE, degrees.
    #[serde(default)]
    pub yaw_step_deg: Option<f64>,
    /// Per-step error of the planar chord length, RMSE, m.
    #[serde(default)]
    pub chord_step_m: Option<f64>,
    /// Front-wheel angle RMSE of the k = 1 labels against those of the true poses, degrees.
    #[serde(default)]
    pub label_wheel_deg: Option<f64>,
    /// Frames flagged degenerate.
    pub degenerate: usize,
    /// Seconds the odometry took.
    pub seconds: f64,
}

/// One predictor's labels, shifted, against the expert's command (drives that record it).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LeadScore {
    /// `ackermann_k1`, …, `pid` (from the odometry).
    pub predictor: String,
    /// The label of frame `i + lead_frames` compared with the command of frame `i`.
    pub lead_frames: usize,
    /// Frames compared.
    pub valid: usize,
    /// Mean squared error, rad².
    pub mse_rad2: f64,
}

/// One estimator's labels (odometry) against the expert's command of the same frame.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EstimatorScore {
    /// `backward`, `centred` or `forward` ([`ackermann_geometry::Estimator`]).
    pub estimator: String,
    /// Temporal interval.
    pub k: usize,
    /// Actuator lag, s.
    pub lag_s: f64,
    /// Frames compared.
    pub valid: usize,
    /// Mean squared error, rad².
    pub mse_rad2: f64,
}

/// The lags the estimators are scored at, s.
pub const ESTIMATOR_LAGS_S: [f64; 3] = [0.0, 0.1, 0.2];

/// The stage's summary.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LabelsSummary {
    /// Odometry accuracy.
    pub odometry: OdometryScore,
    /// Every predictor's score (against the measured steering, as the paper scores them).
    pub scores: Vec<LabelScore>,
    /// Per predictor, the look-ahead of the training targets, frames (`labels.lead_frames`,
    /// plus k / 2 for the Ackermann labels of interval k).
    #[serde(default)]
    pub lead_frames: BTreeMap<String, usize>,
    /// Every odometry predictor against the expert's command at look-aheads 0–4 frames.
    #[serde(default)]
    pub lead_scores: Vec<LeadScore>,
    /// Every estimator × k × lag (odometry) against the expert's command (drives that record it).
    #[serde(default)]
    pub estimator_scores: Vec<EstimatorScore>,
}

/// The look-aheads scored against the command.
const LEAD_PROBES: std::ops::RangeInclusive<usize> = 0..=6;

/// The odometry preset by name.
///
/// # Errors
/// For an unknown name.
pub fn odometry_preset(name: &str) -> anyhow::Result<OdometryConfig> {
    Ok(match name {
        "point-to-plane" => OdometryConfig::point_to_plane(),
        "kiss-icp" => OdometryConfig::kiss_icp(),
        "loam" => OdometryConfig::loam(),
        other => bail!("labels.odometry: unknown preset `{other}` (point-to-plane, kiss-icp, loam)"),
    })
}

/// Mean squared error and sign agreement of `(pseudo, measured)` steering-wheel angles; signs
/// count only where `|measured| > 0.05 rad` (near zero the sign is noise).
#[must_use]
pub fn mse_and_sign_agreement(pairs: impl Iterator<Item = (f64, f64)> + Clone) -> (f64, f64) {
    let (n, se) = pairs
        .clone()
        .fold((0usize, 0.0), |(n, se), (p, m)| (n + 1, se + (p - m).powi(2)));
    let signed: Vec<(f64, f64)> = pairs.filter(|(_, m)| m.abs() > 0.05).collect();
    let agree = signed.iter().filter(|(p, m)| p.signum() == m.signum()).count();
    (se / n.max(1) as f64, agree as f64 / signed.len().max(1) as f64)
}

/// `labels` of frame `i + lead` against `commands[i]`.
fn lead_score(predictor: &str, labels: &[Label], commands: &[Option<f64>], lead: usize) -> LeadScore {
    let pairs = labels.iter().filter_map(|l| {
        let i = l.frame.checked_sub(lead)?;
        Some((l.steering_wheel_angle_rad?, commands.get(i).copied().flatten()?))
    });
    let (mse_rad2, _) = mse_and_sign_agreement(pairs.clone());
    LeadScore {
        predictor: predictor.to_owned(),
        lead_frames: lead,
        valid: pairs.count(),
        mse_rad2,
    }
}

fn score(
    predictor: &str,
    source: &str,
    labels: &[Label],
    measured: &[Option<f64>],
    degenerate: Option<&[bool]>,
) -> LabelScore {
    let pairs = labels.iter().filter_map(|l| {
        Some((
            l.steering_wheel_angle_rad?,
            measured.get(l.frame).copied().flatten()?,
        ))
    });
    let (mse_rad2, sign_agreement) = mse_and_sign_agreement(pairs.clone());
    let (mut mse_degenerate_rad2, mut degenerate_valid) = (None, 0);
    if let Some(flags) = degenerate {
        let deg = labels.iter().filter_map(|l| {
            flags.get(l.frame).copied().unwrap_or(false).then_some((
                l.steering_wheel_angle_rad?,
                measured.get(l.frame).copied().flatten()?,
            ))
        });
        degenerate_valid = deg.clone().count();
        if degenerate_valid > 0 {
            mse_degenerate_rad2 = Some(mse_and_sign_agreement(deg).0);
        }
    }
    LabelScore {
        predictor: predictor.to_owned(),
        source: source.to_owned(),
        valid: pairs.count(),
        total: labels.len(),
        mse_rad2,
        sign_agreement,
        mse_degenerate_rad2,
        degenerate_valid,
    }
}

/// Runs odometry and labelling on scene `scene` of `ds` into `dir`; returns the summary and the
/// files written. Ground truth, where the dataset has it, gives the odometry's errors and the
/// oracle labels.
///
/// # Errors
/// When a frame cannot be read or lacks its LiDAR sweep, or the scene has too few frames.
pub fn run(
    ds: &dyn DrivingDataset,
    scene: usize,
    settings: &LabelSettings,
    commands: Option<&[Option<f64>]>,
    vehicle: &VehicleParams,
    dir: &Path,
) -> anyhow::Result<(LabelsSummary, Vec<PathBuf>)> {
    let (odometry, ks, lead) = (&settings.odometry, &settings.k, settings.lead_frames);
    let t0 = std::time::Instant::now();
    let info = ds.scenes().get(scene).context("no such scene")?.clone();
    let n = info.frames;
    if n < 10 {
        bail!("{}: only {n} frames, odometry needs at least 10", info.name);
    }
    let so = scene_odometry::run(ds, scene, odometry_preset(odometry)?)?;
    let seconds = t0.elapsed().as_secs_f64();
    let vehicle_from_lidar = so.vehicle_from_lidar.unwrap_or_else(Pose::identity);
    let est = &so.estimate;
    let truth = so.truth.as_ref();
    let mut files = Vec::new();
    let mut put = |name: &str, bytes: &[u8]| -> anyhow::Result<()> {
        let p = dir.join(name);
        write_atomic(&p, bytes)?;
        files.push(p);
        Ok(())
    };
    put("poses.tum", text::write_tum(est).as_bytes())?;
    // LiDAR poses in ISO axes; the LiDAR's lateral offset from the centreline is corrected.
    let cfg = |k| AckermannConfig {
        k,
        sensor_offset_right_m: vehicle_from_lidar.translation.x,
        ..AckermannConfig::default()
    };
    let (mut ape_m, mut rpe_m, mut rpe_deg, mut kitti_percent) = (None, None, None, None);
    let (mut yaw_step_deg, mut chord_step_m, mut label_wheel_deg) = (None, None, None);
    if let Some(truth) = truth {
        put("ground_truth.tum", text::write_tum(truth).as_bytes())?;
        ape_m = Some(
            ape(est.poses(), truth.poses(), Alignment::Se3)?
                .translation_m
                .rmse,
        );
        let r = rpe(est.poses(), truth.poses(), Delta::Frames(1))?;
        rpe_m = Some(r.translation_m.rmse);
        rpe_deg = Some(r.rotation_deg.rmse);
        kitti_percent = kitti_segment_errors(est.poses(), truth.poses())
            .ok()
            .map(|k| k.translation_percent);
        let steps = planar_step_errors(est.poses(), truth.poses(), AxisConvention::Iso8855)?;
        yaw_step_deg = Some(steps.yaw_deg.rmse);
        chord_step_m = Some(steps.chord_m.rmse);
        let k1 = |t: &Trajectory| ackermann_labels(t, AxisConvention::Iso8855, vehicle, &cfg(1));
        label_wheel_deg = label_rmse(&k1(est)?, &k1(truth)?).map(|a| a.wheel_rad.to_degrees());
    }
    let odometry_score = OdometryScore {
        frames: n,
        distance_m: truth
            .unwrap_or(est)
            .path_lengths_m()
            .last()
            .copied()
            .unwrap_or(0.0),
        ape_m,
        rpe_m,
        rpe_deg,
        kitti_percent,
        yaw_step_deg,
        chord_step_m,
        label_wheel_deg,
        degenerate: so.degenerate.iter().filter(|d| **d).count(),
        seconds,
    };

    let mut targets = Targets {
        degenerate: so.degenerate.clone(),
        lookahead_m: lookahead_points(
            est,
            AxisConvention::Iso8855,
            vehicle_from_lidar.translation.x,
            vehicle_from_lidar.translation.y,
            &Lookahead::default(),
        ),
        vehicle: Some(LabelVehicle::of(vehicle)),
        ..Targets::default()
    };
    let mut scores = Vec::new();
    let mut lead_scores = Vec::new();
    let sources = std::iter::once(("odometry", est)).chain(truth.map(|t| ("true poses", t)));
    for (source, traj) in sources {
        let flags = (source == "odometry").then_some(so.degenerate.as_slice());
        let tag = source.replace(' ', "_");
        // (name, look-ahead of its targets, labels): a label of interval k describes the arc of
        // frames i − k … i, centred k / 2 frames back.
        let mut all: Vec<(String, usize, Vec<Label>)> = Vec::new();
        for &k in ks {
            all.push((
                format!("ackermann_k{k}"),
                lead + k / 2,
                ackermann_labels(traj, AxisConvention::Iso8855, vehicle, &cfg(k))?,
            ));
        }
        all.push((
            "pid".into(),
            lead,
            pid_labels(traj, AxisConvention::Iso8855, vehicle, &PidConfig::default())?,
        ));
        for (name, lead, labels) in all {
            put(
                &format!("{name}_{tag}.csv"),
                labels_csv::to_csv(&labels).as_bytes(),
            )?;
            scores.push(score(&name, source, &labels, &so.measured_steering_rad, flags));
            if source == "odometry" {
                // The target of frame i is the label of frame i + lead: the motion that the
                // command of frame i shapes (offline, the later poses are there).
                let mut per_frame = vec![None; n];
                for l in &labels {
                    if let Some(slot) = l.frame.checked_sub(lead).and_then(|i| per_frame.get_mut(i)) {
                        *slot = l.steering_wheel_angle_rad;
                    }
                }
                if let Some(cmd) = commands {
                    lead_scores.extend(LEAD_PROBES.map(|probe| lead_score(&name, &labels, cmd, probe)));
                }
                targets.steering_wheel_rad.insert(name.clone(), per_frame);
                targets.lead_frames.insert(name, lead);
            }
        }
    }
    put("targets.json", serde_json::to_string(&targets)?.as_bytes())?;
    let mut estimator_scores = Vec::new();
    if let (Some(cmd), true) = (commands, est.timestamps().is_some()) {
        for estimator in Estimator::ALL {
            for &k in ks {
                for lag_s in ESTIMATOR_LAGS_S {
                    let c = AckermannConfig {
                        estimator,
                        lag_s,
                        ..cfg(k)
                    };
                    let labels = ackermann_labels(est, AxisConvention::Iso8855, vehicle, &c)?;
                    let s = lead_score("", &labels, cmd, 0);
                    estimator_scores.push(EstimatorScore {
                        estimator: estimator.name().into(),
                        k,
                        lag_s,
                        valid: s.valid,
                        mse_rad2: s.mse_rad2,
                    });
                }
            }
        }
    }
    Ok((
        LabelsSummary {
            odometry: odometry_score,
            scores,
            lead_frames: targets.lead_frames.clone(),
            lead_scores,
            estimator_scores,
        },
        files,
    ))
}

/// The labels stage `name` of one of our simulated bags (content hash `hash`): odometry on its
/// sweeps, then the labels of every k and the PID baseline.
///
/// # Errors
/// As [`run`], or when the bag cannot be opened.
pub fn bag_stage(
    runner: &Runner,
    name: &str,
    drive: &Drive,
    settings: &LabelSettings,
    vehicle: &VehicleParams,
) -> anyhow::Result<Done<LabelsSummary>> {
    let mut inputs = vec![drive.hash.clone()];
    inputs.extend(drive.perturbation.iter().map(|(_, h)| h.clone()));
    let done = runner.run(name, &(settings, &vehicle.name), &inputs, |ctx| {
        let ds = samples::open_bag(
            &drive.bag,
            dataset_mcap::Reference::Lidar,
            dataset_mcap::ReaderConfig::ssil(),
        )?;
        // The command is compared only where no perturbation pulse was added to it: the
        // motion there follows the command plus the pulse.
        let perturbed = match &drive.perturbation {
            Some((file, _)) => {
                let record: PerturbationFile = serde_json::from_str(&crate::fsio::read_text(file)?)
                    .with_context(|| format!("{}: malformed", file.display()))?;
                record.perturbed_frames
            }
            None => Vec::new(),
        };
        let commands = (0..ds.scenes().first().map_or(0, |s| s.frames))
            .map(|i| {
                let near_pulse = perturbed
                    .iter()
                    .any(|&p| p + LEAD_PROBES.end() >= i && p <= i + LEAD_PROBES.end());
                Ok(if near_pulse {
                    None
                } else {
                    ds.expert_label(0, i)?.map(|e| e.steering_wheel_angle_rad)
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        run(&ds, 0, settings, Some(&commands), vehicle, &ctx.dir)
    })?;
    say_labels(name, &done);
    Ok(done)
}

/// The labels stage `name` of scene `scene` of a recorded dataset, keyed by `identity` (the
/// dataset, its path, reader settings and scene) instead of a hash of its sensor files.
///
/// # Errors
/// As [`run`].
pub fn scene_stage(
    runner: &Runner,
    name: &str,
    ds: &dyn DrivingDataset,
    scene: usize,
    identity: &impl Serialize,
    settings: &LabelSettings,
    vehicle: &VehicleParams,
) -> anyhow::Result<Done<LabelsSummary>> {
    let done = runner.run(name, &(settings, &vehicle.name, identity), &[], |ctx| {
        run(ds, scene, settings, None, vehicle, &ctx.dir)
    })?;
    say_labels(name, &done);
    Ok(done)
}

fn say_labels(name: &str, d: &Done<LabelsSummary>) {
    let o = &d.summary.odometry;
    let k1 = d
        .summary
        .scores
        .iter()
        .find(|x| x.source == "odometry" && x.predictor == "ackermann_k1");
    say(
        name,
        d,
        &format!(
            "{} sweeps, APE {}, RPE {}, {} degenerate; k=1 label MSE {}",
            o.frames,
            o.ape_m.map_or("n/a".into(), |v| format!("{v:.3} m")),
            o.rpe_m.map_or("n/a".into(), |v| format!("{v:.4} m/frame")),
            o.degenerate,
            k1.map_or("n/a".into(), |x| format!("{:.5} rad²", x.mse_rad2))
        ),
    );
}
