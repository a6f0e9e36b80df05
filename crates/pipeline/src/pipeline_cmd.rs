//! `ssil pipeline`: the stages that exist, run on the embedded synthetic default.
//!
//! Today: drive (the interim kinematic-bicycle drive of [`crate::synthetic_drive`]) → odometry
//! report (APE/RPE/KITTI segment errors of the drifting odometry poses) → labels (h2 for
//! k = 1, 2, 4, 8 and the PID baseline, from the odometry poses) → label report (MSE against
//! the recorded steering, as the paper's Tables III and IV). Simulation in rapier, LiDAR
//! odometry and training arrive with their own issues.

use std::fmt::Write as _;
use std::path::PathBuf;

use ackermann_geometry::{AckermannConfig, Label, PidConfig, VehicleParams, ackermann_labels, pid_labels};
use anyhow::Context as _;
use clap::Args;
use spatial::metrics::{Alignment, Delta, ape, kitti_segment_errors, rpe};
use spatial::{AxisConvention, Trajectory, text};

use crate::fsio::write_atomic;
use crate::labels_csv;
use crate::synthetic_drive::{DriveConfig, simulate};

/// Arguments of `ssil pipeline`.
#[derive(Debug, Args)]
pub struct PipelineArgs {
    /// Directory for every output of the run.
    #[arg(long, default_value = "target/ssil-pipeline")]
    pub out_dir: PathBuf,
    /// Seed of the synthetic drive.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Preset: `quick` (two minutes of driving).
    #[arg(long, default_value = "quick", value_parser = ["quick"])]
    pub preset: String,
}

/// One row of the label report.
struct LabelRow {
    name: String,
    valid: usize,
    total: usize,
    mse_steering_rad2: f64,
    mse_wheel_rad2: f64,
}

fn score(name: &str, labels: &[Label], recorded_wheel_rad: &[f64], vehicle: &VehicleParams) -> LabelRow {
    let (mut n, mut se_sw, mut se_w) = (0usize, 0.0, 0.0);
    for l in labels {
        if let (Some(w), Some(sw)) = (l.wheel_angle_rad, l.steering_wheel_angle_rad) {
            let truth = recorded_wheel_rad[l.frame];
            se_w += (w - truth).powi(2);
            se_sw += (sw - vehicle.steering_from_wheel_angle(truth)).powi(2);
            n += 1;
        }
    }
    let div = n.max(1) as f64;
    LabelRow {
        name: name.to_owned(),
        valid: n,
        total: labels.len(),
        mse_steering_rad2: se_sw / div,
        mse_wheel_rad2: se_w / div,
    }
}

