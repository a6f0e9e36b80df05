//! An exponential moving average of the weights (Polyak averaging): after every optimizer step
//! `avg ← d · avg + (1 − d) · w`, starting from the weights it was made from.
//!
//! The average smooths out the last steps' noise, so two trainings from different seeds end
//! nearer each other than their raw weights do; the trainer validates and saves it in place of
//! the raw weights when [`crate::TrainConfig::ema_decay`] is set.

use std::collections::{BTreeMap, HashMap};

use candle_core::Tensor;

use crate::params::ParamStore;
use crate::{ConfigReason, Error, Result};

/// The moving average of every variable of a [`ParamStore`], by name.
#[derive(Debug, Clone)]
pub struct WeightAverage {
    decay: f64,
    values: BTreeMap<String, Tensor>,
}

impl WeightAverage {
    /// An average that starts at the store's current values.
    ///
    /// # Errors
    /// A decay outside `(0, 1)`, or a store that cannot be read.
    pub fn new(params: &ParamStore, decay: f64) -> Result<Self> {
        Self::from_values(params.tensors()?, decay)
    }

    /// An average that starts at `values` (a checkpoint's `ema.<name>` tensors).
    ///
    /// # Errors
    /// A decay outside `(0, 1)`.
    pub fn from_values(values: BTreeMap<String, Tensor>, decay: f64) -> Result<Self> {
        if !(decay > 0.0 && decay < 1.0) {
            return Err(Error::config(
                "ema_decay",
                ConfigReason::OutOfRange {
                    value: decay,
                    range: "(0, 1)",
                },
            ));
        }
        Ok(Self { decay, values })
    }

    /// The decay `d`.
    #[must_use]
    pub fn decay(&self) -> f64 {
        self.decay
    }

    /// One step: `avg ← d · avg + (1 − d) · w` for every variable of `params`.
    ///
    /// # Errors
    /// A variable the average does not hold (or one it holds that the store lacks), or a
    /// tensor operation that fails.
    pub fn update(&mut self, params: &ParamStore) -> Result<()> {
        let vars = params.vars()?;
        if vars.len() != self.values.len() {
            return Err(Error::EmaCount {
                held: self.values.len(),
                given: vars.len(),
            });
        }
        let d = self.decay;
        for (name, var) in vars {
            let Some(avg) = self.values.get_mut(&name) else {
                return Err(Error::MissingTensor {
                    what: "EMA variable",
                    name,
                });
            };
            *avg = (avg.affine(d, 0.0)? + var.as_tensor().detach().affine(1.0 - d, 0.0)?)?;
        }
        Ok(())
    }

    /// The averaged values, by name.
    #[must_use]
    pub fn values(&self) -> &BTreeMap<String, Tensor> {
        &self.values
    }

    /// The averaged values as a map for [`ParamStore::assign`].
    #[must_use]
    pub fn to_map(&self) -> HashMap<String, Tensor> {
        self.values.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    fn store(value: f32) -> ParamStore {
        let p = ParamStore::new(0);
        let vb = p.var_builder();
        vb.get_with_hints((2, 3), "w", candle_nn::Init::Const(f64::from(value)))
            .expect("created");
        p
    }

    fn set(p: &ParamStore, value: f32) {
        let t = Tensor::full(value, (2, 3), &Device::Cpu).expect("tensor");
        p.assign(&HashMap::from([("w".to_owned(), t)])).expect("assigned");
    }

    fn avg_of(e: &WeightAverage) -> Vec<f32> {
        e.values()["w"]
            .to_dtype(DType::F32)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1())
            .expect("values")
    }

    #[test]
    fn a_step_change_decays_geometrically() {
        // Weights at a = 1, then held at b = 3: after n updates avg = b + (a − b) dⁿ.
        let p = store(1.0);
        let mut e = WeightAverage::new(&p, 0.9).expect("valid");
        set(&p, 3.0);
        for n in 1..=20 {
            e.update(&p).expect("updated");
            let want = 3.0 + (1.0 - 3.0) * 0.9_f64.powi(n);
            for v in avg_of(&e) {
                assert!((f64::from(v) - want).abs() < 1e-5, "step {n}: {v} against {want}");
            }
        }
        // Constant weights leave the average where it is.
        let p = store(2.5);
        let mut e = WeightAverage::new(&p, 0.99).expect("valid");
        e.update(&p).expect("updated");
        assert!(avg_of(&e).iter().all(|&v| v == 2.5));
    }

    #[test]
    fn bad_decays_and_other_stores_are_errors() {
        let p = store(1.0);
        for d in [0.0, 1.0, -0.5, f64::NAN] {
            let err = WeightAverage::new(&p, d).expect_err("bad decay");
            assert!(
                matches!(
                    err,
                    Error::Config {
                        field: "ema_decay",
                        reason: ConfigReason::OutOfRange { value, range: "(0, 1)" },
                    } if value.to_bits() == d.to_bits()
                ),
                "decay {d}: {err:?}"
            );
        }
        let mut e = WeightAverage::new(&p, 0.5).expect("valid");
        let other = ParamStore::new(0);
        other
            .var_builder()
            .get_with_hints((2, 3), "v", candle_nn::Init::Const(0.0))
            .expect("created");
        let err = e.update(&other).expect_err("no variable v");
        assert!(
            matches!(&err, Error::MissingTensor { what: "EMA variable", name } if name == "v"),
            "{err:?}"
        );
        assert_eq!(err.to_string(), "missing EMA variable v");
        let two = ParamStore::new(0);
        for name in ["w", "v"] {
            two.var_builder()
                .get_with_hints((2, 3), name, candle_nn::Init::Const(0.0))
                .expect("created");
        }
        assert!(matches!(
            e.update(&two),
            Err(Error::EmaCount { held: 1, given: 2 })
        ));
    }
}
