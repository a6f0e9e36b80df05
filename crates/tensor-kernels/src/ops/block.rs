//! A whole pre-norm transformer block as one graph node with its own backward.
//!
//! `y = x1 + fc2(relu(fc1(LN2(x1))))` with `x1 = x + out(attn(q(LN_q(x)), k(LN_kv(c)), v(LN_kv(c))))`,
//! where the context `c` is `x` itself (self-attention, one layer norm `LN_q = LN_kv`) or a
//! second input (cross-attention). The parameters enter as one flat tensor gathered by a
//! `cat` (so the modules keep their own variables and names); the forward runs the crate's
//! kernels on plain slices and keeps the intermediates, and the backward runs their
//! backward kernels in reverse, by hand.
//!
//! Why: candle's backprop creates a zeroed gradient tensor for every input of every op and
//! adds each contribution into it (`GradStore::or_insert` + `Tensor::add`), so a block built
//! from ten ops over `(batch, tokens, d)` activations pays ten zeroed 2–8 MB tensors and ten
//! elementwise passes through candle's thread pool per step on top of the arithmetic. As one
//! node, only the block's input and its parameter vector get gradients from candle.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Storage, Tensor, WithDType};

use super::attention::{Dims, backward_kernel, forward_kernel};
use super::dense::{forward as dense_forward, pool};
use super::kernel::{self, Real, add_in_place, column_sums, relu_mask_in_place};
use super::layer_norm::{backward as ln_backward, forward as ln_forward};
use crate::gemm::{Field, RowMajor, matmul_into};
use crate::scratch::{give, take};

/// Where each parameter lies in the flat parameter vector.
#[derive(Debug, Clone)]
pub(super) struct ParamLayout {
    /// `[start, end)` per parameter, in [`Param`] order (the context norm absent for
    /// self-attention).
    ranges: Vec<(usize, usize)>,
    cross: bool,
}

/// The parameters, in the order the caller passes them.
#[derive(Debug, Clone, Copy)]
enum Param {
    NormQW,
    NormQB,
    NormKvW,
    NormKvB,
    Wq,
    Bq,
    Wk,
    Bk,
    Wv,
    Bv,
    Wo,
    Bo,
    Norm2W,
    Norm2B,
    W1,
    B1,
    W2,
    B2,
}

impl ParamLayout {
    fn index(&self, p: Param) -> usize {
        let i = p as usize;
        if self.cross || i < Param::NormKvW as usize {
            i
        } else {
            assert!(
                i > Param::NormKvB as usize,
                "self-attention blocks have no context norm"
            );
            i - 2
        }
    }

    fn get<'a, T>(&self, theta: &'a [T], p: Param) -> &'a [T] {
        let (a, b) = self.ranges[self.index(p)];
        &theta[a..b]
    }

    fn len(&self) -> usize {
        self.ranges.last().map_or(0, |r| r.1)
    }
}

/// The block's sizes.
#[derive(Debug, Clone, Copy)]
pub(super) struct BlockDims {
    attn: Dims,
    eps: f64,
}

/// The forward's intermediates, kept for the backward; their buffers go back to
/// [`crate::scratch`] when the graph holding them is dropped, for the next step's forward.
struct Saved<T: WithDType> {
    /// `LN_q(x)`, and `LN_kv(c)` for cross-attention.
    hq: Vec<T>,
    hkv: Option<Vec<T>>,
    q: Vec<T>,
    k: Vec<T>,
    v: Vec<T>,
    o: Vec<T>,
    x1: Vec<T>,
    h2: Vec<T>,
    f: Vec<T>,
}

impl<T: WithDType> Drop for Saved<T> {
    fn drop(&mut self) {
        let Self {
            hq,
            hkv,
            q,
            k,
            v,
            o,
            x1,
            h2,
            f,
        } = self;
        for buffer in [hq, q, k, v, o, x1, h2, f].into_iter().chain(hkv.as_mut()) {
            give(std::mem::take(buffer));
        }
    }
}

