//! The house rules of ARCHITECTURE.md, checked (after rust-analyzer's tidy test):
//!
//! - every crate has a row in the code map, and every row names a crate;
//! - a crate's `[dependencies]` are all listed in its row's "depends on" column (`candle`
//!   stands for `candle-*`; `pipeline`'s "everything above" for the workspace crates of lower
//!   layers);
//! - a library crate depends on no workspace crate of a higher layer;
//! - layer 0–1 crates do no IO outside their tests: no `std::fs`, `std::env`, clock or printing.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs, reason = "test")]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

struct Row {
    layer: Option<u32>,
    depends_on: Vec<String>,
}

/// The code map of ARCHITECTURE.md: crate → row.
fn code_map() -> BTreeMap<String, Row> {
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let start = text.find("## Code map").expect("ARCHITECTURE.md has a code map");
    let mut rows = BTreeMap::new();
    for line in text[start..].lines().skip(1) {
        if line.starts_with("## ") {
            break;
        }
        let cells: Vec<&str> = line.trim().trim_matches('|').split('|').map(str::trim).collect();
        if cells.len() != 4 || !cells[1].starts_with('`') {
            continue;
        }
        let name = cells[1].trim_matches('`').to_owned();
        let depends_on = cells[3]
            .split(',')
            .map(|d| d.trim().trim_matches('`').to_owned())
            .filter(|d| !d.is_empty())
            .collect();
        rows.insert(
            name,
            Row {
                layer: cells[0].parse().ok(),
                depends_on,
            },
        );
    }
    rows
}

/// Workspace crates: name → manifest directory.
fn crates() -> BTreeMap<String, PathBuf> {
    let mut out = BTreeMap::new();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    dirs.push(root().join("xtask"));
    for dir in dirs {
        let manifest = dir.join("Cargo.toml");
        if !manifest.is_file() {
            continue;
        }
        let t: toml::Table = std::fs::read_to_string(&manifest).unwrap().parse().unwrap();
        let name = t["package"]["name"].as_str().unwrap().to_owned();
        out.insert(name, dir);
    }
    out
}

fn dependencies(dir: &Path) -> Vec<String> {
    let t: toml::Table = std::fs::read_to_string(dir.join("Cargo.toml"))
        .unwrap()
        .parse()
        .unwrap();
    t.get("dependencies")
        .and_then(toml::Value::as_table)
        .map(|d| d.keys().cloned().collect())
        .unwrap_or_default()
}

#[test]
fn every_crate_has_a_row_and_its_dependencies_are_listed_and_below_it() {
    let map = code_map();
    let crates = crates();
    let mut problems = Vec::new();
    for name in map.keys() {
        if !crates.contains_key(name) {
            problems.push(format!("the code map names `{name}`, which is no crate"));
        }
    }
    for (name, dir) in &crates {
        let Some(row) = map.get(name) else {
            problems.push(format!("`{name}` has no row in ARCHITECTURE.md's code map"));
            continue;
        };
        for dep in dependencies(dir) {
            let internal = crates.contains_key(&dep);
            let listed = row.depends_on.iter().any(|d| {
                *d == dep || dep.starts_with(&format!("{d}-")) || (internal && d == "everything above")
            });
            if !listed {
                problems.push(format!(
                    "`{name}` depends on `{dep}`, which its row does not list"
                ));
            }
            if internal
                && let (Some(own), Some(theirs)) = (row.layer, map.get(&dep).and_then(|r| r.layer))
                && theirs > own
            {
                problems.push(format!(
                    "`{name}` (layer {own}) depends on `{dep}` (layer {theirs}), a layer above it"
                ));
            }
        }
    }
    assert!(
        problems.is_empty(),
        "ARCHITECTURE.md's code map:\n{}",
        problems.join("\n")
    );
}

/// The code of `file` outside its `#[cfg(test)]` items and comments, with line numbers.
fn non_test_code(file: &Path) -> Vec<(usize, String)> {
    let text = std::fs::read_to_string(file).unwrap();
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim_start();
        if t.starts_with("#[cfg(test)]") {
            // The house keeps test modules at the end of a file.
            break;
        }
        if t.starts_with("//") {
            continue;
        }
        out.push((i + 1, line.to_owned()));
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn layer_0_and_1_crates_do_no_io() {
    const FORBIDDEN: [&str; 10] = [
        "std::fs",
        "std::env",
        "Instant::now",
        "SystemTime",
        "println!",
        "eprintln!",
        "print!(",
        "eprint!(",
        "dbg!(",
        "std::io::stdout",
    ];
    let map = code_map();
    let crates = crates();
    let mut problems = Vec::new();
    let mut checked = 0;
    for (name, row) in &map {
        if row.layer.is_none_or(|l| l > 1) {
            continue;
        }
        let mut files = Vec::new();
        rust_files(&crates[name].join("src"), &mut files);
        for file in files {
            checked += 1;
            for (n, line) in non_test_code(&file) {
                for f in FORBIDDEN {
                    if line.contains(f) {
                        problems.push(format!("{}:{n}: `{f}` in a layer 0–1 crate", file.display()));
                    }
                }
            }
        }
    }
    assert!(checked > 10, "only {checked} files checked");
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_checks_see_a_violation() {
    // The parser reads the real table: spatial is layer 0 and lists nalgebra.
    let map = code_map();
    let spatial = &map["spatial"];
    assert_eq!(spatial.layer, Some(0));
    assert!(spatial.depends_on.iter().any(|d| d == "nalgebra"));
    // A forbidden call outside the tests is seen; one in the test module is not.
    let dir = std::env::temp_dir().join(format!("ssil-tidy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("x.rs");
    std::fs::write(
        &f,
        "// std::fs in a comment\nfn a() { println!(\"x\"); }\n#[cfg(test)]\nmod tests { fn b() { std::fs::read(\"y\"); } }\n",
    )
    .unwrap();
    let code = non_test_code(&f);
    assert_eq!(code.len(), 1);
    assert!(code[0].1.contains("println!") && code[0].0 == 2);
    std::fs::remove_dir_all(&dir).unwrap();
}
