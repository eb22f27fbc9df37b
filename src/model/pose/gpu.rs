//! The pose network on the GPU. Everything (weights, scratch buffers, bind groups, the
//! dispatch list) is created once in `PoseGpu::new`; a frame is one compute pass in the
//! caller's encoder plus an 8-byte copy of (Δp, Δφ) into a persistent readback buffer.

use super::geometry::{BranchGeometry, CONV1, CONV2, GAP, POOL1, POOL2};
use super::{PoseOutput, PoseWeights};
use crate::error::{Error, Result};
use crate::gpu::{
    Engine, GpuChannelGate, GpuContext, GpuConv, GpuHead, GpuSpatialGate, GpuTensor, Ops, Readback, Schedule, View,
};
use crate::layers::Shape3;

/// Where the network reads its 2 x H x W flow from.
pub enum FlowSource<'a> {
    /// An input buffer owned by the network, filled from the host (`run_host`).
    Host,
    /// A buffer written by the flow stage on the GPU (no copy).
    Gpu(View<'a>),
}

pub struct PoseGpu {
    schedule: Schedule,
    flow_input: Option<GpuTensor>,
    features: GpuTensor,
    output: GpuTensor,
    _head: GpuHead,
    readback: Readback,
    input_height: usize,
    input_width: usize,
}

/// Conv -> channel gate -> spatial gate -> avg pool into the feature vector, for one stage
/// of one branch. Returns the view of the stage's pooled output.
#[allow(clippy::too_many_arguments)]
fn stage<'a>(
    ops: &Ops,
    schedule: &mut Schedule,
    label: &str,
    conv_spec: &crate::layers::Conv2dSpec,
    conv: &GpuConv,
    gate: Option<&GpuChannelGate>,
    spatial: Option<&GpuSpatialGate>,
    pool: &crate::layers::PoolSpec,
    input: View,
    in_shape: Shape3,
    out_shape: Shape3,
    features: &'a GpuTensor,
    feature_offset: usize,
    pooled_len: usize,
) -> Result<View<'a>> {
    let ctx = ops.ctx;
    let conv_out = GpuTensor::from_shape3(ctx, out_shape, &format!("{label}.conv"))?;
    let (d, shape) = ops.conv2d(&format!("{label}.conv"), conv_spec, conv, input, in_shape, conv_out.view())?;
    debug_assert_eq!(shape, out_shape);
    schedule.push(d);
    let mut current = conv_out;
    if let Some(gate) = gate {
        let pooled = GpuTensor::zeros(ctx, &[2 * out_shape.c], &format!("{label}.channel_pool"))?;
        let gated = GpuTensor::from_shape3(ctx, out_shape, &format!("{label}.channel_gate"))?;
        schedule.push(ops.cbam_channel_pool(
            &format!("{label}.channel_pool"),
            current.view(),
            out_shape,
            pooled.view(),
        )?);
        schedule.push(ops.cbam_channel_gate(
            &format!("{label}.channel_gate"),
            gate,
            current.view(),
            out_shape,
            pooled.view(),
            gated.view(),
        )?);
        current = gated;
    }
    if let Some(spatial) = spatial {
        let pooled = GpuTensor::zeros(ctx, &[2, out_shape.h, out_shape.w], &format!("{label}.spatial_pool"))?;
        let gated = GpuTensor::from_shape3(ctx, out_shape, &format!("{label}.spatial_gate"))?;
        schedule.push(ops.cbam_spatial_pool(
            &format!("{label}.spatial_pool"),
            current.view(),
            out_shape,
            pooled.view(),
        )?);
        schedule.push(ops.cbam_spatial_gate(
            &format!("{label}.spatial_gate"),
            spatial,
            current.view(),
            out_shape,
            pooled.view(),
            gated.view(),
        )?);
        current = gated;
    }
    let target = features.slice(feature_offset, pooled_len)?;
    let (d, _) = ops.avg_pool2d(&format!("{label}.pool"), pool, current.view(), out_shape, target)?;
    schedule.push(d);
    Ok(target)
}

