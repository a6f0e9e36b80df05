//! The im2col convolution op against finite differences and candle's own conv2d.

use candle_core::{DType, Var};
use tensor_kernels::conv::{Conv2d, ConvGeometry, conv_relu_stack, conv2d_nhwc};

use crate::common::*;

#[test]
fn conv_gradients_match_finite_differences() {
    for (geometry, relu) in [
        (
            ConvGeometry {
                kernel: 3,
                stride: 2,
                padding: 1,
            },
            true,
        ),
        (
            ConvGeometry {
                kernel: 2,
                stride: 1,
                padding: 0,
            },
            false,
        ),
    ] {
        // NCHW input permuted to NHWC: exercises the strided im2col read
        let x0 = random(&[2, 3, 5, 4], 1, DType::F64);
        let w0 = random(&[4, 3, geometry.kernel, geometry.kernel], 2, DType::F64);
        let b0 = random(&[4], 3, DType::F64);
        let f = |x: &candle_core::Tensor, w: &candle_core::Tensor, b: &candle_core::Tensor| {
            let x = x.permute((0, 2, 3, 1)).unwrap();
            weighted_sum(&conv2d_nhwc(&x, w, b, geometry, relu).unwrap(), 4)
        };
        let (xv, wv, bv) = (
            Var::from_tensor(&x0).unwrap(),
            Var::from_tensor(&w0).unwrap(),
            Var::from_tensor(&b0).unwrap(),
        );
        let grads = f(xv.as_tensor(), wv.as_tensor(), bv.as_tensor())
            .backward()
            .unwrap();
        let nx = finite_difference(&x0, &|t| scalar(&f(t, &w0, &b0)));
        let nw = finite_difference(&w0, &|t| scalar(&f(&x0, t, &b0)));
        let nb = finite_difference(&b0, &|t| scalar(&f(&x0, &w0, t)));
        assert_close(&grad(&grads, &xv), &nx, 1e-6, "conv dx");
        assert_close(&grad(&grads, &wv), &nw, 1e-6, "conv dw");
        assert_close(&grad(&grads, &bv), &nb, 1e-6, "conv db");
    }
}

/// Ours against candle's conv2d + bias + ReLU: forward and all three gradients. `x` is NCHW
/// and permuted to NHWC (the strided read).
fn check_against_candle(
    x_nchw: &[usize],
    c_out: usize,
    geometry: ConvGeometry,
    dtype: DType,
    tol: f64,
    seed: u64,
) {
    let (c_in, k) = (x_nchw[1], geometry.kernel);
    let xv = Var::from_tensor(&random(x_nchw, seed, dtype)).unwrap();
    let wv = Var::from_tensor(&random(&[c_out, c_in, k, k], seed + 1, dtype)).unwrap();
    let bv = Var::from_tensor(&random(&[c_out], seed + 2, dtype)).unwrap();
    let ours = conv2d_nhwc(&xv.permute((0, 2, 3, 1)).unwrap(), &wv, &bv, geometry, true)
        .unwrap()
        .permute((0, 3, 1, 2))
        .unwrap();
    let theirs = xv
        .conv2d(&wv, geometry.padding, geometry.stride, 1, 1)
        .unwrap()
        .broadcast_add(&bv.reshape((1, c_out, 1, 1)).unwrap())
        .unwrap()
        .relu()
        .unwrap();
    let what = format!("{x_nchw:?} → {c_out}, {geometry:?}");
    assert_eq!(ours.dims(), theirs.dims(), "{what}");
    assert_close(&flat(&ours), &flat(&theirs), tol, &format!("{what}: forward"));
    let ga = weighted_sum(&ours, seed + 3).backward().unwrap();
    let gb = weighted_sum(&theirs, seed + 3).backward().unwrap();
    for (v, g) in [(&xv, "dx"), (&wv, "dw"), (&bv, "db")] {
        assert_close(&grad(&ga, v), &grad(&gb, v), tol * 10.0, &format!("{what}: {g}"));
    }
}

#[test]
fn conv_matches_candle_conv2d() {
    // sizes where candle's own backward works: (H − k) % s == (W − k) % s
    let g = |kernel, stride| ConvGeometry {
        kernel,
        stride,
        padding: 0,
    };
    check_against_candle(&[2, 3, 9, 11], 5, g(3, 2), DType::F32, 1e-5, 5);
    // images of several im2col blocks (more output rows than one block holds), one image (the
    // products split over the pool instead of one task per image) and three, PilotNet's first
    // two layer shapes
    check_against_candle(&[1, 3, 128, 160], 8, g(5, 2), DType::F64, 1e-9, 20);
    check_against_candle(&[3, 3, 128, 160], 8, g(5, 2), DType::F64, 1e-9, 30);
    check_against_candle(&[2, 24, 64, 64], 12, g(5, 2), DType::F64, 1e-9, 40);
    check_against_candle(&[2, 16, 20, 24], 16, g(3, 1), DType::F64, 1e-9, 50);
}

