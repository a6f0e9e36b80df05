//! `ssil pipeline`: the stages that exist, run on the embedded synthetic default.
//!
//! Today: simulate (the rapier world of `driving-sim`, recorded as ROS 2 MCAP) → odometry (h1,
//! reading the LiDAR back from the bag) with a report against ground truth → labels (h2 for
//! k = 1, 2, 4, 8 and the PID baseline; from the odometry and, as an oracle, from the true poses)
//! → label report against the recorded steering (the paper's Tables III and IV). Training and
//! open/closed-loop evaluation arrive with their issues.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use ackermann_geometry::{AckermannConfig, Label, PidConfig, VehicleParams, ackermann_labels, pid_labels};
use anyhow::{Context as _, bail};
use clap::Args;
use dataset::DrivingDataset as _;
use lidar_odometry::OdometryConfig;
use spatial::metrics::{Alignment, Delta, ape, kitti_segment_errors, rpe};
use spatial::{AxisConvention, Pose, text};

use crate::compare_cmd::mse_and_sign_agreement;
use crate::fsio::write_atomic;
use crate::labels_csv;
use crate::scene_odometry;
use crate::simulate_cmd::{SimulateArgs, simulate};

/// Arguments of `ssil pipeline`.
#[derive(Debug, Args)]
pub struct PipelineArgs {
    /// Directory for every output of the run.
    #[arg(long, default_value = "target/ssil-pipeline")]
    pub out_dir: PathBuf,
    /// Episode seed of the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Training town to drive.
    #[arg(long, default_value = "town01")]
    pub town: String,
    /// Seconds of driving (the `quick` preset: one minute).
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
}

/// One row of the label report.
struct LabelRow {
    name: String,
    valid: usize,
    total: usize,
    mse_steering_rad2: f64,
    sign_agreement: f64,
}

fn score(name: &str, labels: &[Label], recorded_sw_rad: &[Option<f64>]) -> LabelRow {
    let pairs = labels
        .iter()
        .filter_map(|l| Some((l.steering_wheel_angle_rad?, recorded_sw_rad[l.frame]?)));
    let (mse_steering_rad2, sign_agreement) = mse_and_sign_agreement(pairs.clone());
    LabelRow {
        name: name.to_owned(),
        valid: pairs.count(),
        total: labels.len(),
        mse_steering_rad2,
        sign_agreement,
    }
}

