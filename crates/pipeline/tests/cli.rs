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

/// What a run printed on stderr.
fn err(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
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
fn forward_estimator_with_a_lag_labels_the_motion_ahead_and_needs_times() {
    let dir = TempDir::new("forward");
    let poses = dir.file("poses.txt", &kitti_right_turn(12));
    let times = dir.file("times.txt", &times(12));
    let out = dir.0.join("fwd.csv");
    let args = |extra: &[&str]| {
        let mut a = vec![
            "label",
            "--poses",
            s(&poses),
            "--frame",
            "kitti-cam",
            "--vehicle",
            "q7",
            "--estimator",
            "forward",
            "--out",
            s(&out),
        ];
        a.extend_from_slice(extra);
        a.into_iter().map(str::to_owned).collect::<Vec<_>>()
    };
    let run = |a: Vec<String>| ssil(&a.iter().map(String::as_str).collect::<Vec<_>>());
    // A lag needs times: a clear error, no file.
    let o = run(args(&["--lag-s", "0.2"]));
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("needs a trajectory with times"));
    assert!(!out.exists());
    // With times: frames 0-8 look 0.2 s (2 frames) and 1 frame ahead; the last three have no successor.
    let o = run(args(&["--lag-s", "0.2", "--times", s(&times)]));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(&out).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 12);
    for row in &rows[..9] {
        assert_eq!(row[6], "true", "{row:?}");
        let kappa: f64 = row[2].parse().unwrap();
        assert!((kappa - 0.04).abs() < 1e-6, "{kappa}");
    }
    for row in &rows[9..] {
        assert_eq!(row[6], "false");
        assert!(row[7].starts_with("no successor"), "{row:?}");
    }
    // The PID baseline refuses both options.
    let o = ssil(&[
        "label",
        "--poses",
        s(&poses),
        "--frame",
        "kitti-cam",
        "--vehicle",
        "q7",
        "--method",
        "pid",
        "--estimator",
        "centred",
        "--out",
        s(&out),
    ]);
    assert_eq!(o.status.code(), Some(1));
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

/// A smoke run small enough for a debug build: 5 s of driving, two short epochs.
const TINY: &str = "[simulate]\nseconds_per_route = 5.0\ntest_seconds = 2.0\n\
[train]\nepochs = 2\nbatch_size = 8\ncheckpoint_every_steps = 1\n\
[closed_loop]\nroute_length_m = [40.0, 100.0]\nweathers = [\"clear_noon\"]\ntraining_town_diagnostic = false\n";

fn pipeline_run(dir: &TempDir, out: &str, extra: &[&str]) -> Output {
    let config = dir.file("tiny.toml", TINY);
    let out = dir.0.join(out);
    let mut args = vec![
        "pipeline",
        "--preset",
        "smoke",
        "--config",
        s(&config),
        "--out-dir",
        s(&out),
    ];
    args.extend_from_slice(extra);
    ssil(&args)
}

