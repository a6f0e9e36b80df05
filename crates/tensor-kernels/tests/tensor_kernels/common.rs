//! Shared helpers.

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

pub fn random(shape: &[usize], seed: u64, dtype: DType) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n: usize = shape.iter().product();
    let data: Vec<f64> = (0..n)
        .map(|_| (rng.next_u32() as f64 / u32::MAX as f64) * 2.0 - 1.0)
        .collect();
    Tensor::from_vec(data, shape, &Device::Cpu)
        .unwrap()
        .to_dtype(dtype)
        .unwrap()
}

pub fn flat(t: &Tensor) -> Vec<f64> {
    t.flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1()
        .unwrap()
}

pub fn scalar(t: &Tensor) -> f64 {
    t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
}

/// `Σ w ⊙ y` with fixed random `w`.
pub fn weighted_sum(y: &Tensor, seed: u64) -> Tensor {
    let w = random(y.dims(), seed, y.dtype());
    (y * w).unwrap().sum_all().unwrap()
}

/// Central finite differences of `f` with respect to every element of `x`.
pub fn finite_difference(x: &Tensor, f: &dyn Fn(&Tensor) -> f64) -> Vec<f64> {
    let base = flat(x);
    let h = 1e-6;
    (0..base.len())
        .map(|i| {
            let mut plus = base.clone();
            plus[i] += h;
            let mut minus = base.clone();
            minus[i] -= h;
            let p = Tensor::from_vec(plus, x.shape(), &Device::Cpu).unwrap();
            let m = Tensor::from_vec(minus, x.shape(), &Device::Cpu).unwrap();
            (f(&p) - f(&m)) / (2.0 * h)
        })
        .collect()
}

pub fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs())),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

pub fn grad(grads: &candle_core::backprop::GradStore, v: &Var) -> Vec<f64> {
    flat(grads.get(v.as_tensor()).expect("gradient present"))
}

/// A variable store on the CPU and its builder, for layers under test.
pub fn var_store(dtype: DType) -> (VarMap, VarBuilder<'static>) {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, dtype, &Device::Cpu);
    (vm, vb)
}

/// Sets every variable of `vm` to seeded values in U(−0.1, 0.1) (name order), so that a test
/// does not depend on the store's unseeded initialisation; returns them sorted by name.
pub fn seeded_vars(vm: &VarMap, seed: u64) -> Vec<(String, Var)> {
    let mut vars: Vec<(String, Var)> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(n, v)| (n.clone(), v.clone()))
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    for (i, (_, v)) in vars.iter().enumerate() {
        let r = random(v.dims(), seed + i as u64, v.dtype())
            .affine(0.1, 0.0)
            .unwrap();
        v.set(&r).unwrap();
    }
    vars
}
