//! The parameter store: named `Var`s created with seeded initialisation, in name order.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, MutexGuard};

use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::init::{FanInOut, NormalOrUniform};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

use crate::{Error, Result};

/// Named trainable variables (the checkpoint names are the `VarBuilder` paths).
///
/// Unlike `candle_nn::VarMap` (initialised from an unseeded thread RNG, stored in a hash map),
/// every variable is initialised from a ChaCha8 stream seeded by `(seed, name)`, so the same seed
/// builds the same network whatever the construction order, and iteration is in name order.
/// The values are drawn on the host and the variables created on the store's device (the CPU
/// unless built with [`Self::new_on`]), so a seed gives the same weights on every device.
#[derive(Debug, Clone)]
pub struct ParamStore {
    vars: Arc<Mutex<BTreeMap<String, Var>>>,
    seed: u64,
    device: Device,
}

/// FNV-1a: a stable hash of a variable name (stable across Rust versions, unlike `DefaultHasher`).
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

fn uniform(rng: &mut ChaCha8Rng) -> f64 {
    // 53 random bits in [0, 1)
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

#[expect(
    clippy::cast_possible_truncation,
    reason = "f64 → f32 on purpose: values are drawn in f64 and stored as the network's f32 weights"
)]
fn init_values(shape: &Shape, init: Init, seed: u64, name: &str) -> Vec<f32> {
    let n = shape.elem_count();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ fnv1a(name));
    let normal = |rng: &mut ChaCha8Rng| {
        // Box–Muller
        let u1 = uniform(rng).max(f64::MIN_POSITIVE);
        let u2 = uniform(rng);
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    };
    let (dist, a, b) = match init {
        Init::Const(v) => return vec![v as f32; n],
        Init::Uniform { lo, up } => (NormalOrUniform::Uniform, lo, up),
        Init::Randn { mean, stdev } => (NormalOrUniform::Normal, mean, stdev),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            let fan = match fan {
                FanInOut::FanIn => FanInOut::FanIn.for_shape(shape),
                FanInOut::FanOut => FanInOut::FanOut.for_shape(shape),
            };
            let std = non_linearity.gain() / (fan.max(1) as f64).sqrt();
            match dist {
                NormalOrUniform::Uniform => {
                    let bound = 3f64.sqrt() * std;
                    (NormalOrUniform::Uniform, -bound, bound)
                }
                NormalOrUniform::Normal => (NormalOrUniform::Normal, 0.0, std),
            }
        }
    };
    (0..n)
        .map(|_| match dist {
            NormalOrUniform::Uniform => (a + (b - a) * uniform(&mut rng)) as f32,
            NormalOrUniform::Normal => (a + b * normal(&mut rng)) as f32,
        })
        .collect()
}

impl ParamStore {
    /// An empty store on the CPU whose variables will be initialised from `seed`.
    #[must_use]
    pub fn new(seed: u64) -> Self {
        Self::new_on(seed, &Device::Cpu)
    }

    /// An empty store whose variables will be initialised from `seed` and live on `device`.
    #[must_use]
    pub fn new_on(seed: u64, device: &Device) -> Self {
        Self {
            vars: Arc::new(Mutex::new(BTreeMap::new())),
            seed,
            device: device.clone(),
        }
    }

    /// The device the variables live on.
    #[must_use]
    pub fn device(&self) -> &Device {
        &self.device
    }

