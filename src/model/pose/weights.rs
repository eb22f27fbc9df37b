//! The pose-network weights file (`weights_format/README.md`, manifest
//! `weights_format/pose_manifest.json`): loading, validation against the manifest,
//! batch-norm folding, and export.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;

use serde::Deserialize;

use super::geometry::{PoseGeometry, CONV1_CHANNELS, CONV2_CHANNELS, SPATIAL_KERNEL};
use crate::cpu::{ChannelGateWeights, ConvWeights, LinearWeights, SpatialGateWeights};
use crate::error::{Error, Result};
use crate::model::tensors::{self, StoredDtype, TensorFile};

/// The machine-readable manifest the loader checks files against.
pub const MANIFEST: &str = include_str!("../../../weights_format/pose_manifest.json");

pub const FORMAT_NAME: &str = "deepavo-pose";
pub const FORMAT_VERSION: &str = "1";
const DEFAULT_BN_EPS: f32 = 1e-5;

/// Which attention the branches use (paper: DeepAVO_CBAM, DeepAVO_SE, DeepAVO_Less).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Attention {
    Cbam,
    Se,
    None,
}

impl Attention {
    pub fn name(self) -> &'static str {
        match self {
            Attention::Cbam => "cbam",
            Attention::Se => "se",
            Attention::None => "none",
        }
    }
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "cbam" => Some(Attention::Cbam),
            "se" => Some(Attention::Se),
            "none" => Some(Attention::None),
            _ => None,
        }
    }
    fn has_channel_gate(self) -> bool {
        self != Attention::None
    }
    fn has_spatial_gate(self) -> bool {
        self == Attention::Cbam
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct PoseConfig {
    pub input_height: usize,
    pub input_width: usize,
    pub attention: Attention,
}

/// One quadrant branch, batch norm already folded into the convs.
#[derive(Debug, Clone, PartialEq)]
pub struct BranchWeights {
    pub conv1: ConvWeights,
    pub gate1: Option<ChannelGateWeights>,
    pub spatial1: Option<SpatialGateWeights>,
    pub conv2: ConvWeights,
    pub gate2: Option<ChannelGateWeights>,
    pub spatial2: Option<SpatialGateWeights>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PoseWeights {
    pub config: PoseConfig,
    /// TL, TR, BL, BR.
    pub branches: Vec<BranchWeights>,
    /// Linear layers; ReLU between them, none after the last (2 outputs).
    pub head: Vec<LinearWeights>,
    /// The dtype the file stored (everything is f32 in memory).
    pub stored_dtype: StoredDtype,
    /// The file's `__metadata__`, provenance included.
    pub metadata: HashMap<String, String>,
}

#[derive(Deserialize)]
struct Manifest {
    tensors: Vec<ManifestTensor>,
}

#[derive(Deserialize)]
struct ManifestTensor {
    name: String,
    shape: Vec<serde_json::Value>,
    #[serde(default)]
    optional: bool,
    #[serde(default)]
    group: Option<String>,
    #[serde(default)]
    attention: Option<Vec<String>>,
}

/// One expected tensor after expanding {q} and {i}.
struct Expected {
    dims: Vec<Dim>,
    optional: bool,
    group: Option<String>,
}

#[derive(Clone)]
enum Dim {
    Fixed(usize),
    Symbol(String),
}

impl std::fmt::Display for Dim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Dim::Fixed(n) => write!(f, "{n}"),
            Dim::Symbol(s) => write!(f, "{s}"),
        }
    }
}

fn expand(pattern: &str, q: Option<usize>, i: Option<usize>) -> String {
    let mut s = pattern.to_string();
    if let Some(q) = q {
        s = s.replace("{q}", &q.to_string());
    }
    if let Some(i) = i {
        s = s.replace("{i+1}", &(i + 1).to_string()).replace("{i}", &i.to_string());
    }
    s
}

