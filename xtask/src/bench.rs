//! `cargo xtask bench odometry --peer kiss-icp`: both odometries on the same scans, one run.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context as _, bail};
use serde_json::Value;

use crate::{build_ssil, run, say};

/// Parses `bench <what> ...`.
pub fn run_bench(root: &Path, args: &[String]) -> anyhow::Result<()> {
    match args.first().map(String::as_str) {
        Some("odometry") => odometry(root, &args[1..]),
        Some("net") => net(root, &args[1..]),
        Some("shards") => crate::cluster::bench_shards(root, &args[1..]),
        other => bail!("unknown benchmark {other:?}; known: odometry, net, shards"),
    }
}

pub fn flag<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

/// Creates `target/venv-kiss` with `kiss-icp` and `numpy` from PyPI if it is missing.
fn kiss_venv(root: &Path) -> anyhow::Result<PathBuf> {
    let venv = root.join("target/venv-kiss");
    let python = venv.join("bin/python");
    let ok = python.is_file()
        && Command::new(&python)
            .args(["-c", "import kiss_icp, numpy"])
            .status()
            .is_ok_and(|s| s.success());
    if !ok {
        say("creating target/venv-kiss with kiss-icp from PyPI");
        run(Command::new("python3").args(["-m", "venv"]).arg(&venv))?;
        run(Command::new(venv.join("bin/pip")).args(["install", "--quiet", "kiss-icp", "numpy"]))?;
    }
    Ok(python)
}

fn read_json(path: &Path) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))
}

fn num(v: &Value, key: &str) -> anyhow::Result<f64> {
    v.get(key)
        .and_then(Value::as_f64)
        .with_context(|| format!("missing number `{key}` in {v}"))
}

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

struct Side {
    times_ms: Vec<f64>,
    accuracy: Option<Value>,
}

