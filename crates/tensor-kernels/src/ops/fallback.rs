//! Device-generic fallbacks of the custom ops, and the switch that forces them on the CPU.
//!
//! The custom ops of [`crate::ops`] (and the convolutions of [`crate::conv`], and
//! `driving-net`'s AdamW update) have CPU kernels only. Each public function that applies one
//! first asks [`use_fused`] about its input's device: the fused kernel runs **iff the device is
//! the CPU and the composite path is not forced on this thread**; otherwise the function of the
//! same name in this module (for a convolution, its `*_composite` twin) runs instead. These are composed from plain candle tensor ops (matmul, broadcast add/mul/div, exp,
//! max/sum/mean over the last dimension, sqrt, ReLU, reshape, transpose), which candle
//! implements on each of its backends and differentiates itself, so a network on a CUDA or
//! Metal device computes the same maths as on the CPU (never run on a GPU here).
//!
//! They never use `candle_nn::ops::softmax_last_dim`, `candle_nn::ops::layer_norm` /
//! `rms_norm` or `candle_nn::LayerNorm`: in candle 0.11 those have no backward pass and the
//! layers before them would silently get no gradient. The softmax here is
//! `exp(z − max z) / Σ exp(z − max z)` (the maximum detached: the shift does not change the
//! result), the layer norm `(x − mean) / sqrt(var + eps) · γ + β` from mean and variance ops.
//!
//! # Testing on the CPU
//! [`with_composite_ops`] runs a closure with the composite path forced on the calling thread
//! (other threads, including rayon's workers, are not affected; the backward pass needs no
//! switch: each graph node differentiates the way its forward was built). The tests compare
//! forced and fused results — outputs and gradients — op by op and for whole networks. The
//! fallbacks are checked on the CPU only: their speed and memory on a GPU have not been
//! measured here.

use std::cell::Cell;

use candle_core::{D, Device, Tensor};

thread_local! {
    /// Whether the composite path is forced on this thread.
    static FORCED: Cell<bool> = const { Cell::new(false) };
}

/// Restores the previous state of the switch when dropped (also when the closure panics).
struct Restore(bool);

impl Drop for Restore {
    fn drop(&mut self) {
        FORCED.with(|f| f.set(self.0));
    }
}

/// Runs `f` with the composite fallbacks forced on this thread, also on the CPU; the previous
/// state is restored afterwards (calls nest).
pub fn with_composite_ops<R>(f: impl FnOnce() -> R) -> R {
    let _restore = Restore(FORCED.with(|c| c.replace(true)));
    f()
}

/// Whether the composite path is forced on this thread (inside [`with_composite_ops`]).
#[must_use]
pub fn composite_forced() -> bool {
    FORCED.with(Cell::get)
}

/// The dispatch rule of every custom op: its fused CPU kernel runs iff `device` is the CPU and
/// the composite path is not forced on this thread.
#[must_use]
pub fn use_fused(device: &Device) -> bool {
    device.is_cpu() && !composite_forced()
}

/// The non-empty last dimension of `x`, or an error naming `op`.
fn last_dim(op: &str, x: &Tensor) -> candle_core::Result<usize> {
    match x.dims().last() {
        Some(&n) if n > 0 => Ok(n),
        _ => candle_core::bail!("{op}: needs a non-empty last dimension, got {:?}", x.dims()),
    }
}

