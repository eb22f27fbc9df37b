use rayon::prelude::*;

use super::{ChannelGateWeights, ConvTransposeWeights, ConvWeights, LinearWeights, SpatialGateWeights, Tensor};
use crate::error::{Error, Result};
use crate::layers::{Activation, Conv2dSpec, ConvTranspose2dSpec, PoolSpec, Shape3};

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// 2-D convolution with zero padding, bias and activation, as im2col + a GEMM:
/// out[o, n] = sum_k W[o, k] cols[k, n] with k = (i, ky, kx) and n = (oy, ox). The output
/// pixels are cut into column blocks (bounded im2col memory), one rayon task each, and every
/// block is one `matrixmultiply::sgemm` of W [oc x K] by its cols [K x block].
pub fn conv2d(input: &Tensor, w: &ConvWeights, spec: &Conv2dSpec) -> Result<Tensor> {
    if input.shape.c != w.in_channels || spec.kernel != w.kernel {
        return Err(Error::shape(format!(
            "conv2d: input {} with weights [{}, {}, {}, {}] and kernel {}",
            input.shape, w.out_channels, w.in_channels, w.kernel, w.kernel, spec.kernel
        )));
    }
    let oh = spec.out_size(input.shape.h)?;
    let ow = spec.out_size(input.shape.w)?;
    let (m, k, n) = (w.out_channels, w.in_channels * w.kernel * w.kernel, oh * ow);
    let block = gemm_column_block(k, n);
    let blocks: Vec<(usize, Vec<f32>)> = (0..n.div_ceil(block))
        .into_par_iter()
        .map(|b| {
            let n0 = b * block;
            let cols_n = block.min(n - n0);
            let cols = im2col(input, w.kernel, spec, ow, n0, cols_n);
            let mut c = vec![0.0f32; m * cols_n];
            sgemm(m, k, cols_n, &w.weight, &cols, &mut c);
            (n0, c)
        })
        .collect();
    let mut out = Tensor::zeros(Shape3::new(m, oh, ow));
    for (n0, c) in blocks {
        let cols_n = c.len() / m.max(1);
        for o in 0..m {
            let dst = &mut out.data[o * n + n0..o * n + n0 + cols_n];
            for (d, v) in dst.iter_mut().zip(&c[o * cols_n..(o + 1) * cols_n]) {
                *d = spec.activation.apply(v + w.bias[o]);
            }
        }
    }
    Ok(out)
}

/// Output pixels per im2col block: about 4 MiB of columns (64 to 4096 pixels), and fewer
/// (at least 16) so that a small layer still gives every core two blocks.
fn gemm_column_block(k: usize, n: usize) -> usize {
    let by_memory = ((1 << 20) / k.max(1)).clamp(64, 4096);
    let by_cores = n.div_ceil(2 * rayon::current_num_threads()).max(16);
    by_memory.min(by_cores).max(1)
}

