//! Multi-head scaled dot-product attention as one graph node with its own backward.
//!
//! Inputs are the projections in token layout, `q` `(batch, queries, heads·head_dim)` and
//! `k`, `v` `(batch, keys, heads·head_dim)`; the output is in the same layout, ready for the
//! output projection. Heads are split by one parallel pass per tensor, the score and value
//! products run through candle's batched matmul on detached tensors, the softmax is this
//! crate's kernel, and the head merge is the op's output copy. The backward reuses the saved
//! per-head tensors and attention weights: `dV = Pᵀ·dO`, `dP = dO·Vᵀ`,
//! `dS = scale · P ⊙ (dP − Σ dP ⊙ P)`, `dQ = dS·K`, `dK = dSᵀ·Q`.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp1, CustomOp3, Layout, Shape, Storage, Tensor, WithDType};
use rayon::prelude::*;

use super::kernel::{self, dispatch_float};
use super::softmax::{softmax_backward, softmax_forward};

/// `(b, n, h·d)` ↔ `(b, h, n, d)` in one parallel pass.
#[derive(Debug, Clone, Copy)]
struct HeadsOp {
    heads: usize,
    split: bool,
}

fn permute_heads<T: Copy + Send + Sync + Default>(
    x: &[T],
    (_, n, h, d): (usize, usize, usize, usize),
    split: bool,
) -> Vec<T> {
    let mut out = vec![T::default(); x.len()];
    let per_batch = n * h * d;
    if per_batch == 0 {
        return out;
    }
    out.par_chunks_mut(per_batch)
        .zip(x.par_chunks(per_batch))
        .for_each(|(o, x)| {
            for t in 0..n {
                for hh in 0..h {
                    let token = (t * h + hh) * d;
                    let head = (hh * n + t) * d;
                    if split {
                        o[head..head + d].copy_from_slice(&x[token..token + d]);
                    } else {
                        o[token..token + d].copy_from_slice(&x[head..head + d]);
                    }
                }
            }
        });
    out
}

impl CustomOp1 for HeadsOp {
    fn name(&self) -> &'static str {
        "ssil-heads"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (dims, shape) = match (self.split, l.dims()) {
            (true, &[b, n, hd]) => {
                let d = hd / self.heads;
                ((b, n, self.heads, d), Shape::from((b, self.heads, n, d)))
            }
            (false, &[b, h, n, d]) => ((b, n, h, d), Shape::from((b, n, h * d))),
            (_, dims) => candle_core::bail!("{name}: unexpected shape {dims:?}"),
        };
        dispatch_float!(name, s, T => {
            let x = kernel::contiguous::<T>(name, s, l)?;
            Ok((T::to_cpu_storage_owned(permute_heads(x, dims, self.split)), shape))
        })
    }
}

fn split(t: &Tensor, heads: usize) -> candle_core::Result<Tensor> {
    t.detach()
        .contiguous()?
        .apply_op1_no_bwd(&HeadsOp { heads, split: true })
}

fn merge(t: &Tensor) -> candle_core::Result<Tensor> {
    t.contiguous()?.apply_op1_no_bwd(&HeadsOp {
        heads: 0,
        split: false,
    })
}

struct Saved {
    q: Tensor,
    k: Tensor,
    v: Tensor,
    p: Tensor,
}

struct AttentionOp {
    /// The per-head output `(b, h, n, d)`, taken by the forward (which merges the heads).
    output: Mutex<Option<Tensor>>,
    saved: Saved,
    scale: f64,
}

/// Softmax over the last dimension of a detached tensor, without a graph node.
#[derive(Debug, Clone, Copy)]
struct SoftmaxNoGrad {
    scale: f64,
}

impl CustomOp1 for SoftmaxNoGrad {
    fn name(&self) -> &'static str {
        "ssil-softmax-nograd"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let n = l.dims().last().copied().unwrap_or(0);
        if n == 0 {
            candle_core::bail!("{name}: empty last dimension");
        }
        dispatch_float!(name, s, T => {
            let x = kernel::contiguous::<T>(name, s, l)?;
            Ok((T::to_cpu_storage_owned(softmax_forward(x, n, self.scale)), l.shape().clone()))
        })
    }
}

