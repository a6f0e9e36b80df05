//! Sharded data stages: `ssil pipeline --shard I/N` runs only shard I's work items of the data
//! stages (simulation, labels, frames) into the shared stage cache and stops; a run without
//! `--shard` over the same directory then finds every shard's outputs and goes on to training
//! and the report.
//!
//! * **Work items.** A synthetic run's items are its towns (a town's simulation and the labels
//!   and frames of its drives; the test town last), a recorded run's are its scenes (training
//!   scenes in order, then the test scenes). Item j belongs to shard `j mod N`: by order, so
//!   the assignment is the same on every machine and for every rerun.
//! * **The run's plan.** The first shard to start writes `shard-plan.json` in the run
//!   directory: the shard count and a key of everything the shards must agree on (the
//!   settings, the data's identity and the program's code fingerprint). Every later shard
//!   checks it and stops with an error naming both keys when they differ, so shards built from
//!   other code or started with other settings never mix their outputs in one run. The run
//!   without `--shard` removes the plan when it has finished.
//! * **Concurrency.** Each stage is claimed with an exclusive lock on `<stage>.lock`
//!   ([`super::stage::Runner`]), which the kernel drops when its holder dies, so a shard killed
//!   mid-stage never blocks the others; its half-written stage is redone.
//!
//! What this module does not do: start processes or talk to a scheduler (`deploy/slurm/` and
//! `deploy/k8s/` do).

use std::fmt;
use std::io::{Read as _, Seek as _, Write as _};
use std::path::Path;
use std::str::FromStr;

use anyhow::{Context as _, bail};
use serde::{Deserialize, Serialize};

/// Shard `index` of `count` (0-based: `0/4` … `3/4`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which shard, `0..count`.
    pub index: usize,
    /// How many shards.
    pub count: usize,
}

impl Shard {
    /// Whether work item `item` (its position in the run's list of items) is this shard's.
    #[must_use]
    pub const fn owns(self, item: usize) -> bool {
        item % self.count == self.index
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl FromStr for Shard {
    type Err = String;

    /// `I/N` with `0 ≤ I < N`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("--shard {s}: expected I/N, for example 0/4"))?;
        let index: usize = i
            .trim()
            .parse()
            .map_err(|_| format!("--shard {s}: `{i}` is not a shard number"))?;
        let count: usize = n
            .trim()
            .parse()
            .map_err(|_| format!("--shard {s}: `{n}` is not a shard count"))?;
        if count == 0 {
            return Err(format!("--shard {s}: the shard count must be at least 1"));
        }
        if index >= count {
            return Err(format!(
                "--shard {s}: shards are numbered 0 to {} (0-based, as SLURM_ARRAY_TASK_ID from --array=0-{} \
                 and JOB_COMPLETION_INDEX)",
                count - 1,
                count - 1
            ));
        }
        Ok(Self { index, count })
    }
}

/// What every shard of one run must agree on, as kept in `shard-plan.json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardPlan {
    /// How many shards.
    pub count: usize,
    /// BLAKE3 of the settings, the data's identity and the program's code fingerprint.
    pub key: String,
}

/// The plan file of a run directory.
pub const PLAN_FILE: &str = "shard-plan.json";

/// Checks `plan` against the run's `shard-plan.json`, writing it when it is the first shard
/// there. The file is read and written under an exclusive lock, so shards starting at once
/// agree on one plan.
///
/// # Errors
/// When the recorded plan differs (the error names both), or on IO failures (naming the file).
pub fn claim_plan(out: &Path, shard: Shard, plan: &ShardPlan) -> anyhow::Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("{}: cannot create", out.display()))?;
    let path = out.join(PLAN_FILE);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("{}: cannot open", path.display()))?;
    file.lock()
        .with_context(|| format!("{}: cannot lock", path.display()))?;
    let mut text = String::new();
    file.read_to_string(&mut text)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    if text.trim().is_empty() {
        let json = serde_json::to_string_pretty(plan)?;
        file.rewind()
            .and_then(|()| file.write_all(json.as_bytes()))
            .and_then(|()| file.sync_all())
            .with_context(|| format!("{}: cannot write", path.display()))?;
        return Ok(());
    }
    let recorded: ShardPlan = serde_json::from_str(&text).with_context(|| {
        format!(
            "{}: not a shard plan (delete it to start a new sharded run)",
            path.display()
        )
    })?;
    if recorded.count != plan.count {
        bail!(
            "--shard {shard}: {} was written by a run of {} shards; this one has {}. Use the same count, or another \
             --out-dir (or delete the file to start a new sharded run)",
            path.display(),
            recorded.count,
            plan.count
        );
    }
    if recorded.key != plan.key {
        bail!(
            "--shard {shard}: the shards disagree on the run's key: {} holds {} and this shard's is {}. Its settings, \
             data or code differ from those of the shards before it: run every shard with the same build, preset, \
             --config and data, or use another --out-dir (or delete the file to start a new sharded run)",
            path.display(),
            recorded.key,
            plan.key
        );
    }
    Ok(())
}

