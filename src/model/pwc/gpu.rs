//! PWC-Net on the GPU, streaming. Everything (weights, buffers, bind groups, schedules) is
//! created in `PwcGpu::new`; a frame is one compute pass in the caller's encoder.
//!
//! Buffer layout. Each decoder level L = 5..2 owns one buffer per frame parity holding its
//! whole final feature, channels
//!
//! ```text
//! [r6 (32, level 2 only) | o5 o4 o3 o2 o1 (448) | volume (81) | feat1 (C_L) | upflow (2) | upfeat (2)]
//! ```
//!
//! The pyramid's level-L output of a frame is written straight into the `feat1` slice of
//! its parity's buffer, so when the next frame arrives the decoders of pair (t, t+1) find
//! frame t's features already in place and only fill in the other slices: the volume and
//! upsampled flow / feature at the end, then each dense conv writes its output just in
//! front of what it reads (no concatenation copy anywhere). Frame t+1's pyramid goes into
//! the other parity's buffers and is warped from there. Level 6 (input = the volume only)
//! has one shared dense buffer and the level-6 features in a buffer per parity.
//!
//! At level 2 the 32 channels in front hold the context network's sixth conv, so its last
//! conv (32 -> 2) and the level-2 flow conv (565 -> 2) become one conv over [r6, feature2]
//! with their weights side by side: it writes flow2 + refiner without an add pass.
//! Two schedules (one per parity of the new frame) are recorded once; nothing is created
//! per frame.

use super::{
    decoder_feature_channels, decoder_input_channels, pyramid_channels, pyramid_spec, refiner_spec, warp_scale,
    PwcGeometry, PwcWeights, BOTTOM_LEVEL, DENSE_SPEC, DENSE_TOTAL, FLOW_SPEC, LEVELS, MAX_DISPLACEMENT,
    REFINER_CHANNELS, TOP_LEVEL, UPSAMPLE_SPEC, VOLUME_CHANNELS,
};
use crate::cpu::{ConvWeights, PixelOrder, Tensor};
use crate::error::{Error, Result};
use crate::gpu::{Engine, GpuContext, GpuConv, GpuConvTranspose, GpuPixels, GpuTensor, Ops, Readback, Schedule, View};
use crate::layers::Shape3;

/// Which of the two most recent frames a download refers to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameSlot {
    /// The frame pushed last (frame 2 of the last pair).
    Current,
    /// The frame before it (frame 1 of the last pair).
    Previous,
}

/// Channels in front of the dense block (the refiner's r6 at level 2).
const fn front(level: usize) -> usize {
    if level == BOTTOM_LEVEL {
        REFINER_CHANNELS[5]
    } else {
        0
    }
}

/// Channel offsets inside a level's dense buffer.
#[derive(Debug, Clone, Copy)]
struct Layout {
    /// First channel of the final feature [o5, ..., input].
    feature: usize,
    /// First channel of the input [volume, feat1, upflow, upfeat].
    input: usize,
    feat1: usize,
    upflow: usize,
    upfeat: usize,
    total: usize,
}

fn layout(level: usize) -> Layout {
    let feature = front(level);
    let input = feature + DENSE_TOTAL;
    let feat1 = input + VOLUME_CHANNELS;
    let upflow = feat1 + if level == TOP_LEVEL { 0 } else { pyramid_channels(level) };
    Layout { feature, input, feat1, upflow, upfeat: upflow + 2, total: feature + decoder_feature_channels(level) }
}

struct GpuDecoder {
    upflow: Option<GpuConvTranspose>,
    upfeat: Option<GpuConvTranspose>,
    dense: Vec<GpuConv>,
    flow: GpuConv,
}

