//! The shader registry: every WGSL file in `shaders/`, its entry point and the binding list
//! that mirrors the shader's `@group(0) @binding(i)` declarations. Pipelines are created
//! once per context with explicit layouts built from these lists; a test checks each list
//! against what naga reads from the shader.

use super::GpuContext;
use crate::error::{Error, Result};

/// The resource kind of one binding, in binding-index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Binding {
    Uniform,
    ReadOnly,
    ReadWrite,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Shader {
    Conv2d,
    Conv2dSubgroup,
    ConvTranspose2d,
    QuadrantPool,
    CbamChannelPool,
    CbamChannelPoolSubgroup,
    CbamGateSpatialPool,
    CbamGatePool,
    FullyConnected,
    FullyConnectedSubgroup,
    FcReduce,
    CostVolume,
    BackwardWarp,
    ResizeBilinear,
    ImagePrepare,
    PyramidDown,
    ImageGradient,
    Tvl1Warp,
    Tvl1UpdateU,
    Tvl1UpdateP,
    MedianFilter,
    FlowSearch,
    DisPatchSearch,
    DisDensify,
    DisRefine,
    FlowUpsample,
}

pub struct ShaderSpec {
    pub shader: Shader,
    pub file: &'static str,
    pub source: &'static str,
    pub bindings: &'static [Binding],
    /// Uses subgroup operations: compiled only on a device with SUBGROUP, and every use has
    /// a fallback shader.
    pub subgroup: bool,
}

use Binding::{ReadOnly as R, ReadWrite as W, Uniform as U};

macro_rules! spec {
    ($shader:ident, $file:literal, [$($b:expr),*]) => {
        spec!($shader, $file, [$($b),*], false)
    };
    ($shader:ident, $file:literal, [$($b:expr),*], $subgroup:expr) => {
        ShaderSpec {
            shader: Shader::$shader,
            file: $file,
            source: include_str!(concat!("../../shaders/", $file)),
            bindings: &[$($b),*],
            subgroup: $subgroup,
        }
    };
}

/// Every shader of the engine, in `Shader` order.
pub const SHADERS: &[ShaderSpec] = &[
    spec!(Conv2d, "conv2d.wgsl", [U, W, R, R, W]),
    spec!(Conv2dSubgroup, "conv2d_subgroup.wgsl", [U, W, R, R, W], true),
    spec!(ConvTranspose2d, "conv_transpose2d.wgsl", [U, R, R, R, W]),
    spec!(QuadrantPool, "quadrant_pool.wgsl", [U, R, W]),
    spec!(CbamChannelPool, "cbam_channel_pool.wgsl", [U, R, W]),
    spec!(CbamChannelPoolSubgroup, "cbam_channel_pool_subgroup.wgsl", [U, R, W], true),
    spec!(CbamGateSpatialPool, "cbam_gate_spatial_pool.wgsl", [U, R, R, R, W, W]),
    spec!(CbamGatePool, "cbam_gate_pool.wgsl", [U, R, R, R, R, W]),
    spec!(FullyConnected, "fully_connected.wgsl", [U, R, R, R, R, W]),
    spec!(FullyConnectedSubgroup, "fully_connected_subgroup.wgsl", [U, R, R, R, R, W], true),
    spec!(FcReduce, "fc_reduce.wgsl", [U, R, R, W]),
    spec!(CostVolume, "cost_volume.wgsl", [U, W, R, W]),
    spec!(BackwardWarp, "backward_warp.wgsl", [U, R, R, W]),
    spec!(ResizeBilinear, "resize_bilinear.wgsl", [U, R, W]),
    spec!(ImagePrepare, "image_prepare.wgsl", [U, R, W]),
    spec!(PyramidDown, "pyramid_down.wgsl", [U, R, W]),
    spec!(ImageGradient, "image_gradient.wgsl", [U, R, W]),
    spec!(Tvl1Warp, "tvl1_warp.wgsl", [U, R, R, R, R, W]),
    spec!(Tvl1UpdateU, "tvl1_update_u.wgsl", [U, R, R, W]),
    spec!(Tvl1UpdateP, "tvl1_update_p.wgsl", [U, R, W]),
    spec!(MedianFilter, "median_filter.wgsl", [U, R, W]),
    spec!(FlowSearch, "flow_search.wgsl", [U, R, R, R, W]),
    spec!(DisPatchSearch, "dis_patch_search.wgsl", [U, R, R, R, R, W]),
    spec!(DisDensify, "dis_densify.wgsl", [U, R, R, R, W]),
    spec!(DisRefine, "dis_refine.wgsl", [U, R, R, R, R, R, W]),
    spec!(FlowUpsample, "flow_upsample.wgsl", [U, R, W]),
];

