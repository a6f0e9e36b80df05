//! Stage caching: each stage's outputs are kept under its own directory with a manifest, keyed
//! by a content hash of its inputs, its configuration and the code that computes it.
//!
//! * The **key** of a stage is the BLAKE3 hash of its name, its configuration (as JSON), the
//!   content hashes of its input files (the manifests of the stages it reads from carry them)
//!   and the fingerprint of its code ([`super::code`]), so changing a setting, an upstream
//!   output or the code redoes exactly the stages downstream of it. Nothing of the checkout's
//!   path, the machine or the time enters it.
//! * A stage is **done** when `stage.json` exists, holds the same key, and every output it
//!   lists is present with the recorded size; then it is skipped and its summary reused.
//! * Otherwise the stage runs, and the [`Runner`] says why: new, settings changed, an input
//!   changed, code changed (naming the crates and files), interrupted, damaged outputs, or
//!   forced (`--rebuild`). Its directory is wiped first unless `stage.key` holds the same key:
//!   then an earlier run of this very stage was interrupted, and the body may resume from what
//!   it left (training resumes from its last checkpoint this way). Outputs are written
//!   atomically; `stage.json` is written last, so a killed stage is never taken for done.
//! * `stage.json` also records what made it: the `ssil` version, the stage's code fingerprint
//!   and its parts, and the git commit of the build (for people; never part of a key).

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context as _;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::code::{self, Fingerprint, StageKind};
use crate::code_index::Index;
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

/// What made a stage's outputs (recorded in `stage.json`, shown when they are reused).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MadeBy {
    /// `ssil --version`.
    pub ssil_version: String,
    /// The stage's code fingerprint (hex).
    pub code: String,
    /// The git commit of the build, with `-dirty` when tracked files differed from it.
    pub git: Option<String>,
    /// Wall time of the stage's run, seconds (this run only: a resumed stage counts from its
    /// resumption).
    #[serde(default)]
    pub wall_s: Option<f64>,
}

impl MadeBy {
    fn now(fingerprint: &Fingerprint) -> Self {
        Self {
            ssil_version: env!("CARGO_PKG_VERSION").to_owned(),
            code: fingerprint.hex.clone(),
            git: git_describe(),
            wall_s: None,
        }
    }
}

/// The build's git commit, `-dirty` appended when tracked files differed from it.
#[must_use]
pub fn git_describe() -> Option<String> {
    code::GIT_COMMIT.map(|c| format!("{c}{}", if code::GIT_DIRTY { "-dirty" } else { "" }))
}

/// The parts a key was made from, kept to say why a later key differs.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct KeyParts {
    /// BLAKE3 of the configuration JSON.
    pub config: String,
    /// BLAKE3 of the input hashes.
    pub inputs: String,
    /// The code fingerprint's parts.
    pub code: BTreeMap<String, String>,
}

#[derive(Debug, Serialize, Deserialize)]
struct Manifest<T> {
    stage: String,
    key: String,
    outputs: Vec<OutputFile>,
    summary: T,
    #[serde(default)]
    made_by: Option<MadeBy>,
    #[serde(default)]
    parts: Option<KeyParts>,
}

/// What can be read of any manifest, whatever its summary's type.
#[derive(Debug, Deserialize)]
struct ManifestHead {
    key: String,
    #[serde(default)]
    made_by: Option<MadeBy>,
    #[serde(default)]
    parts: Option<KeyParts>,
}

/// A finished stage: where its outputs are, their hashes and its summary.
#[derive(Debug, Clone)]
pub struct Done<T> {
    /// The stage's name (`train/pilotnet-caca-sil`).
    pub name: String,
    /// The stage directory.
    pub dir: PathBuf,
    /// The outputs, relative to `dir`.
    pub outputs: Vec<OutputFile>,
    /// What the stage reported.
    pub summary: T,
    /// Whether it was taken from the cache.
    pub cached: bool,
    /// What made the outputs.
    pub made_by: Option<MadeBy>,
    /// Why it ran (`None` when cached).
    pub redo_reason: Option<String>,
    /// A dry run found it stale: these are the outputs of an older run, listed, not reused.
    pub stale: bool,
}

impl<T> Done<T> {
    /// The absolute path of an output.
    #[must_use]
    pub fn path(&self, relative: &str) -> PathBuf {
        self.dir.join(relative)
    }