/// All persistent buffers.
struct Buffers {
    /// 3 x H x W prepared image before the resize (None when H, W are multiples of 64).
    raw: Option<GpuTensor>,
    /// 3 x H' x W' network input.
    image: GpuTensor,
    /// Pyramid ping-pong scratch, each as large as level 1.
    scratch: [GpuTensor; 2],
    /// Pyramid level 1 (only the next level reads it).
    level1: GpuTensor,
    /// Per parity: dense buffers of levels 2..=5 (index level - 2).
    dense: [Vec<GpuTensor>; 2],
    /// Per parity: pyramid level 6.
    top: [GpuTensor; 2],
    /// The level-6 dense buffer (no frame data in it).
    dense6: GpuTensor,
    /// Warped frame-2 features (as large as the largest level).
    warped: GpuTensor,
    /// Predicted flows of levels 3..=6 (index level - 3).
    flows: Vec<GpuTensor>,
    /// Level-2 flow alone (written only by the probe schedule).
    flow2: GpuTensor,
    /// Context network ping-pong.
    refiner: [GpuTensor; 2],
    /// flow2 + refiner at level 2.
    refined: GpuTensor,
    /// The final 2 x H x W flow.
    output: GpuTensor,
}

impl Buffers {
    fn new(ctx: &GpuContext, g: &PwcGeometry) -> Result<Self> {
        let t = |shape: Shape3, label: &str| GpuTensor::from_shape3(ctx, shape, label);
        let raw = if g.resizes() { Some(t(Shape3::new(3, g.height, g.width), "pwc.raw_image")?) } else { None };
        let l1 = g.pyramid_shape(1);
        let scratch = [t(l1, "pwc.pyramid.scratch0")?, t(l1, "pwc.pyramid.scratch1")?];
        let dense_set = |p: usize| -> Result<Vec<GpuTensor>> {
            (BOTTOM_LEVEL..TOP_LEVEL)
                .map(|l| {
                    let (h, w) = g.level_size(l);
                    t(Shape3::new(layout(l).total, h, w), &format!("pwc.dense{l}.parity{p}"))
                })
                .collect()
        };
        let (h6, w6) = g.level_size(TOP_LEVEL);
        let warped_len = (BOTTOM_LEVEL..TOP_LEVEL).map(|l| g.pyramid_shape(l).len()).max().unwrap_or(0);
        let (h2, w2) = g.level_size(BOTTOM_LEVEL);
        Ok(Buffers {
            raw,
            image: t(g.input_shape(), "pwc.image")?,
            scratch,
            level1: t(l1, "pwc.pyramid.l1")?,
            dense: [dense_set(0)?, dense_set(1)?],
            top: [
                t(g.pyramid_shape(TOP_LEVEL), "pwc.pyramid.l6.parity0")?,
                t(g.pyramid_shape(6), "pwc.pyramid.l6.parity1")?,
            ],
            dense6: t(Shape3::new(layout(TOP_LEVEL).total, h6, w6), "pwc.dense6")?,
            warped: GpuTensor::zeros(ctx, &[warped_len], "pwc.warped")?,
            flows: (BOTTOM_LEVEL + 1..=TOP_LEVEL)
                .map(|l| {
                    let (h, w) = g.level_size(l);
                    t(Shape3::new(2, h, w), &format!("pwc.flow{l}"))
                })
                .collect::<Result<_>>()?,
            flow2: t(g.refined_shape(), "pwc.flow2")?,
            refiner: [
                t(Shape3::new(REFINER_CHANNELS[0], h2, w2), "pwc.refiner.scratch0")?,
                t(Shape3::new(REFINER_CHANNELS[0], h2, w2), "pwc.refiner.scratch1")?,
            ],
            refined: t(g.refined_shape(), "pwc.refined")?,
            output: t(g.flow_shape(), "pwc.flow")?,
        })
    }

    /// The dense buffer of `level` (2..=6) for frame-1 parity `q`.
    fn dense(&self, level: usize, q: usize) -> &GpuTensor {
        if level == TOP_LEVEL {
            &self.dense6
        } else {
            &self.dense[q][level - BOTTOM_LEVEL]
        }
    }

