//! The PilotNet backbone (Bojarski et al. 2016): five valid convolutions with ReLU.

use candle_core::Tensor;
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};
use tensor_kernels::conv::{Conv2d, ConvGeometry, conv_relu_stack};

use crate::image::ImageShape;
use crate::{ConfigReason, Error, Result};

/// One convolution of the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvSpec {
    /// Output channels.
    pub channels: usize,
    /// Kernel size.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
}

/// The configuration of [`PilotNet`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PilotNetConfig {
    /// The input image.
    pub input: ImageShape,
    /// The convolutions (valid padding, ReLU after each).
    pub convs: Vec<ConvSpec>,
}

impl PilotNetConfig {
    /// PilotNet's convolutions: 24, 36, 48 @ 5×5 stride 2, then 64, 64 @ 3×3 stride 1.
    #[must_use]
    pub fn pilotnet_convs() -> Vec<ConvSpec> {
        let c = |channels, kernel, stride| ConvSpec {
            channels,
            kernel,
            stride,
        };
        vec![c(24, 5, 2), c(36, 5, 2), c(48, 5, 2), c(64, 3, 1), c(64, 3, 1)]
    }

    /// The SSIL paper's setting: PilotNet's convolutions on the 3 × 160 × 640 camera crop of
    /// A2D2/nuScenes (13 × 73 tokens of 64).
    #[must_use]
    pub fn paper() -> Self {
        Self {
            input: ImageShape::new(3, 160, 640),
            convs: Self::pilotnet_convs(),
        }
    }

    /// Bojarski et al.'s original 3 × 66 × 200 input (1 × 18 tokens of 64).
    #[must_use]
    pub fn bojarski_2016() -> Self {
        Self {
            input: ImageShape::new(3, 66, 200),
            convs: Self::pilotnet_convs(),
        }
    }

    /// CPU-sized: the paper's 4:1 crop at 0.4 scale, 3 × 64 × 256 (1 × 25 tokens of 64).
    #[must_use]
    pub fn cpu() -> Self {
        Self {
            input: ImageShape::new(3, 64, 256),
            convs: Self::pilotnet_convs(),
        }
    }

    /// The benchmark size, 3 × 128 × 256 (9 × 25 tokens of 64).
    #[must_use]
    pub fn bench() -> Self {
        Self {
            input: ImageShape::new(3, 128, 256),
            convs: Self::pilotnet_convs(),
        }
    }

    /// The `(height, width, channels)` of the last feature map.
    ///
    /// # Errors
    /// When a kernel does not fit its input or there is no convolution.
    pub fn feature_map(&self) -> Result<(usize, usize, usize)> {
        let (mut h, mut w) = (self.input.height, self.input.width);
        for (i, c) in self.convs.iter().enumerate() {
            let g = c.geometry();
            match (g.out_size(h), g.out_size(w)) {
                (Some(oh), Some(ow)) => (h, w) = (oh, ow),
                _ => {
                    return Err(Error::config(
                        "convs",
                        ConfigReason::KernelTooLarge {
                            index: i,
                            kernel: c.kernel,
                            input: (h, w),
                        },
                    ));
                }
            }
        }
        match self.convs.last() {
            Some(last) => Ok((h, w, last.channels)),
            None => Err(Error::config("convs", ConfigReason::Empty)),
        }
    }
}

impl ConvSpec {
    fn geometry(&self) -> ConvGeometry {
        ConvGeometry {
            kernel: self.kernel,
            stride: self.stride,
            padding: 0,
        }
    }
}

/// PilotNet's convolution stack, producing visual tokens.
///
/// Names: `conv<i>.weight`, `conv<i>.bias`.
#[derive(Debug, Clone)]
pub struct PilotNet {
    convs: Vec<Conv2d>,
    config: PilotNetConfig,
    tokens: (usize, usize),
}

impl PilotNet {
    /// Builds the backbone under `vb`.
    ///
    /// # Errors
    /// When a kernel does not fit or the store refuses a shape.
    pub fn new(config: &PilotNetConfig, vb: VarBuilder) -> Result<Self> {
        let (h, w, c) = config.feature_map()?;
        let mut c_in = config.input.channels;
        let mut convs = Vec::with_capacity(config.convs.len());
        for (i, spec) in config.convs.iter().enumerate() {
            // He initialisation: with PyTorch's default the image signal fades through the five
            // unnormalised ReLU layers and training sits on the per-instruction mean for
            // epochs.
            convs.push(Conv2d::new_he(
                c_in,
                spec.channels,
                spec.geometry(),
                vb.pp(format!("conv{i}")),
            )?);
            c_in = spec.channels;
        }
        Ok(Self {
            convs,
            config: config.clone(),
            tokens: (h * w, c),
        })
    }

    /// `(tokens, width)` of the output.
    #[must_use]
    pub fn token_shape(&self) -> (usize, usize) {
        self.tokens
    }

    /// `images` `(batch, channels, height, width)` → tokens `(batch, h·w, 64)`, one per position
    /// of the last feature map in row-major `(y, x)` order.
    ///
    /// # Errors
    /// On an image of the wrong shape.
    pub fn forward(&self, images: &Tensor) -> Result<Tensor> {
        let b = self.config.input.check_batch(images)?;
        // one graph node for the whole stack (see `conv_relu_stack`)
        let x = conv_relu_stack(&images.permute((0, 2, 3, 1))?, &self.convs)?;
        Ok(x.reshape((b, self.tokens.0, self.tokens.1))?)
    }
}
