//! Layer normalisation over the last dimension as one custom op with its own backward.
//!
//! candle 0.11's `candle_nn::LayerNorm` has no backward pass (the layers before it silently get no
//! gradient); this op computes the forward in one pass per row and the backward (input, scale and
//! shift gradients) in one pass per row, recomputing the row statistics instead of storing them.

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor, WithDType};
use rayon::prelude::*;

use super::kernel::{self, ROW_BLOCK, Real, dispatch_float, vectorized};

/// `y = (x − mean) / sqrt(var + eps) · gamma + beta` over the last dimension.
#[derive(Debug, Clone, Copy)]
struct LayerNormOp {
    eps: f64,
}

/// The backward kernel: from `(x, gamma, dy)` it returns `(rows + 2, d)` packed as
/// `[dx; dgamma; dbeta]`.
#[derive(Debug, Clone, Copy)]
struct LayerNormBwdOp {
    eps: f64,
}

/// Partial sums per lane: a row's sums are taken in 8 interleaved lanes added in a fixed order
/// (so they vectorise and stay deterministic).
const LANES: usize = 8;

#[inline(always)]
fn lane_total<T: Real>(acc: [T; LANES]) -> T {
    let mut s = T::zero();
    for a in acc {
        s += a;
    }
    s
}

#[inline(always)]
fn moments<T: Real>(x: &[T], eps: f64) -> (T, T) {
    let n = T::from_f64(x.len() as f64);
    let mut acc = [T::zero(); LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    let mut s = lane_total(acc);
    for &v in chunks.remainder() {
        s += v;
    }
    let mean = s / n;
    let mut acc = [T::zero(); LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            let d = v - mean;
            *a += d * d;
        }
    }
    let mut q = lane_total(acc);
    for &v in chunks.remainder() {
        let d = v - mean;
        q += d * d;
    }
    let var = q / n;
    (mean, T::one() / (var + T::from_f64(eps)).sqrt_())
}

pub(crate) fn forward<T: Real>(x: &[T], gamma: &[T], beta: &[T], eps: f64) -> Vec<T> {
    let d = gamma.len();
    // every value is written below
    let mut out = crate::scratch::take::<T>(x.len());
    out.par_chunks_mut(d * ROW_BLOCK)
        .zip(x.par_chunks(d * ROW_BLOCK))
        .for_each(|(o, xs)| {
            vectorized(
                #[inline(always)]
                || {
                    for (orow, xrow) in o.chunks_exact_mut(d).zip(xs.chunks_exact(d)) {
                        let (mean, rstd) = moments(xrow, eps);
                        for (((o, &x), &g), &b) in orow.iter_mut().zip(xrow).zip(gamma).zip(beta) {
                            *o = (x - mean) * rstd * g + b;
                        }
                    }
                },
            );
        });
    out
}

