//! The code index: a content hash of every source file that can change what the pipeline
//! computes, per workspace crate, with each crate's workspace dependencies.
//!
//! The build script scans the workspace with [`scan`] and embeds the result; the stage keys
//! fingerprint the part of it a stage runs (`pipeline::code`). The same module is compiled into
//! the build script (`#[path]`) and the crate, so tests can scan a copy of the sources exactly
//! as the build does.
//!
//! What is hashed, by path relative to the workspace root (so the checkout's location, the
//! build directory, timestamps and the machine never enter):
//! * per crate under `crates/`: its `Cargo.toml`, `build.rs` and every file under `src/`, and
//!   every file a source names in `include_str!` / `include_bytes!` (the towns of
//!   `datasets/towns/`, say). Tests, benches, examples and peers are not: they do not change
//!   what the program computes;
//! * the base every stage shares: the workspace `Cargo.toml` (profiles, dependency versions),
//!   `Cargo.lock` (the exact versions of every external crate) and `.cargo/config.toml`.
//!
//! Text is hashed with `\r\n` read as `\n`, so a checkout with Windows line endings gives the
//! same index.

use std::collections::BTreeMap;
use std::io;
use std::path::Path;

/// One workspace crate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CrateCode {
    /// Package name (`driving-sim`).
    pub name: String,
    /// Its folder relative to the workspace root (`crates/driving-sim`).
    pub dir: String,
    /// Names of the workspace crates it depends on (normal and build dependencies).
    pub deps: Vec<String>,
    /// Relative path → BLAKE3 hex of every file of the crate, sorted by path.
    pub files: BTreeMap<String, String>,
}

/// The whole workspace.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Index {
    /// Every crate under `crates/`, sorted by name.
    pub crates: Vec<CrateCode>,
    /// Relative path → hash of the files every stage shares (see the module docs).
    pub base: BTreeMap<String, String>,
}

/// Files at the workspace root that every stage depends on (absent ones are left out).
pub const BASE_FILES: [&str; 3] = ["Cargo.toml", "Cargo.lock", ".cargo/config.toml"];

/// BLAKE3 hex of a file's bytes, `\r\n` read as `\n`.
///
/// # Errors
/// When the file cannot be read.
pub fn hash_source(path: &Path) -> io::Result<String> {
    let bytes = std::fs::read(path)?;
    let mut h = blake3::Hasher::new();
    let mut start = 0;
    for (i, w) in bytes.windows(2).enumerate() {
        if w == b"\r\n" {
            h.update(&bytes[start..i]);
            start = i + 1;
        }
    }
    h.update(&bytes[start..]);
    Ok(h.finalize().to_hex().to_string())
}

/// Every file under `dir`, as paths relative to `root` with `/` separators.
fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> io::Result<()> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<io::Result<_>>()?;
    entries.sort_by_key(std::fs::DirEntry::file_name);
    for e in entries {
        let path = e.path();
        let kind = e.file_type()?;
        if kind.is_dir() {
            walk(root, &path, out)?;
        } else if kind.is_file() {
            out.push(relative(root, &path));
        }
    }
    Ok(())
}

fn relative(root: &Path, path: &Path) -> String {
    let rel = path.strip_prefix(root).unwrap_or(path);
    rel.components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/")
}

/// The string literals of `include_str!("…")` and `include_bytes!("…")` in a Rust source,
/// outside line comments.
fn included_paths(source: &str) -> Vec<&str> {
    let mut found = Vec::new();
    for line in source.lines() {
        let code = line.split("//").next().unwrap_or_default();
        for mac in ["include_str!(\"", "include_bytes!(\""] {
            let mut rest = code;
            while let Some(at) = rest.find(mac) {
                rest = &rest[at + mac.len()..];
                if let Some(end) = rest.find('"') {
                    found.push(&rest[..end]);
                }
            }
        }
    }
    found
}

