//! Custom candle ops with their own CPU kernels and backward passes, and their device-generic
//! fallbacks.
//!
//! Each op runs one pass per tensor, in parallel over fixed row blocks (so results do not depend
//! on the thread count), for `f32` and `f64`. Only CPU kernels are written: on any other device
//! (CUDA, Metal), or on the CPU inside [`fallback::with_composite_ops`], every public function
//! here runs instead the function of the same name in [`fallback`], composed from plain candle
//! tensor ops with candle's own backward (dispatch rule: [`fallback::use_fused`]).

mod attention;
mod bias_act;
mod block;
mod dense;
pub mod fallback;
pub mod kernel;
mod layer_norm;
mod softmax;

pub use attention::multi_head_attention;
pub use bias_act::{bias_act, bias_act_backward};
pub use block::transformer_block;
pub use dense::dense;
pub use kernel::{Real, column_sums};
pub use layer_norm::layer_norm;
pub use softmax::softmax_last_dim;
