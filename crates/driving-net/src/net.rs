//! The driving network: backbone → conditioning → readout → steering head.

use candle_core::Tensor;
use candle_nn::VarBuilder;
use cross_attention::{
    BlockConfig, Caca, CacaConfig, KeyValueForm, Mlp, MlpConfig, ModuleSelection, N_INSTRUCTIONS,
    SelectionConfig, SelfAttentionConditioning, SelfAttentionConfig, instruction,
};
use serde::{Deserialize, Serialize};

use crate::image::ImageShape;
use crate::pilotnet::{PilotNet, PilotNetConfig};
use crate::transfuser::{LatentTransFuser, TransFuserConfig};
use crate::{Error, Result};

/// Which backbone turns images into visual tokens.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum BackboneConfig {
    /// PilotNet's five convolutions; tokens are the positions of the last feature map.
    PilotNet(PilotNetConfig),
    /// Latent TransFuser: image CNN + positional-encoding stream, transformer fusion.
    LatentTransFuser(TransFuserConfig),
}

impl BackboneConfig {
    /// The input image shape.
    #[must_use]
    pub fn input(&self) -> ImageShape {
        match self {
            Self::PilotNet(c) => c.input,
            Self::LatentTransFuser(c) => c.image,
        }
    }

    /// `(tokens, width)` of the backbone output.
    ///
    /// # Errors
    /// When the configuration is inconsistent.
    pub fn token_shape(&self) -> Result<(usize, usize)> {
        match self {
            Self::PilotNet(c) => {
                let (h, w, ch) = c.feature_map()?;
                Ok((h * w, ch))
            }
            Self::LatentTransFuser(c) => {
                let (a, b) = c.token_counts()?;
                Ok((a + b, c.out_features))
            }
        }
    }
}

/// How the instruction enters the network.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum ConditioningConfig {
    /// No instruction (a baseline, and the benchmark network).
    None,
    /// CIL module selection: one steering head per instruction.
    Selection,
    /// CIL++ self-attention: command embedding added to the tokens, then a transformer encoder.
    SelfAttention {
        /// Encoder layers.
        n_layers: usize,
        /// Attention heads.
        n_heads: usize,
        /// Feed-forward width as a multiple of the token width.
        mlp_ratio: usize,
    },
    /// SSIL's CACA: cross-attention blocks from the tokens to instruction tokens.
    Caca {
        /// Cross-attention blocks.
        n_blocks: usize,
        /// Attention heads.
        n_heads: usize,
        /// Feed-forward width as a multiple of the token width.
        mlp_ratio: usize,
        /// How the instruction becomes keys and values.
        key_values: KeyValueForm,
    },
}

impl ConditioningConfig {
    /// CIL module selection.
    #[must_use]
    pub fn selection() -> Self {
        Self::Selection
    }

    /// CIL++: 4 layers, 4 heads, FFN 4·d.
    #[must_use]
    pub fn self_attention() -> Self {
        Self::SelfAttention {
            n_layers: 4,
            n_heads: 4,
            mlp_ratio: 4,
        }
    }

    /// CACA as the paper: N = 4 blocks, 4 heads, FFN 4·d, with 8 distinct instruction tokens.
    #[must_use]
    pub fn caca() -> Self {
        Self::Caca {
            n_blocks: 4,
            n_heads: 4,
            mlp_ratio: 4,
            key_values: KeyValueForm::DistinctTokens { m: 8 },
        }
    }

    /// CACA with the paper's literal tiled keys/values (degenerate: uniform attention).
    #[must_use]
    pub fn caca_paper_literal() -> Self {
        Self::Caca {
            n_blocks: 4,
            n_heads: 4,
            mlp_ratio: 4,
            key_values: KeyValueForm::PaperTiled { m: 8 },
        }
    }
}

/// How the (conditioned) tokens become one feature vector for the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Readout {
    /// Concatenate all tokens (PilotNet's flatten; keeps where things are in the image).
    Flatten,
    /// Average the tokens (TransFuser's global average pool).
    MeanPool,
}

