//! PWC-Net on the CPU reference ops, written as directly as pwcnet.md describes it
//! (concatenations are real copies), returning every intermediate so the GPU path can be
//! compared stage by stage.

use super::{
    pyramid_spec, refiner_spec, warp_scale, DecoderWeights, PwcGeometry, PwcWeights, BOTTOM_LEVEL, DENSE_SPEC,
    FLOW_SPEC, MAX_DISPLACEMENT, TOP_LEVEL, UPSAMPLE_SPEC,
};
use crate::cpu::{self, PixelOrder, Tensor};
use crate::error::{Error, Result};

/// One decoder's intermediates.
#[derive(Debug, Clone)]
pub struct DecoderCpu {
    pub level: usize,
    /// `netUpflow` of the previous level's flow (levels 5..2).
    pub upflow: Option<Tensor>,
    /// `netUpfeat` of the previous level's final feature (levels 5..2).
    pub upfeat: Option<Tensor>,
    /// Frame 2's features warped by upflow * 20 / 2^L (levels 5..2).
    pub warped: Option<Tensor>,
    /// The LeakyReLU'd 81-channel cost volume.
    pub volume: Tensor,
    /// The final feature [o5, o4, o3, o2, o1, input].
    pub feature: Tensor,
    /// The predicted flow (net<L>.netSix), in units of 20 px at this level.
    pub flow: Tensor,
    /// Pixels the warp zeroed (corner weights inside the image <= 0.999).
    pub masked_pixels: usize,
    /// The largest warp displacement in level-L pixels.
    pub max_warp: f32,
}

/// Everything the network computes for one pair.
#[derive(Debug, Clone)]
pub struct PwcCpuOutput {
    pub geometry: PwcGeometry,
    /// The prepared (BGR / 255, resized) inputs, 3 x H' x W'.
    pub image1: Tensor,
    pub image2: Tensor,
    /// Pyramid levels 1..=6 of each frame (index level - 1).
    pub pyramid1: Vec<Tensor>,
    pub pyramid2: Vec<Tensor>,
    /// Decoders of levels 2..=6 (index level - 2).
    pub decoders: Vec<DecoderCpu>,
    /// flow2 + refiner (level-2 resolution, units of 20 px).
    pub refined: Tensor,
    /// The final flow, 2 x H x W in input pixels.
    pub flow: Tensor,
}

impl PwcCpuOutput {
    pub fn decoder(&self, level: usize) -> &DecoderCpu {
        &self.decoders[level - BOTTOM_LEVEL]
    }
}

/// RGB bytes (H x W x 3, interleaved) -> BGR / 255, resized to H' x W'.
pub fn prepare_cpu(rgb: &[u8], height: usize, width: usize) -> Result<Tensor> {
    let g = PwcGeometry::new(height, width)?;
    let image = cpu::prepare_image(rgb, width, height, 3, PixelOrder::Bgr, 1.0 / 255.0)?;
    if !g.resizes() {
        return Ok(image);
    }
    cpu::resize_bilinear(&image, g.internal_height, g.internal_width, [1.0, 1.0])
}

/// The six pyramid levels of a prepared image.
pub fn pyramid_cpu(w: &PwcWeights, image: &Tensor) -> Result<Vec<Tensor>> {
    let mut levels = Vec::with_capacity(w.extractor.len());
    let mut x = image.clone();
    for convs in &w.extractor {
        for (i, c) in convs.iter().enumerate() {
            x = cpu::conv2d(&x, c, &pyramid_spec(i))?;
        }
        levels.push(x.clone());
    }
    Ok(levels)
}

/// Warp statistics: masked pixels and the largest displacement of `flow * scale`.
fn warp_stats(flow: &Tensor, scale: f32) -> (usize, f32) {
    let (h, w) = (flow.shape.h, flow.shape.w);
    let mut masked = 0;
    let mut max = 0.0f32;
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (scale * flow.at(0, y, x), scale * flow.at(1, y, x));
            max = max.max(u.abs()).max(v.abs());
            let (sx, sy) = (x as f32 + u, y as f32 + v);
            let (fx, fy) = (sx.floor(), sy.floor());
            let (ax, ay) = (sx - fx, sy - fy);
            let (x0, y0) = (fx as isize, fy as isize);
            let inside = |cx: isize, cy: isize| cx >= 0 && cx < w as isize && cy >= 0 && cy < h as isize;
            let mut sum = 0.0;
            for (cx, cy, wt) in [
                (x0, y0, (1.0 - ax) * (1.0 - ay)),
                (x0 + 1, y0, ax * (1.0 - ay)),
                (x0, y0 + 1, (1.0 - ax) * ay),
                (x0 + 1, y0 + 1, ax * ay),
            ] {
                if inside(cx, cy) {
                    sum += wt;
                }
            }
            if sum <= 0.999 {
                masked += 1;
            }
        }
    }
    (masked, max)
}

