#![no_main]
//! Fuzz target `pcd`: see `fuzz/src/targets.rs`.

#[path = "../src/targets.rs"]
#[allow(dead_code)]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::pcd(data));