/// Columns n0..n0+count of the im2col matrix, row-major [K][count]: row (i, ky, kx) holds
/// the input value under that tap for each output pixel n = oy * ow + ox, zero in the
/// padding.
fn im2col(input: &Tensor, kernel: usize, spec: &Conv2dSpec, ow: usize, n0: usize, count: usize) -> Vec<f32> {
    let Shape3 { c, h: ih, w: iw } = input.shape;
    let (stride, pad) = (spec.stride as isize, spec.pad as isize);
    let mut cols = vec![0.0f32; c * kernel * kernel * count];
    let mut rows = cols.chunks_exact_mut(count.max(1));
    for i in 0..c {
        let plane = &input.data[i * ih * iw..(i + 1) * ih * iw];
        for ky in 0..kernel {
            for kx in 0..kernel {
                let dst = rows.next().expect("one im2col row per tap");
                // Output columns whose tap ix = ox * stride + kx * dilation - pad is inside the
                // row: ox in [ox_lo, ox_hi). The others stay zero (padding).
                let shift = (kx * spec.dilation) as isize - pad;
                let ox_lo = if shift >= 0 { 0 } else { ((-shift + stride - 1) / stride) as usize };
                let ox_hi = if (iw as isize) <= shift {
                    0
                } else {
                    (((iw as isize - shift + stride - 1) / stride) as usize).min(ow)
                };
                // Walk the block row by row of the output.
                let (mut j, mut oy, mut ox0) = (0, n0 / ow, n0 % ow);
                while j < count {
                    let run = (ow - ox0).min(count - j);
                    let iy = (oy * spec.stride + ky * spec.dilation) as isize - pad;
                    let (a, b) = (ox_lo.max(ox0), ox_hi.min(ox0 + run));
                    if iy >= 0 && (iy as usize) < ih && a < b {
                        let src = &plane[iy as usize * iw..(iy as usize + 1) * iw];
                        let out = &mut dst[j + (a - ox0)..j + (b - ox0)];
                        let first = (a as isize * stride + shift) as usize;
                        if spec.stride == 1 {
                            out.copy_from_slice(&src[first..first + out.len()]);
                        } else {
                            for (d, &v) in out.iter_mut().zip(src[first..].iter().step_by(spec.stride)) {
                                *d = v;
                            }
                        }
                    }
                    j += run;
                    oy += 1;
                    ox0 = 0;
                }
            }
        }
    }
    cols
}

