//! The crate's error type.

use std::fmt;

/// Everything that can go wrong while building or running a conditioning module.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed inside candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// An instruction index is not below the module's number of instructions.
    #[error("instruction index {index} out of range for {n_instructions} instructions")]
    InstructionOutOfRange {
        /// The offending index.
        index: usize,
        /// How many instructions the module knows.
        n_instructions: usize,
    },
    /// A tensor does not have the shape the module was built for.
    #[error("{what}: expected shape {expected}, got {got:?}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// The dimensions received.
        got: Vec<usize>,
    },
    /// A configuration that cannot be built.
    #[error("invalid configuration: {field} {reason}")]
    Config {
        /// The setting, as its field is named (`n_heads`, `key_values.m`).
        field: &'static str,
        /// The rule it breaks, with the value it has.
        reason: ConfigReason,
    },
}

/// Why a setting is rejected: the rule it breaks, with the value it has.
#[derive(Debug, Clone, PartialEq, Eq)]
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
}

impl fmt::Display for ConfigReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooSmall { value, min } => write!(f, "must be at least {min}, got {value}"),
            Self::NotMultiple { value, of, of_value } => {
                write!(f, "must be a multiple of {of} ({of_value}), got {value}")
            }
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
