//! The crate's error type.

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
    #[error("invalid configuration: {0}")]
    Config(String),
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
