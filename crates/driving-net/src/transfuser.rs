//! The Latent TransFuser backbone (Chitta et al. 2022, `latentTF.py`): an image CNN and a second
//! CNN stream fed a fixed 2-channel positional encoding in place of the LiDAR BEV, fused after
//! every stage by a transformer over pooled anchor tokens of both streams.

use candle_core::{Device, Module, Tensor};
use candle_nn::VarBuilder;
use cross_attention::{BlockConfig, LayerNorm, Linear, SelfAttentionBlock};
use serde::{Deserialize, Serialize};
use tensor_kernels::conv::{Conv2d, ConvGeometry};

use crate::image::ImageShape;
use crate::{ConfigReason, Error, Result};

/// The configuration of [`LatentTransFuser`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TransFuserConfig {
    /// The camera image.
    pub image: ImageShape,
    /// `(height, width)` of the positional-encoding stream's input grid.
    pub pos_grid: (usize, usize),
    /// Channels of the stride-2 stem convolution.
    pub stem_channels: usize,
    /// Channels of each stage (every stage halves the resolution and is followed by a fusion).
    pub stage_channels: Vec<usize>,
    /// Residual blocks per stage.
    pub blocks_per_stage: Vec<usize>,
    /// `(rows, columns)` of the image anchors each fusion pools to.
    pub image_anchors: (usize, usize),
    /// `(rows, columns)` of the positional-stream anchors.
    pub pos_anchors: (usize, usize),
    /// Transformer layers per fusion.
    pub fusion_layers: usize,
    /// Attention heads (must divide every stage's channels).
    pub n_heads: usize,
    /// Feed-forward width as a multiple of the stage channels.
    pub mlp_ratio: usize,
    /// Width of the output tokens (the 1×1 projection after the last stage).
    pub out_features: usize,
    /// A per-pixel layer norm over the channels after each convolution of the residual blocks
    /// (TransFuser's ResNet has batch norm there; off: the 2022 shapes without normalisation).
    #[serde(default)]
    pub block_norm: bool,
}

impl TransFuserConfig {
    /// The 2022 code's shapes: 3 × 160 × 704 image, 256 × 256 positional grid, ResNet-34-like
    /// stages (64, 128, 256, 512 channels; 3, 4, 6, 3 blocks; no batch norm, no pretrained
    /// weights), anchors 5 × 22 and 8 × 8, 4 fusion layers (train.py's `--n_layer 4`), 4 heads,
    /// block_exp 4, 512 output features.
    #[must_use]
    pub fn paper() -> Self {
        Self {
            image: ImageShape::new(3, 160, 704),
            pos_grid: (256, 256),
            stem_channels: 32,
            stage_channels: vec![64, 128, 256, 512],
            blocks_per_stage: vec![3, 4, 6, 3],
            image_anchors: (5, 22),
            pos_anchors: (8, 8),
            fusion_layers: 4,
            n_heads: 4,
            mlp_ratio: 4,
            out_features: 512,
            block_norm: false,
        }
    }

    /// CPU-sized: 3 × 64 × 256 image, 64 × 64 grid, stages 16–128 with one block each, anchors
    /// 2 × 8 and 2 × 2, one fusion layer, 128 output features (20 tokens), and a per-pixel layer
    /// norm after each block convolution (quick preset, seed 1, TransFuser SIL: validation MSE
    /// 0.177 → 0.126 rad², test-town DS 61.2 → 69.8 %).
    #[must_use]
    pub fn cpu() -> Self {
        Self {
            image: ImageShape::new(3, 64, 256),
            pos_grid: (64, 64),
            stem_channels: 16,
            stage_channels: vec![16, 32, 64, 128],
            blocks_per_stage: vec![1, 1, 1, 1],
            image_anchors: (2, 8),
            pos_anchors: (2, 2),
            fusion_layers: 1,
            n_heads: 4,
            mlp_ratio: 4,
            out_features: 128,
            block_norm: true,
        }
    }

    /// The `(height, width)` after the stem and after each stage, for an input of `(h, w)`.
    fn resolutions(&self, (h, w): (usize, usize)) -> Vec<(usize, usize)> {
        let g = down();
        let mut r = Vec::with_capacity(self.stage_channels.len() + 1);
        let mut cur = (h, w);
        for _ in 0..=self.stage_channels.len() {
            cur = (g.out_size(cur.0).unwrap_or(0), g.out_size(cur.1).unwrap_or(0));
            r.push(cur);
        }
        r
    }

