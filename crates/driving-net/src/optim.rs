//! AdamW with exportable state, updating each variable in place in one pass.
//!
//! On the CPU the update is one in-place custom op per variable over host buffers. Off the CPU
//! (or inside [`tensor_kernels::ops::fallback::with_composite_ops`]) it is composed from
//! tensor ops on the variable's device, with the moments kept there as tensors; the moments
//! move between the two forms on the first step that needs the other one.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, DType, Device, InplaceOp2, Layout, Tensor, Var};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use tensor_kernels::ops::fallback;

use crate::{Error, Result};

/// AdamW hyper-parameters (PyTorch's `torch.optim.AdamW` semantics: decoupled weight decay).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    /// Base learning rate (scaled by the schedule).
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator epsilon.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl Default for AdamWConfig {
    /// PyTorch's defaults: lr 1e-3, betas (0.9, 0.999), eps 1e-8, weight decay 0.01.
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

/// AdamW over named variables. On the CPU the moments live in plain buffers (exported by
/// [`Self::state_tensors`] for checkpoints) and one step updates parameter and moments in a
/// single in-place pass per variable (candle_nn's AdamW runs about ten tensor ops per variable
/// and keeps its state private). On another device the update is the same arithmetic in tensor
/// ops, the moments tensors on that device.
#[derive(Debug)]
pub struct AdamW {
    vars: Vec<(String, Var)>,
    moments: Vec<Moments>,
    step: u64,
    config: AdamWConfig,
}

/// The first and second moments of one variable.
#[derive(Debug)]
enum Moments {
    /// `f32` host buffers, updated in place by the CPU kernel.
    Host { m: Vec<f32>, v: Vec<f32> },
    /// Tensors on the variable's device (and of its dtype), replaced by every composite update.
    OnDevice { m: Tensor, v: Tensor },
}

impl Moments {
    /// Zero moments for `var`.
    fn zeros(var: &Var) -> Self {
        Self::Host {
            m: vec![0.0; var.elem_count()],
            v: vec![0.0; var.elem_count()],
        }
    }

    /// The host buffers, moved back from the device when the moments live there.
    fn host(&mut self) -> Result<(&mut [f32], &mut [f32])> {
        if let Self::OnDevice { m, v } = self {
            let back =
                |t: &Tensor| -> Result<Vec<f32>> { Ok(t.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?) };
            *self = Self::Host {
                m: back(m)?,
                v: back(v)?,
            };
        }
        match self {
            Self::Host { m, v } => Ok((m.as_mut_slice(), v.as_mut_slice())),
            // The `if let` above has just replaced `OnDevice` by `Host`.
            Self::OnDevice { .. } => unreachable!("optimizer moments were just moved to the host"),
        }
    }

    /// The moments as tensors on `var`'s device, uploaded when they live in host buffers.
    fn device(&self, var: &Var) -> Result<(Tensor, Tensor)> {
        match self {
            Self::OnDevice { m, v } => Ok((m.clone(), v.clone())),
            Self::Host { m, v } => {
                let up = |buf: &[f32]| -> Result<Tensor> {
                    Ok(Tensor::from_slice(buf, var.shape(), var.device())?.to_dtype(var.dtype())?)
                };
                Ok((up(m)?, up(v)?))
            }
        }
    }

    /// The moments as `f32` tensors (host buffers are copied to CPU tensors; device tensors are
    /// immutable and shared).
    fn tensors(&self, var: &Var) -> Result<(Tensor, Tensor)> {
        match self {
            Self::Host { m, v } => Ok((
                Tensor::from_slice(m, var.shape(), &Device::Cpu)?,
                Tensor::from_slice(v, var.shape(), &Device::Cpu)?,
            )),
            Self::OnDevice { m, v } => Ok((m.to_dtype(DType::F32)?, v.to_dtype(DType::F32)?)),
        }
    }
}

/// The scalars of one AdamW step, as the CPU kernel uses them (`f32`).
#[derive(Debug, Clone, Copy)]
struct StepScalars {
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    decay: f32,
    bc1: f32,
    bc2: f32,
}

/// The composite update of one variable with tensor ops on its device: returns the new
/// moments after setting the variable (the same arithmetic as the CPU kernel).
fn composite_update(
    var: &Var,
    g: &Tensor,
    (m, v): (Tensor, Tensor),
    s: StepScalars,
) -> Result<(Tensor, Tensor)> {
    let f = f64::from;
    let g = g.detach().to_dtype(var.dtype())?;
    let m = (m.affine(f(s.beta1), 0.0)? + g.affine(f(1.0 - s.beta1), 0.0)?)?;
    let v = (v.affine(f(s.beta2), 0.0)? + g.sqr()?.affine(f(1.0 - s.beta2), 0.0)?)?;
    let m_hat = m.affine(f(s.bc1), 0.0)?;
    let denom = v.affine(f(s.bc2), 0.0)?.sqrt()?.affine(1.0, f(s.eps))?;
    let step = (m_hat.affine(f(s.lr), 0.0)? / denom)?;
    let theta = (var.as_tensor().detach().affine(f(s.decay), 0.0)? - step)?;
    var.set(&theta)?;
    Ok((m, v))
}

const CHUNK: usize = 4096;

struct Update<'a> {
    moments: Mutex<(&'a mut [f32], &'a mut [f32])>,
    s: StepScalars,
}