    /// Where pyramid level `level` (1..=6) of a parity-`p` frame lives.
    fn pyramid(&self, g: &PwcGeometry, level: usize, p: usize) -> Result<View<'_>> {
        let len = g.pyramid_shape(level).len();
        match level {
            1 => Ok(self.level1.view()),
            TOP_LEVEL => Ok(self.top[p].view()),
            _ => self.dense[p][level - BOTTOM_LEVEL].channels(layout(level).feat1, pyramid_channels(level)),
        }
        .and_then(|v| v.tensor.slice(v.offset, len))
    }
}

/// The context network's last conv (32 -> 2) and the level-2 flow conv (565 -> 2) as one
/// conv over [r6, feature2]: weights side by side, biases summed.
fn fused_refined_flow(last: &ConvWeights, flow2: &ConvWeights) -> ConvWeights {
    let (a, b) = (last.in_channels, flow2.in_channels);
    let taps = 9;
    let mut weight = Vec::with_capacity(2 * (a + b) * taps);
    for o in 0..2 {
        weight.extend_from_slice(&last.weight[o * a * taps..(o + 1) * a * taps]);
        weight.extend_from_slice(&flow2.weight[o * b * taps..(o + 1) * b * taps]);
    }
    ConvWeights {
        out_channels: 2,
        in_channels: a + b,
        kernel: 3,
        weight,
        bias: last.bias.iter().zip(&flow2.bias).map(|(x, y)| x + y).collect(),
    }
}

pub struct PwcGpu {
    geometry: PwcGeometry,
    pixels: GpuPixels,
    /// Per parity of the new frame: its pyramid only (the first frame of a stream).
    first: [Schedule; 2],
    /// Per parity of the new frame: pyramid + decoders against the previous frame's
    /// pyramid + refiner + resize.
    frame: [Schedule; 2],
    /// Per parity of frame 1: the level-2 flow conv on its own (tests).
    probe: [Schedule; 2],
    bufs: Buffers,
    readback: Readback,
    /// Frames pushed since the start / the last `reset`.
    frames: u64,
}

impl PwcGpu {
    /// Builds the network for `height` x `width` RGB frames (internally resized to multiples of 64).
    pub fn new(engine: &Engine, w: &PwcWeights, height: usize, width: usize) -> Result<Self> {
        let ctx = &engine.ctx;
        let ops = engine.ops();
        let g = PwcGeometry::new(height, width)?;
        let pixels = GpuPixels::new(ctx, width, height, 3, "pwc.pixels")?;
        let bufs = Buffers::new(ctx, &g)?;

        let extractor: Vec<Vec<GpuConv>> = w
            .extractor
            .iter()
            .enumerate()
            .map(|(l, convs)| {
                convs
                    .iter()
                    .enumerate()
                    .map(|(i, c)| GpuConv::upload(ctx, c, &format!("pwc.pyramid.l{}.conv{}", l + 1, i + 1)))
                    .collect()
            })
            .collect::<Result<_>>()?;
        let decoders: Vec<GpuDecoder> = w
            .decoders
            .iter()
            .map(|d| {
                let l = d.level;
                let up = |x: &Option<crate::cpu::ConvTransposeWeights>, n: &str| {
                    x.as_ref().map(|x| GpuConvTranspose::upload(ctx, x, &format!("pwc.dec{l}.{n}"))).transpose()
                };
                Ok(GpuDecoder {
                    upflow: up(&d.upflow, "upflow")?,
                    upfeat: up(&d.upfeat, "upfeat")?,
                    dense: d
                        .dense
                        .iter()
                        .enumerate()
                        .map(|(i, c)| GpuConv::upload(ctx, c, &format!("pwc.dec{l}.conv{}", i + 1)))
                        .collect::<Result<_>>()?,
                    flow: GpuConv::upload(ctx, &d.flow, &format!("pwc.dec{l}.flow"))?,
                })
            })
            .collect::<Result<_>>()?;
        let n = REFINER_CHANNELS.len();
        let refiner: Vec<GpuConv> = w.refiner[..n - 1]
            .iter()
            .enumerate()
            .map(|(i, c)| GpuConv::upload(ctx, c, &format!("pwc.refiner.conv{}", i + 1)))
            .collect::<Result<_>>()?;
        let fused = GpuConv::upload(
            ctx,
            &fused_refined_flow(&w.refiner[n - 1], &w.decoder(BOTTOM_LEVEL).flow),
            "pwc.refiner.flow",
        )?;

        let mut first: [Schedule; 2] = Default::default();
        let mut frame: [Schedule; 2] = Default::default();
        let mut probe: [Schedule; 2] = Default::default();
        for p in 0..2 {
            let q = 1 - p;
            let pyramid = record_pyramid(&ops, &g, &extractor, &pixels, &bufs, p)?;
            first[p] = pyramid.clone();
            frame[p] = pyramid;
            frame[p].extend(record_decoders(&ops, &g, &decoders, &bufs, p)?);
            frame[p].extend(record_refiner(&ops, &g, &refiner, &fused, &bufs, q)?);
            let (d, _) = ops.resize_bilinear(
                "pwc.resize",
                bufs.refined.view(),
                g.refined_shape(),
                g.height,
                g.width,
                g.output_scale(),
                bufs.output.view(),
            )?;
            frame[p].push(d);
            let l2 = layout(BOTTOM_LEVEL);
            let (h2, w2) = g.level_size(BOTTOM_LEVEL);
            let c2 = decoder_feature_channels(BOTTOM_LEVEL);
            let (d, _) = ops.conv2d(
                "pwc.probe.dec2.flow",
                &FLOW_SPEC,
                &decoders[0].flow,
                bufs.dense(BOTTOM_LEVEL, q).channels(l2.feature, c2)?,
                Shape3::new(c2, h2, w2),
                bufs.flow2.view(),
            )?;
            probe[q].push(d);
        }
        let readback = Readback::new(ctx, g.flow_shape().len());
        Ok(PwcGpu { geometry: g, pixels, first, frame, probe, bufs, readback, frames: 0 })
    }

