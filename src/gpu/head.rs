//! Fully connected layers on the GPU (the pose head), split-K: a wide layer is one pass
//! over its weights spread across many workgroups (`fully_connected.wgsl`, or
//! `fully_connected.wgsl [SUBGROUP]` where subgroups have SUBGROUP_SHARE lanes or more; vec4
//! weights packed [in/4][out] at load), each writing partial sums for its input range; the next
//! layer adds those partial sums, the bias and the ReLU as it stages its input, and a layer
//! of at most SPLIT_K_INPUTS inputs writes its outputs directly. The shipped head
//! (12k-256-64-2) is three dispatches. Only a split last layer needs `fc_reduce.wgsl`.
//! A measured alternative that ran every layer after the first in one workgroup out of
//! workgroup memory took 8 ms on llvmpipe for a 256-64-2 tail.

use bytemuck::{Pod, Zeroable};

use super::ops::Ops;
use super::registry::{params_layout, Shader};
use super::schedule::Dispatch;
use super::tensor::{GpuTensor, View};
use super::{GpuContext, OptionalFeatures};
use crate::cpu::LinearWeights;
use crate::error::{Error, Result};
use crate::layers::Activation;

/// Inputs per split-K workgroup (a multiple of 4: the weights are vec4 over inputs).
pub const SPLIT_K_INPUTS: usize = 512;
/// Input chunks the SUBGROUP variant of `fully_connected.wgsl` shares per round (the subgroup width it
/// needs at least).
pub const SUBGROUP_SHARE: usize = 8;

