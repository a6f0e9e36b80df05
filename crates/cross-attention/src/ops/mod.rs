//! Custom candle ops with their own CPU kernels and backward passes.
//!
//! Each op runs one pass per tensor, in parallel over fixed row blocks (so results do not depend
//! on the thread count), for `f32` and `f64`. Only the CPU kernels are written: on another device
//! these ops return candle's "no implementation" error.

mod attention;
mod bias_act;
mod block;
mod dense;
mod kernel;
mod layer_norm;
mod softmax;

pub use attention::multi_head_attention;
pub use bias_act::{bias_act, bias_act_backward};
pub use block::transformer_block;
pub use dense::dense;
pub use kernel::{Real, column_sums};
pub use layer_norm::layer_norm;
pub use softmax::softmax_last_dim;
