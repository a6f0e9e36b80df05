//! AdamW with exportable state, updating each variable in place in one pass.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, Device, InplaceOp2, Layout, Tensor, Var};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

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

/// AdamW over named variables. The moments live in plain buffers (exported by
/// [`Self::state_tensors`] for checkpoints); one step updates parameter and moments in a single
/// in-place pass per variable (candle_nn's AdamW runs about ten tensor ops per variable and
/// keeps its state private).
#[derive(Debug)]
pub struct AdamW {
    vars: Vec<(String, Var)>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    step: u64,
    config: AdamWConfig,
}

const CHUNK: usize = 4096;

struct Update<'a> {
    moments: Mutex<(&'a mut [f32], &'a mut [f32])>,
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    decay: f32,
    bc1: f32,
    bc2: f32,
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
                for (((t, &g), m), v) in t.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                    *t *= self.decay;
                    *m = self.beta1 * *m + (1.0 - self.beta1) * g;
                    *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
                    let m_hat = *m * self.bc1;
                    let v_hat = *v * self.bc2;
                    *t -= self.lr * m_hat / (v_hat.sqrt() + self.eps);
                }
            });
        Ok(())
    }
}

impl AdamW {
    /// An optimizer over `vars` (f32) with zero moments.
    #[must_use]
    pub fn new(vars: Vec<(String, Var)>, config: AdamWConfig) -> Self {
        let m = vars.iter().map(|(_, v)| vec![0.0; v.elem_count()]).collect();
        let v = vars.iter().map(|(_, v)| vec![0.0; v.elem_count()]).collect();
        Self {
            vars,
            m,
            v,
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

    /// One update with learning rate `lr`; variables without a gradient are left alone.
    ///
    /// # Errors
    /// On a non-f32 variable or gradient.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        self.step += 1;
        let c = self.config;
        let t = i32::try_from(self.step).unwrap_or(i32::MAX);
        let bc1 = (1.0 / (1.0 - c.beta1.powi(t))) as f32;
        let bc2 = (1.0 / (1.0 - c.beta2.powi(t))) as f32;
        for (((_, var), m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            let Some(g) = grads.get(var.as_tensor()) else {
                continue;
            };
            let g = g.contiguous()?;
            let update = Update {
                moments: Mutex::new((m.as_mut_slice(), v.as_mut_slice())),
                lr: lr as f32,
                beta1: c.beta1 as f32,
                beta2: c.beta2 as f32,
                eps: c.eps as f32,
                decay: (1.0 - lr * c.weight_decay) as f32,
                bc1,
                bc2,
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
        for (((name, var), m), v) in self.vars.iter().zip(&self.m).zip(&self.v) {
            out.insert(
                format!("adam_m.{name}"),
                Tensor::from_slice(m, var.shape(), &Device::Cpu)?,
            );
            out.insert(
                format!("adam_v.{name}"),
                Tensor::from_slice(v, var.shape(), &Device::Cpu)?,
            );
        }
        Ok(out)
    }

    /// Restores moments written by [`Self::state_tensors`] and the step count.
    ///
    /// # Errors
    /// [`Error::Config`] when a moment is missing or mis-sized.
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        for (((name, var), m), v) in self.vars.iter().zip(&mut self.m).zip(&mut self.v) {
            for (prefix, buf) in [("adam_m", &mut *m), ("adam_v", &mut *v)] {
                let key = format!("{prefix}.{name}");
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| Error::Config(format!("missing optimizer state {key}")))?;
                if t.elem_count() != var.elem_count() {
                    return Err(Error::Config(format!("optimizer state {key}: wrong size")));
                }
                *buf = t.flatten_all()?.to_vec1::<f32>()?;
            }
        }
        self.step = step;
        Ok(())
    }
}
