//! Project tasks, run as `cargo xtask <task>` (alias in `.cargo/config.toml`).
//!
//! Keep its dependencies few: it shells out to `cargo` (through `$CARGO`) and to the `ssil`
//! binary, and never links the project's heavy crates. It writes only under `target/`.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context as _, bail};

mod bench;
mod cluster;
mod fuzz;

const USAGE: &str = "\
usage: cargo xtask <task>

tasks:
  pipeline [--preset smoke|quick|paper] [--config FILE]
                        build `ssil` (release) and run SIL vs SSIL end to end on the embedded
                        synthetic world (default preset quick, about 20 min on 2 cores); stages are
                        cached and resumable; report in target/ssil/<preset>/report.md
  realdata [DIR]        check the readers and labellers on real recordings (default ../shared/data)
  bench odometry --peer kiss-icp [--data DIR] [--reps N] [--every N]
                        our LiDAR odometry against KISS-ICP (PyPI, venv under target/) on the
                        same KITTI scans, 2 threads each: median time per scan, ratio, accuracy;
                        --every 5 registers every 5th scan only (2 Hz keyframes)
  bench net --peer torch [--rounds N]
                        our candle training steps against PyTorch on the CPU (venv under
                        target/, about 5 GB), 2 threads each, N interleaved rounds (default
                        5): medians and ratios
  bench shards [--rounds N]
                        the smoke preset's data stages (3 training towns + the test town) as
                        1 … cores shard processes of one thread each, and as one process on every
                        core; N interleaved rounds (default 3): median wall time, items/min,
                        speed-up
  interop               check with the Python `mcap` + `mcap-ros2-support` readers (venv under
                        target/) that bags written by dataset-mcap decode there
  fuzz [--seconds N] [--target NAME]
                        every parser's cargo-fuzz target (fuzz/) for N s each (default 60);
                        needs nightly, installs cargo-fuzz; failing inputs are kept in
                        fuzz/regressions/ and replayed by `cargo test`
  expert [--town T] [--seeds N]
                        the expert drives every evaluation route of a town (default town10, the
                        held-out test town) under N traffic seeds (default 5); fails unless each
                        seed's mean RC ≥ 95 % and DS ≥ 90 % (issue 4's target)
  slurm-check           a one-node Slurm cluster on this machine (Debian's slurm-wlm and munge,
                        installed when missing; root or sudo) runs deploy/slurm/ on the smoke
                        preset with 3 training towns: the data stages as a 4-shard job array,
                        then training and report;
                        fails unless every stage equals a single-process run's; stops its daemons
  k8s-check             deploy/k8s/*.yaml against the Kubernetes API schema (PyPI's
                        kubernetes-validate, strict; venv under target/)
  ci                    run what CI runs (.ci/run)
";

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = workspace_root();
    match args.first().map(String::as_str) {
        Some("pipeline") => pipeline(&root, &args[1..]),
        Some("realdata") => realdata(&root, args.get(1).map(PathBuf::from)),
        Some("interop") => interop(&root),
        Some("bench") => bench::run_bench(&root, &args[1..]),
        Some("fuzz") => fuzz::run(&root, &args[1..]),
        Some("expert") => expert(&root, &args[1..]),
        Some("slurm-check") => cluster::slurm_check(&root),
        Some("k8s-check") => cluster::k8s_check(&root),
        Some("ci") => run(Command::new("bash").arg(root.join(".ci/run")).current_dir(&root)),
        Some("-h" | "--help") | None => {
            #[allow(clippy::print_stdout)]
            {
                print!("{USAGE}");
            }
            Ok(())
        }
        Some(other) => bail!("unknown task `{other}`\n\n{USAGE}"),
    }
}

fn workspace_root() -> PathBuf {
    // xtask/ sits directly under the workspace root.
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

pub(crate) fn cargo() -> Command {
    Command::new(std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into()))
}

pub(crate) fn run(cmd: &mut Command) -> anyhow::Result<()> {
    let status = cmd.status().with_context(|| format!("cannot start {cmd:?}"))?;
    if !status.success() {
        bail!("{cmd:?} failed with {status}");
    }
    Ok(())
}

/// Builds `ssil` in release mode and returns its path.
pub(crate) fn build_ssil(root: &Path) -> anyhow::Result<PathBuf> {
    run(cargo().current_dir(root).args([
        "build",
        "--release",
        "--quiet",
        "-p",
        "pipeline",
        "--bin",
        "ssil",
    ]))?;
    // Honour CARGO_TARGET_DIR as cargo does (a relative one is relative to the workspace).
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root.join("target"), |d| root.join(d));
    Ok(target.join("release/ssil"))
}

fn pipeline(root: &Path, rest: &[String]) -> anyhow::Result<()> {
    let ssil = build_ssil(root)?;
    // `ssil pipeline` writes to target/ssil/<preset> below the directory it runs in.
    run(Command::new(ssil).current_dir(root).arg("pipeline").args(rest))
}

/// Our MCAP bags, decoded by the Python peers.
fn interop(root: &Path) -> anyhow::Result<()> {
    let venv = root.join("target/venv-mcap");
    let python = venv.join("bin/python");
    let ok = python.is_file()
        && Command::new(&python)
            .args(["-c", "import mcap, mcap_ros2"])
            .status()
            .is_ok_and(|s| s.success());
    if !ok {
        say("creating target/venv-mcap with mcap and mcap-ros2-support from PyPI");
        run(Command::new("python3").args(["-m", "venv"]).arg(&venv))?;
        run(Command::new(venv.join("bin/pip")).args([
            "install",
            "--quiet",
            "mcap==1.6.0",
            "mcap-ros2-support==0.6.0",
        ]))?;
    }
    let out = root.join("target/interop-mcap");
    run(cargo()
        .current_dir(root)
        .args([
            "run",
            "--release",
            "--quiet",
            "-p",
            "dataset-mcap",
            "--example",
            "interop_bag",
            "--",
        ])
        .arg(&out))?;
    run(Command::new(&python)
        .arg(root.join("crates/dataset-mcap/peers/check_mcap.py"))
        .arg(out.join("expected.json")))
}

/// The expert's closed-loop scores on a town's evaluation routes, per traffic seed, against
/// the leaderboard targets.
fn expert(root: &Path, rest: &[String]) -> anyhow::Result<()> {
    let (mut town, mut seeds) = ("town10".to_owned(), 5u64);
    for pair in rest.chunks(2) {
        let [flag, value] = pair else {
            bail!("expert: `{}` needs a value", pair[0]);
        };
        match flag.as_str() {
            "--town" => town.clone_from(value),
            "--seeds" => seeds = value.parse().with_context(|| format!("--seeds {value}"))?,
            other => bail!("expert: unknown argument `{other}`"),
        }
    }
    let ssil = build_ssil(root)?;
    let out = root.join("target/expert").join(&town);
    let mut table = format!(
        "The expert on every evaluation route of {town}, per traffic seed (targets RC ≥ 95 %, DS ≥ 90 %)\n\n\
         | seed | routes | RC % | DS % | infractions |\n|---|---|---|---|---|\n"
    );
    let mut failed = Vec::new();
    for seed in 1..=seeds {
        let dir = out.join(format!("seed{seed}"));
        let o = Command::new(&ssil)
            .args(["drive", "--model", "expert", "--town", &town, "--routes", "1000"])
            .args(["--seed", &seed.to_string()])
            .arg("--out")
            .arg(&dir)
            .output()
            .context("ssil drive")?;
        if !o.status.success() {
            bail!(
                "ssil drive --model expert --seed {seed} failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        let path = dir.join("scores.json");
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("{}: cannot read", path.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
        let num = |k: &str| {
            v[k].as_f64()
                .with_context(|| format!("{}: no number `{k}`", path.display()))
        };
        let (rc, ds) = (num("route_completion_pct")?, num("driving_score_pct")?);
        let routes = v["routes"]
            .as_array()
            .with_context(|| format!("{}: no `routes`", path.display()))?;
        let infractions: usize = routes
            .iter()
            .map(|r| r["infractions"].as_array().map_or(0, Vec::len))
            .sum();
        table.push_str(&format!(
            "| {seed} | {} | {rc:.1} | {ds:.1} | {infractions} |\n",
            routes.len()
        ));
        if rc < 95.0 || ds < 90.0 {
            failed.push(format!(
                "seed {seed}: RC {rc:.1} %, DS {ds:.1} % (see {})",
                path.display()
            ));
        }
    }
    #[allow(clippy::print_stdout)]
    {
        print!("{table}");
    }
    if !failed.is_empty() {
        bail!("the expert misses its targets on {town}: {}", failed.join("; "));
    }
    Ok(())
}

/// Real-data checks: each one that finds its data runs, the others say what they skipped.
fn realdata(root: &Path, dir: Option<PathBuf>) -> anyhow::Result<()> {
    let dir = dir.unwrap_or_else(|| root.join("../shared/data"));
    if !dir.is_dir() {
        bail!("{}: no such directory", dir.display());
    }
    let ssil = build_ssil(root)?;
    let out = root.join("target/realdata");
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let mut ran = 0;

    let kitti = dir.join("kitti-00-first41");
    if kitti.join("poses.txt").is_file() {
        let csv = out.join("kitti-00-first41-labels.csv");
        run(Command::new(&ssil)
            .args(["label", "--poses"])
            .arg(kitti.join("poses.txt"))
            .arg("--times")
            .arg(kitti.join("times.txt"))
            .args([
                "--frame",
                "kitti-cam",
                "--vehicle",
                "custom",
                "--wheelbase-m",
                "2.71",
                "--steering-ratio",
                "1",
            ])
            .arg("--out")
            .arg(&csv))?;
        check_kitti_labels(&csv)?;
        ran += 1;
    } else {
        say(&format!("skip: {} has no poses.txt", kitti.display()));
    }
    if kitti.join("velodyne/000000.bin").is_file() {
        let v = inspect(&ssil, &kitti.join("velodyne/000000.bin"))?;
        expect(&v, "points", 124_668, "KITTI 00 scan 0")?;
        // h1 on the real scans, judged from frame 15 on (the ground truth of 0–14 is off).
        let poses = out.join("kitti-00-first41-odometry.txt");
        run(Command::new(&ssil)
            .args(["odometry", "--dataset", "kitti", "--root"])
            .arg(&kitti)
            .arg("--out")
            .arg(&poses))?;
        let o = Command::new(&ssil)
            .args(["odometry-eval", "--estimate"])
            .arg(&poses)
            .arg("--reference")
            .arg(kitti.join("poses.txt"))
            .arg("--calib")
            .arg(kitti.join("calib.txt"))
            .args(["--from", "15"])
            .output()
            .context("ssil odometry-eval")?;
        let acc: serde_json::Value = serde_json::from_slice(&o.stdout).context("odometry-eval output")?;
        say(&format!("kitti-00-first41 odometry: {acc}"));
        let (t, d) = (acc["rpe_translation_m"].as_f64(), acc["drift_percent"].as_f64());
        if !(t.is_some_and(|t| t < 0.04) && d.is_some_and(|d| d < 2.5)) {
            bail!("kitti-00-first41 odometry worse than expected (RPE < 0.04 m/step, drift < 2.5 %): {acc}");
        }
        ran += 2;
    }
    let nusc = dir.join("nuscenes-sample");
    if nusc.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(&nusc)
            .with_context(|| format!("{}: cannot list", nusc.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for path in entries {
            let name = path.to_string_lossy().into_owned();
            if name.ends_with(".pcd.bin") {
                let v = inspect(&ssil, &path)?;
                expect(&v, "points", 34_688, &name)?;
                let ring = &v["ring"];
                if ring["min"] != 0 || ring["max"] != 31 || ring["distinct"] != 32 {
                    bail!("{name}: rings {ring}, expected 0..=31, all 32 present");
                }
                ran += 1;
            } else if name.ends_with(".jpg") {
                let v = inspect(&ssil, &path)?;
                expect(&v, "width", 1600, &name)?;
                expect(&v, "height", 900, &name)?;
                ran += 1;
            }
        }
    }
    let mcap = dir.join("mcap");
    if mcap.is_dir() {
        for (file, topic, count) in [
            ("compressed.mcap", "/tf", 774),
            ("uncompressed.mcap", "/diagnostics", 52),
            ("nav2_turtlebot.mcap", "/odom", 2639),
            ("nav2_turtlebot.mcap", "/amcl_pose", 135),
        ] {
            let v = inspect(&ssil, &mcap.join(file))?;
            let got = v["topics"][topic]["messages"].as_u64();
            if got != Some(count) {
                bail!("{file}: {topic} has {got:?} messages, expected {count}");
            }
            say(&format!("{file}: {topic} = {count} messages as expected"));
            ran += 1;
        }
        let o = Command::new(&ssil)
            .arg("inspect")
            .arg(mcap.join("chunk_not_closed.mcap"))
            .output()?;
        let err = String::from_utf8_lossy(&o.stderr);
        if o.status.code() != Some(1) || !err.contains("truncated") {
            bail!(
                "chunk_not_closed.mcap must fail cleanly with a truncation error, got {:?}: {err}",
                o.status
            );
        }
        say(&format!("chunk_not_closed.mcap: {}", err.trim()));
        // The reader's own deeper checks (time ranges, /tf = /odom poses, static chains).
        run(cargo()
            .current_dir(root)
            .args([
                "run",
                "--release",
                "--quiet",
                "-p",
                "dataset-mcap",
                "--example",
                "realdata",
                "--",
            ])
            .arg(&mcap))?;
        ran += 2;
    }
    let a2d2 = dir.join("a2d2/cams_lidars.json");
    if a2d2.is_file() {
        check_a2d2_calibration(&ssil, &a2d2)?;
        ran += 1;
    }
    if ran == 0 {
        bail!("{}: none of the known real-data sets found", dir.display());
    }
    say(&format!("realdata: {ran} check(s) passed"));
    Ok(())
}

/// A2D2's own `cams_lidars.json` through `ssil inspect`: every sensor of the file is listed
/// with its origin where the file puts it (the vehicle view is the identity there), and the
/// front-centre camera, in both its views, looks along the vehicle's +x within 3°.
fn check_a2d2_calibration(ssil: &Path, file: &Path) -> anyhow::Result<()> {
    let name = file.display();
    let text = std::fs::read_to_string(file).with_context(|| format!("{name}: cannot read"))?;
    let raw: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{name}: not JSON"))?;
    let identity =
        serde_json::json!({"origin": [0.0, 0.0, 0.0], "x-axis": [1.0, 0.0, 0.0], "y-axis": [0.0, 1.0, 0.0]});
    if raw["vehicle"]["view"] != identity {
        bail!("{name}: vehicle.view is not the identity; this check compares origins directly");
    }
    let v = inspect(ssil, file)?;
    let mut checked = 0;
    for (group, views) in [
        ("cameras", ["view", "view_"].as_slice()),
        ("lidars", ["view"].as_slice()),
    ] {
        let sensors = raw[group]
            .as_object()
            .with_context(|| format!("{name}: no `{group}`"))?;
        for (sensor, entry) in sensors {
            for view in views {
                let Some(origin) = entry[*view]["origin"].as_array() else {
                    continue;
                };
                let key = if *view == "view" {
                    "vehicle_from_sensor"
                } else {
                    "second_view_vehicle_from_sensor"
                };
                let pose = &v[group][sensor][key];
                let got = pose["translation_m"]
                    .as_array()
                    .map(Vec::as_slice)
                    .unwrap_or_default();
                let close = got.len() == 3
                    && got
                        .iter()
                        .zip(origin)
                        .all(|(a, b)| match (a.as_f64(), b.as_f64()) {
                            (Some(a), Some(b)) => (a - b).abs() < 1e-9,
                            _ => false,
                        });
                if !close {
                    bail!(
                        "{name}: {group}.{sensor}.{view}: inspect put it at {got:?}, the file at {origin:?}"
                    );
                }
                checked += 1;
            }
        }
    }
    for key in ["vehicle_from_sensor", "second_view_vehicle_from_sensor"] {
        let axis = &v["cameras"]["front_center"][key]["x_axis_in_vehicle"];
        let x = axis[0]
            .as_f64()
            .with_context(|| format!("{name}: front_center {key}: no x axis"))?;
        let off_deg = x.clamp(-1.0, 1.0).acos().to_degrees();
        if off_deg > 3.0 {
            bail!("{name}: front_center {key} looks {off_deg:.2}° off the vehicle's +x ({axis})");
        }
        say(&format!("{name}: front_center {key} looks {off_deg:.2}° off +x"));
    }
    say(&format!("{name}: {checked} sensor views at the file's origins"));
    Ok(())
}

fn inspect(ssil: &Path, file: &Path) -> anyhow::Result<serde_json::Value> {
    let o = Command::new(ssil)
        .arg("inspect")
        .arg(file)
        .output()
        .context("ssil inspect")?;
    if !o.status.success() {
        bail!(
            "ssil inspect {}: {}",
            file.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        );
    }
    serde_json::from_slice(&o.stdout).context("ssil inspect output")
}

fn expect(v: &serde_json::Value, key: &str, want: u64, what: &str) -> anyhow::Result<()> {
    let got = v[key].as_u64();
    if got != Some(want) {
        bail!("{what}: {key} = {got:?}, expected {want}");
    }
    say(&format!("{what}: {key} = {want} as expected"));
    Ok(())
}

/// KITTI 00 frames 0–40 are a nearly straight stretch at 8–10 m/s.
fn check_kitti_labels(csv: &Path) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(csv).with_context(|| format!("{}: cannot read", csv.display()))?;
    let (mut valid, mut max_wheel_deg, mut v_min, mut v_max) = (0, 0.0_f64, f64::INFINITY, 0.0_f64);
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 8 {
            bail!("{}:{}: expected 8 fields", csv.display(), n + 1);
        }
        if f[6] != "true" {
            continue;
        }
        let num = |s: &str| {
            s.parse::<f64>()
                .with_context(|| format!("{}:{}: bad number `{s}`", csv.display(), n + 1))
        };
        max_wheel_deg = max_wheel_deg.max(num(f[3])?.abs().to_degrees());
        let v = num(f[5])?;
        v_min = v_min.min(v);
        v_max = v_max.max(v);
        valid += 1;
    }
    say(&format!(
        "kitti-00-first41 labels: {valid} valid, max |wheel angle| {max_wheel_deg:.3} deg, speed {v_min:.2}..{v_max:.2} m/s"
    ));
    if valid != 40 || max_wheel_deg >= 1.0 || v_min < 7.5 || v_max > 10.5 {
        bail!("kitti-00-first41 labels out of the expected range (40 valid, |wheel| < 1 deg, 8–10 m/s)");
    }
    Ok(())
}

pub(crate) fn say(msg: &str) {
    #[allow(clippy::print_stderr)]
    {
        eprintln!("{msg}");
    }
}
