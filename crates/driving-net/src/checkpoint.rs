//! safetensors files with a JSON metadata header, written atomically.
//!
//! A model file holds the network's variables under their `VarBuilder` names (f32, PyTorch
//! layouts: linear `(out, in)`, conv `(c_out, c_in, k, k)`) and its [`NetConfig`] as JSON under
//! the metadata key `ssil.net_config`; `safetensors.numpy.load_file` / `safetensors.torch.load_file`
//! read it as is.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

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

/// Why [`canonical_header`] cannot rewrite a header. The bytes are those `safetensors` has just
/// serialised, so each of these is a bug there or here, not bad input.
#[derive(Debug, thiserror::Error)]
enum HeaderError {
    /// Fewer than the 8 bytes of the header length.
    #[error("no header length")]
    NoLength,
    /// A header length that does not fit a `usize`.
    #[error("header length {0} does not fit a usize")]
    LengthOverflow(u64),
    /// A header length past the end of the bytes.
    #[error("header longer than the file")]
    Truncated,
    /// A header that is not JSON.
    #[error("header: {0}")]
    Json(#[from] serde_json::Error),
    /// A sorted header that no longer fits the space of the original.
    #[error("canonical header longer than the original")]
    Grew,
}

/// Rewrites the JSON header of serialised safetensors bytes with every object's keys sorted, so
/// the same tensors and metadata always give the same bytes (`safetensors` takes the metadata
/// as a `HashMap`, whose order changes from run to run; content hashes of checkpoints, which
/// the pipeline's stage cache relies on, need byte-identical files).
fn canonical_header(bytes: &mut [u8]) -> std::result::Result<(), HeaderError> {
    fn sorted(v: serde_json::Value) -> serde_json::Value {
        match v {
            serde_json::Value::Object(map) => {
                let mut entries: Vec<(String, serde_json::Value)> = map.into_iter().collect();
                entries.sort_by(|a, b| a.0.cmp(&b.0));
                serde_json::Value::Object(entries.into_iter().map(|(k, v)| (k, sorted(v))).collect())
            }
            other => other,
        }
    }
    let len_bytes: [u8; 8] = bytes
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .ok_or(HeaderError::NoLength)?;
    let len = u64::from_le_bytes(len_bytes);
    let n = usize::try_from(len).map_err(|_| HeaderError::LengthOverflow(len))?;
    let header = bytes.get(8..8 + n).ok_or(HeaderError::Truncated)?;
    let value: serde_json::Value = serde_json::from_slice(header)?;
    let mut canonical = serde_json::to_vec(&sorted(value))?;
    if canonical.len() > n {
        return Err(HeaderError::Grew);
    }
    canonical.resize(n, b' ');
    bytes[8..8 + n].copy_from_slice(&canonical);
    Ok(())
}

/// Writes `tensors` (on any device) and `metadata` to `path` atomically (through
/// [`atomic_file::write`]: a temporary file beside it, synced, then renamed), so a reader never
/// sees a half-written file and a crash keeps the old checkpoint or the whole new one.
///
/// # Errors
/// On IO failure or a tensor that cannot be serialised.
pub fn write_safetensors(
    path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    metadata: HashMap<String, String>,
) -> Result<()> {
    // Copied to the host here, where a failure is an error (safetensors' writer would copy
    // them itself, panicking on a failure).
    let contiguous = tensors
        .iter()
        .map(|(k, t)| Ok((k.clone(), t.to_device(&Device::Cpu)?.contiguous()?)))
        .collect::<Result<Vec<(String, Tensor)>>>()?;
    let mut bytes = safetensors::serialize(contiguous.iter().map(|(k, t)| (k.as_str(), t)), Some(metadata))
        .map_err(|e| bad(path, e.to_string()))?;
    canonical_header(&mut bytes).map_err(|e| bad(path, e.to_string()))?;
    atomic_file::write(path, &bytes).map_err(|e| {
        let (path, source) = e.into_parts();
        Error::Io { path, source }
    })
}

/// Reads every tensor (onto the CPU) and the metadata of a safetensors file.
///
/// # Errors
/// On IO failure or a malformed file.
pub fn read_safetensors(path: &Path) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    read_safetensors_on(path, &Device::Cpu)
}

