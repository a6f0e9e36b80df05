//! Project tasks, run as `cargo xtask <task>` (alias in `.cargo/config.toml`).
//!
//! Keep its dependencies few: it shells out to `cargo` (through `$CARGO`) and to the `ssil`
//! binary, and never links the project's heavy crates. It writes only under `target/`.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context as _, bail};

mod bench;

const USAGE: &str = "\
usage: cargo xtask <task>

tasks:
  pipeline [--seed N]   build `ssil` (release) and run the pipeline on the embedded synthetic
                        default; outputs under target/ssil-pipeline/
  realdata [DIR]        check the readers and labellers on real recordings (default ../shared/data)
  bench odometry --peer kiss-icp [--data DIR] [--reps N]
                        our LiDAR odometry against KISS-ICP (PyPI, venv under target/) on the
                        same KITTI scans, 2 threads each: median time per scan, ratio, accuracy
  ci                    run what CI runs (.ci/run)
";

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = workspace_root();
    match args.first().map(String::as_str) {
        Some("pipeline") => pipeline(&root, &args[1..]),
        Some("realdata") => realdata(&root, args.get(1).map(PathBuf::from)),
        Some("bench") => bench::run_bench(&root, &args[1..]),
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
    Ok(root.join("target/release/ssil"))
}

fn pipeline(root: &Path, rest: &[String]) -> anyhow::Result<()> {
    let ssil = build_ssil(root)?;
    let out = root.join("target/ssil-pipeline");
    run(Command::new(ssil)
        .arg("pipeline")
        .arg("--out-dir")
        .arg(&out)
        .args(rest))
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
    if ran == 0 {
        bail!("{}: none of the known real-data sets found", dir.display());
    }
    say(&format!("realdata: {ran} check(s) passed"));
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
