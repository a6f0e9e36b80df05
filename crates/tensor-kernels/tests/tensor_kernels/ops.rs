//! The custom ops against finite differences and candle's composite ops, and their composite
//! fallbacks (forced on the CPU) against the kernels.

use candle_core::{D, DType, Device, Tensor, Var};
use tensor_kernels::ops;
use tensor_kernels::ops::fallback::{composite_forced, use_fused, with_composite_ops};

use crate::common::*;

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

// ---------------------------------------------------------------- composite fallbacks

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
