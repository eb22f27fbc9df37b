//! The per-frame pipeline: frame -> flow front end -> pose network -> (Δp, Δφ), on the GPU
//! (one encoder and one submit per frame, 8 bytes read back) or on the CPU reference when
//! no adapter exists. The trajectory integration is the caller's (`odometry`).

use crate::error::{Error, Result};
use crate::flow::classical::{
    classical_flow_cpu, frame_pyramid_cpu, grey_from_pixels, ClassicalConfig, ClassicalFlowGpu, FramePyramid,
};
use crate::flow::FlowStage;
use crate::gpu::Engine;
use crate::model::pose::{forward_cpu, FlowSource, PoseGpu, PoseOutput, PoseWeights};

/// Frames in, one pose step per frame pair out.
pub trait Odometer {
    /// Pushes one RGB8 frame of the model's input size; returns the step from the previous
    /// frame (None for the first frame).
    fn push_frame(&mut self, rgb: &[u8]) -> Result<Option<PoseOutput>>;
    /// Which backend and adapter run it.
    fn describe(&self) -> String;
    /// Starts a new sequence.
    fn reset(&mut self);
}

pub struct GpuOdometer<'e> {
    engine: &'e Engine,
    flow: Box<dyn FlowStage + 'e>,
    pose: PoseGpu,
    flow_name: String,
}

impl<'e> GpuOdometer<'e> {
    /// Builds the pipeline around any flow stage whose size is the model's input size.
    pub fn new(
        engine: &'e Engine,
        flow: Box<dyn FlowStage + 'e>,
        flow_name: &str,
        weights: &PoseWeights,
    ) -> Result<Self> {
        let (w, h) = flow.size();
        weights.check_input(h, w, "the flow stage")?;
        let pose = PoseGpu::new(engine, weights, FlowSource::Gpu(flow.flow()))?;
        Ok(GpuOdometer { engine, flow, pose, flow_name: flow_name.to_string() })
    }

    /// The default pipeline: weight-free classical flow + pose network.
    pub fn classical(engine: &'e Engine, config: &ClassicalConfig, weights: &PoseWeights) -> Result<Self> {
        let (h, w) = (weights.config.input_height, weights.config.input_width);
        let flow = ClassicalFlowGpu::new(engine, config, w, h, 3)?;
        Self::new(engine, Box::new(flow), "classical", weights)
    }

    pub fn flow_stage(&self) -> &dyn FlowStage {
        self.flow.as_ref()
    }
    pub fn pose(&self) -> &PoseGpu {
        &self.pose
    }
}

impl Odometer for GpuOdometer<'_> {
    fn push_frame(&mut self, rgb: &[u8]) -> Result<Option<PoseOutput>> {
        let ctx = &self.engine.ctx;
        let mut encoder = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("frame") });
        let has_flow = self.flow.encode_frame(ctx, &mut encoder, rgb)?;
        if has_flow {
            self.pose.encode(&mut encoder);
        }
        ctx.queue.submit([encoder.finish()]);
        if has_flow {
            Ok(Some(self.pose.read(ctx)?))
        } else {
            ctx.wait()?;
            Ok(None)
        }
    }
    fn describe(&self) -> String {
        format!("GPU {} ({} flow)", self.engine.ctx.describe(), self.flow_name)
    }
    fn reset(&mut self) {
        self.flow.reset();
    }
}

/// The same pipeline on the CPU reference (no GPU adapter).
pub struct CpuOdometer {
    config: ClassicalConfig,
    weights: PoseWeights,
    previous: Option<FramePyramid>,
}

impl CpuOdometer {
    pub fn new(config: &ClassicalConfig, weights: &PoseWeights) -> Result<Self> {
        config.level_sizes(weights.config.input_height, weights.config.input_width)?;
        Ok(CpuOdometer { config: config.clone(), weights: weights.clone(), previous: None })
    }
}

impl Odometer for CpuOdometer {
    fn push_frame(&mut self, rgb: &[u8]) -> Result<Option<PoseOutput>> {
        let (h, w) = (self.weights.config.input_height, self.weights.config.input_width);
        if rgb.len() != w * h * 3 {
            return Err(Error::shape(format!("frame of {} bytes for a {w}x{h} RGB model input", rgb.len())));
        }
        let pyramid = frame_pyramid_cpu(&self.config, &grey_from_pixels(rgb, w, h, 3)?)?;
        let out = match &self.previous {
            None => None,
            Some(prev) => Some(forward_cpu(&self.weights, &classical_flow_cpu(&self.config, prev, &pyramid)?)?),
        };
        self.previous = Some(pyramid);
        Ok(out)
    }
    fn describe(&self) -> String {
        "CPU reference (classical flow)".to_string()
    }
    fn reset(&mut self) {
        self.previous = None;
    }
}
