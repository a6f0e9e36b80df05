//! Checks the reader against real MCAP files with known contents (the `mcap/` folder of the
//! project's real-data set; see its README). Not a test: CI machines may not have the files.
//!
//! ```text
//! cargo run -p dataset-mcap --example realdata -- ../shared/data/mcap
//! ```
//!
//! Exits non-zero, naming the file and the count, on any mismatch.

#![allow(clippy::print_stdout, reason = "an example reports what it checked")]

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use dataset::DrivingDataset;
use dataset_mcap::{BagSummary, McapDataset, ReadError, ReaderConfig, Reference, Topics};

type Check = Result<(), String>;
type CheckFn = fn(&Path) -> Check;

fn expect_eq<T: PartialEq + std::fmt::Debug>(what: &str, found: T, expected: T) -> Check {
    if found == expected {
        println!("  ok   {what}: {found:?}");
        Ok(())
    } else {
        Err(format!("{what}: found {found:?}, expected {expected:?}"))
    }
}

fn summary(path: &Path) -> Result<BagSummary, String> {
    BagSummary::read(path).map_err(|e| e.to_string())
}

fn ros1_pair(dir: &Path) -> Check {
    let mut ranges = Vec::new();
    for name in ["compressed.mcap", "uncompressed.mcap"] {
        let s = summary(&dir.join(name))?;
        println!("{name}: profile {:?}, {} chunks", s.profile, s.chunks);
        expect_eq(&format!("{name} /diagnostics"), s.count("/diagnostics"), 52)?;
        expect_eq(&format!("{name} /tf"), s.count("/tf"), 774)?;
        expect_eq(&format!("{name} total"), s.total_messages(), 826)?;
        ranges.push(
            s.topics
                .iter()
                .map(|t| (t.topic.clone(), t.log_time_range))
                .collect::<Vec<_>>(),
        );
    }
    expect_eq(
        "compressed and uncompressed have the same topics and time ranges",
        ranges[0] == ranges[1],
        true,
    )
}

fn padding(dir: &Path) -> Check {
    let s = summary(&dir.join("zstd_chunk_with_padding.mcap"))?;
    println!("zstd_chunk_with_padding.mcap: {} chunks", s.chunks);
    expect_eq("zstd_chunk_with_padding.mcap messages", s.total_messages(), 12)
}

fn not_closed(dir: &Path) -> Check {
    let path = dir.join("chunk_not_closed.mcap");
    match BagSummary::read(&path) {
        Err(e @ ReadError::Truncated { .. }) => {
            println!("  ok   chunk_not_closed.mcap: {e}");
        }
        Err(e) => return Err(format!("chunk_not_closed.mcap: wrong error: {e}")),
        Ok(_) => return Err("chunk_not_closed.mcap: read without error".into()),
    }
    match McapDataset::open(&path, ReaderConfig::ssil()) {
        Err(e @ ReadError::Truncated { .. }) => {
            println!("  ok   chunk_not_closed.mcap as a dataset: {e}");
            Ok(())
        }
        Err(e) => Err(format!("chunk_not_closed.mcap as a dataset: wrong error: {e}")),
        Ok(_) => Err("chunk_not_closed.mcap: opened as a dataset".into()),
    }
}