/// The whole network's configuration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetConfig {
    /// Images → tokens.
    pub backbone: BackboneConfig,
    /// Instruction conditioning.
    pub conditioning: ConditioningConfig,
    /// Tokens → feature vector.
    pub readout: Readout,
    /// Hidden widths of the steering head (the paper: 256, 128, 64; output 1).
    pub head_hidden: Vec<usize>,
}

impl NetConfig {
    fn with(backbone: BackboneConfig, conditioning: ConditioningConfig) -> Self {
        let readout = match backbone {
            BackboneConfig::PilotNet(_) => Readout::Flatten,
            BackboneConfig::LatentTransFuser(_) => Readout::MeanPool,
        };
        Self {
            backbone,
            conditioning,
            readout,
            head_hidden: vec![256, 128, 64],
        }
    }

    /// PilotNet on the CPU-sized 3 × 64 × 256 input.
    #[must_use]
    pub fn pilotnet_cpu(conditioning: ConditioningConfig) -> Self {
        Self::with(BackboneConfig::PilotNet(PilotNetConfig::cpu()), conditioning)
    }

    /// PilotNet on the paper's 3 × 160 × 640 input.
    #[must_use]
    pub fn pilotnet_paper(conditioning: ConditioningConfig) -> Self {
        Self::with(BackboneConfig::PilotNet(PilotNetConfig::paper()), conditioning)
    }

    /// The benchmark network: PilotNet on 3 × 128 × 256, flatten, head 256-128-64-1, no
    /// conditioning (the same network as the PyTorch peer).
    #[must_use]
    pub fn pilotnet_bench() -> Self {
        Self::with(
            BackboneConfig::PilotNet(PilotNetConfig::bench()),
            ConditioningConfig::None,
        )
    }

    /// Latent TransFuser, CPU-sized, with the flatten readout: CACA never mixes tokens, so
    /// TransFuser's global average pool averaged away where the road lies in the image, and the
    /// network fitted only the per-instruction mean (quick preset, seed 1: validation MSE
    /// 1.30 rad² against PilotNet's 0.04). [`Self::transfuser_paper`] keeps the mean pool.
    #[must_use]
    pub fn transfuser_cpu(conditioning: ConditioningConfig) -> Self {
        Self {
            readout: Readout::Flatten,
            ..Self::with(
                BackboneConfig::LatentTransFuser(TransFuserConfig::cpu()),
                conditioning,
            )
        }
    }

    /// Latent TransFuser with the 2022 code's shapes.
    #[must_use]
    pub fn transfuser_paper(conditioning: ConditioningConfig) -> Self {
        Self::with(
            BackboneConfig::LatentTransFuser(TransFuserConfig::paper()),
            conditioning,
        )
    }
}

#[derive(Debug, Clone)]
enum Backbone {
    PilotNet(PilotNet),
    TransFuser(Box<LatentTransFuser>),
}

#[derive(Debug, Clone)]
enum Conditioner {
    None,
    Selection(ModuleSelection),
    SelfAttention(SelfAttentionConditioning),
    Caca(Caca),
}

/// The driving network `f(image, instruction) → steering`.
///
/// Variable names: `backbone.*`, `conditioning.*` (`conditioning.branches.<c>.fc<i>` for module
/// selection, which has no separate head), `head.fc<i>`.
#[derive(Debug, Clone)]
pub struct DrivingNet {
    backbone: Backbone,
    conditioner: Conditioner,
    head: Option<Mlp>,
    config: NetConfig,
    tokens: (usize, usize),
}

