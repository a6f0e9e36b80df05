//! The fused stack of convolutions with ReLU (`ssil-conv-stack`): one graph node that keeps the
//! intermediate activations itself and gives them, and the gradients it hands between layers,
//! back to [`crate::scratch`] when done; and its composite form.

use candle_core::{CpuStorage, Device, Layout, Shape, Storage, Tensor, WithDType};

use super::geometry::{ConvGeometry, Nhwc, nhwc_contiguous, output_dims};
use super::im2col::contiguous_nhwc;
use super::kernels::{conv_backward, conv_forward};
use super::op::{Conv2d, conv2d_nhwc_composite};
use crate::dispatch_float;
use crate::gemm::Field;
use crate::ops::{Real, fallback, kernel};
use crate::scratch;
use crate::{Error, Result};

/// Each layer's `(geometry, c_in, c_out)`, or an error when the channels do not chain.
fn stack_specs(layers: &[Conv2d]) -> Result<Vec<(ConvGeometry, usize, usize)>> {
    let mut specs: Vec<(ConvGeometry, usize, usize)> = Vec::with_capacity(layers.len());
    for (i, l) in layers.iter().enumerate() {
        let (c_out, c_in, _, _) = l.weight.dims4()?;
        if let Some(&(_, _, prev_out)) = specs.last()
            && prev_out != c_in
        {
            return Err(Error::ChannelsDoNotChain {
                layer: i,
                c_in,
                below: i - 1,
                c_out_below: prev_out,
            });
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
        return Err(Error::EmptyStack);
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
            let next = match &cur {
                None => {
                    if d.c != c_in {
                        candle_core::bail!("ssil-conv-stack: input has {} channels, not {c_in}", d.c);
                    }
                    conv_forward(geometry, true, x, d, &params[wr.clone()], &params[br.clone()])?
                }
                Some((v, s)) => {
                    let dd = nhwc_contiguous(s)?;
                    conv_forward(geometry, true, v, dd, &params[wr.clone()], &params[br.clone()])?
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
        let name = self.name();
        let d = Nhwc::of(name, l1)?;
        dispatch_float!(name, s1, T => {
            let params = kernel::contiguous::<T>(name, s2, l2)?;
            let (out, shape) = self.forward(T::cpu_storage_as_slice(s1)?, d, params)?;
            Ok((T::to_cpu_storage_owned(out), shape))
        })
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let name = self.name();
        let grad = grad.contiguous()?;
        let params = params.contiguous()?;
        let res = res.contiguous()?;
        let need_dx = x.track_op();
        let (xs, xl) = x.storage_and_layout();
        let (ps, pl) = params.storage_and_layout();
        let (rs, rl) = res.storage_and_layout();
        let (gs, gl) = grad.storage_and_layout();
        let (Storage::Cpu(xs), Storage::Cpu(ps), Storage::Cpu(rs), Storage::Cpu(gs)) =
            (&*xs, &*ps, &*rs, &*gs)
        else {
            candle_core::bail!("{name}: CPU only");
        };
        let d = Nhwc::of(name, xl)?;
        let device = Device::Cpu;
        dispatch_float!(name, xs, T => {
            let (dx, dp) = self.backward(
                T::cpu_storage_as_slice(xs)?,
                d,
                kernel::contiguous::<T>(name, ps, pl)?,
                kernel::contiguous::<T>(name, rs, rl)?,
                kernel::contiguous::<T>(name, gs, gl)?,
                need_dx,
            )?;
            Ok((
                dx.map(|v| Tensor::from_vec(v, (d.b, d.h, d.w, d.c), &device))
                    .transpose()?,
                Some(Tensor::from_vec(dp, params.shape(), &device)?),
            ))
        })
    }
}

/// `layers` applied in order to `x` `(batch, h, w, c_in)` (any strides), each followed by a
/// ReLU, as one graph node (see the module docs); the result equals chaining
/// [`Conv2d::forward`]`(…, true)`. Off the CPU, or inside
/// [`crate::ops::fallback::with_composite_ops`], runs [`conv_relu_stack_composite`].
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
