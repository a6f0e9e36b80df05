//! 2-D convolution in NHWC layout through im2col + one large matmul, as a candle custom op with
//! its own backward.
//!
//! candle 0.11's CPU `conv2d` backward is slow (a loop-nest `conv_transpose2d` for the input
//! gradient, a dilated convolution for the kernel gradient) and fails when height and width
//! round differently under the stride. Here:
//!
//! * forward: images are processed in parallel (one task per image); each image's output rows
//!   go in blocks of about 1 MiB of im2col values (`(rows, k·k·c_in)`, columns `(ky, kx, c)`,
//!   one contiguous copy per kernel row) in a scratch buffer reused across blocks, each block
//!   multiplied by the `(k·k·c_in, c_out)` weight matrix straight into the output rows (faer's
//!   matmul on slice views, on the task's own thread), then the bias and ReLU in place. With
//!   fewer images than threads (inference) the blocks are smaller and run in parallel, so
//!   im2col is spread over the pool as well (batch-1 PilotNet 4.8 → 3.4 ms). Blocks stay in L2
//!   for the matmul's packing; a strided input (the NCHW-permuted image batch) is first copied
//!   to contiguous NHWC once. The output is NHWC, so the next layer reads contiguous channel
//!   runs and the last layer's tokens are a plain reshape.
//! * backward: per image and block, one branch-free pass masks the output gradient by the ReLU
//!   and sums the bias gradient (it vectorises; the branchy form was a third of the first
//!   layer's backward); im2col is recomputed; the kernel gradient is accumulated in place,
//!   `dW += colsᵀ · dY`; the input gradient, only when the input needs one (never for the
//!   images), is `dY · Wᵀ` followed by a col2im pass into the image's slice. Per-image partial
//!   sums are added in image order, so results do not depend on the thread count.
//!
//! [`conv_relu_stack`] runs a chain of such layers (PilotNet's five) as a single graph node that
//! keeps the intermediate activations itself: measured 197 → 183 ms per PilotNet training step
//! (medians of three interleaved runs), since candle's backprop would otherwise allocate a
//! zeroed buffer and add into it for every intermediate activation's gradient.
//!
//! The op is one graph node: candle's backprop allocates and accumulates a gradient buffer per
//! node, so fusing bias and ReLU into the convolution also saves two full passes per layer.
//!
//! Both ops have CPU kernels only. Off the CPU (or on it inside
//! [`cross_attention::ops::fallback::with_composite_ops`]) they run [`conv2d_nhwc_composite`]
//! and [`conv_relu_stack_composite`]: the same NHWC im2col + matmul from plain candle ops
//! (padding, one `index_select`, matmul, broadcast add, ReLU), differentiated by candle. Tested
//! against the kernels on the CPU; not measured on a GPU.

use candle_core::{CpuStorage, CustomOp3, Device, Layout, Shape, Storage, Tensor, WithDType};
use candle_nn::{Init, VarBuilder};
use cross_attention::gemm::{Field, RowMajor, Threads, matmul_into};
use cross_attention::ops::{Real, fallback};
use cross_attention::scratch;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Kernel size, stride and zero padding of a square convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvGeometry {
    /// Kernel height and width.
    pub kernel: usize,
    /// Stride in both directions.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl ConvGeometry {
    /// The output size of one spatial dimension of size `n`, or `None` when the kernel does not
    /// fit.
    #[must_use]
    pub fn out_size(&self, n: usize) -> Option<usize> {
        let padded = n + 2 * self.padding;
        if self.stride == 0 || self.kernel == 0 || padded < self.kernel {
            None
        } else {
            Some((padded - self.kernel) / self.stride + 1)
        }
    }
}

/// The NHWC dimensions and strides of an op input.
#[derive(Debug, Clone, Copy)]
struct Nhwc {
    b: usize,
    h: usize,
    w: usize,
    c: usize,
    strides: [usize; 4],
    offset: usize,
}

impl Nhwc {
    fn of(name: &str, l: &Layout) -> candle_core::Result<Self> {
        match (l.dims(), l.stride()) {
            (&[b, h, w, c], &[sb, sh, sw, sc]) => Ok(Self {
                b,
                h,
                w,
                c,
                strides: [sb, sh, sw, sc],
                offset: l.start_offset(),
            }),
            (d, _) => candle_core::bail!("{name}: expected a (batch, h, w, c) input, got {d:?}"),
        }
    }
}

