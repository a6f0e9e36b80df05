//! Stage caching: each stage's outputs are kept under its own directory with a manifest, keyed
//! by a content hash of its inputs and configuration.
//!
//! * The **key** of a stage is the BLAKE3 hash of its name, its configuration (as JSON) and the
//!   content hashes of its input files (the manifests of the stages it reads from carry them),
//!   so changing a setting or an upstream output redoes exactly the stages downstream of it.
//! * A stage is **done** when `stage.json` exists, holds the same key, and every output it
//!   lists is present with the recorded size; then it is skipped and its summary reused.
//! * Otherwise the stage runs. Its directory is wiped first unless `stage.key` holds the same
//!   key: then an earlier run of this very stage was interrupted, and the body may resume from
//!   what it left (training resumes from its last checkpoint this way). Outputs are written
//!   atomically; `stage.json` is written last, so a killed stage is never taken for done.

use std::io::Read as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::fsio::{read_text, write_atomic};

/// One output file of a stage.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputFile {
    /// Path relative to the stage directory.
    pub path: String,
    /// Size, bytes.
    pub bytes: u64,
    /// BLAKE3 of the content, hex.
    pub blake3: String,
}

#[derive(Debug, Serialize, Deserialize)]
struct Manifest<T> {
    stage: String,
    key: String,
    outputs: Vec<OutputFile>,
    summary: T,
}

/// A finished stage: where its outputs are, their hashes and its summary.
#[derive(Debug, Clone)]
pub struct Done<T> {
    /// The stage directory.
    pub dir: PathBuf,
    /// The outputs, relative to `dir`.
    pub outputs: Vec<OutputFile>,
    /// What the stage reported.
    pub summary: T,
    /// Whether it was taken from the cache.
    pub cached: bool,
}

impl<T> Done<T> {
    /// The absolute path of an output.
    #[must_use]
    pub fn path(&self, relative: &str) -> PathBuf {
        self.dir.join(relative)
    }

    /// The content hashes of the outputs, for the keys of later stages.
    #[must_use]
    pub fn hashes(&self) -> Vec<String> {
        self.outputs
            .iter()
            .map(|o| format!("{}={}", o.path, o.blake3))
            .collect()
    }
}

/// What the body of a stage gets.
pub struct StageCtx {
    /// The stage directory (exists).
    pub dir: PathBuf,
    /// Whether an interrupted run of the same stage (same key) left its files here.
    pub resuming: bool,
}