/// c [m x n] = a [m x k] · b [k x n], all row-major and dense.
fn sgemm(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    assert!(a.len() == m * k && b.len() == k * n && c.len() == m * n, "sgemm: operand sizes");
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the three slices hold exactly m*k, k*n and m*n elements (checked above), and
    // the strides describe dense row-major matrices inside them.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            n as isize,
            1,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Transposed convolution as PyTorch defines it, written as the scatter of its definition:
/// out[o, s*iy - p + ky, s*ix - p + kx] += in[i, iy, ix] * w[i, o, ky, kx].
pub fn conv_transpose2d(input: &Tensor, w: &ConvTransposeWeights, spec: &ConvTranspose2dSpec) -> Result<Tensor> {
    if input.shape.c != w.in_channels || spec.kernel != w.kernel {
        return Err(Error::shape(format!(
            "conv_transpose2d: input {} with weights [{}, {}, {}, {}]",
            input.shape, w.in_channels, w.out_channels, w.kernel, w.kernel
        )));
    }
    let oh = spec.out_size(input.shape.h)?;
    let ow = spec.out_size(input.shape.w)?;
    let mut out = Tensor::zeros(Shape3::new(w.out_channels, oh, ow));
    out.data.par_chunks_mut(oh * ow).enumerate().for_each(|(o, plane)| {
        plane.fill(w.bias[o]);
        for i in 0..w.in_channels {
            for iy in 0..input.shape.h {
                for ix in 0..input.shape.w {
                    let v = input.at(i, iy, ix);
                    for ky in 0..w.kernel {
                        let oy = (iy * spec.stride + ky) as isize - spec.pad as isize;
                        if oy < 0 || oy >= oh as isize {
                            continue;
                        }
                        for kx in 0..w.kernel {
                            let ox = (ix * spec.stride + kx) as isize - spec.pad as isize;
                            if ox < 0 || ox >= ow as isize {
                                continue;
                            }
                            plane[oy as usize * ow + ox as usize] += v * w.at(i, o, ky, kx);
                        }
                    }
                }
            }
        }
    });
    Ok(out)
}

/// Average pooling over a sub-rectangle (row0, col0, rows, cols) of `input`: padding is
/// relative to that rectangle and counted in the k*k divisor. Output rows accumulate their
/// window rows one input row at a time, with each window's column range computed once
/// (2-3x faster than per-window bounds; the sums are added in the same order as before).
fn avg_pool_region(input: &Tensor, region: (usize, usize, usize, usize), spec: &PoolSpec) -> Result<Tensor> {
    let (r0, c0, rows, cols) = region;
    let oh = spec.out_size(rows)?;
    let ow = spec.out_size(cols)?;
    let mut out = Tensor::zeros(Shape3::new(input.shape.c, oh, ow));
    let div = (spec.kernel * spec.kernel) as f32;
    let iw = input.shape.w;
    // Each output column's window [x0, x1) inside the region, clipped; computed once.
    let windows: Vec<(usize, usize)> = (0..ow)
        .map(|ox| {
            let x_start = (ox * spec.stride) as isize - spec.pad as isize;
            let x0 = x_start.max(0) as usize;
            let x1 = ((x_start + spec.kernel as isize).min(cols as isize)).max(0) as usize;
            (x0, x1.max(x0))
        })
        .collect();
    for (c, out_plane) in out.data.chunks_exact_mut((oh * ow).max(1)).enumerate().take(input.shape.c) {
        let plane = &input.data[c * input.shape.plane()..(c + 1) * input.shape.plane()];
        for (oy, out_row) in out_plane.chunks_exact_mut(ow.max(1)).enumerate() {
            // A window's sum: its rows in order, each row's values in order.
            for ky in 0..spec.kernel {
                let y = (oy * spec.stride + ky) as isize - spec.pad as isize;
                if y < 0 || y >= rows as isize {
                    continue;
                }
                let row = &plane[(r0 + y as usize) * iw + c0..][..cols];
                for (o, &(x0, x1)) in out_row.iter_mut().zip(&windows) {
                    *o += match row[x0..x1] {
                        // The usual full windows, summed in the same order as the general case.
                        [a, b] => (0.0 + a) + b,
                        [a, b, c, d] => (((0.0 + a) + b) + c) + d,
                        ref r => r.iter().fold(0.0, |s, &v| s + v),
                    };
                }
            }
            out_row.iter_mut().for_each(|o| *o /= div);
        }
    }
    Ok(out)
}

/// Average pooling, divisor k*k (count_include_pad), floor output size.
pub fn avg_pool2d(input: &Tensor, spec: &PoolSpec) -> Result<Tensor> {
    avg_pool_region(input, (0, 0, input.shape.h, input.shape.w), spec)
}

/// DeepAVO's quadrant split followed by the branch GAP: [TL, TR, BL, BR].
pub fn quadrant_pool(flow: &Tensor, spec: &PoolSpec) -> Result<[Tensor; 4]> {
    if flow.shape.c != 2 {
        return Err(Error::shape(format!("quadrant_pool: flow must have 2 channels, got {}", flow.shape)));
    }
    let q = crate::layers::quadrants(flow.shape.h, flow.shape.w);
    let pooled: Vec<Result<Tensor>> = q.par_iter().map(|&region| avg_pool_region(flow, region, spec)).collect();
    let mut it = pooled.into_iter();
    let mut next = || it.next().expect("four quadrants");
    Ok([next()?, next()?, next()?, next()?])
}

/// Mean and max over H x W per channel: ([mean; C], [max; C]).
pub fn cbam_channel_pool(input: &Tensor) -> (Vec<f32>, Vec<f32>) {
    let p = input.shape.plane();
    let mut mean = Vec::with_capacity(input.shape.c);
    let mut max = Vec::with_capacity(input.shape.c);
    for c in 0..input.shape.c {
        let plane = &input.data[c * p..(c + 1) * p];
        mean.push(plane.iter().sum::<f32>() / p as f32);
        max.push(plane.iter().copied().fold(f32::NEG_INFINITY, f32::max));
    }
    (mean, max)
}

/// Matrix-vector product with bias and activation: act(W x + b). A matrix-vector
/// product reads every weight once, so it is bound by memory bandwidth, not arithmetic: rows
/// are split over rayon tasks and each dot product streams its row with 8 independent
/// accumulators (what a GEMM's packing would only add a second pass to).
pub fn linear(x: &[f32], w: &LinearWeights, activation: Activation) -> Result<Vec<f32>> {
    if x.len() != w.in_features {
        return Err(Error::shape(format!(
            "linear: input of {} features for a layer of {} -> {}",
            x.len(),
            w.in_features,
            w.out_features
        )));
    }
    if w.in_features == 0 {
        return Ok(w.bias.iter().map(|&b| activation.apply(b)).collect());
    }
    let rows_per_task = (1 << 16) / w.in_features + 1;
    let mut out = vec![0.0f32; w.out_features];
    out.par_chunks_mut(rows_per_task).enumerate().for_each(|(t, chunk)| {
        for (j, y) in chunk.iter_mut().enumerate() {
            let o = t * rows_per_task + j;
            let row = &w.weight[o * w.in_features..(o + 1) * w.in_features];
            *y = activation.apply(dot(row, x) + w.bias[o]);
        }
    });
    Ok(out)
}

/// Dot product with 8 lanes of partial sums (vectorised by the compiler), in an AVX2 build
/// where the CPU has it: the same operations in the same order (no fused multiply-add), so
/// the same result, with one 8-lane vector instead of two 4-lane ones.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { dot_avx2(a, b) };
    }
    dot_lanes(a, b)
}