fn block_forward<T: Real + Field>(
    x: &[T],
    ctx: Option<&[T]>,
    theta: &[T],
    lay: &ParamLayout,
    dims: BlockDims,
) -> (Vec<T>, Vec<T>, Saved<T>) {
    let g = |p| lay.get(theta, p);
    let eps = dims.eps;
    let hq = ln_forward(x, g(Param::NormQW), g(Param::NormQB), eps);
    let hkv = ctx.map(|c| ln_forward(c, g(Param::NormKvW), g(Param::NormKvB), eps));
    let kv_in = hkv.as_deref().unwrap_or(&hq);
    let q = dense_forward(&hq, g(Param::Wq), g(Param::Bq), false);
    let k = dense_forward(kv_in, g(Param::Wk), g(Param::Bk), false);
    let v = dense_forward(kv_in, g(Param::Wv), g(Param::Bv), false);
    let scale = 1.0 / (dims.attn.head_dim as f64).sqrt();
    let (o, p) = forward_kernel(&q, &k, &v, dims.attn, scale);
    let mut x1 = dense_forward(&o, g(Param::Wo), g(Param::Bo), false);
    add_in_place(&mut x1, x);
    let h2 = ln_forward(&x1, g(Param::Norm2W), g(Param::Norm2B), eps);
    let f = dense_forward(&h2, g(Param::W1), g(Param::B1), true);
    let mut y = dense_forward(&f, g(Param::W2), g(Param::B2), false);
    add_in_place(&mut y, &x1);
    (
        y,
        p,
        Saved {
            hq,
            hkv,
            q,
            k,
            v,
            o,
            x1,
            h2,
            f,
        },
    )
}

/// The backward of a dense layer `y = x Wᵀ + b` (`x` `(rows, in)`, `w` `(out, in)`, `dy`
/// `(rows, out)`): writes `dW`, `db` and `dy · W` into `dx` (added to it when `accumulate`).
fn dense_backward<T: Real + Field>(
    x: &[T],
    w: &[T],
    dy: &[T],
    (dw, db): (&mut [T], &mut [T]),
    (dx, accumulate): (&mut [T], bool),
) {
    let out = db.len();
    let input = w.len() / out;
    let rows = dy.len() / out;
    let g = RowMajor::new(dy, rows, out);
    matmul_into(dw, g.t(), RowMajor::new(x, rows, input), false, pool());
    db.copy_from_slice(&column_sums(dy, out));
    matmul_into(dx, g, RowMajor::new(w, out, input), accumulate, pool());
}

/// A layer norm's backward: writes `dγ`, `dβ` and adds `dx` into `dx_acc` (when given).
fn ln_backward_into<T: Real>(
    x: &[T],
    gamma: &[T],
    dy: &[T],
    eps: f64,
    dx_acc: Option<&mut [T]>,
    (dg, db): (&mut [T], &mut [T]),
) {
    let d = gamma.len();
    let rows = x.len() / d;
    let packed = ln_backward(x, gamma, dy, eps);
    if let Some(dx_acc) = dx_acc {
        add_in_place(dx_acc, &packed[..rows * d]);
    }
    dg.copy_from_slice(&packed[rows * d..(rows + 1) * d]);
    db.copy_from_slice(&packed[(rows + 1) * d..]);
    give(packed);
}

/// Which input gradients the caller needs (candle asks for none of an input that is neither
/// a variable nor computed from one).
#[derive(Debug, Clone, Copy)]
struct Wanted {
    dx: bool,
    dctx: bool,
}

