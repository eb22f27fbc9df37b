//! Rust-side entries of the shaders: each function checks shapes and view sizes, fills the
//! shader's uniform struct (field for field the WGSL `Params`) and returns a recorded
//! `Dispatch` (pipeline + bind group + workgroup count). Nothing here runs anything: the
//! models build all their dispatches once at load and replay them every frame.

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::registry::{params_layout, Kernels, Shader};
use super::schedule::Dispatch;
use super::tensor::{GpuTensor, View};
use super::{GpuContext, OptionalFeatures};
use crate::cpu::{self, PixelOrder};
use crate::error::{Error, Result};
use crate::layers::{Conv2dSpec, ConvTranspose2dSpec, PoolSpec, Shape3};

pub(super) fn u(n: usize) -> u32 {
    n as u32
}

/// Packs PyTorch-layout weights into the shaders' [oc/block][ic][taps][block] layout
/// (`block` consecutive output channels contiguous, as block/4 vec4s, zero-padded).
fn pack_oc_blocks(
    block: usize,
    out_c: usize,
    in_c: usize,
    taps: usize,
    get: impl Fn(usize, usize, usize) -> f32,
) -> Vec<f32> {
    let groups = out_c.div_ceil(block);
    let mut packed = vec![0.0; groups * in_c * taps * block];
    for g in 0..groups {
        for i in 0..in_c {
            for t in 0..taps {
                for j in 0..block {
                    let o = g * block + j;
                    if o < out_c {
                        packed[((g * in_c + i) * taps + t) * block + j] = get(o, i, t);
                    }
                }
            }
        }
    }
    packed
}

/// The [oc/4][ic][taps] vec4 layout of `conv_transpose2d.wgsl`.
fn pack_oc4(out_c: usize, in_c: usize, taps: usize, get: impl Fn(usize, usize, usize) -> f32) -> Vec<f32> {
    pack_oc_blocks(4, out_c, in_c, taps, get)
}

/// Convolution weights on the GPU, packed for `conv2d.wgsl` and `conv2d.wgsl [SUBGROUP]`
/// (the same layout).
#[derive(Debug)]
pub struct GpuConv {
    pub out_channels: usize,
    pub in_channels: usize,
    pub kernel: usize,
    packed: GpuTensor,
    bias: GpuTensor,
    /// Per member: (weight offset in vec4s, bias offset).
    offsets: Vec<(usize, usize)>,
}

impl GpuConv {
    /// Both conv shaders' register block: OCB output channels x PX output pixels per
    /// invocation.
    pub const OUT_CHANNEL_BLOCK: usize = 8;
    pub const PIXEL_BLOCK: usize = 4;

    /// The conv shaders' MAX_PROBLEMS: convolutions one dispatch can run.
    pub const MAX_BATCH: usize = 4;

    pub fn upload(ctx: &GpuContext, w: &cpu::ConvWeights, label: &str) -> Result<Self> {
        Self::upload_batch(ctx, &[w], label)
    }

    /// The convolution shader a device with `features` runs: the subgroup one shares each
    /// tap's OUT_CHANNEL_BLOCK weights across lanes, so it needs subgroups at least that wide.
    pub fn shader_for(features: &OptionalFeatures) -> Shader {
        if features.subgroups_of_at_least(Self::OUT_CHANNEL_BLOCK) {
            Shader::Conv2dSubgroup
        } else {
            Shader::Conv2d
        }
    }

