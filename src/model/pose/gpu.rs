//! The pose network on the GPU. Everything (weights, scratch buffers, bind groups, the
//! dispatch list) is created once in `PoseGpu::new`; a frame is one compute pass in the
//! caller's encoder plus an 8-byte copy of (Δp, Δφ) into a persistent readback buffer.
//! The four branches run together in every dispatch: the quadrant pool, then per stage
//! the conv, CBAM's channel statistics, its channel gate with the spatial [mean, max] map,
//! and the spatial gate with the average pool straight into the feature vector, then the
//! split-K head: 12 dispatches for CBAM, 8 without attention.

use super::geometry::{BranchGeometry, CONV1, CONV2, GAP, POOL1, POOL2};
use super::{PoseOutput, PoseWeights};
use crate::error::{Error, Result};
use crate::gpu::{Engine, GpuCbam, GpuContext, GpuConv, GpuHead, GpuTensor, Ops, Readback, Schedule, View};
use crate::layers::{Conv2dSpec, PoolSpec, Shape3};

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
    readback: Readback,
    input_height: usize,
    input_width: usize,
}

/// One stage (conv -> attention -> pool into the features) of all four branches.
struct Stage<'a> {
    name: &'a str,
    conv_spec: &'a Conv2dSpec,
    conv: GpuConv,
    cbam: Option<GpuCbam>,
    pool: &'a PoolSpec,
    /// Per branch: input view and shape, conv output shape, feature offset.
    inputs: Vec<(View<'a>, Shape3)>,
    conv_shapes: Vec<Shape3>,
    feature_offsets: Vec<usize>,
}

fn record_stage(ops: &Ops, schedule: &mut Schedule, st: Stage, features: &GpuTensor) -> Result<()> {
    let ctx = ops.ctx;
    let label = format!("pose.{}", st.name);
    let total: usize = st.conv_shapes.iter().map(|s| s.len()).sum();
    let conv_out = GpuTensor::zeros(ctx, &[total], &format!("{label}.conv"))?;
    let mut maps = Vec::with_capacity(4);
    let mut offset = 0;
    for s in &st.conv_shapes {
        maps.push((conv_out.slice(offset, s.len())?, *s));
        offset += s.len();
    }
    let problems: Vec<(View, Shape3, View)> = st.inputs.iter().zip(&maps).map(|(i, m)| (i.0, i.1, m.0)).collect();
    let (d, shapes) = ops.conv2d_batch(&format!("{label}.conv"), st.conv_spec, &st.conv, &problems)?;
    debug_assert_eq!(shapes, st.conv_shapes);
    schedule.push(d);
    let c = st.conv.out_channels;
    let (mut gates, mut spatial_map) = (None, None);
    if let Some(cbam) = st.cbam.as_ref().filter(|w| w.has_channel_gate()) {
        let pooled = GpuTensor::zeros(ctx, &[2 * c * maps.len()], &format!("{label}.channel_pool"))?;
        let g = GpuTensor::zeros(ctx, &[c * maps.len()], &format!("{label}.channel_gate"))?;
        let map_len: usize = maps.iter().map(|m| 2 * m.1.plane()).sum();
        let sm = GpuTensor::zeros(ctx, &[map_len.max(1)], &format!("{label}.spatial_pool"))?;
        schedule.push(ops.cbam_channel_pool(&format!("{label}.channel_pool"), &maps, pooled.view())?);
        schedule.push(ops.cbam_gate_spatial_pool(
            &format!("{label}.gate"),
            cbam,
            &maps,
            pooled.view(),
            g.view(),
            sm.view(),
        )?);
        gates = Some(g);
        spatial_map = Some(sm);
    } else if st.cbam.as_ref().is_some_and(|w| w.has_spatial_gate()) {
        return Err(Error::Invalid(format!("{label}: a spatial gate without a channel gate is not a DeepAVO variant")));
    }
    let outputs: Vec<View> = st
        .feature_offsets
        .iter()
        .zip(&maps)
        .map(|(&o, m)| features.slice(o, c * st.pool.out_size(m.1.h)? * st.pool.out_size(m.1.w)?))
        .collect::<Result<_>>()?;
    let (d, _) = ops.cbam_gate_pool(
        &format!("{label}.pool"),
        st.cbam.as_ref(),
        st.pool,
        &maps,
        gates.as_ref().map(|g| g.view()),
        spatial_map.as_ref().map(|m| m.view()),
        &outputs,
    )?;
    schedule.push(d);
    Ok(())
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
        let g: &[BranchGeometry; 4] = &geometry.branches;
        let b = &w.branches;
        let cbam = |stage: usize| -> Result<Option<GpuCbam>> {
            let gates: Vec<_> =
                b.iter().map(|x| if stage == 1 { x.gate1.as_ref() } else { x.gate2.as_ref() }).collect();
            let spatial: Vec<_> =
                b.iter().map(|x| if stage == 1 { x.spatial1.as_ref() } else { x.spatial2.as_ref() }).collect();
            if gates.iter().all(|x| x.is_none()) && spatial.iter().all(|x| x.is_none()) {
                return Ok(None);
            }
            let channels = if stage == 1 { b[0].conv1.out_channels } else { b[0].conv2.out_channels };
            GpuCbam::upload(ctx, channels, &gates, &spatial, &format!("branches.att{stage}")).map(Some)
        };
        let fe1 = Stage {
            name: "fe1",
            conv_spec: &CONV1,
            conv: GpuConv::upload_batch(ctx, &b.iter().map(|x| &x.conv1).collect::<Vec<_>>(), "branches.conv1")?,
            cbam: cbam(1)?,
            pool: &POOL1,
            inputs: g.iter().map(|x| Ok((quads.slice(x.gap_offset, x.gap.len())?, x.gap))).collect::<Result<_>>()?,
            conv_shapes: g.iter().map(|x| x.conv1).collect(),
            feature_offsets: g.iter().map(|x| x.feature_offset).collect(),
        };
        record_stage(&ops, &mut schedule, fe1, &features)?;
        let fe2 = Stage {
            name: "fe2",
            conv_spec: &CONV2,
            conv: GpuConv::upload_batch(ctx, &b.iter().map(|x| &x.conv2).collect::<Vec<_>>(), "branches.conv2")?,
            cbam: cbam(2)?,
            pool: &POOL2,
            inputs: g
                .iter()
                .map(|x| Ok((features.slice(x.feature_offset, x.pool1.len())?, x.pool1)))
                .collect::<Result<_>>()?,
            conv_shapes: g.iter().map(|x| x.conv2).collect(),
            feature_offsets: g.iter().map(|x| x.feature_offset + x.pool1.len()).collect(),
        };
        record_stage(&ops, &mut schedule, fe2, &features)?;
        let output = GpuTensor::zeros(ctx, &[2], "pose.output")?;
        let head = GpuHead::upload(ctx, &w.head, "head")?;
        for d in ops.head("pose.head", &head, features.view(), output.view())? {
            schedule.push(d);
        }
        let readback = Readback::new(ctx, 2);
        Ok(PoseGpu { schedule, flow_input, features, output, readback, input_height: h, input_width: wd })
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