/// im2col of output rows `rows` of image `bi`, appended to `dst` (rows of `k·k·c`, rows ordered `(oy, ox)`, columns
/// `(ky, kx, c)`), reading the input through its strides (so an NCHW-permuted view works) and
/// writing zeros for padding.
fn im2col_append<T: WithDType>(
    dst: &mut Vec<T>,
    x: &[T],
    d: Nhwc,
    (bi, rows): (usize, std::ops::Range<usize>),
    g: ConvGeometry,
    ow: usize,
) {
    let (k, c) = (g.kernel, d.c);
    let [sb, sh, sw, sc] = d.strides;
    // pixels of a row are contiguous runs of channels: one copy per kernel row
    let runs = sc == 1 && sw == c;
    for r in rows {
        let (oy, ox) = (r / ow, r % ow);
        let x0 = (ox * g.stride).checked_sub(g.padding);
        let inside = x0.is_some_and(|x0| x0 + k <= d.w);
        for ky in 0..k {
            let Some(iy) = (oy * g.stride + ky).checked_sub(g.padding).filter(|&y| y < d.h) else {
                dst.resize(dst.len() + k * c, T::zero());
                continue;
            };
            if let (true, true, Some(x0)) = (runs, inside, x0) {
                let base = d.offset + bi * sb + iy * sh + x0 * sw;
                dst.extend_from_slice(&x[base..base + k * c]);
                continue;
            }
            for kx in 0..k {
                match (ox * g.stride + kx).checked_sub(g.padding).filter(|&x| x < d.w) {
                    Some(ix) => {
                        let base = d.offset + bi * sb + iy * sh + ix * sw;
                        if sc == 1 {
                            dst.extend_from_slice(&x[base..base + c]);
                        } else {
                            dst.extend((0..c).map(|ci| x[base + ci * sc]));
                        }
                    }
                    None => dst.resize(dst.len() + c, T::zero()),
                }
            }
        }
    }
}

/// col2im of a block of rows starting at output row `r0` of one image: the adjoint of
/// [`im2col_append`], adding `(rows, k·k·c)` into the contiguous `(h, w, c)` buffer `img`.
fn col2im_rows<T: WithDType>(
    img: &mut [T],
    cols: &[T],
    r0: usize,
    (h, w, c): (usize, usize, usize),
    g: ConvGeometry,
    ow: usize,
) {
    let k = g.kernel;
    let cols_per_row = k * k * c;
    for (r, row) in cols.chunks_exact(cols_per_row).enumerate() {
        let (oy, ox) = ((r0 + r) / ow, (r0 + r) % ow);
        let x0 = (ox * g.stride).checked_sub(g.padding);
        let inside = x0.is_some_and(|x0| x0 + k <= w);
        for ky in 0..k {
            let Some(iy) = (oy * g.stride + ky).checked_sub(g.padding).filter(|&y| y < h) else {
                continue;
            };
            let src_row = &row[ky * k * c..(ky + 1) * k * c];
            if let (true, Some(x0)) = (inside, x0) {
                // the kernel row's pixels are one contiguous run of the image row
                let dst = &mut img[(iy * w + x0) * c..(iy * w + x0 + k) * c];
                for (dv, &sv) in dst.iter_mut().zip(src_row) {
                    *dv += sv;
                }
                continue;
            }
            for kx in 0..k {
                let Some(ix) = (ox * g.stride + kx).checked_sub(g.padding).filter(|&x| x < w) else {
                    continue;
                };
                let dst = &mut img[(iy * w + ix) * c..][..c];
                for (dv, &sv) in dst.iter_mut().zip(&src_row[kx * c..(kx + 1) * c]) {
                    *dv += sv;
                }
            }
        }
    }
}

fn output_dims(name: &str, d: Nhwc, g: ConvGeometry) -> candle_core::Result<(usize, usize)> {
    match (g.out_size(d.h), g.out_size(d.w)) {
        (Some(oh), Some(ow)) => Ok((oh, ow)),
        _ => candle_core::bail!(
            "{name}: kernel {} does not fit a {}×{} input with padding {}",
            g.kernel,
            d.h,
            d.w,
            g.padding
        ),
    }
}

/// The fused convolution op: `(x (b, h, w, c_in), weight (c_out, c_in, k, k), bias (c_out,))` →
/// `act(conv(x) + bias)` `(b, oh, ow, c_out)`.
#[derive(Debug, Clone, Copy)]
struct ConvOp {
    geometry: ConvGeometry,
    relu: bool,
}

/// The contiguous `(c_out, c_in, k, k)` weight as the `(k·k·c_in, c_out)` matrix matching
/// im2col's column order.
fn weight_matrix_of<T: WithDType>(w: &[T], c_out: usize, c_in: usize, k: usize) -> Vec<T> {
    let mut m = vec![T::zero(); w.len()];
    for o in 0..c_out {
        for ci in 0..c_in {
            for ky in 0..k {
                for kx in 0..k {
                    m[((ky * k + kx) * c_in + ci) * c_out + o] = w[((o * c_in + ci) * k + ky) * k + kx];
                }
            }
        }
    }
    m
}

/// Reads the contiguous data of a CPU tensor.
fn with_slice<T: WithDType, R>(
    t: &Tensor,
    f: impl FnOnce(&[T]) -> candle_core::Result<R>,
) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else {
        candle_core::bail!("ssil-conv2d: CPU tensors only");
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("ssil-conv2d: expected a contiguous tensor");
    };
    f(&T::cpu_storage_as_slice(cpu)?[start..end])
}