    /// The content hashes of the outputs named by stage and path (`labels/x/targets.json=…`),
    /// for the keys of later stages.
    #[must_use]
    pub fn hashes(&self) -> Vec<String> {
        self.outputs.iter().map(|o| token(&self.name, o)).collect()
    }

    /// [`Self::hashes`] of one output.
    ///
    /// # Errors
    /// When the stage has no such output.
    pub fn hash_of(&self, relative: &str) -> anyhow::Result<String> {
        self.outputs
            .iter()
            .find(|o| o.path == relative)
            .map(|o| token(&self.name, o))
            .with_context(|| format!("stage {}: no output {relative}", self.name))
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

/// The key of a stage and the parts it was made from.
///
/// # Errors
/// When the configuration cannot be serialised.
pub fn key(
    name: &str,
    config: &impl Serialize,
    input_hashes: &[String],
    code: &Fingerprint,
) -> anyhow::Result<(String, KeyParts)> {
    let config_json = serde_json::to_string(config)?;
    let mut inputs = blake3::Hasher::new();
    for i in input_hashes {
        inputs.update(i.as_bytes());
        inputs.update(b"\0");
    }
    let mut h = blake3::Hasher::new();
    h.update(b"ssil-stage-v2\0");
    h.update(name.as_bytes());
    h.update(b"\0");
    h.update(config_json.as_bytes());
    for i in input_hashes {
        h.update(b"\0");
        h.update(i.as_bytes());
    }
    h.update(b"\0code\0");
    h.update(code.hex.as_bytes());
    let parts = KeyParts {
        config: blake3::hash(config_json.as_bytes()).to_hex().to_string(),
        inputs: inputs.finalize().to_hex().to_string(),
        code: code.parts.clone(),
    };
    Ok((h.finalize().to_hex().to_string(), parts))
}

/// Which stages `--rebuild` forces.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Rebuild {
    /// Every stage.
    All,
    /// Stages whose name is this or starts with it and `/` (`train` or
    /// `train/pilotnet-caca-sil`).
    Stage(String),
}

impl Rebuild {
    /// Parses `all` or a stage name whose first part names a kind of stage.
    ///
    /// # Errors
    /// For a name of no kind of stage (the error lists them).
    pub fn parse(s: &str) -> anyhow::Result<Self> {
        if s == "all" {
            return Ok(Self::All);
        }
        let s = s.trim_end_matches('/');
        if StageKind::of_name(s).is_none() {
            anyhow::bail!(
                "--rebuild {s}: not a stage (all, or a name starting with {})",
                StageKind::ALL.map(StageKind::prefix).join(", ")
            );
        }
        Ok(Self::Stage(s.to_owned()))
    }

    fn matches(&self, name: &str) -> bool {
        match self {
            Self::All => true,
            Self::Stage(s) => name == s || name.strip_prefix(s.as_str()).is_some_and(|r| r.starts_with('/')),
        }
    }
}

/// The error that ends a `--dry-run` at a stage that has never run: nothing downstream of it
/// can be keyed.
#[derive(Debug)]
pub struct NotYetRun(pub String);

impl std::fmt::Display for NotYetRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} has not run yet", self.0)
    }
}

impl std::error::Error for NotYetRun {}

fn token(stage: &str, o: &OutputFile) -> String {
    format!("{stage}/{}={}", o.path, o.blake3)
}

/// What a stage found on disk.
enum Found<T> {
    Done(Done<T>),
    /// Must run, for this reason; an old manifest's summary and outputs when readable.
    Redo(String, Option<Done<T>>),
}

/// Runs the stages of one pipeline run in its output directory: the code index the keys
/// fingerprint, `--rebuild` and `--dry-run`.
pub struct Runner {
    /// The run's directory.
    pub out: PathBuf,
    index: Index,
    rebuild: Option<Rebuild>,
    dry_run: bool,
    /// Output hashes of stages forced or (in a dry run) stale: whoever reads them is too.
    tainted: Mutex<BTreeSet<String>>,
    rebuild_matched: AtomicBool,
    times: Mutex<Vec<StageTime>>,
}

/// How long one stage of a run took.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageTime {
    /// The stage's name.
    pub name: String,
    /// Whether this run reused it.
    pub cached: bool,
    /// Its wall time when it was made, seconds (`None`: made by code that did not record it).
    pub wall_s: Option<f64>,
}