/// Removes the run's plan (after a run without `--shard` has gathered every shard's outputs).
///
/// # Errors
/// When it exists and cannot be removed.
pub fn finish_plan(out: &Path) -> anyhow::Result<()> {
    let path = out.join(PLAN_FILE);
    match std::fs::remove_file(&path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("{}: cannot remove", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ssil-shard-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn shards_parse_zero_based_and_reject_bad_counts() {
        assert_eq!("2/4".parse::<Shard>(), Ok(Shard { index: 2, count: 4 }));
        assert_eq!(" 0 / 1 ".parse::<Shard>(), Ok(Shard { index: 0, count: 1 }));
        for bad in ["4/4", "1/0", "a/2", "1", "1/b", "-1/2"] {
            let e = bad.parse::<Shard>().expect_err(bad);
            assert!(e.starts_with(&format!("--shard {bad}")), "{e}");
        }
        assert!("4/4".parse::<Shard>().expect_err("4/4").contains("0 to 3"));
    }

    #[test]
    fn every_item_has_exactly_one_shard_by_order() {
        for count in 1..6 {
            for item in 0..20 {
                let owners: Vec<usize> = (0..count)
                    .filter(|&index| Shard { index, count }.owns(item))
                    .collect();
                assert_eq!(owners, vec![item % count]);
            }
        }
    }

    #[test]
    fn the_first_shard_writes_the_plan_and_a_disagreeing_one_is_refused() {
        let dir = tmp("plan");
        let plan = ShardPlan {
            count: 3,
            key: "abc".into(),
        };
        let s = |index| Shard { index, count: 3 };
        claim_plan(&dir, s(1), &plan).expect("first");
        claim_plan(&dir, s(0), &plan).expect("same plan");
        let other_key = ShardPlan {
            key: "def".into(),
            ..plan.clone()
        };
        let e = claim_plan(&dir, s(2), &other_key)
            .expect_err("other key")
            .to_string();
        assert!(
            e.contains("abc") && e.contains("def") && e.contains(PLAN_FILE),
            "{e}"
        );
        let other_count = ShardPlan {
            count: 4,
            ..plan.clone()
        };
        let e = claim_plan(&dir, Shard { index: 0, count: 4 }, &other_count)
            .expect_err("other count")
            .to_string();
        assert!(e.contains("3 shards"), "{e}");
        finish_plan(&dir).expect("finish");
        assert!(!dir.join(PLAN_FILE).exists());
        claim_plan(&dir, s(2), &other_key).expect("a new run after the old one finished");
        finish_plan(&dir).expect("finish twice");
        finish_plan(&dir).expect("nothing to remove");
    }

    #[test]
    fn a_damaged_plan_file_is_named() {
        let dir = tmp("damaged");
        std::fs::create_dir_all(&dir).expect("mkdir");
        std::fs::write(dir.join(PLAN_FILE), "not json").expect("write");
        let plan = ShardPlan {
            count: 2,
            key: "k".into(),
        };
        let e = format!(
            "{:#}",
            claim_plan(&dir, Shard { index: 0, count: 2 }, &plan).expect_err("damaged")
        );
        assert!(e.contains(PLAN_FILE) && e.contains("not a shard plan"), "{e}");
    }
}