/// The BLAKE3 hash of a file's content, hex.
///
/// # Errors
/// When the file cannot be read (the error names it).
pub fn hash_file(path: &Path) -> anyhow::Result<(u64, String)> {
    let mut file = std::fs::File::open(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut hasher = blake3::Hasher::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut bytes = 0u64;
    loop {
        let n = file
            .read(&mut buf)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        if n == 0 {
            break;
        }
        bytes += n as u64;
        hasher.update(&buf[..n]);
    }
    Ok((bytes, hasher.finalize().to_hex().to_string()))
}

/// The key of stage `name` from its configuration and the hashes of its inputs.
///
/// # Errors
/// When the configuration cannot be serialised.
pub fn key(name: &str, config: &impl Serialize, input_hashes: &[String]) -> anyhow::Result<String> {
    let mut h = blake3::Hasher::new();
    h.update(b"ssil-stage-v1\0");
    h.update(name.as_bytes());
    h.update(b"\0");
    h.update(serde_json::to_string(config)?.as_bytes());
    for i in input_hashes {
        h.update(b"\0");
        h.update(i.as_bytes());
    }
    Ok(h.finalize().to_hex().to_string())
}

fn done_from_disk<T: DeserializeOwned>(dir: &Path, key: &str) -> Option<Done<T>> {
    let text = read_text(&dir.join("stage.json")).ok()?;
    let m: Manifest<T> = serde_json::from_str(&text).ok()?;
    if m.key != key {
        return None;
    }
    let intact = m
        .outputs
        .iter()
        .all(|o| std::fs::metadata(dir.join(&o.path)).is_ok_and(|md| md.is_file() && md.len() == o.bytes));
    intact.then(|| Done {
        dir: dir.to_path_buf(),
        outputs: m.outputs,
        summary: m.summary,
        cached: true,
    })
}

/// Runs stage `name` in `dir` unless it is done with this `key` (see the module docs). The
/// body returns its summary and its output files (paths inside the stage directory).
///
/// # Errors
/// What the body returns, or a file error naming the path.
pub fn run<T, F>(name: &str, dir: &Path, key: &str, body: F) -> anyhow::Result<Done<T>>
where
    T: Serialize + DeserializeOwned,
    F: FnOnce(&StageCtx) -> anyhow::Result<(T, Vec<PathBuf>)>,
{
    if let Some(done) = done_from_disk(dir, key) {
        tracing::info!(stage = name, "cached");
        return Ok(done);
    }
    let key_file = dir.join("stage.key");
    let resuming = std::fs::read_to_string(&key_file).is_ok_and(|k| k.trim() == key);
    if !resuming && dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("{}: cannot clear", dir.display()))?;
    }
    let _ = std::fs::remove_file(dir.join("stage.json"));
    write_atomic(&key_file, key.as_bytes())?;
    let ctx = StageCtx {
        dir: dir.to_path_buf(),
        resuming,
    };
    let (summary, files) = body(&ctx).with_context(|| format!("stage {name}"))?;
    let mut outputs = Vec::with_capacity(files.len());
    for f in files {
        let rel = f.strip_prefix(dir).with_context(|| {
            format!(
                "stage {name}: output {} is outside {}",
                f.display(),
                dir.display()
            )
        })?;
        let (bytes, blake3) = hash_file(&f)?;
        outputs.push(OutputFile {
            path: rel.to_string_lossy().into_owned(),
            bytes,
            blake3,
        });
    }
    let manifest = Manifest {
        stage: name.to_owned(),
        key: key.to_owned(),
        outputs,
        summary,
    };
    write_atomic(
        &dir.join("stage.json"),
        serde_json::to_string_pretty(&manifest)?.as_bytes(),
    )?;
    Ok(Done {
        dir: dir.to_path_buf(),
        outputs: manifest.outputs,
        summary: manifest.summary,
        cached: false,
    })
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;

    use super::*;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ssil-stage-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_done_stage_is_skipped_and_a_changed_input_or_output_redoes_it() {
        let dir = tmp("cache");
        let runs = Cell::new(0);
        let body = |ctx: &StageCtx| {
            runs.set(runs.get() + 1);
            let f = ctx.dir.join("out.txt");
            write_atomic(&f, b"hello")?;
            Ok((42u32, vec![f]))
        };
        let k1 = key("s", &1, &["a=1".into()]).expect("key");
        let d = run("s", &dir, &k1, body).expect("run");
        assert!(!d.cached);
        assert_eq!(d.outputs[0].bytes, 5);
        assert_eq!(d.outputs[0].blake3, blake3::hash(b"hello").to_hex().to_string());
        let d = run("s", &dir, &k1, body).expect("rerun");
        assert!(d.cached && d.summary == 42 && runs.get() == 1);
        // Another input hash: a new key, the stage runs again.
        let k2 = key("s", &1, &["a=2".into()]).expect("key");
        assert_ne!(k1, k2);
        run("s", &dir, &k2, body).expect("new key");
        assert_eq!(runs.get(), 2);
        // A truncated output is not taken for done.
        std::fs::write(dir.join("out.txt"), b"he").expect("truncate");
        run("s", &dir, &k2, body).expect("damaged");
        assert_eq!(runs.get(), 3);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_interrupted_stage_resumes_with_its_files_and_a_new_key_starts_clean() {
        let dir = tmp("resume");
        let k = key("t", &"cfg", &[]).expect("key");
        let failed: anyhow::Result<Done<()>> = run("t", &dir, &k, |ctx| {
            assert!(!ctx.resuming);
            write_atomic(&ctx.dir.join("partial"), b"step 5")?;
            anyhow::bail!("interrupted")
        });
        assert!(failed.is_err());
        let d = run("t", &dir, &k, |ctx| {
            assert!(ctx.resuming, "same key: resume");
            assert_eq!(std::fs::read(ctx.dir.join("partial"))?, b"step 5");
            Ok(((), vec![]))
        })
        .expect("resume");
        assert!(!d.cached);
        let k2 = key("t", &"other", &[]).expect("key");
        run("t", &dir, &k2, |ctx| {
            assert!(
                !ctx.resuming && !ctx.dir.join("partial").exists(),
                "stale files cleared"
            );
            Ok(((), vec![]))
        })
        .expect("new key");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
