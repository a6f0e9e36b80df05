//! The SSIL driving networks on candle: `f(image, instruction) → steering`.
//!
//! * Backbones: [`PilotNet`] (Bojarski et al. 2016; five convolutions) and
//!   [`LatentTransFuser`] (Chitta et al. 2022: image CNN + a CNN stream fed a fixed 2-channel
//!   positional encoding in place of the LiDAR BEV, transformer fusion after every stage).
//!   Each has a CPU-sized preset and a `paper` preset ([`PilotNetConfig`], [`TransFuserConfig`]).
//! * Conditioning from the `cross-attention` crate: CIL module selection, CIL++ self-attention,
//!   SSIL's CACA ([`ConditioningConfig`]).
//! * The steering head: MLP 256-128-64-1 (the selection branches are heads of that shape).
//! * [`Model`]: the network with its seeded parameters, batch inference, safetensors save/load
//!   that Python's `safetensors` reads (PyTorch layouts, config JSON in the metadata).
//! * [`Trainer`]: AdamW, learning-rate schedules, seeded shuffling, per-sample loss weights,
//!   validation every epoch, the best checkpoint kept, exact resume after interruption; progress
//!   as [`Event`]s through a callback (the library never prints).
//! * Speed: convolutions run through an im2col + gemm custom op with its own backward, and
//!   PilotNet's five as one fused stack op ([`tensor_kernels::conv`]); dense layers, layer norm,
//!   softmax and the transformer blocks are fused custom ops of `tensor-kernels` too.
//! * Devices: [`Model::new_on`], [`Model::load_on`], [`Trainer::new_on`] and
//!   [`Trainer::resume_on`] put the network (and training) on a given `candle_core::Device`;
//!   the plain constructors keep the CPU.
//!
//! Images are `(batch, channels, height, width)` f32, normalised by the caller; instructions are
//! plain indices in `dataset::Instruction::index` order (follow 0, left 1, right 2, straight 3),
//! so this crate does not depend on `dataset`.
//!
//! # What this crate does not do
//! It knows no LiDAR, no dataset files and no image formats: samples come through the
//! [`SampleSource`] trait as ready-made pixels and labels, and the only file format is
//! safetensors. It has no pretrained weights (the TransFuser streams are trained from scratch,
//! without batch norm). Its one kernel is the AdamW update: the convolutions, the dense layers
//! and the blocks run on `tensor-kernels`.
//!
//! # Other devices
//! The custom ops (the convolution and its fused stack, the ops of the blocks, the AdamW
//! update) have CPU kernels only. On any other device each falls back to a composite of plain
//! candle tensor ops computing the same thing — [`tensor_kernels::conv::conv2d_nhwc_composite`]
//! (padding, one `index_select` as im2col, one matmul),
//! [`tensor_kernels::conv::conv_relu_stack_composite`], the [`fallback`] functions of
//! `tensor-kernels` (softmax as `exp(z − max) / Σ`, layer norm from
//! mean and variance, never candle_nn's gradient-dropping ones), and AdamW in tensor ops with its
//! moments on the device — whose backward is candle's own and which candle's CUDA backend (the
//! `cuda` feature forwards to it) and Metal backend implement. The fallbacks are tested on the
//! CPU by forcing them ([`fallback::with_composite_ops`]): every op, and a PilotNet and a Latent
//! TransFuser with CACA, give the fused path's outputs and gradients. They have not been run or
//! measured on a GPU here: their speed and memory there are unknown.

pub mod checkpoint;
mod ema;
mod error;
mod image;
mod model;
mod net;
mod optim;
mod params;
mod pilotnet;
mod sample;
mod schedule;
mod train;
mod transfuser;

pub use ema::WeightAverage;
pub use error::{ConfigReason, Error, Result};
pub use image::ImageShape;
pub use model::Model;
pub use net::{BackboneConfig, ConditioningConfig, DrivingNet, NetConfig, Readout};
pub use optim::{AdamW, AdamWConfig};
pub use params::ParamStore;
pub use pilotnet::{ConvSpec, PilotNet, PilotNetConfig};
pub use sample::{Batch, InMemorySamples, Labels, SampleSource, load_batch, load_batch_on};
pub use schedule::LrSchedule;
pub use train::{EpochStats, Event, StepStats, TrainConfig, TrainReport, Trainer, evaluate_mse};
pub use transfuser::{LatentTransFuser, TransFuserConfig};

/// Where a model lives and trains (`Device::Cpu`, or a CUDA / Metal device when candle is built
/// with that feature); re-exported so that callers need no direct candle dependency.
pub use candle_core::Device;
pub use cross_attention::KeyValueForm;
pub use tensor_kernels::ops::fallback;