/// `(dx, dctx, dθ)` from `dy` (`p`: the attention weights of the forward); `dx` and `dctx`
/// only where `wanted`.
#[allow(clippy::too_many_arguments)] // the block's inputs, its saved state and the gradient
fn block_backward<T: Real + Field>(
    (x, ctx): (&[T], Option<&[T]>),
    theta: &[T],
    lay: &ParamLayout,
    dims: BlockDims,
    s: &Saved<T>,
    p: &[T],
    dy: &[T],
    wanted: Wanted,
) -> (Option<Vec<T>>, Option<Vec<T>>, Vec<T>) {
    let g = |p| lay.get(theta, p);
    let mut dtheta = vec![T::zero(); lay.len()];
    // Two disjoint parameter gradients at once.
    macro_rules! pair {
        ($a:expr, $b:expr) => {{
            let (ia, ib) = (lay.index($a), lay.index($b));
            debug_assert_eq!(ib, ia + 1);
            let (lo, hi) = (lay.ranges[ia], lay.ranges[ib]);
            let (first, second) = dtheta[lo.0..hi.1].split_at_mut(lo.1 - lo.0);
            (first, second)
        }};
    }
    // Every temporary below comes from the scratch pool with unspecified contents and is
    // written whole (a product that overwrites, or a copy) before it is read.
    // MLP: y = x1 + fc2(f), f = relu(fc1(h2)).
    let mut df = take::<T>(s.f.len());
    dense_backward(
        &s.f,
        g(Param::W2),
        dy,
        pair!(Param::W2, Param::B2),
        (&mut df, false),
    );
    relu_mask_in_place(&mut df, &s.f);
    let mut dh2 = take::<T>(s.h2.len());
    dense_backward(
        &s.h2,
        g(Param::W1),
        &df,
        pair!(Param::W1, Param::B1),
        (&mut dh2, false),
    );
    give(df);
    let mut dx1 = take::<T>(dy.len());
    dx1.copy_from_slice(dy);
    ln_backward_into(
        &s.x1,
        g(Param::Norm2W),
        &dh2,
        dims.eps,
        Some(&mut dx1),
        pair!(Param::Norm2W, Param::Norm2B),
    );
    give(dh2);
    // Attention: x1 = x + out(o).
    let mut d_o = take::<T>(s.o.len());
    dense_backward(
        &s.o,
        g(Param::Wo),
        &dx1,
        pair!(Param::Wo, Param::Bo),
        (&mut d_o, false),
    );
    let scale = 1.0 / (dims.attn.head_dim as f64).sqrt();
    let (dq, dk, dv) = backward_kernel((&s.q, &s.k, &s.v), p, &d_o, dims.attn, scale);
    give(d_o);
    let mut dhq = take::<T>(s.hq.len());
    dense_backward(
        &s.hq,
        g(Param::Wq),
        &dq,
        pair!(Param::Wq, Param::Bq),
        (&mut dhq, false),
    );
    give(dq);
    // Self-attention: keys and values come from `LN(x)` too, so their input gradients add
    // into `dhq`; cross-attention: into the context's own.
    let kv_in = s.hkv.as_deref().unwrap_or(&s.hq);
    let mut dhkv_own = s.hkv.as_ref().map(|h| take::<T>(h.len()));
    {
        let (dhkv, first) = match dhkv_own.as_deref_mut() {
            Some(own) => (own, false),
            None => (&mut dhq[..], true),
        };
        dense_backward(
            kv_in,
            g(Param::Wk),
            &dk,
            pair!(Param::Wk, Param::Bk),
            (&mut *dhkv, first),
        );
        dense_backward(
            kv_in,
            g(Param::Wv),
            &dv,
            pair!(Param::Wv, Param::Bv),
            (dhkv, true),
        );
    }
    give(dk);
    give(dv);
    let mut dx = dx1;
    ln_backward_into(
        x,
        g(Param::NormQW),
        &dhq,
        dims.eps,
        wanted.dx.then_some(&mut dx[..]),
        pair!(Param::NormQW, Param::NormQB),
    );
    give(dhq);
    let dctx = match (ctx, dhkv_own) {
        (Some(c), Some(dhkv)) => {
            let mut dc = wanted.dctx.then(|| vec![T::zero(); c.len()]);
            ln_backward_into(
                c,
                g(Param::NormKvW),
                &dhkv,
                dims.eps,
                dc.as_deref_mut(),
                pair!(Param::NormKvW, Param::NormKvB),
            );
            give(dhkv);
            dc
        }
        _ => None,
    };
    debug_assert_eq!(dx.len(), dims.attn.batch * dims.attn.queries * dims.attn.width());
    let dx = if wanted.dx {
        Some(dx)
    } else {
        give(dx);
        None
    };
    (dx, dctx, dtheta)
}

/// The forward's output and intermediates, handed from [`transformer_block`] to the op.
struct BlockOp {
    output: Mutex<Option<(CpuStorage, Shape)>>,
    saved: Mutex<Option<SavedAny>>,
    /// The attention weights `(b, h, n, m)` (also returned to the caller).
    p: Tensor,
    lay: ParamLayout,
    dims: BlockDims,
}

enum SavedAny {
    F32(Saved<f32>),
    F64(Saved<f64>),
}

