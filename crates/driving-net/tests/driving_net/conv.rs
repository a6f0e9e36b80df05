//! The im2col convolution op against finite differences and candle's own conv2d.

use candle_core::{DType, Var};
use driving_net::conv::{ConvGeometry, conv2d_nhwc};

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

#[test]
fn conv_matches_candle_conv2d() {
    // a size where candle's own backward works: (H − k) % s == (W − k) % s
    let geometry = ConvGeometry {
        kernel: 3,
        stride: 2,
        padding: 0,
    };
    let x0 = random(&[2, 3, 9, 11], 5, DType::F32);
    let w0 = random(&[5, 3, 3, 3], 6, DType::F32);
    let b0 = random(&[5], 7, DType::F32);
    let xv = Var::from_tensor(&x0).unwrap();
    let wv = Var::from_tensor(&w0).unwrap();
    let bv = Var::from_tensor(&b0).unwrap();
    let ours = conv2d_nhwc(&xv.permute((0, 2, 3, 1)).unwrap(), &wv, &bv, geometry, true)
        .unwrap()
        .permute((0, 3, 1, 2))
        .unwrap();
    let theirs = xv
        .conv2d(&wv, 0, 2, 1, 1)
        .unwrap()
        .broadcast_add(&bv.reshape((1, 5, 1, 1)).unwrap())
        .unwrap()
        .relu()
        .unwrap();
    assert_eq!(ours.dims(), theirs.dims());
    assert_close(&flat(&ours), &flat(&theirs), 1e-5, "forward");
    let ga = weighted_sum(&ours, 8).backward().unwrap();
    let gb = weighted_sum(&theirs, 8).backward().unwrap();
    for (v, what) in [(&xv, "dx"), (&wv, "dw"), (&bv, "db")] {
        assert_close(&grad(&ga, v), &grad(&gb, v), 1e-4, what);
    }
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