impl PoseGpu {
    pub fn new(engine: &Engine, w: &PoseWeights, source: FlowSource) -> Result<Self> {
        let ctx = &engine.ctx;
        let ops = engine.ops();
        let geometry = w.geometry()?;
        let (h, wd) = (w.config.input_height, w.config.input_width);
        let flow_input = match source {
            FlowSource::Host => Some(GpuTensor::zeros(ctx, &[2, h, wd], "pose.flow_input")?),
            FlowSource::Gpu(_) => None,
        };
        let flow_view = match (&source, &flow_input) {
            (FlowSource::Gpu(v), _) => {
                v.require(2 * h * wd, "pose network flow input")?;
                *v
            }
            (FlowSource::Host, Some(t)) => t.view(),
            _ => unreachable!("host source has its own input"),
        };
        let mut schedule = Schedule::new();
        let quads = GpuTensor::zeros(ctx, &[geometry.gap_len], "pose.quadrants")?;
        schedule.push(ops.quadrant_pool("pose.quadrant_pool", &GAP, flow_view, h, wd, quads.view())?);
        let features = GpuTensor::zeros(ctx, &[geometry.feature_len], "pose.features")?;
        for (q, (b, g)) in w.branches.iter().zip(geometry.branches.iter()).enumerate() {
            let BranchGeometry { gap, gap_offset, conv1, pool1, conv2, pool2, feature_offset } = *g;
            let name = ["tl", "tr", "bl", "br"][q];
            let up = |x: &crate::cpu::ChannelGateWeights, l: String| GpuChannelGate::upload(ctx, x, &l);
            let sp = |x: &crate::cpu::SpatialGateWeights, l: String| GpuSpatialGate::upload(ctx, x, &l);
            let c1 = GpuConv::upload(ctx, &b.conv1, &format!("branch{q}.conv1"))?;
            let g1 = b.gate1.as_ref().map(|x| up(x, format!("branch{q}.att1.channel"))).transpose()?;
            let s1 = b.spatial1.as_ref().map(|x| sp(x, format!("branch{q}.att1.spatial"))).transpose()?;
            let c2 = GpuConv::upload(ctx, &b.conv2, &format!("branch{q}.conv2"))?;
            let g2 = b.gate2.as_ref().map(|x| up(x, format!("branch{q}.att2.channel"))).transpose()?;
            let s2 = b.spatial2.as_ref().map(|x| sp(x, format!("branch{q}.att2.spatial"))).transpose()?;
            let fe1 = stage(
                &ops,
                &mut schedule,
                &format!("pose.{name}.fe1"),
                &CONV1,
                &c1,
                g1.as_ref(),
                s1.as_ref(),
                &POOL1,
                quads.slice(gap_offset, gap.len())?,
                gap,
                conv1,
                &features,
                feature_offset,
                pool1.len(),
            )?;
            stage(
                &ops,
                &mut schedule,
                &format!("pose.{name}.fe2"),
                &CONV2,
                &c2,
                g2.as_ref(),
                s2.as_ref(),
                &POOL2,
                fe1,
                pool1,
                conv2,
                &features,
                feature_offset + pool1.len(),
                pool2.len(),
            )?;
        }
        let output = GpuTensor::zeros(ctx, &[2], "pose.output")?;
        let head = GpuHead::upload(ctx, &w.head, "head")?;
        for d in ops.head("pose.head", &head, features.view(), output.view())? {
            schedule.push(d);
        }
        let readback = Readback::new(ctx, 2);
        Ok(PoseGpu { schedule, flow_input, features, output, _head: head, readback, input_height: h, input_width: wd })
    }

    /// Records the frame's dispatches and the copy of the two result floats.
    pub fn encode(&self, encoder: &mut wgpu::CommandEncoder) {
        self.schedule.encode(encoder);
        self.readback.copy_from(encoder, self.output.view());
    }

    /// Reads (Δp, Δφ) after the frame's submit.
    pub fn read(&self, ctx: &GpuContext) -> Result<PoseOutput> {
        let v = self.readback.read(ctx)?;
        Ok(PoseOutput { delta_p_m: v[0], delta_phi_rad: v[1] })
    }

    /// Uploads a 2 x H x W flow from the host, runs one frame (one submit), returns the pose.
    pub fn run_host(&self, ctx: &GpuContext, flow: &[f32]) -> Result<PoseOutput> {
        let input = self
            .flow_input
            .as_ref()
            .ok_or_else(|| Error::Invalid("this pose network reads its flow from a GPU buffer".into()))?;
        let n = 2 * self.input_height * self.input_width;
        if flow.len() != n {
            return Err(Error::shape(format!(
                "pose network takes a 2x{}x{} flow ({n} values), got {}",
                self.input_height,
                self.input_width,
                flow.len()
            )));
        }
        input.upload(ctx, flow)?;
        self.run(ctx)
    }

    /// One frame on whatever the flow input holds now.
    pub fn run(&self, ctx: &GpuContext) -> Result<PoseOutput> {
        let mut encoder =
            ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pose frame") });
        self.encode(&mut encoder);
        ctx.queue.submit([encoder.finish()]);
        self.read(ctx)
    }

    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// The concatenated branch features (debugging and tests).
    pub fn features(&self) -> &GpuTensor {
        &self.features
    }
}
