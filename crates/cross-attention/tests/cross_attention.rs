//! Integration tests of the conditioning modules (tiny sizes: these run in debug builds); the
//! custom ops they run on are `tensor-kernels`' tests.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]

use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use cross_attention::{
    BlockConfig, Caca, CacaConfig, ConfigReason, Error, KeyValueForm, ModuleSelection, SelectionConfig,
    SelfAttentionConditioning, SelfAttentionConfig,
};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use tensor_kernels::ops::fallback::with_composite_ops;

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

/// `Σ w ⊙ y` with fixed random `w`, so every output element matters differently.
fn weighted_sum(y: &Tensor, seed: u64) -> Tensor {
    let w = random(y.dims(), seed, y.dtype());
    (y * w).unwrap().sum_all().unwrap()
}

fn scalar(t: &Tensor) -> f64 {
    t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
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
    let none = SelectionConfig {
        n_instructions: 0,
        ..SelectionConfig::steering(8)
    };
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    assert!(matches!(
        ModuleSelection::new(&none, vb.pp("none")),
        Err(Error::Config {
            field: "n_instructions",
            reason: ConfigReason::TooSmall { value: 0, min: 1 }
        })
    ));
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
    let err = Caca::new(&cfg, vb.pp("odd")).unwrap_err();
    assert!(
        matches!(
            err,
            Error::Config {
                field: "d_model",
                reason: ConfigReason::NotMultiple {
                    value: 6,
                    of: "n_heads",
                    of_value: 4
                }
            }
        ),
        "{err:?}"
    );
    assert_eq!(
        err.to_string(),
        "invalid configuration: d_model must be a multiple of n_heads (4), got 6"
    );
    let no_tokens = CacaConfig {
        key_values: KeyValueForm::DistinctTokens { m: 0 },
        ..CacaConfig::paper(D_MODEL)
    };
    let err = Caca::new(&no_tokens, vb.pp("empty")).unwrap_err();
    assert!(
        matches!(
            err,
            Error::Config {
                field: "key_values.m",
                reason: ConfigReason::TooSmall { value: 0, min: 1 }
            }
        ),
        "{err:?}"
    );
    let sa =
        SelfAttentionConditioning::new(&SelfAttentionConfig::cil_pp(D_MODEL, TOKENS), vb.pp("sa")).unwrap();
    assert!(
        sa.forward(&random(&[BATCH, TOKENS + 1, D_MODEL], 73, DType::F32), &ALL)
            .is_err()
    );
}

#[test]
fn every_variable_of_every_module_gets_a_gradient_through_the_composite_ops() {
    with_composite_ops(every_variable_of_every_module_gets_a_gradient);
}
