//! The composite fallbacks of the convolutions (what runs off the CPU) against the CPU kernels,
//! forced on the CPU.

use candle_core::{DType, Tensor, Var};
use tensor_kernels::conv::{Conv2d, ConvGeometry, conv_relu_stack, conv2d_nhwc};
use tensor_kernels::ops::fallback::with_composite_ops;

use crate::common::*;

/// `f` of `inputs` (made variables) on the CPU kernels and forced onto the composite ops: the
/// outputs agree to `tol_out`; the gradients of a weighted sum with respect to every input that
/// `needs_grad` are present on both paths and agree to `tol_grad`.
fn check_composite(
    what: &str,
    inputs: &[(Tensor, bool)],
    f: &dyn Fn(&[Tensor]) -> Tensor,
    tol_out: f64,
    tol_grad: f64,
) {
    let vars: Vec<Var> = inputs.iter().map(|(t, _)| Var::from_tensor(t).unwrap()).collect();
    let args: Vec<Tensor> = vars
        .iter()
        .zip(inputs)
        .map(|(v, (_, needs_grad))| {
            if *needs_grad {
                v.as_tensor().clone()
            } else {
                v.as_tensor().detach()
            }
        })
        .collect();
    let fused = f(&args);
    let composite = with_composite_ops(|| f(&args));
    assert_eq!(fused.dims(), composite.dims(), "{what}: shapes");
    assert_close(
        &flat(&fused),
        &flat(&composite),
        tol_out,
        &format!("{what}: output"),
    );
    let gf = weighted_sum(&fused, 7).backward().unwrap();
    let gc = weighted_sum(&composite, 7).backward().unwrap();
    for (i, (v, (_, needs_grad))) in vars.iter().zip(inputs).enumerate() {
        let (a, b) = (gf.get(v.as_tensor()), gc.get(v.as_tensor()));
        if !needs_grad {
            assert!(
                a.is_none() && b.is_none(),
                "{what}: a gradient for detached input {i}"
            );
            continue;
        }
        let (Some(a), Some(b)) = (a, b) else {
            panic!("{what}: input {i} lacks a gradient on one path");
        };
        assert_close(&flat(a), &flat(b), tol_grad, &format!("{what}: d input {i}"));
    }
}

fn geometry(kernel: usize, stride: usize, padding: usize) -> ConvGeometry {
    ConvGeometry {
        kernel,
        stride,
        padding,
    }
}

/// The convolution against its composite (padding, `index_select`, matmul): NCHW-permuted and
/// contiguous NHWC inputs, padding, strides, 1×1, with and without ReLU, in f64 (1e-9, as
/// against candle's conv2d) and f32; including sizes where height and width round differently
/// under the stride, which candle's own conv2d backward cannot do.
#[test]
fn composite_conv_matches_the_kernel() {
    let cases: [(&[usize], usize, ConvGeometry, bool, bool); 5] = [
        // (NCHW input, c_out, geometry, relu, permuted)
        (&[2, 3, 9, 12], 4, geometry(3, 2, 1), true, true),
        (&[2, 4, 7, 6], 3, geometry(2, 1, 0), false, true),
        (&[1, 3, 20, 25], 5, geometry(5, 2, 0), true, true),
        (&[2, 3, 11, 13], 6, geometry(1, 2, 0), false, false),
        (&[3, 5, 8, 9], 4, geometry(3, 1, 1), true, false),
    ];
    for (i, &(shape, c_out, g, relu, permuted)) in cases.iter().enumerate() {
        let (c_in, k) = (shape[1], g.kernel);
        // an NCHW tensor permuted to NHWC (a strided view), or contiguous NHWC
        let x_shape = if permuted {
            shape.to_vec()
        } else {
            vec![shape[0], shape[2], shape[3], shape[1]]
        };
        let inputs = [
            (random(&x_shape, 10 + i as u64, DType::F64), true),
            (random(&[c_out, c_in, k, k], 20 + i as u64, DType::F64), true),
            (random(&[c_out], 30 + i as u64, DType::F64), true),
        ];
        let f = |a: &[Tensor]| {
            let x = if permuted {
                a[0].permute((0, 2, 3, 1)).unwrap()
            } else {
                a[0].clone()
            };
            conv2d_nhwc(&x, &a[1], &a[2], g, relu).unwrap()
        };
        check_composite(&format!("conv case {i}"), &inputs, &f, 1e-9, 1e-8);
    }
    // f32, images without a gradient (as the network's first layer)
    let inputs = [
        (random(&[2, 8, 16, 16], 40, DType::F32), false),
        (random(&[6, 8, 3, 3], 41, DType::F32), true),
        (random(&[6], 42, DType::F32), true),
    ];
    let f = |a: &[Tensor]| {
        conv2d_nhwc(
            &a[0].permute((0, 2, 3, 1)).unwrap(),
            &a[1],
            &a[2],
            geometry(3, 2, 1),
            true,
        )
        .unwrap()
    };
    check_composite("conv f32", &inputs, &f, 1e-5, 1e-4);
}