fn expected_tensors(attention: Attention, head_layers: usize) -> BTreeMap<String, Expected> {
    let manifest: Manifest = serde_json::from_str(MANIFEST).expect("the built-in manifest is valid JSON");
    let mut out = BTreeMap::new();
    for t in &manifest.tensors {
        if let Some(variants) = &t.attention {
            if !variants.iter().any(|v| v == attention.name()) {
                continue;
            }
        }
        let (qs, is): (Vec<Option<usize>>, Vec<Option<usize>>) = (
            if t.name.contains("{q}") { (0..4).map(Some).collect() } else { vec![None] },
            if t.name.contains("{i}") { (0..head_layers).map(Some).collect() } else { vec![None] },
        );
        for &q in &qs {
            for &i in &is {
                let dims = t
                    .shape
                    .iter()
                    .map(|d| match d {
                        serde_json::Value::Number(n) => {
                            Dim::Fixed(n.as_u64().expect("manifest dims are integers") as usize)
                        }
                        serde_json::Value::String(s) => Dim::Symbol(expand(s, q, i)),
                        other => panic!("manifest dim {other} is neither a number nor a symbol"),
                    })
                    .collect();
                out.insert(
                    expand(&t.name, q, i),
                    Expected { dims, optional: t.optional, group: t.group.as_ref().map(|g| expand(g, q, i)) },
                );
            }
        }
    }
    out
}

fn meta_usize(file: &TensorFile, key: &str) -> Result<usize> {
    let v = file.metadata.get(key).ok_or_else(|| file.error(format!("missing __metadata__ key '{key}'")))?;
    v.parse::<usize>()
        .ok()
        .filter(|&n| n > 0)
        .ok_or_else(|| file.error(format!("__metadata__ '{key}' is '{v}', expected a positive integer")))
}

fn meta_str<'a>(file: &'a TensorFile, key: &str) -> Result<&'a str> {
    file.metadata.get(key).map(String::as_str).ok_or_else(|| file.error(format!("missing __metadata__ key '{key}'")))
}

fn fmt_shape(shape: &[usize]) -> String {
    format!("[{}]", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", "))
}

/// The shipped model (`weights/deepavo-synth.safetensors`), built into the library so that
/// every caller (CLI, C, Python) finds it from any folder.
pub static SHIPPED_WEIGHTS: &[u8] = include_bytes!("../../../weights/deepavo-synth.safetensors");

/// How errors about the built-in model name it.
pub const SHIPPED_WEIGHTS_NAME: &str = "<built-in weights/deepavo-synth.safetensors>";

impl PoseWeights {
    /// The shipped model, from the copy built into the library.
    pub fn shipped() -> Result<Self> {
        Self::from_bytes(SHIPPED_WEIGHTS, Path::new(SHIPPED_WEIGHTS_NAME))
    }