/// Runs the pipeline.
pub fn run(args: &PipelineArgs) -> anyhow::Result<()> {
    let out = &args.out_dir;
    let vehicle = VehicleParams::audi_q7_etron();

    // Stage 1: simulate and record.
    let t0 = Instant::now();
    let runs = simulate(&SimulateArgs {
        town: args.town.clone(),
        seed: args.seed,
        routes: 1,
        minutes: args.seconds / 60.0,
        lidar_beams: 32,
        lidar_columns: 1024,
        out: out.join("runs"),
    })?;
    let run = runs.first().context("the simulation recorded no route")?;
    let sim_s = t0.elapsed().as_secs_f64();

    // Stage 2: odometry on the LiDAR read back from the bag.
    let t1 = Instant::now();
    let bag = dataset_mcap::McapDataset::open(&run.bag, dataset_mcap::ReaderConfig::ssil())?;
    let n = bag.scenes().first().map_or(0, |s| s.frames);
    if n < 10 {
        bail!("{}: only {n} frames", run.bag.display());
    }
    let so = scene_odometry::run(&bag, 0, OdometryConfig::default())?;
    let odom_s = t1.elapsed().as_secs_f64();
    let degenerate = so.degenerate.iter().filter(|d| **d).count();
    let vehicle_from_lidar = so.vehicle_from_lidar.unwrap_or_else(Pose::identity);
    let recorded = so.measured_steering_rad.clone();
    let est_traj = so.estimate;
    let true_traj = so
        .truth
        .with_context(|| format!("{}: frames without ground truth", run.bag.display()))?;
    write_atomic(
        &out.join("odometry/poses.tum"),
        text::write_tum(&est_traj).as_bytes(),
    )?;
    write_atomic(
        &out.join("odometry/ground_truth.tum"),
        text::write_tum(&true_traj).as_bytes(),
    )?;
    let ape_se3 = ape(est_traj.poses(), true_traj.poses(), Alignment::Se3)?;
    let rpe_1 = rpe(est_traj.poses(), true_traj.poses(), Delta::Frames(1))?;
    let kitti = kitti_segment_errors(est_traj.poses(), true_traj.poses()).ok();
    let distance_m = true_traj.path_lengths_m().last().copied().unwrap_or(0.0);

    // Stage 3: labels (LiDAR poses in ISO axes; the LiDAR's lateral offset from the centreline).
    let cfg = |k| AckermannConfig {
        k,
        sensor_offset_right_m: vehicle_from_lidar.translation.x,
        ..AckermannConfig::default()
    };
    let mut rows = Vec::new();
    for (source, traj) in [("odometry", &est_traj), ("true poses", &true_traj)] {
        for k in [1, 2, 4, 8] {
            let labels = ackermann_labels(traj, AxisConvention::Iso8855, &vehicle, &cfg(k))?;
            let file = format!("labels/ackermann_k{k}_{}.csv", source.replace(' ', "_"));
            write_atomic(&out.join(file), labels_csv::to_csv(&labels).as_bytes())?;
            rows.push(score(&format!("Ackermann k={k} ({source})"), &labels, &recorded));
        }
        let pid = pid_labels(traj, AxisConvention::Iso8855, &vehicle, &PidConfig::default())?;
        write_atomic(
            &out.join(format!("labels/pid_{}.csv", source.replace(' ', "_"))),
            labels_csv::to_csv(&pid).as_bytes(),
        )?;
        rows.push(score(&format!("PID, TransFuser ({source})"), &pid, &recorded));
    }

    // Stage 4: report.
    let mut r = String::new();
    let _ = writeln!(
        r,
        "# ssil pipeline report (town {}, seed {}, {:.0} s)\n",
        args.town, args.seed, args.seconds
    );
    let _ = writeln!(
        r,
        "Stages run: simulate ({} frames, {distance_m:.0} m, expert RC {:.1} % DS {:.1} %, {sim_s:.1} s) → \
         odometry ({odom_s:.1} s) → labels → label report. Not yet run: training, open- and closed-loop \
         evaluation (see the issues).\n",
        run.frames, run.route_completion_pct, run.driving_score_pct
    );
    let _ = writeln!(r, "Recording: `{}`\n", run.bag.display());
    let _ = writeln!(
        r,
        "## Odometry (h1) against ground truth\n\n| metric | value |\n|---|---|"
    );
    let _ = writeln!(
        r,
        "| APE translation RMSE (SE(3)-aligned) | {:.3} m |",
        ape_se3.translation_m.rmse
    );
    let _ = writeln!(
        r,
        "| RPE translation per frame (RMSE) | {:.4} m |",
        rpe_1.translation_m.rmse
    );
    let _ = writeln!(
        r,
        "| RPE rotation per frame (RMSE) | {:.4} deg |",
        rpe_1.rotation_deg.rmse
    );
    let _ = writeln!(r, "| frames flagged degenerate | {degenerate} of {n} |");
    let _ = match &kitti {
        Some(k) => writeln!(
            r,
            "| KITTI segment error | {:.3} %, {:.5} deg/m |",
            k.translation_percent, k.rotation_deg_per_m
        ),
        None => writeln!(r, "| KITTI segment error | drive shorter than 100 m |"),
    };
    let _ = writeln!(
        r,
        "\n## Pseudo labels against the recorded (measured) steering-wheel angle\n"
    );
    let _ = writeln!(
        r,
        "cf. the paper's Tables III (k) and IV (predictor); vehicle {}.\n",
        vehicle.name
    );
    let _ = writeln!(
        r,
        "| predictor | valid / frames | MSE (rad²) | sign agreement (|δ_sw| > 0.05 rad) |\n|---|---|---|---|"
    );
    for row in &rows {
        let _ = writeln!(
            r,
            "| {} | {} / {} | {:.5} | {:.1} % |",
            row.name,
            row.valid,
            row.total,
            row.mse_steering_rad2,
            100.0 * row.sign_agreement
        );
    }
    write_atomic(&out.join("report.md"), r.as_bytes())?;
    #[allow(clippy::print_stdout)] // the pipeline's report is its output
    {
        print!("{r}");
        println!("\nwrote {}", out.join("report.md").display());
    }
    Ok(())
}
