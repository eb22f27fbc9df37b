//! CBAM attention and the pooling into the feature vector, for the pose network's four
//! branches in one dispatch each: `cbam_channel_pool.wgsl` (channel mean and max),
//! `cbam_gate_spatial_pool.wgsl` (channel gate MLP and the [mean, max] map across
//! channels), `cbam_gate_pool.wgsl` (spatial gate, both gates applied, average pooling
//! straight into the feature vector). A stage without attention is only the last of these.

use bytemuck::{Pod, Zeroable};

use super::ops::Ops;
use super::registry::{params_layout, Shader};
use super::schedule::Dispatch;
use super::tensor::{GpuTensor, View};
use super::GpuContext;
use crate::cpu::{ChannelGateWeights, SpatialGateWeights};
use crate::error::{Error, Result};
use crate::layers::{PoolSpec, Shape3};

/// Maps (branches) one dispatch takes.
pub const MAX_MAPS: usize = 4;
/// `cbam_gate_spatial_pool.wgsl`'s workgroup-memory limits.
pub const MAX_CHANNELS: usize = 1024;
pub const MAX_HIDDEN: usize = 128;
/// `cbam_gate_pool.wgsl`: pooled cells per workgroup side, and the most pixels per side
/// under one tile ((TILE - 1) stride + kernel).
pub const POOL_TILE: usize = 8;
pub const POOL_MAX_REGION_SIDE: usize = 32;
/// `cbam_gate_pool.wgsl`'s largest pool kernel (MAX_POOL_TAPS = its square).
pub const POOL_MAX_KERNEL: usize = 4;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct ChannelPoolParams {
    pub channels: u32,
    pub count: u32,
    pub _pad: [u32; 2],
    pub maps: [[u32; 4]; MAX_MAPS],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct GateSpatialPoolParams {
    pub channels: u32,
    pub hidden: u32,
    pub count: u32,
    pub spatial: u32,
    pub maps: [[u32; 4]; 2 * MAX_MAPS],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
pub(crate) struct GatePoolParams {
    pub channels: u32,
    pub count: u32,
    pub flags: u32,
    pub _pad: u32,
    pub maps: [[u32; 4]; 3 * MAX_MAPS],
}

/// The attention weights of one stage of every branch (channel gate and/or spatial gate).
#[derive(Debug)]
pub struct GpuCbam {
    pub channels: usize,
    pub branches: usize,
    hidden: usize,
    kernel: usize,
    /// Per branch [w1, b1, w2, b2] consecutive; None without a channel gate.
    mlp: Option<GpuTensor>,
    mlp_offsets: Vec<usize>,
    /// Per branch [2, k, k] weights then the bias; None without a spatial gate.
    spatial: Option<GpuTensor>,
    spatial_offsets: Vec<usize>,
}

impl GpuCbam {
    /// `gates[b]` / `spatial[b]` are branch b's gates; every branch must have the same kinds.
    pub fn upload(
        ctx: &GpuContext,
        channels: usize,
        gates: &[Option<&ChannelGateWeights>],
        spatial: &[Option<&SpatialGateWeights>],
        label: &str,
    ) -> Result<Self> {
        let branches = gates.len();
        if branches == 0 || branches > MAX_MAPS || spatial.len() != branches {
            return Err(Error::shape(format!("{label}: {branches} branches (1 to {MAX_MAPS}, gates for each)")));
        }
        let has_gate = gates[0].is_some();
        let has_spatial = spatial[0].is_some();
        if gates.iter().any(|g| g.is_some() != has_gate) || spatial.iter().any(|s| s.is_some() != has_spatial) {
            return Err(Error::shape(format!("{label}: the branches have different attention")));
        }
        let (mut mlp, mut mlp_offsets, mut hidden) = (Vec::new(), Vec::new(), 0);
        for (b, g) in gates.iter().enumerate() {
            let Some(g) = g else { continue };
            let h = g.fc1.out_features;
            if g.fc1.in_features != channels
                || g.fc2.in_features != h
                || g.fc2.out_features != channels
                || channels > MAX_CHANNELS
                || h > MAX_HIDDEN
                || (b > 0 && h != hidden)
            {
                return Err(Error::shape(format!(
                    "{label}: branch {b}'s channel gate {} -> {h} -> {} on {channels} channels unsupported \
                     (at most {MAX_CHANNELS} channels, {MAX_HIDDEN} hidden, the same in every branch)",
                    g.fc1.in_features, g.fc2.out_features
                )));
            }
            hidden = h;
            mlp_offsets.push(mlp.len());
            for part in [&g.fc1.weight, &g.fc1.bias, &g.fc2.weight, &g.fc2.bias] {
                mlp.extend_from_slice(part);
            }
        }
        let (mut sw, mut spatial_offsets, mut kernel) = (Vec::new(), Vec::new(), 0);
        for (b, s) in spatial.iter().enumerate() {
            let Some(s) = s else { continue };
            let k = s.conv.kernel;
            if s.conv.in_channels != 2 || s.conv.out_channels != 1 || k % 2 == 0 || (b > 0 && k != kernel) {
                return Err(Error::shape(format!(
                    "{label}: branch {b}'s spatial gate must be 2 -> 1 with one odd kernel"
                )));
            }
            kernel = k;
            spatial_offsets.push(sw.len());
            sw.extend_from_slice(&s.conv.weight);
            sw.push(s.conv.bias[0]);
        }
        let upload = |v: &[f32], what: &str| GpuTensor::from_slice(ctx, v, &[v.len()], &format!("{label}.{what}"));
        Ok(GpuCbam {
            channels,
            branches,
            hidden,
            kernel,
            mlp: if has_gate { Some(upload(&mlp, "channel")?) } else { None },
            mlp_offsets,
            spatial: if has_spatial { Some(upload(&sw, "spatial")?) } else { None },
            spatial_offsets,
        })
    }

    pub fn has_channel_gate(&self) -> bool {
        self.mlp.is_some()
    }
    pub fn has_spatial_gate(&self) -> bool {
        self.spatial.is_some()
    }
}

/// Offsets of per-map blocks of `size(shape)` values laid end to end.
fn block_offsets(maps: &[(View, Shape3)], size: impl Fn(Shape3) -> usize) -> (Vec<usize>, usize) {
    let mut offsets = Vec::with_capacity(maps.len());
    let mut total = 0;
    for (_, s) in maps {
        offsets.push(total);
        total += size(*s);
    }
    (offsets, total)
}

fn check_maps(label: &str, maps: &[(View, Shape3)], channels: usize) -> Result<()> {
    if maps.is_empty() || maps.len() > MAX_MAPS {
        return Err(Error::shape(format!("{label}: {} maps, 1 to {MAX_MAPS}", maps.len())));
    }
    for (i, (v, s)) in maps.iter().enumerate() {
        if s.c != channels || v.tensor.buffer != maps[0].0.tensor.buffer {
            return Err(Error::shape(format!("{label}: map {i} is {s}, expected {channels} channels in one buffer")));
        }
        v.require(s.len(), label)?;
    }
    Ok(())
}

impl Ops<'_> {
    /// Channel mean and max of each map: map b's 2C values (means, then maxes) at
    /// `pooled.offset + 2 C b`.
    pub fn cbam_channel_pool(&self, label: &str, maps: &[(View, Shape3)], pooled: View) -> Result<Dispatch> {
        let c = maps.first().map(|m| m.1.c).unwrap_or(0);
        check_maps(label, maps, c)?;
        pooled.require(2 * c * maps.len(), label)?;
        let mut table = [[0u32; 4]; MAX_MAPS];
        for (b, (v, s)) in maps.iter().enumerate() {
            table[b] = [v.offset as u32, s.plane() as u32, (pooled.offset + 2 * c * b) as u32, 0];
        }
        let params = ChannelPoolParams { channels: c as u32, count: maps.len() as u32, _pad: [0; 2], maps: table };
        // Subgroup reductions where the device has them; the workgroup-memory tree otherwise.
        let shader = if self.ctx.features.subgroup { Shader::CbamChannelPoolSubgroup } else { Shader::CbamChannelPool };
        self.record(
            shader,
            label,
            &params,
            &[&maps[0].0.tensor.buffer, &pooled.tensor.buffer],
            // One workgroup per (channel, map).
            [c as u32, maps.len() as u32, 1],
        )
    }

    /// The channel gate of each map (C values at `gates.offset + C b`) and, with a spatial
    /// gate, its [mean, max] map of the gated values (2 x plane values per map, end to end
    /// from `spatial_map.offset`).
    pub fn cbam_gate_spatial_pool(
        &self,
        label: &str,
        w: &GpuCbam,
        maps: &[(View, Shape3)],
        pooled: View,
        gates: View,
        spatial_map: View,
    ) -> Result<Dispatch> {
        let mlp = w.mlp.as_ref().ok_or_else(|| Error::Invalid(format!("{label}: no channel gate")))?;
        check_maps(label, maps, w.channels)?;
        if maps.len() != w.branches {
            return Err(Error::shape(format!("{label}: {} maps for {} branches", maps.len(), w.branches)));
        }
        let c = w.channels;
        let (map_offsets, map_len) = block_offsets(maps, |s| 2 * s.plane());
        pooled.require(2 * c * maps.len(), label)?;
        gates.require(c * maps.len(), label)?;
        if w.has_spatial_gate() {
            spatial_map.require(map_len, label)?;
        }
        let mut table = [[0u32; 4]; 2 * MAX_MAPS];
        for (b, (v, s)) in maps.iter().enumerate() {
            table[2 * b] =
                [v.offset as u32, s.plane() as u32, (pooled.offset + 2 * c * b) as u32, (gates.offset + c * b) as u32];
            table[2 * b + 1] = [(spatial_map.offset + map_offsets[b]) as u32, w.mlp_offsets[b] as u32, 0, 0];
        }
        let params = GateSpatialPoolParams {
            channels: c as u32,
            hidden: w.hidden as u32,
            count: maps.len() as u32,
            spatial: w.has_spatial_gate() as u32,
            maps: table,
        };
        let max_plane = maps.iter().map(|m| m.1.plane()).max().unwrap_or(1);
        self.record(
            Shader::CbamGateSpatialPool,
            label,
            &params,
            &[
                &maps[0].0.tensor.buffer,
                &pooled.tensor.buffer,
                &mlp.buffer,
                &gates.tensor.buffer,
                &spatial_map.tensor.buffer,
            ],
            self.kernels.cover(Shader::CbamGateSpatialPool, [max_plane.max(1), maps.len(), 1]),
        )
    }

    /// Average pooling `pool` of each map with its gates applied (none without `w`), map b
    /// into `outputs[b]`. `gates` and `spatial_map` as written by `cbam_gate_spatial_pool`.
    /// Returns the pooled shapes.
    #[allow(clippy::too_many_arguments)]
    pub fn cbam_gate_pool(
        &self,
        label: &str,
        w: Option<&GpuCbam>,
        pool: &PoolSpec,
        maps: &[(View, Shape3)],
        gates: Option<View>,
        spatial_map: Option<View>,
        outputs: &[View],
    ) -> Result<(Dispatch, Vec<Shape3>)> {
        let c = maps.first().map(|m| m.1.c).unwrap_or(0);
        check_maps(label, maps, c)?;
        let side = (POOL_TILE - 1) * pool.stride + pool.kernel;
        if side > POOL_MAX_REGION_SIDE || pool.kernel > POOL_MAX_KERNEL || outputs.len() != maps.len() {
            return Err(Error::shape(format!(
                "{label}: pool k{} s{} covers {side} pixels per tile side (at most {POOL_MAX_REGION_SIDE}, \
                 kernel at most {POOL_MAX_KERNEL}), {} outputs for {} maps",
                pool.kernel,
                pool.stride,
                outputs.len(),
                maps.len()
            )));
        }
        let input = &maps[0].0.tensor.buffer;
        let has_gate = w.is_some_and(|w| w.has_channel_gate());
        let has_spatial = w.is_some_and(|w| w.has_spatial_gate());
        if (has_gate && gates.is_none()) || (has_spatial && spatial_map.is_none()) {
            return Err(Error::Invalid(format!("{label}: the gates' buffers are missing")));
        }
        let (map_offsets, _) = block_offsets(maps, |s| 2 * s.plane());
        let mut table = [[0u32; 4]; 3 * MAX_MAPS];
        let mut shapes = Vec::new();
        for (b, ((v, s), out)) in maps.iter().zip(outputs).enumerate() {
            let shape = Shape3::new(c, pool.out_size(s.h)?, pool.out_size(s.w)?);
            out.require(shape.len(), label)?;
            if out.tensor.buffer != outputs[0].tensor.buffer {
                return Err(Error::Invalid(format!("{label}: the outputs must be views of one buffer")));
            }
            let gate_offset = gates.map(|g| g.offset + c * b).unwrap_or(0);
            let map_offset = spatial_map.map(|m| m.offset + map_offsets[b]).unwrap_or(0);
            let spatial_offset = w.and_then(|w| w.spatial_offsets.get(b).copied()).unwrap_or(0);
            table[3 * b] = [v.offset as u32, s.h as u32, s.w as u32, out.offset as u32];
            table[3 * b + 1] = [shape.h as u32, shape.w as u32, gate_offset as u32, map_offset as u32];
            table[3 * b + 2] = [spatial_offset as u32, 0, 0, 0];
            shapes.push(shape);
        }
        if let (true, Some(g)) = (has_gate, gates) {
            g.require(c * maps.len(), label)?;
        }
        let params = GatePoolParams {
            channels: c as u32,
            count: maps.len() as u32,
            flags: has_gate as u32 | (has_spatial as u32) << 1,
            _pad: 0,
            maps: table,
        };
        let constants = [
            ("KERNEL", w.map(|w| w.kernel).unwrap_or(1) as f64),
            ("POOL_KERNEL", pool.kernel as f64),
            ("POOL_STRIDE", pool.stride as f64),
            ("POOL_PAD", pool.pad as f64),
        ];
        // Unused read-only bindings take the input buffer.
        let gates_buffer = gates.map(|g| &g.tensor.buffer).unwrap_or(input);
        let map_buffer = spatial_map.map(|m| &m.tensor.buffer).unwrap_or(input);
        let weights_buffer = w.and_then(|w| w.spatial.as_ref()).map(|t| &t.buffer).unwrap_or(input);
        let (max_w, max_h) = shapes.iter().fold((1, 1), |(a, b), s| (a.max(s.w), b.max(s.h)));
        let d = self.record_specialised(
            Shader::CbamGatePool,
            &constants,
            label,
            &params,
            &[input, gates_buffer, map_buffer, weights_buffer, &outputs[0].tensor.buffer],
            self.kernels.cover(Shader::CbamGatePool, [max_w, max_h, maps.len()]),
        )?;
        Ok((d, shapes))
    }
}

pub(crate) fn params_layouts() -> Vec<(Shader, super::registry::ParamsLayout)> {
    vec![
        (Shader::CbamChannelPool, params_layout!(ChannelPoolParams { channels, count, _pad, maps })),
        (Shader::CbamChannelPoolSubgroup, params_layout!(ChannelPoolParams { channels, count, _pad, maps })),
        (Shader::CbamGateSpatialPool, params_layout!(GateSpatialPoolParams { channels, hidden, count, spatial, maps })),
        (Shader::CbamGatePool, params_layout!(GatePoolParams { channels, count, flags, _pad, maps })),
    ]
}