/// A contiguous NHWC copy of a strided input (an NCHW-permuted image batch), so im2col copies
/// whole kernel rows; `None` when the input is already contiguous.
fn contiguous_nhwc<T: WithDType>(x: &[T], d: Nhwc) -> Option<(Vec<T>, Nhwc)> {
    let [sb, sh, sw, sc] = d.strides;
    if sc == 1 && sw == d.c && sh == d.w * d.c {
        return None;
    }
    let image = d.h * d.w * d.c;
    // every element is written below
    let mut out = scratch::take(d.b * image);
    if image > 0 {
        // one output row at a time, channel by channel: each channel's row of a planar (NCHW)
        // input is read in order
        out.par_chunks_mut(d.w * d.c).enumerate().for_each(|(r, row)| {
            let (bi, y) = (r / d.h, r % d.h);
            let base = d.offset + bi * sb + y * sh;
            for ci in 0..d.c {
                let src = base + ci * sc;
                for (xx, v) in row.iter_mut().skip(ci).step_by(d.c).enumerate() {
                    *v = x[src + xx * sw];
                }
            }
        });
    }
    let nd = Nhwc {
        strides: [image, d.w * d.c, d.c, 1],
        offset: 0,
        ..d
    };
    Some((out, nd))
}

/// Values per im2col block: 256 K (1 MiB in f32), so a block is still in L2 when the matmul
/// packs it (measured: 1.5–2× faster per layer than whole-image or whole-batch buffers).
const BLOCK: usize = 256 << 10;

/// Rows of one im2col block of about `target` values.
fn block_rows(row_len: usize, target: usize) -> usize {
    (target / row_len.max(1)).max(16)
}

/// Forward in blocks of output rows, parallel over images and over each image's blocks: im2col
/// of the block into a scratch buffer reused across blocks, one product written straight into
/// the output rows, and the bias + ReLU epilogue in place.
fn conv_forward<T: Real + Field>(
    op: &ConvOp,
    x: &[T],
    d: Nhwc,
    w: &[T],
    bias: &[T],
) -> candle_core::Result<(Vec<T>, Shape)> {
    let g = op.geometry;
    let (oh, ow) = output_dims("ssil-conv2d", d, g)?;
    let c_out = bias.len();
    let kk = g.kernel * g.kernel * d.c;
    let wm = weight_matrix_of(w, c_out, d.c, g.kernel);
    let rows = oh * ow;
    let shape = Shape::from((d.b, oh, ow, c_out));
    // every row is written by its block's product (which replaces) and the epilogue
    let mut out = scratch::take(d.b * rows * c_out);
    if out.is_empty() {
        return Ok((out, shape));
    }
    let block = block_rows(kk, BLOCK);
    let packed = contiguous_nhwc(x, d);
    let (x, d) = match &packed {
        Some((v, nd)) => (v.as_slice(), *nd),
        None => (x, d),
    };
    // Fewer images than threads (inference): smaller blocks, run in parallel, so im2col and the
    // epilogue are spread over the pool too and not only the products.
    let pool = rayon::current_num_threads();
    let block = if d.b < pool {
        block.min(rows.div_ceil(4 * pool).max(16))
    } else {
        block
    };
    out.par_chunks_mut(rows * c_out)
        .enumerate()
        .for_each(|(bi, img)| {
            img.par_chunks_mut(block * c_out).enumerate().for_each_init(
                || Vec::with_capacity(block * kk),
                |cols, (blk, dst)| {
                    let n = dst.len() / c_out;
                    cols.clear();
                    im2col_append(cols, x, d, (bi, blk * block..blk * block + n), g, ow);
                    matmul_into(
                        dst,
                        RowMajor::new(cols, n, kk),
                        RowMajor::new(&wm, kk, c_out),
                        false,
                        Threads::One,
                    );
                    for row in dst.chunks_exact_mut(c_out) {
                        for (v, &b) in row.iter_mut().zip(bias) {
                            let s = *v + b;
                            *v = if op.relu && s < T::zero() { T::zero() } else { s };
                        }
                    }
                },
            );
        });
    Ok((out, shape))
}

/// The gradients of one convolution: input (when needed), kernel `(c_out, c_in, k, k)`, bias.
type ConvGrads<T> = (Option<Vec<T>>, Vec<T>, Vec<T>);

/// Scratch buffers of one backward task, reused across its blocks and images.
struct BackwardScratch<T> {
    dy: Vec<T>,
    cols: Vec<T>,
    dcols: Vec<T>,
}