    pub fn geometry(&self) -> &PwcGeometry {
        &self.geometry
    }

    /// Frames pushed since the start or the last `reset`.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Starts a new sequence: the next frame has no predecessor.
    pub fn reset(&mut self) {
        self.frames = 0;
    }

    /// Queues the upload of a frame (H x W x 3 RGB bytes) and records its work into
    /// `encoder`: the frame's pyramid and, when a previous frame exists, the flow from the
    /// previous frame to this one into `flow()`. Returns whether a flow was recorded.
    ///
    /// The encoder must be submitted before the next `push_frame` (one frame per submit:
    /// the pixel upload takes effect at the next submit).
    pub fn push_frame(&mut self, ctx: &GpuContext, encoder: &mut wgpu::CommandEncoder, rgb: &[u8]) -> Result<bool> {
        self.pixels.upload(ctx, rgb)?;
        let p = (self.frames % 2) as usize;
        let pair = self.frames > 0;
        if pair {
            self.frame[p].encode(encoder);
        } else {
            self.first[p].encode(encoder);
        }
        self.frames += 1;
        Ok(pair)
    }

    /// `push_frame` in its own encoder and submit (does not wait).
    pub fn run_frame(&mut self, ctx: &GpuContext, rgb: &[u8]) -> Result<bool> {
        let mut encoder =
            ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pwc frame") });
        let pair = self.push_frame(ctx, &mut encoder, rgb)?;
        ctx.queue.submit([encoder.finish()]);
        Ok(pair)
    }

