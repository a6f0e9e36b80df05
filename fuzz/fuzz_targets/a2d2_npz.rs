#![no_main]
//! Fuzz target `a2d2_npz`: see `fuzz/src/targets.rs`.

#[path = "../src/targets.rs"]
#[allow(dead_code)]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::a2d2_npz(data));
