//! Integration tests of `driving-net` (one binary; tiny networks so they run in debug builds).

#![allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]

mod common;
mod fallback;
mod nets;
mod training;
