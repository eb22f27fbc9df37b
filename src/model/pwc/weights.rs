//! The PWC-Net weights file (`weights_format/pwcnet.md`, manifest
//! `weights_format/pwcnet_manifest.json`): the official state_dict's 126 tensors under
//! their `net*` names. Loading checks metadata, the exact tensor set and every shape,
//! and names each offending tensor.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use serde::Deserialize;

use super::{
    decoder_feature_channels, decoder_input_channels, pyramid_channels, BOTTOM_LEVEL, DENSE_CHANNELS, LEVELS,
    LEVEL_NAMES, REFINER_CHANNELS, TOP_LEVEL,
};
use crate::cpu::{ConvTransposeWeights, ConvWeights};
use crate::error::Result;
use crate::model::tensors::{self, StoredDtype, TensorFile};

/// The machine-readable manifest: every tensor of the file with its shape.
pub const MANIFEST: &str = include_str!("../../../weights_format/pwcnet_manifest.json");

pub const FORMAT_NAME: &str = "deepavo-pwcnet";
pub const FORMAT_VERSION: &str = "1";

/// How many offending tensors an error message lists by name.
const LISTED: usize = 8;

#[derive(Deserialize)]
struct Manifest {
    tensors: Vec<ManifestTensor>,
}

#[derive(Deserialize)]
struct ManifestTensor {
    name: String,
    shape: Vec<usize>,
}

/// (name, shape) of every tensor, in manifest (state_dict) order.
pub(crate) fn manifest_tensors() -> Vec<(String, Vec<usize>)> {
    let m: Manifest = serde_json::from_str(MANIFEST).expect("the built-in PWC-Net manifest is valid JSON");
    m.tensors.into_iter().map(|t| (t.name, t.shape)).collect()
}

/// One decoder (`net<L>` at the top level): upsamplers (levels 5..2), dense block, flow conv.
#[derive(Debug, Clone, PartialEq)]
pub struct DecoderWeights {
    pub level: usize,
    /// `netUpflow`: 2 -> 2 transposed conv (absent at level 6).
    pub upflow: Option<ConvTransposeWeights>,
    /// `netUpfeat`: previous level's final feature -> 2 transposed conv (absent at level 6).
    pub upfeat: Option<ConvTransposeWeights>,
    /// `netOne` .. `netFiv`: the dense block.
    pub dense: Vec<ConvWeights>,
    /// `netSix`: the flow prediction.
    pub flow: ConvWeights,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PwcWeights {
    /// Pyramid levels 1..=6 (index level - 1), three convs each.
    pub extractor: Vec<[ConvWeights; 3]>,
    /// Decoders of levels 2..=6 (index level - 2).
    pub decoders: Vec<DecoderWeights>,
    /// The context network's seven convs.
    pub refiner: Vec<ConvWeights>,
    /// The dtype the file stored (everything is f32 in memory).
    pub stored_dtype: StoredDtype,
    /// The file's `__metadata__` (provenance included).
    pub metadata: HashMap<String, String>,
}

fn fmt_shape(shape: &[usize]) -> String {
    format!("[{}]", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", "))
}

/// "'a', 'b' and 3 more".
fn list_names<'a>(names: impl ExactSizeIterator<Item = &'a String>) -> String {
    let n = names.len();
    let mut s: Vec<String> = names.take(LISTED).map(|x| format!("'{x}'")).collect();
    if n > LISTED {
        s.push(format!("and {} more", n - LISTED));
    }
    s.join(", ")
}

fn conv_names(prefix: &str) -> (String, String) {
    (format!("{prefix}.weight"), format!("{prefix}.bias"))
}

fn extractor_prefix(level: usize, i: usize) -> String {
    format!("netExtractor.net{}.{}", LEVEL_NAMES[level - 1], 2 * i)
}

fn decoder_prefix(level: usize) -> String {
    format!("net{}", LEVEL_NAMES[level - 1])
}

fn refiner_prefix(i: usize) -> String {
    format!("netRefiner.netMain.{}", 2 * i)
}

impl DecoderWeights {
    /// The weight names of this decoder's dense conv `i` (0..5) and flow conv: `net<L>.net<One..Six>.0`.
    fn conv_prefix(level: usize, i: usize) -> String {
        format!("{}.net{}.0", decoder_prefix(level), LEVEL_NAMES[i])
    }
}