impl Shader {
    pub fn spec(self) -> &'static ShaderSpec {
        SHADERS.iter().find(|s| s.shader == self).expect("every Shader has a spec")
    }
}

/// Parses and validates one shader with naga (all validation flags and capabilities the
/// engine may use), returning naga's message on failure.
pub fn validate(spec: &ShaderSpec) -> Result<naga::Module> {
    let module = naga::front::wgsl::parse_str(spec.source)
        .map_err(|e| Error::Shader { shader: spec.file.to_string(), message: e.emit_to_string(spec.source) })?;
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .map_err(|e| Error::Shader { shader: spec.file.to_string(), message: e.emit_to_string(spec.source) })?;
    Ok(module)
}

/// The binding list naga reads from a shader, for comparison with the registry.
pub fn reflect_bindings(module: &naga::Module) -> Vec<(u32, Binding)> {
    let mut out: Vec<(u32, Binding)> = module
        .global_variables
        .iter()
        .filter_map(|(_, var)| {
            let rb = var.binding.as_ref()?;
            let kind = match var.space {
                naga::AddressSpace::Uniform => Binding::Uniform,
                naga::AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE) => {
                    Binding::ReadWrite
                }
                naga::AddressSpace::Storage { .. } => Binding::ReadOnly,
                _ => return None,
            };
            Some((rb.group * 1000 + rb.binding, kind))
        })
        .collect();
    out.sort_by_key(|b| b.0);
    out
}

/// A compiled shader: its pipeline (override constants at their WGSL defaults), its
/// bind-group layout, and what it takes to build specialised pipelines of it.
#[derive(Debug)]
pub struct Kernel {
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    module: wgpu::ShaderModule,
}

