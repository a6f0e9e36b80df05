//! Camera frames extracted from a recording once (`images.u8` + `frames.json`), and the
//! [`SampleSource`] the networks train on.
//!
//! `images.u8` holds the frames' RGB pixels back to back, row-major, 3 bytes per pixel;
//! `frames.json` the size and, per frame, the time, instruction and recorded steering. Pixels
//! become network inputs through [`normalise_into`], the one definition used for training,
//! open-loop evaluation and closed-loop driving alike.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use dataset::{DrivingDataset as _, Instruction};
use dataset_mcap::{McapDataset, ReaderConfig, Reference};
use driving_net::{ImageShape, Labels, SampleSource};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::fsio::{progress_bar, read_text, write_atomic};

/// One frame's recorded values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// Frame time, ns.
    pub t_ns: i64,
    /// Instruction index (follow 0, left 1, right 2, straight 3).
    pub instruction: usize,
    /// The expert's steering-wheel command (SIL's label), rad, positive = right.
    pub expert_sw_rad: Option<f64>,
    /// The measured steering-wheel angle (after the actuator), rad.
    pub measured_sw_rad: Option<f64>,
    /// Speed, m/s.
    pub speed_mps: Option<f64>,
}

/// `frames.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameIndex {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// One entry per frame, in recording order.
    pub frames: Vec<FrameMeta>,
}

/// What the frames stage reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameIndexSummary {
    /// Frames.
    pub frames: usize,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
}

impl FrameIndexSummary {
    /// The summary of `index`.
    #[must_use]
    pub fn of(index: &FrameIndex) -> Self {
        Self {
            frames: index.frames.len(),
            width: index.width,
            height: index.height,
        }
    }
}

/// The frames of one recording in memory.
#[derive(Debug, Clone)]
pub struct FrameTable {
    /// Size and per-frame values.
    pub index: FrameIndex,
    /// `frames × height × width × 3` bytes.
    pub pixels: Vec<u8>,
}

impl FrameTable {
    /// Bytes of one image.
    #[must_use]
    pub fn image_bytes(&self) -> usize {
        self.index.width as usize * self.index.height as usize * 3
    }

    /// Frame `i`'s pixels.
    #[must_use]
    pub fn image(&self, i: usize) -> &[u8] {
        let n = self.image_bytes();
        &self.pixels[i * n..(i + 1) * n]
    }

    /// Reads `images.u8` and `frames.json` from `dir`.
    ///
    /// # Errors
    /// When a file is missing, malformed or the sizes disagree (the error names the file).
    pub fn load(dir: &Path) -> anyhow::Result<Self> {
        let meta = dir.join("frames.json");
        let index: FrameIndex = serde_json::from_str(&read_text(&meta)?)
            .with_context(|| format!("{}: malformed", meta.display()))?;
        let img = dir.join("images.u8");
        let pixels = std::fs::read(&img).with_context(|| format!("{}: cannot read", img.display()))?;
        let t = Self { index, pixels };
        if t.pixels.len() != t.index.frames.len() * t.image_bytes() {
            bail!(
                "{}: {} bytes, expected {} frames of {}×{}×3",
                img.display(),
                t.pixels.len(),
                t.index.frames.len(),
                t.index.width,
                t.index.height
            );
        }
        Ok(t)
    }
}