impl BlockOp {
    fn take_output(&self, name: &str) -> candle_core::Result<(CpuStorage, Shape)> {
        self.output
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))?
            .take()
            .ok_or_else(|| candle_core::Error::Msg(format!("{name}: forward run twice")))
    }

    /// `(dx, dctx, dθ)` as tensors shaped like the inputs; `dx` and `dctx` only for an input
    /// that tracks its graph (candle would otherwise zero and add a gradient nobody reads).
    fn grads(
        &self,
        name: &'static str,
        x: &Tensor,
        ctx: Option<&Tensor>,
        theta: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Tensor)> {
        let wanted = Wanted {
            dx: x.track_op(),
            dctx: ctx.is_some_and(Tensor::track_op),
        };
        let saved = self
            .saved
            .lock()
            .map_err(|_| candle_core::Error::Msg(format!("{name}: poisoned")))?;
        let Some(saved) = saved.as_ref() else {
            candle_core::bail!("{name}: backward before forward");
        };
        let (x, theta, grad) = (
            x.detach().contiguous()?,
            theta.detach().contiguous()?,
            grad.detach().contiguous()?,
        );
        let ctx = ctx.map(|c| c.detach().contiguous()).transpose()?;
        let (xs, xl) = x.storage_and_layout();
        let (ts, tl) = theta.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let (ps, pl) = self.p.storage_and_layout();
        let cs = ctx.as_ref().map(Tensor::storage_and_layout);
        let (Storage::Cpu(xs), Storage::Cpu(ts), Storage::Cpu(gs), Storage::Cpu(ps)) =
            (&*xs, &*ts, &*gs, &*ps)
        else {
            candle_core::bail!("{name}: CPU only");
        };
        let device = x.device();
        macro_rules! run {
            ($t:ty, $saved:expr) => {{
                let c = match &cs {
                    Some((s, l)) => {
                        let Storage::Cpu(s) = &**s else {
                            candle_core::bail!("{name}: CPU only");
                        };
                        Some(kernel::contiguous::<$t>(name, s, l)?)
                    }
                    None => None,
                };
                let (dx, dc, dt) = block_backward::<$t>(
                    (kernel::contiguous(name, xs, xl)?, c),
                    kernel::contiguous(name, ts, tl)?,
                    &self.lay,
                    self.dims,
                    $saved,
                    kernel::contiguous(name, ps, pl)?,
                    kernel::contiguous(name, gs, gl)?,
                    wanted,
                );
                let dc = match (dc, &ctx) {
                    (Some(dc), Some(c)) => Some(Tensor::from_vec(dc, c.shape(), device)?),
                    _ => None,
                };
                Ok((
                    dx.map(|dx| Tensor::from_vec(dx, x.shape(), device))
                        .transpose()?,
                    dc,
                    Tensor::from_vec(dt, theta.shape(), device)?,
                ))
            }};
        }
        match saved {
            SavedAny::F32(s) => run!(f32, s),
            SavedAny::F64(s) => run!(f64, s),
        }
    }
}

/// The self-attention form: inputs `(x, θ)`.
struct SelfBlockOp(BlockOp);

/// The cross-attention form: inputs `(x, context, θ)`.
struct CrossBlockOp(BlockOp);

impl CustomOp2 for SelfBlockOp {
    fn name(&self) -> &'static str {
        "ssil-self-attention-block"
    }

    fn cpu_fwd(
        &self,
        _: &CpuStorage,
        _: &Layout,
        _: &CpuStorage,
        _: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        self.0.take_output(self.name())
    }

    fn bwd(
        &self,
        x: &Tensor,
        theta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, _, dt) = self.0.grads(self.name(), x, None, theta, grad)?;
        Ok((dx, Some(dt)))
    }
}

impl CustomOp3 for CrossBlockOp {
    fn name(&self) -> &'static str {
        "ssil-cross-attention-block"
    }

    fn cpu_fwd(
        &self,
        _: &CpuStorage,
        _: &Layout,
        _: &CpuStorage,
        _: &Layout,
        _: &CpuStorage,
        _: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        self.0.take_output(self.name())
    }

    fn bwd(
        &self,
        x: &Tensor,
        ctx: &Tensor,
        theta: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dc, dt) = self.0.grads(self.name(), x, Some(ctx), theta, grad)?;
        Ok((dx, dc, Some(dt)))
    }
}

/// Checks the block's inputs (parameter count and shapes, context batch, heads dividing the
/// width) and returns where each parameter lies in the flat vector and the block's sizes.
pub(super) fn check(
    x: &Tensor,
    context: Option<&Tensor>,
    params: &[&Tensor],
    heads: usize,
    eps: f64,
) -> candle_core::Result<(ParamLayout, BlockDims)> {
    let name = "ssil-attention-block";
    let cross = context.is_some();
    let want = if cross { 18 } else { 16 };
    if params.len() != want {
        candle_core::bail!("{name}: {} parameters, expected {want}", params.len());
    }
    let (b, n, d) = x.dims3()?;
    let (m, dc) = match context {
        Some(c) => {
            let (bc, m, dc) = c.dims3()?;
            if bc != b {
                candle_core::bail!("{name}: context batch {bc} for input batch {b}");
            }
            (m, dc)
        }
        None => (n, d),
    };
    let hidden = params[params.len() - 4].dims2()?.0;
    let mut expect: Vec<Vec<usize>> = vec![vec![d], vec![d]];
    if cross {
        expect.extend([vec![dc], vec![dc]]);
    }
    expect.extend([
        vec![d, d],
        vec![d],
        vec![d, dc],
        vec![d],
        vec![d, dc],
        vec![d],
        vec![d, d],
        vec![d],
        vec![d],
        vec![d],
        vec![hidden, d],
        vec![hidden],
        vec![d, hidden],
        vec![d],
    ]);
    let mut ranges = Vec::with_capacity(want);
    let mut at = 0;
    for (p, e) in params.iter().zip(&expect) {
        if p.dims() != e.as_slice() {
            candle_core::bail!("{name}: a parameter is {:?}, expected {e:?}", p.dims());
        }
        ranges.push((at, at + p.elem_count()));
        at += p.elem_count();
    }
    if heads == 0 || !d.is_multiple_of(heads) {
        candle_core::bail!("{name}: {heads} heads do not divide width {d}");
    }
    let lay = ParamLayout { ranges, cross };
    let dims = BlockDims {
        attn: Dims {
            batch: b,
            queries: n,
            keys: m,
            heads,
            head_dim: d / heads,
        },
        eps,
    };
    Ok((lay, dims))
}

