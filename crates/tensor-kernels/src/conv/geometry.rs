//! The geometry of a convolution: kernel, stride and padding, output sizes, and the NHWC
//! dimensions and strides of an op's input.

use candle_core::{Layout, Shape};
use serde::{Deserialize, Serialize};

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
pub(super) struct Nhwc {
    pub(super) b: usize,
    pub(super) h: usize,
    pub(super) w: usize,
    pub(super) c: usize,
    pub(super) strides: [usize; 4],
    pub(super) offset: usize,
}

impl Nhwc {
    pub(super) fn of(name: &str, l: &Layout) -> candle_core::Result<Self> {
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

/// The NHWC description of a contiguous `(b, h, w, c)` buffer.
pub(super) fn nhwc_contiguous(s: &Shape) -> candle_core::Result<Nhwc> {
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

pub(super) fn output_dims(name: &str, d: Nhwc, g: ConvGeometry) -> candle_core::Result<(usize, usize)> {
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
