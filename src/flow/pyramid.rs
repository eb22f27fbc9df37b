//! The per-frame part every weight-free flow shares: the grey binomial pyramid and the
//! gradients of the levels its solver visits, on the CPU (`FramePyramid`) and on the GPU
//! (`GpuPyramids`).

use crate::camera::CameraMap;
use crate::cpu::{self, PixelOrder, Tensor};
use crate::error::{Error, Result};
use crate::gpu::{Engine, GpuContext, GpuPixels, GpuTensor, Schedule};
use crate::layers::Shape3;

/// The per-frame part: grey pyramid (0..255) and the gradient of every level the solver
/// reads (None elsewhere).
#[derive(Debug, Clone)]
pub struct FramePyramid {
    pub levels: Vec<Tensor>,
    pub gradients: Vec<Option<Tensor>>,
}

/// (height, width) of each pyramid level, finest first: levels until the short side would
/// drop below `min_size`, at most `max_levels`, and more than `finest_level` of them.
pub fn pyramid_sizes(
    height: usize,
    width: usize,
    min_size: usize,
    max_levels: usize,
    finest_level: usize,
    flow: &str,
) -> Result<Vec<(usize, usize)>> {
    if height < min_size || width < min_size {
        return Err(Error::Invalid(format!(
            "image {width}x{height} is smaller than the {flow} flow's minimum size {min_size}"
        )));
    }
    let mut sizes = vec![(height, width)];
    while sizes.len() < max_levels {
        let (h, w) = *sizes.last().expect("non-empty");
        let next = (cpu::pyramid_down_size(h), cpu::pyramid_down_size(w));
        if next.0.min(next.1) < min_size {
            break;
        }
        sizes.push(next);
    }
    if sizes.len() <= finest_level {
        return Err(Error::Invalid(format!(
            "finest_level {finest_level} but a {width}x{height} image has only {} pyramid levels for the {flow} flow",
            sizes.len()
        )));
    }
    Ok(sizes)
}

/// `levels` pyramid levels of `grey` and the gradients of the levels `has_gradient` names.
pub fn frame_pyramid_cpu(
    grey: &Tensor,
    levels: usize,
    has_gradient: impl Fn(usize) -> bool + Sync,
) -> Result<FramePyramid> {
    cpu::on_worker(|| {
        let mut pyramid = vec![grey.clone()];
        for _ in 1..levels {
            let next = cpu::pyramid_down(pyramid.last().expect("non-empty"));
            pyramid.push(next);
        }
        let gradients = pyramid
            .iter()
            .enumerate()
            .map(|(l, level)| has_gradient(l).then(|| cpu::image_gradient(level)).transpose())
            .collect::<Result<Vec<_>>>()?;
        Ok(FramePyramid { levels: pyramid, gradients })
    })
}

/// One frame's pyramid on the GPU: its pixels, grey levels and the gradients of the levels
/// a solver reads (a 2x1x1 placeholder elsewhere).
pub struct GpuFrameSlot {
    pub pixels: GpuPixels,
    pub levels: Vec<GpuTensor>,
    pub gradients: Vec<GpuTensor>,
}

/// The per-frame part of a weight-free flow on the GPU: two frame slots used in turn, each
/// with its frame schedule (grey, pyramid, gradients) recorded once. A `GpuFlowStage`
/// records one pair schedule per parity against `slots`, so a frame is a frame schedule
/// plus a pair schedule and nothing is created per frame.
pub struct GpuPyramids {
    width: usize,
    height: usize,
    channels: usize,
    pub slots: [GpuFrameSlot; 2],
    frame_schedules: [Schedule; 2],
    frames: usize,
    remap: Option<GpuRemap>,
}

/// Frames of another camera resampled into the stage's own (`set_camera`): the source
/// frame's pixels and the map's points; each frame schedule starts with the remap into its
/// slot's pixels.
struct GpuRemap {
    source: GpuPixels,
    _points: GpuTensor,
}

