//! A network together with its parameters: construction from a seed, inference, save and load.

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
    /// Builds the network with every variable initialised from `seed` (the same seed gives the
    /// same weights).
    ///
    /// # Errors
    /// When the configuration is inconsistent.
    pub fn new(config: &NetConfig, seed: u64) -> Result<Self> {
        let params = ParamStore::new(seed);
        let net = DrivingNet::new(config, params.var_builder())?;
        Ok(Self { net, params })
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

    /// Steering for a batch: `images` `(batch, channels, height, width)` f32, one instruction
    /// index per image → one value per image.
    ///
    /// # Errors
    /// On shapes that do not match the network or an instruction out of range.
    pub fn predict(&self, images: &Tensor, instructions: &[usize]) -> Result<Vec<f32>> {
        let y = self.net.forward(images, instructions)?;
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
            &Device::Cpu,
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

    /// Rebuilds a model from a file written by [`Self::save`] (the configuration comes from the
    /// file's metadata).
    ///
    /// # Errors
    /// On IO failure, a malformed file or weights that do not match the configuration.
    pub fn load(path: &Path) -> Result<Self> {
        let (tensors, metadata) = checkpoint::read_safetensors(path)?;
        if metadata.get(checkpoint::KIND_KEY).map(String::as_str) != Some(MODEL_KIND) {
            return Err(Error::Checkpoint {
                path: path.to_path_buf(),
                reason: "not a driving-net model file".into(),
            });
        }
        let config = checkpoint::net_config_of(path, &metadata)?;
        let model = Self::new(&config, 0)?;
        model.params.assign(&tensors).map_err(|e| Error::Checkpoint {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        Ok(model)
    }
}
