//! Instruction conditioning over visual tokens, on candle.
//!
//! Three ways to make a driving network follow a high-level instruction (follow lane 0, left 1,
//! right 2, straight 3 — `dataset::Instruction::index`; this crate takes plain indices):
//!
//! * [`ModuleSelection`] — CIL's branched heads: one MLP per instruction, each sample goes
//!   through its own instruction's branch only (so only that branch gets its gradient).
//! * [`SelfAttentionConditioning`] — CIL++: `Linear(one_hot)` added to every token, plus a
//!   learnable positional embedding, then a pre-norm transformer encoder.
//! * [`Caca`] — SSIL's cross-attention conditioning: N = 4 pre-norm blocks of multi-head
//!   cross-attention with layer norm; visual tokens are the queries, the instruction
//!   (one-hot → one linear layer → overcomplete vector) gives the keys and values.
//!
//! # CACA is non-degenerate by design
//! Read literally, the paper tiles the overcomplete vector into identical key/value tokens. Then
//! every key is equal, the softmax is uniform for every query, and each block adds the same
//! vector `W_o W_v LN(e)` to every visual token: cross-attention collapses to CIL++'s additive
//! conditioning. The default [`KeyValueForm::DistinctTokens`] instead makes the linear layer's
//! output `m · d` wide and **reshapes** it into `m` distinct tokens (each slice of the weight
//! is its own token, so no positional encoding is needed to tell them apart: a learned one
//! would be absorbed by the bias). Keys then differ, each visual token attends to its own
//! mixture, and the conditioning is content-dependent. The literal form is kept as
//! [`KeyValueForm::PaperTiled`] (see [`CacaConfig::paper_literal`]); the tests show its
//! attention is exactly uniform while the default's is not.
//!
//! # Gradients
//! candle 0.11's `candle_nn::LayerNorm` and `softmax_last_dim` have no backward pass. This crate
//! never uses them: [`ops`] has a layer norm, a softmax and a bias + ReLU as custom ops with
//! their own backward (one pass per tensor each way), checked against finite differences and
//! candle's composite ops in the tests, and every module is tested for a non-zero gradient on
//! every variable.
//!
//! # Speed
//! Training runs on the CPU, so the blocks avoid what candle makes slow there: each pre-norm
//! block ([`SelfAttentionBlock`], [`CrossAttentionBlock`]) is one graph node
//! ([`ops::transformer_block`]; candle's backprop otherwise zeroes and adds a gradient tensor
//! for every input of every op), attention is fused per sample with heads as strided views,
//! and every product goes through [`gemm`] (into the op's own buffers: a packed AVX2 kernel
//! of this crate for pooled `f32` products, faer otherwise). The composite
//! ops stay as the blocks' reference in the tests (same output and gradients to 1e-10).
//!
//! # What this crate does not do
//! No backbone, no steering head of its own (the selection branches are heads), no training
//! loop, no checkpoints and no IO: it builds modules from a `candle_nn::VarBuilder` whose
//! `vb.pp(…)` scopes are the checkpoint names, and runs them. It knows no dataset types.
//!
//! # Other devices
//! The custom ops have CPU kernels only. On any other device (CUDA, Metal) every op falls back
//! to [`ops::fallback`]: the same maths composed from plain candle tensor ops (matmul,
//! broadcast ops, exp, max/sum/mean, sqrt, ReLU), which candle differentiates itself — never
//! candle_nn's softmax or layer norm, which would drop the gradients. A module built from a
//! `VarBuilder` on a device runs there. The fallbacks are tested on the CPU by forcing them
//! ([`ops::fallback::with_composite_ops`]): every op and every module gives the fused kernels'
//! outputs and gradients. They have not been run or measured on a GPU here.

mod attention;
mod caca;
mod error;
pub mod gemm;
pub mod instruction;
mod linear;
pub mod ops;
mod packed;
pub mod scratch;
mod selection;
mod self_attention;

pub use attention::{BlockConfig, CrossAttentionBlock, MultiHeadAttention, SelfAttentionBlock};
pub use caca::{Caca, CacaConfig, CacaOutput, KeyValueForm};
pub use error::{Error, Result};
pub use instruction::N_INSTRUCTIONS;
pub use linear::{LayerNorm, Linear, Mlp, MlpConfig};
pub use selection::{ModuleSelection, SelectionConfig};
pub use self_attention::{SelfAttentionConditioning, SelfAttentionConfig};
