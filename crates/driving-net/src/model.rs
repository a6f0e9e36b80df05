//! A network together with its parameters: construction from a seed, inference, save and load,
//! on the CPU or on a given candle device.

use std::path::Path;

use candle_core::{Device, Tensor};

use crate::checkpoint::{self, MODEL_KIND};
use crate::net::{DrivingNet, NetConfig};
use crate::params::ParamStore;
use crate::{Error, Result};

/// A driving network and the variables it was built from.
#[derive(Debug, Clone)]
pub struct Model {
    net: DrivingNet,
    params: ParamStore,
}

impl Model {
    /// Builds the network on the CPU with every variable initialised from `seed` (the same seed
    /// gives the same weights).
    ///
    /// # Errors
    /// When the configuration is inconsistent.
    pub fn new(config: &NetConfig, seed: u64) -> Result<Self> {
        Self::new_on(config, seed, &Device::Cpu)
    }

    /// [`Self::new`] with the variables on `device` (the same seed gives the same weights on
    /// every device). Off the CPU the custom ops run their composite fallbacks
    /// ([`crate::fallback`]).
    ///
    /// # Errors
    /// When the configuration is inconsistent or a tensor cannot be created on `device`.
    pub fn new_on(config: &NetConfig, seed: u64, device: &Device) -> Result<Self> {
        let params = ParamStore::new_on(seed, device);
        let net = DrivingNet::new(config, params.var_builder())?;
        Ok(Self { net, params })
    }

    /// The device the variables live on (and the network runs on).
    #[must_use]
    pub fn device(&self) -> &Device {
        self.params.device()
    }

    /// The network.
    #[must_use]
    pub fn net(&self) -> &DrivingNet {
        &self.net
    }

    /// The variables.
    #[must_use]
    pub fn params(&self) -> &ParamStore {
        &self.params
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &NetConfig {
        self.net.config()
    }

    /// The number of scalar parameters.
    ///
    /// # Errors
    /// When the parameter lock is poisoned.
    pub fn n_parameters(&self) -> Result<usize> {
        self.params.n_parameters()
    }

    /// Steering for a batch: `images` `(batch, channels, height, width)` f32 (on any device:
    /// they are copied to the model's), one instruction index per image → one value per image.
    ///
    /// # Errors
    /// On shapes that do not match the network or an instruction out of range.
    pub fn predict(&self, images: &Tensor, instructions: &[usize]) -> Result<Vec<f32>> {
        let images = images.to_device(self.device())?;
        let y = self.net.forward(&images, instructions)?;
        Ok(y.flatten_all()?.to_vec1::<f32>()?)
    }

    /// [`Self::predict`] on channel-major pixels: `images` holds `instructions.len()` images of
    /// `channels × height × width` values each.
    ///
    /// # Errors
    /// When the slice length does not match.
    pub fn predict_pixels(&self, images: &[f32], instructions: &[usize]) -> Result<Vec<f32>> {
        let shape = self.config().backbone.input();
        let b = instructions.len();
        if images.len() != b * shape.len() {
            return Err(Error::Shape {
                what: "pixels",
                expected: format!("{b} × {} values", shape.len()),
                got: vec![images.len()],
            });
        }
        let t = Tensor::from_slice(
            images,
            (b, shape.channels, shape.height, shape.width),
            self.device(),
        )?;
        self.predict(&t, instructions)
    }

    /// Writes the weights and the configuration to a safetensors file.
    ///
    /// # Errors
    /// On IO failure.
    pub fn save(&self, path: &Path) -> Result<()> {
        checkpoint::write_safetensors(
            path,
            &self.params.tensors()?,
            checkpoint::model_metadata(self.config())?,
        )
    }

    /// Rebuilds a model on the CPU from a file written by [`Self::save`] (the configuration
    /// comes from the file's metadata).
    ///
    /// # Errors
    /// On IO failure, a malformed file or weights that do not match the configuration.
    pub fn load(path: &Path) -> Result<Self> {
        Self::load_on(path, &Device::Cpu)
    }

    /// [`Self::load`] with the variables on `device` (a file written from any device loads
    /// onto any other).
    ///
    /// # Errors
    /// On IO failure, a malformed file, weights that do not match the configuration or a
    /// tensor that cannot be created on `device`.
    pub fn load_on(path: &Path, device: &Device) -> Result<Self> {
        let (tensors, metadata) = checkpoint::read_safetensors_on(path, device)?;
        if metadata.get(checkpoint::KIND_KEY).map(String::as_str) != Some(MODEL_KIND) {
            return Err(Error::Checkpoint {
                path: path.to_path_buf(),
                reason: "not a driving-net model file".into(),
            });
        }
        let config = checkpoint::net_config_of(path, &metadata)?;
        let model = Self::new_on(&config, 0, device)?;
        model.params.assign(&tensors).map_err(|e| Error::Checkpoint {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(model)
    }
}
