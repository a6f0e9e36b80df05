//! CIL++ self-attention conditioning: a command embedding added to every token, then a
//! transformer encoder.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::attention::{BlockConfig, SelfAttentionBlock, check_tokens};
use crate::linear::{LayerNorm, Linear};
use crate::{Result, instruction};

/// The configuration of [`SelfAttentionConditioning`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SelfAttentionConfig {
    /// Number of instructions (one-hot width).
    pub n_instructions: usize,
    /// Number of visual tokens (for the learnable positional embedding).
    pub n_tokens: usize,
    /// Encoder layers.
    pub n_layers: usize,
    /// Sizes of each layer.
    pub block: BlockConfig,
}

impl SelfAttentionConfig {
    /// CIL++ (Xiao et al. 2023): 4 pre-norm layers, 4 heads, FFN 4·d.
    #[must_use]
    pub fn cil_pp(d_model: usize, n_tokens: usize) -> Self {
        Self {
            n_instructions: instruction::N_INSTRUCTIONS,
            n_tokens,
            n_layers: 4,
            block: BlockConfig::with_heads(d_model, 4),
        }
    }
}

/// `tokens ← tokens + Linear(one_hot(c)) + pos`, then `n_layers` pre-norm self-attention blocks
/// and a final layer norm (CIL++'s `e_d` conditioning; the speed embedding is not included).
///
/// Names: `command`, `pos_embedding` `(1, tokens, d)`, `layers.<i>`, `norm`.
#[derive(Debug, Clone)]
pub struct SelfAttentionConditioning {
    command: Linear,
    pos_embedding: Tensor,
    layers: Vec<SelfAttentionBlock>,
    norm: LayerNorm,
    config: SelfAttentionConfig,
}

impl SelfAttentionConditioning {
    /// Builds the module under `vb`.
    ///
    /// # Errors
    /// When `n_heads` does not divide `d_model` or the store refuses a shape.
    pub fn new(config: &SelfAttentionConfig, vb: VarBuilder) -> Result<Self> {
        let d = config.block.d_model;
        let command = Linear::new(config.n_instructions, d, vb.pp("command"))?;
        let pos_embedding = vb.get_with_hints(
            (1, config.n_tokens, d),
            "pos_embedding",
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        let layers = (0..config.n_layers)
            .map(|i| SelfAttentionBlock::new(&config.block, vb.pp(format!("layers.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        let norm = LayerNorm::new(d, vb.pp("norm"))?;
        Ok(Self {
            command,
            pos_embedding,
            layers,
            norm,
            config: config.clone(),
        })
    }

    /// `tokens`: `(batch, tokens, d_model)`, one instruction index per sample → conditioned
    /// tokens `(batch, tokens, d_model)`.
    ///
    /// # Errors
    /// On a wrong shape or an instruction out of range.
    pub fn forward(&self, tokens: &Tensor, instructions: &[usize]) -> Result<Tensor> {
        let c = &self.config;
        check_tokens("self-attention tokens", tokens, Some(c.n_tokens), c.block.d_model)?;
        let one_hot = instruction::one_hot(instructions, c.n_instructions, tokens.dtype(), tokens.device())?;
        let e = self.command.forward_act(&one_hot, false)?.unsqueeze(1)?;
        let mut x = tokens.broadcast_add(&e)?.broadcast_add(&self.pos_embedding)?;
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        Ok(self.norm.forward(&x)?)
    }
}
