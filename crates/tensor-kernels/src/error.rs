//! The crate's error type (the convolution's; the custom ops themselves return candle's).

use crate::conv::ConvGeometry;

/// Everything that can go wrong while building or applying a convolution.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed inside candle.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A tensor does not have the shape the op needs.
    #[error("{what}: expected {expected}, got {got:?}")]
    Shape {
        /// Which input.
        what: &'static str,
        /// The expected shape, in words.
        expected: String,
        /// The dimensions received.
        got: Vec<usize>,
    },
    /// A convolution layer with no channels or an empty kernel or stride.
    #[error("invalid configuration: convolution {c_in}→{c_out} with {geometry:?}")]
    EmptyLayer {
        /// Input channels.
        c_in: usize,
        /// Output channels.
        c_out: usize,
        /// The geometry asked for.
        geometry: ConvGeometry,
    },
    /// The kernel does not fit the (padded) input.
    #[error(
        "invalid configuration: convolution: kernel {kernel} does not fit a {h}×{w} input with padding {padding}"
    )]
    KernelDoesNotFit {
        /// Kernel size.
        kernel: usize,
        /// Input height.
        h: usize,
        /// Input width.
        w: usize,
        /// Zero padding.
        padding: usize,
    },
    /// An im2col position of the composite convolution does not fit a `u32` index.
    #[error("invalid configuration: convolution: input position {at} does not fit a u32 index")]
    IndexOverflow {
        /// The position in the padded, flattened map.
        at: usize,
    },
    /// A layer of a convolution stack does not take the channels the layer below gives.
    #[error(
        "invalid configuration: convolution stack: layer {layer} takes {c_in} channels, layer {below} gives {c_out_below}"
    )]
    ChannelsDoNotChain {
        /// The layer's index.
        layer: usize,
        /// Its input channels.
        c_in: usize,
        /// The index of the layer below.
        below: usize,
        /// The output channels of the layer below.
        c_out_below: usize,
    },
    /// A convolution stack without a layer.
    #[error("invalid configuration: convolution stack: no layer")]
    EmptyStack,
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;
