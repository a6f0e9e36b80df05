//! Multi-head scaled dot-product attention as one graph node with its own backward, fused per
//! sample.
//!
//! Inputs are the projections in token layout, `q` `(batch, queries, heads·head_dim)` and
//! `k`, `v` `(batch, keys, heads·head_dim)`; the output is in the same layout, ready for the
//! output projection. One parallel task per sample runs every head of it: the scores
//! `S = Q_h K_hᵀ` into the sample's block of the attention weights, the softmax in place, and
//! `O_h = P V_h` straight into the head's columns of the output. Heads are strided views of
//! the token-major tensors ([`crate::gemm::RowMajor::with_stride`]), so nothing is permuted or
//! copied, and each product is one small single-threaded faer call on data that stays in
//! cache (candle's batched matmul instead zeroes a new tensor per product and runs each of the
//! `batch · heads` small products over the thread pool). The backward reuses the saved
//! weights per sample: `dV_h = Pᵀ dO_h`, `dP = dO_h V_hᵀ`, `dS = scale · P ⊙ (dP − Σ dP ⊙ P)`,
//! `dQ_h = dS K_h`, `dK_h = dSᵀ Q_h`, each written into its head's columns.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Storage, Tensor, WithDType};
use rayon::prelude::*;

use super::kernel::{self, Real, dispatch_float};
use super::softmax::{softmax_backward_in_place, softmax_rows_in_place};
use crate::gemm::{Field, RowMajor, Threads, matmul_into, matmul_into_strided};

/// The sizes of one attention call.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dims {
    pub(crate) batch: usize,
    pub(crate) queries: usize,
    pub(crate) keys: usize,
    pub(crate) heads: usize,
    pub(crate) head_dim: usize,
}

impl Dims {
    pub(crate) fn width(self) -> usize {
        self.heads * self.head_dim
    }
}

/// Head `hh` of one sample's token-major `(tokens, heads·d)` block, as a `(tokens, d)` view.
fn head<T>(block: &[T], tokens: usize, dims: Dims, hh: usize) -> RowMajor<'_, T> {
    RowMajor::with_stride(&block[hh * dims.head_dim..], tokens, dims.head_dim, dims.width())
}

/// The output `(b, n, h·d)` and the weights `(b, h, n, m)`.
pub(crate) fn forward_kernel<T: Real + Field>(
    q: &[T],
    k: &[T],
    v: &[T],
    dims: Dims,
    scale: f64,
) -> (Vec<T>, Vec<T>) {
    let Dims {
        batch,
        queries: n,
        keys: m,
        heads,
        head_dim: d,
    } = dims;
    let w = dims.width();
    if batch * n * m * w == 0 {
        return (
            vec![T::zero(); batch * n * w],
            vec![T::zero(); batch * heads * n * m],
        );
    }
    // Every value is written below: each head's product overwrites its columns of `out`, and
    // the softmax its rows of `p`.
    let mut out = crate::scratch::take::<T>(batch * n * w);
    let mut p = crate::scratch::take::<T>(batch * heads * n * m);
    out.par_chunks_mut(n * w)
        .zip(p.par_chunks_mut(heads * n * m))
        .enumerate()
        .for_each(|(bi, (o, pb))| {
            let qb = &q[bi * n * w..(bi + 1) * n * w];
            let kb = &k[bi * m * w..(bi + 1) * m * w];
            let vb = &v[bi * m * w..(bi + 1) * m * w];
            for (hh, s) in pb.chunks_exact_mut(n * m).enumerate() {
                matmul_into(
                    s,
                    head(qb, n, dims, hh),
                    head(kb, m, dims, hh).t(),
                    false,
                    Threads::One,
                );
                softmax_rows_in_place(s, m, scale);
                matmul_into_strided(
                    &mut o[hh * d..],
                    w,
                    RowMajor::new(s, n, m),
                    head(vb, m, dims, hh),
                    false,
                    Threads::One,
                );
            }
        });
    (out, p)
}

