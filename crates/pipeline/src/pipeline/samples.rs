//! Camera frames extracted from a recording once (`images.u8` + `frames.json`), and the
//! [`SampleSource`] the networks train on.
//!
//! `images.u8` holds the frames' RGB pixels back to back, row-major, 3 bytes per pixel;
//! `frames.json` the size and, per frame, the time, instruction and recorded steering. Pixels
//! become network inputs through [`normalise_into`], the one definition used for training,
//! open-loop evaluation and closed-loop driving alike.

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use dataset::{DrivingDataset, Instruction};
use dataset_mcap::{McapDataset, ReaderConfig, Reference};
use driving_net::{ImageShape, Labels, SampleSource};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::simulate::{Drive, view_bags};
use super::stage::{Done, Runner, say};
use crate::fsio::{progress_bar, read_text, write_atomic};
use crate::simulate_cmd::{PerturbationFile, ViewsFile};

/// One frame's recorded values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameMeta {
    /// Index of the frame in its scene (the odometry's and the labels' frame number).
    pub index: usize,
    /// Frame time, ns.
    pub t_ns: i64,
    /// Instruction index (follow 0, left 1, right 2, straight 3).
    pub instruction: usize,
    /// SIL's label: the expert's steering-wheel command where the recording has one (our
    /// simulated drives), else the measured angle (real recordings), rad, positive = right.
    pub expert_sw_rad: Option<f64>,
    /// The measured steering-wheel angle (after the actuator), rad.
    pub measured_sw_rad: Option<f64>,
    /// Speed, m/s.
    pub speed_mps: Option<f64>,
    /// The steering command of this frame carried a perturbation pulse (recordings with
    /// recoveries; see `driving_sim::perturbation`): training leaves it out.
    #[serde(default)]
    pub perturbed: bool,
    /// An extra view rendered off the recorded pose of frame `index` (`[right_m,
    /// yaw_right_rad]`, positive = right, clockwise); its `expert_sw_rad` is the expert's
    /// command from the view's pose. `None`: the recorded camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub view: Option<[f64; 2]>,
}

/// `frames.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameIndex {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// One entry per usable frame, in recording order.
    pub frames: Vec<FrameMeta>,
    /// Frames left out, with the reason (no camera image, no instruction, unreadable).
    #[serde(default)]
    pub skipped: Vec<(usize, String)>,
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
    /// Frames left out (see `frames.json` for which and why).
    pub skipped: usize,
}