/// [`read_safetensors`] with the tensors created on `device`.
///
/// # Errors
/// On IO failure, a malformed file or a tensor that cannot be created on `device`.
pub fn read_safetensors_on(
    path: &Path,
    device: &Device,
) -> Result<(HashMap<String, Tensor>, HashMap<String, String>)> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(path, e.to_string()))?;
    let metadata = meta.metadata().clone().unwrap_or_default();
    let tensors =
        candle_core::safetensors::load_buffer(&bytes, device).map_err(|e| bad(path, e.to_string()))?;
    Ok((tensors, metadata))
}

/// The metadata of a model file for `config`.
///
/// # Errors
/// When the configuration cannot be serialised.
pub fn model_metadata(config: &NetConfig) -> Result<HashMap<String, String>> {
    let json = serde_json::to_string(config).map_err(Error::Json)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_header_that_cannot_be_sorted_is_a_typed_error() {
        assert!(matches!(
            canonical_header(&mut [0u8; 4]),
            Err(HeaderError::NoLength)
        ));
        let mut long = 100u64.to_le_bytes().to_vec();
        long.extend_from_slice(b"{}");
        assert!(matches!(canonical_header(&mut long), Err(HeaderError::Truncated)));
        let mut not_json = 2u64.to_le_bytes().to_vec();
        not_json.extend_from_slice(b"{,");
        assert!(matches!(
            canonical_header(&mut not_json),
            Err(HeaderError::Json(_))
        ));
        let mut padded = 9u64.to_le_bytes().to_vec();
        padded.extend_from_slice(br#"{"b":1}  "#);
        canonical_header(&mut padded).expect("sorted");
    }

    #[test]
    fn the_same_tensors_and_metadata_always_give_the_same_bytes() {
        let dir = std::env::temp_dir().join(format!("driving-net-ckpt-{}", std::process::id()));
        let tensors: BTreeMap<String, Tensor> = (0..5)
            .map(|i| {
                let t = Tensor::from_vec(vec![i as f32; 6], (2, 3), &Device::Cpu).expect("tensor");
                (format!("layer{i}.weight"), t)
            })
            .collect();
        let mut files = Vec::new();
        for run in 0..4 {
            // A fresh HashMap each time: its iteration order differs between instances.
            let metadata: HashMap<String, String> = (0..12)
                .map(|k| (format!("key{k}"), format!("value {k}")))
                .collect();
            let p = dir.join(format!("{run}.safetensors"));
            write_safetensors(&p, &tensors, metadata).expect("write");
            files.push(std::fs::read(&p).expect("read"));
        }
        assert!(
            files.windows(2).all(|w| w[0] == w[1]),
            "bytes differ between writes"
        );
        let (back, meta) = read_safetensors(&dir.join("0.safetensors")).expect("read back");
        assert_eq!(back.len(), 5);
        assert_eq!(meta.get("key7").map(String::as_str), Some("value 7"));
        let mut names: Vec<String> = std::fs::read_dir(&dir)
            .expect("list")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            ["0.safetensors", "1.safetensors", "2.safetensors", "3.safetensors"],
            "no temporary file is left"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_checkpoint_that_cannot_be_written_names_its_path() {
        let dir = std::env::temp_dir().join(format!("driving-net-ckpt-err-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("mkdir");
        let plain = dir.join("plain");
        std::fs::write(&plain, b"not a folder").expect("write");
        let path = plain.join("last.safetensors");
        let tensors = BTreeMap::from([(
            "w".to_owned(),
            Tensor::zeros((2, 2), candle_core::DType::F32, &Device::Cpu).expect("tensor"),
        )]);
        match write_safetensors(&path, &tensors, HashMap::new()) {
            Err(e @ Error::Io { .. }) => {
                assert!(e.to_string().starts_with(&path.display().to_string()), "{e}");
            }
            other => panic!("{other:?}"),
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