/// The composite form of [`super::softmax_last_dim`]: `softmax(scale · x)` over the last
/// dimension, as `exp(z − max z) / Σ exp(z − max z)` with `z = scale · x`.
///
/// # Errors
/// On an empty last dimension or a failing tensor op.
pub fn softmax_last_dim(x: &Tensor, scale: f64) -> candle_core::Result<Tensor> {
    last_dim("softmax", x)?;
    let z = x.affine(scale, 0.0)?;
    // the shift cancels in the ratio: detached, it adds nothing to the gradient
    let max = z.max_keepdim(D::Minus1)?.detach();
    let e = z.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// The composite form of [`super::layer_norm`]: `(x − mean) / sqrt(var + eps) · gamma + beta`
/// over the last dimension (biased variance, as PyTorch), from mean, square and sqrt ops.
///
/// # Errors
/// When `gamma` or `beta` does not hold one value per element of the last dimension.
pub fn layer_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle_core::Result<Tensor> {
    let d = x.dims().last().copied().unwrap_or(0);
    if d == 0 || gamma.elem_count() != d || beta.elem_count() != d {
        candle_core::bail!(
            "layer norm: last dimension {d} does not match gamma {:?} / beta {:?}",
            gamma.dims(),
            beta.dims()
        );
    }
    let mean = x.mean_keepdim(D::Minus1)?;
    let centred = x.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    centred
        .broadcast_div(&var.affine(1.0, eps)?.sqrt()?)?
        .broadcast_mul(&gamma.reshape(d)?)?
        .broadcast_add(&beta.reshape(d)?)
}

/// The composite form of [`super::bias_act`]: `act(x + b)` with `b` broadcast over the last
/// dimension, ReLU when `relu`.
///
/// # Errors
/// When `b` does not hold one value per element of the last dimension.
pub fn bias_act(x: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    let n = last_dim("bias act", x)?;
    if b.elem_count() != n {
        candle_core::bail!("bias act: bias {:?} for last dimension {n}", b.dims());
    }
    let y = x.broadcast_add(&b.reshape(n)?)?;
    if relu { y.relu() } else { Ok(y) }
}

/// The composite form of [`super::bias_act_backward`]: from the upstream gradient `grad` and
/// the op's output `res`, both `(…, n)`, returns `(grad ⊙ (res > 0) or grad, its sum over all
/// rows (n,))`. Detached, as the kernel's.
///
/// # Errors
/// On an empty last dimension or mismatched shapes.
pub fn bias_act_backward(grad: &Tensor, res: &Tensor, relu: bool) -> candle_core::Result<(Tensor, Tensor)> {
    let n = last_dim("bias act backward", grad)?;
    let grad = grad.detach();
    let dx = if relu {
        let mask = res.detach().gt(0.0)?.to_dtype(grad.dtype())?;
        (&grad * mask)?
    } else {
        grad
    };
    let rows = dx.elem_count() / n;
    let db = dx.reshape((rows, n))?.sum(0)?;
    Ok((dx, db))
}

/// The composite form of [`super::dense`]: `act(x Wᵀ + b)` over the last dimension as one
/// `(rows, in) × (in, out)` matmul, a broadcast add and a ReLU when `relu`.
///
/// # Errors
/// On mismatched shapes.
pub fn dense(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> candle_core::Result<Tensor> {
    let out_dims = super::dense::out_dims(x, w, b)?;
    let in_dim = w.dims2()?.1;
    let rows = x.elem_count() / in_dim;
    let y = x.reshape((rows, in_dim))?.matmul(&w.t()?)?.broadcast_add(b)?;
    let y = if relu { y.relu()? } else { y };
    y.reshape(out_dims)
}

/// The composite form of [`super::multi_head_attention`]: per head `softmax(Q Kᵀ / √d) V`
/// with heads split by reshape + transpose and batched matmuls. Returns the output
/// `(batch, queries, heads·d)` and the detached weights `(batch, heads, queries, keys)`.
///
/// # Errors
/// On mismatched shapes or `heads` not dividing the width.
pub fn multi_head_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
) -> candle_core::Result<(Tensor, Tensor)> {
    let dims = super::attention::check_dims(q, k, v, heads)?;
    let super::attention::Dims {
        batch: b,
        queries: n,
        keys: m,
        head_dim,
        ..
    } = dims;
    let width = dims.width();
    if b * n * m * width == 0 {
        // the kernel's convention: zeros, whatever the (absent) keys
        return Ok((
            Tensor::zeros((b, n, width), q.dtype(), q.device())?,
            Tensor::zeros((b, heads, n, m), q.dtype(), q.device())?,
        ));
    }
    let split = |t: &Tensor, tokens: usize| -> candle_core::Result<Tensor> {
        t.reshape((b, tokens, heads, head_dim))?
            .transpose(1, 2)?
            .contiguous()
    };
    let (qh, kh, vh) = (split(q, n)?, split(k, m)?, split(v, m)?);
    let scores = qh.matmul(&kh.t()?)?;
    let p = softmax_last_dim(&scores, 1.0 / (head_dim as f64).sqrt())?;
    let out = p.matmul(&vh)?.transpose(1, 2)?.reshape((b, n, width))?;
    Ok((out, p.detach()))
}

/// The composite form of [`super::transformer_block`]: the same pre-norm block from
/// [`layer_norm`], [`dense`] and [`multi_head_attention`], with every parameter of `params`
/// (same order) used as it is, so each gets its gradient directly.
///
/// # Errors
/// On a wrong number of parameters, mismatched shapes or `heads` not dividing the width.
pub fn transformer_block(
    x: &Tensor,
    context: Option<&Tensor>,
    params: &[&Tensor],
    heads: usize,
    eps: f64,
) -> candle_core::Result<(Tensor, Tensor)> {
    super::block::check(x, context, params, heads, eps)?;
    let hq = layer_norm(x, params[0], params[1], eps)?;
    let (hkv, first) = match context {
        Some(c) => (Some(layer_norm(c, params[2], params[3], eps)?), 4),
        None => (None, 2),
    };
    let kv_in = hkv.as_ref().unwrap_or(&hq);
    let p = |i: usize| params[first + i];
    let q = dense(&hq, p(0), p(1), false)?;
    let k = dense(kv_in, p(2), p(3), false)?;
    let v = dense(kv_in, p(4), p(5), false)?;
    let (o, weights) = multi_head_attention(&q, &k, &v, heads)?;
    let x1 = (x + dense(&o, p(6), p(7), false)?)?;
    let h2 = layer_norm(&x1, p(8), p(9), eps)?;
    let f = dense(&h2, p(10), p(11), true)?;
    let y = (&x1 + dense(&f, p(12), p(13), false)?)?;
    Ok((y, weights))
}
