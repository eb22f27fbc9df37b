//! PWC-Net optical flow (Sun et al., CVPR 2018) exactly as the official weights define it
//! (`shared/reference/pwcnet.md`; file format in `weights_format/pwcnet.md`):
//!
//! - input: RGB bytes -> BGR / 255, bilinear resize to H' x W' (multiples of 64);
//! - a 6-level feature pyramid (`netExtractor`), shared by both frames;
//! - five decoders, levels 6..2: backward warp of frame 2's features by the upsampled flow
//!   (times 20 / 2^L), 81-channel cost volume, dense block of five convs, flow conv;
//! - the dilated context network (`netRefiner`) added to the level-2 flow;
//! - x 20, bilinear resize back to H x W with u *= W / W', v *= H / H'.
//!
//! `cpu` is the plain reference (every intermediate returned); `gpu` records every
//! dispatch once at load and streams frames: each frame's pyramid is computed once and
//! serves as frame 2 of pair (t-1, t) and frame 1 of pair (t, t+1).

mod cpu;
mod gpu;
mod weights;

pub use cpu::{
    decoder_cpu, decoders_cpu, forward_cpu, prepare_cpu, pyramid_cpu, refine_cpu, upscale_cpu, DecoderCpu, PwcCpuOutput,
};
pub use gpu::{FrameSlot, PwcGpu};
pub use weights::{DecoderWeights, PwcWeights, FORMAT_NAME, FORMAT_VERSION, MANIFEST};

use crate::error::{Error, Result};
use crate::layers::{Activation, Conv2dSpec, ConvTranspose2dSpec, Shape3};

/// Pyramid levels 1..=6 (level 1 is computed but never used by the decoders).
pub const LEVELS: usize = 6;
/// The coarsest and finest decoder levels.
pub const TOP_LEVEL: usize = 6;
pub const BOTTOM_LEVEL: usize = 2;
/// Output channels of pyramid levels 1..=6.
pub const PYRAMID_CHANNELS: [usize; LEVELS] = [16, 32, 64, 96, 128, 196];
/// Output channels of the five dense-block convs of every decoder.
pub const DENSE_CHANNELS: [usize; 5] = [128, 128, 96, 64, 32];
/// What a dense block adds in front of its input.
pub const DENSE_TOTAL: usize = 448;
/// Cost-volume search radius (81 channels).
pub const MAX_DISPLACEMENT: usize = 4;
pub const VOLUME_CHANNELS: usize = (2 * MAX_DISPLACEMENT + 1) * (2 * MAX_DISPLACEMENT + 1);
/// Context network: output channels and dilations (= paddings) of its seven convs.
pub const REFINER_CHANNELS: [usize; 7] = [128, 128, 128, 96, 64, 32, 2];
pub const REFINER_DILATIONS: [usize; 7] = [1, 2, 4, 8, 16, 1, 1];
/// The network predicts flow / 20.
pub const FLOW_SCALE: f32 = 20.0;
/// The official weights' names of levels 1..=6.
pub const LEVEL_NAMES: [&str; LEVELS] = ["One", "Two", "Thr", "Fou", "Fiv", "Six"];

pub const LEAKY: Activation = Activation::LeakyRelu(0.1);
/// Dense-block convs: 3x3, pad 1, LeakyReLU(0.1).
pub const DENSE_SPEC: Conv2dSpec = Conv2dSpec::new(3, 1, 1, 1, LEAKY);
/// The flow-prediction conv (`net<L>.netSix`): 3x3, pad 1, no activation.
pub const FLOW_SPEC: Conv2dSpec = Conv2dSpec::new(3, 1, 1, 1, Activation::None);
/// `netUpflow` / `netUpfeat`: ConvTranspose2d k4 s2 p1 (doubles the size).
pub const UPSAMPLE_SPEC: ConvTranspose2dSpec = ConvTranspose2dSpec { kernel: 4, stride: 2, pad: 1 };

/// Pyramid conv `i` (0, 1, 2 = state-dict indices 0, 2, 4) of every level.
pub const fn pyramid_spec(i: usize) -> Conv2dSpec {
    Conv2dSpec::new(3, if i == 0 { 2 } else { 1 }, 1, 1, LEAKY)
}

/// Context-network conv `i` (0..7): dilation = padding, LeakyReLU except after the last.
pub const fn refiner_spec(i: usize) -> Conv2dSpec {
    let d = REFINER_DILATIONS[i];
    Conv2dSpec::new(3, 1, d, d, if i + 1 == REFINER_CHANNELS.len() { Activation::None } else { LEAKY })
}

/// Channels of pyramid level `level` (1..=6).
pub const fn pyramid_channels(level: usize) -> usize {
    PYRAMID_CHANNELS[level - 1]
}

/// Input channels of the decoder at `level` (2..=6): the volume at level 6, else
/// [volume, feat1, upflow, upfeat].
pub const fn decoder_input_channels(level: usize) -> usize {
    if level == TOP_LEVEL {
        VOLUME_CHANNELS
    } else {
        VOLUME_CHANNELS + pyramid_channels(level) + 4
    }
}

/// Channels of the decoder's final feature [o5, o4, o3, o2, o1, input].
pub const fn decoder_feature_channels(level: usize) -> usize {
    decoder_input_channels(level) + DENSE_TOTAL
}

/// The factor applied to the upsampled flow before warping at `level` (20 / 2^L).
pub fn warp_scale(level: usize) -> f32 {
    FLOW_SCALE / (1u32 << level) as f32
}

/// Sizes of one input size: the image, the resized network input and every level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PwcGeometry {
    pub height: usize,
    pub width: usize,
    /// H' = ceil(H / 64) * 64, W' likewise.
    pub internal_height: usize,
    pub internal_width: usize,
}

impl PwcGeometry {
    pub fn new(height: usize, width: usize) -> Result<Self> {
        if height == 0 || width == 0 {
            return Err(Error::shape(format!("PWC-Net input of {width}x{height} pixels (W x H)")));
        }
        Ok(PwcGeometry {
            height,
            width,
            internal_height: height.div_ceil(64) * 64,
            internal_width: width.div_ceil(64) * 64,
        })
    }

    /// Whether the input is resized (its size is not a multiple of 64).
    pub fn resizes(&self) -> bool {
        (self.height, self.width) != (self.internal_height, self.internal_width)
    }

    /// (h, w) of pyramid level `level` (0 = the resized input).
    pub fn level_size(&self, level: usize) -> (usize, usize) {
        (self.internal_height >> level, self.internal_width >> level)
    }

    /// Shape of pyramid level `level` (1..=6).
    pub fn pyramid_shape(&self, level: usize) -> Shape3 {
        let (h, w) = self.level_size(level);
        Shape3::new(pyramid_channels(level), h, w)
    }

    /// The resized network input, 3 x H' x W'.
    pub fn input_shape(&self) -> Shape3 {
        Shape3::new(3, self.internal_height, self.internal_width)
    }

    /// The final flow, 2 x H x W.
    pub fn flow_shape(&self) -> Shape3 {
        Shape3::new(2, self.height, self.width)
    }

    /// The flow at the resolution the network predicts it (level 2).
    pub fn refined_shape(&self) -> Shape3 {
        let (h, w) = self.level_size(BOTTOM_LEVEL);
        Shape3::new(2, h, w)
    }

    /// The final resize's per-channel factors: x 20 and the u / v rescaling.
    pub fn output_scale(&self) -> [f32; 2] {
        [
            FLOW_SCALE * self.width as f32 / self.internal_width as f32,
            FLOW_SCALE * self.height as f32 / self.internal_height as f32,
        ]
    }
}
