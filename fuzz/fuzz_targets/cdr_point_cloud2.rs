#![no_main]
//! Fuzz target `cdr_point_cloud2`: see `fuzz/src/targets.rs`.

#[path = "../src/targets.rs"]
#[allow(dead_code)]
mod targets;

libfuzzer_sys::fuzz_target!(|data: &[u8]| targets::cdr_point_cloud2(data));
