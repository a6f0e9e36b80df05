//! Every input kept under `fuzz/regressions/<target>/` (hand-made hostile inputs, and whatever
//! `cargo xtask fuzz` found) goes through the same function as its cargo-fuzz target, on
//! stable Rust: none may panic. The fuzz targets themselves need nightly (`cargo xtask fuzz`).
#![allow(missing_docs, clippy::unwrap_used)]

use std::path::{Path, PathBuf};

#[path = "../../../fuzz/src/targets.rs"]
mod targets;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

#[test]
fn every_kept_fuzz_input_is_handled_without_a_panic() {
    for (name, target) in targets::TARGETS {
        let dir = fuzz_dir().join("regressions").join(name);
        let mut inputs: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        inputs.sort();
        assert!(
            !inputs.is_empty(),
            "{name}: no regression input in {}",
            dir.display()
        );
        for input in inputs {
            let bytes = std::fs::read(&input).unwrap();
            let outcome = std::panic::catch_unwind(|| target(&bytes));
            assert!(outcome.is_ok(), "{name} panicked on {}", input.display());
        }
    }
}

#[test]
fn every_fuzz_target_file_is_in_the_shared_list() {
    let mut files: Vec<String> = std::fs::read_dir(fuzz_dir().join("fuzz_targets"))
        .unwrap()
        .map(|e| {
            e.unwrap()
                .path()
                .file_stem()
                .unwrap()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    files.sort();
    let mut listed: Vec<String> = targets::TARGETS.iter().map(|(n, _)| (*n).to_owned()).collect();
    listed.sort();
    assert_eq!(files, listed);
}