    /// `(image tokens, positional tokens)` of the output.
    ///
    /// # Errors
    /// When the configuration is inconsistent (see [`Self::validate`]).
    pub fn token_counts(&self) -> Result<(usize, usize)> {
        self.validate()?;
        let ri = self.resolutions((self.image.height, self.image.width));
        let rp = self.resolutions(self.pos_grid);
        let (hi, wi) = ri[ri.len() - 1];
        let (hp, wp) = rp[rp.len() - 1];
        Ok((hi * wi, hp * wp))
    }

    /// Checks stage counts, head divisibility and that every stage's feature map is a multiple
    /// of its anchors.
    ///
    /// # Errors
    /// [`Error::Config`] naming the first problem.
    pub fn validate(&self) -> Result<()> {
        let n = self.stage_channels.len();
        if n == 0 {
            return Err(Error::config("stage_channels", ConfigReason::Empty));
        }
        if self.blocks_per_stage.len() != n {
            return Err(Error::config(
                "blocks_per_stage",
                ConfigReason::LengthMismatch {
                    len: self.blocks_per_stage.len(),
                    of: "stage_channels",
                    of_len: n,
                },
            ));
        }
        if let Some(index) = self.blocks_per_stage.iter().position(|&b| b == 0) {
            return Err(Error::config(
                "blocks_per_stage",
                ConfigReason::EntryTooSmall {
                    index,
                    value: 0,
                    min: 1,
                },
            ));
        }
        if self.n_heads == 0 {
            return Err(Error::config(
                "n_heads",
                ConfigReason::TooSmall {
                    value: self.n_heads,
                    min: 1,
                },
            ));
        }
        for &c in &self.stage_channels {
            if !c.is_multiple_of(self.n_heads) {
                return Err(Error::config(
                    "stage_channels",
                    ConfigReason::NotMultiple {
                        value: c,
                        of: "n_heads",
                        of_value: self.n_heads,
                    },
                ));
            }
        }
        let check = |field: &'static str, res: Vec<(usize, usize)>, (ah, aw): (usize, usize)| {
            for (s, &(h, w)) in res.iter().skip(1).enumerate() {
                if ah == 0 || aw == 0 || h == 0 || w == 0 || h % ah != 0 || w % aw != 0 {
                    return Err(Error::config(
                        field,
                        ConfigReason::AnchorMismatch {
                            stage: s,
                            feature_map: (h, w),
                            anchors: (ah, aw),
                        },
                    ));
                }
            }
            Ok(())
        };
        check(
            "image_anchors",
            self.resolutions((self.image.height, self.image.width)),
            self.image_anchors,
        )?;
        check("pos_anchors", self.resolutions(self.pos_grid), self.pos_anchors)
    }
}

/// 3×3, stride 2, padding 1.
fn down() -> ConvGeometry {
    ConvGeometry {
        kernel: 3,
        stride: 2,
        padding: 1,
    }
}

/// A ResNet basic block without batch norm: `relu(conv2(relu(conv1(x))) + shortcut(x))`.
#[derive(Debug, Clone)]
struct BasicBlock {
    conv1: Conv2d,
    conv2: Conv2d,
    shortcut: Option<Conv2d>,
    /// Per-pixel layer norms after `conv1` and `conv2` ([`TransFuserConfig::block_norm`]).
    norms: Option<(LayerNorm, LayerNorm)>,
}