    /// The flow between two frames, read back: a fresh sequence of `rgb1`, `rgb2`.
    pub fn flow_pair(&mut self, ctx: &GpuContext, rgb1: &[u8], rgb2: &[u8]) -> Result<Tensor> {
        self.reset();
        self.run_frame(ctx, rgb1)?;
        let mut encoder =
            ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("pwc frame") });
        self.push_frame(ctx, &mut encoder, rgb2)?;
        self.encode_readback(&mut encoder);
        ctx.queue.submit([encoder.finish()]);
        self.read_flow(ctx)
    }

    /// The final 2 x H x W flow (u, v planes, input pixels) of the last pair; stays on the GPU.
    pub fn flow(&self) -> View<'_> {
        self.bufs.output.view()
    }

    /// Records the copy of the flow into the persistent readback buffer.
    pub fn encode_readback(&self, encoder: &mut wgpu::CommandEncoder) {
        self.readback.copy_from(encoder, self.flow());
    }

    /// Waits for the submitted frame and returns the flow copied by `encode_readback`.
    pub fn read_flow(&self, ctx: &GpuContext) -> Result<Tensor> {
        Ok(Tensor::from_vec(self.geometry.flow_shape(), self.readback.read(ctx)?))
    }

    /// The steady-state schedule the next `push_frame` encodes (profiling).
    pub fn frame_schedule(&self) -> &Schedule {
        &self.frame[(self.frames % 2) as usize]
    }

    // ---- downloads of intermediates (tests and debugging; each one waits) ----

    fn parity(&self, slot: FrameSlot) -> Result<usize> {
        let need = if slot == FrameSlot::Current { 1 } else { 2 };
        if self.frames < need {
            return Err(Error::Invalid(format!("{slot:?} frame requested after {} pushed frames", self.frames)));
        }
        Ok(match slot {
            FrameSlot::Current => ((self.frames - 1) % 2) as usize,
            FrameSlot::Previous => (self.frames % 2) as usize,
        })
    }

    fn download(&self, ctx: &GpuContext, view: View, shape: Shape3) -> Result<Tensor> {
        Ok(Tensor::from_vec(shape, view.tensor.slice(view.offset, shape.len())?.download(ctx)?))
    }

    /// Pyramid level `level` (1..=6) of one of the last two frames (level 1: current only).
    pub fn download_pyramid(&self, ctx: &GpuContext, slot: FrameSlot, level: usize) -> Result<Tensor> {
        if !(1..=LEVELS).contains(&level) || (level == 1 && slot == FrameSlot::Previous) {
            return Err(Error::Invalid(format!("pyramid level {level} of the {slot:?} frame is not kept")));
        }
        let p = self.parity(slot)?;
        self.download(ctx, self.bufs.pyramid(&self.geometry, level, p)?, self.geometry.pyramid_shape(level))
    }

    /// The final feature [o5, ..., o1, volume, feat1, upflow, upfeat] of decoder `level` for the last pair.
    pub fn download_feature(&self, ctx: &GpuContext, level: usize) -> Result<Tensor> {
        check_decoder_level(level)?;
        let q = self.parity(FrameSlot::Previous)?;
        let (h, w) = self.geometry.level_size(level);
        let c = decoder_feature_channels(level);
        self.download(ctx, self.bufs.dense(level, q).channels(layout(level).feature, c)?, Shape3::new(c, h, w))
    }

    /// The predicted flow of decoder `level` for the last pair (level 2 runs its flow conv
    /// on its own first: in a frame it is fused with the refiner).
    pub fn download_decoder_flow(&self, ctx: &GpuContext, level: usize) -> Result<Tensor> {
        check_decoder_level(level)?;
        let q = self.parity(FrameSlot::Previous)?;
        let (h, w) = self.geometry.level_size(level);
        if level == BOTTOM_LEVEL {
            self.probe[q].run(ctx)?;
            return self.download(ctx, self.bufs.flow2.view(), Shape3::new(2, h, w));
        }
        self.download(ctx, self.bufs.flows[level - BOTTOM_LEVEL - 1].view(), Shape3::new(2, h, w))
    }

    /// flow2 + refiner of the last pair (level 2, units of 20 px).
    pub fn download_refined(&self, ctx: &GpuContext) -> Result<Tensor> {
        self.parity(FrameSlot::Previous)?;
        self.download(ctx, self.bufs.refined.view(), self.geometry.refined_shape())
    }

    /// The final flow of the last pair.
    pub fn download_flow(&self, ctx: &GpuContext) -> Result<Tensor> {
        self.parity(FrameSlot::Previous)?;
        self.download(ctx, self.flow(), self.geometry.flow_shape())
    }
}

