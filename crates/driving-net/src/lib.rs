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
//! * Speed: convolutions run through an im2col + gemm custom op with its own backward
//!   ([`conv`]); layer norm, softmax and bias + ReLU are fused custom ops from `cross-attention`.
//!
//! Images are `(batch, channels, height, width)` f32, normalised by the caller; instructions are
//! plain indices in `dataset::Instruction::index` order (follow 0, left 1, right 2, straight 3),
//! so this crate does not depend on `dataset`.
//!
//! # What this crate does not do
//! It knows no LiDAR, no dataset files and no image formats: samples come through the
//! [`SampleSource`] trait as ready-made pixels and labels, and the only file format is
//! safetensors. It has no pretrained weights (the TransFuser streams are trained from scratch,
//! without batch norm). Its custom ops have CPU kernels only; the `cuda` feature forwards to
//! candle's but these ops would report "no CUDA implementation".

pub mod checkpoint;
pub mod conv;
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

pub use error::{Error, Result};
pub use image::ImageShape;
pub use model::Model;
pub use net::{BackboneConfig, ConditioningConfig, DrivingNet, NetConfig, Readout};
pub use optim::{AdamW, AdamWConfig};
pub use params::ParamStore;
pub use pilotnet::{ConvSpec, PilotNet, PilotNetConfig};
pub use sample::{Batch, InMemorySamples, Labels, SampleSource, load_batch};
pub use schedule::LrSchedule;
pub use train::{EpochStats, Event, StepStats, TrainConfig, TrainReport, Trainer, evaluate_mse};
pub use transfuser::{LatentTransFuser, TransFuserConfig};

pub use cross_attention::KeyValueForm;
