//! Where training samples come from: a trait any dataset adapter can implement, and an
//! in-memory implementation.

use candle_core::{Device, Tensor};
use rayon::prelude::*;

use crate::image::ImageShape;
use crate::{Error, Result};

/// The labels of one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Labels {
    /// Instruction index (follow 0, left 1, right 2, straight 3).
    pub instruction: usize,
    /// Target steering.
    pub target: f32,
    /// Loss weight (1 for a trusted label, less for a flagged one; ≥ 0).
    pub weight: f32,
}

/// A random-access source of samples. Implementations are `Sync`: batches are read in parallel.
pub trait SampleSource: Sync {
    /// Number of samples.
    fn len(&self) -> usize;

    /// Whether there is no sample.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The shape of every image.
    fn image_shape(&self) -> ImageShape;

    /// Writes sample `index`'s image (channel-major, `image_shape().len()` values, normalised as
    /// the network expects) into `image` and returns its labels.
    ///
    /// # Errors
    /// When the sample cannot be produced.
    fn read(&self, index: usize, image: &mut [f32]) -> Result<Labels>;

    /// Called by [`crate::Trainer::fit`] before every training epoch (also the one a resumed
    /// training continues), so a source can vary its augmentation by epoch deterministically:
    /// each sample is read once per epoch, whatever the threads' order. Does nothing by default.
    fn start_epoch(&self, _epoch: usize) {}
}

/// Samples held in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct InMemorySamples {
    shape: ImageShape,
    images: Vec<f32>,
    labels: Vec<Labels>,
}

impl InMemorySamples {
    /// An empty set of images of `shape`.
    #[must_use]
    pub fn new(shape: ImageShape) -> Self {
        Self {
            shape,
            images: Vec::new(),
            labels: Vec::new(),
        }
    }

    /// Appends one sample.
    ///
    /// # Errors
    /// [`Error::Sample`] when the image has the wrong length or the weight is negative or not
    /// finite.
    pub fn push(&mut self, image: &[f32], labels: Labels) -> Result<()> {
        let index = self.labels.len();
        if image.len() != self.shape.len() {
            return Err(Error::Sample {
                index,
                reason: format!("{} values, expected {}", image.len(), self.shape.len()),
            });
        }
        if !(labels.weight.is_finite() && labels.weight >= 0.0 && labels.target.is_finite()) {
            return Err(Error::Sample {
                index,
                reason: "weight must be finite and ≥ 0, target finite".into(),
            });
        }
        self.images.extend_from_slice(image);
        self.labels.push(labels);
        Ok(())
    }
}

impl SampleSource for InMemorySamples {
    fn len(&self) -> usize {
        self.labels.len()
    }

    fn image_shape(&self) -> ImageShape {
        self.shape
    }

    fn read(&self, index: usize, image: &mut [f32]) -> Result<Labels> {
        let n = self.shape.len();
        let labels = self.labels.get(index).copied().ok_or(Error::Sample {
            index,
            reason: "out of range".into(),
        })?;
        image.copy_from_slice(&self.images[index * n..(index + 1) * n]);
        Ok(labels)
    }
}

/// One batch, ready for the network.
#[derive(Debug, Clone)]
pub struct Batch {
    /// `(batch, channels, height, width)`.
    pub images: Tensor,
    /// One instruction index per image.
    pub instructions: Vec<usize>,
    /// `(batch, 1)` targets.
    pub targets: Tensor,
    /// One loss weight per image.
    pub weights: Vec<f32>,
}

/// Reads the samples `indices` of `source` (in parallel) into a [`Batch`] on the CPU.
///
/// # Errors
/// When a sample cannot be read.
pub fn load_batch(source: &dyn SampleSource, indices: &[usize]) -> Result<Batch> {
    load_batch_on(source, indices, &Device::Cpu)
}

/// [`load_batch`] with the batch's tensors on `device` (read on the host, then copied once).
///
/// # Errors
/// When a sample cannot be read or a tensor cannot be created on `device`.
pub fn load_batch_on(source: &dyn SampleSource, indices: &[usize], device: &Device) -> Result<Batch> {
    let shape = source.image_shape();
    let n = shape.len();
    let b = indices.len();
    let mut pixels = vec![0f32; b * n];
    let labels: Vec<Labels> = if n == 0 {
        indices
            .iter()
            .map(|&i| source.read(i, &mut []))
            .collect::<Result<_>>()?
    } else {
        pixels
            .par_chunks_mut(n)
            .zip(indices.par_iter())
            .map(|(img, &i)| source.read(i, img))
            .collect::<Result<_>>()?
    };
    let images = Tensor::from_vec(pixels, (b, shape.channels, shape.height, shape.width), device)?;
    let targets = Tensor::from_vec(
        labels.iter().map(|l| l.target).collect::<Vec<_>>(),
        (b, 1),
        device,
    )?;
    Ok(Batch {
        images,
        instructions: labels.iter().map(|l| l.instruction).collect(),
        targets,
        weights: labels.iter().map(|l| l.weight).collect(),
    })
}