/// Backward, one task per image, each image in the forward's row blocks: the ReLU mask and bias
/// gradient of the block, im2col recomputed, the kernel gradient accumulated as
/// `dW += colsᵀ · dY`, and when `need_dx` the input gradient `dY · Wᵀ` scattered by col2im into
/// the image's slice. Per-image partial sums are added in image order afterwards
/// (deterministic).
#[allow(clippy::too_many_arguments)]
fn conv_backward<T: Real + Field>(
    g: ConvGeometry,
    x: &[T],
    d: Nhwc,
    w: &[T],
    grad: &[T],
    res: Option<&[T]>,
    c_out: usize,
    need_dx: bool,
) -> candle_core::Result<ConvGrads<T>> {
    let (oh, ow) = output_dims("ssil-conv2d", d, g)?;
    let k = g.kernel;
    let kk = k * k * d.c;
    let rows = oh * ow;
    let wm = weight_matrix_of(w, c_out, d.c, k);
    let image = d.h * d.w * d.c;
    let block = block_rows(kk, BLOCK);
    let packed = contiguous_nhwc(x, d);
    let (x, d) = match &packed {
        Some((v, nd)) => (v.as_slice(), *nd),
        None => (x, d),
    };
    let threads = Threads::for_tasks(d.b);
    let scratch = || BackwardScratch {
        dy: Vec::with_capacity(block * c_out),
        cols: Vec::with_capacity(block * kk),
        dcols: Vec::new(),
    };
    let task = |s: &mut BackwardScratch<T>, bi: usize, mut dst: Option<&mut [T]>| -> (Vec<T>, Vec<T>) {
        // (k·k·c_in, c_out), the weight matrix's layout
        let mut dw_sum = vec![T::zero(); kk * c_out];
        let mut db = vec![T::zero(); c_out];
        let mut r0 = 0;
        while r0 < rows {
            let n = block.min(rows - r0);
            let span = (bi * rows + r0) * c_out..(bi * rows + r0 + n) * c_out;
            let g_rows = &grad[span.clone()];
            s.dy.clear();
            match res {
                Some(res) => {
                    // branch-free select so the mask and the bias sum vectorise
                    s.dy.resize(n * c_out, T::zero());
                    for ((drow, grow), rrow) in
                        s.dy.chunks_exact_mut(c_out)
                            .zip(g_rows.chunks_exact(c_out))
                            .zip(res[span].chunks_exact(c_out))
                    {
                        for (((dv, &gv), &rv), acc) in drow.iter_mut().zip(grow).zip(rrow).zip(db.iter_mut())
                        {
                            let v = if rv > T::zero() { gv } else { T::zero() };
                            *dv = v;
                            *acc += v;
                        }
                    }
                }
                None => {
                    s.dy.extend_from_slice(g_rows);
                    for grow in g_rows.chunks_exact(c_out) {
                        for (&gv, acc) in grow.iter().zip(db.iter_mut()) {
                            *acc += gv;
                        }
                    }
                }
            }
            s.cols.clear();
            im2col_append(&mut s.cols, x, d, (bi, r0..r0 + n), g, ow);
            let dy = RowMajor::new(&s.dy, n, c_out);
            matmul_into(&mut dw_sum, RowMajor::new(&s.cols, n, kk).t(), dy, true, threads);
            if let Some(dst) = dst.as_deref_mut() {
                s.dcols.resize(n * kk, T::zero());
                matmul_into(
                    &mut s.dcols,
                    dy,
                    RowMajor::new(&wm, kk, c_out).t(),
                    false,
                    threads,
                );
                col2im_rows(dst, &s.dcols, r0, (d.h, d.w, d.c), g, ow);
            }
            r0 += n;
        }
        (dw_sum, db)
    };
    let mut dx = if need_dx {
        // col2im accumulates into it
        scratch::take_zeroed(d.b * image)
    } else {
        Vec::new()
    };
    let partials: Vec<(Vec<T>, Vec<T>)> = if need_dx && image > 0 {
        dx.par_chunks_mut(image)
            .enumerate()
            .map_init(scratch, |s, (bi, dst)| task(s, bi, Some(dst)))
            .collect()
    } else {
        (0..d.b)
            .into_par_iter()
            .map_init(scratch, |s, bi| task(s, bi, None))
            .collect()
    };
    let mut sum = vec![T::zero(); kk * c_out];
    let mut db = vec![T::zero(); c_out];
    for (pw, pb) in partials {
        for (a, v) in sum.iter_mut().zip(pw) {
            *a += v;
        }
        for (a, v) in db.iter_mut().zip(pb) {
            *a += v;
        }
    }
    // back from the (k·k·c_in, c_out) matrix to (c_out, c_in, k, k)
    let mut dw = vec![T::zero(); kk * c_out];
    for o in 0..c_out {
        for ci in 0..d.c {
            for ky in 0..k {
                for kx in 0..k {
                    dw[((o * d.c + ci) * k + ky) * k + kx] = sum[((ky * k + kx) * d.c + ci) * c_out + o];
                }
            }
        }
    }
    Ok((need_dx.then_some(dx), dw, db))
}