impl FrameIndexSummary {
    /// The summary of `index`.
    #[must_use]
    pub fn of(index: &FrameIndex) -> Self {
        Self {
            frames: index.frames.len(),
            width: index.width,
            height: index.height,
            skipped: index.skipped.len(),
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

    /// Several tables of the same image size as one (frame indices keep their scenes').
    ///
    /// # Errors
    /// When there is no table or the sizes differ.
    pub fn concat(tables: &[Self]) -> anyhow::Result<Self> {
        let first = tables.first().context("no frames")?;
        let mut out = Self {
            index: FrameIndex {
                width: first.index.width,
                height: first.index.height,
                frames: Vec::new(),
                skipped: Vec::new(),
            },
            pixels: Vec::new(),
        };
        for t in tables {
            if (t.index.width, t.index.height) != (out.index.width, out.index.height) {
                bail!("frames of different sizes");
            }
            out.index.frames.extend_from_slice(&t.index.frames);
            out.index.skipped.extend_from_slice(&t.index.skipped);
            out.pixels.extend_from_slice(&t.pixels);
        }
        Ok(out)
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

/// Opens one of our simulated bags with the stream that defines its frames: the LiDAR for
/// training drives (so frame `i` is odometry pose `i`), the camera for camera-only drives;
/// `config`: the topics (the project's own, or a user's `--mcap` choices).
///
/// # Errors
/// When the bag cannot be read.
pub fn open_bag(bag: &Path, reference: Reference, mut config: ReaderConfig) -> anyhow::Result<McapDataset> {
    config.reference = reference;
    if reference != Reference::Lidar {
        config.topics.lidar = None;
    }
    Ok(McapDataset::open(bag, config)?)
}

/// Extracts the camera frames of scene `scene` into `dir`, centre-cropped to the network's
/// aspect and resized to `shape`; `expert(i)` gives frame `i`'s expert label where the
/// recording has one (else the measured angle is SIL's label). A frame without a camera image
/// or an instruction, or one that cannot be read, is left out and listed with its reason.
/// Returns the index and the two files written.
///
/// # Errors
/// When no frame is usable or a file cannot be written.
pub fn extract(
    ds: &dyn DrivingDataset,
    scene: usize,
    expert: &dyn Fn(usize) -> anyhow::Result<Option<f64>>,
    perturbed: &[usize],
    shape: ImageShape,
    dir: &Path,
) -> anyhow::Result<(FrameIndex, Vec<PathBuf>)> {
    write_table(&read_frames(ds, scene, expert, perturbed, shape)?, dir)
}

/// Writes `images.u8` and `frames.json` of `table` into `dir`; returns the index and the files.
///
/// # Errors
/// When a file cannot be written.
pub fn write_table(table: &FrameTable, dir: &Path) -> anyhow::Result<(FrameIndex, Vec<PathBuf>)> {
    let img = dir.join("images.u8");
    let meta = dir.join("frames.json");
    write_atomic(&img, &table.pixels)?;
    write_atomic(&meta, serde_json::to_string(&table.index)?.as_bytes())?;
    Ok((table.index.clone(), vec![img, meta]))
}

/// The camera frames of scene `scene` in memory, as [`extract`] writes them.
///
/// # Errors
/// When no frame is usable.
pub fn read_frames(
    ds: &dyn DrivingDataset,
    scene: usize,
    expert: &dyn Fn(usize) -> anyhow::Result<Option<f64>>,
    perturbed: &[usize],
    shape: ImageShape,
) -> anyhow::Result<FrameTable> {
    let info = ds.scenes().get(scene).context("no such scene")?.clone();
    let n = info.frames;
    let bar = progress_bar(n, "frames", format!("frames {}", info.name));
    let mut pixels = Vec::new();
    let mut frames = Vec::with_capacity(n);
    let mut skipped = Vec::new();
    for i in 0..n {
        bar.inc(1);
        let frame = match ds.frame(scene, i) {
            Ok(f) => f,
            Err(e) => {
                tracing::warn!(scene = %info.name, frame = i, "left out: {e}");
                skipped.push((i, format!("unreadable: {e}")));
                continue;
            }
        };
        let (Some(cam), Some(instruction)) = (frame.camera.as_ref(), frame.instruction) else {
            let why = if frame.camera.is_none() {
                "no camera image"
            } else {
                "no instruction"
            };
            skipped.push((i, why.to_owned()));
            continue;
        };
        let img = fit_to(cam.image.clone(), shape);
        pixels.extend_from_slice(img.as_raw());
        frames.push(FrameMeta {
            index: i,
            t_ns: frame.timestamp.0,
            instruction: instruction.index(),
            expert_sw_rad: expert(i)?.or(frame.steering_wheel_angle_rad),
            measured_sw_rad: frame.steering_wheel_angle_rad,
            speed_mps: frame.speed_mps,
            perturbed: perturbed.binary_search(&i).is_ok(),
            view: None,
        });
    }
    bar.finish_and_clear();
    if frames.is_empty() {
        bail!("{}: no frame has a camera image and an instruction", info.name);
    }
    #[expect(
        clippy::cast_possible_truncation,
        reason = "a network's input size: a few hundred pixels each way"
    )]
    let index = FrameIndex {
        width: shape.width as u32,
        height: shape.height as u32,
        frames,
        skipped,
    };
    Ok(FrameTable { index, pixels })
}

/// The extra views of a drive (`views.json` and its bags) as frames: each keeps the index of
/// the recorded frame it was rendered from, its offset, the expert's command from its pose,
/// and that frame's perturbation flag.
///
/// # Errors
/// When a file cannot be read, is malformed, or disagrees with `views.json`.
pub fn read_views(views_json: &Path, perturbed: &[usize], shape: ImageShape) -> anyhow::Result<FrameTable> {
    let record: ViewsFile = serde_json::from_str(&read_text(views_json)?)
        .with_context(|| format!("{}: malformed", views_json.display()))?;
    if record.offsets.len() != record.bags.len() {
        bail!(
            "{}: {} bags but {} offset lists",
            views_json.display(),
            record.bags.len(),
            record.offsets.len()
        );
    }
    let mut tables = Vec::new();
    for (bag, offsets) in view_bags(views_json)?.iter().zip(&record.offsets) {
        let ds = open_bag(bag, Reference::Camera, ReaderConfig::ssil())?;
        let expert = |i| Ok(ds.expert_label(0, i)?.map(|e| e.steering_wheel_angle_rad));
        let mut t = read_frames(&ds, 0, &expert, &[], shape).with_context(|| bag.display().to_string())?;
        if offsets.len() != record.frames.len() || !t.index.skipped.is_empty() {
            bail!(
                "{}: {} frames ({} unusable), but {} lists {} views with {} offsets",
                bag.display(),
                t.index.frames.len(),
                t.index.skipped.len(),
                views_json.display(),
                record.frames.len(),
                offsets.len()
            );
        }
        for f in &mut t.index.frames {
            let n = f.index;
            f.index = record.frames[n];
            f.view = Some(offsets[n]);
            f.perturbed = perturbed.binary_search(&f.index).is_ok();
            f.measured_sw_rad = None;
        }
        tables.push(t);
    }
    FrameTable::concat(&tables)
}

/// The input size of every pipeline network (both CPU presets): 3 × 64 × 256.
pub const INPUT: ImageShape = ImageShape {
    channels: 3,
    height: 64,
    width: 256,
};

/// The frames stage of one of our simulated drives, SIL labels from its expert channel and
/// the perturbed frames from its perturbation record; `reference` as in [`open_bag`].
///
/// # Errors
/// When the bag or its perturbation record cannot be read or no frame is usable.
pub fn bag_frames_stage(
    runner: &Runner,
    scene: &str,
    drive: &Drive,
    reference: Reference,
) -> anyhow::Result<Done<FrameIndexSummary>> {
    let perturbation_hash = drive.perturbation.as_ref().map(|(_, h)| h);
    frames_stage(
        runner,
        scene,
        &(
            &drive.hash,
            perturbation_hash,
            format!("{reference:?}").to_lowercase(),
            drive.views.as_ref().map(|(_, h)| h),
        ),
        |dir| {
            let ds = open_bag(&drive.bag, reference, ReaderConfig::ssil())?;
            let expert = |i| Ok(ds.expert_label(0, i)?.map(|e| e.steering_wheel_angle_rad));
            let mut perturbed = match &drive.perturbation {
                Some((file, _)) => {
                    let record: PerturbationFile = serde_json::from_str(&read_text(file)?)
                        .with_context(|| format!("{}: malformed", file.display()))?;
                    record.perturbed_frames
                }
                None => Vec::new(),
            };
            perturbed.sort_unstable();
            let recorded = read_frames(&ds, 0, &expert, &perturbed, INPUT)?;
            let table = match &drive.views {
                Some((views, _)) => FrameTable::concat(&[recorded, read_views(views, &perturbed, INPUT)?])?,
                None => recorded,
            };
            write_table(&table, dir)
        },
    )
}

/// The frames stage `frames/<scene>`: `extract` writes the frames into the stage directory,
/// keyed by `input` (what identifies the source) and the input size.
///
/// # Errors
/// What `extract` returns.
pub fn frames_stage(
    runner: &Runner,
    scene: &str,
    input: &impl Serialize,
    extract: impl FnOnce(&Path) -> anyhow::Result<(FrameIndex, Vec<PathBuf>)>,
) -> anyhow::Result<Done<FrameIndexSummary>> {
    let name = format!("frames/{scene}");
    let d = runner.run(&name, &(input, INPUT), &[], |ctx| {
        let (index, files) = extract(&ctx.dir)?;
        Ok((FrameIndexSummary::of(&index), files))
    })?;
    let skipped = if d.summary.skipped > 0 {
        format!(", {} left out (see frames.json)", d.summary.skipped)
    } else {
        String::new()
    };
    say(
        &name,
        &d,
        &format!(
            "{} frames of {}×{}{skipped}",
            d.summary.frames, d.summary.width, d.summary.height
        ),
    );
    Ok(d)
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

/// An image at the network's input size: centre-cropped to its aspect ratio (the paper cuts
/// the top and bottom of its camera frames likewise), then resized. Unchanged when the size
/// already matches.
#[must_use]
pub fn fit_to(image: RgbImage, shape: ImageShape) -> RgbImage {
    #[expect(
        clippy::cast_possible_truncation,
        reason = "a network's input size: a few hundred pixels each way"
    )]
    let (w, h) = (shape.width as u32, shape.height as u32);
    if image.dimensions() == (w, h) {
        return image;
    }
    let (iw, ih) = image.dimensions();
    // Largest window of the target aspect inside the image (integer maths: w/h vs iw/ih).
    let (cw, ch) = if u64::from(iw) * u64::from(h) > u64::from(ih) * u64::from(w) {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "below `iw` (the branch's condition), a u32"
        )]
        let cw = (u64::from(ih) * u64::from(w) / u64::from(h)) as u32;
        (cw.max(1), ih)
    } else {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "at most `ih` (the branch's condition), a u32"
        )]
        let ch = (u64::from(iw) * u64::from(h) / u64::from(w)) as u32;
        (iw, ch.max(1))
    };
    let cropped = image::imageops::crop_imm(&image, (iw - cw) / 2, (ih - ch) / 2, cw, ch).to_image();
    image::imageops::resize(&cropped, w, h, image::imageops::FilterType::Triangle)
}

