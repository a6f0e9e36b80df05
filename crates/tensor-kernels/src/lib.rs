//! CPU kernels for candle with their own backward passes, and their device-generic fallbacks.
//!
//! The layer under the networks: what `cross-attention`'s conditioning modules and
//! `driving-net`'s backbones run their maths on.
//!
//! * [`gemm`]: products written straight into caller-owned (strided) buffers, with a packed,
//!   cache-blocked AVX2 `f32` kernel in safe pulp SIMD for pooled products and faer for the
//!   rest; results do not depend on the thread count.
//! * [`scratch`]: the pool of large buffers that the kernels give back after a step and take on
//!   the next (the libraries' one process-wide mutable state).
//! * [`ops`]: dense layers, layer norm, softmax, bias + ReLU, multi-head attention (fused per
//!   sample, heads as strided views) and the pre-norm transformer block as one graph node, each
//!   a candle custom op with its own backward, and their composite fallbacks
//!   ([`ops::fallback`]); the plumbing the ops share ([`ops::kernel`]: [`dispatch_float!`],
//!   [`ops::kernel::contiguous`], deterministic column sums).
//! * [`conv`]: the NHWC im2col + gemm convolution and the fused stack of convolutions with
//!   ReLU, split into geometry, im2col/col2im, the kernels, the candle op and the stack op.
//!
//! # Gradients
//! candle 0.11's `candle_nn::LayerNorm` and `softmax_last_dim` have no backward pass, and its CPU
//! `conv2d` backward is slow and fails when height and width round differently under the
//! stride. The ops here never use them: each has its own backward (one pass per tensor each
//! way), checked against finite differences and candle's composite ops in the tests.
//!
//! # Other devices
//! The custom ops have CPU kernels only. On any other device (CUDA, Metal), or on the CPU inside
//! [`ops::fallback::with_composite_ops`], every op falls back to the same maths composed from
//! plain candle tensor ops, which candle differentiates itself ([`ops::fallback::use_fused`]
//! is the dispatch rule). The fallbacks are tested on the CPU by forcing them; they have not
//! been run or measured on a GPU here.
//!
//! # What this crate does not do
//! No IO, no printing, no model: it knows no instruction, no network and no checkpoint. Its one
//! layer with parameters is [`conv::Conv2d`] (a weight and a bias under a
//! `candle_nn::VarBuilder`, initialised as PyTorch does), which the stack op consumes; the
//! conditioning modules and their layers (`Linear`, `LayerNorm`, attention blocks) live in
//! `cross-attention`, the backbones and training in `driving-net`.

pub mod conv;
mod error;
pub mod gemm;
pub mod ops;
mod packed;
pub mod scratch;

pub use error::{Error, Result};
