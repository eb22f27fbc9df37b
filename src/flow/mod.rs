//! Optical flow front ends. Every front end produces the same contract: a dense 2 x H x W
//! flow in pixels from frame t-1 to frame t (channel 0 = u, +x right; channel 1 = v, +y
//! down) that stays on the GPU for the pose network.
//!
//! - `dis`: weight-free dense inverse search (the default, no weights needed).
//! - `classical`: weight-free coarse-to-fine TV-L1 (`--method tvl1`).
//! - PWC-Net (`crate::model::pwc::PwcGpu`) when its weights are given.
//!
//! `FlowConfig` is the one description of a weight-free flow: what `deepavo flow`, `run`,
//! `features`, the bindings and a model's `flow` metadata name.

pub mod classical;
pub mod dis;
pub mod pyramid;

use crate::camera::CameraMap;
use crate::cpu::Tensor;
use crate::error::{Error, Result};
use crate::gpu::{Engine, GpuContext, GpuTensor, Schedule, View};
use crate::layers::Shape3;
use classical::{ClassicalConfig, ClassicalFlowGpu, ClassicalPreset};
use dis::{DisConfig, DisFlowGpu};
use pyramid::{FramePyramid, GpuPyramids};

/// A weight-free flow and its parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum FlowConfig {
    /// Dense inverse search (the default).
    Dis(DisConfig),
    /// Coarse-to-fine TV-L1.
    Tvl1(ClassicalConfig),
}

impl Default for FlowConfig {
    fn default() -> Self {
        FlowConfig::Dis(DisConfig::default())
    }
}

/// The named weight-free settings (`deepavo flow --method/--preset`, the bindings).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum FlowSetting {
    /// Dense inverse search with its default parameters (the default flow).
    #[default]
    Dis,
    /// TV-L1, the `odometry` preset (solved at a quarter of the resolution).
    Odometry,
    /// TV-L1, the `accurate` preset (full resolution, 5 warps of 30 iterations).
    Accurate,
}

impl FlowSetting {
    pub fn config(self) -> FlowConfig {
        match self {
            FlowSetting::Dis => FlowConfig::default(),
            FlowSetting::Odometry => FlowConfig::Tvl1(ClassicalPreset::Odometry.config()),
            FlowSetting::Accurate => FlowConfig::Tvl1(ClassicalPreset::Accurate.config()),
        }
    }
    /// Parses a setting name, listing the names when it is none of them.
    pub fn parse(name: &str) -> Result<Self> {
        crate::error::parse_choice("flow setting", name)
    }
    pub fn name(self) -> &'static str {
        match self {
            FlowSetting::Dis => "dis",
            FlowSetting::Odometry => "odometry",
            FlowSetting::Accurate => "accurate",
        }
    }
}

impl FlowConfig {
    pub fn validate(&self) -> Result<()> {
        match self {
            FlowConfig::Dis(c) => c.validate(),
            FlowConfig::Tvl1(c) => c.validate(),
        }
    }