impl BasicBlock {
    fn new(c_in: usize, c_out: usize, stride: usize, norm: bool, vb: VarBuilder) -> Result<Self> {
        let g1 = ConvGeometry {
            kernel: 3,
            stride,
            padding: 1,
        };
        let g2 = ConvGeometry {
            kernel: 3,
            stride: 1,
            padding: 1,
        };
        let shortcut = if stride != 1 || c_in != c_out {
            Some(Conv2d::new(
                c_in,
                c_out,
                ConvGeometry {
                    kernel: 1,
                    stride,
                    padding: 0,
                },
                vb.pp("shortcut"),
            )?)
        } else {
            None
        };
        let norms = if norm {
            Some((
                LayerNorm::new(c_out, vb.pp("norm1"))?,
                LayerNorm::new(c_out, vb.pp("norm2"))?,
            ))
        } else {
            None
        };
        Ok(Self {
            conv1: Conv2d::new(c_in, c_out, g1, vb.pp("conv1"))?,
            conv2: Conv2d::new(c_out, c_out, g2, vb.pp("conv2"))?,
            shortcut,
            norms,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = match &self.norms {
            None => self.conv2.forward(&self.conv1.forward(x, true)?, false)?,
            Some((n1, n2)) => {
                let h = n1.forward(&self.conv1.forward(x, false)?)?.relu()?;
                n2.forward(&self.conv2.forward(&h, false)?)?
            }
        };
        let s = match &self.shortcut {
            Some(c) => c.forward(x, false)?,
            None => x.clone(),
        };
        Ok((y + s)?.relu()?)
    }
}

/// One CNN stream: stem + stages of basic blocks (NHWC throughout).
#[derive(Debug, Clone)]
struct Stream {
    stem: Conv2d,
    stages: Vec<Vec<BasicBlock>>,
}

impl Stream {
    fn new(c_in: usize, config: &TransFuserConfig, vb: VarBuilder) -> Result<Self> {
        let stem = Conv2d::new(c_in, config.stem_channels, down(), vb.pp("stem"))?;
        let mut c = config.stem_channels;
        let mut stages = Vec::new();
        for (s, (&c_out, &n)) in config
            .stage_channels
            .iter()
            .zip(&config.blocks_per_stage)
            .enumerate()
        {
            let blocks = (0..n)
                .map(|b| {
                    let (ci, stride) = if b == 0 { (c, 2) } else { (c_out, 1) };
                    BasicBlock::new(
                        ci,
                        c_out,
                        stride,
                        config.block_norm,
                        vb.pp(format!("stages.{s}.{b}")),
                    )
                })
                .collect::<Result<Vec<_>>>()?;
            stages.push(blocks);
            c = c_out;
        }
        Ok(Self { stem, stages })
    }
}

/// Average-pools an NHWC map `(b, h, w, c)` to `(b, ah·aw, c)` tokens (h, w multiples of ah, aw).
fn pool_tokens(x: &Tensor, (ah, aw): (usize, usize)) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    Ok(x.reshape((b, ah, h / ah, aw, w / aw, c))?
        .mean(4)?
        .mean(2)?
        .reshape((b, ah * aw, c))?)
}

/// Nearest-neighbour upsampling of `(b, ah·aw, c)` tokens back to an NHWC `(b, h, w, c)` map.
fn unpool_tokens(t: &Tensor, (ah, aw): (usize, usize), (h, w): (usize, usize)) -> Result<Tensor> {
    let (b, _, c) = t.dims3()?;
    Ok(t.reshape((b, ah, 1, aw, 1, c))?
        .broadcast_as((b, ah, h / ah, aw, w / aw, c))?
        .reshape((b, h, w, c))?)
}

/// One GPT fusion: pooled anchors of both streams + a learnable positional embedding, a few
/// self-attention layers, a final layer norm, and the result added back to both maps.
#[derive(Debug, Clone)]
struct Fusion {
    pos_embedding: Tensor,
    layers: Vec<SelfAttentionBlock>,
    norm: LayerNorm,
}

impl Fusion {
    fn new(c: usize, n_tokens: usize, config: &TransFuserConfig, vb: VarBuilder) -> Result<Self> {
        let block = BlockConfig {
            d_model: c,
            n_heads: config.n_heads,
            mlp_hidden: config.mlp_ratio * c,
        };
        let pos_embedding = vb.get_with_hints(
            (1, n_tokens, c),
            "pos_embedding",
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        let layers = (0..config.fusion_layers)
            .map(|i| SelfAttentionBlock::new(&block, vb.pp(format!("layers.{i}"))))
            .collect::<cross_attention::Result<Vec<_>>>()?;
        Ok(Self {
            pos_embedding,
            layers,
            norm: LayerNorm::new(c, vb.pp("norm"))?,
        })
    }

    fn forward(
        &self,
        img: &Tensor,
        pos: &Tensor,
        anchors: ((usize, usize), (usize, usize)),
    ) -> Result<(Tensor, Tensor)> {
        let (ai, ap) = anchors;
        let ti = pool_tokens(img, ai)?;
        let tp = pool_tokens(pos, ap)?;
        let ni = ti.dim(1)?;
        let np = tp.dim(1)?;
        let mut x = Tensor::cat(&[&ti, &tp], 1)?.broadcast_add(&self.pos_embedding)?;
        for layer in &self.layers {
            x = layer.forward(&x)?;
        }
        let x = self.norm.forward(&x)?;
        let (_, hi, wi, _) = img.dims4()?;
        let (_, hp, wp, _) = pos.dims4()?;
        let img = (img + unpool_tokens(&x.narrow(1, 0, ni)?, ai, (hi, wi))?)?;
        let pos = (pos + unpool_tokens(&x.narrow(1, ni, np)?, ap, (hp, wp))?)?;
        Ok((img, pos))
    }
}

/// The Latent TransFuser backbone producing visual tokens.
///
/// Names: `image.*` and `pos.*` (the two streams: `stem`, `stages.<s>.<b>.{conv1,conv2,shortcut}`),
/// `fusion.<s>.{pos_embedding,layers.<i>,norm}`, `image_proj`, `pos_proj` (the 1×1 projections to
/// `out_features`).
#[derive(Debug, Clone)]
pub struct LatentTransFuser {
    image: Stream,
    pos: Stream,
    fusions: Vec<Fusion>,
    image_proj: Linear,
    pos_proj: Linear,
    pos_input: Tensor,
    config: TransFuserConfig,
    tokens: (usize, usize),
}

/// The 2-channel positional encoding `(1, h, w, 2)` on `device`: channel 0 = linspace(−1, 1)
/// down the rows, channel 1 = linspace(−1, 1) across the columns.
fn positional_input((h, w): (usize, usize), device: &Device) -> Result<Tensor> {
    let lin = |n: usize, i: usize| {
        if n <= 1 {
            0.0
        } else {
            -1.0 + 2.0 * i as f32 / (n - 1) as f32
        }
    };
    let mut data = Vec::with_capacity(h * w * 2);
    for y in 0..h {
        for x in 0..w {
            data.push(lin(h, y));
            data.push(lin(w, x));
        }
    }
    Ok(Tensor::from_vec(data, (1, h, w, 2), device)?)
}

impl LatentTransFuser {
    /// Builds the backbone under `vb`.
    ///
    /// # Errors
    /// When the configuration is inconsistent or the store refuses a shape.
    pub fn new(config: &TransFuserConfig, vb: VarBuilder) -> Result<Self> {
        config.validate()?;
        let tokens = config.token_counts()?;
        let image = Stream::new(config.image.channels, config, vb.pp("image"))?;
        let pos = Stream::new(2, config, vb.pp("pos"))?;
        let n_fusion_tokens =
            config.image_anchors.0 * config.image_anchors.1 + config.pos_anchors.0 * config.pos_anchors.1;
        let fusions = config
            .stage_channels
            .iter()
            .enumerate()
            .map(|(s, &c)| Fusion::new(c, n_fusion_tokens, config, vb.pp(format!("fusion.{s}"))))
            .collect::<Result<Vec<_>>>()?;
        let last = config.stage_channels[config.stage_channels.len() - 1];
        Ok(Self {
            image,
            pos,
            fusions,
            image_proj: Linear::new(last, config.out_features, vb.pp("image_proj"))?,
            pos_proj: Linear::new(last, config.out_features, vb.pp("pos_proj"))?,
            pos_input: positional_input(config.pos_grid, vb.device())?.to_dtype(vb.dtype())?,
            config: config.clone(),
            tokens,
        })
    }