/// `(dq, dk, dv)` in the inputs' token layouts.
pub(crate) fn backward_kernel<T: Real + Field>(
    (q, k, v): (&[T], &[T], &[T]),
    p: &[T],
    d_o: &[T],
    dims: Dims,
    scale: f64,
) -> (Vec<T>, Vec<T>, Vec<T>) {
    let Dims {
        batch,
        queries: n,
        keys: m,
        heads,
        head_dim: d,
    } = dims;
    let w = dims.width();
    if batch * n * m * w == 0 {
        let zeros = |len| vec![T::zero(); len];
        return (zeros(batch * n * w), zeros(batch * m * w), zeros(batch * m * w));
    }
    // Every value is written below (each head's products overwrite its columns).
    let mut dq = crate::scratch::take::<T>(batch * n * w);
    let mut dk = crate::scratch::take::<T>(batch * m * w);
    let mut dv = crate::scratch::take::<T>(batch * m * w);
    dq.par_chunks_mut(n * w)
        .zip(dk.par_chunks_mut(m * w))
        .zip(dv.par_chunks_mut(m * w))
        .enumerate()
        .for_each(|(bi, ((dqb, dkb), dvb))| {
            let qb = &q[bi * n * w..(bi + 1) * n * w];
            let kb = &k[bi * m * w..(bi + 1) * m * w];
            let vb = &v[bi * m * w..(bi + 1) * m * w];
            let dob = &d_o[bi * n * w..(bi + 1) * n * w];
            let mut ds = vec![T::zero(); n * m];
            for hh in 0..heads {
                let ph = &p[(bi * heads + hh) * n * m..(bi * heads + hh + 1) * n * m];
                let pm = RowMajor::new(ph, n, m);
                let doh = head(dob, n, dims, hh);
                matmul_into_strided(&mut dvb[hh * d..], w, pm.t(), doh, false, Threads::One);
                matmul_into(&mut ds, doh, head(vb, m, dims, hh).t(), false, Threads::One);
                softmax_backward_in_place(&mut ds, ph, m, scale);
                let dsm = RowMajor::new(&ds, n, m);
                matmul_into_strided(
                    &mut dqb[hh * d..],
                    w,
                    dsm,
                    head(kb, m, dims, hh),
                    false,
                    Threads::One,
                );
                matmul_into_strided(
                    &mut dkb[hh * d..],
                    w,
                    dsm.t(),
                    head(qb, n, dims, hh),
                    false,
                    Threads::One,
                );
            }
        });
    (dq, dk, dv)
}

struct AttentionOp {
    /// The output `(b, n, h·d)`, computed before the op is applied and taken by its forward.
    output: Mutex<Option<(CpuStorage, Shape)>>,
    /// The attention weights `(b, h, n, m)`.
    p: Tensor,
    dims: Dims,
    scale: f64,
}

impl CustomOp3 for AttentionOp {
    fn name(&self) -> &'static str {
        "ssil-attention"
    }

    fn cpu_fwd(
        &self,
        _s1: &CpuStorage,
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
        out.ok_or_else(|| candle_core::Error::Msg(format!("{name}: forward run twice")))
    }

    fn bwd(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let name = self.name();
        let (q, k, v) = (
            q.detach().contiguous()?,
            k.detach().contiguous()?,
            v.detach().contiguous()?,
        );
        let grad = grad.detach().contiguous()?;
        let (qs, ql) = q.storage_and_layout();
        let (ks, kl) = k.storage_and_layout();
        let (vs, vl) = v.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let (ps, pl) = self.p.storage_and_layout();
        let (Storage::Cpu(qs), Storage::Cpu(ks), Storage::Cpu(vs), Storage::Cpu(gs), Storage::Cpu(ps)) =
            (&*qs, &*ks, &*vs, &*gs, &*ps)
        else {
            candle_core::bail!("{name}: CPU only");
        };
        let device = q.device();
        dispatch_float!(name, qs, T => {
            let (dq, dk, dv) = backward_kernel::<T>(
                (
                    kernel::contiguous(name, qs, ql)?,
                    kernel::contiguous(name, ks, kl)?,
                    kernel::contiguous(name, vs, vl)?,
                ),
                kernel::contiguous(name, ps, pl)?,
                kernel::contiguous(name, gs, gl)?,
                self.dims,
                self.scale,
            );
            Ok((
                Some(Tensor::from_vec(dq, q.shape(), device)?),
                Some(Tensor::from_vec(dk, k.shape(), device)?),
                Some(Tensor::from_vec(dv, v.shape(), device)?),
            ))
        })
    }
}

