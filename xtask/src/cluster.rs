//! `cargo xtask slurm-check`: a one-node Slurm cluster on this machine runs the sharded data
//! stages of the smoke preset as a job array (`deploy/slurm/`), then the dependent training and
//! report job, and the result must equal a single-process run's stage by stage (every stage's
//! key and the content hash of every output). `cargo xtask k8s-check`: the Kubernetes manifests
//! of `deploy/k8s/` against the API's schema.
//!
//! The Slurm daemons (munged, slurmctld, slurmd) are Debian's `slurm-wlm` and `munge`,
//! installed with apt-get when missing; they run as root from a configuration under
//! `target/slurm-check/` and are stopped at the end, whatever the outcome.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};

use crate::{build_ssil, run, say};

/// Work items of [`CONFIG`]: its 3 training towns and the test town.
const ITEMS: usize = 4;

/// Shards of the check's job array: one per work item, so that each shard has work.
const SHARDS: usize = ITEMS;

/// The smoke preset with three training towns.
const CONFIG: &str = "[simulate]\ntrain_towns = [\"town01\", \"town02\", \"town03\"]\n";

/// Every stage of a run directory: name → (key, outputs as `path=blake3`).
fn stages(run_dir: &Path) -> anyhow::Result<BTreeMap<String, (String, Vec<String>)>> {
    let mut found = BTreeMap::new();
    let mut stack = vec![run_dir.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).with_context(|| format!("{}: cannot list", dir.display()))? {
            let path = entry?.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "stage.json") {
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("{}: cannot read", path.display()))?;
                let v: serde_json::Value =
                    serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
                let name = v["stage"]
                    .as_str()
                    .with_context(|| format!("{}: no stage name", path.display()))?;
                let key = v["key"]
                    .as_str()
                    .with_context(|| format!("{}: no key", path.display()))?;
                let mut outputs: Vec<String> = v["outputs"]
                    .as_array()
                    .with_context(|| format!("{}: no outputs", path.display()))?
                    .iter()
                    .map(|o| {
                        format!(
                            "{}={}",
                            o["path"].as_str().unwrap_or("?"),
                            o["blake3"].as_str().unwrap_or("?")
                        )
                    })
                    .collect();
                outputs.sort();
                found.insert(name.to_owned(), (key.to_owned(), outputs));
            }
        }
    }
    Ok(found)
}

/// Compares two runs stage by stage; the error lists every difference.
fn same_stages(sharded: &Path, single: &Path) -> anyhow::Result<usize> {
    let (a, b) = (stages(sharded)?, stages(single)?);
    let mut diffs = Vec::new();
    for name in a
        .keys()
        .chain(b.keys())
        .collect::<std::collections::BTreeSet<_>>()
    {
        match (a.get(name), b.get(name)) {
            (Some(x), Some(y)) if x == y => {}
            (Some(x), Some(y)) if x.0 != y.0 => diffs.push(format!("{name}: keys differ")),
            (Some(_), Some(_)) => diffs.push(format!("{name}: outputs differ")),
            (Some(_), None) => diffs.push(format!("{name}: only in the sharded run")),
            (None, _) => diffs.push(format!("{name}: only in the single-process run")),
        }
    }
    if a.is_empty() {
        bail!("{}: no stages", sharded.display());
    }
    if !diffs.is_empty() {
        bail!(
            "the sharded run ({}) differs from the single-process run ({}): {}",
            sharded.display(),
            single.display(),
            diffs.join("; ")
        );
    }
    Ok(a.len())
}

