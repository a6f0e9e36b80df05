//! Dense layers, layer norm and MLPs as candle modules with PyTorch's parameter layout.

use candle_core::{Module, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};
use tensor_kernels::ops;

use crate::Result;

/// A fully connected layer `y = x Wᵀ + b` over the last dimension.
///
/// Parameters (PyTorch layout): `weight` `(out, in)`, `bias` `(out,)`, both initialised
/// U(−1/√in, 1/√in) as `torch.nn.Linear` does. Inputs of any rank are flattened to one matmul
/// `(rows, in) × (in, out)` inside one fused graph node ([`ops::dense`]); candle_nn's `Linear`
/// broadcasts the weight over the batch instead, which makes its backward a batched matmul
/// followed by a reduction.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    /// Builds the layer under `vb` (names `weight`, `bias`).
    ///
    /// # Errors
    /// When the variable store refuses the shapes.
    pub fn new(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (in_dim.max(1) as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let weight = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
        let bias = vb.get_with_hints(out_dim, "bias", init)?;
        Ok(Self { weight, bias })
    }

    /// The weight `(out, in)` and the bias `(out,)`.
    pub(crate) fn parameters(&self) -> [&Tensor; 2] {
        [&self.weight, &self.bias]
    }

    /// Input features.
    #[must_use]
    pub fn in_dim(&self) -> usize {
        self.weight.dims()[1]
    }

    /// Output features.
    #[must_use]
    pub fn out_dim(&self) -> usize {
        self.weight.dims()[0]
    }

    /// `x Wᵀ + b`, or `relu(x Wᵀ + b)` when `relu`. `x`: `(…, in)` → `(…, out)`.
    ///
    /// # Errors
    /// When the last dimension of `x` is not `in`.
    pub fn forward_act(&self, x: &Tensor, relu: bool) -> Result<Tensor> {
        let dims = x.dims();
        let in_dim = self.in_dim();
        if dims.last() != Some(&in_dim) {
            return Err(crate::Error::Shape {
                what: "linear input",
                expected: format!("(…, {in_dim})"),
                got: dims.to_vec(),
            });
        }
        Ok(ops::dense(x, &self.weight, &self.bias, relu)?)
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.forward_act(x, false).map_err(into_candle)
    }
}

/// Turns this crate's error back into a candle error (for the `Module` trait).
pub(crate) fn into_candle(e: crate::Error) -> candle_core::Error {
    match e {
        crate::Error::Candle(e) => e,
        other => candle_core::Error::Msg(other.to_string()),
    }
}

/// Layer normalisation over the last dimension with a working backward (see [`ops::layer_norm`]).
///
/// Parameters: `weight` `(d,)` (ones), `bias` `(d,)` (zeros); eps 1e-5 as PyTorch.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    /// Builds the layer under `vb` (names `weight`, `bias`).
    ///
    /// # Errors
    /// When the variable store refuses the shapes.
    pub fn new(d: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(d, "weight", candle_nn::init::ONE)?;
        let bias = vb.get_with_hints(d, "bias", candle_nn::init::ZERO)?;
        Ok(Self {
            weight,
            bias,
            eps: 1e-5,
        })
    }
}

impl LayerNorm {
    /// The scale and the shift `(d,)`.
    pub(crate) fn parameters(&self) -> [&Tensor; 2] {
        [&self.weight, &self.bias]
    }

    /// The variance epsilon.
    pub(crate) fn eps(&self) -> f64 {
        self.eps
    }
}

impl Module for LayerNorm {
    /// `x`: `(…, d)` → `(…, d)`.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        ops::layer_norm(x, &self.weight, &self.bias, self.eps)
    }
}

/// The sizes of an MLP: `input → hidden[0] → … → output`, ReLU between layers, none after the
/// last.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MlpConfig {
    /// Input features.
    pub input_dim: usize,
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Output features.
    pub output_dim: usize,
}

impl MlpConfig {
    /// The paper's steering head: `input → 256 → 128 → 64 → 1`.
    #[must_use]
    pub fn steering_head(input_dim: usize) -> Self {
        Self {
            input_dim,
            hidden: vec![256, 128, 64],
            output_dim: 1,
        }
    }
}

/// A multi-layer perceptron; layers are named `fc0`, `fc1`, ….
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    /// Builds the MLP under `vb`.
    ///
    /// # Errors
    /// When the variable store refuses the shapes.
    pub fn new(config: &MlpConfig, vb: VarBuilder) -> Result<Self> {
        let mut dims = vec![config.input_dim];
        dims.extend(&config.hidden);
        dims.push(config.output_dim);
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::new(w[0], w[1], vb.pp(format!("fc{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers })
    }

    /// `x`: `(…, input)` → `(…, output)`.
    ///
    /// # Errors
    /// When the last dimension of `x` is not `input`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = x.clone();
        let last = self.layers.len().saturating_sub(1);
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward_act(&x, i < last)?;
        }
        Ok(x)
    }
}
