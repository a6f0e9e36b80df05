//! The crate's error type.

use std::fmt;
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
    #[error("invalid configuration: {field} {reason}")]
    Config {
        /// The setting, as its field is named (`batch_size`, `stage_channels`, `ema_decay`).
        field: &'static str,
        /// The rule it breaks, with the value it has.
        reason: ConfigReason,
    },
    /// A named tensor the network, optimizer or moving average needs is absent.
    #[error("missing {what} {name}")]
    MissingTensor {
        /// What kind of tensor (`parameter`, `optimizer state`, `EMA variable`).
        what: &'static str,
        /// Its name.
        name: String,
    },
    /// A named tensor that matches no variable of the network.
    #[error("unknown {what} {name}")]
    UnknownTensor {
        /// What kind of tensor (`parameter`).
        what: &'static str,
        /// Its name.
        name: String,
    },
    /// A named tensor whose shape differs from its variable's.
    #[error("{what} {name}: shape {got:?}, expected {expected:?}")]
    TensorShape {
        /// What kind of tensor (`parameter`).
        what: &'static str,
        /// Its name.
        name: String,
        /// The variable's dimensions.
        expected: Vec<usize>,
        /// The tensor's dimensions.
        got: Vec<usize>,
    },
    /// A named tensor, stored flat, whose element count differs from its variable's.
    #[error("{what} {name}: {got} elements, expected {expected}")]
    TensorSize {
        /// What kind of tensor (`optimizer state`).
        what: &'static str,
        /// Its name.
        name: String,
        /// The variable's element count.
        expected: usize,
        /// The tensor's element count.
        got: usize,
    },
    /// A moving average updated from a store with a different number of variables.
    #[error("EMA of {held} variables updated from {given}")]
    EmaCount {
        /// Variables the average holds.
        held: usize,
        /// Variables of the store.
        given: usize,
    },
    /// A computation over samples given none.
    #[error("{what} on an empty set")]
    EmptySet {
        /// The computation (`evaluation`).
        what: &'static str,
    },
    /// A training set too small for one batch (with `drop_last`, fewer samples than a batch).
    #[error("{samples} training samples give no batch of {batch_size}")]
    NoBatch {
        /// Training samples.
        samples: usize,
        /// The batch size.
        batch_size: usize,
    },
    /// A value of the training state (restored from a checkpoint) that does not parse.
    #[error("corrupt training state: {field} = {value:?}")]
    CorruptState {
        /// The state's field (`epoch_rng_pos`).
        field: &'static str,
        /// The value found.
        value: String,
    },
    /// A configuration or training state that cannot be written as JSON (checkpoint metadata).
    #[error("JSON serialisation: {0}")]
    Json(#[source] serde_json::Error),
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

/// Why a setting is rejected: the rule it breaks, with the value it has.
#[derive(Debug, Clone, PartialEq)]
pub enum ConfigReason {
    /// A count below its minimum.
    TooSmall {
        /// The value.
        value: usize,
        /// The smallest accepted value.
        min: usize,
    },
    /// A size that is not a multiple of another setting.
    NotMultiple {
        /// The value.
        value: usize,
        /// The other setting's field.
        of: &'static str,
        /// The other setting's value.
        of_value: usize,
    },
    /// A number outside an interval.
    OutOfRange {
        /// The value.
        value: f64,
        /// The accepted interval in interval notation, e.g. `(0, 1)`.
        range: &'static str,
    },
    /// A list that must not be empty.
    Empty,
    /// A list whose length differs from another setting's.
    LengthMismatch {
        /// Its length.
        len: usize,
        /// The other setting's field.
        of: &'static str,
        /// The other setting's length.
        of_len: usize,
    },
    /// An entry of a list of counts below its minimum.
    EntryTooSmall {
        /// 0-based index of the entry.
        index: usize,
        /// Its value.
        value: usize,
        /// The smallest accepted value.
        min: usize,
    },
    /// Name prefixes that select no variable.
    NoMatch {
        /// The prefixes.
        prefixes: Vec<String>,
    },
    /// A stage's feature map that the anchor grid does not divide.
    AnchorMismatch {
        /// 0-based index of the stage.
        stage: usize,
        /// The stage's feature map, `(height, width)`.
        feature_map: (usize, usize),
        /// The anchors, `(height, width)`.
        anchors: (usize, usize),
    },
    /// A convolution whose kernel does not fit its input.
    KernelTooLarge {
        /// 0-based index of the convolution.
        index: usize,
        /// Its (square) kernel size.
        kernel: usize,
        /// Its input, `(height, width)`.
        input: (usize, usize),
    },
}

impl fmt::Display for ConfigReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooSmall { value, min } => write!(f, "must be at least {min}, got {value}"),
            Self::NotMultiple { value, of, of_value } => {
                write!(f, "must be a multiple of {of} ({of_value}), got {value}")
            }
            Self::OutOfRange { value, range } => write!(f, "must be in {range}, got {value}"),
            Self::Empty => write!(f, "must not be empty"),
            Self::LengthMismatch { len, of, of_len } => {
                write!(f, "must have as many entries as {of} ({of_len}), got {len}")
            }
            Self::EntryTooSmall { index, value, min } => {
                write!(f, "must be at least {min} in every entry, got {value} at {index}")
            }
            Self::NoMatch { prefixes } => write!(f, "must match at least one variable, got {prefixes:?}"),
            Self::AnchorMismatch {
                stage,
                feature_map: (h, w),
                anchors: (ah, aw),
            } => write!(
                f,
                "must divide every feature map: stage {stage} is {h}×{w}, the anchors {ah}×{aw}"
            ),
            Self::KernelTooLarge {
                index,
                kernel,
                input: (h, w),
            } => write!(
                f,
                "must fit their inputs: conv {index} ({kernel}×{kernel}) does not fit a {h}×{w} input"
            ),
        }
    }
}

impl Error {
    /// An [`Error::Config`] for `field`.
    pub(crate) fn config(field: &'static str, reason: ConfigReason) -> Self {
        Self::Config { field, reason }
    }
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
