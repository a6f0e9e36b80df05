//! The `ssil` command line.
fn main() {}
