//! Integration tests of `tensor-kernels` (one binary; tiny sizes so they run in debug builds): the
//! custom ops and the convolutions against finite differences, candle's own ops and their
//! composite fallbacks.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]

mod common;
mod conv;
mod conv_fallback;
mod ops;
