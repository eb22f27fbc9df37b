//! Reading safetensors files into f32: dtype conversion (f32, f16, bf16), NaN/Inf checks,
//! and errors that name the file and the tensor. Shared by every weights loader.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};

use crate::error::{Error, Result};

/// The storage dtypes the engine accepts; everything is converted to f32 on load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoredDtype {
    F32,
    F16,
    Bf16,
}

impl StoredDtype {
    pub fn name(self) -> &'static str {
        match self {
            StoredDtype::F32 => "F32",
            StoredDtype::F16 => "F16",
            StoredDtype::Bf16 => "BF16",
        }
    }
    fn safetensors(self) -> Dtype {
        match self {
            StoredDtype::F32 => Dtype::F32,
            StoredDtype::F16 => Dtype::F16,
            StoredDtype::Bf16 => Dtype::BF16,
        }
    }
}

/// One tensor converted to f32, with its shape and stored dtype.
#[derive(Debug, Clone)]
pub struct LoadedTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
    pub dtype: StoredDtype,
}

/// The safetensors format's own limit on the JSON header.
pub const MAX_HEADER_BYTES: u64 = 100_000_000;

/// All tensors and metadata of a safetensors file, converted to f32.
#[derive(Debug, Clone)]
pub struct TensorFile {
    pub path: PathBuf,
    pub metadata: HashMap<String, String>,
    pub tensors: BTreeMap<String, LoadedTensor>,
}

impl TensorFile {
    /// Reads a safetensors file, checking its 8-byte header length and its header against
    /// the file size before reading the tensors, so a foreign or huge file is refused
    /// without being read whole.
    pub fn read(path: &Path) -> Result<Self> {
        use std::io::Read;
        let werr = |m: String| Error::Weights { path: path.to_path_buf(), message: m };
        // Before the open: a fifo would block it, a device would never end.
        crate::io::require_regular_file(path, "a safetensors weights file")?;
        let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
        let mut n8 = [0u8; 8];
        f.read_exact(&mut n8)
            .map_err(|_| werr(format!("not a safetensors file: {len} bytes, fewer than the 8-byte header length")))?;
        let n = u64::from_le_bytes(n8);
        if n > MAX_HEADER_BYTES || 8 + n > len {
            return Err(werr(format!(
                "not a safetensors file (truncated or another format): a header of {n} bytes does not fit \
                 a {len}-byte file (at most {MAX_HEADER_BYTES})"
            )));
        }
        let mut header = vec![0u8; n as usize];
        f.read_exact(&mut header).map_err(|e| Error::io(path, e))?;
        let json: serde_json::Value = serde_json::from_slice(&header)
            .map_err(|e| werr(format!("not a safetensors file: the header is not JSON ({e})")))?;
        check_layout(&json, len - 8 - n).map_err(werr)?;
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&bytes, path)
    }

    pub fn parse(bytes: &[u8], path: &Path) -> Result<Self> {
        let werr = |m: String| Error::Weights { path: path.to_path_buf(), message: m };
        // The layout is checked here first so that an error names the tensor at fault.
        if bytes.len() >= 8 {
            let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
            let header = n.checked_add(8).filter(|&e| e <= bytes.len() as u64).map(|e| &bytes[8..e as usize]);
            if let Some(json) = header.and_then(|h| serde_json::from_slice::<serde_json::Value>(h).ok()) {
                check_layout(&json, bytes.len() as u64 - 8 - n).map_err(werr)?;
            }
        }
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| werr(format!("not a valid safetensors file (truncated or another format): {e}")))?;
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| werr(format!("unreadable header: {e}")))?;
        let metadata = meta.metadata().clone().unwrap_or_default();
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let raw = view.data();
            let (dtype, data): (StoredDtype, Vec<f32>) = match view.dtype() {
                Dtype::F32 => (
                    StoredDtype::F32,
                    raw.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
                ),
                Dtype::F16 => (
                    StoredDtype::F16,
                    raw.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
                ),
                Dtype::BF16 => (
                    StoredDtype::Bf16,
                    raw.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
                ),
                other => {
                    return Err(werr(format!("tensor '{name}': dtype {other:?}, expected one of F32, F16, BF16")));
                }
            };
            if let Some(i) = data.iter().position(|v| !v.is_finite()) {
                return Err(werr(format!("tensor '{name}': non-finite value {} at flat index {i}", data[i])));
            }
            tensors.insert(name, LoadedTensor { shape: view.shape().to_vec(), data, dtype });
        }
        Ok(TensorFile { path: path.to_path_buf(), metadata, tensors })
    }

    pub fn error(&self, message: impl Into<String>) -> Error {
        Error::Weights { path: self.path.clone(), message: message.into() }
    }
}

