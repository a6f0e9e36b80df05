//! CACA: conditioning by cross-attention from visual tokens to instruction tokens.

use candle_core::{Module, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::attention::{BlockConfig, CrossAttentionBlock, check_tokens};
use crate::linear::{LayerNorm, Linear};
use crate::{ConfigReason, Error, Result, instruction};

/// How the instruction becomes CACA's keys and values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum KeyValueForm {
    /// The default: one linear layer maps the one-hot instruction to an overcomplete vector of
    /// length `m · d`, reshaped into `m` **distinct** tokens of width `d`. Each token has its own
    /// weights, so keys differ, attention weights depend on the query, and different visual
    /// tokens read different mixtures of the instruction tokens.
    DistinctTokens {
        /// Number of instruction tokens.
        m: usize,
    },
    /// The paper's literal form: one linear layer maps the one-hot instruction to an overcomplete
    /// vector of width `d`, **tiled** `m` times. All keys are equal, so every attention weight is
    /// `1/m` and each block adds the same vector `W_o W_v LN(e)` to every token — additive
    /// conditioning like CIL++. Kept for ablations.
    PaperTiled {
        /// Number of (identical) instruction tokens.
        m: usize,
    },
}

impl KeyValueForm {
    /// The number of key/value tokens.
    #[must_use]
    pub fn tokens(self) -> usize {
        match self {
            Self::DistinctTokens { m } | Self::PaperTiled { m } => m,
        }
    }
}

/// The configuration of [`Caca`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CacaConfig {
    /// Number of instructions (one-hot width).
    pub n_instructions: usize,
    /// Cross-attention blocks (the paper: 4).
    pub n_blocks: usize,
    /// Sizes of each block.
    pub block: BlockConfig,
    /// How the instruction becomes keys and values.
    pub key_values: KeyValueForm,
}

impl CacaConfig {
    /// The paper's N = 4 blocks with 4 heads and 8 distinct instruction tokens.
    #[must_use]
    pub fn paper(d_model: usize) -> Self {
        Self {
            n_instructions: instruction::N_INSTRUCTIONS,
            n_blocks: 4,
            block: BlockConfig::with_heads(d_model, 4),
            key_values: KeyValueForm::DistinctTokens { m: 8 },
        }
    }

    /// [`Self::paper`] with the literal tiled keys and values (degenerate, see
    /// [`KeyValueForm::PaperTiled`]).
    #[must_use]
    pub fn paper_literal(d_model: usize) -> Self {
        Self {
            key_values: KeyValueForm::PaperTiled { m: 8 },
            ..Self::paper(d_model)
        }
    }
}

/// The output of [`Caca::forward_with_attention`].
#[derive(Debug, Clone)]
pub struct CacaOutput {
    /// Conditioned tokens `(batch, tokens, d_model)`.
    pub tokens: Tensor,
    /// Attention weights of each block, `(batch, heads, tokens, m)`.
    pub attention: Vec<Tensor>,
}

/// SSIL's cross-attention conditioning: `n_blocks` pre-norm cross-attention blocks whose
/// queries are the visual tokens and whose keys/values are instruction tokens, then a final
/// layer norm.
///
/// Names: `instruction` (the one linear layer), `blocks.<i>`, `norm`.
#[derive(Debug, Clone)]
pub struct Caca {
    instruction: Linear,
    blocks: Vec<CrossAttentionBlock>,
    norm: LayerNorm,
    config: CacaConfig,
}

impl Caca {
    /// Builds the module under `vb`.
    ///
    /// # Errors
    /// With `m = 0`, when `n_heads` does not divide `d_model`, or the store refuses a shape.
    pub fn new(config: &CacaConfig, vb: VarBuilder) -> Result<Self> {
        let d = config.block.d_model;
        let width = match config.key_values {
            KeyValueForm::DistinctTokens { m } => m * d,
            KeyValueForm::PaperTiled { .. } => d,
        };
        if config.key_values.tokens() == 0 {
            return Err(Error::config(
                "key_values.m",
                ConfigReason::TooSmall {
                    value: config.key_values.tokens(),
                    min: 1,
                },
            ));
        }
        let instruction = Linear::new(config.n_instructions, width, vb.pp("instruction"))?;
        let blocks = (0..config.n_blocks)
            .map(|i| CrossAttentionBlock::new(&config.block, vb.pp(format!("blocks.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        let norm = LayerNorm::new(d, vb.pp("norm"))?;
        Ok(Self {
            instruction,
            blocks,
            norm,
            config: config.clone(),
        })
    }

    /// The key/value tokens of each sample's instruction, `(batch, m, d_model)`.
    ///
    /// # Errors
    /// On an instruction out of range.
    pub fn instruction_tokens(
        &self,
        instructions: &[usize],
        dtype: candle_core::DType,
        device: &candle_core::Device,
    ) -> Result<Tensor> {
        let c = &self.config;
        let d = c.block.d_model;
        let b = instructions.len();
        let one_hot = instruction::one_hot(instructions, c.n_instructions, dtype, device)?;
        let v = self.instruction.forward_act(&one_hot, false)?;
        Ok(match c.key_values {
            KeyValueForm::DistinctTokens { m } => v.reshape((b, m, d))?,
            KeyValueForm::PaperTiled { m } => v.unsqueeze(1)?.broadcast_as((b, m, d))?.contiguous()?,
        })
    }

    /// Conditions `tokens` `(batch, tokens, d_model)` on one instruction index per sample,
    /// returning the conditioned tokens and every block's attention weights.
    ///
    /// # Errors
    /// On a wrong shape or an instruction out of range.
    pub fn forward_with_attention(&self, tokens: &Tensor, instructions: &[usize]) -> Result<CacaOutput> {
        let (b, _) = check_tokens("CACA tokens", tokens, None, self.config.block.d_model)?;
        if b != instructions.len() {
            return Err(Error::Shape {
                what: "CACA instructions",
                expected: format!("{b} instructions"),
                got: vec![instructions.len()],
            });
        }
        let kv = self.instruction_tokens(instructions, tokens.dtype(), tokens.device())?;
        let mut x = tokens.clone();
        let mut attention = Vec::with_capacity(self.blocks.len());
        for block in &self.blocks {
            let (y, w) = block.forward_with_weights(&x, &kv)?;
            x = y;
            attention.push(w);
        }
        Ok(CacaOutput {
            tokens: self.norm.forward(&x)?,
            attention,
        })
    }

    /// [`Self::forward_with_attention`] without the weights.
    ///
    /// # Errors
    /// On a wrong shape or an instruction out of range.
    pub fn forward(&self, tokens: &Tensor, instructions: &[usize]) -> Result<Tensor> {
        Ok(self.forward_with_attention(tokens, instructions)?.tokens)
    }
}
