//! im2col and its adjoint col2im over NHWC images read through their strides, the packing of a
//! strided input into contiguous NHWC, and the gather indices of the composite convolution.

use candle_core::WithDType;
use rayon::prelude::*;

use super::geometry::{ConvGeometry, Nhwc};
use crate::scratch;
use crate::{Error, Result};

/// im2col of output rows `rows` of image `bi`, appended to `dst` (rows of `k·k·c`, rows ordered `(oy, ox)`, columns
/// `(ky, kx, c)`), reading the input through its strides (so an NCHW-permuted view works) and
/// writing zeros for padding.
pub(super) fn im2col_append<T: WithDType>(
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
pub(super) fn col2im_rows<T: WithDType>(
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

/// A contiguous NHWC copy of a strided input (an NCHW-permuted image batch), so im2col copies
/// whole kernel rows; `None` when the input is already contiguous.
pub(super) fn contiguous_nhwc<T: WithDType>(x: &[T], d: Nhwc) -> Option<(Vec<T>, Nhwc)> {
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

/// The im2col gather indices of a convolution over a zero-padded `(hp, wp)` map flattened to
/// `hp · wp` positions: for every output position `(oy, ox)` (row-major) the `k · k` input
/// positions `(oy·s + ky, ox·s + kx)` in `(ky, kx)` order, as `u32`.
pub(super) fn im2col_indices(g: ConvGeometry, wp: usize, (oh, ow): (usize, usize)) -> Result<Vec<u32>> {
    let k = g.kernel;
    let mut ids = Vec::with_capacity(oh * ow * k * k);
    for oy in 0..oh {
        for ox in 0..ow {
            for ky in 0..k {
                for kx in 0..k {
                    let at = (oy * g.stride + ky) * wp + ox * g.stride + kx;
                    ids.push(u32::try_from(at).map_err(|_| Error::IndexOverflow { at })?);
                }
            }
        }
    }
    Ok(ids)
}