impl DrivingNet {
    /// Builds the network under `vb`.
    ///
    /// # Errors
    /// When the configuration is inconsistent or the store refuses a shape.
    pub fn new(config: &NetConfig, vb: VarBuilder) -> Result<Self> {
        let tokens = config.backbone.token_shape()?;
        let (n_tokens, d) = tokens;
        let backbone = match &config.backbone {
            BackboneConfig::PilotNet(c) => Backbone::PilotNet(PilotNet::new(c, vb.pp("backbone"))?),
            BackboneConfig::LatentTransFuser(c) => {
                Backbone::TransFuser(Box::new(LatentTransFuser::new(c, vb.pp("backbone"))?))
            }
        };
        let feature_dim = match config.readout {
            Readout::Flatten => n_tokens * d,
            Readout::MeanPool => d,
        };
        let head_config = MlpConfig {
            input_dim: feature_dim,
            hidden: config.head_hidden.clone(),
            output_dim: 1,
        };
        let vc = vb.pp("conditioning");
        let block = |n_heads: usize, mlp_ratio: usize| BlockConfig {
            d_model: d,
            n_heads,
            mlp_hidden: mlp_ratio * d,
        };
        let conditioner = match &config.conditioning {
            ConditioningConfig::None => Conditioner::None,
            ConditioningConfig::Selection => Conditioner::Selection(ModuleSelection::new(
                &SelectionConfig {
                    n_instructions: N_INSTRUCTIONS,
                    branch: head_config.clone(),
                },
                vc,
            )?),
            &ConditioningConfig::SelfAttention {
                n_layers,
                n_heads,
                mlp_ratio,
            } => Conditioner::SelfAttention(SelfAttentionConditioning::new(
                &SelfAttentionConfig {
                    n_instructions: N_INSTRUCTIONS,
                    n_tokens,
                    n_layers,
                    block: block(n_heads, mlp_ratio),
                },
                vc,
            )?),
            &ConditioningConfig::Caca {
                n_blocks,
                n_heads,
                mlp_ratio,
                key_values,
            } => Conditioner::Caca(Caca::new(
                &CacaConfig {
                    n_instructions: N_INSTRUCTIONS,
                    n_blocks,
                    block: block(n_heads, mlp_ratio),
                    key_values,
                },
                vc,
            )?),
        };
        let head = match conditioner {
            Conditioner::Selection(_) => None,
            _ => Some(Mlp::new(&head_config, vb.pp("head"))?),
        };
        Ok(Self {
            backbone,
            conditioner,
            head,
            config: config.clone(),
            tokens,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &NetConfig {
        &self.config
    }

    /// `(tokens, width)` of the backbone output.
    #[must_use]
    pub fn token_shape(&self) -> (usize, usize) {
        self.tokens
    }

    /// The backbone's visual tokens, `(batch, tokens, width)`.
    ///
    /// # Errors
    /// On images of the wrong shape.
    pub fn tokens(&self, images: &Tensor) -> Result<Tensor> {
        match &self.backbone {
            Backbone::PilotNet(b) => b.forward(images),
            Backbone::TransFuser(b) => b.forward(images),
        }
    }

    fn readout(&self, tokens: &Tensor) -> Result<Tensor> {
        let (b, n, d) = tokens.dims3()?;
        Ok(match self.config.readout {
            Readout::Flatten => tokens.reshape((b, n * d))?,
            Readout::MeanPool => tokens.mean(1)?,
        })
    }

    /// `images` `(batch, channels, height, width)` (values as the caller normalised them) and
    /// one instruction index per image (follow 0, left 1, right 2, straight 3) → steering
    /// `(batch, 1)`.
    ///
    /// # Errors
    /// On images of the wrong shape, a count mismatch or an instruction out of range.
    pub fn forward(&self, images: &Tensor, instructions: &[usize]) -> Result<Tensor> {
        let b = self.config.backbone.input().check_batch(images)?;
        if b != instructions.len() {
            return Err(Error::Shape {
                what: "instructions",
                expected: format!("{b} (one per image)"),
                got: vec![instructions.len()],
            });
        }
        instruction::check(instructions, N_INSTRUCTIONS)?;
        let tokens = self.tokens(images)?;
        let conditioned = match &self.conditioner {
            Conditioner::None => tokens,
            Conditioner::Selection(sel) => {
                return Ok(sel.forward(&self.readout(&tokens)?, instructions)?);
            }
            Conditioner::SelfAttention(sa) => sa.forward(&tokens, instructions)?,
            Conditioner::Caca(caca) => caca.forward(&tokens, instructions)?,
        };
        let feature = self.readout(&conditioned)?;
        match &self.head {
            Some(head) => Ok(head.forward(&feature)?),
            // `new` leaves out the head only for module selection, which returned above.
            None => unreachable!("a network without module selection has a head"),
        }
    }
}