#[test]
fn composite_conv_rejects_bad_shapes() {
    let g = geometry(5, 1, 0);
    let b = random(&[4], 11, DType::F32);
    with_composite_ops(|| {
        // kernel larger than the input, channels that do not match, a bias of the wrong length
        let x = random(&[1, 3, 3, 2], 9, DType::F32);
        assert!(conv2d_nhwc(&x, &random(&[4, 2, 5, 5], 10, DType::F32), &b, g, false).is_err());
        let x = random(&[1, 8, 8, 2], 9, DType::F32);
        assert!(conv2d_nhwc(&x, &random(&[4, 3, 5, 5], 10, DType::F32), &b, g, false).is_err());
        let w = random(&[4, 2, 5, 5], 10, DType::F32);
        assert!(conv2d_nhwc(&x, &w, &random(&[3], 11, DType::F32), g, false).is_err());
        assert!(conv2d_nhwc(&x, &w, &b, g, false).is_ok());
    });
}

/// The stack op against its composite (the layers chained through the composite convolution):
/// output and the gradients of the input and every parameter, at the stack test's tolerances.
#[test]
fn composite_conv_stack_matches_the_kernel() {
    let (vm, vb) = var_store(DType::F32);
    let layers = [
        Conv2d::new(3, 6, geometry(5, 2, 0), vb.pp("c0")).unwrap(),
        Conv2d::new(6, 8, geometry(3, 2, 0), vb.pp("c1")).unwrap(),
        Conv2d::new(8, 5, geometry(3, 1, 0), vb.pp("c2")).unwrap(),
    ];
    let vars = seeded_vars(&vm, 3);
    let xv = Var::from_tensor(&random(&[2, 3, 41, 46], 60, DType::F32)).unwrap();
    let x = xv.permute((0, 2, 3, 1)).unwrap();
    let fused = conv_relu_stack(&x, &layers).unwrap();
    let composite = with_composite_ops(|| conv_relu_stack(&x, &layers)).unwrap();
    assert_eq!(fused.dims(), composite.dims());
    assert_close(&flat(&fused), &flat(&composite), 1e-6, "forward");
    let ga = weighted_sum(&fused, 61).backward().unwrap();
    let gb = weighted_sum(&composite, 61).backward().unwrap();
    assert_close(&grad(&ga, &xv), &grad(&gb, &xv), 1e-5, "dx");
    assert_eq!(vars.len(), 6);
    for (name, v) in &vars {
        assert_close(&grad(&ga, v), &grad(&gb, v), 1e-5, name);
    }
    // channels that do not chain, and no layer at all, are errors there too
    let odd = [
        Conv2d::new(3, 6, geometry(5, 2, 0), vb.pp("d0")).unwrap(),
        Conv2d::new(7, 5, geometry(3, 1, 0), vb.pp("d1")).unwrap(),
    ];
    let e = with_composite_ops(|| conv_relu_stack(&x, &odd))
        .unwrap_err()
        .to_string();
    assert!(e.contains("layer 1 takes 7 channels"), "{e}");
    assert!(with_composite_ops(|| conv_relu_stack(&x, &[])).is_err());
}

/// Both convolution ops consult the switch: f16, which the CPU kernels reject, goes through
/// when the composite path is forced.
#[test]
fn conv_ops_take_their_composite_path_when_forced() {
    let (_vm, vb) = var_store(DType::F16);
    let layers = [
        Conv2d::new(3, 4, geometry(3, 2, 1), vb.pp("a")).unwrap(),
        Conv2d::new(4, 4, geometry(3, 1, 0), vb.pp("b")).unwrap(),
    ];
    let x = random(&[2, 9, 10, 3], 70, DType::F16);
    let w = random(&[4, 3, 3, 3], 71, DType::F16);
    let b = random(&[4], 72, DType::F16);
    let single = || conv2d_nhwc(&x, &w, &b, geometry(3, 2, 1), true);
    let stack = || conv_relu_stack(&x, &layers);
    type Run<'a> = &'a dyn Fn() -> tensor_kernels::Result<Tensor>;
    for (name, run) in [("conv", &single as Run), ("stack", &stack)] {
        let e = run().expect_err(name).to_string();
        assert!(e.contains("f32"), "{name}: {e}");
        let y = with_composite_ops(run).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(y.dtype(), DType::F16, "{name}");
    }
}
