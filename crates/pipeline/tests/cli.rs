//! The `ssil` binary as a user runs it: files in, files and exit codes out.
#![allow(missing_docs, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

struct TempDir(PathBuf);
impl TempDir {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("ssil-cli-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
    fn file(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }
}
impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn ssil(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ssil"))
        .args(args)
        .output()
        .unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// KITTI camera-frame poses (x right, y down, z forward) of a 25 m right turn, 1 m per frame,
/// starting 600 m from the origin with the camera looking along world +x.
fn kitti_right_turn(n: usize) -> String {
    let r = 25.0_f64;
    let mut out = String::new();
    for i in 0..n {
        let th = i as f64 / r; // heading change to the right
        // Camera looks along world +x at th = 0 and turns right (towards world +z... in camera
        // coordinates, right is +x_cam, forward +z_cam, so a right turn rotates about -y_cam).
        let (sn, cs) = th.sin_cos();
        // Position in the camera-0 world: forward = z, right = x.
        let (x, z) = (600.0 + r * (1.0 - cs), -300.0 + r * sn);
        // Rotation about the camera's y (down) axis by +th turns z towards +x: right.
        let rot = [[cs, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, cs]];
        out.push_str(&format!(
            "{} {} {} {x} {} {} {} 0 {} {} {} {z}\n",
            rot[0][0], rot[0][1], rot[0][2], rot[1][0], rot[1][1], rot[1][2], rot[2][0], rot[2][1], rot[2][2]
        ));
    }
    out
}

fn times(n: usize) -> String {
    (0..n).map(|i| format!("{:.6e}\n", i as f64 * 0.1)).collect()
}

#[test]
fn labels_a_kitti_right_turn_far_from_the_origin() {
    let dir = TempDir::new("turn");
    let poses = dir.file("poses.txt", &kitti_right_turn(12));
    let times = dir.file("times.txt", &times(12));
    let out = dir.0.join("labels.csv");
    let o = ssil(&[
        "label",
        "--poses",
        s(&poses),
        "--times",
        s(&times),
        "--frame",
        "kitti-cam",
        "--vehicle",
        "q7",
        "--k",
        "2",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(&out).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "frame,timestamp_s,curvature_per_m,wheel_angle_rad,steering_wheel_angle_rad,speed_mps,valid,reason"
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 12);
    assert_eq!(rows[1][6], "false");
    assert!(rows[1][7].starts_with("no predecessor"));
    let expected_delta = (2.994_f64 / 25.0).atan();
    for row in &rows[2..] {
        assert_eq!(row[6], "true");
        let kappa: f64 = row[2].parse().unwrap();
        let delta: f64 = row[3].parse().unwrap();
        let sw: f64 = row[4].parse().unwrap();
        let speed: f64 = row[5].parse().unwrap();
        assert!((kappa - 0.04).abs() < 1e-6, "{kappa}");
        assert!((delta - expected_delta).abs() < 1e-6);
        assert!((sw - 15.8 * expected_delta).abs() < 1e-5);
        assert!((speed - 10.0).abs() < 1e-4, "{speed}");
    }
    assert_eq!(rows[3][1], "0.300000000");
}

#[test]
fn tum_input_and_pid_method() {
    let dir = TempDir::new("tum");
    // Straight along ISO x at 5 m/s: quaternion identity.
    let text: String = (0..30)
        .map(|i| format!("{}.0 {} 0 0 0 0 0 1\n", 100 + i, 5 * i))
        .collect();
    let poses = dir.file("poses.tum", &text);
    let out = dir.0.join("pid.csv");
    let o = ssil(&[
        "label",
        "--poses",
        s(&poses),
        "--format",
        "tum",
        "--frame",
        "iso",
        "--vehicle",
        "zoe",
        "--method",
        "pid",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(&out).unwrap();
    let first: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(first[1], "100.000000000");
    assert_eq!(first[3], "0");
    assert_eq!(first[6], "true");
}

#[test]
fn bad_input_exits_1_naming_file_and_line() {
    let dir = TempDir::new("bad");
    let mut text = kitti_right_turn(3);
    text.push_str("1 0 0 0 0 1 0 0 0 0 1\n");
    let poses = dir.file("poses.txt", &text);
    let out = dir.0.join("labels.csv");
    let o = ssil(&[
        "label",
        "--poses",
        s(&poses),
        "--frame",
        "kitti-cam",
        "--vehicle",
        "q7",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!(
            "{}:4: a KITTI pose needs 12 numbers, found 11",
            poses.display()
        )),
        "{err}"
    );
    assert!(!out.exists(), "no output on failure");

    let good = dir.file("good.txt", &kitti_right_turn(3));
    let short_times = dir.file("times.txt", &times(2));
    let o = ssil(&[
        "label",
        "--poses",
        s(&good),
        "--times",
        s(&short_times),
        "--frame",
        "kitti-cam",
        "--vehicle",
        "q7",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("2 times for 3 poses"));

    let o = ssil(&[
        "label",
        "--poses",
        s(&good),
        "--frame",
        "iso",
        "--vehicle",
        "custom",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--wheelbase-m"));

    let missing = dir.0.join("nope.txt");
    let o = ssil(&[
        "label",
        "--poses",
        s(&missing),
        "--frame",
        "iso",
        "--vehicle",
        "q7",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("nope.txt: cannot read"));
}

#[test]
fn pipeline_writes_its_report() {
    let dir = TempDir::new("pipeline");
    let o = ssil(&["pipeline", "--out-dir", s(&dir.0), "--seconds", "3"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = std::fs::read_to_string(dir.0.join("report.md")).unwrap();
    assert!(report.contains("Ackermann k=1 (odometry)"), "{report}");
    assert!(dir.0.join("labels/ackermann_k8_odometry.csv").exists());
    assert!(dir.0.join("odometry/ground_truth.tum").exists());
    // The run was recorded as MCAP and reads back with the expected streams.
    let bag = dir.0.join("runs/town01-s1-r0.mcap");
    let o = ssil(&["inspect", s(&bag)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["topics"]["/lidar/points"]["messages"], 30);
    assert_eq!(v["topics"]["/expert/steering"]["messages"], 30);
    assert_eq!(
        v["topics"]["/lidar/points"]["schema"],
        "sensor_msgs/msg/PointCloud2"
    );
    // The same bag through `ssil odometry --dataset mcap`: one pose per sweep, with stats.
    let poses = dir.0.join("odom.txt");
    let stats = dir.0.join("stats.json");
    let o = ssil(&[
        "odometry",
        "--dataset",
        "mcap",
        "--root",
        s(&bag),
        "--out",
        s(&poses),
        "--stats",
        s(&stats),
        "--format",
        "tum",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(&poses).unwrap().lines().count(), 30);
    let stats: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(stats["frames"].as_array().map(Vec::len), Some(30));
    let o = ssil(&[
        "odometry",
        "--dataset",
        "mcap",
        "--root",
        s(&bag),
        "--scene",
        "7",
        "--out",
        s(&poses),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no scene `7`"));
}

#[test]
fn simulate_rejects_unknown_towns() {
    let dir = TempDir::new("simulate");
    let o = ssil(&["simulate", "--town", "atlantis", "--out", s(&dir.0)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("neither a built-in town"));
}
