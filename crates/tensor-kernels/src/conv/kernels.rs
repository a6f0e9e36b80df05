//! The convolution's CPU kernels on plain slices: the forward in blocks of im2col rows with one
//! product per block and the bias + ReLU epilogue, and the backward (ReLU mask, bias gradient,
//! `dW += colsᵀ · dY`, `dY · Wᵀ` + col2im), both deterministic whatever the thread count.

use candle_core::{Shape, WithDType};
use rayon::prelude::*;

use super::geometry::{ConvGeometry, Nhwc, output_dims};
use super::im2col::{col2im_rows, contiguous_nhwc, im2col_append};
use crate::gemm::{Field, RowMajor, Threads, matmul_into};
use crate::ops::Real;
use crate::scratch;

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

/// Values per im2col block: 256 K (1 MiB in f32), so a block is still in L2 when the matmul
/// packs it (measured: 1.5–2× faster per layer than whole-image or whole-batch buffers).
const BLOCK: usize = 256 << 10;

/// Rows of one im2col block of about `target` values.
fn block_rows(row_len: usize, target: usize) -> usize {
    (target / row_len.max(1)).max(16)
}

/// Forward in blocks of output rows, parallel over images and over each image's blocks: im2col
/// of the block into a scratch buffer reused across blocks, one product written straight into
/// the output rows, and the bias + ReLU (when `relu`) epilogue in place.
pub(super) fn conv_forward<T: Real + Field>(
    g: ConvGeometry,
    relu: bool,
    x: &[T],
    d: Nhwc,
    w: &[T],
    bias: &[T],
) -> candle_core::Result<(Vec<T>, Shape)> {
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
                            *v = if relu && s < T::zero() { T::zero() } else { s };
                        }
                    }
                },
            );
        });
    Ok((out, shape))
}

/// The gradients of one convolution: input (when needed), kernel `(c_out, c_in, k, k)`, bias.
pub(super) type ConvGrads<T> = (Option<Vec<T>>, Vec<T>, Vec<T>);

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
pub(super) fn conv_backward<T: Real + Field>(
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