fn check_decoder_level(level: usize) -> Result<()> {
    if !(BOTTOM_LEVEL..=TOP_LEVEL).contains(&level) {
        return Err(Error::Invalid(format!("decoder level {level} (the decoders are levels 2..=6)")));
    }
    Ok(())
}

/// Input preparation and the six pyramid levels of a parity-`p` frame.
fn record_pyramid(
    ops: &Ops,
    g: &PwcGeometry,
    convs: &[Vec<GpuConv>],
    pixels: &GpuPixels,
    bufs: &Buffers,
    p: usize,
) -> Result<Schedule> {
    let mut s = Schedule::new();
    let target = bufs.raw.as_ref().unwrap_or(&bufs.image).view();
    let (d, raw_shape) = ops.image_prepare("pwc.input.prepare", pixels, PixelOrder::Bgr, 1.0 / 255.0, target)?;
    s.push(d);
    if let Some(raw) = &bufs.raw {
        let (d, _) = ops.resize_bilinear(
            "pwc.input.resize",
            raw.view(),
            raw_shape,
            g.internal_height,
            g.internal_width,
            [1.0, 1.0],
            bufs.image.view(),
        )?;
        s.push(d);
    }
    let mut input = bufs.image.view();
    let mut in_shape = g.input_shape();
    for level in 1..=LEVELS {
        let shape = g.pyramid_shape(level);
        let out = bufs.pyramid(g, level, p)?;
        let c = &convs[level - 1];
        let scratch0 = bufs.scratch[0].slice(0, shape.len())?;
        let scratch1 = bufs.scratch[1].slice(0, shape.len())?;
        let label = |i: usize| format!("pwc.pyramid.l{level}.conv{i}");
        let (d, s0) = ops.conv2d(&label(1), &pyramid_spec(0), &c[0], input, in_shape, scratch0)?;
        debug_assert_eq!(s0, shape);
        s.push(d);
        s.push(ops.conv2d(&label(2), &pyramid_spec(1), &c[1], scratch0, shape, scratch1)?.0);
        s.push(ops.conv2d(&label(3), &pyramid_spec(2), &c[2], scratch1, shape, out)?.0);
        input = out;
        in_shape = shape;
    }
    Ok(s)
}

