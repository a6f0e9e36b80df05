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
//! # Gradients and speed
//! The modules run on [`tensor_kernels`]' custom ops, which have their own backward passes
//! (candle 0.11's `candle_nn::LayerNorm` and `softmax_last_dim` have none; they are never used):
//! a [`Linear`] is one [`tensor_kernels::ops::dense`] node, a [`LayerNorm`] one [`tensor_kernels::ops::layer_norm`], and each
//! pre-norm block ([`SelfAttentionBlock`], [`CrossAttentionBlock`]) is one
//! [`tensor_kernels::ops::transformer_block`] node (candle's backprop otherwise zeroes and adds a gradient
//! tensor for every input of every op). The composite modules stay as the blocks' reference in
//! the tests (same output and gradients to 1e-10), and every module is tested for a non-zero
//! gradient on every variable.
//!
//! # What this crate does not do
//! No backbone, no steering head of its own (the selection branches are heads), no training
//! loop, no checkpoints and no IO: it builds modules from a `candle_nn::VarBuilder` whose
//! `vb.pp(…)` scopes are the checkpoint names, and runs them. It knows no dataset types. It has
//! no kernels of its own: every op it runs (and the scratch pool) is `tensor-kernels`'.
//!
//! # Other devices
//! The ops have CPU kernels only; on any other device (CUDA, Metal) each falls back to the
//! same maths from plain candle tensor ops ([`tensor_kernels::ops::fallback`]), so a module built from a
//! `VarBuilder` on a device runs there. The fallbacks are tested on the CPU by forcing them
//! ([`tensor_kernels::ops::fallback::with_composite_ops`]): every module gives the fused kernels' outputs and
//! gradients. They have not been run or measured on a GPU here.

mod attention;
mod caca;
mod error;
pub mod instruction;
mod linear;
mod selection;
mod self_attention;

pub use attention::{BlockConfig, CrossAttentionBlock, MultiHeadAttention, SelfAttentionBlock};
pub use caca::{Caca, CacaConfig, CacaOutput, KeyValueForm};
pub use error::{ConfigReason, Error, Result};
pub use instruction::N_INSTRUCTIONS;
pub use linear::{LayerNorm, Linear, Mlp, MlpConfig};
pub use selection::{ModuleSelection, SelectionConfig};
pub use self_attention::{SelfAttentionConditioning, SelfAttentionConfig};