impl CustomOp3 for ConvOp {
    fn name(&self) -> &'static str {
        "ssil-conv2d"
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
        let d = Nhwc::of(self.name(), l1)?;
        let w_dims = l2.dims();
        if w_dims.len() != 4
            || w_dims[1] != d.c
            || w_dims[2] != self.geometry.kernel
            || w_dims[3] != self.geometry.kernel
        {
            candle_core::bail!("{}: weight {w_dims:?} does not fit c_in {}", self.name(), d.c);
        }
        let (Some((w0, w1)), Some((b0, b1))) = (l2.contiguous_offsets(), l3.contiguous_offsets()) else {
            candle_core::bail!("{}: weight and bias must be contiguous", self.name());
        };
        if b1 - b0 != w_dims[0] {
            candle_core::bail!("{}: bias length does not match c_out", self.name());
        }
        match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(w), CpuStorage::F32(b)) => {
                let (out, shape) = conv_forward(self, x, d, &w[w0..w1], &b[b0..b1])?;
                Ok((CpuStorage::F32(out), shape))
            }
            (CpuStorage::F64(x), CpuStorage::F64(w), CpuStorage::F64(b)) => {
                let (out, shape) = conv_forward(self, x, d, &w[w0..w1], &b[b0..b1])?;
                Ok((CpuStorage::F64(out), shape))
            }
            _ => candle_core::bail!("{}: only f32 and f64 (all inputs alike)", self.name()),
        }
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let w = w.contiguous()?;
        let c_out = w.dim(0)?;
        let need_dx = x.track_op();
        let device = Device::Cpu;
        let (xs, xl) = x.storage_and_layout();
        let Storage::Cpu(xs) = &*xs else {
            candle_core::bail!("{}: CPU only", self.name());
        };
        let d = Nhwc::of(self.name(), xl)?;
        let g = self.geometry;
        let relu = self.relu;
        macro_rules! run {
            ($t:ty, $x:expr) => {{
                let (dx, dw, db) = with_slice::<$t, _>(&w, |w| {
                    with_slice::<$t, _>(&grad, |gr| {
                        if relu {
                            with_slice::<$t, _>(res, |r| {
                                conv_backward(g, $x, d, w, gr, Some(r), c_out, need_dx)
                            })
                        } else {
                            conv_backward(g, $x, d, w, gr, None, c_out, need_dx)
                        }
                    })
                })?;
                (
                    dx.map(|v| Tensor::from_vec(v, (d.b, d.h, d.w, d.c), &device))
                        .transpose()?,
                    Tensor::from_vec(dw, w.shape(), &device)?,
                    Tensor::from_vec(db, c_out, &device)?,
                )
            }};
        }
        let (dx, dw, db) = match xs {
            CpuStorage::F32(x) => run!(f32, x),
            CpuStorage::F64(x) => run!(f64, x),
            _ => candle_core::bail!("{}: only f32 and f64", self.name()),
        };
        Ok((dx, Some(dw), Some(db)))
    }
}

/// A convolution layer over NHWC tensors with PyTorch's parameter layout.
///
/// Parameters: `weight` `(c_out, c_in, k, k)`, `bias` `(c_out,)`, both initialised
/// U(−1/√fan_in, 1/√fan_in) as `torch.nn.Conv2d` does.
#[derive(Debug, Clone)]
pub struct Conv2d {
    weight: Tensor,
    bias: Tensor,
    geometry: ConvGeometry,
}

impl Conv2d {
    /// Builds the layer under `vb` (names `weight`, `bias`).
    ///
    /// # Errors
    /// When the variable store refuses the shapes or the geometry is empty.
    pub fn new(c_in: usize, c_out: usize, geometry: ConvGeometry, vb: VarBuilder) -> Result<Self> {
        if geometry.kernel == 0 || geometry.stride == 0 || c_in == 0 || c_out == 0 {
            return Err(Error::Config(format!(
                "convolution {c_in}→{c_out} with {geometry:?}"
            )));
        }
        let fan_in = c_in * geometry.kernel * geometry.kernel;
        let bound = 1.0 / (fan_in as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let k = geometry.kernel;
        let weight = vb.get_with_hints((c_out, c_in, k, k), "weight", init)?;
        let bias = vb.get_with_hints(c_out, "bias", init)?;
        Ok(Self {
            weight,
            bias,
            geometry,
        })
    }

    /// The geometry.
    #[must_use]
    pub fn geometry(&self) -> ConvGeometry {
        self.geometry
    }

    /// `x` `(batch, h, w, c_in)` (any strides) → `(batch, oh, ow, c_out)`, ReLU applied when
    /// `relu`.
    ///
    /// # Errors
    /// On a wrong shape or a kernel that does not fit.
    pub fn forward(&self, x: &Tensor, relu: bool) -> Result<Tensor> {
        conv2d_nhwc(x, &self.weight, &self.bias, self.geometry, relu)
    }
}

/// The convolution op on its own: `x` `(batch, h, w, c_in)` (any strides), `weight`
/// `(c_out, c_in, k, k)`, `bias` `(c_out,)` → `act(conv(x) + bias)` `(batch, oh, ow, c_out)`.
/// Off the CPU, or inside [`cross_attention::ops::fallback::with_composite_ops`], runs
/// [`conv2d_nhwc_composite`].
///
/// # Errors
/// On a wrong shape, a kernel that does not fit, or (CPU kernel) a dtype other than
/// `f32`/`f64`.
pub fn conv2d_nhwc(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    geometry: ConvGeometry,
    relu: bool,
) -> Result<Tensor> {
    if !fallback::use_fused(x.device()) {
        return conv2d_nhwc_composite(x, weight, bias, geometry, relu);
    }
    Ok(x.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        ConvOp { geometry, relu },
    )?)
}