/// A pre-norm transformer block as one graph node: `x` `(batch, queries, d)`, `context`
/// `(batch, keys, d)` for cross-attention (`None`: self-attention), `params` in the order
/// norm_q (weight, bias), norm_kv (weight, bias; cross-attention only), q, k, v, out
/// (weight, bias each), norm2 (weight, bias), fc1, fc2 (weight, bias each).
///
/// Returns the block output `(batch, queries, d)` (differentiable in `x`, `context` and every
/// parameter) and the attention weights `(batch, heads, queries, keys)` (detached). Off the
/// CPU, or inside [`super::fallback::with_composite_ops`], runs
/// [`super::fallback::transformer_block`].
///
/// # Errors
/// On a wrong number of parameters, mismatched shapes, or (CPU kernel) a dtype other than
/// `f32`/`f64`.
pub fn transformer_block(
    x: &Tensor,
    context: Option<&Tensor>,
    params: &[&Tensor],
    heads: usize,
    eps: f64,
) -> candle_core::Result<(Tensor, Tensor)> {
    if !super::fallback::use_fused(x.device()) {
        return super::fallback::transformer_block(x, context, params, heads, eps);
    }
    let name = "ssil-attention-block";
    let (lay, dims) = check(x, context, params, heads, eps)?;
    let Dims {
        batch: b,
        queries: n,
        keys: m,
        ..
    } = dims.attn;
    let flat: Vec<Tensor> = params
        .iter()
        .map(|p| p.flatten_all())
        .collect::<candle_core::Result<_>>()?;
    let theta = Tensor::cat(&flat, 0)?;
    let (xd, td) = (x.detach().contiguous()?, theta.detach().contiguous()?);
    let cd = context.map(|c| c.detach().contiguous()).transpose()?;
    let (out, p, saved) = {
        let (xs, xl) = xd.storage_and_layout();
        let (ts, tl) = td.storage_and_layout();
        let cs = cd.as_ref().map(Tensor::storage_and_layout);
        let (Storage::Cpu(xs), Storage::Cpu(ts)) = (&*xs, &*ts) else {
            candle_core::bail!("{name}: CPU only");
        };
        macro_rules! run {
            ($t:ty, $wrap:ident) => {{
                let c = match &cs {
                    Some((s, l)) => {
                        let Storage::Cpu(s) = &**s else {
                            candle_core::bail!("{name}: CPU only");
                        };
                        Some(kernel::contiguous::<$t>(name, s, l)?)
                    }
                    None => None,
                };
                let (y, p, saved) = block_forward::<$t>(
                    kernel::contiguous(name, xs, xl)?,
                    c,
                    kernel::contiguous(name, ts, tl)?,
                    &lay,
                    dims,
                );
                let p = Tensor::from_vec(p, (b, heads, n, m), x.device())?;
                (<$t>::to_cpu_storage_owned(y), p, SavedAny::$wrap(saved))
            }};
        }
        match xs {
            CpuStorage::F32(_) => run!(f32, F32),
            CpuStorage::F64(_) => run!(f64, F64),
            _ => candle_core::bail!("{name}: only f32 and f64 are supported"),
        }
    };
    let op = BlockOp {
        output: Mutex::new(Some((out, x.shape().clone()))),
        saved: Mutex::new(Some(saved)),
        p: p.clone(),
        lay,
        dims,
    };
    let y = match context {
        Some(c) => x
            .contiguous()?
            .apply_op3(&c.contiguous()?, &theta, CrossBlockOp(op))?,
        None => x.contiguous()?.apply_op2(&theta, SelfBlockOp(op))?,
    };
    Ok((y, p))
}
