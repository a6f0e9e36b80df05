//! 2-D convolution in NHWC layout through im2col + one large matmul, as a candle custom op with
//! its own backward.
//!
//! candle 0.11's CPU `conv2d` backward is slow (a loop-nest `conv_transpose2d` for the input
//! gradient, a dilated convolution for the kernel gradient) and fails when height and width
//! round differently under the stride. Here:
//!
//! * forward: images are processed in parallel (one task per image); each image's output rows
//!   go in blocks of about 1 MiB of im2col values (`(rows, k·k·c_in)`, columns `(ky, kx, c)`,
//!   one contiguous copy per kernel row) in a scratch buffer reused across blocks, each block
//!   multiplied by the `(k·k·c_in, c_out)` weight matrix straight into the output rows (faer's
//!   matmul on slice views, on the task's own thread), then the bias and ReLU in place. With
//!   fewer images than threads (inference) the blocks are smaller and run in parallel, so
//!   im2col is spread over the pool as well (batch-1 PilotNet 4.8 → 3.4 ms). Blocks stay in L2
//!   for the matmul's packing; a strided input (the NCHW-permuted image batch) is first copied
//!   to contiguous NHWC once. The output is NHWC, so the next layer reads contiguous channel
//!   runs and the last layer's tokens are a plain reshape.
//! * backward: per image and block, one branch-free pass masks the output gradient by the ReLU
//!   and sums the bias gradient (it vectorises; the branchy form was a third of the first
//!   layer's backward); im2col is recomputed; the kernel gradient is accumulated in place,
//!   `dW += colsᵀ · dY`; the input gradient, only when the input needs one (never for the
//!   images), is `dY · Wᵀ` followed by a col2im pass into the image's slice. Per-image partial
//!   sums are added in image order, so results do not depend on the thread count.
//!
//! [`conv_relu_stack`] runs a chain of such layers (PilotNet's five) as a single graph node that
//! keeps the intermediate activations itself: measured 197 → 183 ms per PilotNet training step
//! (medians of three interleaved runs), since candle's backprop would otherwise allocate a
//! zeroed buffer and add into it for every intermediate activation's gradient.
//!
//! The op is one graph node: candle's backprop allocates and accumulates a gradient buffer per
//! node, so fusing bias and ReLU into the convolution also saves two full passes per layer.
//!
//! Both ops have CPU kernels only. Off the CPU (or on it inside
//! [`crate::ops::fallback::with_composite_ops`]) they run [`conv2d_nhwc_composite`]
//! and [`conv_relu_stack_composite`]: the same NHWC im2col + matmul from plain candle ops
//! (padding, one `index_select`, matmul, broadcast add, ReLU), differentiated by candle. Tested
//! against the kernels on the CPU; not measured on a GPU.
//!
//! # The code, by concern
//! * `geometry`: [`ConvGeometry`], output sizes, the NHWC dimensions and strides of an input.
//! * `im2col`: im2col and col2im through strides, packing a strided input to contiguous NHWC,
//!   the composite's gather indices.
//! * `kernels`: the forward and the backward on plain slices (no candle types but `Shape`).
//! * `op`: the `ssil-conv2d` custom op (storage in, kernels run, gradient tensors out), the
//!   [`Conv2d`] layer, [`conv2d_nhwc`] and [`conv2d_nhwc_composite`].
//! * `stack`: the `ssil-conv-stack` op with its kept activations and their return to
//!   [`crate::scratch`], [`conv_relu_stack`] and [`conv_relu_stack_composite`].

mod geometry;
mod im2col;
mod kernels;
mod op;
mod stack;

pub use geometry::ConvGeometry;
pub use op::{Conv2d, conv2d_nhwc, conv2d_nhwc_composite};
pub use stack::{conv_relu_stack, conv_relu_stack_composite};
