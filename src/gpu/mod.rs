//! The GPU side: context, tensors, the shader registry, the op entries and schedules.

pub mod cbam;
pub mod compose;
mod context;
mod dis_ops;
mod flow_ops;
pub mod head;
pub mod ops;
pub mod registry;
mod schedule;
mod tensor;

pub use cbam::GpuCbam;
pub use context::{is_tested_backend, AdapterSummary, ContextOptions, GpuContext, OptionalFeatures};
pub use dis_ops::{GpuPatchInit, MAX_REFINE_SWEEPS};
pub use flow_ops::{MAX_SEARCH_PATCH, MAX_SEARCH_RADIUS};
pub use head::GpuHead;
pub use ops::{GpuConv, GpuConvTranspose, GpuPixels, Ops};
pub use registry::{Kernels, Shader, SHADERS};
pub(crate) use schedule::read_mapped;
pub use schedule::{Dispatch, Profiler, Readback, Schedule};
pub use tensor::{GpuTensor, View};

/// A context with every pipeline compiled: what the models are built on.
pub struct Engine {
    pub ctx: GpuContext,
    pub kernels: Kernels,
}

impl Engine {
    pub fn new() -> crate::Result<Self> {
        Self::with_options(ContextOptions::default())
    }

    /// An engine using only the optional features `options` allows (tests of the fallbacks).
    pub fn with_options(options: ContextOptions) -> crate::Result<Self> {
        let ctx = GpuContext::with_options(options)?;
        let kernels = Kernels::new(&ctx)?;
        Ok(Engine { ctx, kernels })
    }
    pub fn ops(&self) -> Ops<'_> {
        Ops::new(&self.ctx, &self.kernels)
    }
}