impl GpuPyramids {
    /// Slots for `width` x `height` frames of `channels` (1 grey or 3 RGB) bytes per pixel
    /// with the pyramid `sizes` (finest first); `has_gradient(l)`: level l's gradient is read.
    pub fn new(
        engine: &Engine,
        label: &str,
        sizes: &[(usize, usize)],
        (width, height, channels): (usize, usize, usize),
        has_gradient: impl Fn(usize) -> bool,
    ) -> Result<Self> {
        let ctx = &engine.ctx;
        let ops = engine.ops();
        let make_slot = |s: usize| -> Result<GpuFrameSlot> {
            let pixels = GpuPixels::new(ctx, width, height, channels, &format!("{label}.slot{s}.pixels"))?;
            let mut levels = Vec::new();
            let mut gradients = Vec::new();
            for (l, &(h, w)) in sizes.iter().enumerate() {
                levels.push(GpuTensor::zeros(ctx, &[1, h, w], &format!("{label}.slot{s}.l{l}"))?);
                let shape = if has_gradient(l) { [2, h, w] } else { [2, 1, 1] };
                gradients.push(GpuTensor::zeros(ctx, &shape, &format!("{label}.slot{s}.l{l}.grad"))?);
            }
            Ok(GpuFrameSlot { pixels, levels, gradients })
        };
        let slots = [make_slot(0)?, make_slot(1)?];
        let mut frame_schedules = [Schedule::new(), Schedule::new()];
        for (slot, sched) in slots.iter().zip(frame_schedules.iter_mut()) {
            let (d, _) = ops.image_prepare(
                &format!("{label}.frame.grey"),
                &slot.pixels,
                PixelOrder::Grey,
                1.0,
                slot.levels[0].view(),
            )?;
            sched.push(d);
            for l in 1..sizes.len() {
                let (h, w) = sizes[l - 1];
                let (d, _) = ops.pyramid_down(
                    &format!("{label}.frame.pyramid.l{l}"),
                    slot.levels[l - 1].view(),
                    Shape3::new(1, h, w),
                    slot.levels[l].view(),
                )?;
                sched.push(d);
            }
            for (l, &(h, w)) in sizes.iter().enumerate().filter(|(l, _)| has_gradient(*l)) {
                sched.push(ops.image_gradient(
                    &format!("{label}.frame.gradient.l{l}"),
                    slot.levels[l].view(),
                    h,
                    w,
                    slot.gradients[l].view(),
                )?);
            }
        }
        Ok(GpuPyramids { width, height, channels, slots, frame_schedules, frames: 0, remap: None })
    }

    /// From now on the frames are those of `map.source`, resampled into the stage's camera
    /// (`map.target`, the stage's size) on the GPU before the frame schedule.
    pub fn set_camera(&mut self, engine: &Engine, map: &CameraMap) -> Result<()> {
        if (map.target.width, map.target.height) != (self.width, self.height) {
            return Err(Error::shape(format!(
                "a camera map into {}x{} for a {}x{} flow stage",
                map.target.width, map.target.height, self.width, self.height
            )));
        }
        let ctx = &engine.ctx;
        let (sw, sh) = (map.source.width, map.source.height);
        let source = GpuPixels::new(ctx, sw, sh, self.channels, "camera.source")?;
        let points = GpuTensor::from_slice(ctx, &map.coords, &[map.coords.len()], "camera.map")?;
        let samples = map.side * map.side;
        for (slot, sched) in self.slots.iter().zip(self.frame_schedules.iter_mut()) {
            let remap = engine.ops().camera_remap("camera.remap", &source, points.view(), samples, &slot.pixels)?;
            // A camera set before replaces the remap at the head of the schedule.
            if self.remap.is_some() {
                sched.dispatches[0] = remap;
            } else {
                sched.dispatches.insert(0, remap);
            }
        }
        self.remap = Some(GpuRemap { source, _points: points });
        Ok(())
    }

    /// (width, height) of the frames.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The frame schedule (one slot's; both are alike), for profiling and counting.
    pub fn frame_schedule(&self) -> &Schedule {
        &self.frame_schedules[0]
    }

    /// Uploads a frame into its slot and encodes its frame schedule. Returns the slot and
    /// whether the previous frame makes a pair with it.
    pub fn encode_frame(
        &mut self,
        ctx: &GpuContext,
        encoder: &mut wgpu::CommandEncoder,
        pixels: &[u8],
    ) -> Result<(usize, bool)> {
        let (w, h) = match &self.remap {
            Some(remap) => (remap.source.width, remap.source.height),
            None => (self.width, self.height),
        };
        if pixels.len() != w * h * self.channels {
            return Err(Error::shape(format!(
                "frame of {} bytes for {w}x{h} frames with {} channels{}",
                pixels.len(),
                self.channels,
                if self.remap.is_some() { " (the calibrated camera's size)" } else { "" }
            )));
        }
        let slot = self.frames % 2;
        // Queue writes are ordered with submits: this upload lands after the previous
        // frame's commands (which read this slot as their first image) have run.
        match &self.remap {
            Some(remap) => remap.source.upload(ctx, pixels)?,
            None => self.slots[slot].pixels.upload(ctx, pixels)?,
        }
        self.frame_schedules[slot].encode(encoder);
        let has_pair = self.frames > 0;
        self.frames += 1;
        Ok((slot, has_pair))
    }

    /// The most recent frame's slot.
    pub fn latest(&self) -> Option<&GpuFrameSlot> {
        (self.frames > 0).then(|| &self.slots[(self.frames - 1) % 2])
    }

    /// Forgets the previous frame (the next frame starts a new sequence).
    pub fn reset(&mut self) {
        self.frames = 0;
    }
}
