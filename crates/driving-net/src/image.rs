//! The input image shape.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The shape of one input image, channel-major (`channels × height × width`, as PyTorch).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ImageShape {
    /// Channels (3 for RGB).
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
}

impl ImageShape {
    /// `channels × height × width`.
    #[must_use]
    pub const fn new(channels: usize, height: usize, width: usize) -> Self {
        Self {
            channels,
            height,
            width,
        }
    }

    /// Values per image.
    #[must_use]
    pub const fn len(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Whether an image has no values.
    #[must_use]
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks that `images` is `(batch, channels, height, width)` and returns the batch size.
    ///
    /// # Errors
    /// [`Error::Shape`] otherwise.
    pub fn check_batch(&self, images: &Tensor) -> Result<usize> {
        match *images.dims() {
            [b, c, h, w] if c == self.channels && h == self.height && w == self.width => Ok(b),
            _ => Err(Error::Shape {
                what: "images",
                expected: format!("(batch, {}, {}, {})", self.channels, self.height, self.width),
                got: images.dims().to_vec(),
            }),
        }
    }
}