/// Extracts the camera frames of the one scene in `bag` into `dir`; `reference` is the stream
/// that defines the frames (the LiDAR for training drives, so frame `i` is odometry pose `i`;
/// the camera for camera-only drives). Returns the two files written.
///
/// # Errors
/// When the bag cannot be read, or a frame lacks its image or instruction (naming the frame).
pub fn extract(bag: &Path, reference: Reference, dir: &Path) -> anyhow::Result<(FrameIndex, Vec<PathBuf>)> {
    let mut config = ReaderConfig::ssil();
    config.reference = reference;
    if reference != Reference::Lidar {
        config.topics.lidar = None;
    }
    let ds = McapDataset::open(bag, config)?;
    let n = ds.scenes().first().map_or(0, |s| s.frames);
    let bar = progress_bar(n, "frames", format!("frames {}", bag.display()));
    let (mut width, mut height) = (0, 0);
    let mut pixels = Vec::new();
    let mut frames = Vec::with_capacity(n);
    for i in 0..n {
        let frame = ds
            .frame(0, i)
            .map_err(|e| anyhow::anyhow!("{}: frame {i}: {e}", bag.display()))?;
        let cam = frame
            .camera
            .as_ref()
            .with_context(|| format!("{}: frame {i} has no camera image", bag.display()))?;
        if i == 0 {
            (width, height) = cam.image.dimensions();
        } else if cam.image.dimensions() != (width, height) {
            bail!(
                "{}: frame {i} is {:?}, frame 0 was {width}×{height}",
                bag.display(),
                cam.image.dimensions()
            );
        }
        pixels.extend_from_slice(cam.image.as_raw());
        let instruction = frame
            .instruction
            .with_context(|| format!("{}: frame {i} has no instruction", bag.display()))?;
        let expert = ds.expert_label(0, i)?;
        frames.push(FrameMeta {
            t_ns: frame.timestamp.0,
            instruction: instruction.index(),
            expert_sw_rad: expert.map(|e| e.steering_wheel_angle_rad),
            measured_sw_rad: frame.steering_wheel_angle_rad,
            speed_mps: frame.speed_mps,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    let index = FrameIndex {
        width,
        height,
        frames,
    };
    let img = dir.join("images.u8");
    let meta = dir.join("frames.json");
    write_atomic(&img, &pixels)?;
    write_atomic(&meta, serde_json::to_string(&index)?.as_bytes())?;
    Ok((index, vec![img, meta]))
}

/// RGB bytes (`height × width × 3`, row-major) → channel-major network input in [-1, 1].
pub fn normalise_into(rgb: &[u8], dst: &mut [f32]) {
    let plane = rgb.len() / 3;
    for (p, px) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            dst[c * plane + p] = f32::from(px[c]) / 127.5 - 1.0;
        }
    }
}

/// An image resized to the network's input when its size differs.
#[must_use]
pub fn fit_to(image: RgbImage, shape: ImageShape) -> RgbImage {
    let (w, h) = (shape.width as u32, shape.height as u32);
    if image.dimensions() == (w, h) {
        image
    } else {
        image::imageops::resize(&image, w, h, image::imageops::FilterType::Triangle)
    }
}

/// Training or evaluation samples: pixels at the network's input size and their labels.
#[derive(Debug, Clone)]
pub struct ByteSamples {
    shape: ImageShape,
    pixels: Vec<u8>,
    labels: Vec<Labels>,
}

impl ByteSamples {
    /// No samples yet, images of `shape` (3 channels).
    #[must_use]
    pub fn new(shape: ImageShape) -> Self {
        Self {
            shape,
            pixels: Vec::new(),
            labels: Vec::new(),
        }
    }

    /// Appends frame `i` of `table` (resized when needed) with `labels`.
    ///
    /// # Errors
    /// When the table's image cannot form an image buffer.
    pub fn push(&mut self, table: &FrameTable, i: usize, labels: Labels) -> anyhow::Result<()> {
        let (w, h) = (table.index.width, table.index.height);
        if (w as usize, h as usize) == (self.shape.width, self.shape.height) {
            self.pixels.extend_from_slice(table.image(i));
        } else {
            let img = RgbImage::from_raw(w, h, table.image(i).to_vec()).context("image size")?;
            self.pixels.extend_from_slice(fit_to(img, self.shape).as_raw());
        }
        self.labels.push(labels);
        Ok(())
    }

    /// The labels, in order.
    #[must_use]
    pub fn labels(&self) -> &[Labels] {
        &self.labels
    }

    /// Divides every target by `scale`.
    pub fn scale_targets(&mut self, scale: f32) {
        for l in &mut self.labels {
            l.target /= scale;
        }
    }
}

impl SampleSource for ByteSamples {
    fn len(&self) -> usize {
        self.labels.len()
    }

    fn image_shape(&self) -> ImageShape {
        self.shape
    }

    fn read(&self, index: usize, image: &mut [f32]) -> driving_net::Result<Labels> {
        let n = self.shape.height * self.shape.width * 3;
        let labels = self
            .labels
            .get(index)
            .copied()
            .ok_or(driving_net::Error::Sample {
                index,
                reason: "out of range".into(),
            })?;
        normalise_into(&self.pixels[index * n..(index + 1) * n], image);
        Ok(labels)
    }
}

/// The instruction of an index written by [`extract`].
#[must_use]
pub fn instruction_name(index: usize) -> &'static str {
    Instruction::from_index(index).map_or("?", Instruction::name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_is_channel_major_and_spans_minus_one_to_one() {
        // Two pixels: (0, 255, 51) and (255, 0, 102).
        let rgb = [0u8, 255, 51, 255, 0, 102];
        let mut out = [0f32; 6];
        normalise_into(&rgb, &mut out);
        let want = [-1.0, 1.0, 1.0, -1.0, 51.0 / 127.5 - 1.0, 102.0 / 127.5 - 1.0];
        for (o, w) in out.iter().zip(want) {
            assert!((o - w).abs() < 1e-6, "{out:?}");
        }
    }

    #[test]
    fn samples_resize_to_the_network_input_and_keep_labels() {
        let table = FrameTable {
            index: FrameIndex {
                width: 8,
                height: 4,
                frames: vec![],
            },
            pixels: vec![200u8; 8 * 4 * 3],
        };
        let mut s = ByteSamples::new(ImageShape::new(3, 2, 4));
        let l = Labels {
            instruction: 2,
            target: 0.5,
            weight: 1.0,
        };
        s.push(&table, 0, l).expect("push");
        s.scale_targets(0.25);
        let mut img = vec![0f32; 3 * 2 * 4];
        let got = s.read(0, &mut img).expect("read");
        assert_eq!(got.instruction, 2);
        assert!((got.target - 2.0).abs() < 1e-6);
        assert!(
            img.iter().all(|v| (v - (200.0 / 127.5 - 1.0)).abs() < 1e-5),
            "uniform image stays uniform"
        );
    }
}
