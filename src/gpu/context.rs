//! The one place that creates the wgpu instance, adapter and device.
//!
//! The instance honours `WGPU_BACKEND` and `WGPU_ADAPTER_NAME`; the device is requested
//! with the largest storage-binding and buffer sizes the adapter allows (the models need
//! more than WebGPU's 128 MiB default on real GPUs), and with the optional features the
//! engine can use (timestamp queries for benchmarks, f16 in shaders) only where offered.

use crate::error::{Error, Result};

/// Optional features the engine uses when present; each has a path without it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OptionalFeatures {
    pub timestamp_query: bool,
    pub timestamp_query_inside_passes: bool,
    pub shader_f16: bool,
    /// Subgroup operations in compute shaders (the CBAM channel statistics and the
    /// convolutions use them).
    pub subgroup: bool,
    /// The smallest subgroup the adapter may run (0 without SUBGROUP): the subgroup
    /// convolution needs at least `GpuConv::OUT_CHANNEL_BLOCK` lanes.
    pub subgroup_min_size: u32,
}

impl OptionalFeatures {
    /// Whether subgroup operations are on and every subgroup has at least `lanes` lanes.
    pub fn subgroups_of_at_least(&self, lanes: usize) -> bool {
        self.subgroup && self.subgroup_min_size as usize >= lanes
    }
}

/// What a context may use of the adapter; `default()` takes every optional feature the
/// adapter offers. Tests turn features off to exercise the paths without them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ContextOptions {
    pub subgroup: bool,
}

impl Default for ContextOptions {
    fn default() -> Self {
        ContextOptions { subgroup: true }
    }
}

/// What the adapter is, recorded once for reports and benchmarks.
#[derive(Debug, Clone)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroups_per_dimension: u32,
}

pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub adapter: wgpu::Adapter,
    pub info: AdapterSummary,
    pub features: OptionalFeatures,
    pub limits: wgpu::Limits,
    /// Bytes of every buffer the engine created on this device (GPU memory report).
    allocated: std::sync::atomic::AtomicU64,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext").field("info", &self.info).field("features", &self.features).finish()
    }
}

impl GpuContext {
    /// Creates the context on the adapter chosen by `WGPU_BACKEND` / `WGPU_ADAPTER_NAME`
    /// (or the default high-performance adapter).
    pub fn new() -> Result<Self> {
        Self::with_options(ContextOptions::default())
    }

    /// `new`, using only the optional features `options` allows.
    pub fn with_options(options: ContextOptions) -> Result<Self> {
        pollster::block_on(Self::new_async(options))
    }

