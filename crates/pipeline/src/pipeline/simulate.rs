//! The simulate stage: the expert drives a town and its runs are recorded as ROS 2 MCAP.

use std::path::{Path, PathBuf};

use anyhow::Context as _;

use super::stage::{Done, Runner, say};
use crate::fsio::read_text;
use crate::simulate_cmd::{RunSummary, SimulateArgs, ViewsFile, simulate};

/// The simulate stage `name`: `args` (their `out` ignored) drive the expert and record MCAP
/// into the stage directory; the stage is keyed by the arguments.
///
/// # Errors
/// On simulator or IO failures, or a drive that recorded nothing.
pub fn stage(runner: &Runner, name: &str, args: &SimulateArgs) -> anyhow::Result<Done<Vec<RunSummary>>> {
    let done = runner.run(name, args, &[], |ctx| {
        let runs = simulate(&SimulateArgs {
            out: ctx.dir.clone(),
            ..args.clone()
        })?;
        let mut files = Vec::new();
        for r in &runs {
            files.push(r.bag.clone());
            files.extend(r.perturbation.clone());
            if let Some(v) = &r.views {
                files.push(v.clone());
                files.extend(view_bags(v)?);
            }
        }
        Ok((runs, files))
    })?;
    let frames: usize = done.summary.iter().map(|r| r.frames).sum();
    let rc =
        done.summary.iter().map(|r| r.route_completion_pct).sum::<f64>() / done.summary.len().max(1) as f64;
    say(
        name,
        &done,
        &format!(
            "{} drive(s), {frames} frames, vehicle {}, expert RC {rc:.1} %",
            done.summary.len(),
            args.vehicle
        ),
    );
    let perturbed: usize = done.summary.iter().map(|r| r.perturbed_frames).sum();
    if perturbed > 0 {
        tracing::info!(stage = name, perturbed, "frames inside perturbation pulses");
    }
    if done.summary.is_empty() {
        return Err(anyhow::anyhow!("{name}: recorded no drive")).context("simulate");
    }
    Ok(done)
}

/// The view bags a `views.json` names (beside it).
///
/// # Errors
/// When the file cannot be read or is malformed.
pub fn view_bags(views_json: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let record: ViewsFile = serde_json::from_str(&read_text(views_json)?)
        .with_context(|| format!("{}: malformed", views_json.display()))?;
    let dir = views_json.parent().unwrap_or_else(|| Path::new("."));
    Ok(record.bags.iter().map(|b| dir.join(b)).collect())
}

/// One recorded drive of a simulate stage: the bag and its content hash, and the perturbation
/// record with its hash when the drive was perturbed.
#[derive(Debug, Clone)]
pub struct Drive {
    /// The bag.
    pub bag: PathBuf,
    /// Its hash (as [`Done::hashes`]).
    pub hash: String,
    /// `<bag>.perturbation.json` and its hash.
    pub perturbation: Option<(PathBuf, String)>,
    /// `<bag>.views.json` and the hashes of it and of every view bag, when the drive has
    /// extra views.
    pub views: Option<(PathBuf, Vec<String>)>,
}

/// The drives of a finished simulate stage.
///
/// # Errors
/// When a drive's file is not among the stage's outputs.
pub fn drives(done: &Done<Vec<RunSummary>>) -> anyhow::Result<Vec<Drive>> {
    // The summary holds the paths the stage wrote, which name the run directory of that run.
    // A drive's files lie in the stage directory itself, so they are found there by name: a
    // run directory that was moved or copied keeps working.
    let local = |p: &Path| -> anyhow::Result<PathBuf> {
        let name = p
            .file_name()
            .with_context(|| format!("stage {}: {} names no file", done.name, p.display()))?;
        Ok(done.dir.join(name))
    };
    let rel = |p: &Path| -> anyhow::Result<String> {
        Ok(p.strip_prefix(&done.dir)
            .with_context(|| format!("{} is outside {}", p.display(), done.dir.display()))?
            .to_string_lossy()
            .into_owned())
    };
    done.summary
        .iter()
        .map(|r| {
            let perturbation = match &r.perturbation {
                Some(p) => {
                    let p = local(p)?;
                    let hash = done.hash_of(&rel(&p)?)?;
                    Some((p, hash))
                }
                None => None,
            };
            let views = match &r.views {
                Some(v) => {
                    let v = local(v)?;
                    let mut hashes = vec![done.hash_of(&rel(&v)?)?];
                    for b in view_bags(&v)? {
                        hashes.push(done.hash_of(&rel(&b)?)?);
                    }
                    Some((v, hashes))
                }
                None => None,
            };
            let bag = local(&r.bag)?;
            Ok(Drive {
                hash: done.hash_of(&rel(&bag)?)?,
                bag,
                perturbation,
                views,
            })
        })
        .collect()
}