    /// Loads and validates a pose-network file.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_file(TensorFile::read(path)?)
    }

    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        Self::from_file(TensorFile::parse(bytes, path)?)
    }

    fn from_file(file: TensorFile) -> Result<Self> {
        // Metadata.
        let format = meta_str(&file, "format")?;
        if format != FORMAT_NAME {
            return Err(file.error(format!("__metadata__ 'format' is '{format}', expected '{FORMAT_NAME}'")));
        }
        let version = meta_str(&file, "format_version")?;
        if version != FORMAT_VERSION {
            return Err(file.error(format!(
                "__metadata__ 'format_version' is '{version}', this build reads version {FORMAT_VERSION}"
            )));
        }
        let input_height = meta_usize(&file, "input_height")?;
        let input_width = meta_usize(&file, "input_width")?;
        let attention_name = meta_str(&file, "attention")?;
        let attention = Attention::parse(attention_name).ok_or_else(|| {
            file.error(format!("__metadata__ 'attention' is '{attention_name}', expected one of cbam, se, none"))
        })?;
        let output = meta_str(&file, "output")?;
        if output != "planar" {
            return Err(file.error(format!("__metadata__ 'output' is '{output}', expected 'planar'")));
        }
        let bn_eps =
            match file.metadata.get("bn_eps") {
                None => DEFAULT_BN_EPS,
                Some(v) => v.parse::<f32>().ok().filter(|e| e.is_finite() && *e >= 0.0).ok_or_else(|| {
                    file.error(format!("__metadata__ 'bn_eps' is '{v}', expected a non-negative number"))
                })?,
            };
        if let Some(text) = file.metadata.get("camera") {
            crate::camera::Calibration::parse(text, "__metadata__ 'camera'").map_err(|e| file.error(e.to_string()))?;
        }
        let geometry = PoseGeometry::new(input_height, input_width).map_err(|e| {
            file.error(format!("input size {input_height}x{input_width} is too small for the network: {e}"))
        })?;

        // Expected tensor set.
        let head_layers = (0..).take_while(|i| file.tensors.contains_key(&format!("head.fc{i}.weight"))).count();
        if head_layers == 0 {
            return Err(file.error("missing tensor 'head.fc0.weight' (the head needs at least one layer)"));
        }
        let expected = expected_tensors(attention, head_layers);
        if let Some(name) = file.tensors.keys().find(|n| !expected.contains_key(*n)) {
            return Err(file.error(format!(
                "unexpected tensor '{name}' for attention '{}' with {head_layers} head layers",
                attention.name()
            )));
        }
        let mut groups_present: BTreeSet<&str> = BTreeSet::new();
        for (name, e) in &expected {
            if let Some(g) = &e.group {
                if file.tensors.contains_key(name) {
                    groups_present.insert(g);
                }
            }
        }
        for (name, e) in &expected {
            let required = match &e.group {
                Some(g) => groups_present.contains(g.as_str()),
                None => !e.optional,
            };
            if required && !file.tensors.contains_key(name) {
                let why = if e.group.is_some() { " (the rest of its batch-norm group is present)" } else { "" };
                return Err(file.error(format!("missing tensor '{name}'{why}")));
            }
        }

        // Shapes, with symbols bound on first use.
        let mut symbols: HashMap<String, usize> = HashMap::new();
        symbols.insert("N0".into(), geometry.feature_len);
        symbols.insert(format!("N{head_layers}"), 2);
        for (name, e) in &expected {
            let Some(t) = file.tensors.get(name) else { continue };
            let want: Vec<String> = e.dims.iter().map(|d| d.to_string()).collect();
            let mismatch = || {
                file.error(format!(
                    "tensor '{name}': shape {} (rank {}), expected [{}]",
                    fmt_shape(&t.shape),
                    t.shape.len(),
                    want.join(", ")
                ))
            };
            if t.shape.len() != e.dims.len() {
                return Err(mismatch());
            }
            for (k, (d, &found)) in e.dims.iter().zip(&t.shape).enumerate() {
                match d {
                    Dim::Fixed(n) if *n != found => return Err(mismatch()),
                    Dim::Fixed(_) => {}
                    Dim::Symbol(s) => match symbols.get(s) {
                        Some(&bound) if bound != found => {
                            if s == "N0" && name == "head.fc0.weight" && k == 1 {
                                return Err(file.error(format!(
                                    "input size {input_width}x{input_height} (metadata, WxH) gives {} features, but \
                                     tensor 'head.fc0.weight' has shape {} and takes {found}",
                                    geometry.feature_len,
                                    fmt_shape(&t.shape)
                                )));
                            }
                            return Err(file.error(format!(
                                "tensor '{name}': shape {}, dimension {k} is {found} but {s} = {bound} elsewhere \
                                 (expected [{}])",
                                fmt_shape(&t.shape),
                                want.join(", ").replace(s, &bound.to_string())
                            )));
                        }
                        Some(_) => {}
                        None if found == 0 => return Err(mismatch()),
                        None => {
                            symbols.insert(s.clone(), found);
                        }
                    },
                }
            }
        }
        let stored_dtype = file.tensors.values().next().map(|t| t.dtype).unwrap_or(StoredDtype::F32);

        // Assemble, folding batch norm.
        let get = |name: &str| file.tensors.get(name).map(|t| t.data.clone());
        let fold_conv = |prefix: &str, bn: &str, out_c: usize, in_c: usize, k: usize| -> Result<ConvWeights> {
            let mut w = ConvWeights {
                out_channels: out_c,
                in_channels: in_c,
                kernel: k,
                weight: get(&format!("{prefix}.weight")).expect("checked above"),
                bias: get(&format!("{prefix}.bias")).unwrap_or_else(|| vec![0.0; out_c]),
            };
            if let (Some(gamma), Some(beta), Some(mean), Some(var)) = (
                get(&format!("{bn}.weight")),
                get(&format!("{bn}.bias")),
                get(&format!("{bn}.running_mean")),
                get(&format!("{bn}.running_var")),
            ) {
                let per_out = in_c * k * k;
                for o in 0..out_c {
                    // A negative variance (or var + eps <= 0) would give NaN weights that ReLU
                    // silently zeroes: reject it, naming the tensor.
                    if (var[o] + bn_eps).is_nan() || var[o] + bn_eps <= 0.0 {
                        return Err(file.error(format!(
                            "{bn}.running_var[{o}] = {}: running_var + bn_eps ({bn_eps}) must be positive",
                            var[o]
                        )));
                    }
                    let s = gamma[o] / (var[o] + bn_eps).sqrt();
                    w.weight[o * per_out..(o + 1) * per_out].iter_mut().for_each(|v| *v *= s);
                    w.bias[o] = (w.bias[o] - mean[o]) * s + beta[o];
                }
                if let Some(i) = w.weight.iter().chain(&w.bias).position(|v| !v.is_finite()) {
                    return Err(file.error(format!(
                        "{prefix} folded with {bn} is not finite (value {i}): check {bn}'s statistics"
                    )));
                }
            }
            Ok(w)
        };
        let linear = |prefix: &str| -> LinearWeights {
            let t = &file.tensors[&format!("{prefix}.weight")];
            LinearWeights {
                out_features: t.shape[0],
                in_features: t.shape[1],
                weight: t.data.clone(),
                bias: get(&format!("{prefix}.bias")).expect("checked above"),
            }
        };
        let gate = |prefix: &str| -> Option<ChannelGateWeights> {
            attention.has_channel_gate().then(|| ChannelGateWeights {
                fc1: linear(&format!("{prefix}.channel.fc1")),
                fc2: linear(&format!("{prefix}.channel.fc2")),
            })
        };
        let spatial = |prefix: &str| -> Option<Result<SpatialGateWeights>> {
            attention.has_spatial_gate().then(|| {
                fold_conv(&format!("{prefix}.spatial.conv"), &format!("{prefix}.spatial.bn"), 1, 2, SPATIAL_KERNEL)
                    .map(|conv| SpatialGateWeights { conv })
            })
        };
        let branches = (0..4)
            .map(|q| -> Result<BranchWeights> {
                Ok(BranchWeights {
                    conv1: fold_conv(&format!("branch{q}.conv1"), &format!("branch{q}.bn1"), CONV1_CHANNELS, 2, 9)?,
                    gate1: gate(&format!("branch{q}.att1")),
                    spatial1: spatial(&format!("branch{q}.att1")).transpose()?,
                    conv2: fold_conv(
                        &format!("branch{q}.conv2"),
                        &format!("branch{q}.bn2"),
                        CONV2_CHANNELS,
                        CONV1_CHANNELS,
                        3,
                    )?,
                    gate2: gate(&format!("branch{q}.att2")),
                    spatial2: spatial(&format!("branch{q}.att2")).transpose()?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let head = (0..head_layers).map(|i| linear(&format!("head.fc{i}"))).collect();
        Ok(PoseWeights {
            config: PoseConfig { input_height, input_width, attention },
            branches,
            head,
            stored_dtype,
            metadata: file.metadata.clone(),
        })
    }

    /// The network's layer sizes for its input size.
    pub fn geometry(&self) -> Result<PoseGeometry> {
        PoseGeometry::new(self.config.input_height, self.config.input_width)
    }

    pub fn parameter_count(&self) -> usize {
        self.named_tensors().iter().map(|(_, _, d)| d.len()).sum()
    }

    /// All tensors under their file names (batch norm folded, so none of the bn tensors).
    pub fn named_tensors(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let mut out = Vec::new();
        let conv = |out: &mut Vec<_>, name: String, w: &ConvWeights| {
            out.push((
                format!("{name}.weight"),
                vec![w.out_channels, w.in_channels, w.kernel, w.kernel],
                w.weight.clone(),
            ));
            out.push((format!("{name}.bias"), vec![w.out_channels], w.bias.clone()));
        };
        let lin = |out: &mut Vec<_>, name: String, w: &LinearWeights| {
            out.push((format!("{name}.weight"), vec![w.out_features, w.in_features], w.weight.clone()));
            out.push((format!("{name}.bias"), vec![w.out_features], w.bias.clone()));
        };
        for (q, b) in self.branches.iter().enumerate() {
            conv(&mut out, format!("branch{q}.conv1"), &b.conv1);
            conv(&mut out, format!("branch{q}.conv2"), &b.conv2);
            for (att, g, s) in [("att1", &b.gate1, &b.spatial1), ("att2", &b.gate2, &b.spatial2)] {
                if let Some(g) = g {
                    lin(&mut out, format!("branch{q}.{att}.channel.fc1"), &g.fc1);
                    lin(&mut out, format!("branch{q}.{att}.channel.fc2"), &g.fc2);
                }
                if let Some(s) = s {
                    conv(&mut out, format!("branch{q}.{att}.spatial.conv"), &s.conv);
                }
            }
        }
        for (i, l) in self.head.iter().enumerate() {
            lin(&mut out, format!("head.fc{i}"), l);
        }
        out
    }

    /// The required metadata of this model (plus whatever extra keys it carries).
    pub fn file_metadata(&self) -> HashMap<String, String> {
        let mut m = self.metadata.clone();
        m.insert("format".into(), FORMAT_NAME.into());
        m.insert("format_version".into(), FORMAT_VERSION.into());
        m.insert("input_height".into(), self.config.input_height.to_string());
        m.insert("input_width".into(), self.config.input_width.to_string());
        m.insert("attention".into(), self.config.attention.name().into());
        m.insert("output".into(), "planar".into());
        m.remove("bn_eps");
        m
    }

    pub fn to_bytes(&self, dtype: StoredDtype) -> Result<Vec<u8>> {
        tensors::serialize(&self.named_tensors(), self.file_metadata(), dtype)
    }

    /// Writes the model as a safetensors file in `dtype` (through a temporary file).
    pub fn save(&self, path: &Path, dtype: StoredDtype) -> Result<()> {
        crate::io::write_atomically(path, &self.to_bytes(dtype)?)
    }

    /// Random weights with realistic scales (uniform, variance-preserving for ReLU), for
    /// tests and benchmarks. `hidden` are the head's hidden widths.
    pub fn random(config: PoseConfig, hidden: &[usize], seed: u64) -> Result<Self> {
        let geometry = PoseGeometry::new(config.input_height, config.input_width)?;
        let mut state = seed;
        let mut uniform = |n: usize, a: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
                    let mut z = state;
                    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                    z ^= z >> 31;
                    ((z >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0) * a
                })
                .collect()
        };
        let gain = 6.0f32.sqrt(); // He-uniform bound sqrt(6 / fan_in)
        let mut conv = |o: usize, i: usize, k: usize| ConvWeights {
            out_channels: o,
            in_channels: i,
            kernel: k,
            weight: uniform(o * i * k * k, gain / ((i * k * k) as f32).sqrt()),
            bias: uniform(o, 0.05),
        };
        let mut branches = Vec::new();
        let mut lin_params = Vec::new();
        for _ in 0..4 {
            let conv1 = conv(CONV1_CHANNELS, 2, 9);
            let conv2 = conv(CONV2_CHANNELS, CONV1_CHANNELS, 3);
            let s1 = conv(1, 2, SPATIAL_KERNEL);
            let s2 = conv(1, 2, SPATIAL_KERNEL);
            branches.push((conv1, conv2, s1, s2));
        }
        let mut linear_w = |o: usize, i: usize| LinearWeights {
            out_features: o,
            in_features: i,
            weight: uniform(o * i, gain / (i as f32).sqrt()),
            bias: uniform(o, 0.05),
        };
        let hidden1 = (CONV1_CHANNELS / 16).max(1);
        let hidden2 = (CONV2_CHANNELS / 16).max(1);
        let mut gates = Vec::new();
        for _ in 0..4 {
            gates.push((
                ChannelGateWeights { fc1: linear_w(hidden1, CONV1_CHANNELS), fc2: linear_w(CONV1_CHANNELS, hidden1) },
                ChannelGateWeights { fc1: linear_w(hidden2, CONV2_CHANNELS), fc2: linear_w(CONV2_CHANNELS, hidden2) },
            ));
        }
        let mut sizes = vec![geometry.feature_len];
        sizes.extend_from_slice(hidden);
        sizes.push(2);
        for pair in sizes.windows(2) {
            lin_params.push(linear_w(pair[1], pair[0]));
        }
        let attention = config.attention;
        let branches = branches
            .into_iter()
            .zip(gates)
            .map(|((conv1, conv2, s1, s2), (g1, g2))| BranchWeights {
                conv1,
                gate1: attention.has_channel_gate().then_some(g1),
                spatial1: attention.has_spatial_gate().then_some(SpatialGateWeights { conv: s1 }),
                conv2,
                gate2: attention.has_channel_gate().then_some(g2),
                spatial2: attention.has_spatial_gate().then_some(SpatialGateWeights { conv: s2 }),
            })
            .collect();
        Ok(PoseWeights { config, branches, head: lin_params, stored_dtype: StoredDtype::F32, metadata: HashMap::new() })
    }

    /// Checks that this model can run on `_err_context`-named input of the given size.
    pub fn check_input(&self, height: usize, width: usize, what: &str) -> Result<()> {
        if (height, width) != (self.config.input_height, self.config.input_width) {
            return Err(Error::Invalid(format!(
                "{what} is {width}x{height}, the weights take {}x{} (W x H)",
                self.config.input_width, self.config.input_height
            )));
        }
        Ok(())
    }
}