/// Lexically normalises `a/b/../c` to `a/c` (the files need not exist).
fn normalise(path: &str) -> String {
    let mut parts: Vec<&str> = Vec::new();
    for p in path.split('/') {
        match p {
            "" | "." => {}
            ".." => {
                parts.pop();
            }
            other => parts.push(other),
        }
    }
    parts.join("/")
}

/// The workspace dependencies of a crate manifest: the keys of `[dependencies]` and
/// `[build-dependencies]` that name another crate of `names`.
fn workspace_deps(manifest: &toml::Table, names: &[String]) -> Vec<String> {
    let mut deps: Vec<String> = ["dependencies", "build-dependencies"]
        .iter()
        .filter_map(|t| manifest.get(*t).and_then(toml::Value::as_table))
        .flat_map(|t| t.keys().cloned())
        .filter(|k| names.contains(k))
        .collect();
    deps.sort();
    deps.dedup();
    deps
}

fn invalid(path: &Path, why: impl std::fmt::Display) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, format!("{}: {why}", path.display()))
}

/// Scans the workspace at `root` (the folder holding `crates/`).
///
/// # Errors
/// When a file cannot be read or a crate's `Cargo.toml` is not valid TOML (the error names the
/// file).
pub fn scan(root: &Path) -> io::Result<Index> {
    let crates_dir = root.join("crates");
    let mut dirs: Vec<_> = std::fs::read_dir(&crates_dir)?
        .collect::<io::Result<Vec<_>>>()?
        .into_iter()
        .map(|e| e.path())
        .filter(|p| p.join("Cargo.toml").is_file())
        .collect();
    dirs.sort();
    let mut manifests = Vec::new();
    for dir in &dirs {
        let path = dir.join("Cargo.toml");
        let text = std::fs::read_to_string(&path).map_err(|e| invalid(&path, e))?;
        let table: toml::Table = toml::from_str(&text).map_err(|e| invalid(&path, e))?;
        let name = table
            .get("package")
            .and_then(|p| p.get("name"))
            .and_then(toml::Value::as_str)
            .ok_or_else(|| invalid(&path, "no package.name"))?
            .to_owned();
        manifests.push((dir, name, table));
    }
    let names: Vec<String> = manifests.iter().map(|(_, n, _)| n.clone()).collect();
    let mut crates = Vec::new();
    for (dir, name, table) in &manifests {
        let mut paths = vec![relative(root, &dir.join("Cargo.toml"))];
        if dir.join("build.rs").is_file() {
            paths.push(relative(root, &dir.join("build.rs")));
        }
        let src = dir.join("src");
        if src.is_dir() {
            walk(root, &src, &mut paths)?;
        }
        let mut files = BTreeMap::new();
        for rel in paths {
            let path = root.join(&rel);
            if rel.ends_with(".rs") {
                let text = std::fs::read_to_string(&path).map_err(|e| invalid(&path, e))?;
                let parent = rel.rsplit_once('/').map_or("", |(d, _)| d);
                for inc in included_paths(&text) {
                    let target = normalise(&format!("{parent}/{inc}"));
                    let hash = hash_source(&root.join(&target))
                        .map_err(|e| invalid(&path, format!("includes {inc}: {e}")))?;
                    files.insert(target, hash);
                }
            }
            let hash = hash_source(&path).map_err(|e| invalid(&path, e))?;
            files.insert(rel, hash);
        }
        crates.push(CrateCode {
            name: name.clone(),
            dir: relative(root, dir),
            deps: workspace_deps(table, &names),
            files,
        });
    }
    crates.sort_by(|a, b| a.name.cmp(&b.name));
    let mut base = BTreeMap::new();
    for f in BASE_FILES {
        let path = root.join(f);
        if path.is_file() {
            base.insert(f.to_owned(), hash_source(&path).map_err(|e| invalid(&path, e))?);
        }
    }
    Ok(Index { crates, base })
}