/// `scale · p ⊙ (dp − Σ dp ⊙ p)` without a graph node.
#[derive(Debug, Clone, Copy)]
struct SoftmaxBwdNoGrad {
    scale: f64,
}

impl candle_core::CustomOp2 for SoftmaxBwdNoGrad {
    fn name(&self) -> &'static str {
        "ssil-softmax-bwd-nograd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let n = l1.dims().last().copied().unwrap_or(0);
        if n == 0 {
            candle_core::bail!("{name}: empty last dimension");
        }
        dispatch_float!(name, s1, T => {
            let dp = kernel::contiguous::<T>(name, s1, l1)?;
            let p = kernel::contiguous::<T>(name, s2, l2)?;
            Ok((T::to_cpu_storage_owned(softmax_backward(dp, p, n, self.scale)), l1.shape().clone()))
        })
    }
}

impl CustomOp3 for AttentionOp {
    fn name(&self) -> &'static str {
        "ssil-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        _l1: &Layout,
        _s2: &CpuStorage,
        _l2: &Layout,
        _s3: &CpuStorage,
        _l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        let out = self
            .output
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))?
            .take();
        let Some(out) = out else {
            candle_core::bail!("{name}: forward run twice");
        };
        let (b, h, n, d) = out.dims4()?;
        let (os, ol) = out.storage_and_layout();
        let Storage::Cpu(os) = &*os else {
            candle_core::bail!("{name}: CPU only");
        };
        dispatch_float!(name, s1, T => {
            let o = kernel::contiguous::<T>(name, os, ol)?;
            Ok((
                T::to_cpu_storage_owned(permute_heads(o, (b, n, h, d), false)),
                Shape::from((b, n, h * d)),
            ))
        })
    }

    fn bwd(
        &self,
        _q: &Tensor,
        _k: &Tensor,
        _v: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Saved { q, k, v, p } = &self.saved;
        let heads = q.dim(1)?;
        let d_o = split(grad, heads)?;
        let dv = p.t()?.matmul(&d_o)?;
        let dp = d_o.matmul(&v.t()?)?;
        let ds = dp.apply_op2_no_bwd(p, &SoftmaxBwdNoGrad { scale: self.scale })?;
        let dq = ds.matmul(k)?;
        let dk = ds.t()?.matmul(q)?;
        Ok((Some(merge(&dq)?), Some(merge(&dk)?), Some(merge(&dv)?)))
    }
}

/// Multi-head attention `softmax(Q Kᵀ / √d) V` per head.
///
/// `q` `(batch, queries, heads·d)`, `k`, `v` `(batch, keys, heads·d)` → the output
/// `(batch, queries, heads·d)` (differentiable in `q`, `k`, `v`) and the attention weights
/// `(batch, heads, queries, keys)` (detached, for inspection).
///
/// # Errors
/// On mismatched shapes, `heads` not dividing the width, or a dtype other than `f32`/`f64`.
pub fn multi_head_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
) -> candle_core::Result<(Tensor, Tensor)> {
    let (b, _, width) = q.dims3()?;
    let (bk, _, wk) = k.dims3()?;
    if heads == 0 || !width.is_multiple_of(heads) || bk != b || wk != width || v.dims() != k.dims() {
        candle_core::bail!(
            "attention: q {:?}, k {:?}, v {:?}, {heads} heads",
            q.dims(),
            k.dims(),
            v.dims()
        );
    }
    let scale = 1.0 / ((width / heads) as f64).sqrt();
    let qh = split(q, heads)?;
    let kh = split(k, heads)?;
    let vh = split(v, heads)?;
    let p = qh.matmul(&kh.t()?)?.apply_op1_no_bwd(&SoftmaxNoGrad { scale })?;
    let o = p.matmul(&vh)?;
    let op = AttentionOp {
        output: Mutex::new(Some(o)),
        saved: Saved {
            q: qh,
            k: kh,
            v: vh,
            p: p.clone(),
        },
        scale,
    };
    let out = q.apply_op3(k, v, op)?;
    Ok((out, p))
}