fn have(program: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {program}")])
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn output(cmd: &mut Command) -> anyhow::Result<String> {
    let o = cmd.output().with_context(|| format!("cannot start {cmd:?}"))?;
    if !o.status.success() {
        bail!(
            "{cmd:?} failed with {}: {}",
            o.status,
            String::from_utf8_lossy(&o.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&o.stdout).into_owned())
}

/// The daemons this check started, stopped when dropped.
struct Daemons {
    pid_files: Vec<PathBuf>,
}

impl Drop for Daemons {
    fn drop(&mut self) {
        for f in self.pid_files.iter().rev() {
            if let Ok(pid) = std::fs::read_to_string(f) {
                let pid = pid.trim();
                if !pid.is_empty() {
                    let _ = Command::new("kill").arg(pid).status();
                }
            }
        }
        say("slurm-check: stopped the daemons it started");
    }
}

fn install_slurm() -> anyhow::Result<()> {
    if have("slurmctld") && have("slurmd") && have("munged") && have("sbatch") {
        return Ok(());
    }
    say("slurm-check: installing Debian's slurm-wlm and munge (apt-get)");
    let sudo = |args: &[&str]| {
        let mut c = if output(Command::new("id").arg("-u"))?.trim() == "0" {
            Command::new(args[0])
        } else {
            let mut c = Command::new("sudo");
            c.arg(args[0]);
            c
        };
        c.args(&args[1..]).env("DEBIAN_FRONTEND", "noninteractive");
        run(&mut c)
    };
    sudo(&["apt-get", "update", "-qq"])?;
    sudo(&[
        "apt-get",
        "install",
        "-y",
        "-qq",
        "--no-install-recommends",
        "slurm-wlm",
        "munge",
    ])?;
    Ok(())
}

/// Starts munged, slurmctld and slurmd for one node (this host) from a configuration in `dir`.
fn start_cluster(dir: &Path) -> anyhow::Result<(Daemons, PathBuf)> {
    let host = output(Command::new("hostname").arg("-s"))?.trim().to_owned();
    let cpus = std::thread::available_parallelism().map_or(2, std::num::NonZero::get);
    for sub in ["state", "spool", "munge", "log"] {
        std::fs::create_dir_all(dir.join(sub))?;
    }
    let mut daemons = Daemons { pid_files: vec![] };
    // munge: a key of our own, its socket and pid file under `dir`.
    let key = dir.join("munge/munge.key");
    if !key.is_file() {
        run(Command::new("dd")
            .args(["if=/dev/urandom", "bs=1024", "count=1", "status=none"])
            .arg(format!("of={}", key.display())))?;
        run(Command::new("chmod").arg("600").arg(&key))?;
    }
    let socket = dir.join("munge/munge.socket");
    let munge_pid = dir.join("munge/munged.pid");
    run(Command::new("munged")
        .arg("--force")
        .arg(format!("--key-file={}", key.display()))
        .arg(format!("--socket={}", socket.display()))
        .arg(format!("--pid-file={}", munge_pid.display()))
        .arg(format!("--log-file={}", dir.join("log/munged.log").display()))
        .arg(format!("--seed-file={}", dir.join("munge/munged.seed").display())))?;
    daemons.pid_files.push(munge_pid);
    let conf = dir.join("slurm.conf");
    let d = |s: &str| dir.join(s).display().to_string();
    std::fs::write(
        &conf,
        format!(
            "# Written by cargo xtask slurm-check: one node, this host.\n\
             ClusterName=ssil-check\nSlurmctldHost={host}\nSlurmUser=root\nSlurmdUser=root\n\
             AuthType=auth/munge\nAuthInfo=socket={socket}\nCredType=cred/munge\n\
             StateSaveLocation={state}\nSlurmdSpoolDir={spool}\n\
             SlurmctldPidFile={ctld_pid}\nSlurmdPidFile={d_pid}\n\
             SlurmctldLogFile={ctld_log}\nSlurmdLogFile={d_log}\n\
             ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nJobAcctGatherType=jobacct_gather/none\n\
             SelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\nMpiDefault=none\nReturnToService=2\n\
             MinJobAge=600\nSlurmctldPort=16817\nSlurmdPort=16818\n\
             NodeName={host} CPUs={cpus} State=UNKNOWN\n\
             PartitionName=check Nodes={host} Default=YES MaxTime=INFINITE State=UP\n",
            socket = socket.display(),
            state = d("state"),
            spool = d("spool"),
            ctld_pid = d("slurmctld.pid"),
            d_pid = d("slurmd.pid"),
            ctld_log = d("log/slurmctld.log"),
            d_log = d("log/slurmd.log"),
        ),
    )?;
    run(Command::new("slurmctld").arg("-f").arg(&conf).arg("-i"))?;
    daemons.pid_files.push(dir.join("slurmctld.pid"));
    run(Command::new("slurmd").arg("-f").arg(&conf))?;
    daemons.pid_files.push(dir.join("slurmd.pid"));
    // Wait for the node to come up.
    let started = Instant::now();
    loop {
        let state = Command::new("sinfo")
            .env("SLURM_CONF", &conf)
            .args(["-h", "-o", "%T"])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
            .unwrap_or_default();
        if state.starts_with("idle") {
            break;
        }
        if started.elapsed() > Duration::from_secs(60) {
            bail!(
                "slurm-check: the node did not come up in 60 s (state `{state}`; logs in {})",
                dir.join("log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    Ok((daemons, conf))
}

/// Waits for `job` to end; the error names its state and log when it did not complete.
fn wait_for(conf: &Path, job: &str, timeout: Duration) -> anyhow::Result<()> {
    let started = Instant::now();
    loop {
        let text = output(
            Command::new("scontrol")
                .env("SLURM_CONF", conf)
                .args(["show", "job", job]),
        )?;
        // An array job shows one record per task.
        let states: Vec<&str> = text
            .split_whitespace()
            .filter_map(|w| w.strip_prefix("JobState="))
            .collect();
        let codes: Vec<&str> = text
            .split_whitespace()
            .filter_map(|w| w.strip_prefix("ExitCode="))
            .collect();
        if !states.is_empty() && states.iter().all(|s| *s == "COMPLETED") {
            if codes.iter().any(|c| *c != "0:0") {
                bail!("slurm-check: job {job} completed with exit codes {codes:?}");
            }
            return Ok(());
        }
        if let Some(bad) = states.iter().find(|s| {
            !matches!(
                **s,
                "PENDING" | "RUNNING" | "COMPLETING" | "CONFIGURING" | "COMPLETED"
            )
        }) {
            bail!("slurm-check: job {job} ended {bad}:\n{text}");
        }
        if started.elapsed() > timeout {
            bail!(
                "slurm-check: job {job} did not finish in {} s:\n{text}",
                timeout.as_secs()
            );
        }
        std::thread::sleep(Duration::from_secs(2));
    }
}

/// `cargo xtask slurm-check`.
pub fn slurm_check(root: &Path) -> anyhow::Result<()> {
    let ssil = build_ssil(root)?;
    let base = root.join("target/slurm-check");
    let single = base.join("single");
    let sharded = base.join("sharded");
    for d in [&single, &sharded] {
        if d.exists() {
            std::fs::remove_dir_all(d).with_context(|| format!("{}: cannot clear", d.display()))?;
        }
    }
    std::fs::create_dir_all(&base).with_context(|| format!("{}: cannot create", base.display()))?;
    let config = base.join("towns.toml");
    std::fs::write(&config, CONFIG).with_context(|| format!("{}: cannot write", config.display()))?;
    let args = format!("--preset smoke --config {}", config.display());
    say("slurm-check: the smoke preset (3 training towns) in one process");
    run(Command::new(&ssil)
        .current_dir(root)
        .arg("pipeline")
        .args(args.split(' '))
        .arg("--out-dir")
        .arg(&single))?;
    install_slurm()?;
    let cluster = base.join("cluster");
    let (daemons, conf) = start_cluster(&cluster)?;
    let logs = base.join("logs");
    std::fs::create_dir_all(&logs)?;
    let env = |c: &mut Command| {
        c.current_dir(&logs)
            .env("SLURM_CONF", &conf)
            .env("SSIL", &ssil)
            .env("SSIL_RUN_DIR", &sharded)
            .env("SSIL_ARGS", &args);
    };
    say(&format!(
        "slurm-check: {SHARDS} data shards as a job array, then training and report"
    ));
    let mut array = Command::new("sbatch");
    env(&mut array);
    let array_job = output(
        array
            .args([
                "--parsable",
                &format!("--array=0-{}", SHARDS - 1),
                "--cpus-per-task=1",
            ])
            .arg("--export=ALL")
            .arg(root.join("deploy/slurm/data-array.sbatch")),
    )?;
    let array_job = array_job.trim().split(';').next().unwrap_or_default().to_owned();
    let mut train = Command::new("sbatch");
    env(&mut train);
    let train_job = output(
        train
            .arg("--parsable")
            .arg(format!("--dependency=afterok:{array_job}"))
            .arg("--export=ALL")
            .arg(root.join("deploy/slurm/train-report.sbatch")),
    )?;
    let train_job = train_job.trim().split(';').next().unwrap_or_default().to_owned();
    let limit = Duration::from_secs(1800);
    wait_for(&conf, &array_job, limit).with_context(|| format!("logs in {}", logs.display()))?;
    wait_for(&conf, &train_job, limit).with_context(|| format!("logs in {}", logs.display()))?;
    drop(daemons);
    let n = same_stages(&sharded, &single)?;
    if sharded.join("shard-plan.json").exists() {
        bail!("slurm-check: the gathering run left shard-plan.json behind");
    }
    if !sharded.join("report.md").is_file() {
        bail!("slurm-check: the training job wrote no report.md");
    }
    say(&format!(
        "slurm-check: the sharded run equals the single-process run: {n} stages, same keys and outputs"
    ));
    Ok(())
}

/// `cargo xtask bench shards [--rounds R]`: the data stages (simulation, odometry, labels,
/// frames) of the smoke preset with three training towns (four work items), as 1, 2, … up to
/// the core count of shard processes at once with one thread each, and as one process using
/// every core; rounds interleaved; prints the median wall time, the throughput in work items
/// per minute and the speed-up over one single-threaded shard.
pub fn bench_shards(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let rounds: usize = crate::bench::flag(args, "--rounds").map_or(Ok(3), str::parse)?;
    let ssil = build_ssil(root)?;
    let cores = std::thread::available_parallelism().map_or(2, std::num::NonZero::get);
    let base = root.join("target/bench-shards");
    std::fs::create_dir_all(&base).with_context(|| format!("{}: cannot create", base.display()))?;
    let config = base.join("towns.toml");
    std::fs::write(&config, CONFIG).with_context(|| format!("{}: cannot write", config.display()))?;
    // (shard processes, threads each)
    let mut setups: Vec<(usize, usize)> = (1..=cores).map(|n| (n, 1)).collect();
    if cores > 1 {
        setups.push((1, cores));
    }
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); setups.len()];
    for round in 0..rounds {
        for (i, &(shards, threads)) in setups.iter().enumerate() {
            let out = base.join("run");
            if out.exists() {
                std::fs::remove_dir_all(&out).with_context(|| format!("{}: cannot clear", out.display()))?;
            }
            let started = Instant::now();
            let children: Vec<_> = (0..shards)
                .map(|index| {
                    Command::new(&ssil)
                        .args(["pipeline", "--preset", "smoke", "--config"])
                        .arg(&config)
                        .arg("--out-dir")
                        .arg(&out)
                        .args(["--shard", &format!("{index}/{shards}")])
                        .env("RAYON_NUM_THREADS", threads.to_string())
                        .stdout(Stdio::null())
                        .stderr(Stdio::piped())
                        .spawn()
                        .with_context(|| format!("cannot start {}", ssil.display()))
                })
                .collect::<anyhow::Result<_>>()?;
            for child in children {
                let o = child.wait_with_output()?;
                if !o.status.success() {
                    bail!(
                        "bench shards: a shard failed: {}",
                        String::from_utf8_lossy(&o.stderr).trim()
                    );
                }
            }
            let s = started.elapsed().as_secs_f64();
            say(&format!(
                "round {}/{rounds}: {shards} shard(s) × {threads} thread(s): {s:.1} s",
                round + 1
            ));
            times[i].push(s);
        }
    }
    let items = ITEMS as f64;
    let base_s = crate::bench::median(times[0].clone());
    let mut table = format!(
        "data stages of the smoke preset, 3 training towns + the test town (4 work items), {cores} cores, \
         median of {rounds} rounds\n\n| shards | threads each | wall s | items / min | speed-up |\n|---|---|---|---|---|\n"
    );
    for (&(shards, threads), t) in setups.iter().zip(&times) {
        let m = crate::bench::median(t.clone());
        table.push_str(&format!(
            "| {shards} | {threads} | {m:.1} | {:.1} | {:.2}× |\n",
            items * 60.0 / m,
            base_s / m
        ));
    }
    #[allow(clippy::print_stdout)]
    {
        print!("{table}");
    }
    Ok(())
}

/// `cargo xtask k8s-check`: `deploy/k8s/*.yaml` against the Kubernetes API's JSON schema
/// (PyPI's kubernetes-validate, strict: unknown fields are errors), in a venv under `target/`.
pub fn k8s_check(root: &Path) -> anyhow::Result<()> {
    let venv = root.join("target/venv-k8s");
    let tool = venv.join("bin/kubernetes-validate");
    if !tool.is_file() {
        say("creating target/venv-k8s with kubernetes-validate from PyPI");
        run(Command::new("python3").args(["-m", "venv"]).arg(&venv))?;
        run(Command::new(venv.join("bin/pip")).args(["install", "--quiet", "kubernetes-validate==1.37.0"]))?;
    }
    let dir = root.join("deploy/k8s");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("{}: cannot list", dir.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    files.retain(|p| p.extension().is_some_and(|e| e == "yaml"));
    files.sort();
    if files.is_empty() {
        bail!("{}: no manifests", dir.display());
    }
    run(Command::new(&tool).arg("--strict").args(&files))?;
    say(&format!("k8s-check: {} manifests valid", files.len()));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_stage(dir: &Path, name: &str, key: &str, blake: &str) {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).expect("mkdir");
        let json = serde_json::json!({
            "stage": name, "key": key,
            "outputs": [{"path": "a.csv", "bytes": 3, "blake3": blake}],
            "summary": null
        });
        std::fs::write(d.join("stage.json"), json.to_string()).expect("write");
    }

    /// Every script of `deploy/slurm/` parses (`bash -n`): a quote inside `${VAR:?message}`
    /// once broke the array script only when Slurm ran it.
    #[test]
    fn the_slurm_scripts_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/slurm");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).expect("deploy/slurm") {
            let path = entry.expect("entry").path();
            let o = Command::new("bash").arg("-n").arg(&path).output().expect("bash");
            assert!(
                o.status.success(),
                "{}: {}",
                path.display(),
                String::from_utf8_lossy(&o.stderr)
            );
            n += 1;
        }
        assert_eq!(n, 3, "data-array.sbatch, train-report.sbatch, submit.sh");
    }

    #[test]
    fn runs_compare_by_stage_key_and_output_hashes() {
        let base = std::env::temp_dir().join(format!("xtask-cluster-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let (a, b) = (base.join("a"), base.join("b"));
        for d in [&a, &b] {
            write_stage(d, "labels/d0", "k0", "h0");
            write_stage(d, "train/m", "k1", "h1");
        }
        assert_eq!(same_stages(&a, &b).expect("same"), 2);
        write_stage(&b, "train/m", "k1", "other");
        let e = same_stages(&a, &b).expect_err("outputs").to_string();
        assert!(e.contains("train/m: outputs differ"), "{e}");
        write_stage(&b, "train/m", "k2", "h1");
        write_stage(&b, "open-loop/m", "k3", "h3");
        let e = same_stages(&a, &b).expect_err("keys").to_string();
        assert!(
            e.contains("train/m: keys differ") && e.contains("open-loop/m: only in the single"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&base);
    }
}