fn nav2(dir: &Path) -> Check {
    let path = dir.join("nav2_turtlebot.mcap");
    let s = summary(&path)?;
    expect_eq("nav2 profile", s.profile.as_str(), "ros2")?;
    for (topic, count, ty) in [
        ("/odom", 2639, "nav_msgs/msg/Odometry"),
        ("/tf", 5422, "tf2_msgs/msg/TFMessage"),
        ("/tf_static", 1, "tf2_msgs/msg/TFMessage"),
        ("/amcl_pose", 135, "geometry_msgs/msg/PoseWithCovarianceStamped"),
    ] {
        let t = s.topic(topic).ok_or(format!("nav2: no topic {topic}"))?;
        expect_eq(
            &format!("nav2 {topic}"),
            (t.message_count, t.schema_name.as_str()),
            (count, ty),
        )?;
    }

    // /odom as frames: every message decodes, stamps strictly increase.
    let ds = McapDataset::open(&path, ReaderConfig::odometry("/odom")).map_err(|e| e.to_string())?;
    let scene = &ds.scenes()[0];
    expect_eq("nav2 /odom frames", scene.frames, 2639)?;
    expect_eq(
        "nav2 /odom warnings",
        scene.warnings.clone(),
        Vec::<String>::new(),
    )?;
    let mut previous = None;
    let mut distance_m = 0.0;
    let mut last_xy: Option<(f64, f64)> = None;
    for i in 0..scene.frames {
        let f = ds.frame(0, i).map_err(|e| e.to_string())?;
        if previous.is_some_and(|p| f.timestamp <= p) {
            return Err(format!(
                "nav2 /odom frame {i}: stamp {} not increasing",
                f.timestamp
            ));
        }
        previous = Some(f.timestamp);
        let pose = f.world_from_vehicle.ok_or(format!("nav2 frame {i}: no pose"))?;
        if f.speed_mps.is_none() {
            return Err(format!("nav2 frame {i}: no speed"));
        }
        let (x, y) = (pose.translation.x, pose.translation.y);
        if let Some((px, py)) = last_xy {
            distance_m += ((x - px).powi(2) + (y - py).powi(2)).sqrt();
        }
        last_xy = Some((x, y));
    }
    println!(
        "  ok   nav2 /odom: all {} frames decode, stamps increase, path {distance_m:.2} m",
        scene.frames
    );

    // /amcl_pose (PoseWithCovarianceStamped) as ground truth.
    let mut topics = Topics::none();
    topics.ground_truth = Some("/amcl_pose".into());
    let config = ReaderConfig {
        topics,
        reference: Reference::GroundTruth,
        ..ReaderConfig::ssil()
    };
    let ds = McapDataset::open(&path, config).map_err(|e| e.to_string())?;
    expect_eq("nav2 /amcl_pose frames", ds.scenes()[0].frames, 135)?;
    for i in 0..ds.scenes()[0].frames {
        let f = ds.frame(0, i).map_err(|e| e.to_string())?;
        if f.world_from_vehicle.is_none() {
            return Err(format!("nav2 /amcl_pose frame {i}: no pose"));
        }
    }
    println!("  ok   nav2 /amcl_pose: all frames decode");

    // /tf odom → base_link as ground truth: the same poses as /odom.
    let odom = McapDataset::open(&path, ReaderConfig::odometry("/odom")).map_err(|e| e.to_string())?;
    let mut topics = Topics::none();
    topics.ground_truth = Some("/tf".into());
    topics.tf_static = Some("/tf_static".into());
    let config = ReaderConfig {
        topics,
        reference: Reference::GroundTruth,
        world_frame: "odom".into(),
        ..ReaderConfig::ssil()
    };
    let tf = McapDataset::open(&path, config).map_err(|e| e.to_string())?;
    expect_eq("nav2 /tf odom->base_link frames", tf.scenes()[0].frames, 2639)?;
    let mut worst = 0.0f64;
    for i in 0..2639 {
        let (a, b) = (
            odom.frame(0, i).map_err(|e| e.to_string())?,
            tf.frame(0, i).map_err(|e| e.to_string())?,
        );
        if a.timestamp != b.timestamp {
            return Err(format!(
                "nav2 frame {i}: /tf stamp {} vs /odom {}",
                b.timestamp, a.timestamp
            ));
        }
        let (Some(pa), Some(pb)) = (a.world_from_vehicle, b.world_from_vehicle) else {
            return Err(format!("nav2 frame {i}: missing pose"));
        };
        worst = worst.max((pa.to_homogeneous() - pb.to_homogeneous()).abs().max());
    }
    expect_eq(
        "nav2 /tf poses equal /odom poses (max difference < 1e-9)",
        worst < 1e-9,
        true,
    )?;

    // A static chain: base_link -> shell_link -> rplidar_link.
    let lidar = tf
        .static_transform(0, "base_link", "rplidar_link")
        .ok_or("nav2: no static chain base_link -> rplidar_link")?;
    let t = lidar.translation.vector;
    let q = lidar.rotation;
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let found = [t.x, t.y, t.z, q.i, q.j, q.k, q.w];
    // shell_link at z 0.0942; rplidar_link at (-0.04, 0, 0.098715) in it, yawed 90°.
    let expected = [-0.04, 0.0, 0.0942 + 0.098715, 0.0, 0.0, h, h];
    let close = found.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-9);
    expect_eq(
        &format!("nav2 static chain base_link -> shell_link -> rplidar_link = {found:.6?}"),
        close,
        true,
    )?;
    Ok(())
}

fn main() -> ExitCode {
    let dir = std::env::args_os()
        .nth(1)
        .map_or_else(|| PathBuf::from("../shared/data/mcap"), PathBuf::from);
    let checks: [(&str, CheckFn); 4] = [
        ("compressed / uncompressed", ros1_pair),
        ("chunk padding", padding),
        ("chunk not closed", not_closed),
        ("nav2 turtlebot", nav2),
    ];
    let mut failed = 0;
    for (name, check) in checks {
        println!("[{name}]");
        if let Err(e) = check(&dir) {
            println!("  FAIL {e}");
            failed += 1;
        }
    }
    if failed > 0 {
        println!("realdata mcap: {failed} check(s) failed in {}", dir.display());
        ExitCode::FAILURE
    } else {
        println!("realdata mcap: all checks passed in {}", dir.display());
        ExitCode::SUCCESS
    }
}
