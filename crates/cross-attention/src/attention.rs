//! Multi-head attention and the pre-norm transformer blocks built on it.

#[cfg(test)]
use candle_core::Module as _;
use candle_core::Tensor;
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};
use tensor_kernels::ops;

use crate::linear::{LayerNorm, Linear};
use crate::{ConfigReason, Error, Result};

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
        if self.n_heads == 0 {
            return Err(Error::config(
                "n_heads",
                ConfigReason::TooSmall {
                    value: self.n_heads,
                    min: 1,
                },
            ));
        }
        if self.d_model == 0 {
            return Err(Error::config(
                "d_model",
                ConfigReason::TooSmall {
                    value: self.d_model,
                    min: 1,
                },
            ));
        }
        if !self.d_model.is_multiple_of(self.n_heads) {
            return Err(Error::config(
                "d_model",
                ConfigReason::NotMultiple {
                    value: self.d_model,
                    of: "n_heads",
                    of_value: self.n_heads,
                },
            ));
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

impl MultiHeadAttention {
    /// The projections' parameters: q, k, v, out (weight, bias each).
    fn parameters(&self) -> Vec<&Tensor> {
        [&self.q, &self.k, &self.v, &self.out]
            .into_iter()
            .flat_map(Linear::parameters)
            .collect()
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

    #[cfg(test)]
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2.forward_act(&self.fc1.forward_act(x, true)?, false)
    }

    /// fc1, fc2 (weight, bias each).
    fn parameters(&self) -> Vec<&Tensor> {
        [&self.fc1, &self.fc2]
            .into_iter()
            .flat_map(Linear::parameters)
            .collect()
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
        check_tokens("self-attention block input", x, None, self.attn.q.in_dim())?;
        let mut params = self.norm1.parameters().to_vec();
        params.extend(self.attn.parameters());
        params.extend(self.norm2.parameters());
        params.extend(self.mlp.parameters());
        Ok(ops::transformer_block(x, None, &params, self.attn.n_heads, self.norm1.eps())?.0)
    }

    /// [`Self::forward`] composed from the separate ops (the fused block's reference).
    #[cfg(test)]
    fn forward_composite(&self, x: &Tensor) -> Result<Tensor> {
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
        check_tokens("cross-attention block input", x, None, self.attn.q.in_dim())?;
        check_tokens(
            "cross-attention block context",
            context,
            None,
            self.attn.k.in_dim(),
        )?;
        let mut params = self.norm_q.parameters().to_vec();
        params.extend(self.norm_kv.parameters());
        params.extend(self.attn.parameters());
        params.extend(self.norm2.parameters());
        params.extend(self.mlp.parameters());
        Ok(ops::transformer_block(
            x,
            Some(context),
            &params,
            self.attn.n_heads,
            self.norm_q.eps(),
        )?)
    }

    /// [`Self::forward_with_weights`] composed from the separate ops (the fused block's
    /// reference).
    #[cfg(test)]
    fn forward_composite(&self, x: &Tensor, context: &Tensor) -> Result<(Tensor, Tensor)> {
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

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Var};
    use candle_nn::{VarBuilder, VarMap};

    use super::*;

    fn random(shape: &[usize], seed: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let mut s = seed;
        let data: Vec<f64> = (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
            })
            .collect();
        Tensor::from_vec(data, shape, &Device::Cpu).expect("tensor")
    }

    fn values(t: &Tensor) -> Vec<f64> {
        t.flatten_all()
            .and_then(|t| t.to_dtype(DType::F64))
            .and_then(|t| t.to_vec1())
            .expect("values")
    }

    fn assert_close(a: &Tensor, b: &Tensor, what: &str) {
        assert_eq!(a.dims(), b.dims(), "{what}: shapes");
        for (i, (x, y)) in values(a).iter().zip(values(b)).enumerate() {
            assert!(
                (x - y).abs() <= 1e-10 * (1.0 + x.abs().max(y.abs())),
                "{what}[{i}]: {x} vs {y}"
            );
        }
    }

    /// Non-trivial layer-norm parameters (the defaults are ones and zeros).
    fn perturb(vm: &VarMap) {
        for (i, (_, var)) in vm.data().lock().expect("vars").iter().enumerate() {
            let noise = random(var.dims(), 1000 + i as u64)
                .affine(0.3, 0.0)
                .and_then(|t| t.to_dtype(var.dtype()))
                .expect("noise");
            var.set(&(var.as_tensor() + noise).expect("sum")).expect("set");
        }
    }

    /// The fused block gives the composite ops' output and gradients (input, context and
    /// every parameter) in f64, for self- and cross-attention with keys ≠ queries.
    #[test]
    fn fused_blocks_match_their_composite_ops() {
        let c = BlockConfig {
            d_model: 8,
            n_heads: 2,
            mlp_hidden: 12,
        };
        for cross in [false, true] {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F64, &Device::Cpu);
            let x = Var::from_tensor(&random(&[2, 5, 8], 1)).expect("x");
            let ctx = Var::from_tensor(&random(&[2, 3, 8], 2)).expect("ctx");
            let weights = random(&[2, 5, 8], 3);
            let (fused, composite) = if cross {
                let block = CrossAttentionBlock::new(&c, vb.pp("b")).expect("block");
                perturb(&vm);
                let (f, wf) = block
                    .forward_with_weights(x.as_tensor(), ctx.as_tensor())
                    .expect("fused");
                let (r, wr) = block
                    .forward_composite(x.as_tensor(), ctx.as_tensor())
                    .expect("composite");
                assert_close(&wf, &wr, "attention weights");
                (f, r)
            } else {
                let block = SelfAttentionBlock::new(&c, vb.pp("b")).expect("block");
                perturb(&vm);
                (
                    block.forward(x.as_tensor()).expect("fused"),
                    block.forward_composite(x.as_tensor()).expect("composite"),
                )
            };
            assert_close(&fused, &composite, "output");
            let loss = |y: &Tensor| (y * &weights).and_then(|t| t.sum_all()).expect("loss");
            let (gf, gr) = (
                loss(&fused).backward().expect("fused backward"),
                loss(&composite).backward().expect("composite backward"),
            );
            let mut checked = 0;
            let mut vars: Vec<(String, Var)> = vm.data().lock().expect("vars").clone().into_iter().collect();
            vars.push(("x".into(), x.clone()));
            if cross {
                vars.push(("context".into(), ctx.clone()));
            }
            for (name, var) in &vars {
                let (a, b) = (gf.get(var.as_tensor()), gr.get(var.as_tensor()));
                let (Some(a), Some(b)) = (a, b) else {
                    panic!(
                        "{name}: a gradient is missing (fused {}, composite {})",
                        a.is_some(),
                        b.is_some()
                    );
                };
                assert_close(a, b, &format!("cross {cross}: d{name}"));
                checked += 1;
            }
            assert_eq!(checked, if cross { 20 } else { 17 });
        }
    }

    /// At sizes whose buffers go through [`tensor_kernels::scratch`]: a block's second training step,
    /// run after every pooled buffer was overwritten with NaN, gives the first step's output
    /// and parameter gradients bit for bit (every taken buffer is written before it is read);
    /// and an input that is not a variable gets no gradient while the parameters get the same
    /// ones as with a variable input.
    #[test]
    fn pooled_buffers_are_written_before_they_are_read() {
        // 2 × 128 tokens × 256: every activation is at least `scratch::MIN_LEN` values
        let c = BlockConfig {
            d_model: 256,
            n_heads: 4,
            mlp_hidden: 512,
        };
        for cross in [false, true] {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
            let to_f32 = |t: Tensor| t.to_dtype(DType::F32).expect("f32");
            let x = to_f32(random(&[2, 128, 256], 11));
            let ctx = to_f32(random(&[2, 128, 256], 12));
            let weights = to_f32(random(&[2, 128, 256], 13));
            let self_block = SelfAttentionBlock::new(&c, vb.pp("s")).expect("block");
            let cross_block = CrossAttentionBlock::new(&c, vb.pp("c")).expect("block");
            perturb(&vm);
            let step = |x: &Tensor, ctx: &Tensor| {
                let y = if cross {
                    cross_block.forward(x, ctx)
                } else {
                    self_block.forward(x)
                }
                .expect("forward");
                let grads = (&y * &weights)
                    .and_then(|t| t.sum_all())
                    .and_then(|l| l.backward())
                    .expect("backward");
                (values(&y), grads)
            };
            let vars: Vec<Var> = vm.data().lock().expect("vars").values().cloned().collect();
            let grads_of = |g: &candle_core::backprop::GradStore| -> Vec<Vec<f64>> {
                vars.iter()
                    .filter_map(|v| g.get(v.as_tensor()).map(values))
                    .collect()
            };
            let (y1, g1) = step(&x, &ctx);
            assert!(
                g1.get(&x).is_none() && g1.get(&ctx).is_none(),
                "inputs got gradients"
            );
            tensor_kernels::scratch::poison();
            let (y2, g2) = step(&x, &ctx);
            assert!(
                y1.iter().all(|v| v.is_finite()),
                "cross {cross}: output not finite"
            );
            assert_eq!(y1, y2, "cross {cross}: output after the pool was poisoned");
            let (p1, p2) = (grads_of(&g1), grads_of(&g2));
            assert_eq!(
                p1.len(),
                if cross { 18 } else { 16 },
                "cross {cross}: parameter gradients"
            );
            assert_eq!(
                p1, p2,
                "cross {cross}: parameter gradients after the pool was poisoned"
            );
            // the same parameter gradients when the inputs are variables (which get theirs)
            let (xv, cv) = (
                Var::from_tensor(&x).expect("x"),
                Var::from_tensor(&ctx).expect("ctx"),
            );
            let (_, g3) = step(xv.as_tensor(), cv.as_tensor());
            assert!(
                g3.get(xv.as_tensor()).is_some(),
                "cross {cross}: no input gradient"
            );
            assert_eq!(
                g3.get(cv.as_tensor()).is_some(),
                cross,
                "cross {cross}: context gradient"
            );
            assert_eq!(
                grads_of(&g3),
                p1,
                "cross {cross}: parameter gradients with variable inputs"
            );
        }
    }
}