impl Runner {
    /// A runner over `out` keyed by `index` (normally [`code::embedded`]).
    #[must_use]
    pub fn new(out: PathBuf, index: Index, rebuild: Option<Rebuild>, dry_run: bool) -> Self {
        Self {
            out,
            index,
            rebuild,
            dry_run,
            tainted: Mutex::new(BTreeSet::new()),
            rebuild_matched: AtomicBool::new(false),
            times: Mutex::new(Vec::new()),
        }
    }

    /// Every stage this run went through so far, in order, with its wall time.
    #[must_use]
    pub fn times(&self) -> Vec<StageTime> {
        self.times
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }

    /// Whether this is a dry run (nothing runs; statuses are printed).
    #[must_use]
    pub const fn dry_run(&self) -> bool {
        self.dry_run
    }

    /// Whether `--rebuild` matched any stage so far (true without `--rebuild`).
    #[must_use]
    pub fn rebuild_matched(&self) -> bool {
        self.rebuild.is_none() || self.rebuild_matched.load(Ordering::Relaxed)
    }

    /// The code fingerprint of a kind of stage.
    #[must_use]
    pub fn fingerprint(&self, kind: StageKind) -> Fingerprint {
        code::fingerprint(&self.index, kind)
    }

    fn taint<T>(&self, done: &Done<T>) {
        let mut t = self
            .tainted
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        t.extend(done.hashes());
    }

    fn is_tainted(&self, inputs: &[String]) -> bool {
        let t = self
            .tainted
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        inputs.iter().any(|i| t.contains(i))
    }

    /// Runs stage `name` (its directory `out/name`) unless it is done with the key of `config`,
    /// `inputs` and its kind's code (see the module docs). The body returns its summary and
    /// its output files (paths inside the stage directory). In a dry run nothing runs: the
    /// stage's status is printed, and a stale stage hands on its old outputs (marking everything
    /// that reads them stale); a stage that never ran ends the run with [`NotYetRun`].
    ///
    /// # Errors
    /// What the body returns, or a file error naming the path.
    pub fn run<T, F>(
        &self,
        name: &str,
        config: &impl Serialize,
        inputs: &[String],
        body: F,
    ) -> anyhow::Result<Done<T>>
    where
        T: Serialize + DeserializeOwned,
        F: FnOnce(&StageCtx) -> anyhow::Result<(T, Vec<PathBuf>)>,
    {
        let done = self.run_stage(name, config, inputs, body)?;
        if !done.stale {
            self.times
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .push(StageTime {
                    name: name.to_owned(),
                    cached: done.cached,
                    wall_s: done.made_by.as_ref().and_then(|m| m.wall_s),
                });
        }
        Ok(done)
    }

