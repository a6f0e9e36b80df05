//! Integration tests of the conditioning modules and the custom ops (tiny sizes: these run in
//! debug builds).

#![allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]

use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use cross_attention::{
    BlockConfig, Caca, CacaConfig, KeyValueForm, ModuleSelection, SelectionConfig, SelfAttentionConditioning,
    SelfAttentionConfig, ops,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};

const D_MODEL: usize = 8;
const TOKENS: usize = 5;
const BATCH: usize = 4;

fn random(shape: &[usize], seed: u64, dtype: DType) -> Tensor {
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

/// Central finite differences of `f` (a scalar) with respect to every element of `x`.
fn finite_difference(x: &Tensor, f: &dyn Fn(&Tensor) -> f64) -> Vec<f64> {
    let base: Vec<f64> = x.flatten_all().unwrap().to_vec1().unwrap();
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

fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs())),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

fn grad_of(loss: &Tensor, v: &Var) -> Vec<f64> {
    let grads = loss.backward().unwrap();
    grads
        .get(v.as_tensor())
        .expect("gradient present")
        .flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1()
        .unwrap()
}

/// `Σ w ⊙ y` with fixed random `w`, so every output element matters differently.
fn weighted_sum(y: &Tensor, seed: u64) -> Tensor {
    let w = random(y.dims(), seed, y.dtype());
    (y * w).unwrap().sum_all().unwrap()
}

fn scalar(t: &Tensor) -> f64 {
    t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
}

// ---------------------------------------------------------------- custom ops

#[test]
fn layer_norm_gradients_match_finite_differences() {
    let x0 = random(&[3, 6], 1, DType::F64);
    let g0 = random(&[6], 2, DType::F64);
    let b0 = random(&[6], 3, DType::F64);
    let f = |x: &Tensor, g: &Tensor, b: &Tensor| weighted_sum(&ops::layer_norm(x, g, b, 1e-5).unwrap(), 9);
    for which in 0..3 {
        let inputs = [&x0, &g0, &b0];
        let var = Var::from_tensor(inputs[which]).unwrap();
        let mut args = [x0.clone(), g0.clone(), b0.clone()];
        args[which] = var.as_tensor().clone();
        let analytic = grad_of(&f(&args[0], &args[1], &args[2]), &var);
        let numeric = finite_difference(inputs[which], &|t| {
            let mut a = [x0.clone(), g0.clone(), b0.clone()];
            a[which] = t.clone();
            scalar(&f(&a[0], &a[1], &a[2]))
        });
        assert_close(&analytic, &numeric, 1e-6, &format!("layer norm input {which}"));
    }
}