/// Runs the pipeline.
pub fn run(args: &PipelineArgs) -> anyhow::Result<()> {
    let out = &args.out_dir;
    let vehicle = VehicleParams::audi_q7_etron();
    let drive_cfg = DriveConfig::quick(args.seed);

    // Stage 1: drive.
    let drive = simulate(&drive_cfg, &vehicle);
    let truth = Trajectory::new(
        drive.world_from_lidar_true.clone(),
        Some(drive.timestamps.clone()),
    )
    .context("synthetic drive produced an invalid trajectory")?;
    let odom = Trajectory::new(
        drive.world_from_lidar_odom.clone(),
        Some(drive.timestamps.clone()),
    )
    .context("synthetic odometry produced an invalid trajectory")?;
    write_atomic(
        &out.join("drive/gt_poses.tum"),
        text::write_tum(&truth).as_bytes(),
    )?;
    write_atomic(
        &out.join("drive/odometry_poses.tum"),
        text::write_tum(&odom).as_bytes(),
    )?;
    let mut recorded = String::from("frame,timestamp_s,wheel_angle_rad,steering_wheel_angle_rad\n");
    for (i, w) in drive.wheel_angle_rad.iter().enumerate() {
        let _ = writeln!(
            recorded,
            "{i},{},{w},{}",
            drive.timestamps[i],
            vehicle.steering_from_wheel_angle(*w)
        );
    }
    write_atomic(&out.join("drive/recorded_steering.csv"), recorded.as_bytes())?;
    let distance_m = truth.path_lengths_m().last().copied().unwrap_or(0.0);

    // Stage 2: odometry report (the odometry itself is simulated until h1 lands).
    let ape_se3 = ape(odom.poses(), truth.poses(), Alignment::Se3)?;
    let rpe_1 = rpe(odom.poses(), truth.poses(), Delta::Frames(1))?;
    let kitti = kitti_segment_errors(odom.poses(), truth.poses()).ok();

    // Stage 3: labels from the odometry poses.
    let mut rows = Vec::new();
    for k in [1, 2, 4, 8] {
        let cfg = AckermannConfig {
            k,
            ..AckermannConfig::default()
        };
        let labels = ackermann_labels(&odom, AxisConvention::Ssil, &vehicle, &cfg)?;
        write_atomic(
            &out.join(format!("labels/ackermann_k{k}.csv")),
            labels_csv::to_csv(&labels).as_bytes(),
        )?;
        rows.push(score(
            &format!("Ackermann k={k}"),
            &labels,
            &drive.wheel_angle_rad,
            &vehicle,
        ));
    }
    let pid = pid_labels(&odom, AxisConvention::Ssil, &vehicle, &PidConfig::default())?;
    write_atomic(&out.join("labels/pid.csv"), labels_csv::to_csv(&pid).as_bytes())?;
    rows.push(score("PID (TransFuser)", &pid, &drive.wheel_angle_rad, &vehicle));

    // Stage 4: report.
    let mut report = String::new();
    let _ = writeln!(
        report,
        "# ssil pipeline report (preset {}, seed {})\n",
        args.preset, args.seed
    );
    let _ = writeln!(
        report,
        "Stages run: drive (interim kinematic-bicycle drive, {:.0} s, {} frames, {:.0} m, vehicle {}) → \
         odometry report → labels → label report. Not yet run: rapier world, LiDAR odometry, training, \
         open- and closed-loop evaluation.\n",
        drive_cfg.duration_s,
        truth.len(),
        distance_m,
        vehicle.name
    );
    let _ = writeln!(report, "## Odometry (simulated drift) against ground truth\n");
    let _ = writeln!(report, "| metric | value |\n|---|---|");
    let _ = writeln!(
        report,
        "| APE translation RMSE (SE(3)-aligned) | {:.3} m |",
        ape_se3.translation_m.rmse
    );
    let _ = writeln!(
        report,
        "| RPE translation per frame (RMSE) | {:.4} m |",
        rpe_1.translation_m.rmse
    );
    let _ = writeln!(
        report,
        "| RPE rotation per frame (RMSE) | {:.4} deg |",
        rpe_1.rotation_deg.rmse
    );
    match &kitti {
        Some(k) => {
            let _ = writeln!(
                report,
                "| KITTI segment error | {:.3} % , {:.5} deg/m ({} segments) |",
                k.translation_percent, k.rotation_deg_per_m, k.segments
            );
        }
        None => {
            let _ = writeln!(report, "| KITTI segment error | drive shorter than 100 m |");
        }
    }
    let _ = writeln!(
        report,
        "\n## Pseudo labels against the recorded steering (cf. the paper's Tables III and IV)\n"
    );
    let _ = writeln!(
        report,
        "| predictor | valid / frames | MSE steering wheel (rad²) | MSE wheel angle (rad²) |"
    );
    let _ = writeln!(report, "|---|---|---|---|");
    for r in &rows {
        let _ = writeln!(
            report,
            "| {} | {} / {} | {:.6} | {:.3e} |",
            r.name, r.valid, r.total, r.mse_steering_rad2, r.mse_wheel_rad2
        );
    }
    write_atomic(&out.join("report.md"), report.as_bytes())?;
    #[allow(clippy::print_stdout)] // the pipeline's report is its output
    {
        print!("{report}");
        println!("\nwrote {}", out.join("report.md").display());
    }
    Ok(())
}