/// The im2col gather indices of a convolution over a zero-padded `(hp, wp)` map flattened to
/// `hp · wp` positions: for every output position `(oy, ox)` (row-major) the `k · k` input
/// positions `(oy·s + ky, ox·s + kx)` in `(ky, kx)` order, as `u32`.
fn im2col_indices(g: ConvGeometry, wp: usize, (oh, ow): (usize, usize)) -> Result<Vec<u32>> {
    let k = g.kernel;
    let mut ids = Vec::with_capacity(oh * ow * k * k);
    for oy in 0..oh {
        for ox in 0..ow {
            for ky in 0..k {
                for kx in 0..k {
                    let at = (oy * g.stride + ky) * wp + ox * g.stride + kx;
                    ids.push(u32::try_from(at).map_err(|_| {
                        Error::Config(format!(
                            "convolution: input position {at} does not fit a u32 index"
                        ))
                    })?);
                }
            }
        }
    }
    Ok(ids)
}

/// The composite form of [`conv2d_nhwc`], built from plain candle ops that every candle
/// backend implements (run on the CPU only, here): zero padding (`pad_with_zeros`), im2col as one `index_select` of the padded map
/// flattened to `(batch, hp · wp, c_in)` (its backward is one `index_add`), one
/// `(batch · oh · ow, k · k · c_in) × (k · k · c_in, c_out)` matmul with the weight permuted
/// to `(ky, kx, c_in, c_out)`, the bias broadcast and the ReLU when `relu`. The same layout and
/// maths as the fused op (NHWC in and out).
///
/// candle's own `conv2d` is not used: its backward in candle 0.11 takes the output padding of
/// the height for the width too, and fails when `(h + 2p − k) % s ≠ (w + 2p − k) % s`.
///
/// # Errors
/// On a wrong shape or a kernel that does not fit.
pub fn conv2d_nhwc_composite(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    geometry: ConvGeometry,
    relu: bool,
) -> Result<Tensor> {
    let g = geometry;
    let shape_error = || Error::Shape {
        what: "convolution input",
        expected: format!(
            "(batch, h, w, {}) with weight (c_out, c_in, {k}, {k}) and bias (c_out,)",
            weight.dims().get(1).copied().unwrap_or(0),
            k = g.kernel
        ),
        got: x.dims().to_vec(),
    };
    let (&[b, h, w, c], &[c_out, c_in, kh, kw]) = (x.dims(), weight.dims()) else {
        return Err(shape_error());
    };
    if c != c_in || kh != g.kernel || kw != g.kernel || bias.dims() != [c_out] {
        return Err(shape_error());
    }
    let (Some(oh), Some(ow)) = (g.out_size(h), g.out_size(w)) else {
        return Err(Error::Config(format!(
            "convolution: kernel {} does not fit a {h}×{w} input with padding {}",
            g.kernel, g.padding
        )));
    };
    let (hp, wp) = (h + 2 * g.padding, w + 2 * g.padding);
    let padded = x
        .pad_with_zeros(1, g.padding, g.padding)?
        .pad_with_zeros(2, g.padding, g.padding)?
        .reshape((b, hp * wp, c))?;
    let ids = im2col_indices(g, wp, (oh, ow))?;
    let n_ids = ids.len();
    let ids = Tensor::from_vec(ids, n_ids, x.device())?;
    let kk = g.kernel * g.kernel * c;
    let cols = padded.index_select(&ids, 1)?.reshape((b * oh * ow, kk))?;
    let wm = weight.permute((2, 3, 1, 0))?.reshape((kk, c_out))?;
    let y = cols.matmul(&wm)?.broadcast_add(bias)?;
    let y = if relu { y.relu()? } else { y };
    Ok(y.reshape((b, oh, ow, c_out))?)
}

/// Each layer's `(geometry, c_in, c_out)`, or an error when the channels do not chain.
fn stack_specs(layers: &[Conv2d]) -> Result<Vec<(ConvGeometry, usize, usize)>> {
    let mut specs: Vec<(ConvGeometry, usize, usize)> = Vec::with_capacity(layers.len());
    for (i, l) in layers.iter().enumerate() {
        let (c_out, c_in, _, _) = l.weight.dims4()?;
        if let Some(&(_, _, prev_out)) = specs.last()
            && prev_out != c_in
        {
            return Err(Error::Config(format!(
                "convolution stack: layer {i} takes {c_in} channels, layer {} gives {prev_out}",
                i - 1
            )));
        }
        specs.push((l.geometry, c_in, c_out));
    }
    Ok(specs)
}

/// The composite form of [`conv_relu_stack`]: the layers chained through
/// [`conv2d_nhwc_composite`] with a ReLU after each (one graph node per op, candle's own
/// backward).
///
/// # Errors
/// On a wrong shape, a kernel that does not fit, mismatched channels or no layer.
pub fn conv_relu_stack_composite(x: &Tensor, layers: &[Conv2d]) -> Result<Tensor> {
    stack_specs(layers)?;
    if layers.is_empty() {
        return Err(Error::Config("convolution stack: no layer".into()));
    }
    let mut y = x.clone();
    for l in layers {
        y = conv2d_nhwc_composite(&y, &l.weight, &l.bias, l.geometry, true)?;
    }
    Ok(y)
}