#[test]
fn pipeline_runs_every_stage_caches_them_and_resumes_an_interrupted_training() {
    let dir = TempDir::new("pipeline");

    // Interrupted after 3 training steps: exit 1, the checkpoint kept.
    let o = pipeline_run(&dir, "run", &["--interrupt-after-steps", "3"]);
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(
        err(&o).contains("interrupted at step 3") && err(&o).contains("resumes"),
        "{}",
        err(&o)
    );
    let ckpt = dir
        .0
        .join("run/train/pilotnet-caca-sil/checkpoints/last.safetensors");
    assert!(ckpt.is_file());

    // Rerun: finished stages are reused, training resumes from step 3.
    let o = pipeline_run(&dir, "run", &[]);
    assert!(o.status.success(), "{}", err(&o));
    let e = err(&o);
    for stage in [
        "simulate/town01",
        "simulate/town10",
        "labels/town01-s1-r0",
        "frames/town01-s1-r0",
    ] {
        assert!(
            e.contains(&format!(
                "[cached] {stage} (ssil {}, code ",
                env!("CARGO_PKG_VERSION")
            )),
            "{stage} redone, or its code not named:\n{e}"
        );
    }
    assert!(e.contains("resumed from step 3"), "{e}");
    assert!(e.contains("[  done] train/pilotnet-caca-ssil-k1:"), "{e}");

    // A third run does nothing new.
    let o = pipeline_run(&dir, "run", &[]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(!err(&o).contains("[  done]"), "{}", err(&o));

    // A stage made by other code (here: another driving-sim) is redone, and says why; its
    // outputs come out byte-identical, so the stages reading them stay cached.
    let manifest = dir.0.join("run/simulate/town01/stage.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
    m["key"] = "from-older-code".into();
    m["parts"]["code"]["crates/driving-sim"] = "0".repeat(64).into();
    std::fs::write(&manifest, m.to_string()).unwrap();
    let o = pipeline_run(&dir, "run", &[]);
    assert!(o.status.success(), "{}", err(&o));
    let e_code = err(&o);
    assert!(
        e_code.contains("[  redo] simulate/town01: code changed (crates/driving-sim)"),
        "{e_code}"
    );
    assert!(e_code.contains("[cached] labels/town01-s1-r0 "), "{e_code}");

    // --dry-run --rebuild train runs nothing and lists the trainings and what reads them.
    let o = pipeline_run(
        &dir,
        "run",
        &["--dry-run", "--rebuild", "train/pilotnet-caca-sil"],
    );
    assert!(o.status.success(), "{}", err(&o));
    let e_dry = err(&o);
    assert!(
        !e_dry.contains("[  done]") && !e_dry.contains("[  redo]"),
        "{e_dry}"
    );
    for line in [
        "[ stale] train/pilotnet-caca-sil: forced by --rebuild",
        "[ stale] open-loop/pilotnet-caca-sil: an upstream stage will be redone",
        "[ stale] closed-loop/pilotnet-caca-sil: an upstream stage will be redone",
        "[cached] train/pilotnet-caca-ssil-k1 ",
    ] {
        assert!(e_dry.contains(line), "{line}:\n{e_dry}");
    }
    let o = pipeline_run(&dir, "run", &["--rebuild", "tarin"]);
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(err(&o).contains("--rebuild tarin: not a stage"), "{}", err(&o));

    // An uninterrupted run from scratch gives byte-identical weights: resume is exact and
    // everything is deterministic by seed.
    let o = pipeline_run(&dir, "fresh", &[]);
    assert!(o.status.success(), "{}", err(&o));
    for model in ["pilotnet-caca-sil", "pilotnet-caca-ssil-k1"] {
        let a = std::fs::read(dir.0.join(format!("run/train/{model}/model.safetensors"))).unwrap();
        let b = std::fs::read(dir.0.join(format!("fresh/train/{model}/model.safetensors"))).unwrap();
        assert!(
            a == b,
            "{model}: resumed weights differ from an uninterrupted run's"
        );
    }

    // A run directory moved elsewhere is still a cache: every stage is found there.
    std::fs::rename(dir.0.join("fresh"), dir.0.join("moved")).unwrap();
    let o = pipeline_run(&dir, "moved", &["--dry-run"]);
    assert!(o.status.success(), "{}", err(&o));
    let e_moved = err(&o);
    assert!(
        e_moved.contains("[cached] simulate/town01 ") && !e_moved.contains("[ stale]"),
        "{e_moved}"
    );

    // The report: the paper's tables, JSON with every model, the plots as PNG.
    let out = dir.0.join("run");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "Table I",
        "Table II",
        "Table III",
        "Table IV",
        "Table V",
        "0.0174 / 0.0157",
        "ackermann_k2",
        "The estimators of `ssil label --estimator`",
        "| forward | 2 |",
        "chord m/step",
    ] {
        assert!(report.contains(needle), "{needle} missing:\n{report}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["models"].as_array().map(Vec::len), Some(2));
    // Every estimator × k (1, 2) × lag (0, 0.1, 0.2 s), each on the drive's frames.
    let drive = &json["labels"][0][1];
    let scores = drive["estimator_scores"].as_array().expect("estimator scores");
    assert_eq!(scores.len(), 3 * 2 * 3);
    assert!(
        scores
            .iter()
            .all(|s| s["valid"].as_u64().unwrap() > 0 && s["mse_rad2"].as_f64().unwrap() >= 0.0)
    );
    assert!(drive["odometry"]["label_wheel_deg"].as_f64().is_some());
    // Table V ran: SIL on the small Zoe set against the SSIL features with a new head.
    assert!(report.contains("vehicle `zoe`"), "{report}");
    assert!(json["feature_learning"]["ssil_features_new_head"][2]["route_completion_pct"].is_f64());
    assert!(
        e.contains("train/fl-pilotnet-caca-ssil-k1-features-new-head:"),
        "{e}"
    );
    let mse = json["models"][0]["open_loop"]["mse_rad2"].as_f64().unwrap();
    assert!(mse.is_finite() && mse >= 0.0);
    for plot in [
        "trajectories",
        "steering",
        "training",
        "closed-loop-expert",
        "closed-loop-pilotnet-caca-sil",
    ] {
        let png = std::fs::read(out.join(format!("plots/{plot}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{plot}");
    }
    // One closed-loop drive recorded as MCAP for Foxglove.
    assert!(out.join("closed-loop/pilotnet-caca-ssil-k1/drive.mcap").is_file());

    // A trained model drives on its own through `ssil drive` (its policy.json gives the scale).
    let drive = dir.0.join("drive");
    let model = out.join("train/pilotnet-caca-sil/model.safetensors");
    let o = ssil(&[
        "drive",
        "--model",
        s(&model),
        "--routes",
        "1",
        "--route-length-m",
        "40,100",
        "--record",
        "--out",
        s(&drive),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let scores: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(drive.join("scores.json")).unwrap()).unwrap();
    assert_eq!(scores["routes"].as_array().map(Vec::len), Some(1));
    assert!(scores["driving_score_pct"].as_f64().unwrap() >= 0.0);
    assert!(drive.join("drive.mcap").is_file());
    let lone = dir.0.join("lone.safetensors");
    std::fs::copy(&model, &lone).unwrap();
    let o = ssil(&["drive", "--model", s(&lone), "--out", s(&drive)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("--target-scale"), "{}", err(&o));

    // A bad override names the file and the key.
    let bad = dir.file("bad.toml", "[train]\nepoch = 3\n");
    let o = ssil(&[
        "pipeline",
        "--preset",
        "smoke",
        "--config",
        s(&bad),
        "--out-dir",
        s(&dir.0.join("bad")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        err(&o).contains("bad.toml") && err(&o).contains("epoch"),
        "{}",
        err(&o)
    );

    // The training recording is a ROS 2 bag with the expected streams (5 s at 10 Hz).
    let bag = out.join("simulate/town01/town01-s1-r0.mcap");
    let o = ssil(&["inspect", s(&bag)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["topics"]["/lidar/points"]["messages"], 50);
    assert_eq!(v["topics"]["/expert/steering"]["messages"], 50);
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
    assert_eq!(std::fs::read_to_string(&poses).unwrap().lines().count(), 50);
    let stats: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(stats["frames"].as_array().map(Vec::len), Some(50));
    // Every 5th sweep (10 Hz to 2 Hz keyframes), with the ground truth of those sweeps and
    // their points for a peer: 10 of each, 0.5 s apart, the truth starting at the identity.
    let (keyframes, truth, scans) = (
        dir.0.join("keyframes.txt"),
        dir.0.join("truth.txt"),
        dir.0.join("scans"),
    );
    let o = ssil(&[
        "odometry",
        "--dataset",
        "mcap",
        "--root",
        s(&bag),
        "--out",
        s(&keyframes),
        "--format",
        "tum",
        "--every",
        "5",
        "--truth-out",
        s(&truth),
        "--scans-out",
        s(&scans),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stamps: Vec<f64> = std::fs::read_to_string(&keyframes)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(stamps.len(), 10);
    assert!(
        stamps.windows(2).all(|w| ((w[1] - w[0]) - 0.5).abs() < 1e-6),
        "{stamps:?}"
    );
    let truth = std::fs::read_to_string(&truth).unwrap();
    assert_eq!(truth.lines().count(), 10);
    let first: Vec<f64> = truth
        .lines()
        .next()
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    // In the format of --out (TUM here): the keyframes' times, the identity first.
    let identity = [stamps[0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    assert!(
        first.len() == 8 && first.iter().zip(identity).all(|(a, b)| (a - b).abs() < 1e-9),
        "{first:?}"
    );
    let bins: Vec<_> = std::fs::read_dir(&scans)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(bins.len(), 10);
    assert!(bins.iter().all(|b| {
        let n = std::fs::metadata(b).unwrap().len();
        n > 0 && n % 16 == 0
    }));
    let o = ssil(&[
        "odometry",
        "--dataset",
        "mcap",
        "--root",
        s(&bag),
        "--out",
        s(&keyframes),
        "--every",
        "0",
    ]);
    assert_eq!(o.status.code(), Some(2), "--every 0 is a usage error");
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
    // `--dataset synthetic`: the folder `ssil simulate` wrote, read as its bags, gives the same
    // poses as the bag itself.
    let poses_dir = dir.0.join("odom-dir.txt");
    let o = ssil(&[
        "odometry",
        "--dataset",
        "synthetic",
        "--root",
        s(&out.join("simulate/town01")),
        "--out",
        s(&poses_dir),
        "--format",
        "tum",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read_to_string(&poses_dir).unwrap(),
        std::fs::read_to_string(&poses).unwrap()
    );
}

/// The reader settings parse on every command that reads data, and a missing nuScenes root is
/// an error naming it (the frame selection itself is tested in `dataset-nuscenes`).
#[test]
fn reader_settings_parse_and_a_missing_root_is_named() {
    let dir = TempDir::new("reader-settings");
    let root = dir.0.join("no-nuscenes-here");
    for cmd in ["odometry", "label", "compare-steering", "inspect"] {
        let with_frames = |frames| {
            let mut args = vec![cmd, "--dataset", "nuscenes", "--root", s(&root)];
            args.extend(["--nuscenes-frames", frames]);
            args
        };
        let mut args = with_frames("sweeps");
        if cmd != "inspect" {
            args.extend(["--out", s(&dir.0)]);
        }
        if cmd == "label" || cmd == "compare-steering" {
            args.extend(["--vehicle", "zoe"]);
        }
        let o = ssil(&args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{cmd}: {e}");
        assert!(e.contains("no-nuscenes-here"), "{cmd}: {e}");
        let o = ssil(&with_frames("all"));
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd}: {e}");
    }
}

#[test]
fn simulate_rejects_unknown_towns() {
    let dir = TempDir::new("simulate");
    let o = ssil(&["simulate", "--town", "atlantis", "--out", s(&dir.0)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("neither a built-in town"));
}

#[test]
fn pipeline_trains_and_tests_on_recorded_bags_without_a_closed_loop() {
    let dir = TempDir::new("pipeline-mcap");
    // Two recorded drives as a folder of ROS 2 bags: the first trains, the last is the test scene.
    let bags = dir.0.join("bags");
    let o = ssil(&[
        "simulate",
        "--town",
        "town02",
        "--routes",
        "2",
        "--minutes",
        "0.08",
        "--lidar-beams",
        "16",
        "--lidar-columns",
        "512",
        "--out",
        s(&bags),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let config = dir.file("tiny.toml", TINY);
    let out = dir.0.join("run");
    let o = ssil(&[
        "pipeline",
        "--preset",
        "smoke",
        "--config",
        s(&config),
        "--dataset",
        "mcap",
        "--root",
        s(&bags),
        "--out-dir",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let e = err(&o);
    assert!(
        e.contains("labels/town02-s1-r0:") && !e.contains("labels/town02-s1-r1:"),
        "{e}"
    );
    assert!(
        e.contains("frames/town02-s1-r1:"),
        "the last bag is the test scene: {e}"
    );
    assert!(
        !e.contains("closed-loop/"),
        "no closed loop on recorded data: {e}"
    );
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("No closed loop on recorded data"), "{report}");
    assert!(report.contains("Mcap at"), "{report}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(
        json["models"][1]["open_loop"]["mse_rad2"]
            .as_f64()
            .unwrap()
            .is_finite()
    );
    assert!(json["expert"].is_null());
    // Naming a test scene that is not there is an error that says what to set.
    let bad = dir.file("bad.toml", &format!("{TINY}[data]\ntest_scenes = [\"nope\"]\n"));
    let o = ssil(&[
        "pipeline",
        "--preset",
        "smoke",
        "--config",
        s(&bad),
        "--dataset",
        "mcap",
        "--root",
        s(&bags),
        "--out-dir",
        s(&dir.0.join("bad")),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("data.test_scenes"), "{}", err(&o));

    // `ssil label --dataset`: a scene of the bags labelled through odometry and through the
    // recorded ground truth; both give one row per sweep and nearly the same angles.
    let label = |from: &str, out: &Path| {
        ssil(&[
            "label",
            "--dataset",
            "mcap",
            "--root",
            s(&bags),
            "--scene",
            "0",
            "--poses-from",
            from,
            "--vehicle",
            "q7",
            "--out",
            s(out),
        ])
    };
    let (by_odometry, by_truth) = (dir.0.join("odometry.csv"), dir.0.join("truth.csv"));
    for (from, out) in [("odometry", &by_odometry), ("truth", &by_truth)] {
        let o = label(from, out);
        assert!(o.status.success(), "{from}: {}", err(&o));
    }
    let rows = |p: &Path| -> Vec<Vec<String>> {
        std::fs::read_to_string(p)
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_owned).collect())
            .collect()
    };
    let (a, b) = (rows(&by_odometry), rows(&by_truth));
    assert!(std::fs::read_to_string(&by_truth).unwrap().starts_with(
        "frame,timestamp_s,curvature_per_m,wheel_angle_rad,steering_wheel_angle_rad,speed_mps,valid,reason\n"
    ));
    assert_eq!(a.len(), b.len());
    assert!(a.len() >= 40, "{} frames", a.len());
    let sw = |r: &Vec<String>| r[4].parse::<f64>().ok();
    let diffs: Vec<f64> = a
        .iter()
        .zip(&b)
        .filter_map(|(x, y)| Some((sw(x)? - sw(y)?).abs()))
        .collect();
    // the drive starts from standstill: only its first second is stationary (or has no
    // predecessor), in both files
    for r in a.iter().chain(&b).filter(|r| r[6] == "false") {
        let frame: usize = r[0].parse().unwrap();
        assert!(
            frame < 10 && (r[7].starts_with("stationary") || r[7].starts_with("no predecessor")),
            "{r:?}"
        );
    }
    assert!(
        diffs.len() + 10 >= a.len(),
        "valid in both: {} of {}",
        diffs.len(),
        a.len()
    );
    let mut sorted = diffs.clone();
    sorted.sort_by(f64::total_cmp);
    assert!(
        sorted[sorted.len() / 2] < 0.05,
        "median |odometry − truth| {} rad",
        sorted[sorted.len() / 2]
    );
    // `ssil inspect --dataset`: both bags as scenes, and what three frames of one carry
    let o = ssil(&["inspect", "--dataset", "mcap", "--root", s(&bags), "--scene", "1"]);
    assert!(o.status.success(), "{}", err(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["scenes"].as_array().map(Vec::len), Some(2));
    assert_eq!(v["scenes"][1]["frames"].as_u64(), Some(b.len() as u64));
    let probed = v["scene"]["probed_frames"].as_array().unwrap();
    assert_eq!(probed.len(), 3);
    for f in probed {
        assert!(f["lidar"]["points"].as_u64().unwrap() > 1000, "{f}");
        assert_eq!(f["lidar"]["ring"], true);
        assert!(f["camera"]["width"].as_u64().unwrap() > 0, "{f}");
        assert!(f["steering_wheel_angle_rad"].is_f64(), "{f}");
        assert_eq!(f["world_from_vehicle"], true);
    }
    // `--mcap KEY=VALUE` picks a bag's topics: without the camera stream, no frame has one
    let o = ssil(&[
        "inspect",
        "--dataset",
        "mcap",
        "--root",
        s(&bags),
        "--scene",
        "0",
        "--mcap",
        "camera=",
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let probed = v["scene"]["probed_frames"].as_array().unwrap();
    assert!(
        probed
            .iter()
            .all(|f| f["camera"].is_null() && f["lidar"]["points"].as_u64() > Some(1000))
    );
    let o = ssil(&[
        "inspect",
        "--dataset",
        "mcap",
        "--root",
        s(&bags),
        "--mcap",
        "lidar=/velodyne_points",
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        v["scenes"][0]["warnings"]
            .to_string()
            .contains("/velodyne_points"),
        "{v}"
    );
    let o = ssil(&[
        "inspect",
        "--dataset",
        "mcap",
        "--root",
        s(&bags),
        "--mcap",
        "lidr=/x",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("unknown key `lidr`"), "{}", err(&o));
    let o = ssil(&["inspect", "--dataset", "kitti", "--root", s(&bags)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("ssil inspect FILE"), "{}", err(&o));
    let o = ssil(&["inspect", s(&by_truth), "--dataset", "mcap", "--root", s(&bags)]);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
    // a sequence without scenes, both sources at once, a missing root: errors that say what to do
    let o = ssil(&[
        "label",
        "--dataset",
        "kitti",
        "--root",
        s(&bags),
        "--vehicle",
        "q7",
        "--out",
        s(&by_truth),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("--poses"), "{}", err(&o));
    let o = ssil(&[
        "label",
        "--dataset",
        "mcap",
        "--root",
        s(&bags),
        "--poses",
        s(&by_truth),
        "--vehicle",
        "q7",
        "--out",
        s(&by_truth),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
    let o = ssil(&[
        "label",
        "--dataset",
        "mcap",
        "--vehicle",
        "q7",
        "--out",
        s(&by_truth),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", err(&o));
}

/// Every stage below `dir`: name → (key, outputs as `path=blake3`, sorted).
fn stage_manifests(dir: &Path) -> std::collections::BTreeMap<String, (String, Vec<String>)> {
    let mut found = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "stage.json") {
                let v: serde_json::Value =
                    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
                let mut outputs: Vec<String> = v["outputs"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|o| {
                        format!(
                            "{}={}",
                            o["path"].as_str().unwrap(),
                            o["blake3"].as_str().unwrap()
                        )
                    })
                    .collect();
                outputs.sort();
                found.insert(
                    v["stage"].as_str().unwrap().to_owned(),
                    (v["key"].as_str().unwrap().to_owned(), outputs),
                );
            }
        }
    }
    found
}

/// The `[  done]` stages of a run's stderr.
fn done_stages(stderr: &str) -> std::collections::BTreeSet<String> {
    stderr
        .lines()
        .filter_map(|l| l.split("[  done] ").nth(1))
        .filter_map(|rest| rest.split(':').next())
        .map(str::to_owned)
        .collect()
}

#[test]
fn shards_split_the_data_stages_disjointly_and_gather_into_the_single_run() {
    let dir = TempDir::new("shards");
    // Two training towns and the test town: three work items, one per shard of 3.
    let config = dir.file(
        "shards.toml",
        "[simulate]\ntrain_towns = [\"town01\", \"town02\"]\nseconds_per_route = 4.0\ntest_seconds = 2.0\n\
         [train]\nepochs = 1\nbatch_size = 8\n\
         [closed_loop]\nroute_length_m = [40.0, 100.0]\nweathers = [\"clear_noon\"]\ntraining_town_diagnostic = false\n",
    );
    let cmd = |out: &str, shard: &str| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_ssil"));
        c.args([
            "pipeline",
            "--preset",
            "smoke",
            "--config",
            s(&config),
            "--out-dir",
        ])
        .arg(dir.0.join(out))
        .args(["--shard", shard]);
        c
    };

    // The whole data set in one process (shard 0 of 1).
    let single = cmd("single", "0/1").output().unwrap();
    assert!(single.status.success(), "{}", err(&single));
    let all = done_stages(&err(&single));
    for stage in [
        "simulate/town01",
        "simulate/town02",
        "simulate/town10",
        "labels/town02-s1-r0",
        "frames/town10-s1-r0",
    ] {
        assert!(all.contains(stage), "{stage} not run:\n{}", err(&single));
    }
    assert!(
        !all.iter().any(|s| s.starts_with("train/")),
        "a shard trained: {all:?}"
    );

    // Shard 1 is killed inside its first stage, then rerun while shards 0 and 2 (shard 0
    // twice, racing for the same stages) run at once.
    let mut victim = cmd("sharded", "1/3")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let lock = dir.0.join("sharded/simulate/town02.lock");
    let t0 = std::time::Instant::now();
    while !lock.exists() && t0.elapsed() < std::time::Duration::from_secs(120) {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(300));
    victim.kill().unwrap();
    victim.wait().unwrap();
    let spawn = |shard: &str| {
        cmd("sharded", shard)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let running: Vec<_> = ["0/3", "0/3", "1/3", "2/3"].into_iter().map(spawn).collect();
    let outputs: Vec<Output> = running
        .into_iter()
        .map(|c| c.wait_with_output().unwrap())
        .collect();
    for o in &outputs {
        assert!(o.status.success(), "{}", err(o));
        assert!(err(o).contains("its data stages are done"), "{}", err(o));
    }
    // Disjoint: no stage was computed by two processes (the racing twin reused or waited);
    // together they did every stage of the single run.
    let mut union = std::collections::BTreeSet::new();
    for o in &outputs {
        for stage in done_stages(&err(o)) {
            assert!(union.insert(stage.clone()), "{stage} computed twice");
        }
    }
    assert!(union.is_subset(&all), "{union:?} vs {all:?}");
    // Byte for byte: the same stages, keys and output hashes as the single process's.
    assert_eq!(
        stage_manifests(&dir.0.join("sharded")),
        stage_manifests(&dir.0.join("single"))
    );

    // A shard of another count, or of other settings, is refused, naming the plan.
    let o = cmd("sharded", "0/2").output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(
        err(&o).contains("shard-plan.json") && err(&o).contains("3 shards"),
        "{}",
        err(&o)
    );
    let other = dir.file("other.toml", "seed = 9\n");
    let o = Command::new(env!("CARGO_BIN_EXE_ssil"))
        .args([
            "pipeline",
            "--preset",
            "smoke",
            "--config",
            s(&other),
            "--out-dir",
        ])
        .arg(dir.0.join("sharded"))
        .args(["--shard", "2/3"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("disagree on the run's key"), "{}", err(&o));

    // The run without --shard finds every shard's data stages (a dry run: nothing runs).
    let o = Command::new(env!("CARGO_BIN_EXE_ssil"))
        .args([
            "pipeline",
            "--preset",
            "smoke",
            "--config",
            s(&config),
            "--dry-run",
            "--out-dir",
        ])
        .arg(dir.0.join("sharded"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", err(&o));
    for stage in &all {
        assert!(
            err(&o).contains(&format!("[cached] {stage} ")),
            "{stage}:\n{}",
            err(&o)
        );
    }
}

#[test]
fn a_cuda_device_on_a_cpu_build_is_a_clear_error() {
    // The tests build ssil without the `cuda` feature: CUDA cannot open, and says why, before
    // any work (the model file does not even exist).
    let dir = TempDir::new("device");
    let out = dir.0.join("out");
    for (args, n) in [
        (
            vec![
                "drive",
                "--model",
                "nope.safetensors",
                "--out",
                s(&out),
                "--device",
                "cuda:1",
            ],
            1,
        ),
        (
            vec![
                "pipeline",
                "--preset",
                "smoke",
                "--out-dir",
                s(&out),
                "--device",
                "cuda",
            ],
            0,
        ),
    ] {
        let o = ssil(&args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert!(
            e.contains(&format!("--device cuda:{n}: cannot open CUDA device {n}"))
                && e.contains("--features cuda"),
            "{e}"
        );
    }
    let o = ssil(&[
        "drive",
        "--model",
        "m.safetensors",
        "--out",
        s(&out),
        "--device",
        "tpu",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected cpu, cuda or cuda:N"));
}

#[test]
fn label_shards_split_a_datasets_scenes_and_match_one_scene_runs() {
    let dir = TempDir::new("label-shards");
    let runs = dir.0.join("runs");
    let o = ssil(&[
        "simulate",
        "--town",
        "town01",
        "--routes",
        "3",
        "--minutes",
        "0.05",
        "--lidar-beams",
        "16",
        "--lidar-columns",
        "512",
        "--out",
        s(&runs),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let label = |extra: &[&str], out: &Path| {
        let mut args = vec![
            "label",
            "--dataset",
            "synthetic",
            "--root",
            s(&runs),
            "--vehicle",
            "q7",
            "--out",
            s(out),
        ];
        args.extend_from_slice(extra);
        let o = ssil(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let sharded = dir.0.join("sharded");
    let e0 = label(&["--shard", "0/2"], &sharded);
    assert!(e0.contains("shard 0/2: labelled 2 of the 3 scenes"), "{e0}");
    let e1 = label(&["--shard", "1/2"], &sharded);
    assert!(e1.contains("shard 1/2: labelled 1 of the 3 scenes"), "{e1}");
    let mut files: Vec<String> = std::fs::read_dir(&sharded)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(
        files,
        ["town01-s1-r0.csv", "town01-s1-r1.csv", "town01-s1-r2.csv"]
    );
    // Each scene's file is byte for byte the one-scene run's.
    for (j, f) in files.iter().enumerate() {
        let one = dir.0.join(format!("one-{j}.csv"));
        label(&["--scene", &j.to_string()], &one);
        assert_eq!(
            std::fs::read(sharded.join(f)).unwrap(),
            std::fs::read(&one).unwrap(),
            "{f}"
        );
    }
    // A shard needs a dataset and excludes --scene.
    let o = ssil(&[
        "label",
        "--dataset",
        "synthetic",
        "--root",
        s(&runs),
        "--vehicle",
        "q7",
        "--scene",
        "1",
        "--shard",
        "0/2",
        "--out",
        s(&sharded),
    ]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn inspect_prints_every_a2d2_sensor_in_the_vehicle_frame() {
    // A cams_lidars.json in A2D2's layout: a front camera 1.7 m ahead and yawed 2° left, with
    // a second `view_`; a LiDAR 1.1 m up whose x axis points to the car's right.
    let dir = TempDir::new("a2d2-calib");
    let (c, sn) = (2.0_f64.to_radians().cos(), 2.0_f64.to_radians().sin());
    let text = format!(
        r#"{{
      "vehicle": {{"view": {{"origin": [0, 0, 0], "x-axis": [1, 0, 0], "y-axis": [0, 1, 0]}},
                   "ego-dimensions": {{"x-range": [-1, 4], "y-range": [-1.25, 1.25], "z-range": [-0.75, 1.5]}}}},
      "lidars": {{"front_center": {{"view": {{"origin": [1.7, 0, 1.1], "x-axis": [0, -1, 0], "y-axis": [1, 0, 0]}}}}}},
      "cameras": {{"front_center": {{
          "view": {{"origin": [1.7, 0, 0.9], "x-axis": [{c}, {sn}, 0], "y-axis": [{m}, {c}, 0]}},
          "view_": {{"origin": [1.7, 0, 0.9], "x-axis": [1, 0, 0], "y-axis": [0, 1, 0]}},
          "Lens": "Telecam", "Resolution": [1920, 1208], "tstamp_delay": 25000,
          "CamMatrix": [[1687.3, 0, 965.4], [0, 1783.4, 684.4], [0, 0, 1]]}}}}
    }}"#,
        m = -sn
    );
    let file = dir.file("cams_lidars.json", &text);
    let o = ssil(&["inspect", s(&file)]);
    assert!(o.status.success(), "{}", err(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["format"], "a2d2-cams-lidars");
    let cam = &v["cameras"]["front_center"];
    let num = |v: &serde_json::Value| v.as_f64().unwrap();
    let pose = &cam["vehicle_from_sensor"];
    for (got, want) in pose["translation_m"]
        .as_array()
        .unwrap()
        .iter()
        .zip([1.7, 0.0, 0.9])
    {
        assert!((num(got) - want).abs() < 1e-12, "{pose}");
    }
    assert!((num(&pose["roll_pitch_yaw_deg"][2]) - 2.0).abs() < 1e-9, "{pose}");
    assert!(num(&cam["second_view_vehicle_from_sensor"]["roll_pitch_yaw_deg"][2]).abs() < 1e-9);
    assert_eq!(cam["intrinsics"]["cx_px"], 965.4);
    assert_eq!(cam["resolution"][0], 1920);
    assert_eq!(cam["tstamp_delay_us"], 25000);
    let lidar = &v["lidars"]["front_center"]["vehicle_from_sensor"];
    assert!(
        (num(&lidar["x_axis_in_vehicle"][1]) + 1.0).abs() < 1e-12,
        "{lidar}"
    );
    assert!(
        (num(&lidar["roll_pitch_yaw_deg"][2]) + 90.0).abs() < 1e-9,
        "{lidar}"
    );

    // A JSON file that is not a sensor configuration names the file and what is missing.
    let bad = dir.file("cams_lidars_broken.json", r#"{"vehicle": {}}"#);
    let o = ssil(&["inspect", s(&bad)]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        err(&o).contains("cams_lidars_broken.json") && err(&o).contains("missing field `view`"),
        "{}",
        err(&o)
    );
}