    /// `(tokens, width)` of the output: image tokens then positional-stream tokens.
    #[must_use]
    pub fn token_shape(&self) -> (usize, usize) {
        (self.tokens.0 + self.tokens.1, self.config.out_features)
    }

    /// `images` `(batch, channels, height, width)` → tokens `(batch, n_img + n_pos,
    /// out_features)`: the last image feature map in row-major order, then the positional
    /// stream's.
    ///
    /// # Errors
    /// On an image of the wrong shape.
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        let b = self.config.image.check_batch(images)?;
        let (ph, pw) = self.config.pos_grid;
        let mut img = self.image.stem.forward(&images.permute((0, 2, 3, 1))?, true)?;
        let pos_in = self.pos_input.broadcast_as((b, ph, pw, 2))?;
        let mut pos = self.pos.stem.forward(&pos_in, true)?;
        let anchors = (self.config.image_anchors, self.config.pos_anchors);
        for ((si, sp), fusion) in self.image.stages.iter().zip(&self.pos.stages).zip(&self.fusions) {
            for block in si {
                img = block.forward(&img)?;
            }
            for block in sp {
                pos = block.forward(&pos)?;
            }
            (img, pos) = fusion.forward(&img, &pos, anchors)?;
        }
        let d = self.config.out_features;
        let ti = self
            .image_proj
            .forward_act(&img, false)?
            .reshape((b, self.tokens.0, d))?;
        let tp = self
            .pos_proj
            .forward_act(&pos, false)?
            .reshape((b, self.tokens.1, d))?;
        Ok(Tensor::cat(&[&ti, &tp], 1)?)
    }
}
