//! `cargo xtask fuzz [--seconds N] [--target NAME]`: every cargo-fuzz target in `fuzz/` for a
//! fixed time budget. Needs a nightly toolchain (libFuzzer's instrumentation) and cargo-fuzz,
//! which it installs from crates.io when missing. A crash, leak, timeout or out-of-memory input
//! is copied to `fuzz/regressions/<target>/`, where the stable test
//! `crates/pipeline/tests/fuzz_regressions.rs` replays it on every `cargo test`.

use std::path::Path;
use std::process::Command;

use anyhow::{Context as _, bail};

use crate::say;

/// The targets, as in `fuzz/src/targets.rs` (the regression test checks the two agree).
const TARGETS: [&str; 8] = [
    "kitti_bin",
    "pcd",
    "nuscenes_pcd_bin",
    "nuscenes_tables",
    "a2d2_npz",
    "a2d2_json",
    "cdr_point_cloud2",
    "mcap_bag",
];

/// `cargo` through the rustup proxy, without the variables the outer (stable) cargo set.
fn rustup_cargo() -> Command {
    let mut c = Command::new("cargo");
    for v in ["CARGO", "RUSTC", "RUSTDOC", "RUSTUP_TOOLCHAIN", "RUSTC_WRAPPER"] {
        c.env_remove(v);
    }
    c
}

fn ok(cmd: &mut Command) -> bool {
    cmd.stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

pub(crate) fn run(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .map(String::as_str)
    };
    let seconds: u64 = flag("--seconds")
        .map_or(Ok(60), str::parse)
        .context("--seconds")?;
    let targets: Vec<&str> = match flag("--target") {
        Some(t) if TARGETS.contains(&t) => vec![t],
        Some(t) => bail!("--target {t}: not one of {}", TARGETS.join(", ")),
        None => TARGETS.to_vec(),
    };
    if !ok(rustup_cargo().args(["+nightly", "--version"])) {
        bail!("cargo-fuzz needs a nightly toolchain: `rustup toolchain install nightly`");
    }
    if !ok(rustup_cargo().args(["fuzz", "--version"])) {
        say("installing cargo-fuzz from crates.io");
        crate::run(rustup_cargo().args(["install", "cargo-fuzz", "--locked"]))?;
    }
    let fuzz_dir = root.join("fuzz");
    let mut found = Vec::new();
    for t in &targets {
        say(&format!("fuzzing {t} for {seconds} s"));
        let status = rustup_cargo()
            .current_dir(root)
            .args(["+nightly", "fuzz", "run", "-O", "--fuzz-dir"])
            .arg(&fuzz_dir)
            .arg(t)
            .arg("--")
            .arg(format!("-max_total_time={seconds}"))
            .arg("-rss_limit_mb=4096")
            .arg("-timeout=10")
            .status()
            .with_context(|| format!("cannot start cargo fuzz run {t}"))?;
        if status.success() {
            continue;
        }
        // Keep what libFuzzer saved as a regression input.
        let artifacts = fuzz_dir.join("artifacts").join(t);
        let keep = fuzz_dir.join("regressions").join(t);
        std::fs::create_dir_all(&keep).with_context(|| format!("{}: cannot create", keep.display()))?;
        for e in
            std::fs::read_dir(&artifacts).with_context(|| format!("{}: cannot read", artifacts.display()))?
        {
            let p = e?.path();
            if let Some(name) = p.file_name() {
                let dest = keep.join(name);
                std::fs::copy(&p, &dest).with_context(|| format!("{} → {}", p.display(), dest.display()))?;
                found.push(dest);
            }
        }
    }
    if !found.is_empty() {
        bail!(
            "fuzzing found {} failing input(s), kept as regression tests:\n  {}",
            found.len(),
            found
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join("\n  ")
        );
    }
    say(&format!(
        "fuzz: {} target(s), {seconds} s each, no failure",
        targets.len()
    ));
    Ok(())
}