#[test]
fn layer_norm_matches_candle_composite_ops() {
    let x = Var::from_tensor(&random(&[2, 3, 8], 4, DType::F32)).unwrap();
    let g = random(&[8], 5, DType::F32);
    let b = random(&[8], 6, DType::F32);
    let ours = ops::layer_norm(x.as_tensor(), &g, &b, 1e-5).unwrap();
    let mean = x.mean_keepdim(D::Minus1).unwrap();
    let c = x.broadcast_sub(&mean).unwrap();
    let var = c.sqr().unwrap().mean_keepdim(D::Minus1).unwrap();
    let reference = c
        .broadcast_div(&(var + 1e-5).unwrap().sqrt().unwrap())
        .unwrap()
        .broadcast_mul(&g)
        .unwrap()
        .broadcast_add(&b)
        .unwrap();
    let flat = |t: &Tensor| -> Vec<f64> {
        t.flatten_all()
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    assert_close(&flat(&ours), &flat(&reference), 1e-5, "layer norm forward");
    let ga = grad_of(&weighted_sum(&ours, 7), &x);
    let gb = grad_of(&weighted_sum(&reference, 7), &x);
    assert_close(&ga, &gb, 1e-4, "layer norm backward");
}

#[test]
fn softmax_gradients_match_finite_differences_and_candle() {
    let x0 = random(&[4, 5], 11, DType::F64);
    let scale = 0.7;
    let var = Var::from_tensor(&x0).unwrap();
    let analytic = grad_of(
        &weighted_sum(&ops::softmax_last_dim(var.as_tensor(), scale).unwrap(), 12),
        &var,
    );
    let numeric = finite_difference(&x0, &|t| {
        scalar(&weighted_sum(&ops::softmax_last_dim(t, scale).unwrap(), 12))
    });
    assert_close(&analytic, &numeric, 1e-6, "softmax backward (fd)");
    let reference = candle_nn::ops::softmax(&(var.as_tensor() * scale).unwrap(), D::Minus1).unwrap();
    let ours = ops::softmax_last_dim(var.as_tensor(), scale).unwrap();
    let flat = |t: &Tensor| -> Vec<f64> { t.flatten_all().unwrap().to_vec1().unwrap() };
    assert_close(&flat(&ours), &flat(&reference), 1e-12, "softmax forward");
    assert_close(
        &analytic,
        &grad_of(&weighted_sum(&reference, 12), &var),
        1e-10,
        "softmax vs candle",
    );
}

#[test]
fn bias_relu_gradients_match_finite_differences() {
    let x0 = random(&[6, 3], 21, DType::F64);
    let b0 = random(&[3], 22, DType::F64);
    for relu in [false, true] {
        let f = |x: &Tensor, b: &Tensor| weighted_sum(&ops::bias_act(x, b, relu).unwrap(), 23);
        let xv = Var::from_tensor(&x0).unwrap();
        let bv = Var::from_tensor(&b0).unwrap();
        let loss = f(xv.as_tensor(), bv.as_tensor());
        let grads = loss.backward().unwrap();
        let get = |v: &Var| -> Vec<f64> {
            grads
                .get(v.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let nx = finite_difference(&x0, &|t| scalar(&f(t, &b0)));
        let nb = finite_difference(&b0, &|t| scalar(&f(&x0, t)));
        assert_close(&get(&xv), &nx, 1e-6, "bias act dx");
        assert_close(&get(&bv), &nb, 1e-6, "bias act db");
    }
}

#[test]
fn dense_gradients_match_finite_differences_and_candle() {
    let x0 = random(&[2, 3, 4], 81, DType::F64);
    let w0 = random(&[5, 4], 82, DType::F64);
    let b0 = random(&[5], 83, DType::F64);
    for relu in [false, true] {
        let f = |x: &Tensor, w: &Tensor, b: &Tensor| weighted_sum(&ops::dense(x, w, b, relu).unwrap(), 84);
        let (xv, wv, bv) = (
            Var::from_tensor(&x0).unwrap(),
            Var::from_tensor(&w0).unwrap(),
            Var::from_tensor(&b0).unwrap(),
        );
        let grads = f(xv.as_tensor(), wv.as_tensor(), bv.as_tensor())
            .backward()
            .unwrap();
        let get = |v: &Var| -> Vec<f64> {
            grads
                .get(v.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        assert_close(
            &get(&xv),
            &finite_difference(&x0, &|t| scalar(&f(t, &w0, &b0))),
            1e-6,
            "dense dx",
        );
        assert_close(
            &get(&wv),
            &finite_difference(&w0, &|t| scalar(&f(&x0, t, &b0))),
            1e-6,
            "dense dw",
        );
        assert_close(
            &get(&bv),
            &finite_difference(&b0, &|t| scalar(&f(&x0, &w0, t))),
            1e-6,
            "dense db",
        );
        // candle's composite ops agree
        let reference = xv
            .broadcast_matmul(&wv.t().unwrap())
            .unwrap()
            .broadcast_add(&bv)
            .unwrap();
        let reference = if relu {
            reference.relu().unwrap()
        } else {
            reference
        };
        let ours = ops::dense(xv.as_tensor(), wv.as_tensor(), bv.as_tensor(), relu).unwrap();
        let flat = |t: &Tensor| -> Vec<f64> { t.flatten_all().unwrap().to_vec1().unwrap() };
        assert_close(&flat(&ours), &flat(&reference), 1e-12, "dense forward");
    }
}

/// Attention from candle's composite ops (reshape, transpose, matmul, softmax).
fn attention_reference(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> Tensor {
    let split = |t: &Tensor| {
        let (b, n, w) = t.dims3().unwrap();
        t.reshape((b, n, heads, w / heads))
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .contiguous()
            .unwrap()
    };
    let (b, n, w) = q.dims3().unwrap();
    let s = (split(q).matmul(&split(k).t().unwrap()).unwrap() / ((w / heads) as f64).sqrt()).unwrap();
    let p = candle_nn::ops::softmax(&s, D::Minus1).unwrap();
    p.matmul(&split(v))
        .unwrap()
        .transpose(1, 2)
        .unwrap()
        .reshape((b, n, w))
        .unwrap()
}

#[test]
fn attention_gradients_match_finite_differences_and_candle() {
    let q0 = random(&[2, 3, 4], 91, DType::F64);
    let k0 = random(&[2, 5, 4], 92, DType::F64);
    let v0 = random(&[2, 5, 4], 93, DType::F64);
    let f = |q: &Tensor, k: &Tensor, v: &Tensor| {
        weighted_sum(&ops::multi_head_attention(q, k, v, 2).unwrap().0, 94)
    };
    let (qv, kv, vv) = (
        Var::from_tensor(&q0).unwrap(),
        Var::from_tensor(&k0).unwrap(),
        Var::from_tensor(&v0).unwrap(),
    );
    let grads = f(qv.as_tensor(), kv.as_tensor(), vv.as_tensor())
        .backward()
        .unwrap();
    let reference = weighted_sum(
        &attention_reference(qv.as_tensor(), kv.as_tensor(), vv.as_tensor(), 2),
        94,
    );
    assert!((scalar(&reference) - scalar(&f(&q0, &k0, &v0))).abs() < 1e-12);
    let ref_grads = reference.backward().unwrap();
    let get = |g: &candle_core::backprop::GradStore, v: &Var| -> Vec<f64> {
        g.get(v.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    let fd = [
        finite_difference(&q0, &|t| scalar(&f(t, &k0, &v0))),
        finite_difference(&k0, &|t| scalar(&f(&q0, t, &v0))),
        finite_difference(&v0, &|t| scalar(&f(&q0, &k0, t))),
    ];
    for ((var, numeric), what) in [&qv, &kv, &vv].into_iter().zip(&fd).zip(["dq", "dk", "dv"]) {
        assert_close(&get(&grads, var), numeric, 1e-6, what);
        assert_close(&get(&grads, var), &get(&ref_grads, var), 1e-10, what);
    }
    let (_, w) = ops::multi_head_attention(&q0, &k0, &v0, 2).unwrap();
    assert_eq!(w.dims(), &[2, 2, 3, 5]);
}

/// At the benchmark's sizes in f32 (faer's blocked kernels, strided heads of width 64): the
/// same output and gradients as candle's composite ops.
#[test]
fn attention_at_training_sizes_matches_candle() {
    let (b, n, m, w, heads) = (3, 64, 40, 256, 4);
    let vars: Vec<Var> = [(n, 95), (m, 96), (m, 97)]
        .iter()
        .map(|&(t, seed)| Var::from_tensor(&random(&[b, t, w], seed, DType::F32)).unwrap())
        .collect();
    let [q, k, v] = [0, 1, 2].map(|i| vars[i].as_tensor().clone());
    let ours = ops::multi_head_attention(&q, &k, &v, heads).unwrap().0;
    let reference = attention_reference(&q, &k, &v, heads);
    let to_vec = |t: &Tensor| -> Vec<f64> {
        t.to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    assert_close(&to_vec(&ours), &to_vec(&reference), 1e-5, "forward");
    let (g_ours, g_ref) = (
        weighted_sum(&ours, 98).backward().unwrap(),
        weighted_sum(&reference, 98).backward().unwrap(),
    );
    for (var, what) in vars.iter().zip(["dq", "dk", "dv"]) {
        let (a, r) = (
            g_ours.get(var.as_tensor()).unwrap(),
            g_ref.get(var.as_tensor()).unwrap(),
        );
        assert_close(&to_vec(a), &to_vec(r), 1e-4, what);
    }
}

// ---------------------------------------------------------------- modules

fn tokens(seed: u64) -> Tensor {
    random(&[BATCH, TOKENS, D_MODEL], seed, DType::F32)
}

const ALL: [usize; BATCH] = [0, 1, 2, 3];

fn block() -> BlockConfig {
    BlockConfig {
        d_model: D_MODEL,
        n_heads: 2,
        mlp_hidden: 16,
    }
}

fn caca_config(key_values: KeyValueForm) -> CacaConfig {
    CacaConfig {
        n_instructions: 4,
        n_blocks: 2,
        block: block(),
        key_values,
    }
}

/// Every variable in `varmap` gets a gradient with a non-zero entry from `loss`.
fn assert_every_var_has_gradient(varmap: &VarMap, loss: &Tensor, what: &str) {
    let grads = loss.backward().unwrap();
    let data = varmap.data().lock().unwrap();
    assert!(!data.is_empty());
    for (name, var) in data.iter() {
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("{what}: no gradient for {name}"));
        let max = scalar(&g.abs().unwrap().max_all().unwrap());
        assert!(max > 0.0, "{what}: zero gradient for {name}");
    }
}

#[test]
fn every_variable_of_every_module_gets_a_gradient() {
    let x = Var::from_tensor(&tokens(31)).unwrap();
    // selection
    let vm = VarMap::new();
    let sel = ModuleSelection::new(
        &SelectionConfig::steering(D_MODEL),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let feat = x.mean(1).unwrap();
    let out = sel.forward(&feat, &ALL).unwrap();
    assert_eq!(out.dims(), &[BATCH, 1]);
    assert_every_var_has_gradient(&vm, &weighted_sum(&out, 1), "selection");
    // self-attention
    let vm = VarMap::new();
    let cfg = SelfAttentionConfig {
        n_layers: 2,
        block: block(),
        ..SelfAttentionConfig::cil_pp(D_MODEL, TOKENS)
    };
    let sa =
        SelfAttentionConditioning::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let out = sa.forward(x.as_tensor(), &ALL).unwrap();
    assert_eq!(out.dims(), &[BATCH, TOKENS, D_MODEL]);
    assert_every_var_has_gradient(&vm, &weighted_sum(&out, 2), "self-attention");
    // CACA
    let vm = VarMap::new();
    let caca = Caca::new(
        &caca_config(KeyValueForm::DistinctTokens { m: 3 }),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let out = caca.forward(x.as_tensor(), &ALL).unwrap();
    assert_eq!(out.dims(), &[BATCH, TOKENS, D_MODEL]);
    assert_every_var_has_gradient(&vm, &weighted_sum(&out, 3), "CACA");
}

#[test]
fn caca_literal_form_gives_no_gradient_to_queries_and_keys() {
    // the degeneracy of tiled keys in gradient form: attention is uniform whatever the query
    // and key projections, so they learn nothing (only rounding noise reaches them)
    let x = Var::from_tensor(&tokens(32)).unwrap();
    let vm = VarMap::new();
    let caca = Caca::new(
        &caca_config(KeyValueForm::PaperTiled { m: 3 }),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let out = caca.forward(x.as_tensor(), &ALL).unwrap();
    let grads = weighted_sum(&out, 3).backward().unwrap();
    let max_of = |pattern: &str| {
        vm.data()
            .lock()
            .unwrap()
            .iter()
            .filter(|(name, _)| name.contains(pattern))
            .map(|(_, v)| {
                scalar(
                    &grads
                        .get(v.as_tensor())
                        .unwrap()
                        .abs()
                        .unwrap()
                        .max_all()
                        .unwrap(),
                )
            })
            .fold(0.0f64, f64::max)
    };
    let (q, k, v) = (max_of("attn.q."), max_of("attn.k."), max_of("attn.v."));
    assert!(v > 1e-3, "values learn: {v}");
    assert!(q < 1e-4 * v && k < 1e-4 * v, "q {q}, k {k} vs v {v}");
}

#[test]
fn selection_routes_each_instruction_to_its_own_branch() {
    let vm = VarMap::new();
    let sel = ModuleSelection::new(
        &SelectionConfig::steering(D_MODEL),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let feat = tokens(41).mean(1).unwrap();
    let mixed = sel.forward(&feat, &[2, 0, 2, 1]).unwrap();
    // row i equals the branch of its instruction applied to row i alone
    for (i, c) in [2usize, 0, 2, 1].into_iter().enumerate() {
        let alone = sel.forward(&feat.narrow(0, i, 1).unwrap(), &[c]).unwrap();
        let a = scalar(&mixed.narrow(0, i, 1).unwrap().sum_all().unwrap());
        let b = scalar(&alone.sum_all().unwrap());
        assert!((a - b).abs() < 1e-5, "row {i}: {a} vs {b}");
    }
    for c in 0..4 {
        let out = sel.forward(&feat, &[c; BATCH]).unwrap();
        let grads = weighted_sum(&out, 5).backward().unwrap();
        for (name, var) in vm.data().lock().unwrap().iter() {
            let nonzero = grads
                .get(var.as_tensor())
                .map(|g| scalar(&g.abs().unwrap().max_all().unwrap()) > 0.0)
                .unwrap_or(false);
            let own = name.starts_with(&format!("branches.{c}."));
            assert_eq!(nonzero, own, "instruction {c}: gradient of {name}");
        }
    }
    assert!(sel.forward(&feat, &[0, 1, 2, 4]).is_err());
}

#[test]
fn caca_depends_on_the_instruction_and_attends_non_uniformly() {
    let vm = VarMap::new();
    let caca = Caca::new(
        &caca_config(KeyValueForm::DistinctTokens { m: 4 }),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let x = tokens(51);
    let left = caca.forward(&x, &[1; BATCH]).unwrap();
    let right = caca.forward(&x, &[2; BATCH]).unwrap();
    let diff = scalar(&(left - right).unwrap().abs().unwrap().max_all().unwrap());
    assert!(diff > 1e-3, "output does not change with the instruction: {diff}");
    let out = caca.forward_with_attention(&x, &ALL).unwrap();
    assert_eq!(out.attention.len(), 2);
    for w in &out.attention {
        assert_eq!(w.dims(), &[BATCH, 2, TOKENS, 4]);
        let rows = w
            .sum(D::Minus1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!(rows.iter().all(|s| (s - 1.0).abs() < 1e-5));
        let spread = w.max(D::Minus1).unwrap().sub(&w.min(D::Minus1).unwrap()).unwrap();
        let spread = scalar(&spread.max_all().unwrap());
        assert!(spread > 1e-3, "attention is uniform: spread {spread}");
        // and different queries attend differently
        let per_query = w.narrow(2, 0, 1).unwrap().broadcast_sub(w).unwrap();
        assert!(scalar(&per_query.abs().unwrap().max_all().unwrap()) > 1e-4);
    }
}

#[test]
fn caca_literal_paper_form_is_uniform() {
    let vm = VarMap::new();
    let caca = Caca::new(
        &caca_config(KeyValueForm::PaperTiled { m: 4 }),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .unwrap();
    let x = tokens(61);
    let out = caca.forward_with_attention(&x, &ALL).unwrap();
    for w in &out.attention {
        let dev = scalar(&(w - 0.25).unwrap().abs().unwrap().max_all().unwrap());
        assert!(dev < 1e-5, "tiled keys should give uniform attention: {dev}");
    }
    let left = caca.forward(&x, &[1; BATCH]).unwrap();
    let right = caca.forward(&x, &[2; BATCH]).unwrap();
    assert!(scalar(&(left - right).unwrap().abs().unwrap().max_all().unwrap()) > 1e-4);
}

#[test]
fn shapes_and_errors() {
    let vm = VarMap::new();
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let caca = Caca::new(&CacaConfig::paper(D_MODEL), vb.pp("caca")).unwrap();
    let x = tokens(71);
    assert_eq!(caca.forward(&x, &ALL).unwrap().dims(), &[BATCH, TOKENS, D_MODEL]);
    assert!(caca.forward(&x, &[0, 1]).is_err());
    assert!(caca.forward(&x, &[0, 1, 2, 9]).is_err());
    let bad = random(&[BATCH, TOKENS, D_MODEL + 1], 72, DType::F32);
    assert!(caca.forward(&bad, &ALL).is_err());
    let odd = BlockConfig {
        d_model: 6,
        n_heads: 4,
        mlp_hidden: 8,
    };
    let cfg = CacaConfig {
        block: odd,
        ..CacaConfig::paper(6)
    };
    assert!(Caca::new(&cfg, vb.pp("odd")).is_err());
    let sa =
        SelfAttentionConditioning::new(&SelfAttentionConfig::cil_pp(D_MODEL, TOKENS), vb.pp("sa")).unwrap();
    assert!(
        sa.forward(&random(&[BATCH, TOKENS + 1, D_MODEL], 73, DType::F32), &ALL)
            .is_err()
    );
}

// ---------------------------------------------------------------- composite fallbacks

use cross_attention::ops::fallback::{composite_forced, use_fused, with_composite_ops};

fn values(t: &Tensor) -> Vec<f64> {
    t.flatten_all()
        .unwrap()
        .to_dtype(DType::F64)
        .unwrap()
        .to_vec1()
        .unwrap()
}

/// `f` of `inputs` (made variables) on the CPU kernels and forced onto the composite ops: the
/// outputs agree to `tol_out`, and the gradients of a weighted sum of the output with respect
/// to every input are present on both paths and agree to `tol_grad`.
fn check_composite(
    what: &str,
    inputs: &[Tensor],
    f: &dyn Fn(&[Tensor]) -> Tensor,
    tol_out: f64,
    tol_grad: f64,
) {
    let vars: Vec<Var> = inputs.iter().map(|t| Var::from_tensor(t).unwrap()).collect();
    let args: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let fused = f(&args);
    let composite = with_composite_ops(|| f(&args));
    assert_eq!(fused.dims(), composite.dims(), "{what}: shapes");
    assert_close(
        &values(&fused),
        &values(&composite),
        tol_out,
        &format!("{what}: output"),
    );
    let gf = weighted_sum(&fused, 77).backward().unwrap();
    let gc = weighted_sum(&composite, 77).backward().unwrap();
    for (i, v) in vars.iter().enumerate() {
        let (Some(a), Some(b)) = (gf.get(v.as_tensor()), gc.get(v.as_tensor())) else {
            panic!("{what}: input {i} lacks a gradient on one path");
        };
        assert_close(&values(a), &values(b), tol_grad, &format!("{what}: d input {i}"));
    }
}

/// A transformer block's parameters in [`ops::transformer_block`]'s order, layer-norm scales
/// around one.
fn block_params(d: usize, d_ctx: usize, hidden: usize, cross: bool, dtype: DType, seed: u64) -> Vec<Tensor> {
    let mut shapes: Vec<Vec<usize>> = vec![vec![d], vec![d]];
    if cross {
        shapes.extend([vec![d_ctx], vec![d_ctx]]);
    }
    let norm2 = shapes.len() + 8;
    shapes.extend([
        vec![d, d],
        vec![d],
        vec![d, d_ctx],
        vec![d],
        vec![d, d_ctx],
        vec![d],
        vec![d, d],
        vec![d],
        vec![d],
        vec![d],
        vec![hidden, d],
        vec![hidden],
        vec![d, hidden],
        vec![d],
    ]);
    let scales = [0, if cross { 2 } else { 0 }, norm2];
    shapes
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let r = random(s, seed + i as u64, dtype);
            if scales.contains(&i) {
                r.affine(0.3, 1.0).unwrap()
            } else {
                r.affine(0.5, 0.0).unwrap()
            }
        })
        .collect()
}

#[test]
fn composite_switch_is_scoped_nested_per_thread_and_restored_after_a_panic() {
    assert!(!composite_forced() && use_fused(&Device::Cpu));
    with_composite_ops(|| {
        assert!(composite_forced() && !use_fused(&Device::Cpu));
        with_composite_ops(|| assert!(composite_forced()));
        assert!(composite_forced(), "the inner scope ended the outer one");
        let other = std::thread::spawn(composite_forced).join().unwrap();
        assert!(!other, "another thread saw the switch");
    });
    assert!(!composite_forced() && use_fused(&Device::Cpu));
    let r = std::panic::catch_unwind(|| with_composite_ops::<()>(|| panic!("a panic inside the scope")));
    assert!(r.is_err());
    assert!(!composite_forced(), "the switch stayed on after a panic");
}

/// Every op consults the switch: f16 inputs, which the CPU kernels reject, go through when the
/// composite path is forced (and give finite values of that dtype).
#[test]
fn every_op_takes_its_composite_path_when_forced() {
    let h = |shape: &[usize], seed| random(shape, seed, DType::F16);
    let (x, ctx, w, b) = (h(&[2, 3, 4], 1), h(&[2, 5, 4], 2), h(&[4, 4], 3), h(&[4], 4));
    let (self_p, cross_p) = (
        block_params(4, 4, 6, false, DType::F16, 10),
        block_params(4, 4, 6, true, DType::F16, 40),
    );
    type Run<'a> = Box<dyn Fn() -> candle_core::Result<Tensor> + 'a>;
    let runs: Vec<(&str, Run)> = vec![
        ("softmax", Box::new(|| ops::softmax_last_dim(&x, 0.5))),
        ("layer norm", Box::new(|| ops::layer_norm(&x, &b, &b, 1e-5))),
        ("bias + relu", Box::new(|| ops::bias_act(&x, &b, true))),
        ("bias", Box::new(|| ops::bias_act(&x, &b, false))),
        (
            "bias + relu backward",
            Box::new(|| ops::bias_act_backward(&x, &x, true).map(|r| r.1)),
        ),
        (
            "bias backward",
            Box::new(|| ops::bias_act_backward(&x, &x, false).map(|r| r.1)),
        ),
        ("dense", Box::new(|| ops::dense(&x, &w, &b, true))),
        (
            "attention",
            Box::new(|| ops::multi_head_attention(&x, &ctx, &ctx, 2).map(|r| r.0)),
        ),
        (
            "self-attention block",
            Box::new(|| {
                let p: Vec<&Tensor> = self_p.iter().collect();
                ops::transformer_block(&x, None, &p, 2, 1e-5).map(|r| r.0)
            }),
        ),
        (
            "cross-attention block",
            Box::new(|| {
                let p: Vec<&Tensor> = cross_p.iter().collect();
                ops::transformer_block(&x, Some(&ctx), &p, 2, 1e-5).map(|r| r.0)
            }),
        ),
    ];
    for (name, run) in &runs {
        let e = run().expect_err(name).to_string();
        assert!(e.contains("f32"), "{name}: {e}");
        let y = with_composite_ops(run).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(y.dtype(), DType::F16, "{name}");
        assert!(values(&y).iter().all(|v| v.is_finite()), "{name}");
    }
}

#[test]
fn composite_softmax_matches_the_kernel() {
    for scale in [0.7, -1.3] {
        check_composite(
            &format!("softmax × {scale}"),
            &[random(&[3, 4, 5], 101, DType::F64)],
            &|a| ops::softmax_last_dim(&a[0], scale).unwrap(),
            1e-12,
            1e-10,
        );
    }
}

#[test]
fn composite_layer_norm_matches_the_kernel() {
    // the tolerances of `layer_norm_matches_candle_composite_ops` (f32)
    check_composite(
        "layer norm",
        &[
            random(&[2, 3, 8], 111, DType::F32),
            random(&[8], 112, DType::F32).affine(0.3, 1.0).unwrap(),
            random(&[8], 113, DType::F32),
        ],
        &|a| ops::layer_norm(&a[0], &a[1], &a[2], 1e-5).unwrap(),
        1e-5,
        1e-4,
    );
    check_composite(
        "layer norm (f64)",
        &[
            random(&[4, 6], 114, DType::F64),
            random(&[6], 115, DType::F64),
            random(&[6], 116, DType::F64),
        ],
        &|a| ops::layer_norm(&a[0], &a[1], &a[2], 1e-5).unwrap(),
        1e-12,
        1e-10,
    );
}

#[test]
fn composite_bias_act_and_its_backward_match_the_kernel() {
    for relu in [false, true] {
        check_composite(
            &format!("bias act, relu {relu}"),
            &[random(&[2, 6, 3], 121, DType::F64), random(&[3], 122, DType::F64)],
            &|a| ops::bias_act(&a[0], &a[1], relu).unwrap(),
            1e-12,
            1e-10,
        );
        let (grad, res) = (random(&[7, 3], 123, DType::F64), random(&[7, 3], 124, DType::F64));
        let (dx, db) = ops::bias_act_backward(&grad, &res, relu).unwrap();
        let (cx, cb) = with_composite_ops(|| ops::bias_act_backward(&grad, &res, relu)).unwrap();
        assert_eq!(
            (dx.dims(), db.dims()),
            (cx.dims(), cb.dims()),
            "relu {relu}: shapes"
        );
        assert_close(&values(&dx), &values(&cx), 1e-12, &format!("relu {relu}: dx"));
        assert_close(&values(&db), &values(&cb), 1e-12, &format!("relu {relu}: db"));
    }
}

#[test]
fn composite_dense_matches_the_kernel() {
    for relu in [false, true] {
        check_composite(
            &format!("dense, relu {relu}"),
            &[
                random(&[2, 3, 4], 131, DType::F64),
                random(&[5, 4], 132, DType::F64),
                random(&[5], 133, DType::F64),
            ],
            &|a| ops::dense(&a[0], &a[1], &a[2], relu).unwrap(),
            1e-12,
            1e-10,
        );
    }
}

#[test]
fn composite_attention_matches_the_kernel() {
    let f = |heads| move |a: &[Tensor]| ops::multi_head_attention(&a[0], &a[1], &a[2], heads).unwrap().0;
    check_composite(
        "attention (f64)",
        &[
            random(&[2, 3, 4], 141, DType::F64),
            random(&[2, 5, 4], 142, DType::F64),
            random(&[2, 5, 4], 143, DType::F64),
        ],
        &f(2),
        1e-12,
        1e-10,
    );
    // the benchmark's sizes in f32, the tolerances of `attention_at_training_sizes_matches_candle`
    check_composite(
        "attention (f32, training sizes)",
        &[
            random(&[3, 64, 256], 144, DType::F32),
            random(&[3, 40, 256], 145, DType::F32),
            random(&[3, 40, 256], 146, DType::F32),
        ],
        &f(4),
        1e-5,
        1e-4,
    );
    // and the same attention weights
    let (q, k) = (
        random(&[2, 3, 4], 147, DType::F64),
        random(&[2, 5, 4], 148, DType::F64),
    );
    let (_, wf) = ops::multi_head_attention(&q, &k, &k, 2).unwrap();
    let (_, wc) = with_composite_ops(|| ops::multi_head_attention(&q, &k, &k, 2)).unwrap();
    assert_eq!(wf.dims(), wc.dims());
    assert_close(&values(&wf), &values(&wc), 1e-12, "attention weights");
}

/// The fused blocks against their forced composites in f64: the output, the attention weights
/// and the gradients of the input, the context and every parameter (1e-10, as the blocks
/// against their composite modules).
#[test]
fn composite_transformer_blocks_match_the_kernel() {
    let (d, hidden, heads) = (8, 12, 2);
    for cross in [false, true] {
        let mut inputs = vec![random(&[2, 5, d], 151, DType::F64)];
        if cross {
            inputs.push(random(&[2, 3, d], 152, DType::F64));
        }
        let first = inputs.len();
        inputs.extend(block_params(d, d, hidden, cross, DType::F64, 160));
        let block = |a: &[Tensor]| {
            let p: Vec<&Tensor> = a[first..].iter().collect();
            ops::transformer_block(&a[0], cross.then(|| &a[1]), &p, heads, 1e-5).unwrap()
        };
        check_composite(
            &format!("block, cross {cross}"),
            &inputs,
            &|a| block(a).0,
            1e-10,
            1e-10,
        );
        let (_, wf) = block(&inputs);
        let (_, wc) = with_composite_ops(|| block(&inputs));
        assert_close(
            &values(&wf),
            &values(&wc),
            1e-10,
            &format!("cross {cross}: attention weights"),
        );
    }
    // the composite checks its inputs as the kernel does
    let x = random(&[2, 5, 8], 153, DType::F64);
    let p = block_params(8, 8, 12, false, DType::F64, 170);
    let refs: Vec<&Tensor> = p.iter().collect();
    assert!(with_composite_ops(|| ops::transformer_block(&x, None, &refs[..15], 2, 1e-5)).is_err());
    assert!(with_composite_ops(|| ops::transformer_block(&x, None, &refs, 3, 1e-5)).is_err());
}

#[test]
fn every_variable_of_every_module_gets_a_gradient_through_the_composite_ops() {
    with_composite_ops(every_variable_of_every_module_gets_a_gradient);
}