fn odometry(root: &Path, args: &[String]) -> anyhow::Result<()> {
    match flag(args, "--peer") {
        Some("kiss-icp") => {}
        other => bail!("--peer must be kiss-icp, got {other:?}"),
    }
    let data =
        flag(args, "--data").map_or_else(|| root.join("../shared/data/kitti-00-first41"), PathBuf::from);
    let reps: usize = flag(args, "--reps").map_or(Ok(3), str::parse).context("--reps")?;
    let from = flag(args, "--from").unwrap_or("15");
    // `--every 5`: 10 Hz scans subsampled to 2 Hz keyframes, metre-scale steps.
    let every = flag(args, "--every").unwrap_or("1");
    if !every.parse::<u64>().is_ok_and(|n| n > 0) {
        bail!("--every must be a positive integer, got {every}");
    }
    if !data.join("velodyne").is_dir() {
        bail!("{}: not a KITTI sequence folder (no velodyne/)", data.display());
    }
    let ssil = build_ssil(root)?;
    let python = kiss_venv(root)?;
    let peer = root.join("xtask/peers/kiss_icp_peer.py");
    let out = root.join("target/bench-odometry");
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let gt = data.join("poses.txt");
    let calib = data.join("calib.txt");

    let mut rows = Vec::new();
    for (variant, correction) in [("raw scans", false), ("0.205° vertical correction", true)] {
        let new_side = || Side {
            times_ms: vec![],
            accuracy: None,
        };
        let (mut ours, mut loam, mut kiss) = (new_side(), new_side(), new_side());
        let loam_cfg = out.join("loam.toml");
        std::fs::write(&loam_cfg, "preset = \"loam\"\n")
            .with_context(|| format!("{}: cannot write", loam_cfg.display()))?;
        for rep in 0..reps {
            // Interleaved, so both sides see the same machine load.
            let (poses, stats) = (
                out.join(format!("ours-{correction}-{rep}.txt")),
                out.join(format!("ours-{correction}-{rep}.json")),
            );
            let mut cmd = Command::new(&ssil);
            cmd.env("RAYON_NUM_THREADS", "2")
                .args(["odometry", "--dataset", "kitti", "--root"])
                .arg(&data)
                .arg("--out")
                .arg(&poses)
                .arg("--stats")
                .arg(&stats)
                .args(["--every", every]);
            cmd.args([
                "--kitti-vertical-correction",
                if correction { "on" } else { "off" },
            ]);
            run(&mut cmd)?;
            ours.times_ms.push(num(&read_json(&stats)?, "median_time_ms")?);
            let (lposes, lstats) = (
                out.join(format!("loam-{correction}-{rep}.txt")),
                out.join(format!("loam-{correction}-{rep}.json")),
            );
            run(Command::new(&ssil)
                .env("RAYON_NUM_THREADS", "2")
                .args(["odometry", "--dataset", "kitti", "--root"])
                .arg(&data)
                .arg("--out")
                .arg(&lposes)
                .arg("--stats")
                .arg(&lstats)
                .arg("--config")
                .arg(&loam_cfg)
                .args(["--every", every])
                .args([
                    "--kitti-vertical-correction",
                    if correction { "on" } else { "off" },
                ]))?;
            loam.times_ms.push(num(&read_json(&lstats)?, "median_time_ms")?);
            let (kposes, kstats) = (
                out.join(format!("kiss-{correction}-{rep}.txt")),
                out.join(format!("kiss-{correction}-{rep}.json")),
            );
            run(Command::new(&python)
                .arg(&peer)
                .arg(&data)
                .arg(&kposes)
                .arg(&kstats)
                .args([
                    "--threads",
                    "2",
                    "--deskew",
                    "off",
                    "--kitti-correction",
                    if correction { "on" } else { "off" },
                    "--every",
                    every,
                ]))?;
            kiss.times_ms.push(num(&read_json(&kstats)?, "median_time_ms")?);
            if rep == 0 {
                for (side, p) in [(&mut ours, &poses), (&mut loam, &lposes), (&mut kiss, &kposes)] {
                    let o = Command::new(&ssil)
                        .args(["odometry-eval", "--estimate"])
                        .arg(p)
                        .arg("--reference")
                        .arg(&gt)
                        .arg("--calib")
                        .arg(&calib)
                        .args(["--from", from, "--every", every])
                        .output()
                        .context("ssil odometry-eval")?;
                    if !o.status.success() {
                        bail!("odometry-eval failed: {}", String::from_utf8_lossy(&o.stderr));
                    }
                    side.accuracy = Some(serde_json::from_slice(&o.stdout).context("odometry-eval output")?);
                }
            }
        }
        rows.push((variant, ours, loam, kiss));
    }

    let mut table = format!(
        "LiDAR odometry on {} (scan stride {every}; {} reps, 2 threads each; deskew off on both sides: KITTI scans are motion-compensated)\n\
         accuracy against ground truth in the velodyne frame (Tr), from frame {from} on\n\
         the 0.205° vertical correction is both sides' KITTI default (KISS-ICP's KITTI loader applies it; so does \
         `ssil odometry --dataset kitti`); raw scans shown for reference\n\n\
         what h2 sees: the per-step heading change's and chord's errors, and the k = 1 labels' front-wheel angle \
         (Q7 preset) against the labels of the ground truth\n\n\
         | scans | side | median ms/scan | ours/KISS | RPE t (m/step) | RPE rot (deg/step) | RPE yaw (deg/step) | chord (m/step) | label wheel RMSE (deg) | drift (%) |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        data.display(),
        reps
    );
    for (variant, ours, loam, kiss) in &rows {
        let mk = median(kiss.times_ms.clone());
        let ratio = |s: &Side| format!("{:.2}", median(s.times_ms.clone()) / mk);
        for (name, side, ratio) in [
            ("ours, point-to-plane (default)", ours, ratio(ours)),
            ("ours, LOAM features", loam, ratio(loam)),
            ("KISS-ICP 1.x", kiss, String::new()),
        ] {
            let a = side.accuracy.as_ref().context("no accuracy")?;
            table.push_str(&format!(
                "| {variant} | {name} | {:.1} | {ratio} | {:.4} | {:.4} | {:.4} | {:.4} | {:.4} | {:.3} |\n",
                median(side.times_ms.clone()),
                num(a, "rpe_translation_m")?,
                num(a, "rpe_rotation_deg")?,
                num(a, "rpe_yaw_deg")?,
                num(a, "chord_error_m")?,
                num(a, "label_wheel_rmse_deg")?,
                num(a, "drift_percent")?,
            ));
        }
    }
    std::fs::write(out.join("report.md"), &table)
        .with_context(|| format!("{}: cannot write", out.display()))?;
    #[allow(clippy::print_stdout)]
    {
        print!("{table}");
    }
    Ok(())
}