/// `[dx; dγ; dβ]`, packed as `(rows + 2) · d` values.
pub(crate) fn backward<T: Real>(x: &[T], gamma: &[T], dy: &[T], eps: f64) -> Vec<T> {
    let d = gamma.len();
    let rows = x.len() / d;
    let n = T::from_f64(d as f64);
    // dx is written whole below; dγ and dβ are sums from zero
    let mut out = crate::scratch::take::<T>((rows + 2) * d);
    let (dx, params) = out.split_at_mut(rows * d);
    params.fill(T::zero());
    let partials: Vec<(Vec<T>, Vec<T>)> = dx
        .par_chunks_mut(d * ROW_BLOCK)
        .zip(x.par_chunks(d * ROW_BLOCK))
        .zip(dy.par_chunks(d * ROW_BLOCK))
        .map(|((dxs, xs), dys)| {
            let mut dg = vec![T::zero(); d];
            let mut db = vec![T::zero(); d];
            vectorized(
                #[inline(always)]
                || {
                    for ((dxrow, xrow), dyrow) in dxs
                        .chunks_exact_mut(d)
                        .zip(xs.chunks_exact(d))
                        .zip(dys.chunks_exact(d))
                    {
                        let (mean, rstd) = moments(xrow, eps);
                        let (mut a1, mut a2) = ([T::zero(); LANES], [T::zero(); LANES]);
                        let term = |x: T, dy: T, g: T| {
                            let dyg = dy * g;
                            (dyg, dyg * ((x - mean) * rstd))
                        };
                        let (cx, cy, cg) = (
                            xrow.chunks_exact(LANES),
                            dyrow.chunks_exact(LANES),
                            gamma.chunks_exact(LANES),
                        );
                        let (rx, ry, rg) = (cx.remainder(), cy.remainder(), cg.remainder());
                        for ((x8, y8), g8) in cx.zip(cy).zip(cg) {
                            for l in 0..LANES {
                                let (t1, t2) = term(x8[l], y8[l], g8[l]);
                                a1[l] += t1;
                                a2[l] += t2;
                            }
                        }
                        let (mut s1, mut s2) = (lane_total(a1), lane_total(a2));
                        for ((&x, &dy), &g) in rx.iter().zip(ry).zip(rg) {
                            let (t1, t2) = term(x, dy, g);
                            s1 += t1;
                            s2 += t2;
                        }
                        for (((&x, &dy), dg), db) in
                            xrow.iter().zip(dyrow).zip(dg.iter_mut()).zip(db.iter_mut())
                        {
                            *dg += dy * ((x - mean) * rstd);
                            *db += dy;
                        }
                        let m1 = s1 / n;
                        let m2 = s2 / n;
                        for (((dx, &x), &dy), &g) in dxrow.iter_mut().zip(xrow).zip(dyrow).zip(gamma) {
                            let xhat = (x - mean) * rstd;
                            *dx = rstd * (dy * g - m1 - xhat * m2);
                        }
                    }
                },
            );
            (dg, db)
        })
        .collect();
    let (pg, pb) = params.split_at_mut(d);
    for (dg, db) in partials {
        for (a, v) in pg.iter_mut().zip(dg) {
            *a += v;
        }
        for (a, v) in pb.iter_mut().zip(db) {
            *a += v;
        }
    }
    out
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "ssil-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        dispatch_float!(name, s1, T => {
            let x = kernel::contiguous::<T>(name, s1, l1)?;
            let g = kernel::contiguous::<T>(name, s2, l2)?;
            let b = kernel::contiguous::<T>(name, s3, l3)?;
            check_dims(name, l1, g.len(), b.len())?;
            let y = forward(x, g, b, self.eps);
            Ok((T::to_cpu_storage_owned(y), l1.shape().clone()))
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let d = gamma.elem_count();
        let rows = x.elem_count() / d.max(1);
        let packed = x
            .apply_op3_no_bwd(gamma, &grad, &LayerNormBwdOp { eps: self.eps })?
            .reshape((rows + 2, d))?;
        let dx = packed.narrow(0, 0, rows)?.reshape(x.shape())?;
        let dg = packed.narrow(0, rows, 1)?.reshape(gamma.shape())?;
        let db = packed.narrow(0, rows + 1, 1)?.reshape(beta.shape())?;
        Ok((Some(dx), Some(dg), Some(db)))
    }
}

impl CustomOp3 for LayerNormBwdOp {
    fn name(&self) -> &'static str {
        "ssil-layer-norm-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let name = self.name();
        dispatch_float!(name, s1, T => {
            let x = kernel::contiguous::<T>(name, s1, l1)?;
            let g = kernel::contiguous::<T>(name, s2, l2)?;
            let dy = kernel::contiguous::<T>(name, s3, l3)?;
            check_dims(name, l1, g.len(), g.len())?;
            let d = g.len();
            let out = backward(x, g, dy, self.eps);
            let rows = x.len() / d;
            Ok((T::to_cpu_storage_owned(out), Shape::from((rows + 2, d))))
        })
    }
}

fn check_dims(name: &str, l: &Layout, g: usize, b: usize) -> candle_core::Result<()> {
    let d = l.dims().last().copied().unwrap_or(0);
    if d == 0 || g != d || b != d {
        candle_core::bail!("{name}: last dimension {d} does not match gamma {g} / beta {b}");
    }
    Ok(())
}

/// Layer norm of `x` over its last dimension: `(x − mean) / sqrt(var + eps) · gamma + beta`,
/// with gradients for all three inputs.
///
/// `x`: `(…, d)`; `gamma`, `beta`: `(d,)`. Returns the shape of `x`. Off the CPU, or inside
/// [`super::fallback::with_composite_ops`], runs [`super::fallback::layer_norm`].
///
/// # Errors
/// On mismatched dimensions, or (CPU kernel) a dtype other than `f32`/`f64`.
pub fn layer_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f64) -> candle_core::Result<Tensor> {
    if !super::fallback::use_fused(x.device()) {
        return super::fallback::layer_norm(x, gamma, beta, eps);
    }
    let x = x.contiguous()?;
    let gamma = gamma.contiguous()?;
    let beta = beta.contiguous()?;
    x.apply_op3(&gamma, &beta, LayerNormOp { eps })
}
