//! safetensors files with a JSON metadata header, written atomically.
//!
//! A model file holds the network's variables under their `VarBuilder` names (f32, PyTorch
//! layouts: linear `(out, in)`, conv `(c_out, c_in, k, k)`) and its [`NetConfig`] as JSON under
//! the metadata key `ssil.net_config`; `safetensors.numpy.load_file` / `safetensors.torch.load_file`
//! read it as is.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use crate::net::NetConfig;
use crate::{Error, Result};

/// Metadata key of the network configuration (JSON).
pub const NET_CONFIG_KEY: &str = "ssil.net_config";
/// Metadata key naming what a file holds.
pub const KIND_KEY: &str = "ssil.kind";
/// [`KIND_KEY`] value of a model file.
pub const MODEL_KIND: &str = "driving-net/model";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Writes `tensors` and `metadata` to `path` through a temporary file and a rename, so a
/// reader never sees a half-written file.
///
/// # Errors
/// On IO failure or a tensor that cannot be serialised.
pub fn write_safetensors(
    path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    metadata: HashMap<String, String>,
) -> Result<()> {
    let contiguous = tensors
        .iter()
        .map(|(k, t)| Ok((k.clone(), t.contiguous()?)))
        .collect::<Result<Vec<(String, Tensor)>>>()?;
    let bytes = safetensors::serialize(contiguous.iter().map(|(k, t)| (k.as_str(), t)), Some(metadata))
        .map_err(|e| bad(path, e.to_string()))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
    }
    let mut tmp = PathBuf::from(path);
    tmp.as_mut_os_string().push(".tmp");
    std::fs::write(&tmp, &bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))?;
    Ok(())
}

/// Reads every tensor (onto the CPU) and the metadata of a safetensors file.
///
/// # Errors
/// On IO failure or a malformed file.
pub fn read_safetensors(path: &Path) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(path, e.to_string()))?;
    let metadata = meta.metadata().clone().unwrap_or_default();
    let tensors =
        candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| bad(path, e.to_string()))?;
    Ok((tensors, metadata))
}

/// The metadata of a model file for `config`.
///
/// # Errors
/// When the configuration cannot be serialised.
pub fn model_metadata(config: &NetConfig) -> Result<HashMap<String, String>> {
    let json = serde_json::to_string(config).map_err(|e| Error::Config(e.to_string()))?;
    Ok(HashMap::from([
        ("format".to_string(), "pt".to_string()),
        (KIND_KEY.to_string(), MODEL_KIND.to_string()),
        (NET_CONFIG_KEY.to_string(), json),
    ]))
}

/// Parses the network configuration stored in a file's metadata.
///
/// # Errors
/// When the key is missing or not a valid configuration.
pub fn net_config_of(path: &Path, metadata: &HashMap<String, String>) -> Result<NetConfig> {
    let json = metadata
        .get(NET_CONFIG_KEY)
        .ok_or_else(|| bad(path, format!("no {NET_CONFIG_KEY} in the metadata")))?;
    serde_json::from_str(json).map_err(|e| bad(path, format!("{NET_CONFIG_KEY}: {e}")))
}
