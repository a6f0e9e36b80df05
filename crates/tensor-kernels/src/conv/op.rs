//! The convolution as a candle custom op (`ssil-conv2d`: CPU storage and layouts in, the kernels
//! run, tensors of the gradients out), the layer that holds its parameters, and its composite
//! form for other devices.

use candle_core::{CpuStorage, CustomOp3, Device, Layout, Shape, Storage, Tensor, WithDType};
use candle_nn::{Init, VarBuilder};

use super::geometry::{ConvGeometry, Nhwc};
use super::im2col::im2col_indices;
use super::kernels::{conv_backward, conv_forward};
use crate::dispatch_float;
use crate::ops::{fallback, kernel};
use crate::{Error, Result};

/// The fused convolution op: `(x (b, h, w, c_in), weight (c_out, c_in, k, k), bias (c_out,))` →
/// `act(conv(x) + bias)` `(b, oh, ow, c_out)`.
#[derive(Debug, Clone, Copy)]
struct ConvOp {
    geometry: ConvGeometry,
    relu: bool,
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
        let name = self.name();
        let d = Nhwc::of(name, l1)?;
        let w_dims = l2.dims();
        if w_dims.len() != 4
            || w_dims[1] != d.c
            || w_dims[2] != self.geometry.kernel
            || w_dims[3] != self.geometry.kernel
        {
            candle_core::bail!("{name}: weight {w_dims:?} does not fit c_in {}", d.c);
        }
        dispatch_float!(name, s1, T => {
            let w = kernel::contiguous::<T>(name, s2, l2)?;
            let b = kernel::contiguous::<T>(name, s3, l3)?;
            if b.len() != w_dims[0] {
                candle_core::bail!("{name}: bias length does not match c_out");
            }
            let x = T::cpu_storage_as_slice(s1)?;
            let (out, shape) = conv_forward(self.geometry, self.relu, x, d, w, b)?;
            Ok((T::to_cpu_storage_owned(out), shape))
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let name = self.name();
        let grad = grad.contiguous()?;
        let w = w.contiguous()?;
        let c_out = w.dim(0)?;
        let need_dx = x.track_op();
        let device = Device::Cpu;
        let (xs, xl) = x.storage_and_layout();
        let (ws, wl) = w.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let (rs, rl) = res.storage_and_layout();
        let (Storage::Cpu(xs), Storage::Cpu(ws), Storage::Cpu(gs), Storage::Cpu(rs)) =
            (&*xs, &*ws, &*gs, &*rs)
        else {
            candle_core::bail!("{name}: CPU only");
        };
        let d = Nhwc::of(name, xl)?;
        dispatch_float!(name, xs, T => {
            // the ReLU's mask is read from the op's output
            let res = if self.relu {
                Some(kernel::contiguous::<T>(name, rs, rl)?)
            } else {
                None
            };
            let (dx, dw, db) = conv_backward(
                self.geometry,
                T::cpu_storage_as_slice(xs)?,
                d,
                kernel::contiguous::<T>(name, ws, wl)?,
                kernel::contiguous::<T>(name, gs, gl)?,
                res,
                c_out,
                need_dx,
            )?;
            Ok((
                dx.map(|v| Tensor::from_vec(v, (d.b, d.h, d.w, d.c), &device))
                    .transpose()?,
                Some(Tensor::from_vec(dw, w.shape(), &device)?),
                Some(Tensor::from_vec(db, c_out, &device)?),
            ))
        })
    }
}

/// A convolution layer over NHWC tensors with PyTorch's parameter layout.
///
/// Parameters: `weight` `(c_out, c_in, k, k)`, `bias` `(c_out,)`; [`Conv2d::new`] initialises
/// both U(−1/√fan_in, 1/√fan_in) as `torch.nn.Conv2d` does, [`Conv2d::new_he`] for a ReLU
/// stack without normalisation.
#[derive(Debug, Clone)]
pub struct Conv2d {
    pub(super) weight: Tensor,
    pub(super) bias: Tensor,
    pub(super) geometry: ConvGeometry,
}

impl Conv2d {
    /// Builds the layer under `vb` (names `weight`, `bias`).
    ///
    /// # Errors
    /// When the variable store refuses the shapes or the geometry is empty.
    pub fn new(c_in: usize, c_out: usize, geometry: ConvGeometry, vb: VarBuilder) -> Result<Self> {
        let bound = 1.0 / (Self::fan_in(c_in, geometry) as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        Self::with_init(c_in, c_out, geometry, (init, init), vb)
    }

    /// As [`Self::new`], initialised for a ReLU stack without normalisation (He et al. 2015):
    /// `weight` N(0, 2/fan_in), `bias` 0, so a layer keeps its input's signal variance. The
    /// PyTorch default of [`Self::new`] keeps 1/6 of it per ReLU layer, and its bias adds as
    /// much variance again, so a few layers deep the output hardly depends on the image.
    ///
    /// # Errors
    /// As [`Self::new`].
    pub fn new_he(c_in: usize, c_out: usize, geometry: ConvGeometry, vb: VarBuilder) -> Result<Self> {
        let stdev = (2.0 / Self::fan_in(c_in, geometry) as f64).sqrt();
        let weight = Init::Randn { mean: 0.0, stdev };
        Self::with_init(c_in, c_out, geometry, (weight, Init::Const(0.0)), vb)
    }

    fn fan_in(c_in: usize, geometry: ConvGeometry) -> usize {
        (c_in * geometry.kernel * geometry.kernel).max(1)
    }

    fn with_init(
        c_in: usize,
        c_out: usize,
        geometry: ConvGeometry,
        (weight_init, bias_init): (Init, Init),
        vb: VarBuilder,
    ) -> Result<Self> {
        if geometry.kernel == 0 || geometry.stride == 0 || c_in == 0 || c_out == 0 {
            return Err(Error::EmptyLayer {
                c_in,
                c_out,
                geometry,
            });
        }
        let k = geometry.kernel;
        let weight = vb.get_with_hints((c_out, c_in, k, k), "weight", weight_init)?;
        let bias = vb.get_with_hints(c_out, "bias", bias_init)?;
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
/// Off the CPU, or inside [`crate::ops::fallback::with_composite_ops`], runs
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
        return Err(Error::KernelDoesNotFit {
            kernel: g.kernel,
            h,
            w,
            padding: g.padding,
        });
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
