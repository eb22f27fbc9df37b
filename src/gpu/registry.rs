//! The shader registry: every stage's WGSL entry file in `shaders/` and the defines of
//! its variant, composed with the shared modules (`compose`). Nothing about a shader's
//! interface is written twice: its bindings, workgroup size and `Params` layout are read
//! from the composed module by naga when the context compiles it, and a test checks the
//! Rust `Params` structs against those layouts.

use super::compose::compose;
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
    CameraRemap,
    PyramidDown,
    ImageGradient,
    Tvl1Warp,
    Tvl1UpdateU,
    Tvl1UpdateP,
    MedianFilter,
    FlowSearch,
    DisPatchSearch,
    DisPropagate,
    DisDensify,
    DisRefine,
    DisLucasKanade,
    FlowUpsample,
}

pub struct ShaderSpec {
    pub shader: Shader,
    /// What labels, errors and benchmarks call it: the file, and the defines if any.
    pub name: &'static str,
    /// The entry file in `shaders/`.
    pub file: &'static str,
    pub source: &'static str,
    /// The `#ifdef` defines of this variant.
    pub defines: &'static [&'static str],
    /// Uses subgroup operations: compiled only on a device with SUBGROUP, and every use has
    /// a fallback shader.
    pub subgroup: bool,
}

impl ShaderSpec {
    /// The WGSL that naga and wgpu compile: the entry file with its imports and defines.
    pub fn composed(&self) -> Result<String> {
        compose(self.name, self.source, self.defines)
    }
}

macro_rules! spec {
    ($shader:ident, $file:literal) => {
        ShaderSpec {
            shader: Shader::$shader,
            name: $file,
            file: $file,
            source: include_str!(concat!("../../shaders/", $file)),
            defines: &[],
            subgroup: false,
        }
    };
    ($shader:ident, $file:literal, subgroup) => {
        ShaderSpec {
            shader: Shader::$shader,
            name: concat!($file, " [SUBGROUP]"),
            file: $file,
            source: include_str!(concat!("../../shaders/", $file)),
            defines: &["SUBGROUP"],
            subgroup: true,
        }
    };
}

/// Every shader of the engine, in `Shader` order.
pub const SHADERS: &[ShaderSpec] = &[
    spec!(Conv2d, "conv2d.wgsl"),
    spec!(Conv2dSubgroup, "conv2d.wgsl", subgroup),
    spec!(ConvTranspose2d, "conv_transpose2d.wgsl"),
    spec!(QuadrantPool, "quadrant_pool.wgsl"),
    spec!(CbamChannelPool, "cbam_channel_pool.wgsl"),
    spec!(CbamChannelPoolSubgroup, "cbam_channel_pool.wgsl", subgroup),
    spec!(CbamGateSpatialPool, "cbam_gate_spatial_pool.wgsl"),
    spec!(CbamGatePool, "cbam_gate_pool.wgsl"),
    spec!(FullyConnected, "fully_connected.wgsl"),
    spec!(FullyConnectedSubgroup, "fully_connected.wgsl", subgroup),
    spec!(FcReduce, "fc_reduce.wgsl"),
    spec!(CostVolume, "cost_volume.wgsl"),
    spec!(BackwardWarp, "backward_warp.wgsl"),
    spec!(ResizeBilinear, "resize_bilinear.wgsl"),
    spec!(ImagePrepare, "image_prepare.wgsl"),
    spec!(CameraRemap, "camera_remap.wgsl"),
    spec!(PyramidDown, "pyramid_down.wgsl"),
    spec!(ImageGradient, "image_gradient.wgsl"),
    spec!(Tvl1Warp, "tvl1_warp.wgsl"),
    spec!(Tvl1UpdateU, "tvl1_update_u.wgsl"),
    spec!(Tvl1UpdateP, "tvl1_update_p.wgsl"),
    spec!(MedianFilter, "median_filter.wgsl"),
    spec!(FlowSearch, "flow_search.wgsl"),
    spec!(DisPatchSearch, "dis_patch_search.wgsl"),
    spec!(DisPropagate, "dis_propagate.wgsl"),
    spec!(DisDensify, "dis_densify.wgsl"),
    spec!(DisRefine, "dis_refine.wgsl"),
    spec!(DisLucasKanade, "dis_lucas_kanade.wgsl"),
    spec!(FlowUpsample, "flow_upsample.wgsl"),
];

impl Shader {
    pub fn spec(self) -> &'static ShaderSpec {
        SHADERS.iter().find(|s| s.shader == self).expect("every Shader has a spec")
    }
}