    fn lock(&self) -> Result<MutexGuard<'_, BTreeMap<String, Var>>> {
        self.vars.lock().map_err(|_| Error::Poisoned)
    }

    /// A `VarBuilder` (f32, on the store's device) that creates variables in this store.
    #[must_use]
    pub fn var_builder(&self) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), DType::F32, self.device.clone())
    }

    /// All variables, in name order.
    ///
    /// # Errors
    /// When the lock is poisoned.
    pub fn vars(&self) -> Result<Vec<(String, Var)>> {
        Ok(self.lock()?.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
    }

    /// A snapshot of the current values, by name (deep copies: the optimizer updates the
    /// variables in place, so views would change under the caller).
    ///
    /// # Errors
    /// When the lock is poisoned or a copy fails.
    pub fn tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        self.lock()?
            .iter()
            .map(|(k, v)| Ok((k.clone(), v.as_tensor().detach().copy()?)))
            .collect()
    }

    /// The total number of scalar parameters.
    ///
    /// # Errors
    /// When the lock is poisoned.
    pub fn n_parameters(&self) -> Result<usize> {
        Ok(self.lock()?.values().map(|v| v.elem_count()).sum())
    }

    /// Overwrites every variable with the tensor of the same name (shapes must match; every
    /// variable must be present; extra tensors are an error too). The tensors may live on any
    /// device: they are converted to each variable's dtype and copied onto its device.
    ///
    /// # Errors
    /// [`Error::UnknownTensor`], [`Error::MissingTensor`] or [`Error::TensorShape`] naming the
    /// first extra, missing or mis-shaped tensor.
    pub fn assign(&self, values: &HashMap<String, Tensor>) -> Result<()> {
        let vars = self.lock()?;
        if let Some(extra) = values.keys().find(|k| !vars.contains_key(*k)) {
            return Err(Error::UnknownTensor {
                what: "parameter",
                name: extra.clone(),
            });
        }
        for (name, var) in vars.iter() {
            let Some(t) = values.get(name) else {
                return Err(Error::MissingTensor {
                    what: "parameter",
                    name: name.clone(),
                });
            };
            if t.dims() != var.dims() {
                return Err(Error::TensorShape {
                    what: "parameter",
                    name: name.clone(),
                    expected: var.dims().to_vec(),
                    got: t.dims().to_vec(),
                });
            }
            var.set(&t.to_dtype(var.dtype())?.to_device(var.device())?)?;
        }
        Ok(())
    }
}

impl SimpleBackend for ParamStore {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> candle_core::Result<Tensor> {
        let mut vars = self
            .vars
            .lock()
            .map_err(|_| candle_core::Error::Msg("parameter store lock poisoned".into()))?;
        if let Some(v) = vars.get(name) {
            if v.shape() != &s {
                candle_core::bail!("parameter {name}: requested {s:?}, stored {:?}", v.shape());
            }
            return Ok(v.as_tensor().clone());
        }
        let values = init_values(&s, h, self.seed, name);
        let t = Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&t)?;
        let out = var.as_tensor().clone();
        vars.insert(name.to_string(), var);
        Ok(out)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> candle_core::Result<Tensor> {
        let vars = self
            .vars
            .lock()
            .map_err(|_| candle_core::Error::Msg("parameter store lock poisoned".into()))?;
        match vars.get(name) {
            Some(v) => Ok(v.as_tensor().clone()),
            None => candle_core::bail!("no parameter {name}"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.vars.lock().is_ok_and(|v| v.contains_key(name))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn store() -> ParamStore {
        let p = ParamStore::new(0);
        p.var_builder()
            .get_with_hints((2, 3), "w", Init::Const(0.0))
            .expect("created");
        p
    }

    fn zeros(dims: &[usize]) -> Tensor {
        Tensor::zeros(dims, DType::F32, &Device::Cpu).expect("tensor")
    }

    #[test]
    fn assign_names_the_unknown_missing_or_mis_shaped_tensor() {
        let p = store();
        p.assign(&HashMap::from([("w".to_owned(), zeros(&[2, 3]))]))
            .expect("assigned");
        let extra = HashMap::from([("w".to_owned(), zeros(&[2, 3])), ("x".to_owned(), zeros(&[1]))]);
        assert!(matches!(
            p.assign(&extra),
            Err(Error::UnknownTensor { what: "parameter", name }) if name == "x"
        ));
        assert!(matches!(
            p.assign(&HashMap::new()),
            Err(Error::MissingTensor { what: "parameter", name }) if name == "w"
        ));
        let err = p
            .assign(&HashMap::from([("w".to_owned(), zeros(&[3, 2]))]))
            .expect_err("transposed");
        assert!(
            matches!(
                &err,
                Error::TensorShape { what: "parameter", name, expected, got }
                    if name == "w" && expected == &[2, 3] && got == &[3, 2]
            ),
            "{err:?}"
        );
        assert_eq!(err.to_string(), "parameter w: shape [3, 2], expected [2, 3]");
    }
}