/// Training or evaluation samples: pixels at the network's input size and their labels.
#[derive(Debug)]
pub struct ByteSamples {
    shape: ImageShape,
    pixels: Vec<u8>,
    labels: Vec<Labels>,
    /// Photometric augmentation of every read, seeded (training sets only).
    augment: Option<u64>,
    /// The epoch being read ([`SampleSource::start_epoch`]).
    epoch: std::sync::atomic::AtomicUsize,
}

/// One image's photometric augmentation: brightness, contrast and per-channel gains, as the
/// weather and the camera's exposure change them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Photometric {
    /// Multiplies every channel: 0.55–1.45.
    pub brightness: f32,
    /// Stretches about mid-grey: 0.7–1.3.
    pub contrast: f32,
    /// Per-channel gain (colour cast): 0.85–1.15 each.
    pub gains: [f32; 3],
}

impl Photometric {
    /// The augmentation of sample `index` in `epoch` under `seed` (a counter-based hash, so
    /// the result does not depend on the order of reads).
    #[must_use]
    pub fn draw(seed: u64, index: usize, epoch: usize) -> Self {
        let mut state = seed
            ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (epoch as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
        let mut uniform = || {
            // splitmix64
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 40) as f32) / ((1u64 << 24) as f32)
        };
        let mut between = |lo: f32, hi: f32| lo + (hi - lo) * uniform();
        Self {
            brightness: between(0.55, 1.45),
            contrast: between(0.7, 1.3),
            gains: [between(0.85, 1.15), between(0.85, 1.15), between(0.85, 1.15)],
        }
    }

    /// Like [`normalise_into`], with this augmentation applied to the `[0, 1]` intensities
    /// (clamped) first.
    pub fn normalise_into(&self, rgb: &[u8], dst: &mut [f32]) {
        let plane = rgb.len() / 3;
        for (p, px) in rgb.chunks_exact(3).enumerate() {
            for c in 0..3 {
                let x = f32::from(px[c]) / 255.0;
                let y = ((x * self.brightness * self.gains[c] - 0.5) * self.contrast + 0.5).clamp(0.0, 1.0);
                dst[c * plane + p] = y * 2.0 - 1.0;
            }
        }
    }
}