/// A chain of convolutions, each followed by a ReLU, as one graph node: `x` `(batch, h, w, c)`
/// (any strides) and every layer's weight and bias flattened into one parameter vector
/// `[w₀, b₀, w₁, b₁, …]`.
///
/// Why one node: candle's backprop gives every graph edge a `zeros_like` buffer and adds each
/// gradient into it, so a chain of per-layer nodes pays two fresh full-size buffers and three
/// passes per intermediate activation. Here the intermediate activations stay in the op and
/// the backward hands each layer's input gradient straight to the layer below.
struct StackOp {
    layers: Vec<(ConvGeometry, usize, usize)>, // (geometry, c_in, c_out)
    /// The outputs of every layer but the last (the last is the op's output), kept for the
    /// backward.
    saved: std::sync::Mutex<Vec<CpuStorage>>,
    /// The input copied to contiguous NHWC when it came strided (the NCHW-permuted images),
    /// kept so the backward's im2col does not copy it again.
    packed_input: std::sync::Mutex<Option<CpuStorage>>,
}

impl Drop for StackOp {
    /// The kept activations and the packed input serve the next step's buffers.
    fn drop(&mut self) {
        if let Ok(saved) = self.saved.get_mut() {
            for s in saved.drain(..) {
                scratch::give_storage(s);
            }
        }
        if let Ok(packed) = self.packed_input.get_mut()
            && let Some(p) = packed.take()
        {
            scratch::give_storage(p);
        }
    }
}

impl StackOp {
    /// `(weight, bias)` ranges of layer `i` in the parameter vector.
    fn param_ranges(&self) -> Vec<(std::ops::Range<usize>, std::ops::Range<usize>)> {
        let mut at = 0;
        self.layers
            .iter()
            .map(|&(g, c_in, c_out)| {
                let w = at..at + c_out * c_in * g.kernel * g.kernel;
                let b = w.end..w.end + c_out;
                at = b.end;
                (w, b)
            })
            .collect()
    }

    fn forward<T: Real + Field>(
        &self,
        x: &[T],
        d: Nhwc,
        params: &[T],
    ) -> candle_core::Result<(Vec<T>, Shape)> {
        let ranges = self.param_ranges();
        if ranges.last().map_or(0, |r| r.1.end) != params.len() {
            candle_core::bail!("ssil-conv-stack: parameter vector does not match the layers");
        }
        let packed = contiguous_nhwc(x, d);
        let (x, d) = match &packed {
            Some((v, nd)) => (v.as_slice(), *nd),
            None => (x, d),
        };
        let mut saved = Vec::with_capacity(self.layers.len().saturating_sub(1));
        let mut cur: Option<(Vec<T>, Shape)> = None;
        for (&(geometry, c_in, _), (wr, br)) in self.layers.iter().zip(&ranges) {
            let op = ConvOp { geometry, relu: true };
            let next = match &cur {
                None => {
                    if d.c != c_in {
                        candle_core::bail!("ssil-conv-stack: input has {} channels, not {c_in}", d.c);
                    }
                    conv_forward(&op, x, d, &params[wr.clone()], &params[br.clone()])?
                }
                Some((v, s)) => {
                    let dd = nhwc_contiguous(s)?;
                    conv_forward(&op, v, dd, &params[wr.clone()], &params[br.clone()])?
                }
            };
            if let Some((v, _)) = cur.take() {
                saved.push(T::to_cpu_storage_owned(v));
            }
            cur = Some(next);
        }
        let Some(out) = cur else {
            candle_core::bail!("ssil-conv-stack: no layer");
        };
        *self
            .saved
            .lock()
            .map_err(|_| candle_core::Error::Msg("ssil-conv-stack: poisoned".into()))? = saved;
        *self
            .packed_input
            .lock()
            .map_err(|_| candle_core::Error::Msg("ssil-conv-stack: poisoned".into()))? =
            packed.map(|(v, _)| T::to_cpu_storage_owned(v));
        Ok(out)
    }

    fn backward<T: Real + Field>(
        &self,
        x: &[T],
        d: Nhwc,
        params: &[T],
        out: &[T],
        grad: &[T],
        need_dx: bool,
    ) -> candle_core::Result<(Option<Vec<T>>, Vec<T>)> {
        let ranges = self.param_ranges();
        let saved = self
            .saved
            .lock()
            .map_err(|_| candle_core::Error::Msg("ssil-conv-stack: poisoned".into()))?;
        let n = self.layers.len();
        if saved.len() + 1 != n {
            candle_core::bail!("ssil-conv-stack: backward without its forward");
        }
        let packed = self
            .packed_input
            .lock()
            .map_err(|_| candle_core::Error::Msg("ssil-conv-stack: poisoned".into()))?;
        let (x, d) = match packed.as_ref() {
            Some(p) => {
                let contiguous = Nhwc {
                    strides: [d.h * d.w * d.c, d.w * d.c, d.c, 1],
                    offset: 0,
                    ..d
                };
                (T::cpu_storage_as_slice(p)?, contiguous)
            }
            None => (x, d),
        };
        // the shapes of every layer's input
        let mut dims = vec![d];
        for &(g, _, c_out) in &self.layers[..n - 1] {
            let prev = dims[dims.len() - 1];
            let (oh, ow) = output_dims("ssil-conv-stack", prev, g)?;
            dims.push(nhwc_contiguous(&Shape::from((d.b, oh, ow, c_out)))?);
        }
        let mut dparams = vec![T::zero(); params.len()];
        // the gradient flowing down: the op's incoming one for the last layer, then each
        // layer's input gradient
        let mut below: Option<Vec<T>> = None;
        let mut dx_out = None;
        for i in (0..n).rev() {
            let (geometry, _, c_out) = self.layers[i];
            let input: &[T] = if i == 0 {
                x
            } else {
                T::cpu_storage_as_slice(&saved[i - 1])?
            };
            let res: &[T] = if i == n - 1 {
                out
            } else {
                T::cpu_storage_as_slice(&saved[i])?
            };
            let (wr, br) = &ranges[i];
            let want_dx = i > 0 || need_dx;
            let g = below.as_deref().unwrap_or(grad);
            let (dx, dw, db) = conv_backward(
                geometry,
                input,
                dims[i],
                &params[wr.clone()],
                g,
                Some(res),
                c_out,
                want_dx,
            )?;
            dparams[wr.clone()].copy_from_slice(&dw);
            dparams[br.clone()].copy_from_slice(&db);
            if i > 0 {
                // the gradient just used is done with: its buffer serves the next step
                if let Some(used) = std::mem::replace(&mut below, dx) {
                    scratch::give(used);
                }
            } else {
                dx_out = dx;
            }
        }
        if let Some(used) = below {
            scratch::give(used);
        }
        Ok((dx_out, dparams))
    }
}