/// The fully connected shader a device with `features` runs: the subgroup one shares the
/// staged inputs across SUBGROUP_SHARE lanes, so it needs subgroups at least that wide.
pub fn shader_for(features: &OptionalFeatures) -> Shader {
    if features.subgroups_of_at_least(SUBGROUP_SHARE) {
        Shader::FullyConnectedSubgroup
    } else {
        Shader::FullyConnected
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct SplitKParams {
    pub in_offset: u32,
    pub in_features: u32,
    pub out_features: u32,
    pub chunks_per_split: u32,
    pub in_splits: u32,
    pub in_activation: u32,
    pub out_direct: u32,
    pub out_activation: u32,
    pub out_offset: u32,
    pub slope: f32,
    pub _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct FcReduceParams {
    pub splits: u32,
    pub out_features: u32,
    pub out_offset: u32,
    pub activation: u32,
    pub slope: f32,
    pub _pad: [u32; 3],
}

/// One split-K layer's buffers.
#[derive(Debug)]
struct SplitKLayer {
    in_features: usize,
    out_features: usize,
    splits: usize,
    weight: GpuTensor,
    bias: GpuTensor,
    partial: GpuTensor,
    /// The layer's output (the next layer's input); the last layer writes the caller's view.
    out: Option<GpuTensor>,
}

/// A fully connected head (ReLU between layers, none after the last) on the GPU.
#[derive(Debug)]
pub struct GpuHead {
    pub in_features: usize,
    pub out_features: usize,
    layers: Vec<SplitKLayer>,
}

impl GpuHead {
    pub fn upload(ctx: &GpuContext, layers: &[LinearWeights], label: &str) -> Result<Self> {
        let first = layers.first().ok_or_else(|| Error::Invalid(format!("{label}: a head needs a layer")))?;
        let mut uploaded = Vec::with_capacity(layers.len());
        let mut previous = first.in_features;
        for (i, l) in layers.iter().enumerate() {
            if l.in_features != previous || l.in_features == 0 || l.out_features == 0 {
                return Err(Error::shape(format!(
                    "{label}.fc{i}: {} -> {} after {previous} features (every width must be positive and chain)",
                    l.in_features, l.out_features
                )));
            }
            let (k, o) = (l.in_features, l.out_features);
            let chunks = k.div_ceil(4);
            // [in/4][out] vec4: element (c, o, j) = W[o, 4c + j], zero-padded.
            let mut packed = vec![0.0f32; chunks * o * 4];
            for row in 0..o {
                for (col, &v) in l.weight[row * k..(row + 1) * k].iter().enumerate() {
                    packed[((col / 4) * o + row) * 4 + col % 4] = v;
                }
            }
            let splits = chunks.div_ceil(SPLIT_K_INPUTS / 4);
            let name = format!("{label}.fc{i}");
            uploaded.push(SplitKLayer {
                in_features: k,
                out_features: o,
                splits,
                weight: GpuTensor::from_slice(ctx, &packed, &[packed.len()], &format!("{name}.weight"))?,
                bias: GpuTensor::from_slice(ctx, &l.bias, &[o], &format!("{name}.bias"))?,
                partial: GpuTensor::zeros(ctx, &[splits * o], &format!("{name}.partial"))?,
                // Only a hidden layer that writes its outputs directly needs them stored; a
                // split one leaves partial sums for the next layer to reduce.
                out: if i + 1 < layers.len() && splits == 1 {
                    Some(GpuTensor::zeros(ctx, &[o], &format!("{name}.out"))?)
                } else {
                    None
                },
            });
            previous = o;
        }
        Ok(GpuHead { in_features: first.in_features, out_features: previous, layers: uploaded })
    }
}

impl Ops<'_> {
    /// The whole head from `input` (in_features values) to `output` (out_features).
    pub fn head(&self, label: &str, head: &GpuHead, input: View, output: View) -> Result<Vec<Dispatch>> {
        input.require(head.in_features, label)?;
        output.require(head.out_features, label)?;
        let u = |n: usize| n as u32;
        let relu = Activation::Relu.shader_code().0;
        let mut dispatches = Vec::with_capacity(head.layers.len() + 1);
        for (i, l) in head.layers.iter().enumerate() {
            let last = i + 1 == head.layers.len();
            // Where this layer's input comes from: the head's input, the previous layer's
            // outputs, or the previous layer's partial sums (reduced on the way in).
            let (x, in_splits, in_bias) = match i.checked_sub(1).map(|j| &head.layers[j]) {
                None => (input, 0, &l.bias),
                Some(prev) if prev.splits > 1 => (prev.partial.view(), prev.splits, &prev.bias),
                Some(prev) => {
                    (prev.out.as_ref().map(|t| t.view()).expect("a direct hidden layer has outputs"), 0, &prev.bias)
                }
            };
            let direct = l.splits == 1;
            let y = match (&l.out, direct) {
                (_, false) => l.partial.view(),
                (Some(t), true) => t.view(),
                (None, true) => output,
            };
            let params = SplitKParams {
                in_offset: u(x.offset),
                in_features: u(l.in_features),
                out_features: u(l.out_features),
                chunks_per_split: u(SPLIT_K_INPUTS / 4),
                in_splits: u(in_splits),
                in_activation: relu,
                out_direct: u(direct as usize),
                out_activation: if last { Activation::None.shader_code().0 } else { relu },
                out_offset: u(y.offset),
                slope: 0.0,
                _pad: [0; 2],
            };
            let shader = shader_for(&self.ctx.features);
            dispatches.push(
                self.record(
                    shader,
                    &format!("{label}.fc{i}"),
                    &params,
                    &[&x.tensor.buffer, &l.weight.buffer, &in_bias.buffer, &l.bias.buffer, &y.tensor.buffer],
                    self.kernels.cover(shader, [l.out_features, l.splits, 1]),
                )?
                .with_flops(2 * (l.in_features * l.out_features) as u64),
            );
            if last && !direct {
                let reduce = FcReduceParams {
                    splits: u(l.splits),
                    out_features: u(l.out_features),
                    out_offset: u(output.offset),
                    activation: Activation::None.shader_code().0,
                    slope: 0.0,
                    _pad: [0; 3],
                };
                dispatches.push(self.record(
                    Shader::FcReduce,
                    &format!("{label}.fc{i}.reduce"),
                    &reduce,
                    &[&l.partial.buffer, &l.bias.buffer, &output.tensor.buffer],
                    self.kernels.cover(Shader::FcReduce, [l.out_features, 1, 1]),
                )?);
            }
        }
        Ok(dispatches)
    }
}

pub(crate) fn params_layouts() -> Vec<(Shader, super::registry::ParamsLayout)> {
    let split_k = || {
        params_layout!(SplitKParams {
            in_offset,
            in_features,
            out_features,
            chunks_per_split,
            in_splits,
            in_activation,
            out_direct,
            out_activation,
            out_offset,
            slope,
            _pad
        })
    };
    vec![
        (Shader::FullyConnected, split_k()),
        (Shader::FullyConnectedSubgroup, split_k()),
        (
            Shader::FcReduce,
            params_layout!(FcReduceParams { splits, out_features, out_offset, activation, slope, _pad }),
        ),
    ]
}