/// One decoder: `f1`, `f2` are level-L features of the two frames, `previous` the decoder
/// one level up (None at level 6).
pub fn decoder_cpu(
    d: &DecoderWeights,
    f1: &Tensor,
    f2: &Tensor,
    previous: Option<(&Tensor, &Tensor)>,
) -> Result<DecoderCpu> {
    let level = d.level;
    let (upflow, upfeat, warped, volume, mut x, masked_pixels, max_warp) = match (previous, &d.upflow, &d.upfeat) {
        (None, _, _) => {
            let volume = cpu::cost_volume(f1, f2, MAX_DISPLACEMENT)?;
            let x = volume.clone();
            (None, None, None, volume, x, 0, 0.0)
        }
        (Some((flow, feature)), Some(wf), Some(wt)) => {
            let upflow = cpu::conv_transpose2d(flow, wf, &UPSAMPLE_SPEC)?;
            let upfeat = cpu::conv_transpose2d(feature, wt, &UPSAMPLE_SPEC)?;
            let scale = warp_scale(level);
            let warped = cpu::backward_warp(f2, &upflow, scale)?;
            let (masked, max) = warp_stats(&upflow, scale);
            let volume = cpu::cost_volume(f1, &warped, MAX_DISPLACEMENT)?;
            let x = Tensor::concat(&[&volume, f1, &upflow, &upfeat]);
            (Some(upflow), Some(upfeat), Some(warped), volume, x, masked, max)
        }
        _ => return Err(Error::Invalid(format!("decoder {level} has no upsamplers but gets a previous level"))),
    };
    for c in &d.dense {
        let o = cpu::conv2d(&x, c, &DENSE_SPEC)?;
        x = Tensor::concat(&[&o, &x]);
    }
    let flow = cpu::conv2d(&x, &d.flow, &FLOW_SPEC)?;
    Ok(DecoderCpu { level, upflow, upfeat, warped, volume, feature: x, flow, masked_pixels, max_warp })
}

/// The five decoders (levels 6..2) on two pyramids; returned in index level - 2.
pub fn decoders_cpu(w: &PwcWeights, pyramid1: &[Tensor], pyramid2: &[Tensor]) -> Result<Vec<DecoderCpu>> {
    let mut out: Vec<DecoderCpu> = Vec::new();
    for level in (BOTTOM_LEVEL..=TOP_LEVEL).rev() {
        let previous = out.last().map(|p| (&p.flow, &p.feature));
        let d = decoder_cpu(w.decoder(level), &pyramid1[level - 1], &pyramid2[level - 1], previous)?;
        out.push(d);
    }
    out.reverse();
    Ok(out)
}

/// flow2 + netRefiner(feature2), from the level-2 decoder's final feature and flow.
pub fn refine_cpu(w: &PwcWeights, feature2: &Tensor, flow2: &Tensor) -> Result<Tensor> {
    let mut x = feature2.clone();
    for (i, c) in w.refiner.iter().enumerate() {
        x = cpu::conv2d(&x, c, &refiner_spec(i))?;
    }
    if x.shape != flow2.shape {
        return Err(Error::shape(format!("refiner output {} for a level-2 flow {}", x.shape, flow2.shape)));
    }
    for (v, f) in x.data.iter_mut().zip(&flow2.data) {
        *v += f;
    }
    Ok(x)
}

/// x 20 and bilinear resize to H x W with u *= W / W', v *= H / H'.
pub fn upscale_cpu(refined: &Tensor, geometry: &PwcGeometry) -> Result<Tensor> {
    cpu::resize_bilinear(refined, geometry.height, geometry.width, geometry.output_scale())
}

/// The whole network on two RGB frames (H x W x 3 bytes each).
pub fn forward_cpu(w: &PwcWeights, rgb1: &[u8], rgb2: &[u8], height: usize, width: usize) -> Result<PwcCpuOutput> {
    crate::cpu::on_worker(|| forward_on_worker(w, rgb1, rgb2, height, width))
}

fn forward_on_worker(w: &PwcWeights, rgb1: &[u8], rgb2: &[u8], height: usize, width: usize) -> Result<PwcCpuOutput> {
    let geometry = PwcGeometry::new(height, width)?;
    let image1 = prepare_cpu(rgb1, height, width)?;
    let image2 = prepare_cpu(rgb2, height, width)?;
    let pyramid1 = pyramid_cpu(w, &image1)?;
    let pyramid2 = pyramid_cpu(w, &image2)?;
    let decoders = decoders_cpu(w, &pyramid1, &pyramid2)?;
    let refined = refine_cpu(w, &decoders[0].feature, &decoders[0].flow)?;
    let flow = upscale_cpu(&refined, &geometry)?;
    Ok(PwcCpuOutput { geometry, image1, image2, pyramid1, pyramid2, decoders, refined, flow })
}