    /// Weights of up to MAX_BATCH convolutions with the same shape, in one buffer, for
    /// `Ops::conv2d_batch` (member i's weights start at `offsets[i]`).
    pub fn upload_batch(ctx: &GpuContext, members: &[&cpu::ConvWeights], label: &str) -> Result<Self> {
        let first = *members.first().ok_or_else(|| Error::Invalid(format!("{label}: no convolution")))?;
        if members.len() > Self::MAX_BATCH {
            return Err(Error::shape(format!("{label}: {} convolutions, at most {}", members.len(), Self::MAX_BATCH)));
        }
        let (mut packed, mut bias, mut offsets) = (Vec::new(), Vec::new(), Vec::new());
        for (i, w) in members.iter().enumerate() {
            if (w.out_channels, w.in_channels, w.kernel) != (first.out_channels, first.in_channels, first.kernel) {
                return Err(Error::shape(format!("{label}: member {i} has another shape than member 0")));
            }
            let taps = w.kernel * w.kernel;
            offsets.push((packed.len() / 4, bias.len()));
            packed.extend(pack_oc_blocks(Self::OUT_CHANNEL_BLOCK, w.out_channels, w.in_channels, taps, |o, i, t| {
                w.at(o, i, t / w.kernel, t % w.kernel)
            }));
            bias.extend_from_slice(&w.bias);
        }
        Ok(GpuConv {
            out_channels: first.out_channels,
            in_channels: first.in_channels,
            kernel: first.kernel,
            packed: GpuTensor::from_slice(ctx, &packed, &[packed.len()], &format!("{label}.weight"))?,
            bias: GpuTensor::from_slice(ctx, &bias, &[bias.len()], &format!("{label}.bias"))?,
            offsets,
        })
    }

    /// Convolutions held (1 for `upload`).
    pub fn members(&self) -> usize {
        self.offsets.len()
    }
}

/// Transposed-convolution weights on the GPU, packed for `conv_transpose2d.wgsl`.
#[derive(Debug)]
pub struct GpuConvTranspose {
    pub out_channels: usize,
    pub in_channels: usize,
    pub kernel: usize,
    packed: GpuTensor,
    bias: GpuTensor,
}

impl GpuConvTranspose {
    pub fn upload(ctx: &GpuContext, w: &cpu::ConvTransposeWeights, label: &str) -> Result<Self> {
        let taps = w.kernel * w.kernel;
        let packed = pack_oc4(w.out_channels, w.in_channels, taps, |o, i, t| w.at(i, o, t / w.kernel, t % w.kernel));
        let len = packed.len();
        Ok(GpuConvTranspose {
            out_channels: w.out_channels,
            in_channels: w.in_channels,
            kernel: w.kernel,
            packed: GpuTensor::from_slice(ctx, &packed, &[len], &format!("{label}.weight"))?,
            bias: GpuTensor::from_slice(ctx, &w.bias, &[w.out_channels], &format!("{label}.bias"))?,
        })
    }
}

/// 8-bit interleaved pixels on the GPU (packed four bytes per u32 word).
#[derive(Debug)]
pub struct GpuPixels {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    buffer: wgpu::Buffer,
}

impl GpuPixels {
    pub fn new(ctx: &GpuContext, width: usize, height: usize, channels: usize, label: &str) -> Result<Self> {
        if !(channels == 1 || channels == 3) || width == 0 || height == 0 {
            return Err(Error::shape(format!("{label}: {width}x{height} pixels with {channels} channels")));
        }
        let bytes = (width * height * channels).div_ceil(4) * 4;
        let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        ctx.note_allocation(buffer.size());
        Ok(GpuPixels { width, height, channels, buffer })
    }

