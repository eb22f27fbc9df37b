//! Layer descriptions shared by the CPU reference and the GPU ops: shapes, kernel sizes,
//! strides, activations and the output-size rules, and the bounds on a frame's size.
//! Neither side computes anything here.

use crate::error::{Error, Result};

/// A CHW feature map shape (batch 1 throughout the engine).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape3 {
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

impl Shape3 {
    pub const fn new(c: usize, h: usize, w: usize) -> Self {
        Shape3 { c, h, w }
    }
    pub const fn len(&self) -> usize {
        self.c * self.h * self.w
    }
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub const fn plane(&self) -> usize {
        self.h * self.w
    }
}

impl std::fmt::Display for Shape3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}x{}", self.c, self.h, self.w)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Activation {
    None,
    Relu,
    LeakyRelu(f32),
}

impl Activation {
    pub fn apply(self, v: f32) -> f32 {
        match self {
            Activation::None => v,
            Activation::Relu => v.max(0.0),
            Activation::LeakyRelu(slope) => {
                if v >= 0.0 {
                    v
                } else {
                    v * slope
                }
            }
        }
    }
    /// (code, slope) as the shaders encode it: 0 none, 1 ReLU, 2 LeakyReLU.
    pub fn shader_code(self) -> (u32, f32) {
        match self {
            Activation::None => (0, 0.0),
            Activation::Relu => (1, 0.0),
            Activation::LeakyRelu(s) => (2, s),
        }
    }
}

/// Square-kernel convolution geometry (the models only use square kernels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conv2dSpec {
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
    pub dilation: usize,
    pub activation: Activation,
}

impl Conv2dSpec {
    pub const fn new(kernel: usize, stride: usize, pad: usize, dilation: usize, activation: Activation) -> Self {
        Conv2dSpec { kernel, stride, pad, dilation, activation }
    }

    /// PyTorch's floor rule: (n + 2p - d(k-1) - 1) / s + 1.
    pub fn out_size(&self, n: usize) -> Result<usize> {
        let span = self.dilation * (self.kernel - 1) + 1;
        if self.kernel == 0 || self.stride == 0 || self.dilation == 0 || n + 2 * self.pad < span {
            return Err(Error::shape(format!(
                "conv {}x{} stride {} pad {} dilation {} does not fit an input of size {n}",
                self.kernel, self.kernel, self.stride, self.pad, self.dilation
            )));
        }
        Ok((n + 2 * self.pad - span) / self.stride + 1)
    }
}

/// Transposed convolution geometry (PyTorch ConvTranspose2d, no output padding).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConvTranspose2dSpec {
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
}

impl ConvTranspose2dSpec {
    /// (n - 1) s - 2p + k.
    pub fn out_size(&self, n: usize) -> Result<usize> {
        let full = (n.max(1) - 1) * self.stride + self.kernel;
        if n == 0 || self.stride == 0 || full < 2 * self.pad + 1 {
            return Err(Error::shape(format!(
                "transposed conv k{} s{} p{} does not fit an input of size {n}",
                self.kernel, self.stride, self.pad
            )));
        }
        Ok(full - 2 * self.pad)
    }
}

/// Average pooling; the divisor is always kernel^2 (zero padding counted).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolSpec {
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
}

impl PoolSpec {
    pub const fn new(kernel: usize, stride: usize, pad: usize) -> Self {
        PoolSpec { kernel, stride, pad }
    }
    /// Floor rule: (n + 2p - k) / s + 1.
    pub fn out_size(&self, n: usize) -> Result<usize> {
        if self.kernel == 0 || self.stride == 0 || n + 2 * self.pad < self.kernel || 2 * self.pad > self.kernel {
            return Err(Error::shape(format!(
                "avg pool k{} s{} p{} does not fit an input of size {n}",
                self.kernel, self.stride, self.pad
            )));
        }
        Ok((n + 2 * self.pad - self.kernel) / self.stride + 1)
    }
}

/// The four quadrants of a flow field, split at floor(H/2), floor(W/2), in DeepAVO's
/// branch order: top-left, top-right, bottom-left, bottom-right.
/// Returns (row0, col0, rows, cols) per quadrant.
pub fn quadrants(h: usize, w: usize) -> [(usize, usize, usize, usize); 4] {
    let (h2, w2) = (h / 2, w / 2);
    [(0, 0, h2, w2), (0, w2, h2, w - w2), (h2, 0, h - h2, w2), (h2, w2, h - h2, w - w2)]
}

/// Where DeepAVO's fused quadrant pool puts each quadrant in its output buffer:
/// (pooled shape 2 x gh x gw, element offset), quadrants in [TL, TR, BL, BR] order.
pub fn quadrant_pool_layout(h: usize, w: usize, spec: &PoolSpec) -> Result<[(Shape3, usize); 4]> {
    let q = quadrants(h, w);
    let mut out = [(Shape3::new(0, 0, 0), 0); 4];
    let mut offset = 0;
    for (i, &(_, _, rows, cols)) in q.iter().enumerate() {
        let shape = Shape3::new(2, spec.out_size(rows)?, spec.out_size(cols)?);
        out[i] = (shape, offset);
        offset += shape.len();
    }
    Ok(out)
}

/// The largest frame side the engine takes: a `Tracker`'s frames, decoded images, `--size`.
pub const MAX_FRAME_SIDE: usize = 8192;
/// Largest pixel count a `--size` may ask for (2^25: an 8K frame, 7680 x 4320, fits).
pub const MAX_FRAME_PIXELS: usize = 1 << 25;

/// Parses a `--size` "WxH" (width first, as every size the engine prints) into (W, H).
/// Each side is 1..=`MAX_FRAME_SIDE` and their product at most `MAX_FRAME_PIXELS`.
pub fn parse_size(s: &str) -> Result<(usize, usize)> {
    let bad = || {
        Error::Invalid(format!(
            "size '{s}': expected WIDTHxHEIGHT (e.g. 614x186), positive integers of at most {MAX_FRAME_SIDE} and {MAX_FRAME_PIXELS} pixels in all"
        ))
    };
    let (a, b) = s.split_once('x').ok_or_else(bad)?;
    if !(a.bytes().chain(b.bytes())).all(|c| c.is_ascii_digit()) {
        return Err(bad());
    }
    let (a, b): (usize, usize) = (a.parse().map_err(|_| bad())?, b.parse().map_err(|_| bad())?);
    if a == 0 || b == 0 || a > MAX_FRAME_SIDE || b > MAX_FRAME_SIDE || a * b > MAX_FRAME_PIXELS {
        return Err(bad());
    }
    Ok((a, b))
}