    /// The method's name: "dis" or "tvl1".
    pub fn method(&self) -> &'static str {
        match self {
            FlowConfig::Dis(_) => "dis",
            FlowConfig::Tvl1(_) => "tvl1",
        }
    }

    /// (height, width) of each pyramid level, finest first.
    pub fn level_sizes(&self, height: usize, width: usize) -> Result<Vec<(usize, usize)>> {
        match self {
            FlowConfig::Dis(c) => c.level_sizes(height, width),
            FlowConfig::Tvl1(c) => c.level_sizes(height, width),
        }
    }

    /// Whether the solver reads the gradient of pyramid level `l`.
    pub fn reads_gradient(&self, l: usize) -> bool {
        match self {
            FlowConfig::Dis(c) => c.reads_gradient(l),
            FlowConfig::Tvl1(c) => l >= c.finest_level,
        }
    }

    /// One line, `method key=value ...`: what a model's `flow` metadata stores.
    pub fn to_spec(&self) -> String {
        match self {
            FlowConfig::Dis(c) => c.to_spec(),
            FlowConfig::Tvl1(c) => c.to_spec(),
        }
    }

    /// Parses `to_spec` output ("dis ..." or "classical ..."), naming what is wrong.
    pub fn from_spec(spec: &str) -> Result<Self> {
        match spec.split_whitespace().next() {
            Some("dis") => DisConfig::from_spec(spec).map(FlowConfig::Dis),
            Some("classical") => ClassicalConfig::from_spec(spec).map(FlowConfig::Tvl1),
            _ => Err(Error::Invalid(format!("flow spec '{spec}' starts with neither 'dis' nor 'classical'"))),
        }
    }

    /// This configuration with `settings` (`KEY=VALUE` each, a key of its `to_spec` line)
    /// applied through the spec, so the keys and their checks are the spec's; the error
    /// names a bad one.
    pub fn with_settings<S: AsRef<str>>(&self, settings: &[S]) -> Result<Self> {
        if settings.is_empty() {
            return Ok(self.clone());
        }
        for kv in settings.iter().map(AsRef::as_ref) {
            let one_pair = kv.split_whitespace().count() == 1 && kv.split_once('=').is_some_and(|(k, _)| !k.is_empty());
            if !one_pair {
                return Err(Error::Invalid(format!("flow setting '{kv}': expected KEY=VALUE")));
            }
        }
        let settings: Vec<&str> = settings.iter().map(AsRef::as_ref).collect();
        Self::from_spec(&format!("{} {}", self.to_spec(), settings.join(" ")))
    }

    /// The per-frame part on the CPU.
    pub fn frame_pyramid_cpu(&self, grey: &Tensor) -> Result<FramePyramid> {
        let levels = self.level_sizes(grey.shape.h, grey.shape.w)?.len();
        pyramid::frame_pyramid_cpu(grey, levels, |l| self.reads_gradient(l))
    }

    /// The flow from frame 0 to frame 1 on the CPU.
    pub fn flow_cpu(&self, f0: &FramePyramid, f1: &FramePyramid) -> Result<Tensor> {
        match self {
            FlowConfig::Dis(c) => dis::dis_flow_cpu(c, f0, f1),
            FlowConfig::Tvl1(c) => classical::classical_flow_cpu(c, f0, f1),
        }
    }

    /// The GPU stage for `width` x `height` frames with `channels` bytes per pixel.
    pub fn gpu_stage(
        &self,
        engine: &Engine,
        width: usize,
        height: usize,
        channels: usize,
    ) -> Result<Box<dyn FlowStage + Send>> {
        Ok(match self {
            FlowConfig::Dis(c) => Box::new(DisFlowGpu::new(engine, c, width, height, channels)?),
            FlowConfig::Tvl1(c) => Box::new(ClassicalFlowGpu::new(engine, c, width, height, channels)?),
        })
    }
}

/// The flow between two frames (interleaved 8-bit pixels, `channels` per pixel) as a
/// 2 x H x W field: on the GPU when `engine` is given, else on the CPU backend. The one
/// pair entry the CLI, the demo and the bindings share.
pub fn flow_pair(
    engine: Option<&Engine>,
    config: &FlowConfig,
    first: &[u8],
    second: &[u8],
    (width, height): (usize, usize),
    channels: usize,
) -> Result<Tensor> {
    match engine {
        Some(engine) => {
            let mut stage = config.gpu_stage(engine, width, height, channels)?;
            stage.compute_pair(&engine.ctx, first, second)?;
            let data = stage.flow().download(&engine.ctx)?;
            Ok(Tensor::from_vec(Shape3::new(2, height, width), data))
        }
        // One hand-over to the rayon workers for the whole pair (each stage's own would be
        // run in place there).
        None => crate::cpu::on_worker(|| {
            let p0 = config.frame_pyramid_cpu(&grey_from_pixels(first, width, height, channels)?)?;
            let p1 = config.frame_pyramid_cpu(&grey_from_pixels(second, width, height, channels)?)?;
            config.flow_cpu(&p0, &p1)
        }),
    }
}

/// Grey 0..255 image from interleaved 8-bit pixels (1 or 3 channels), as the GPU path
/// prepares it.
pub fn grey_from_pixels(pixels: &[u8], width: usize, height: usize, channels: usize) -> Result<Tensor> {
    crate::cpu::prepare_image(pixels, width, height, channels, crate::cpu::PixelOrder::Grey, 1.0)
}

