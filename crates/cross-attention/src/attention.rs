//! Multi-head attention and the pre-norm transformer blocks built on it.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::linear::{LayerNorm, Linear};
use crate::{Error, Result, ops};

/// The sizes of one transformer block.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct BlockConfig {
    /// Token width.
    pub d_model: usize,
    /// Attention heads; must divide `d_model`.
    pub n_heads: usize,
    /// Hidden width of the feed-forward MLP (ReLU).
    pub mlp_hidden: usize,
}

impl BlockConfig {
    /// `n_heads` heads and a feed-forward MLP four times as wide as the tokens (TransFuser's
    /// `block_exp` 4, CIL++'s FFN 2048 for d 512).
    #[must_use]
    pub fn with_heads(d_model: usize, n_heads: usize) -> Self {
        Self {
            d_model,
            n_heads,
            mlp_hidden: 4 * d_model,
        }
    }

    fn validate(&self) -> Result<()> {
        if self.n_heads == 0 || self.d_model == 0 || !self.d_model.is_multiple_of(self.n_heads) {
            return Err(Error::Config(format!(
                "d_model {} must be a positive multiple of n_heads {}",
                self.d_model, self.n_heads
            )));
        }
        Ok(())
    }
}

/// Multi-head scaled dot-product attention with separate query, key, value and output
/// projections (names `q`, `k`, `v`, `out`).
#[derive(Debug, Clone)]
pub struct MultiHeadAttention {
    q: Linear,
    k: Linear,
    v: Linear,
    out: Linear,
    n_heads: usize,
}

impl MultiHeadAttention {
    /// Queries of width `d_model`, keys/values read from a context of width `d_context`.
    ///
    /// # Errors
    /// When `n_heads` does not divide `d_model`.
    pub fn new(d_model: usize, d_context: usize, n_heads: usize, vb: VarBuilder) -> Result<Self> {
        BlockConfig::with_heads(d_model, n_heads).validate()?;
        Ok(Self {
            q: Linear::new(d_model, d_model, vb.pp("q"))?,
            k: Linear::new(d_context, d_model, vb.pp("k"))?,
            v: Linear::new(d_context, d_model, vb.pp("v"))?,
            out: Linear::new(d_model, d_model, vb.pp("out"))?,
            n_heads,
        })
    }

    /// Attends from `x` `(batch, queries, d_model)` to `context` `(batch, keys, d_context)`.
    ///
    /// Returns the output `(batch, queries, d_model)` and the attention weights
    /// `(batch, heads, queries, keys)` (rows sum to one).
    ///
    /// # Errors
    /// On mismatched batch sizes or widths.
    pub fn forward_with_weights(&self, x: &Tensor, context: &Tensor) -> Result<(Tensor, Tensor)> {
        let q = self.q.forward_act(x, false)?;
        let k = self.k.forward_act(context, false)?;
        let v = self.v.forward_act(context, false)?;
        let (o, weights) = ops::multi_head_attention(&q, &k, &v, self.n_heads)?;
        Ok((self.out.forward_act(&o, false)?, weights))
    }
}

/// The feed-forward part of a block: `fc2(relu(fc1(x)))`.
#[derive(Debug, Clone)]
struct FeedForward {
    fc1: Linear,
    fc2: Linear,
}

impl FeedForward {
    fn new(c: &BlockConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: Linear::new(c.d_model, c.mlp_hidden, vb.pp("fc1"))?,
            fc2: Linear::new(c.mlp_hidden, c.d_model, vb.pp("fc2"))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward_act(&self.fc1.forward_act(x, true)?, false)
    }
}

/// A pre-norm self-attention block: `x += attn(LN(x)); x += mlp(LN(x))`.
///
/// Names: `norm1`, `attn`, `norm2`, `mlp.fc1`, `mlp.fc2`.
#[derive(Debug, Clone)]
pub struct SelfAttentionBlock {
    norm1: LayerNorm,
    attn: MultiHeadAttention,
    norm2: LayerNorm,
    mlp: FeedForward,
}