/// The decoders of levels 6..2 for a new frame of parity `p` (frame 1 has parity 1 - p).
fn record_decoders(ops: &Ops, g: &PwcGeometry, decoders: &[GpuDecoder], bufs: &Buffers, p: usize) -> Result<Schedule> {
    let q = 1 - p;
    let mut s = Schedule::new();
    for level in (BOTTOM_LEVEL..=TOP_LEVEL).rev() {
        let dw = &decoders[level - BOTTOM_LEVEL];
        let lay = layout(level);
        let (h, w) = g.level_size(level);
        let c = pyramid_channels(level);
        let dense = bufs.dense(level, q);
        let label = |what: &str| format!("pwc.dec{level}.{what}");
        let volume_out = dense.channels(lay.input, VOLUME_CHANNELS)?;
        if level == TOP_LEVEL {
            let shape = g.pyramid_shape(level);
            let f1 = bufs.pyramid(g, level, q)?;
            let f2 = bufs.pyramid(g, level, p)?;
            s.push(ops.cost_volume(&label("volume"), f1, f2, shape, MAX_DISPLACEMENT, volume_out)?.0);
        } else {
            let (hp, wp) = g.level_size(level + 1);
            let (upflow, upfeat) = match (&dw.upflow, &dw.upfeat) {
                (Some(a), Some(b)) => (a, b),
                _ => return Err(Error::Invalid(format!("decoder {level} has no upsamplers"))),
            };
            let prev_flow = bufs.flows[level + 1 - BOTTOM_LEVEL - 1].view();
            let upflow_out = dense.channels(lay.upflow, 2)?;
            s.push(
                ops.conv_transpose2d(
                    &label("upflow"),
                    &UPSAMPLE_SPEC,
                    upflow,
                    prev_flow,
                    Shape3::new(2, hp, wp),
                    upflow_out,
                )?
                .0,
            );
            let pc = decoder_feature_channels(level + 1);
            let prev_feature = bufs.dense(level + 1, q).channels(layout(level + 1).feature, pc)?;
            s.push(
                ops.conv_transpose2d(
                    &label("upfeat"),
                    &UPSAMPLE_SPEC,
                    upfeat,
                    prev_feature,
                    Shape3::new(pc, hp, wp),
                    dense.channels(lay.upfeat, 2)?,
                )?
                .0,
            );
            let shape = Shape3::new(c, h, w);
            let warped = bufs.warped.slice(0, shape.len())?;
            let f2 = bufs.pyramid(g, level, p)?;
            s.push(ops.backward_warp(&label("warp"), f2, shape, upflow_out, warp_scale(level), warped)?);
            let f1 = bufs.pyramid(g, level, q)?;
            s.push(ops.cost_volume(&label("volume"), f1, warped, shape, MAX_DISPLACEMENT, volume_out)?.0);
        }
        // Dense block: conv i reads [o_{i-1}, ..., o1, input] and writes o_i just in front.
        let (mut start, mut n) = (lay.input, decoder_input_channels(level));
        for (i, conv) in dw.dense.iter().enumerate() {
            let oc = conv.out_channels;
            let input = dense.channels(start, n)?;
            let output = dense.channels(start - oc, oc)?;
            s.push(
                ops.conv2d(&label(&format!("conv{}", i + 1)), &DENSE_SPEC, conv, input, Shape3::new(n, h, w), output)?
                    .0,
            );
            start -= oc;
            n += oc;
        }
        debug_assert_eq!((start, n), (lay.feature, decoder_feature_channels(level)));
        if level > BOTTOM_LEVEL {
            let flow_out = bufs.flows[level - BOTTOM_LEVEL - 1].view();
            s.push(
                ops.conv2d(
                    &label("flow"),
                    &FLOW_SPEC,
                    &dw.flow,
                    dense.channels(start, n)?,
                    Shape3::new(n, h, w),
                    flow_out,
                )?
                .0,
            );
        }
    }
    Ok(s)
}

/// The context network on the level-2 feature of frame-1 parity `q`; its sixth conv writes
/// the 32 channels in front of the feature, the fused conv writes flow2 + refiner.
fn record_refiner(
    ops: &Ops,
    g: &PwcGeometry,
    convs: &[GpuConv],
    fused: &GpuConv,
    bufs: &Buffers,
    q: usize,
) -> Result<Schedule> {
    let mut s = Schedule::new();
    let (h, w) = g.level_size(BOTTOM_LEVEL);
    let dense = bufs.dense(BOTTOM_LEVEL, q);
    let lay = layout(BOTTOM_LEVEL);
    let mut input = dense.channels(lay.feature, decoder_feature_channels(BOTTOM_LEVEL))?;
    let mut in_c = decoder_feature_channels(BOTTOM_LEVEL);
    for (i, conv) in convs.iter().enumerate() {
        let oc = conv.out_channels;
        let output = if i + 1 == convs.len() {
            debug_assert_eq!(oc, lay.feature);
            dense.channels(0, oc)?
        } else {
            bufs.refiner[i % 2].slice(0, oc * h * w)?
        };
        let spec = refiner_spec(i);
        s.push(
            ops.conv2d(&format!("pwc.refiner.conv{}", i + 1), &spec, conv, input, Shape3::new(in_c, h, w), output)?.0,
        );
        input = output;
        in_c = oc;
    }
    let all = dense.channels(0, lay.total)?;
    let spec = refiner_spec(REFINER_CHANNELS.len() - 1);
    s.push(ops.conv2d("pwc.refiner.flow", &spec, fused, all, Shape3::new(lay.total, h, w), bufs.refined.view())?.0);
    Ok(s)
}