/// The sizes of an attention call on `q` `(batch, queries, heads·d)`, `k`, `v`
/// `(batch, keys, heads·d)`, or an error when they do not fit together.
pub(crate) fn check_dims(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> candle_core::Result<Dims> {
    let (b, n, width) = q.dims3()?;
    let (bk, m, wk) = k.dims3()?;
    if heads == 0 || !width.is_multiple_of(heads) || bk != b || wk != width || v.dims() != k.dims() {
        candle_core::bail!(
            "attention: q {:?}, k {:?}, v {:?}, {heads} heads",
            q.dims(),
            k.dims(),
            v.dims()
        );
    }
    Ok(Dims {
        batch: b,
        queries: n,
        keys: m,
        heads,
        head_dim: width / heads,
    })
}

/// Multi-head attention `softmax(Q Kᵀ / √d) V` per head.
///
/// `q` `(batch, queries, heads·d)`, `k`, `v` `(batch, keys, heads·d)` → the output
/// `(batch, queries, heads·d)` (differentiable in `q`, `k`, `v`) and the attention weights
/// `(batch, heads, queries, keys)` (detached, for inspection). Off the CPU, or inside
/// [`super::fallback::with_composite_ops`], runs [`super::fallback::multi_head_attention`].
///
/// # Errors
/// On mismatched shapes, `heads` not dividing the width, or (CPU kernel) a dtype other than
/// `f32`/`f64`.
pub fn multi_head_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
) -> candle_core::Result<(Tensor, Tensor)> {
    if !super::fallback::use_fused(q.device()) {
        return super::fallback::multi_head_attention(q, k, v, heads);
    }
    let dims = check_dims(q, k, v, heads)?;
    let Dims {
        batch: b,
        queries: n,
        keys: m,
        ..
    } = dims;
    let width = dims.width();
    let scale = 1.0 / (dims.head_dim as f64).sqrt();
    let name = "ssil-attention";
    let (qd, kd, vd) = (
        q.detach().contiguous()?,
        k.detach().contiguous()?,
        v.detach().contiguous()?,
    );
    let (o, p) = {
        let (qs, ql) = qd.storage_and_layout();
        let (ks, kl) = kd.storage_and_layout();
        let (vs, vl) = vd.storage_and_layout();
        let (Storage::Cpu(qs), Storage::Cpu(ks), Storage::Cpu(vs)) = (&*qs, &*ks, &*vs) else {
            candle_core::bail!("{name}: CPU only");
        };
        dispatch_float!(name, qs, T => {
            let (o, p) = forward_kernel::<T>(
                kernel::contiguous(name, qs, ql)?,
                kernel::contiguous(name, ks, kl)?,
                kernel::contiguous(name, vs, vl)?,
                dims,
                scale,
            );
            (T::to_cpu_storage_owned(o), Tensor::from_vec(p, (b, heads, n, m), q.device())?)
        })
    };
    let op = AttentionOp {
        output: Mutex::new(Some((o, Shape::from((b, n, width))))),
        p: p.clone(),
        dims,
        scale,
    };
    let out = q.apply_op3(k, v, op)?;
    Ok((out, p))
}