    /// Reads the pixels back (tests; the pipeline reads back only its result).
    pub fn download(&self, ctx: &GpuContext) -> Result<Vec<u8>> {
        let bytes = self.buffer.size();
        let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("pixels staging"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(&self.buffer, 0, &staging, 0, bytes);
        ctx.queue.submit([encoder.finish()]);
        let mut out = super::schedule::read_mapped_raw(ctx, &staging, bytes)?;
        out.truncate(self.width * self.height * self.channels);
        Ok(out)
    }

    /// Queues new pixel data (exactly width * height * channels bytes).
    pub fn upload(&self, ctx: &GpuContext, pixels: &[u8]) -> Result<()> {
        let n = self.width * self.height * self.channels;
        if pixels.len() != n {
            return Err(Error::shape(format!(
                "{} bytes for a {}x{}x{} image",
                pixels.len(),
                self.width,
                self.height,
                self.channels
            )));
        }
        let whole = n / 4 * 4;
        if whole > 0 {
            ctx.queue.write_buffer(&self.buffer, 0, &pixels[..whole]);
        }
        if whole < n {
            let mut tail = [0u8; 4];
            tail[..n - whole].copy_from_slice(&pixels[whole..]);
            ctx.queue.write_buffer(&self.buffer, whole as u64, &tail);
        }
        Ok(())
    }
}

// Uniform structs: field for field the `Params` of each shader.

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ConvParams {
    in_channels: u32,
    out_channels: u32,
    count: u32,
    groups: u32,
    problems: [[u32; 4]; 2 * GpuConv::MAX_BATCH],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ConvTransposeParams {
    in_offset: u32,
    in_channels: u32,
    in_height: u32,
    in_width: u32,
    out_offset: u32,
    out_channels: u32,
    out_height: u32,
    out_width: u32,
    kernel: u32,
    stride: u32,
    pad: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct QuadrantPoolParams {
    in_offset: u32,
    height: u32,
    width: u32,
    _pad: u32,
    region: [[u32; 4]; 4],
    pooled: [[u32; 4]; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CostVolumeParams {
    f1_offset: u32,
    f2_offset: u32,
    channels: u32,
    height: u32,
    width: u32,
    out_offset: u32,
    max_disp: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct WarpParams {
    in_offset: u32,
    channels: u32,
    height: u32,
    width: u32,
    flow_offset: u32,
    out_offset: u32,
    flow_scale: f32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ResizeParams {
    in_offset: u32,
    channels: u32,
    in_height: u32,
    in_width: u32,
    out_offset: u32,
    out_height: u32,
    out_width: u32,
    scale_c0: f32,
    scale_c1: f32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ImageParams {
    width: u32,
    height: u32,
    out_offset: u32,
    scale: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CameraRemapParams {
    src_width: u32,
    src_height: u32,
    dst_width: u32,
    dst_height: u32,
    samples: u32,
    words: u32,
    _pad0: u32,
    _pad1: u32,
}

/// Builds dispatches against one context's compiled kernels.
pub struct Ops<'a> {
    pub ctx: &'a GpuContext,
    pub kernels: &'a Kernels,
}

impl<'a> Ops<'a> {
    pub fn new(ctx: &'a GpuContext, kernels: &'a Kernels) -> Self {
        Ops { ctx, kernels }
    }

    pub(super) fn record<P: Pod>(
        &self,
        shader: Shader,
        label: &str,
        params: &P,
        buffers: &[&wgpu::Buffer],
        workgroups: [u32; 3],
    ) -> Result<Dispatch> {
        let pipeline = self.kernels.get(shader).pipeline.clone();
        self.record_with(shader, pipeline, label, params, buffers, workgroups)
    }

    /// `record` on the pipeline of `shader` specialised with `override` constants.
    pub(super) fn record_specialised<P: Pod>(
        &self,
        shader: Shader,
        constants: &[(&'static str, f64)],
        label: &str,
        params: &P,
        buffers: &[&wgpu::Buffer],
        workgroups: [u32; 3],
    ) -> Result<Dispatch> {
        let pipeline = self.kernels.specialised(self.ctx, shader, constants)?;
        self.record_with(shader, pipeline, label, params, buffers, workgroups)
    }

    fn record_with<P: Pod>(
        &self,
        shader: Shader,
        pipeline: wgpu::ComputePipeline,
        label: &str,
        params: &P,
        buffers: &[&wgpu::Buffer],
        workgroups: [u32; 3],
    ) -> Result<Dispatch> {
        let max = self.ctx.limits.max_compute_workgroups_per_dimension;
        if workgroups.iter().any(|&n| n > max) {
            return Err(Error::Gpu(format!(
                "{label}: {workgroups:?} workgroups exceed the adapter's {max} per dimension"
            )));
        }
        let bindings = self.kernels.get(shader).bindings.len();
        if buffers.len() + 1 != bindings {
            return Err(Error::Invalid(format!(
                "{label}: {} buffers for {} with {} storage bindings",
                buffers.len(),
                shader.spec().name,
                bindings - 1
            )));
        }
        let uniform = self.ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::bytes_of(params),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        self.ctx.note_allocation(uniform.size());
        let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() }];
        for (i, b) in buffers.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry { binding: i as u32 + 1, resource: b.as_entire_binding() });
        }
        let bind_group = self.ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &self.kernels.get(shader).layout,
            entries: &entries,
        });
        Ok(Dispatch::new(label, shader, pipeline, bind_group, workgroups))
    }

    /// Convolution of the `in_shape` map at `input` into `output`; returns the dispatch and
    /// the output shape.
    pub fn conv2d(
        &self,
        label: &str,
        spec: &Conv2dSpec,
        w: &GpuConv,
        input: View,
        in_shape: Shape3,
        output: View,
    ) -> Result<(Dispatch, Shape3)> {
        let (d, shapes) = self.conv2d_batch(label, spec, w, &[(input, in_shape, output)])?;
        Ok((d, shapes[0]))
    }

    /// Every member convolution of `w` in one dispatch: member i reads `problems[i].0` (a map
    /// of shape `problems[i].1`) and writes `problems[i].2`. All inputs must be views of one
    /// buffer and all outputs views of one buffer. Returns the output shapes.
    pub fn conv2d_batch(
        &self,
        label: &str,
        spec: &Conv2dSpec,
        w: &GpuConv,
        problems: &[(View, Shape3, View)],
    ) -> Result<(Dispatch, Vec<Shape3>)> {
        if problems.len() != w.members() {
            return Err(Error::shape(format!("{label}: {} problems for {} convolutions", problems.len(), w.members())));
        }
        let mut table = [[0u32; 4]; 2 * GpuConv::MAX_BATCH];
        let (mut shapes, mut flops) = (Vec::new(), 0u64);
        for (i, &(input, in_shape, output)) in problems.iter().enumerate() {
            if in_shape.c != w.in_channels || spec.kernel != w.kernel {
                return Err(Error::shape(format!(
                    "{label}: input {in_shape} for weights [{}, {}, {k}, {k}] with kernel {}",
                    w.out_channels,
                    w.in_channels,
                    spec.kernel,
                    k = w.kernel
                )));
            }
            if input.tensor.buffer != problems[0].0.tensor.buffer || output.tensor.buffer != problems[0].2.tensor.buffer
            {
                return Err(Error::Invalid(format!("{label}: a batch reads one buffer and writes one buffer")));
            }
            let out = Shape3::new(w.out_channels, spec.out_size(in_shape.h)?, spec.out_size(in_shape.w)?);
            input.require(in_shape.len(), label)?;
            output.require(out.len(), label)?;
            let (w_offset, b_offset) = w.offsets[i];
            table[2 * i] = [u(input.offset), u(in_shape.h), u(in_shape.w), u(output.offset)];
            table[2 * i + 1] = [u(out.h), u(out.w), u(w_offset), u(b_offset)];
            flops += 2 * (out.len() * in_shape.c * spec.kernel * spec.kernel) as u64;
            shapes.push(out);
        }
        let groups = w.out_channels.div_ceil(GpuConv::OUT_CHANNEL_BLOCK);
        let params = ConvParams {
            in_channels: u(w.in_channels),
            out_channels: u(w.out_channels),
            count: u(problems.len()),
            groups: u(groups),
            problems: table,
        };
        let (activation, slope) = spec.activation.shader_code();
        let constants = [
            ("KERNEL", spec.kernel as f64),
            ("STRIDE", spec.stride as f64),
            ("DILATION", spec.dilation as f64),
            ("PAD", spec.pad as f64),
            ("ACTIVATION", activation as f64),
            ("SLOPE", slope as f64),
        ];
        // An invocation of the subgroup variant takes PIXEL_BLOCK pixels of the row-major
        // order, one of the other takes PIXEL_BLOCK pixels of a row.
        let shader = GpuConv::shader_for(&self.ctx.features);
        let wg = if shader == Shader::Conv2dSubgroup {
            let pixels = shapes.iter().map(|s| s.h * s.w).max().unwrap_or(0);
            self.kernels.cover(shader, [pixels.div_ceil(GpuConv::PIXEL_BLOCK), 1, groups * problems.len()])
        } else {
            let (max_w, max_h) = shapes.iter().fold((0, 0), |(a, b), s| (a.max(s.w), b.max(s.h)));
            self.kernels.cover(shader, [max_w.div_ceil(GpuConv::PIXEL_BLOCK), max_h, groups * problems.len()])
        };
        let (input, output) = (problems[0].0, problems[0].2);
        let d = self
            .record_specialised(
                shader,
                &constants,
                label,
                &params,
                &[&input.tensor.buffer, &w.packed.buffer, &w.bias.buffer, &output.tensor.buffer],
                wg,
            )?
            .with_flops(flops);
        Ok((d, shapes))
    }

    pub fn conv_transpose2d(
        &self,
        label: &str,
        spec: &ConvTranspose2dSpec,
        w: &GpuConvTranspose,
        input: View,
        in_shape: Shape3,
        output: View,
    ) -> Result<(Dispatch, Shape3)> {
        if in_shape.c != w.in_channels || spec.kernel != w.kernel {
            return Err(Error::shape(format!(
                "{label}: input {in_shape} for transposed weights [{}, {}, {k}, {k}]",
                w.in_channels,
                w.out_channels,
                k = w.kernel
            )));
        }
        let out = Shape3::new(w.out_channels, spec.out_size(in_shape.h)?, spec.out_size(in_shape.w)?);
        input.require(in_shape.len(), label)?;
        output.require(out.len(), label)?;
        let params = ConvTransposeParams {
            in_offset: u(input.offset),
            in_channels: u(in_shape.c),
            in_height: u(in_shape.h),
            in_width: u(in_shape.w),
            out_offset: u(output.offset),
            out_channels: u(out.c),
            out_height: u(out.h),
            out_width: u(out.w),
            kernel: u(spec.kernel),
            stride: u(spec.stride),
            pad: u(spec.pad),
            _pad: 0,
        };
        let wg = self.kernels.cover(Shader::ConvTranspose2d, [out.w, out.h, out.c.div_ceil(4)]);
        let d = self
            .record(
                Shader::ConvTranspose2d,
                label,
                &params,
                &[&input.tensor.buffer, &w.packed.buffer, &w.bias.buffer, &output.tensor.buffer],
                wg,
            )?
            .with_flops(2 * (in_shape.len() * w.out_channels * w.kernel * w.kernel) as u64);
        Ok((d, out))
    }

    /// The fused quadrant split + GAP of a 2 x h x w flow; output laid out as
    /// `layers::quadrant_pool_layout`.
    pub fn quadrant_pool(
        &self,
        label: &str,
        spec: &PoolSpec,
        flow: View,
        h: usize,
        w: usize,
        output: View,
    ) -> Result<Dispatch> {
        let layout = crate::layers::quadrant_pool_layout(h, w, spec)?;
        let regions = crate::layers::quadrants(h, w);
        flow.require(2 * h * w, label)?;
        let total: usize = layout.iter().map(|(s, _)| s.len()).sum();
        output.require(total, label)?;
        let mut params = QuadrantPoolParams {
            in_offset: u(flow.offset),
            height: u(h),
            width: u(w),
            _pad: 0,
            region: [[0; 4]; 4],
            pooled: [[0; 4]; 4],
        };
        let (mut max_h, mut max_w) = (0, 0);
        for q in 0..4 {
            let (r0, c0, rows, cols) = regions[q];
            let (shape, offset) = layout[q];
            params.region[q] = [u(r0), u(c0), u(rows), u(cols)];
            params.pooled[q] = [u(shape.h), u(shape.w), u(output.offset + offset), 0];
            max_h = max_h.max(shape.h);
            max_w = max_w.max(shape.w);
        }
        let constants = [("KERNEL", spec.kernel as f64), ("STRIDE", spec.stride as f64), ("PAD", spec.pad as f64)];
        self.record_specialised(
            Shader::QuadrantPool,
            &constants,
            label,
            &params,
            &[&flow.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::QuadrantPool, [max_w, max_h, 8]),
        )
    }

    /// Correlation of two `shape` maps into (2md+1)^2 channels at `output`.
    pub fn cost_volume(
        &self,
        label: &str,
        f1: View,
        f2: View,
        shape: Shape3,
        max_disp: usize,
        output: View,
    ) -> Result<(Dispatch, Shape3)> {
        if max_disp > 4 || shape.c == 0 {
            return Err(Error::shape(format!("{label}: max displacement {max_disp} (at most 4) over {shape}")));
        }
        let span = 2 * max_disp + 1;
        let out = Shape3::new(span * span, shape.h, shape.w);
        f1.require(shape.len(), label)?;
        f2.require(shape.len(), label)?;
        output.require(out.len(), label)?;
        let params = CostVolumeParams {
            f1_offset: u(f1.offset),
            f2_offset: u(f2.offset),
            channels: u(shape.c),
            height: u(shape.h),
            width: u(shape.w),
            out_offset: u(output.offset),
            max_disp: u(max_disp),
            _pad: 0,
        };
        let d = self
            .record(
                Shader::CostVolume,
                label,
                &params,
                &[&f1.tensor.buffer, &f2.tensor.buffer, &output.tensor.buffer],
                self.kernels.cover(Shader::CostVolume, [shape.w, shape.h, span]),
            )?
            .with_flops(2 * (out.len() * shape.c) as u64);
        Ok((d, out))
    }

    pub fn backward_warp(
        &self,
        label: &str,
        input: View,
        shape: Shape3,
        flow: View,
        flow_scale: f32,
        output: View,
    ) -> Result<Dispatch> {
        input.require(shape.len(), label)?;
        flow.require(2 * shape.plane(), label)?;
        output.require(shape.len(), label)?;
        let params = WarpParams {
            in_offset: u(input.offset),
            channels: u(shape.c),
            height: u(shape.h),
            width: u(shape.w),
            flow_offset: u(flow.offset),
            out_offset: u(output.offset),
            flow_scale,
            _pad: 0,
        };
        self.record(
            Shader::BackwardWarp,
            label,
            &params,
            &[&input.tensor.buffer, &flow.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::BackwardWarp, [shape.w, shape.h, 1]),
        )
    }

    /// Bilinear resize to out_h x out_w; `channel_scale` multiplies channels 0 and 1.
    #[allow(clippy::too_many_arguments)]
    pub fn resize_bilinear(
        &self,
        label: &str,
        input: View,
        in_shape: Shape3,
        out_h: usize,
        out_w: usize,
        channel_scale: [f32; 2],
        output: View,
    ) -> Result<(Dispatch, Shape3)> {
        if in_shape.is_empty() || out_h == 0 || out_w == 0 {
            return Err(Error::shape(format!("{label}: resize of {in_shape} to {out_h}x{out_w}")));
        }
        let out = Shape3::new(in_shape.c, out_h, out_w);
        input.require(in_shape.len(), label)?;
        output.require(out.len(), label)?;
        let params = ResizeParams {
            in_offset: u(input.offset),
            channels: u(in_shape.c),
            in_height: u(in_shape.h),
            in_width: u(in_shape.w),
            out_offset: u(output.offset),
            out_height: u(out_h),
            out_width: u(out_w),
            scale_c0: channel_scale[0],
            scale_c1: channel_scale[1],
            _pad: [0; 3],
        };
        let d = self.record(
            Shader::ResizeBilinear,
            label,
            &params,
            &[&input.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::ResizeBilinear, [out_w, out_h, out.c]),
        )?;
        Ok((d, out))
    }

    /// `source` resampled into `target` through the map's `points` (the map's coordinates,
    /// uploaded: `samples` (x, y) pairs per target pixel); CPU twin `cpu::camera_remap`.
    pub fn camera_remap(
        &self,
        label: &str,
        source: &GpuPixels,
        points: View,
        samples: usize,
        target: &GpuPixels,
    ) -> Result<Dispatch> {
        if source.channels != target.channels || samples == 0 {
            return Err(Error::shape(format!(
                "{label}: {}-channel source, {}-channel target, {samples} samples per pixel",
                source.channels, target.channels
            )));
        }
        points.require(target.width * target.height * samples * 2, label)?;
        let words = (target.width * target.height * target.channels).div_ceil(4);
        let params = CameraRemapParams {
            src_width: u(source.width),
            src_height: u(source.height),
            dst_width: u(target.width),
            dst_height: u(target.height),
            samples: u(samples),
            words: u(words),
            _pad0: 0,
            _pad1: 0,
        };
        self.record_specialised(
            Shader::CameraRemap,
            &[("CHANNELS", source.channels as f64)],
            label,
            &params,
            &[&source.buffer, &points.tensor.buffer, &target.buffer],
            self.kernels.cover(Shader::CameraRemap, [words, 1, 1]),
        )
    }

    /// 8-bit pixels -> float CHW (`order`) times `scale`.
    pub fn image_prepare(
        &self,
        label: &str,
        pixels: &GpuPixels,
        order: PixelOrder,
        scale: f32,
        output: View,
    ) -> Result<(Dispatch, Shape3)> {
        let out = Shape3::new(order.channels(), pixels.height, pixels.width);
        output.require(out.len(), label)?;
        let params =
            ImageParams { width: u(pixels.width), height: u(pixels.height), out_offset: u(output.offset), scale };
        // Channel count and mode specialise the pipeline (see the shader for why).
        let constants = [("SRC_CHANNELS", pixels.channels as f64), ("MODE", order.shader_code() as f64)];
        let d = self.record_specialised(
            Shader::ImagePrepare,
            &constants,
            label,
            &params,
            &[&pixels.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::ImagePrepare, [pixels.width, pixels.height, 1]),
        )?;
        Ok((d, out))
    }
}

/// The Rust side of every `Params` uniform of this file's shaders, for the contract test
/// against naga's reflection of the WGSL structs.
pub(crate) fn params_layouts() -> Vec<(Shader, super::registry::ParamsLayout)> {
    vec![
        (Shader::Conv2d, params_layout!(ConvParams { in_channels, out_channels, count, groups, problems })),
        (Shader::Conv2dSubgroup, params_layout!(ConvParams { in_channels, out_channels, count, groups, problems })),
        (
            Shader::ConvTranspose2d,
            params_layout!(ConvTransposeParams {
                in_offset,
                in_channels,
                in_height,
                in_width,
                out_offset,
                out_channels,
                out_height,
                out_width,
                kernel,
                stride,
                pad,
                _pad
            }),
        ),
        (Shader::QuadrantPool, params_layout!(QuadrantPoolParams { in_offset, height, width, _pad, region, pooled })),
        (
            Shader::CostVolume,
            params_layout!(CostVolumeParams {
                f1_offset,
                f2_offset,
                channels,
                height,
                width,
                out_offset,
                max_disp,
                _pad
            }),
        ),
        (
            Shader::BackwardWarp,
            params_layout!(WarpParams {
                in_offset,
                channels,
                height,
                width,
                flow_offset,
                out_offset,
                flow_scale,
                _pad
            }),
        ),
        (
            Shader::ResizeBilinear,
            params_layout!(ResizeParams {
                in_offset,
                channels,
                in_height,
                in_width,
                out_offset,
                out_height,
                out_width,
                scale_c0,
                scale_c1,
                _pad
            }),
        ),
        (Shader::ImagePrepare, params_layout!(ImageParams { width, height, out_offset, scale })),
        (
            Shader::CameraRemap,
            params_layout!(CameraRemapParams {
                src_width,
                src_height,
                dst_width,
                dst_height,
                samples,
                words,
                _pad0,
                _pad1
            }),
        ),
    ]
}