impl PwcWeights {
    /// Loads and validates a PWC-Net file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_file(TensorFile::read(path)?)
    }

    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        Self::from_file(TensorFile::parse(bytes, path)?)
    }

    fn from_file(file: TensorFile) -> Result<Self> {
        let meta = |key: &str| {
            file.metadata
                .get(key)
                .map(String::as_str)
                .ok_or_else(|| file.error(format!("missing __metadata__ key '{key}' (a {FORMAT_NAME} file has it)")))
        };
        let format = meta("format")?;
        if format != FORMAT_NAME {
            return Err(file.error(format!("__metadata__ 'format' is '{format}', expected '{FORMAT_NAME}'")));
        }
        let version = meta("format_version")?;
        if version != FORMAT_VERSION {
            return Err(file.error(format!(
                "__metadata__ 'format_version' is '{version}', this build reads version {FORMAT_VERSION}"
            )));
        }

        let expected = manifest_tensors();
        let expected_map: BTreeMap<&str, &[usize]> = expected.iter().map(|(n, s)| (n.as_str(), s.as_slice())).collect();
        let mut problems = Vec::new();
        let unexpected: Vec<&String> = file.tensors.keys().filter(|n| !expected_map.contains_key(n.as_str())).collect();
        if !unexpected.is_empty() {
            let hint = if unexpected.iter().any(|n| n.starts_with("module")) {
                " (old 'module' names: convert the state_dict with weights_format/convert_pwc.py)"
            } else {
                ""
            };
            let what = if unexpected.len() == 1 { "unexpected tensor" } else { "unexpected tensors" };
            problems.push(format!("{what} {}{hint}", list_names(unexpected.into_iter())));
        }
        let missing: Vec<&String> =
            expected.iter().map(|(n, _)| n).filter(|n| !file.tensors.contains_key(n.as_str())).collect();
        if !missing.is_empty() {
            let what = if missing.len() == 1 { "missing tensor" } else { "missing tensors" };
            problems.push(format!(
                "{what} {} ({} of {})",
                list_names(missing.iter().copied()),
                missing.len(),
                expected.len()
            ));
        }
        let mut misshaped = 0;
        for (name, shape) in &expected {
            if let Some(t) = file.tensors.get(name) {
                if t.shape != *shape {
                    misshaped += 1;
                    if misshaped <= LISTED {
                        problems.push(format!(
                            "tensor '{name}': shape {}, expected {}",
                            fmt_shape(&t.shape),
                            fmt_shape(shape)
                        ));
                    }
                }
            }
        }
        if misshaped > LISTED {
            problems.push(format!("and {} more tensors with a wrong shape", misshaped - LISTED));
        }
        if !problems.is_empty() {
            return Err(file.error(format!("not a valid {FORMAT_NAME} file: {}", problems.join("; "))));
        }

        let stored_dtype = file.tensors.values().next().map(|t| t.dtype).unwrap_or(StoredDtype::F32);
        let data = |name: &str| file.tensors[name].data.clone();
        let conv = |prefix: &str| {
            let (w, b) = conv_names(prefix);
            let s = &file.tensors[&w].shape;
            ConvWeights { out_channels: s[0], in_channels: s[1], kernel: s[2], weight: data(&w), bias: data(&b) }
        };
        let deconv = |prefix: &str| {
            let (w, b) = conv_names(prefix);
            let s = &file.tensors[&w].shape;
            ConvTransposeWeights {
                in_channels: s[0],
                out_channels: s[1],
                kernel: s[2],
                weight: data(&w),
                bias: data(&b),
            }
        };
        let extractor = (1..=LEVELS).map(|l| [0, 1, 2].map(|i| conv(&extractor_prefix(l, i)))).collect();
        let decoders = (BOTTOM_LEVEL..=TOP_LEVEL)
            .map(|l| {
                let p = decoder_prefix(l);
                DecoderWeights {
                    level: l,
                    upflow: (l < TOP_LEVEL).then(|| deconv(&format!("{p}.netUpflow"))),
                    upfeat: (l < TOP_LEVEL).then(|| deconv(&format!("{p}.netUpfeat"))),
                    dense: (0..5).map(|i| conv(&DecoderWeights::conv_prefix(l, i))).collect(),
                    flow: conv(&DecoderWeights::conv_prefix(l, 5)),
                }
            })
            .collect();
        let refiner = (0..REFINER_CHANNELS.len()).map(|i| conv(&refiner_prefix(i))).collect();
        Ok(PwcWeights { extractor, decoders, refiner, stored_dtype, metadata: file.metadata.clone() })
    }

    /// The decoder of `level` (2..=6).
    pub fn decoder(&self, level: usize) -> &DecoderWeights {
        &self.decoders[level - BOTTOM_LEVEL]
    }

    pub fn parameter_count(&self) -> usize {
        self.named_tensors().iter().map(|(_, _, d)| d.len()).sum()
    }

    /// All tensors under their file names, in manifest order.
    pub fn named_tensors(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let mut by_name: HashMap<String, (Vec<usize>, Vec<f32>)> = HashMap::new();
        let mut conv = |prefix: String, w: &ConvWeights| {
            let (wn, bn) = conv_names(&prefix);
            by_name.insert(wn, (vec![w.out_channels, w.in_channels, w.kernel, w.kernel], w.weight.clone()));
            by_name.insert(bn, (vec![w.out_channels], w.bias.clone()));
        };
        for (l, convs) in self.extractor.iter().enumerate() {
            for (i, c) in convs.iter().enumerate() {
                conv(extractor_prefix(l + 1, i), c);
            }
        }
        for d in &self.decoders {
            for (i, c) in d.dense.iter().chain(std::iter::once(&d.flow)).enumerate() {
                conv(DecoderWeights::conv_prefix(d.level, i), c);
            }
        }
        for (i, c) in self.refiner.iter().enumerate() {
            conv(refiner_prefix(i), c);
        }
        for d in &self.decoders {
            for (name, t) in [("netUpflow", &d.upflow), ("netUpfeat", &d.upfeat)] {
                if let Some(t) = t {
                    let (wn, bn) = conv_names(&format!("{}.{name}", decoder_prefix(d.level)));
                    by_name.insert(wn, (vec![t.in_channels, t.out_channels, t.kernel, t.kernel], t.weight.clone()));
                    by_name.insert(bn, (vec![t.out_channels], t.bias.clone()));
                }
            }
        }
        manifest_tensors()
            .into_iter()
            .filter_map(|(name, _)| by_name.remove(&name).map(|(s, d)| (name, s, d)))
            .collect()
    }

    /// The required metadata (plus whatever provenance keys the model carries).
    pub fn file_metadata(&self) -> HashMap<String, String> {
        let mut m = self.metadata.clone();
        m.insert("format".into(), FORMAT_NAME.into());
        m.insert("format_version".into(), FORMAT_VERSION.into());
        m
    }

    pub fn to_bytes(&self, dtype: StoredDtype) -> Result<Vec<u8>> {
        tensors::serialize(&self.named_tensors(), self.file_metadata(), dtype)
    }

    /// Writes the model as a safetensors file in `dtype` (through a temporary file).
    pub fn save(&self, path: &Path, dtype: StoredDtype) -> Result<()> {
        crate::io::write_atomically(path, &self.to_bytes(dtype)?)
    }

    /// Random weights for tests and benchmarks (pwcnet.md, "Random weights for tests"):
    /// w ~ N(0, (gain / sqrt(fan_in))^2), zero biases. fan_in is in * k * k for convs and
    /// in * 4 for the k4 s2 transposed convs (the taps that reach one output pixel).
    /// gain ~1.4 (about He for LeakyReLU 0.1) keeps activations in range through all levels,
    /// so warps move samples and mask pixels and flows come out at tens of pixels.
    pub fn random(seed: u64, gain: f32) -> Self {
        let mut state = seed;
        let mut next = move || {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let mut normal = |n: usize, std: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    let (u1, u2) = (next(), next());
                    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32 * std
                })
                .collect()
        };
        let mut conv = |o: usize, i: usize| ConvWeights {
            out_channels: o,
            in_channels: i,
            kernel: 3,
            weight: normal(o * i * 9, gain / ((i * 9) as f32).sqrt()),
            bias: vec![0.0; o],
        };
        let mut extractor = Vec::new();
        let mut prev = 3;
        for l in 1..=LEVELS {
            let c = pyramid_channels(l);
            extractor.push([conv(c, prev), conv(c, c), conv(c, c)]);
            prev = c;
        }
        let mut decoders = Vec::new();
        for l in BOTTOM_LEVEL..=TOP_LEVEL {
            let mut c = decoder_input_channels(l);
            let mut dense = Vec::new();
            for &o in &DENSE_CHANNELS {
                dense.push(conv(o, c));
                c += o;
            }
            let flow = conv(2, c);
            decoders.push((l, dense, flow));
        }
        let mut refiner = Vec::new();
        let mut c = decoder_feature_channels(BOTTOM_LEVEL);
        for &o in &REFINER_CHANNELS {
            refiner.push(conv(o, c));
            c = o;
        }
        let mut deconv = |i: usize, o: usize| ConvTransposeWeights {
            in_channels: i,
            out_channels: o,
            kernel: 4,
            weight: normal(i * o * 16, gain / ((i * 4) as f32).sqrt()),
            bias: vec![0.0; o],
        };
        let decoders = decoders
            .into_iter()
            .map(|(l, dense, flow)| {
                let (upflow, upfeat) = if l < TOP_LEVEL {
                    (Some(deconv(2, 2)), Some(deconv(decoder_feature_channels(l + 1), 2)))
                } else {
                    (None, None)
                };
                DecoderWeights { level: l, upflow, upfeat, dense, flow }
            })
            .collect();
        let mut metadata = HashMap::new();
        metadata.insert("source".into(), format!("random (seed {seed}, gain {gain})"));
        PwcWeights { extractor, decoders, refiner, stored_dtype: StoredDtype::F32, metadata }
    }
}
