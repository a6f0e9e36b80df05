//! Per-sweep registration time on a seeded synthetic street (64 × 1024 beams).
#![allow(missing_docs)]
fn main() {}