/// The NHWC description of a contiguous `(b, h, w, c)` buffer.
fn nhwc_contiguous(s: &Shape) -> candle_core::Result<Nhwc> {
    match *s.dims() {
        [b, h, w, c] => Ok(Nhwc {
            b,
            h,
            w,
            c,
            strides: [h * w * c, w * c, c, 1],
            offset: 0,
        }),
        ref other => candle_core::bail!("ssil-conv-stack: expected (b, h, w, c), got {other:?}"),
    }
}

impl candle_core::CustomOp2 for StackOp {
    fn name(&self) -> &'static str {
        "ssil-conv-stack"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let d = Nhwc::of(self.name(), l1)?;
        let Some((p0, p1)) = l2.contiguous_offsets() else {
            candle_core::bail!("{}: parameters must be contiguous", self.name());
        };
        match (s1, s2) {
            (CpuStorage::F32(x), CpuStorage::F32(p)) => {
                let (out, shape) = self.forward(x, d, &p[p0..p1])?;
                Ok((CpuStorage::F32(out), shape))
            }
            (CpuStorage::F64(x), CpuStorage::F64(p)) => {
                let (out, shape) = self.forward(x, d, &p[p0..p1])?;
                Ok((CpuStorage::F64(out), shape))
            }
            _ => candle_core::bail!("{}: only f32 and f64 (both inputs alike)", self.name()),
        }
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let params = params.contiguous()?;
        let res = res.contiguous()?;
        let need_dx = x.track_op();
        let (xs, xl) = x.storage_and_layout();
        let Storage::Cpu(xs) = &*xs else {
            candle_core::bail!("{}: CPU only", self.name());
        };
        let d = Nhwc::of(self.name(), xl)?;
        let device = Device::Cpu;
        macro_rules! run {
            ($t:ty, $x:expr) => {{
                let (dx, dp) = with_slice::<$t, _>(&params, |p| {
                    with_slice::<$t, _>(&res, |r| {
                        with_slice::<$t, _>(&grad, |g| self.backward($x, d, p, r, g, need_dx))
                    })
                })?;
                (
                    dx.map(|v| Tensor::from_vec(v, (d.b, d.h, d.w, d.c), &device))
                        .transpose()?,
                    Tensor::from_vec(dp, params.shape(), &device)?,
                )
            }};
        }
        let (dx, dp) = match xs {
            CpuStorage::F32(x) => run!(f32, x),
            CpuStorage::F64(x) => run!(f64, x),
            _ => candle_core::bail!("{}: only f32 and f64", self.name()),
        };
        Ok((dx, Some(dp)))
    }
}

/// `layers` applied in order to `x` `(batch, h, w, c_in)` (any strides), each followed by a
/// ReLU, as one graph node (see the module docs); the result equals chaining
/// [`Conv2d::forward`]`(…, true)`. Off the CPU, or inside
/// [`cross_attention::ops::fallback::with_composite_ops`], runs [`conv_relu_stack_composite`].
///
/// # Errors
/// On a wrong shape, a kernel that does not fit, mismatched channels or (CPU kernel) a dtype
/// other than `f32`/`f64`.
pub fn conv_relu_stack(x: &Tensor, layers: &[Conv2d]) -> Result<Tensor> {
    if !fallback::use_fused(x.device()) {
        return conv_relu_stack_composite(x, layers);
    }
    let specs = stack_specs(layers)?;
    let mut params = Vec::with_capacity(2 * layers.len());
    for l in layers {
        params.push(l.weight.flatten_all()?);
        params.push(l.bias.flatten_all()?);
    }
    let params = Tensor::cat(&params, 0)?;
    Ok(x.apply_op2(
        &params,
        StackOp {
            layers: specs,
            saved: std::sync::Mutex::new(Vec::new()),
            packed_input: std::sync::Mutex::new(None),
        },
    )?)
}