/// A streaming flow front end: frames are pushed one at a time, per-frame work (pyramids,
/// gradients, features) is done once per frame and reused by the next pair.
pub trait FlowStage {
    /// Image size the stage takes (and the size of its flow).
    fn size(&self) -> (usize, usize);
    /// Uploads one frame (interleaved 8-bit pixels with the stage's channel count) and
    /// records its work into `encoder`. Returns true when a flow (previous frame -> this
    /// frame) is recorded too, i.e. from the second frame on.
    fn encode_frame(&mut self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, pixels: &[u8]) -> Result<bool>;
    /// The flow buffer (2 x H x W), valid after the submit of a frame that returned true.
    fn flow(&self) -> View<'_>;
    /// Forgets the previous frame (the next frame starts a new sequence).
    fn reset(&mut self);
    /// Takes frames of `map.source` from now on and resamples them into the stage's camera
    /// on the GPU; false when the stage cannot (the caller resamples on the CPU,
    /// `cpu::camera_remap`, and keeps pushing frames of the stage's size).
    fn set_camera(&mut self, _engine: &Engine, _map: &CameraMap) -> Result<bool> {
        Ok(false)
    }

    /// The flow between two frames in one submit (one-off use: `flow_pair`, tests).
    fn compute_pair(&mut self, ctx: &GpuContext, first: &[u8], second: &[u8]) -> Result<()> {
        self.reset();
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        self.encode_frame(ctx, &mut encoder, first)?;
        self.encode_frame(ctx, &mut encoder, second)?;
        ctx.queue.submit([encoder.finish()]);
        ctx.wait()
    }
}

/// A weight-free flow on the GPU: the per-frame part (`GpuPyramids`), one pair schedule
/// recorded per slot parity (the previous frame in slot 1 - s, the current one in slot s)
/// and the output flow. Each method records its own schedules (`DisFlowGpu::new`,
/// `ClassicalFlowGpu::new`); streaming is the same for both.
pub struct GpuFlowStage<C> {
    config: C,
    pyramids: GpuPyramids,
    pair_schedules: [Schedule; 2],
    output: GpuTensor,
}

impl<C> GpuFlowStage<C> {
    pub(crate) fn from_parts(
        config: C,
        pyramids: GpuPyramids,
        pair_schedules: [Schedule; 2],
        output: GpuTensor,
    ) -> Self {
        GpuFlowStage { config, pyramids, pair_schedules, output }
    }

    pub fn config(&self) -> &C {
        &self.config
    }

    /// The schedules of one frame (frame part, pair part), for profiling and counting.
    pub fn schedules(&self) -> (&Schedule, &Schedule) {
        (self.pyramids.frame_schedule(), &self.pair_schedules[0])
    }

    /// The grey pyramid level `l` of the most recent frame (tests).
    pub fn latest_level(&self, l: usize) -> Option<&GpuTensor> {
        self.pyramids.latest().map(|slot| &slot.levels[l])
    }
}

impl<C: Send> FlowStage for GpuFlowStage<C> {
    fn size(&self) -> (usize, usize) {
        self.pyramids.size()
    }

    fn encode_frame(&mut self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, pixels: &[u8]) -> Result<bool> {
        let (slot, has_pair) = self.pyramids.encode_frame(ctx, encoder, pixels)?;
        if has_pair {
            self.pair_schedules[slot].encode(encoder);
        }
        Ok(has_pair)
    }

    fn flow(&self) -> View<'_> {
        self.output.view()
    }

    fn reset(&mut self) {
        self.pyramids.reset();
    }

    fn set_camera(&mut self, engine: &Engine, map: &CameraMap) -> Result<bool> {
        self.pyramids.set_camera(engine, map)?;
        Ok(true)
    }
}

impl FlowStage for crate::model::pwc::PwcGpu {
    fn size(&self) -> (usize, usize) {
        (self.geometry().width, self.geometry().height)
    }
    fn encode_frame(&mut self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, pixels: &[u8]) -> Result<bool> {
        self.push_frame(ctx, encoder, pixels)
    }
    fn flow(&self) -> View<'_> {
        crate::model::pwc::PwcGpu::flow(self)
    }
    fn reset(&mut self) {
        crate::model::pwc::PwcGpu::reset(self)
    }
}
