//! `ssil compare-steering`: pseudo labels from LiDAR against a dataset's measured steering, and
//! the effective steering ratio that fits them best (the paper's second limitation: vehicle
//! parameters are needed per vehicle — a few labelled minutes calibrate them).

use std::fmt::Write as _;
use std::path::PathBuf;

use ackermann_geometry::{AckermannConfig, ackermann_labels};
use anyhow::bail;
use clap::Args;
use lidar_odometry::OdometryConfig;
use serde::Serialize;

use crate::fsio::write_atomic;
use crate::pipeline::labels::mse_and_sign_agreement;
use crate::scene_odometry;
use crate::source::{ScanDataset, SourceOptions, open_driving, scene_index};
use crate::source::{Vehicle, vehicle_from_flags};

/// Arguments of `ssil compare-steering`.
#[derive(Debug, Args)]
pub struct CompareArgs {
    /// Dataset with measured steering: nuscenes (CAN bus), a2d2 (bus signals), mcap or synthetic
    /// (the expert's steering channel).
    #[arg(long, value_enum)]
    pub dataset: ScanDataset,
    /// Dataset root (or bag).
    #[arg(long)]
    pub root: PathBuf,
    /// Scene name or 0-based index.
    #[arg(long, default_value = "0")]
    pub scene: String,
    /// Reader settings (nuScenes version, MCAP topics).
    #[command(flatten)]
    pub source: SourceOptions,
    /// Vehicle preset for the labels.
    #[arg(long, value_enum)]
    pub vehicle: Vehicle,
    /// Wheelbase in metres (custom vehicle only).
    #[arg(long)]
    pub wheelbase_m: Option<f64>,
    /// Steering ratio (custom vehicle only).
    #[arg(long)]
    pub steering_ratio: Option<f64>,
    /// Temporal interval k.
    #[arg(long, default_value_t = 1)]
    pub k: usize,
    /// Per-frame pairs as CSV.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The comparison.
#[derive(Debug, Serialize, PartialEq)]
pub struct Comparison {
    /// Frames with a valid pseudo label, a measured angle and no degeneracy flag.
    pub pairs: usize,
    /// Mean squared error of the pseudo steering-wheel angle, rad².
    pub mse_rad2: f64,
    /// Pearson correlation of pseudo and measured steering-wheel angles.
    pub correlation: f64,
    /// Fraction of frames with |measured| > 0.05 rad whose signs agree.
    pub sign_agreement: f64,
    /// Mean of measured − pseudo, rad (a steering-angle offset).
    pub mean_bias_rad: f64,
    /// Least-squares ratio ρ in `measured ≈ ρ · δ_pseudo` (δ the pseudo front-wheel angle).
    pub fitted_steering_ratio: f64,
    /// Its 95 % confidence interval (normal approximation; frames are correlated in time, so it
    /// is optimistic by about the square root of the correlation length in frames).
    pub fitted_ratio_ci95: [f64; 2],
    /// The ratio the labels used.
    pub assumed_steering_ratio: f64,
}

/// Computes the comparison from pairs `(δ_pseudo_rad, sw_pseudo_rad, sw_measured_rad)`.
pub fn compare(pairs: &[(f64, f64, f64)], assumed_ratio: f64) -> anyhow::Result<Comparison> {
    let n = pairs.len();
    if n < 3 {
        bail!("only {n} frames have both a valid pseudo label and a measured steering angle");
    }
    let nf = n as f64;
    let (mse, sign_agreement) = mse_and_sign_agreement(pairs.iter().map(|t| (t.1, t.2)));
    let (mp, mm) = (
        pairs.iter().map(|t| t.1).sum::<f64>() / nf,
        pairs.iter().map(|t| t.2).sum::<f64>() / nf,
    );
    let cov = pairs.iter().map(|(_, p, m)| (p - mp) * (m - mm)).sum::<f64>();
    let (vp, vm) = (
        pairs.iter().map(|t| (t.1 - mp).powi(2)).sum::<f64>(),
        pairs.iter().map(|t| (t.2 - mm).powi(2)).sum::<f64>(),
    );
    let correlation = if vp > 0.0 && vm > 0.0 {
        cov / (vp * vm).sqrt()
    } else {
        0.0
    };
    let sdd = pairs.iter().map(|t| t.0 * t.0).sum::<f64>();
    if sdd <= 0.0 {
        bail!("the drive is straight: a steering ratio cannot be fitted");
    }
    let ratio = pairs.iter().map(|t| t.0 * t.2).sum::<f64>() / sdd;
    let s2 = pairs.iter().map(|t| (t.2 - ratio * t.0).powi(2)).sum::<f64>() / (nf - 1.0);
    let se = (s2 / sdd).sqrt();
    Ok(Comparison {
        pairs: n,
        mse_rad2: mse,
        correlation,
        sign_agreement,
        mean_bias_rad: mm - mp,
        fitted_steering_ratio: ratio,
        fitted_ratio_ci95: [ratio - 1.96 * se, ratio + 1.96 * se],
        assumed_steering_ratio: assumed_ratio,
    })
}

/// Runs `ssil compare-steering`.
pub fn run(args: &CompareArgs) -> anyhow::Result<()> {
    let vehicle = vehicle_from_flags(args.vehicle, args.wheelbase_m, args.steering_ratio, None)?;
    let ds = open_driving(args.dataset, &args.root, &args.source)?;
    let scene = scene_index(ds.as_ref(), &args.scene, &args.root)?;
    let so = scene_odometry::run(ds.as_ref(), scene, OdometryConfig::default())?;
    let offset = so.vehicle_from_lidar.map_or(0.0, |v| v.translation.x);
    let cfg = AckermannConfig {
        k: args.k,
        sensor_offset_right_m: offset,
        ..AckermannConfig::default()
    };
    let labels = ackermann_labels(&so.estimate, so.axes, &vehicle, &cfg)?;
    let mut pairs = Vec::new();
    let mut csv = String::from(
        "frame,pseudo_wheel_angle_rad,pseudo_steering_wheel_angle_rad,measured_steering_wheel_angle_rad\n",
    );
    for l in &labels {
        if let (Some(d), Some(sw), Some(m), false) = (
            l.wheel_angle_rad,
            l.steering_wheel_angle_rad,
            so.measured_steering_rad[l.frame],
            so.degenerate[l.frame],
        ) {
            pairs.push((d, sw, m));
            let _ = writeln!(csv, "{},{d},{sw},{m}", l.frame);
        }
    }
    if let Some(out) = &args.out {
        write_atomic(out, csv.as_bytes())?;
    }
    let c = compare(&pairs, vehicle.steering_ratio)?;
    #[allow(clippy::print_stdout)]
    {
        println!("{}", serde_json::to_string_pretty(&c)?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_known_ratio_and_reports_agreement() {
        // Measured = 14.0 · δ + small alternating noise; labels assumed ratio 15.8.
        let pairs: Vec<(f64, f64, f64)> = (0..200)
            .map(|i| {
                let d = 0.02 * (f64::from(i) * 0.1).sin();
                let noise = if i % 2 == 0 { 1e-3 } else { -1e-3 };
                (d, 15.8 * d, 14.0 * d + noise)
            })
            .collect();
        let c = compare(&pairs, 15.8).expect("enough pairs");
        assert!((c.fitted_steering_ratio - 14.0).abs() < 0.05, "{c:?}");
        assert!(c.fitted_ratio_ci95[0] < 14.0 && 14.0 < c.fitted_ratio_ci95[1]);
        assert!(c.correlation > 0.99);
        assert!(c.sign_agreement > 0.99);
        assert!(compare(&pairs[..2], 15.8).is_err());
        assert!(compare(&[(0.0, 0.0, 0.1); 5], 15.8).is_err());
    }
}
