//! The crate's error type.

use std::path::PathBuf;

/// Everything that can go wrong while building, running, training or saving a driving network.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed inside candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A conditioning module failed.
    #[error(transparent)]
    Conditioning(#[from] cross_attention::Error),
    /// A convolution could not be built or applied.
    #[error(transparent)]
    Kernel(#[from] tensor_kernels::Error),
    /// A configuration that cannot be built (sizes that do not divide, empty layers, …).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// An input of the wrong shape.
    #[error("{what}: expected {expected}, got {got:?}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// The dimensions received.
        got: Vec<usize>,
    },
    /// Reading or writing a checkpoint file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A checkpoint file is malformed or does not match the network.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A sample source delivered something unusable.
    #[error("sample {index}: {reason}")]
    Sample {
        /// The sample index.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// The parameter store's lock was poisoned by a panic elsewhere.
    #[error("parameter store lock poisoned")]
    Poisoned,
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