impl SelfAttentionBlock {
    /// Builds the block under `vb`.
    ///
    /// # Errors
    /// When `n_heads` does not divide `d_model`.
    pub fn new(c: &BlockConfig, vb: VarBuilder) -> Result<Self> {
        c.validate()?;
        Ok(Self {
            norm1: LayerNorm::new(c.d_model, vb.pp("norm1"))?,
            attn: MultiHeadAttention::new(c.d_model, c.d_model, c.n_heads, vb.pp("attn"))?,
            norm2: LayerNorm::new(c.d_model, vb.pp("norm2"))?,
            mlp: FeedForward::new(c, vb.pp("mlp"))?,
        })
    }

    /// `x`: `(batch, tokens, d_model)` → the same shape.
    ///
    /// # Errors
    /// On a width other than `d_model`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.norm1.forward(x)?;
        let (a, _) = self.attn.forward_with_weights(&h, &h)?;
        let x = (x + a)?;
        let m = self.mlp.forward(&self.norm2.forward(&x)?)?;
        Ok((x + m)?)
    }
}

/// A pre-norm cross-attention block: `x += attn(LN(x), LN(context)); x += mlp(LN(x))`; the
/// queries come from `x`, keys and values from `context`.
///
/// Names: `norm_q`, `norm_kv`, `attn`, `norm2`, `mlp.fc1`, `mlp.fc2`.
#[derive(Debug, Clone)]
pub struct CrossAttentionBlock {
    norm_q: LayerNorm,
    norm_kv: LayerNorm,
    attn: MultiHeadAttention,
    norm2: LayerNorm,
    mlp: FeedForward,
}

impl CrossAttentionBlock {
    /// Builds the block under `vb`; the context has the same width as the queries.
    ///
    /// # Errors
    /// When `n_heads` does not divide `d_model`.
    pub fn new(c: &BlockConfig, vb: VarBuilder) -> Result<Self> {
        c.validate()?;
        Ok(Self {
            norm_q: LayerNorm::new(c.d_model, vb.pp("norm_q"))?,
            norm_kv: LayerNorm::new(c.d_model, vb.pp("norm_kv"))?,
            attn: MultiHeadAttention::new(c.d_model, c.d_model, c.n_heads, vb.pp("attn"))?,
            norm2: LayerNorm::new(c.d_model, vb.pp("norm2"))?,
            mlp: FeedForward::new(c, vb.pp("mlp"))?,
        })
    }

    /// `x`: `(batch, queries, d_model)`, `context`: `(batch, keys, d_model)` → the block output
    /// `(batch, queries, d_model)` and the attention weights `(batch, heads, queries, keys)`.
    ///
    /// # Errors
    /// On mismatched shapes.
    pub fn forward_with_weights(&self, x: &Tensor, context: &Tensor) -> Result<(Tensor, Tensor)> {
        let q = self.norm_q.forward(x)?;
        let kv = self.norm_kv.forward(context)?;
        let (a, w) = self.attn.forward_with_weights(&q, &kv)?;
        let x = (x + a)?;
        let m = self.mlp.forward(&self.norm2.forward(&x)?)?;
        Ok(((x + m)?, w))
    }

    /// [`Self::forward_with_weights`] without the weights.
    ///
    /// # Errors
    /// On mismatched shapes.
    pub fn forward(&self, x: &Tensor, context: &Tensor) -> Result<Tensor> {
        Ok(self.forward_with_weights(x, context)?.0)
    }
}

/// Checks that `x` is `(batch, tokens, d)` with the given `d` (and `tokens` when given).
pub(crate) fn check_tokens(
    what: &'static str,
    x: &Tensor,
    tokens: Option<usize>,
    d: usize,
) -> Result<(usize, usize)> {
    match *x.dims() {
        [b, t, dd] if dd == d && tokens.is_none_or(|n| n == t) => Ok((b, t)),
        _ => Err(Error::Shape {
            what,
            expected: match tokens {
                Some(n) => format!("(batch, {n}, {d})"),
                None => format!("(batch, tokens, {d})"),
            },
            got: x.dims().to_vec(),
        }),
    }
}