/// A pipeline specialised with `override` constants: (shader, [(name, value)]).
type SpecialisedKey = (Shader, Vec<(&'static str, u64)>);

/// All pipelines of the engine, compiled once per context; specialised pipelines are
/// compiled on first use and shared by every dispatch with the same constants.
#[derive(Debug)]
pub struct Kernels {
    kernels: Vec<(Shader, Kernel)>,
    specialised: std::sync::Mutex<std::collections::HashMap<SpecialisedKey, wgpu::ComputePipeline>>,
}

impl Kernels {
    pub fn new(ctx: &GpuContext) -> Result<Self> {
        let mut kernels = Vec::with_capacity(SHADERS.len());
        for spec in SHADERS.iter().filter(|s| !s.subgroup || ctx.features.subgroup) {
            kernels.push((spec.shader, compile(ctx, spec)?));
        }
        Ok(Kernels { kernels, specialised: Default::default() })
    }

    pub fn get(&self, shader: Shader) -> &Kernel {
        &self
            .kernels
            .iter()
            .find(|(s, _)| *s == shader)
            .expect("every shader is compiled, those with subgroups where the device has them")
            .1
    }

    /// The pipeline of `shader` with its `override` constants set to `constants`
    /// (compiled once per distinct set; it shares the shader's bind-group layout).
    pub fn specialised(
        &self,
        ctx: &GpuContext,
        shader: Shader,
        constants: &[(&'static str, f64)],
    ) -> Result<wgpu::ComputePipeline> {
        let key: SpecialisedKey = (shader, constants.iter().map(|(k, v)| (*k, v.to_bits())).collect());
        let mut cache = self.specialised.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(p) = cache.get(&key) {
            return Ok(p.clone());
        }
        let kernel = self.get(shader);
        let file = shader.spec().file;
        let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let pipeline = ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(file),
            layout: Some(&kernel.pipeline_layout),
            module: &kernel.module,
            entry_point: Some("main"),
            compilation_options: wgpu::PipelineCompilationOptions { constants, ..Default::default() },
            cache: None,
        });
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(Error::Shader { shader: file.to_string(), message: format!("{constants:?}: {err}") });
        }
        cache.insert(key, pipeline.clone());
        Ok(pipeline)
    }
}

fn compile(ctx: &GpuContext, spec: &ShaderSpec) -> Result<Kernel> {
    let entries: Vec<wgpu::BindGroupLayoutEntry> = spec
        .bindings
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupLayoutEntry {
            binding: i as u32,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match b {
                    Binding::Uniform => wgpu::BufferBindingType::Uniform,
                    Binding::ReadOnly => wgpu::BufferBindingType::Storage { read_only: true },
                    Binding::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        })
        .collect();
    let layout = ctx
        .device
        .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(spec.file), entries: &entries });
    let pipeline_layout = ctx.device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(spec.file),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let module = ctx.device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(spec.file),
        source: wgpu::ShaderSource::Wgsl(spec.source.into()),
    });
    let pipeline = ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(spec.file),
        layout: Some(&pipeline_layout),
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    if let Some(err) = pollster::block_on(scope.pop()) {
        return Err(Error::Shader { shader: spec.file.to_string(), message: err.to_string() });
    }
    Ok(Kernel { pipeline, layout, pipeline_layout, module })
}

/// Offsets and sizes of a Rust `Params` struct's fields (name, offset, size) and its size:
/// what the WGSL `Params` of the same shader must have.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamsLayout {
    pub size: usize,
    pub fields: Vec<(&'static str, usize, usize)>,
}

/// `params_layout!(Struct { field, ... })`: the struct's `ParamsLayout`.
macro_rules! params_layout {
    ($ty:ident { $($field:ident),* $(,)? }) => {{
        let zero = <$ty as bytemuck::Zeroable>::zeroed();
        $crate::gpu::registry::ParamsLayout {
            size: std::mem::size_of::<$ty>(),
            fields: vec![$((stringify!($field), std::mem::offset_of!($ty, $field), std::mem::size_of_val(&zero.$field))),*],
        }
    }};
}
pub(crate) use params_layout;

/// Every shader's Rust `Params` layout.
pub fn params_layouts() -> Vec<(Shader, ParamsLayout)> {
    let mut all = super::ops::params_layouts();
    all.extend(super::cbam::params_layouts());
    all.extend(super::flow_ops::params_layouts());
    all.extend(super::dis_ops::params_layouts());
    all.extend(super::head::params_layouts());
    all
}

/// A WGSL struct's size and its members' (name, offset, size).
pub type ReflectedParams = (usize, Vec<(String, usize, usize)>);

/// The layout naga computes for the shader's uniform (binding 0) struct.
pub fn reflect_params(module: &naga::Module) -> Option<ReflectedParams> {
    let var = module.global_variables.iter().map(|(_, v)| v).find(|v| {
        v.space == naga::AddressSpace::Uniform && v.binding.as_ref().is_some_and(|b| b.group == 0 && b.binding == 0)
    })?;
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).ok()?;
    match &module.types[var.ty].inner {
        naga::TypeInner::Struct { members, span } => Some((
            *span as usize,
            members
                .iter()
                .map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize, layouter[m.ty].size as usize))
                .collect(),
        )),
        _ => None,
    }
}