impl InplaceOp2 for Update<'_> {
    fn name(&self) -> &'static str {
        "ssil-adamw"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let (CpuStorage::F32(theta), CpuStorage::F32(g)) = (s1, s2) else {
            candle_core::bail!("ssil-adamw: f32 parameters only");
        };
        let (Some((t0, t1)), Some((g0, g1))) = (l1.contiguous_offsets(), l2.contiguous_offsets()) else {
            candle_core::bail!("ssil-adamw: contiguous tensors only");
        };
        let mut guard = self
            .moments
            .lock()
            .map_err(|_| candle_core::Error::Msg("ssil-adamw: poisoned".into()))?;
        let (m, v) = &mut *guard;
        let theta = &mut theta[t0..t1];
        let g = &g[g0..g1];
        if theta.len() != g.len() || m.len() != g.len() || v.len() != g.len() {
            candle_core::bail!("ssil-adamw: size mismatch");
        }
        theta
            .par_chunks_mut(CHUNK)
            .zip(g.par_chunks(CHUNK))
            .zip(m.par_chunks_mut(CHUNK))
            .zip(v.par_chunks_mut(CHUNK))
            .for_each(|(((t, g), m), v)| {
                let s = self.s;
                for (((t, &g), m), v) in t.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                    *t *= s.decay;
                    *m = s.beta1 * *m + (1.0 - s.beta1) * g;
                    *v = s.beta2 * *v + (1.0 - s.beta2) * g * g;
                    let m_hat = *m * s.bc1;
                    let v_hat = *v * s.bc2;
                    *t -= s.lr * m_hat / (v_hat.sqrt() + s.eps);
                }
            });
        Ok(())
    }
}

impl AdamW {
    /// An optimizer over `vars` (f32 on the CPU; any float dtype elsewhere) with zero moments.
    #[must_use]
    pub fn new(vars: Vec<(String, Var)>, config: AdamWConfig) -> Self {
        let moments = vars.iter().map(|(_, v)| Moments::zeros(v)).collect();
        Self {
            vars,
            moments,
            step: 0,
            config,
        }
    }

    /// The hyper-parameters.
    #[must_use]
    pub fn config(&self) -> &AdamWConfig {
        &self.config
    }

    /// Steps taken so far.
    #[must_use]
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// One update with learning rate `lr`; variables without a gradient are left alone. A
    /// variable on the CPU is updated by the in-place kernel, one elsewhere (or any inside
    /// [`tensor_kernels::ops::fallback::with_composite_ops`]) by the composite tensor ops.
    ///
    /// # Errors
    /// On a non-f32 variable or gradient on the CPU, or a failing tensor op.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        self.step += 1;
        let c = self.config;
        let t = i32::try_from(self.step).unwrap_or(i32::MAX);
        #[expect(
            clippy::cast_possible_truncation,
            reason = "f64 → f32 on purpose: the update kernel computes in f32"
        )]
        let s = StepScalars {
            lr: lr as f32,
            beta1: c.beta1 as f32,
            beta2: c.beta2 as f32,
            eps: c.eps as f32,
            decay: (1.0 - lr * c.weight_decay) as f32,
            bc1: (1.0 / (1.0 - c.beta1.powi(t))) as f32,
            bc2: (1.0 / (1.0 - c.beta2.powi(t))) as f32,
        };
        for ((_, var), moments) in self.vars.iter().zip(&mut self.moments) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            if !fallback::use_fused(var.device()) {
                let (m, v) = composite_update(var, g, moments.device(var)?, s)?;
                *moments = Moments::OnDevice { m, v };
                continue;
            }
            let g = g.contiguous()?;
            let (m, v) = moments.host()?;
            let update = Update {
                moments: Mutex::new((m, v)),
                s,
            };
            var.as_tensor().inplace_op2(&g, &update)?;
        }
        Ok(())
    }

    /// The moments as tensors named `adam_m.<var>` and `adam_v.<var>`.
    ///
    /// # Errors
    /// On a tensor construction failure.
    pub fn state_tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        let mut out = BTreeMap::new();
        for ((name, var), moments) in self.vars.iter().zip(&self.moments) {
            let (m, v) = moments.tensors(var)?;
            out.insert(format!("adam_m.{name}"), m);
            out.insert(format!("adam_v.{name}"), v);
        }
        Ok(out)
    }

    /// Restores moments written by [`Self::state_tensors`] (on any device) and the step count:
    /// into host buffers for a variable on the CPU, onto the variable's device otherwise.
    ///
    /// # Errors
    /// [`Error::MissingTensor`] when a moment is missing, [`Error::TensorSize`] when it has the
    /// wrong number of elements.
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        for ((name, var), moments) in self.vars.iter().zip(&mut self.moments) {
            let get = |prefix: &str| -> Result<&Tensor> {
                let key = format!("{prefix}.{name}");
                let Some(t) = tensors.get(&key) else {
                    return Err(Error::MissingTensor {
                        what: "optimizer state",
                        name: key,
                    });
                };
                if t.elem_count() != var.elem_count() {
                    return Err(Error::TensorSize {
                        what: "optimizer state",
                        name: key,
                        expected: var.elem_count(),
                        got: t.elem_count(),
                    });
                }
                Ok(t)
            };
            let (m, v) = (get("adam_m")?, get("adam_v")?);
            *moments = if var.device().is_cpu() {
                let host = |t: &Tensor| -> Result<Vec<f32>> {
                    Ok(t.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?)
                };
                Moments::Host {
                    m: host(m)?,
                    v: host(v)?,
                }
            } else {
                let onto = |t: &Tensor| -> Result<Tensor> {
                    Ok(t.to_dtype(var.dtype())?
                        .to_device(var.device())?
                        .reshape(var.shape())?)
                };
                Moments::OnDevice {
                    m: onto(m)?,
                    v: onto(v)?,
                }
            };
        }
        self.step = step;
        Ok(())
    }
}