    fn run_stage<T, F>(
        &self,
        name: &str,
        config: &impl Serialize,
        inputs: &[String],
        body: F,
    ) -> anyhow::Result<Done<T>>
    where
        T: Serialize + DeserializeOwned,
        F: FnOnce(&StageCtx) -> anyhow::Result<(T, Vec<PathBuf>)>,
    {
        let kind = StageKind::of_name(name).with_context(|| format!("stage {name}: no kind of stage"))?;
        let fingerprint = self.fingerprint(kind);
        let (key, parts) = key(name, config, inputs, &fingerprint)?;
        let dir = self.out.join(name);
        let forced = if self.rebuild.as_ref().is_some_and(|r| r.matches(name)) {
            self.rebuild_matched.store(true, Ordering::Relaxed);
            Some("forced by --rebuild".to_owned())
        } else if self.is_tainted(inputs) {
            Some(if self.dry_run {
                "an upstream stage will be redone".to_owned()
            } else {
                "an upstream stage was rebuilt".to_owned()
            })
        } else {
            None
        };
        let was_forced = forced.is_some();
        // Held until the stage is done: another process on this run directory (a shard) waits
        // for it, then finds the stage done.
        let _claim = if self.dry_run { None } else { Some(claim(&dir)?) };
        let found = inspect::<T>(name, &dir, &key, &parts, &fingerprint);
        let (reason, old) = match (found, forced) {
            (Found::Done(done), None) => return Ok(done),
            (Found::Done(done), Some(why)) => (why, Some(done)),
            (Found::Redo(_, old), Some(why)) => (why, old),
            (Found::Redo(why, old), None) => (why, old),
        };
        if self.dry_run {
            say_status(if old.is_some() { "stale" } else { "new" }, name, &reason);
            return match old {
                Some(mut old) => {
                    self.taint(&old);
                    old.cached = false;
                    old.stale = true;
                    old.redo_reason = Some(reason);
                    Ok(old)
                }
                None => Err(NotYetRun(name.to_owned()).into()),
            };
        }
        if reason != "new" {
            say_status("redo", name, &reason);
        }
        let key_file = dir.join("stage.key");
        let resuming = !was_forced && std::fs::read_to_string(&key_file).is_ok_and(|k| k.trim() == key);
        if !resuming && dir.exists() {
            std::fs::remove_dir_all(&dir).with_context(|| format!("{}: cannot clear", dir.display()))?;
        }
        let _ = std::fs::remove_file(dir.join("stage.json"));
        write_atomic(&key_file, key.as_bytes())?;
        let ctx = StageCtx {
            dir: dir.clone(),
            resuming,
        };
        let started = std::time::Instant::now();
        let (summary, files) = body(&ctx).with_context(|| format!("stage {name}"))?;
        let wall_s = started.elapsed().as_secs_f64();
        let mut outputs = Vec::with_capacity(files.len());
        for f in files {
            let rel = f.strip_prefix(&dir).with_context(|| {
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
        let made_by = MadeBy {
            wall_s: Some(wall_s),
            ..MadeBy::now(&fingerprint)
        };
        let manifest = Manifest {
            stage: name.to_owned(),
            key,
            outputs,
            summary,
            made_by: Some(made_by.clone()),
            parts: Some(parts),
        };
        write_atomic(
            &dir.join("stage.json"),
            serde_json::to_string_pretty(&manifest)?.as_bytes(),
        )?;
        let done = Done {
            name: name.to_owned(),
            dir,
            outputs: manifest.outputs,
            summary: manifest.summary,
            cached: false,
            made_by: Some(made_by),
            redo_reason: Some(reason),
            stale: false,
        };
        if was_forced {
            self.taint(&done);
        }
        Ok(done)
    }
}

/// The exclusive lock on stage directory `dir`'s `<dir>.lock` beside it (so wiping the
/// directory keeps it), waiting for another holder when there is one. The kernel releases the
/// lock when its holder exits, killed or not, so a dead process never blocks a stage.
///
/// # Errors
/// When the lock file cannot be created or locked (naming it).
fn claim(dir: &Path) -> anyhow::Result<std::fs::File> {
    let mut name = dir.as_os_str().to_owned();
    name.push(".lock");
    let path = PathBuf::from(name);
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("{}: cannot create", parent.display()))?;
    }
    let file = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .with_context(|| format!("{}: cannot open", path.display()))?;
    match file.try_lock() {
        Ok(()) => return Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => {
            say_status(
                "wait",
                &dir.display().to_string(),
                &format!("another process holds {}: waiting for it", path.display()),
            );
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(e).with_context(|| format!("{}: cannot lock", path.display()));
        }
    }
    file.lock()
        .with_context(|| format!("{}: cannot lock", path.display()))?;
    Ok(file)
}

/// One line per finished stage on stderr, and the same in the log: `[cached] name (code …):
/// line` for a reused stage, naming the code that made it, `[  done] name: line` otherwise.
pub fn say<T>(stage: &str, done: &Done<T>, line: &str) {
    if done.stale {
        return;
    }
    let tag = if done.cached { "cached" } else { "done" };
    let by = match (&done.made_by, done.cached) {
        (Some(m), true) => format!(
            " (ssil {}, code {})",
            m.ssil_version,
            &m.code[..12.min(m.code.len())]
        ),
        _ => String::new(),
    };
    tracing::info!(stage, cached = done.cached, "{line}");
    crate::fsio::say_line(&format!("[{tag:>6}] {stage}{by}: {line}"));
}

/// `[  redo] name: why` on stderr (and in the log).
fn say_status(tag: &str, name: &str, why: &str) {
    tracing::info!(stage = name, status = tag, "{why}");
    crate::fsio::say_line(&format!("[{tag:>6}] {name}: {why}"));
}

/// Why the stage in `dir` is not done with `key`, or the done stage.
fn inspect<T: DeserializeOwned>(
    name: &str,
    dir: &Path,
    key: &str,
    parts: &KeyParts,
    code: &Fingerprint,
) -> Found<T> {
    let text = read_text(&dir.join("stage.json")).ok();
    let Some(text) = text else {
        let interrupted = std::fs::read_to_string(dir.join("stage.key")).map(|k| k.trim() == key);
        let why = match interrupted {
            Ok(true) => "interrupted: resuming",
            Ok(false) => "an interrupted run with other settings, inputs or code: starting over",
            Err(_) => "new",
        };
        return Found::Redo(why.to_owned(), None);
    };
    let Ok(head) = serde_json::from_str::<ManifestHead>(&text) else {
        return Found::Redo("stage.json is unreadable: redoing".into(), None);
    };
    let full: Option<Manifest<T>> = serde_json::from_str(&text).ok();
    let old = full.map(|m| Done {
        name: name.to_owned(),
        dir: dir.to_path_buf(),
        outputs: m.outputs,
        summary: m.summary,
        cached: true,
        made_by: m.made_by,
        redo_reason: None,
        stale: false,
    });
    if head.key != key {
        return Found::Redo(why_changed(&head, parts, code), old);
    }
    let Some(done) = old else {
        return Found::Redo(
            "stage.json does not match this code's summary: redoing".into(),
            None,
        );
    };
    let damaged = done
        .outputs
        .iter()
        .find(|o| !std::fs::metadata(dir.join(&o.path)).is_ok_and(|md| md.is_file() && md.len() == o.bytes));
    match damaged {
        Some(o) => Found::Redo(format!("output {} is missing or damaged", o.path), Some(done)),
        None => Found::Done(done),
    }
}

/// Why a manifest's key differs from the one computed now.
fn why_changed(head: &ManifestHead, parts: &KeyParts, code: &Fingerprint) -> String {
    let Some(old) = &head.parts else {
        let by = head
            .made_by
            .as_ref()
            .map_or("older ssil", |m| m.ssil_version.as_str());
        return format!("made by {by}, whose stages recorded no code fingerprint: redoing");
    };
    let mut why = Vec::new();
    if old.config != parts.config {
        why.push("settings changed".to_owned());
    }
    if old.inputs != parts.inputs {
        why.push("an input changed".to_owned());
    }
    let changed = code.changed_since(&old.code);
    if !changed.is_empty() {
        let shown: Vec<&str> = changed.iter().take(4).map(String::as_str).collect();
        let more = changed.len().saturating_sub(shown.len());
        why.push(format!(
            "code changed ({}{})",
            shown.join(", "),
            if more > 0 {
                format!(" and {more} more")
            } else {
                String::new()
            }
        ));
    }
    if why.is_empty() {
        why.push("key scheme changed".to_owned());
    }
    why.join("; ")
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;

    use super::*;
    use crate::code_index::CrateCode;

    fn tmp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ssil-stage-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// A made-up code index: every crate the kinds name, one file each with hash `version`.
    fn index(version: &str, sim_version: &str) -> Index {
        let mut names: Vec<&str> = StageKind::ALL
            .iter()
            .flat_map(|k| k.crates().iter().copied())
            .collect();
        names.sort_unstable();
        names.dedup();
        Index {
            crates: names
                .into_iter()
                .map(|n| CrateCode {
                    name: n.to_owned(),
                    dir: format!("crates/{n}"),
                    deps: vec![],
                    files: [(
                        format!("crates/{n}/src/lib.rs"),
                        if n == "driving-sim" { sim_version } else { version }.to_owned(),
                    )]
                    .into(),
                })
                .collect(),
            base: [("Cargo.lock".to_owned(), version.to_owned())].into(),
        }
    }

    fn runner(out: &Path, sim_version: &str) -> Runner {
        Runner::new(out.to_path_buf(), index("v1", sim_version), None, false)
    }

    #[test]
    fn a_done_stage_is_skipped_and_a_changed_input_or_output_redoes_it() {
        let out = tmp("cache");
        let r = runner(&out, "v1");
        let runs = Cell::new(0);
        let body = |ctx: &StageCtx| {
            runs.set(runs.get() + 1);
            let f = ctx.dir.join("out.txt");
            write_atomic(&f, b"hello")?;
            Ok((42u32, vec![f]))
        };
        let d = r.run("train/s", &1, &["a=1".into()], body).expect("run");
        assert!(!d.cached);
        assert_eq!(d.redo_reason.as_deref(), Some("new"));
        assert_eq!(d.outputs[0].bytes, 5);
        assert_eq!(d.outputs[0].blake3, blake3::hash(b"hello").to_hex().to_string());
        let d = r.run("train/s", &1, &["a=1".into()], body).expect("rerun");
        assert!(d.cached && d.summary == 42 && runs.get() == 1);
        assert_eq!(
            d.made_by.map(|m| m.code),
            Some(r.fingerprint(StageKind::Train).hex),
            "the reused outputs name their code"
        );
        // Another input hash: the stage runs again, and says why.
        let d = r.run("train/s", &1, &["a=2".into()], body).expect("new input");
        assert_eq!(runs.get(), 2);
        assert_eq!(d.redo_reason.as_deref(), Some("an input changed"));
        let d = r.run("train/s", &2, &["a=2".into()], body).expect("new config");
        assert_eq!(d.redo_reason.as_deref(), Some("settings changed"));
        // A truncated output is not taken for done.
        std::fs::write(out.join("train/s/out.txt"), b"he").expect("truncate");
        let d = r.run("train/s", &2, &["a=2".into()], body).expect("damaged");
        assert_eq!(runs.get(), 4);
        assert_eq!(
            d.redo_reason.as_deref(),
            Some("output out.txt is missing or damaged")
        );
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn runners_racing_for_one_stage_run_its_body_once_and_share_its_outputs() {
        let out = tmp("race");
        let runs = std::sync::atomic::AtomicUsize::new(0);
        let body = |ctx: &StageCtx| {
            runs.fetch_add(1, Ordering::SeqCst);
            // Long enough that the other runner arrives while this one holds the claim.
            std::thread::sleep(std::time::Duration::from_millis(200));
            let f = ctx.dir.join("labels.csv");
            write_atomic(&f, b"1,2,3")?;
            Ok((7u32, vec![f]))
        };
        // Two runners on one directory, as two shard processes have (each its own lock file
        // handle, so they exclude each other as processes do).
        let (a, b) = (runner(&out, "v1"), runner(&out, "v1"));
        let (da, db) = std::thread::scope(|s| {
            let ta = s.spawn(|| a.run("labels/d0", &1, &[], body));
            let tb = s.spawn(|| b.run("labels/d0", &1, &[], body));
            (ta.join().expect("a"), tb.join().expect("b"))
        });
        let (da, db) = (da.expect("run a"), db.expect("run b"));
        assert_eq!(runs.load(Ordering::SeqCst), 1, "the body ran once");
        assert_eq!(
            da.cached as u8 + db.cached as u8,
            1,
            "one made it, the other reused it"
        );
        assert_eq!(da.outputs, db.outputs);
        assert_eq!((da.summary, db.summary), (7, 7));
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn a_claim_is_released_when_its_holder_goes_away() {
        let out = tmp("claim");
        let dir = out.join("labels/d1");
        let held = claim(&dir).expect("claim");
        let lock = out.join("labels/d1.lock");
        let probe = std::fs::File::open(&lock).expect("open");
        assert!(
            matches!(probe.try_lock(), Err(std::fs::TryLockError::WouldBlock)),
            "held"
        );
        // A process that dies closes its files, as this drop does: the claim is free again.
        drop(held);
        probe.try_lock().expect("free after its holder is gone");
        drop(probe);
        let again = claim(&dir).expect("claim again");
        drop(again);
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn a_stage_left_by_other_code_is_redone_naming_what_changed() {
        let out = tmp("code");
        let runs = Cell::new(0);
        let body = |ctx: &StageCtx| {
            runs.set(runs.get() + 1);
            let f = ctx.dir.join("bag");
            write_atomic(&f, b"bag")?;
            Ok(((), vec![f]))
        };
        runner(&out, "v1")
            .run("simulate/town01", &1, &[], body)
            .expect("run");
        // The same code: reused.
        let d = runner(&out, "v1")
            .run("simulate/town01", &1, &[], body)
            .expect("same");
        assert!(d.cached);
        // The simulator changed: redone, and the reason names the crate.
        let d = runner(&out, "v2")
            .run("simulate/town01", &1, &[], body)
            .expect("new code");
        assert!(!d.cached);
        assert_eq!(runs.get(), 2);
        assert_eq!(
            d.redo_reason.as_deref(),
            Some("code changed (crates/driving-sim)")
        );
        // A training is redone when only the simulator changed: its kind's code includes the
        // code of every kind upstream of it, the simulation's among them.
        let r = runner(&out, "v2");
        r.run("train/m", &1, &[], body).expect("train");
        let d = runner(&out, "v3")
            .run("train/m", &1, &[], body)
            .expect("train again");
        assert!(!d.cached);
        assert!(d.redo_reason.is_some_and(|w| w.contains("crates/driving-sim")));
        // A manifest of the old scheme (no fingerprint recorded) is redone, not reused.
        let old = r#"{"stage":"labels/x","key":"abc","outputs":[],"summary":null}"#;
        std::fs::create_dir_all(out.join("labels/x")).expect("mkdir");
        std::fs::write(out.join("labels/x/stage.json"), old).expect("write");
        let d = r.run("labels/x", &1, &[], body).expect("old manifest");
        assert!(
            d.redo_reason
                .is_some_and(|w| w.contains("recorded no code fingerprint")),
            "old scheme"
        );
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn an_interrupted_stage_resumes_with_its_files_and_a_new_key_starts_clean() {
        let out = tmp("resume");
        let r = runner(&out, "v1");
        let failed: anyhow::Result<Done<()>> = r.run("train/t", &"cfg", &[], |ctx| {
            assert!(!ctx.resuming);
            write_atomic(&ctx.dir.join("partial"), b"step 5")?;
            anyhow::bail!("interrupted")
        });
        assert!(failed.is_err());
        let d = r
            .run("train/t", &"cfg", &[], |ctx| {
                assert!(ctx.resuming, "same key: resume");
                assert_eq!(std::fs::read(ctx.dir.join("partial"))?, b"step 5");
                Ok(((), vec![]))
            })
            .expect("resume");
        assert!(!d.cached);
        assert_eq!(d.redo_reason.as_deref(), Some("interrupted: resuming"));
        r.run("train/t", &"other", &[], |ctx| {
            assert!(
                !ctx.resuming && !ctx.dir.join("partial").exists(),
                "stale files cleared"
            );
            Ok(((), vec![]))
        })
        .expect("new key");
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn rebuild_forces_a_stage_and_whatever_reads_its_outputs_and_a_dry_run_runs_nothing() {
        let out = tmp("rebuild");
        let runs = Cell::new(0);
        let put = |text: &'static [u8]| {
            let runs = &runs;
            move |ctx: &StageCtx| {
                runs.set(runs.get() + 1);
                let f = ctx.dir.join("o");
                write_atomic(&f, text)?;
                Ok(((), vec![f]))
            }
        };
        let pass = |rebuild: Option<&str>, dry: bool| -> anyhow::Result<Vec<bool>> {
            let r = Runner::new(
                out.clone(),
                index("v1", "v1"),
                rebuild.map(|s| Rebuild::parse(s).expect("parse")),
                dry,
            );
            let a = r.run("simulate/a", &1, &[], put(b"a"))?;
            let b = r.run("simulate/b", &1, &[], put(b"b"))?;
            let la = r.run("labels/a", &1, &a.hashes(), put(b"la"))?;
            let lb = r.run("labels/b", &1, &b.hashes(), put(b"lb"))?;
            Ok(vec![a.cached, b.cached, la.cached, lb.cached])
        };
        assert_eq!(pass(None, false).expect("first"), [false; 4]);
        assert_eq!(runs.get(), 4);
        assert_eq!(pass(None, false).expect("cached"), [true; 4]);
        // Forcing simulate/a redoes it and labels/a, which reads it; b is untouched.
        assert_eq!(
            pass(Some("simulate/a"), false).expect("rebuild"),
            [false, true, false, true]
        );
        assert_eq!(runs.get(), 6);
        assert_eq!(
            pass(Some("labels"), false).expect("family"),
            [true, true, false, false]
        );
        assert_eq!(pass(Some("all"), false).expect("all"), [false; 4]);
        assert_eq!(runs.get(), 12);
        // A dry run runs nothing: forced stages are listed as stale with their readers.
        assert_eq!(
            pass(Some("simulate/b"), true).expect("dry"),
            [true, false, true, false]
        );
        assert_eq!(runs.get(), 12);
        // A stage that never ran ends a dry run.
        std::fs::remove_dir_all(out.join("simulate/b")).expect("rm");
        let e = pass(None, true).expect_err("missing");
        assert!(e.downcast_ref::<NotYetRun>().is_some(), "{e}");
        assert_eq!(runs.get(), 12);
        assert!(Rebuild::parse("tain").is_err());
        let _ = std::fs::remove_dir_all(&out);
    }
}