impl ByteSamples {
    /// No samples yet, images of `shape` (3 channels).
    #[must_use]
    pub fn new(shape: ImageShape) -> Self {
        Self {
            shape,
            pixels: Vec::new(),
            labels: Vec::new(),
            augment: None,
            epoch: std::sync::atomic::AtomicUsize::new(0),
        }
    }

    /// Every read applies a [`Photometric`] augmentation drawn from `seed`, the sample and the
    /// epoch.
    #[must_use]
    pub fn with_augmentation(mut self, seed: u64) -> Self {
        self.augment = Some(seed);
        self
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
        let rgb = &self.pixels[index * n..(index + 1) * n];
        match self.augment {
            Some(seed) => {
                let epoch = self.epoch.load(std::sync::atomic::Ordering::Relaxed);
                Photometric::draw(seed, index, epoch).normalise_into(rgb, image);
            }
            None => normalise_into(rgb, image),
        }
        Ok(labels)
    }

    fn start_epoch(&self, epoch: usize) {
        self.epoch.store(epoch, std::sync::atomic::Ordering::Relaxed);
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
    fn photometric_augmentation_is_deterministic_varies_by_epoch_and_stays_in_range() {
        let a = Photometric::draw(7, 3, 0);
        assert_eq!(a, Photometric::draw(7, 3, 0));
        assert_ne!(a, Photometric::draw(7, 3, 1), "another epoch, another draw");
        assert_ne!(a, Photometric::draw(7, 4, 0), "another sample, another draw");
        for i in 0..200 {
            let p = Photometric::draw(1, i, i % 7);
            assert!((0.55..=1.45).contains(&p.brightness) && (0.7..=1.3).contains(&p.contrast));
            assert!(p.gains.iter().all(|g| (0.85..=1.15).contains(g)));
        }
        // The identity transform reproduces the plain normalisation; any other stays in [-1, 1].
        let rgb = [0u8, 64, 128, 191, 255, 10];
        let (mut plain, mut same, mut aug) = ([0f32; 6], [0f32; 6], [0f32; 6]);
        normalise_into(&rgb, &mut plain);
        let id = Photometric {
            brightness: 1.0,
            contrast: 1.0,
            gains: [1.0; 3],
        };
        id.normalise_into(&rgb, &mut same);
        for (x, y) in plain.iter().zip(&same) {
            assert!((x - y).abs() < 1e-6);
        }
        Photometric {
            brightness: 1.45,
            contrast: 1.3,
            gains: [1.15, 0.85, 1.0],
        }
        .normalise_into(&rgb, &mut aug);
        assert!(aug.iter().all(|v| (-1.0..=1.0).contains(v)));
        // Channel-major: [r0, r1, g0, g1, b0, b1]. Pixel 1's green (255 × 1.45 × 0.85)
        // saturates at white, pixel 0's red (0) stays black.
        assert!(
            (aug[3] - 1.0).abs() < 1e-6 && (aug[0] + 1.0).abs() < 1e-6,
            "{aug:?}"
        );
    }

    #[test]
    fn wide_images_are_centre_cropped_to_the_network_aspect_before_resizing() {
        // 16 × 8 image (2:1) for a 4:1 input of 8 × 2: rows 2..6 are kept. Mark the kept band
        // white and the cut rows black: the result must be all white.
        let img = RgbImage::from_fn(16, 8, |_, y| {
            if (2..6).contains(&y) {
                image::Rgb([255; 3])
            } else {
                image::Rgb([0; 3])
            }
        });
        let out = fit_to(img, ImageShape::new(3, 2, 8));
        assert_eq!(out.dimensions(), (8, 2));
        assert!(out.pixels().all(|p| p.0 == [255; 3]), "{:?}", out.as_raw());
        // A tall image keeps its middle columns.
        let img = RgbImage::from_fn(8, 8, |x, _| {
            if (2..6).contains(&x) {
                image::Rgb([255; 3])
            } else {
                image::Rgb([0; 3])
            }
        });
        let out = fit_to(img, ImageShape::new(3, 4, 2));
        assert!(out.pixels().all(|p| p.0 == [255; 3]), "{:?}", out.as_raw());
    }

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
                skipped: vec![],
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