/// `bench net --peer torch`: our training step and the same networks in PyTorch on the CPU (venv
/// under target/), 2 threads each, timed the same way on both sides (3 warm-up steps, 20 timed
/// steps, median and minimum per network: `benches/steps.rs` and `peers/torch_bench.py`), in
/// interleaved rounds, printed side by side with the ratios.
fn net(root: &Path, args: &[String]) -> anyhow::Result<()> {
    match flag(args, "--peer") {
        Some("torch") => {}
        other => bail!("--peer must be torch, got {other:?}"),
    }
    let venv = root.join("target/venv-torch");
    let python = venv.join("bin/python");
    let ok = python.is_file()
        && Command::new(&python)
            .args(["-c", "import torch, numpy, safetensors"])
            .status()
            .is_ok_and(|s| s.success());
    if !ok {
        say("creating target/venv-torch with torch, numpy and safetensors from PyPI (about 5 GB)");
        run(Command::new("python3").args(["-m", "venv"]).arg(&venv))?;
        run(Command::new(venv.join("bin/pip")).args([
            "install",
            "--quiet",
            "torch",
            "numpy",
            "safetensors",
        ]))?;
    }
    let rounds: usize = match flag(args, "--rounds") {
        Some(r) => r.parse().with_context(|| format!("--rounds {r}"))?,
        // 5: on a shared 2-core machine 3 rounds let one slow spell decide a median
        None => 5,
    };
    if rounds == 0 {
        bail!("--rounds must be at least 1");
    }
    let benches = [
        ("PilotNet training step", "pilotnet_train_step_b32"),
        ("PilotNet forward", "pilotnet_forward_b32"),
        ("self-attention block step", "self_block_step_b32"),
        ("cross-attention block step", "cross_block_step_b32"),
        ("PilotNet inference", "pilotnet_b1"),
    ];
    let steps = "20";
    // Build first, so that no round times a compiler.
    run(crate::cargo().current_dir(root).args([
        "bench",
        "--quiet",
        "-p",
        "driving-net",
        "--bench",
        "steps",
        "--no-run",
    ]))?;
    let side = |out: std::process::Output, who: &str| -> anyhow::Result<Value> {
        if !out.status.success() {
            bail!("{who} failed: {}", String::from_utf8_lossy(&out.stderr));
        }
        serde_json::from_slice(&out.stdout).with_context(|| format!("{who}: output is not JSON"))
    };
    let figure = |v: &Value, stat: &str, key: &str, who: &str| -> anyhow::Result<f64> {
        v[stat][key]
            .as_f64()
            .with_context(|| format!("{who}: output lacks {stat}.{key}"))
    };
    // Rounds of ours then the peer, back to back, so that a slow spell of this shared machine
    // hits both sides; each side's figure is its median over the rounds.
    // (median ours, median peer, min ours, min peer) per benchmark, one value per round
    let mut samples: Vec<[Vec<f64>; 4]> = vec![Default::default(); benches.len()];
    for round in 1..=rounds {
        say(&format!("round {round} of {rounds}: ours, then PyTorch"));
        let ours = side(
            crate::cargo()
                .current_dir(root)
                .env("RAYON_NUM_THREADS", "2")
                .args([
                    "bench",
                    "--quiet",
                    "-p",
                    "driving-net",
                    "--bench",
                    "steps",
                    "--",
                    "--steps",
                    steps,
                ])
                .output()
                .context("cargo bench --bench steps")?,
            "ours",
        )?;
        let peer = side(
            Command::new(&python)
                .arg(root.join("crates/driving-net/peers/torch_bench.py"))
                .args(["--threads", "2", "--steps", steps])
                .output()
                .context("torch peer")?,
            "torch peer",
        )?;
        for ((_, key), s) in benches.iter().zip(samples.iter_mut()) {
            s[0].push(figure(&ours, "median_ms", key, "ours")?);
            s[1].push(figure(&peer, "median_ms", key, "torch peer")?);
            s[2].push(figure(&ours, "min_ms", key, "ours")?);
            s[3].push(figure(&peer, "min_ms", key, "torch peer")?);
        }
    }
    let mut table = format!(
        "Networks on the CPU, 2 threads, batch 32 (inference batch 1); per side the median of {steps} \
         timed steps after 3 warm-up steps, then the median over {rounds} interleaved rounds, ms \
         (per-round values in brackets); last column: the same ratio of the fastest steps\n\n\
         | benchmark | ours | PyTorch | ours/PyTorch | fastest step, ours/PyTorch |\n|---|---|---|---|---|\n"
    );
    let list = |v: &[f64]| v.iter().map(|x| format!("{x:.1}")).collect::<Vec<_>>().join(", ");
    for ((name, _), [o, p, bo, bp]) in benches.iter().zip(&samples) {
        let (mo, mp) = (median(o.clone()), median(p.clone()));
        let (bo, bp) = (median(bo.clone()), median(bp.clone()));
        table.push_str(&format!(
            "| {name} | {mo:.1} [{}] | {mp:.1} [{}] | {:.2} | {bo:.1} / {bp:.1} = {:.2} |\n",
            list(o),
            list(p),
            mo / mp,
            bo / bp
        ));
    }
    std::fs::create_dir_all(root.join("target/bench-net")).context("target/bench-net")?;
    std::fs::write(root.join("target/bench-net/report.md"), &table).context("target/bench-net/report.md")?;
    #[allow(clippy::print_stdout)]
    {
        print!("{table}");
    }
    Ok(())
}