#[test]
fn conv_rejects_bad_shapes() {
    let g = ConvGeometry {
        kernel: 5,
        stride: 1,
        padding: 0,
    };
    let x = random(&[1, 3, 3, 2], 9, DType::F32);
    let w = random(&[4, 2, 5, 5], 10, DType::F32);
    let b = random(&[4], 11, DType::F32);
    assert!(conv2d_nhwc(&x, &w, &b, g, false).is_err());
    let w = random(&[4, 3, 5, 5], 10, DType::F32);
    let x = random(&[1, 8, 8, 2], 9, DType::F32);
    assert!(conv2d_nhwc(&x, &w, &b, g, false).is_err());
}

/// The stack op (one graph node) against the same layers chained one node each: output and the
/// gradients of the input and every parameter; an NCHW-permuted (strided) input.
#[test]
fn conv_stack_matches_the_chained_layers() {
    let (vm, vb) = var_store(DType::F32);
    let g = |kernel, stride| ConvGeometry {
        kernel,
        stride,
        padding: 0,
    };
    let layers = [
        Conv2d::new(3, 6, g(5, 2), vb.pp("c0")).unwrap(),
        Conv2d::new(6, 8, g(3, 2), vb.pp("c1")).unwrap(),
        Conv2d::new(8, 5, g(3, 1), vb.pp("c2")).unwrap(),
    ];
    let vars: Vec<_> = seeded_vars(&vm, 3)
        .into_iter()
        .filter(|(name, _)| name.starts_with('c'))
        .collect();
    let xv = Var::from_tensor(&random(&[2, 3, 41, 47], 60, DType::F32)).unwrap();
    let x = xv.permute((0, 2, 3, 1)).unwrap();
    let stacked = conv_relu_stack(&x, &layers).unwrap();
    let mut chained = x.clone();
    for l in &layers {
        chained = l.forward(&chained, true).unwrap();
    }
    assert_eq!(stacked.dims(), chained.dims());
    assert_close(&flat(&stacked), &flat(&chained), 1e-6, "forward");
    let ga = weighted_sum(&stacked, 61).backward().unwrap();
    let gb = weighted_sum(&chained, 61).backward().unwrap();
    assert_close(&grad(&ga, &xv), &grad(&gb, &xv), 1e-5, "dx");
    assert_eq!(vars.len(), 6);
    for (name, v) in &vars {
        assert_close(&grad(&ga, v), &grad(&gb, v), 1e-5, name);
    }
    // layers whose channels do not chain are an error, not a panic
    let odd = [
        Conv2d::new(3, 6, g(5, 2), vb.pp("d0")).unwrap(),
        Conv2d::new(7, 5, g(3, 1), vb.pp("d1")).unwrap(),
    ];
    let e = conv_relu_stack(&x, &odd).unwrap_err().to_string();
    assert!(e.contains("layer 1 takes 7 channels"), "{e}");
    // the images need no gradient: none is computed, the parameters still get theirs
    let gi = weighted_sum(&conv_relu_stack(&x.detach(), &layers).unwrap(), 61)
        .backward()
        .unwrap();
    assert!(gi.get(xv.as_tensor()).is_none());
    for (name, v) in &vars {
        assert_close(&grad(&gi, v), &grad(&gb, v), 1e-5, name);
    }
}

/// He initialisation keeps a ReLU stack's signal: with weights N(0, 2/fan_in) and zero bias each
/// layer keeps its input's mean square in expectation (exactly 1 away from the zero padding),
/// where PyTorch's default U(±1/√fan_in) keeps 1/6 of it per layer.
#[test]
fn he_initialisation_keeps_the_signal_through_a_relu_stack() {
    let g = ConvGeometry {
        kernel: 3,
        stride: 1,
        padding: 1,
    };
    let channels = [3, 24, 36, 48, 64, 64];
    let x = random(&[4, 24, 24, 3], 5, DType::F32);
    let mean_square = |t: &candle_core::Tensor| {
        let v = flat(t);
        v.iter().map(|a| a * a).sum::<f64>() / v.len() as f64
    };
    let ratio = |he: bool| {
        let (_vm, vb) = var_store(DType::F32);
        let layers: Vec<Conv2d> = channels
            .windows(2)
            .enumerate()
            .map(|(i, c)| {
                let vb = vb.pp(format!("c{i}"));
                if he {
                    Conv2d::new_he(c[0], c[1], g, vb).unwrap()
                } else {
                    Conv2d::new(c[0], c[1], g, vb).unwrap()
                }
            })
            .collect();
        mean_square(&conv_relu_stack(&x, &layers).unwrap()) / mean_square(&x)
    };
    let (he, torch) = (ratio(true), ratio(false));
    assert!((0.3..3.0).contains(&he), "He: output / input mean square {he}");
    assert!(torch < 0.05, "PyTorch default: {torch}");
}