/// Bytes per element of a safetensors dtype name this crate reads (None: another dtype,
/// refused later with its name).
fn dtype_size(name: &str) -> Option<u64> {
    match name {
        "F32" => Some(4),
        "F16" | "BF16" => Some(2),
        _ => None,
    }
}

/// Checks that the header's tensors tile the `data_len` data bytes exactly: every
/// `data_offsets` pair in range and as long as its shape and dtype need, the tensors in
/// order without gap or overlap, the last one ending at the end of the file. Each error
/// names the tensor at fault.
fn check_layout(header: &serde_json::Value, data_len: u64) -> std::result::Result<(), String> {
    let object = header.as_object().ok_or("not a safetensors file: the header is not a JSON object")?;
    let mut spans: Vec<(u64, u64, &str)> = Vec::new();
    for (name, t) in object.iter().filter(|(k, _)| k.as_str() != "__metadata__") {
        let offsets = t.get("data_offsets").and_then(|o| o.as_array());
        let (begin, end) =
            match offsets.map(|o| (o.len(), o.first().and_then(|v| v.as_u64()), o.get(1).and_then(|v| v.as_u64()))) {
                Some((2, Some(b), Some(e))) => (b, e),
                _ => return Err(format!("tensor '{name}': data_offsets must be two byte offsets [begin, end]")),
            };
        if begin > end {
            return Err(format!("tensor '{name}': data_offsets [{begin}, {end}] run backwards"));
        }
        let dtype = t.get("dtype").and_then(|d| d.as_str()).unwrap_or("");
        let shape: Option<Vec<u64>> =
            t.get("shape").and_then(|s| s.as_array()).and_then(|dims| dims.iter().map(|d| d.as_u64()).collect());
        if let (Some(size), Some(shape)) = (dtype_size(dtype), shape) {
            let needed = shape.iter().try_fold(size, |acc, &d| acc.checked_mul(d));
            if needed != Some(end - begin) {
                return Err(format!(
                    "tensor '{name}': shape {shape:?} of {dtype} needs {} bytes, its data_offsets [{begin}, {end}] \
                     span {}",
                    needed.map_or("more than 2^64".to_string(), |n| n.to_string()),
                    end - begin
                ));
            }
        }
        spans.push((begin, end, name));
    }
    spans.sort_unstable();
    let mut at: (u64, Option<&str>) = (0, None);
    for &(begin, end, name) in &spans {
        if begin != at.0 {
            let what = if begin > at.0 { "a gap" } else { "an overlap" };
            let before = match at.1 {
                None => "the data starts at byte 0".to_string(),
                Some(prev) => format!("tensor '{prev}' ends at byte {}", at.0),
            };
            return Err(format!(
                "tensor '{name}': data_offsets [{begin}, {end}] begin at byte {begin}, {before}: {what}"
            ));
        }
        if end > data_len {
            return Err(format!(
                "tensor '{name}': data_offsets [{begin}, {end}] end past the {data_len} data bytes of the file \
                 (truncated?)"
            ));
        }
        at = (end, Some(name));
    }
    if at.0 != data_len {
        return Err(format!(
            "the tensors end at byte {} of the data ({}), the file holds {data_len} data bytes: \
             bytes no tensor of the header covers (a tensor left out of the header, or padding)",
            at.0,
            at.1.map_or("no tensors".to_string(), |name| format!("tensor '{name}'"))
        ));
    }
    Ok(())
}

/// Serializes named f32 tensors as safetensors bytes in `dtype`, with metadata.
pub fn serialize(
    tensors: &[(String, Vec<usize>, Vec<f32>)],
    metadata: HashMap<String, String>,
    dtype: StoredDtype,
) -> Result<Vec<u8>> {
    let encoded: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, shape, data)| {
            let bytes: Vec<u8> = match dtype {
                StoredDtype::F32 => data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                StoredDtype::F16 => data.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect(),
                StoredDtype::Bf16 => data.iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect(),
            };
            (name.clone(), shape.clone(), bytes)
        })
        .collect();
    let mut views = Vec::with_capacity(encoded.len());
    for (name, shape, bytes) in &encoded {
        let view = safetensors::tensor::TensorView::new(dtype.safetensors(), shape.clone(), bytes)
            .map_err(|e| Error::Invalid(format!("tensor '{name}': {e}")))?;
        views.push((name.clone(), view));
    }
    safetensors::serialize(views, Some(metadata)).map_err(|e| Error::Invalid(format!("safetensors serialization: {e}")))
}