/// `dot_lanes` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dot_avx2(a: &[f32], b: &[f32]) -> f32 {
    dot_lanes(a, b)
}

#[inline(always)]
fn dot_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (a8, b8) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = a8.remainder().iter().zip(b8.remainder()).map(|(x, y)| x * y).sum();
    for (ca, cb) in a8.zip(b8) {
        for l in 0..8 {
            acc[l] += ca[l] * cb[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// CBAM channel gate: in * sigmoid(MLP(mean) + MLP(max)), one MLP shared by both.
pub fn cbam_channel_gate(input: &Tensor, w: &ChannelGateWeights) -> Result<Tensor> {
    let (mean, max) = cbam_channel_pool(input);
    let mlp =
        |v: &[f32]| -> Result<Vec<f32>> { linear(&linear(v, &w.fc1, Activation::Relu)?, &w.fc2, Activation::None) };
    let (a, b) = (mlp(&mean)?, mlp(&max)?);
    let mut out = input.clone();
    let p = input.shape.plane();
    for c in 0..input.shape.c {
        let g = sigmoid(a[c] + b[c]);
        out.data[c * p..(c + 1) * p].iter_mut().for_each(|v| *v *= g);
    }
    Ok(out)
}

/// Mean and max across channels per pixel, as a 2 x H x W map [mean, max].
pub fn cbam_spatial_pool(input: &Tensor) -> Tensor {
    let Shape3 { c, h, w } = input.shape;
    let p = h * w;
    let mut sum = vec![0.0f32; p];
    let mut max = vec![f32::NEG_INFINITY; p];
    for plane in input.data.chunks_exact(p.max(1)).take(c) {
        for ((s, m), &v) in sum.iter_mut().zip(max.iter_mut()).zip(plane) {
            *s += v;
            *m = m.max(v);
        }
    }
    sum.iter_mut().for_each(|s| *s /= c as f32);
    sum.extend_from_slice(&max);
    Tensor::from_vec(Shape3::new(2, h, w), sum)
}

/// CBAM spatial gate: in * sigmoid(conv_kxk([mean, max]) + bias), padding k/2.
pub fn cbam_spatial_gate(input: &Tensor, w: &SpatialGateWeights) -> Result<Tensor> {
    let pooled = cbam_spatial_pool(input);
    let k = w.conv.kernel;
    let gate = conv2d(&pooled, &w.conv, &Conv2dSpec::new(k, 1, k / 2, 1, Activation::None))?;
    let gate: Vec<f32> = gate.data.iter().map(|&z| sigmoid(z)).collect();
    let mut out = input.clone();
    for plane in out.data.chunks_exact_mut(input.shape.plane().max(1)) {
        plane.iter_mut().zip(&gate).for_each(|(v, g)| *v *= g);
    }
    Ok(out)
}

/// PWC-Net correlation: (2md+1)^2 channels, channel (dy+md)(2md+1) + (dx+md), divided by C,
/// LeakyReLU(0.1), zero outside the image.
pub fn cost_volume(f1: &Tensor, f2: &Tensor, max_disp: usize) -> Result<Tensor> {
    if f1.shape != f2.shape {
        return Err(Error::shape(format!("cost_volume: feature shapes {} and {} differ", f1.shape, f2.shape)));
    }
    let Shape3 { c, h, w } = f1.shape;
    let span = 2 * max_disp + 1;
    let md = max_disp as isize;
    let mut out = Tensor::zeros(Shape3::new(span * span, h, w));
    out.data.par_chunks_mut(h * w).enumerate().for_each(|(k, plane)| {
        let dy = (k / span) as isize - md;
        let dx = (k % span) as isize - md;
        for y in 0..h {
            for x in 0..w {
                let (yy, xx) = (y as isize + dy, x as isize + dx);
                let mut acc = 0.0f32;
                if yy >= 0 && yy < h as isize && xx >= 0 && xx < w as isize {
                    for ch in 0..c {
                        acc += f1.at(ch, y, x) * f2.at(ch, yy as usize, xx as usize);
                    }
                }
                plane[y * w + x] = Activation::LeakyRelu(0.1).apply(acc / c as f32);
            }
        }
    });
    Ok(out)
}

/// Backward warp: bilinear sample of `input` at (x + s u, y + s v), zero outside, pixel
/// zeroed unless the in-bounds corner weights sum to more than 0.999.
pub fn backward_warp(input: &Tensor, flow: &Tensor, flow_scale: f32) -> Result<Tensor> {
    let Shape3 { c, h, w } = input.shape;
    if flow.shape != Shape3::new(2, h, w) {
        return Err(Error::shape(format!("backward_warp: flow {} for features {}", flow.shape, input.shape)));
    }
    let mut out = Tensor::zeros(input.shape);
    for y in 0..h {
        for x in 0..w {
            let sx = x as f32 + flow_scale * flow.at(0, y, x);
            let sy = y as f32 + flow_scale * flow.at(1, y, x);
            let (fx, fy) = (sx.floor(), sy.floor());
            let (ax, ay) = (sx - fx, sy - fy);
            let (x0, y0) = (fx as isize, fy as isize);
            let corners = [
                (x0, y0, (1.0 - ax) * (1.0 - ay)),
                (x0 + 1, y0, ax * (1.0 - ay)),
                (x0, y0 + 1, (1.0 - ax) * ay),
                (x0 + 1, y0 + 1, ax * ay),
            ];
            let inside = |cx: isize, cy: isize| cx >= 0 && cx < w as isize && cy >= 0 && cy < h as isize;
            let weight_sum: f32 = corners.iter().filter(|(cx, cy, _)| inside(*cx, *cy)).map(|c| c.2).sum();
            if weight_sum <= 0.999 {
                continue;
            }
            for ch in 0..c {
                let mut v = 0.0;
                for &(cx, cy, wt) in &corners {
                    if inside(cx, cy) {
                        v += wt * input.at(ch, cy as usize, cx as usize);
                    }
                }
                *out.at_mut(ch, y, x) = v;
            }
        }
    }
    Ok(out)
}

/// Bilinear resize, align_corners=False, no antialias (PyTorch's F.interpolate).
/// `channel_scale` multiplies channels 0 and 1 (flow: (W_out/W_in, H_out/H_in)).
pub fn resize_bilinear(input: &Tensor, out_h: usize, out_w: usize, channel_scale: [f32; 2]) -> Result<Tensor> {
    let Shape3 { c, h, w } = input.shape;
    if h == 0 || w == 0 || out_h == 0 || out_w == 0 {
        return Err(Error::shape(format!("resize of {} to {out_h}x{out_w}", input.shape)));
    }
    let src = |d: usize, n_in: usize, n_out: usize| ((d as f32 + 0.5) * n_in as f32 / n_out as f32 - 0.5).max(0.0);
    // The source columns and weights are the same for every row: computed once.
    let columns: Vec<(usize, usize, f32)> = (0..out_w)
        .map(|ox| {
            let sx = src(ox, w, out_w);
            let x0 = (sx as usize).min(w - 1);
            (x0, (x0 + 1).min(w - 1), sx - x0 as f32)
        })
        .collect();
    let mut out = Tensor::zeros(Shape3::new(c, out_h, out_w));
    // One rayon task per few output rows (of any channel).
    out.data.par_chunks_mut(out_w).with_min_len(super::flow_ops::rows_per_task(out_w)).enumerate().for_each(
        |(row, dst)| {
            let (ch, oy) = (row / out_h, row % out_h);
            let scale = channel_scale.get(ch).copied().unwrap_or(1.0);
            let sy = src(oy, h, out_h);
            let y0 = (sy as usize).min(h - 1);
            let y1 = (y0 + 1).min(h - 1);
            let ay = sy - y0 as f32;
            let top_row = &input.data[(ch * h + y0) * w..][..w];
            let bottom_row = &input.data[(ch * h + y1) * w..][..w];
            for (d, &(x0, x1, ax)) in dst.iter_mut().zip(&columns) {
                let top = (1.0 - ax) * top_row[x0] + ax * top_row[x1];
                let bottom = (1.0 - ax) * bottom_row[x0] + ax * bottom_row[x1];
                *d = ((1.0 - ay) * top + ay * bottom) * scale;
            }
        },
    );
    Ok(out)
}

/// How `prepare_image` lays out its output channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelOrder {
    Rgb,
    Bgr,
    /// One channel, Rec. 601 luma (0.299 R + 0.587 G + 0.114 B).
    Grey,
}

impl PixelOrder {
    pub fn channels(self) -> usize {
        if self == PixelOrder::Grey {
            1
        } else {
            3
        }
    }
    pub fn shader_code(self) -> u32 {
        match self {
            PixelOrder::Rgb => 0,
            PixelOrder::Bgr => 1,
            PixelOrder::Grey => 2,
        }
    }
}

/// Interleaved 8-bit pixels (1 or 3 channels) -> planar float CHW times `scale`.
pub fn prepare_image(
    pixels: &[u8],
    width: usize,
    height: usize,
    src_channels: usize,
    order: PixelOrder,
    scale: f32,
) -> Result<Tensor> {
    if !(src_channels == 1 || src_channels == 3) || pixels.len() != width * height * src_channels {
        return Err(Error::shape(format!(
            "prepare_image: {} bytes for {width}x{height} with {src_channels} channels",
            pixels.len()
        )));
    }
    let mut out = Tensor::zeros(Shape3::new(order.channels(), height, width));
    // Row tasks over the output planes (a row of plane ch reads image row y).
    let rows = out.data.par_chunks_mut(width.max(1)).with_min_len(super::flow_ops::rows_per_task(width));
    rows.enumerate().for_each(|(row, dst)| {
        let (ch, y) = (row / height, row % height);
        let src = &pixels[y * width * src_channels..][..width * src_channels];
        match (order, src_channels) {
            (PixelOrder::Grey, 1) => dst.iter_mut().zip(src).for_each(|(d, &p)| *d = p as f32 * scale),
            (PixelOrder::Grey, _) => {
                // Indexed, so the three-byte stride vectorises.
                let src = &src[..3 * dst.len()];
                for (x, d) in dst.iter_mut().enumerate() {
                    let (r, g, b) = (src[3 * x] as f32, src[3 * x + 1] as f32, src[3 * x + 2] as f32);
                    *d = (0.299 * r + 0.587 * g + 0.114 * b) * scale;
                }
            }
            (_, 1) => dst.iter_mut().zip(src).for_each(|(d, &p)| *d = p as f32 * scale),
            (_, _) => {
                let k = if order == PixelOrder::Bgr { 2 - ch } else { ch };
                dst.iter_mut().zip(src.chunks_exact(3)).for_each(|(d, p)| *d = p[k] as f32 * scale);
            }
        }
    });
    Ok(out)
}
