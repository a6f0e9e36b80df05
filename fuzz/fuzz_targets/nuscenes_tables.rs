#![no_main]
//! Fuzz target `nuscenes_tables`: see `fuzz/src/targets.rs`.

#[path = "../src/targets.rs"]
#[allow(dead_code)]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::nuscenes_tables(data));