/// Composes one shader and parses and validates it with naga (all validation flags and
/// capabilities the engine may use), returning the composed source and its module, or
/// naga's message on failure.
pub fn validate(spec: &ShaderSpec) -> Result<(String, naga::Module)> {
    let source = spec.composed()?;
    let shader_error = |message| Error::Shader { shader: spec.name.to_string(), message };
    let module = naga::front::wgsl::parse_str(&source).map_err(|e| shader_error(e.emit_to_string(&source)))?;
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .map_err(|e| shader_error(e.emit_to_string(&source)))?;
    Ok((source, module))
}

/// The bindings of group 0 in binding order, read from the module; an error unless they
/// are numbered 0, 1, 2... with nothing in another group (the layout the ops bind).
pub fn reflect_bindings(name: &str, module: &naga::Module) -> Result<Vec<Binding>> {
    let mut found: Vec<(u32, u32, Binding)> = Vec::new();
    for (_, var) in module.global_variables.iter() {
        let Some(rb) = var.binding.as_ref() else { continue };
        let kind = match var.space {
            naga::AddressSpace::Uniform => Binding::Uniform,
            naga::AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE) => Binding::ReadWrite,
            naga::AddressSpace::Storage { .. } => Binding::ReadOnly,
            other => {
                return Err(Error::Shader {
                    shader: name.to_string(),
                    message: format!("binding {} is in {other:?}; the engine binds buffers only", rb.binding),
                })
            }
        };
        found.push((rb.group, rb.binding, kind));
    }
    found.sort_by_key(|b| (b.0, b.1));
    for (i, &(group, binding, _)) in found.iter().enumerate() {
        if group != 0 || binding != i as u32 {
            return Err(Error::Shader {
                shader: name.to_string(),
                message: format!("bindings must be @group(0) @binding(0, 1, 2...); found @group({group}) @binding({binding}) as number {i}"),
            });
        }
    }
    if found.first().map(|b| b.2) != Some(Binding::Uniform) {
        return Err(Error::Shader {
            shader: name.to_string(),
            message: "binding 0 must be the Params uniform".to_string(),
        });
    }
    Ok(found.into_iter().map(|b| b.2).collect())
}

/// The entry point `main`'s workgroup size, read from the module.
pub fn reflect_workgroup_size(name: &str, module: &naga::Module) -> Result<[u32; 3]> {
    let entry = module
        .entry_points
        .iter()
        .find(|e| e.name == "main")
        .ok_or_else(|| Error::Shader { shader: name.to_string(), message: "no entry point `main`".to_string() })?;
    if entry.workgroup_size_overrides.is_some() {
        return Err(Error::Shader {
            shader: name.to_string(),
            message: "the workgroup size must be constant (the dispatch arithmetic reads it)".to_string(),
        });
    }
    Ok(entry.workgroup_size)
}

/// A compiled shader: its pipeline (override constants at their WGSL defaults), its
/// bind-group layout, and what it takes to build specialised pipelines of it.
#[derive(Debug)]
pub struct Kernel {
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    /// The bindings naga read from the shader, Params uniform first.
    pub bindings: Vec<Binding>,
    /// The workgroup size naga read from the shader.
    pub workgroup_size: [u32; 3],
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

    /// The workgroups that cover `invocations` (one invocation per item along each axis)
    /// with the shader's workgroup size, as naga read it from the shader.
    pub fn cover(&self, shader: Shader, invocations: [usize; 3]) -> [u32; 3] {
        let size = self.get(shader).workgroup_size;
        std::array::from_fn(|i| (invocations[i] as u32).div_ceil(size[i]))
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
        let file = shader.spec().name;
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
    let (source, module) = validate(spec)?;
    let bindings = reflect_bindings(spec.name, &module)?;
    let workgroup_size = reflect_workgroup_size(spec.name, &module)?;
    let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings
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
    let label = Some(spec.name);
    let layout = ctx.device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label, entries: &entries });
    let pipeline_layout = ctx.device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label,
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let scope = ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let module = ctx
        .device
        .create_shader_module(wgpu::ShaderModuleDescriptor { label, source: wgpu::ShaderSource::Wgsl(source.into()) });
    let pipeline = ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label,
        layout: Some(&pipeline_layout),
        module: &module,
        entry_point: Some("main"),
        compilation_options: Default::default(),
        cache: None,
    });
    if let Some(err) = pollster::block_on(scope.pop()) {
        return Err(Error::Shader { shader: spec.name.to_string(), message: err.to_string() });
    }
    Ok(Kernel { pipeline, layout, bindings, workgroup_size, pipeline_layout, module })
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
