use rayon::prelude::*;

use crate::camera::CameraMap;
use crate::error::{Error, Result};

/// A source frame (interleaved 8-bit pixels, `channels` per pixel) resampled into the
/// target camera of `map`: each output byte is the mean of the bilinear samples of its
/// channel at the pixel's map points, rounded half up. The corners of a sample clamp to the
/// image (the map's points already lie in it). CPU twin of `camera_remap.wgsl`, the same
/// sums in the same order.
pub fn camera_remap(pixels: &[u8], channels: usize, map: &CameraMap) -> Result<Vec<u8>> {
    let (w, h) = (map.source.width, map.source.height);
    if !(1..=4).contains(&channels) || pixels.len() != w * h * channels {
        return Err(Error::shape(format!(
            "camera_remap: {} bytes of {channels}-channel pixels for a {w}x{h} source camera",
            pixels.len()
        )));
    }
    let (tw, th) = (map.target.width, map.target.height);
    let samples = map.side * map.side;
    if map.coords.len() != tw * th * samples * 2 {
        return Err(Error::shape(format!("camera_remap: a map of {} coordinates for {tw}x{th}", map.coords.len())));
    }
    let mut out = vec![0u8; tw * th * channels];
    out.par_chunks_mut(tw * channels).enumerate().for_each(|(y, row)| {
        for (x, pixel) in row.chunks_mut(channels).enumerate() {
            let points = &map.coords[(y * tw + x) * samples * 2..][..samples * 2];
            remap_pixel(pixels, w, h, channels, points, pixel);
        }
    });
    Ok(out)
}

/// One output pixel: each channel averaged over the sample points (x0, y0, x1, y1, ...).
/// A point's corners and weights serve every channel; each channel's sum runs over the
/// points in order, as the shader's does.
#[inline(always)]
fn remap_pixel(pixels: &[u8], w: usize, h: usize, channels: usize, points: &[f32], out: &mut [u8]) {
    let mut sums = [0.0f32; 4];
    for p in points.chunks_exact(2) {
        let (sx, sy) = (p[0], p[1]);
        let (fx, fy) = (sx.floor(), sy.floor());
        let (x0, y0) = ((fx as usize).min(w - 1), (fy as usize).min(h - 1));
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (ax, ay) = (sx - fx, sy - fy);
        let corners =
            [(y0 * w + x0) * channels, (y0 * w + x1) * channels, (y1 * w + x0) * channels, (y1 * w + x1) * channels];
        for (c, sum) in sums.iter_mut().enumerate().take(channels) {
            let at = |i: usize| pixels[corners[i] + c] as f32;
            *sum += (1.0 - ay) * ((1.0 - ax) * at(0) + ax * at(1)) + ay * ((1.0 - ax) * at(2) + ax * at(3));
        }
    }
    let n = (points.len() / 2) as f32;
    for (o, &sum) in out.iter_mut().zip(&sums) {
        *o = (sum / n + 0.5).floor().clamp(0.0, 255.0) as u8;
    }
}
