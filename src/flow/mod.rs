//! Optical flow front ends. Every front end produces the same contract: a dense 2 x H x W
//! flow in pixels from frame t-1 to frame t (channel 0 = u, +x right; channel 1 = v, +y
//! down) that stays on the GPU for the pose network.
//!
//! - `classical`: weight-free coarse-to-fine TV-L1 (the default, no weights needed).
//! - PWC-Net (`crate::model::pwc::PwcGpu`) when its weights are given.

pub mod classical;

use crate::error::Result;
use crate::gpu::{GpuContext, View};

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