    async fn new_async(options: ContextOptions) -> Result<Self> {
        quiet_window_system_probe();
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let wanted_name = std::env::var("WGPU_ADAPTER_NAME").ok().filter(|s| !s.is_empty());
        let adapter = match wanted_name {
            // wgpu's own helper panics when nothing matches; this names what is present instead.
            Some(wanted) => {
                let adapters = instance.enumerate_adapters(wgpu::Backends::all()).await;
                let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
                let needle = wanted.to_lowercase();
                adapters.into_iter().find(|a| a.get_info().name.to_lowercase().contains(&needle)).ok_or_else(|| {
                    Error::NoAdapter {
                        detail: format!(
                            " matching WGPU_ADAPTER_NAME='{wanted}' (adapters present: {})",
                            if names.is_empty() { "none".to_string() } else { names.join(", ") }
                        ),
                    }
                })?
            }
            None => instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::HighPerformance,
                    ..Default::default()
                })
                .await
                .map_err(|e| Error::NoAdapter { detail: format!(" ({e})") })?,
        };
        let adapter_info = adapter.get_info();
        let offered = adapter.features();
        let mut wanted = wgpu::Features::empty();
        for f in
            [wgpu::Features::TIMESTAMP_QUERY, wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES, wgpu::Features::SHADER_F16]
        {
            if offered.contains(f) {
                wanted |= f;
            }
        }
        if options.subgroup && offered.contains(wgpu::Features::SUBGROUP) {
            wanted |= wgpu::Features::SUBGROUP;
        }
        let adapter_limits = adapter.limits();
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: adapter_limits.max_storage_buffer_binding_size,
            max_buffer_size: adapter_limits.max_buffer_size,
            max_storage_buffers_per_shader_stage: adapter_limits.max_storage_buffers_per_shader_stage.max(8),
            max_compute_workgroup_storage_size: adapter_limits.max_compute_workgroup_storage_size,
            ..wgpu::Limits::default()
        };
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("deepavo"),
                required_features: wanted,
                required_limits: limits.clone(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|e| Error::DeviceRequest { adapter: adapter_info.name.clone(), message: e.to_string() })?;
        let info = AdapterSummary {
            name: adapter_info.name.clone(),
            backend: format!("{:?}", adapter_info.backend),
            device_type: format!("{:?}", adapter_info.device_type),
            driver: format!("{} {}", adapter_info.driver, adapter_info.driver_info).trim().to_string(),
            max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
            max_buffer_size: limits.max_buffer_size,
            max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
        };
        let features = OptionalFeatures {
            timestamp_query: wanted.contains(wgpu::Features::TIMESTAMP_QUERY),
            timestamp_query_inside_passes: wanted.contains(wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES),
            shader_f16: wanted.contains(wgpu::Features::SHADER_F16),
            subgroup: wanted.contains(wgpu::Features::SUBGROUP),
            subgroup_min_size: if wanted.contains(wgpu::Features::SUBGROUP) {
                adapter_info.subgroup_min_size
            } else {
                0
            },
        };
        Ok(GpuContext { device, queue, adapter, info, features, limits, allocated: Default::default() })
    }

    /// Records `bytes` of new buffer memory.
    pub(crate) fn note_allocation(&self, bytes: u64) {
        self.allocated.fetch_add(bytes, std::sync::atomic::Ordering::Relaxed);
    }

    /// Bytes of GPU buffers created through the engine so far (every `create_buffer` notes
    /// its size): constant over a sequence's frames, since the frame path creates none.
    pub fn allocated_bytes(&self) -> u64 {
        self.allocated.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Blocks until all submitted work has finished.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(format!("device poll failed: {e}")))
    }

    /// One line describing the adapter, for logs and benchmark reports; it says so when the
    /// backend is one the engine's tests do not run on.
    pub fn describe(&self) -> String {
        let line =
            format!("{} ({}, {}, {})", self.info.name, self.info.backend, self.info.device_type, self.info.driver);
        match self.untested_backend() {
            Some(warning) => format!("{line} [{warning}]"),
            None => line,
        }
    }

    /// A warning when wgpu took a backend the test suite never runs on.
    pub fn untested_backend(&self) -> Option<String> {
        (!is_tested_backend(&self.info.backend)).then(|| {
            format!(
                "warning: the {} backend is not covered by the engine's tests (they run on Vulkan and GL); \
                 compare with --backend cpu before trusting its results",
                self.info.backend
            )
        })
    }
}

/// Whether the engine's GPU tests run on a wgpu backend of this name (`wgpu::Backend`'s
/// Debug name): Vulkan (lavapipe) and GL (llvmpipe through EGL), both in `.ci/test`.
pub fn is_tested_backend(backend: &str) -> bool {
    matches!(backend, "Vulkan" | "Gl")
}

/// The engine is headless, but creating a Vulkan instance makes Mesa's window-system code
/// look for a Wayland compositor, and libwayland prints "error: XDG_RUNTIME_DIR is invalid
/// or not set in the environment." twice when that variable is missing (a healthy headless
/// machine), which users read as deepavo's own error. With neither XDG_RUNTIME_DIR nor
/// WAYLAND_DISPLAY set, WAYLAND_DISPLAY is pointed at an absolute path that does not exist:
/// libwayland then fails to connect without a message. Done once, before the first instance.
fn quiet_window_system_probe() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let unset = |k: &str| std::env::var_os(k).is_none_or(|v| v.is_empty());
        if unset("XDG_RUNTIME_DIR") && unset("WAYLAND_DISPLAY") {
            std::env::set_var("WAYLAND_DISPLAY", "/nonexistent/deepavo-is-headless");
        }
    });
}
