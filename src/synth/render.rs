//! Ray casting: one ray per pixel through the pixel centre against the terrain and the
//! objects near the camera (found through a uniform grid built per frame), then shading,
//! exposure, sensor noise and quantisation; and the ground-truth flow, by projecting each
//! pixel's 3-D point into the next camera and asking whether anything lies on the next
//! camera's ray in front of it (a shadow-ray query, exact against the same geometry).

use rayon::prelude::*;

use super::motion::Cam;
use super::rng::hash2;
use super::scene::FAR;
use super::shade::shade;
use super::trace::{ray_dir, Scene};
use super::world::World;
use super::Intrinsics;
use crate::cpu::Tensor;
use crate::io::flo::FlowField;
use crate::layers::Shape3;

/// Exposure and sensor noise of one frame.
pub(crate) struct Finish {
    pub gain: f64,
    /// Standard deviation of the additive noise, in 8-bit levels.
    pub noise: f64,
    pub seed: u64,
}

/// A rendered frame before encoding.
pub(crate) struct Raw {
    pub rgb: Vec<u8>,
    pub grey: Vec<u8>,
    /// z-depth per pixel (m), infinite for sky.
    pub depth: Vec<f64>,
}

/// Four roughly normal values of unit variance from one 64-bit hash, each the sum of four
/// 4-bit uniforms (Irwin-Hall): coarse, but ample for noise added before 8-bit quantisation.
#[inline]
fn gauss4(h: u64) -> [f32; 4] {
    let mut out = [0.0f32; 4];
    for (k, o) in out.iter_mut().enumerate() {
        let b = h >> (16 * k);
        let s = (b & 0xF) + ((b >> 4) & 0xF) + ((b >> 8) & 0xF) + ((b >> 12) & 0xF);
        // Sum of four uniform 0..15: mean 30, variance 4 * 255 / 12 = 85.
        *o = (s as f32 - 30.0) * (1.0 / 85.0f32.sqrt());
    }
    out
}

#[inline]
fn quantise(v: f32) -> u8 {
    (v * 255.0 + 0.5).clamp(0.0, 255.0) as u8
}

/// Renders one frame: colour, grey and z-depth.
pub(crate) fn render(world: &World, cam: &Cam, k: &Intrinsics, finish: &Finish) -> Raw {
    let scene = Scene::new(world, cam, k);
    let (w, h) = (k.width, k.height);
    let pixel_angle = 1.0 / k.fx.min(k.fy);
    let gain = finish.gain as f32;
    let noise = (finish.noise / 255.0) as f32;
    let mut raw = Raw { rgb: vec![0; 3 * w * h], grey: vec![0; w * h], depth: vec![0.0; w * h] };
    raw.rgb
        .par_chunks_mut(3 * w)
        .zip(raw.grey.par_chunks_mut(w))
        .zip(raw.depth.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((rgb, grey), depth))| {
            for x in 0..w {
                let d = ray_dir(cam, k, x as f64, y as f64);
                let hit = scene.cast(cam.c, d);
                let c = shade(&scene, cam.c, d, &hit, pixel_angle) * gain;
                let lum = 0.299 * c.x + 0.587 * c.y + 0.114 * c.z;
                let n = if noise > 0.0 { gauss4(hash2(x as i64, y as i64, finish.seed)) } else { [0.0; 4] };
                rgb[3 * x] = quantise(c.x + noise * n[0]);
                rgb[3 * x + 1] = quantise(c.y + noise * n[1]);
                rgb[3 * x + 2] = quantise(c.z + noise * n[2]);
                grey[x] = quantise(lum + noise * n[3]);
                depth[x] = hit.t;
            }
        });
    raw
}

/// Relative depth tolerance of the visibility test: a point is visible in the next frame
/// when nothing lies on the next camera's ray through its projection closer than this
/// fraction before it (the point's own surface, reached at its depth up to rounding, is not
/// an occluder).
const VISIBLE_REL: f64 = 1e-4;
/// Projections this close outside the image (pixels) count as on its edge: rounding must not
/// make the border of a standing camera's flow unknown.
const EDGE: f64 = 1e-6;

/// Ground-truth flow from frame (cam0, depth0) to cam1: each pixel's 3-D point (a direction
/// for sky) projected into cam1; unknown where it leaves [0, W-1] x [0, H-1], falls behind
/// the camera or is occluded.
pub(crate) fn flow(world: &World, k: &Intrinsics, cam0: &Cam, depth0: &[f64], cam1: &Cam) -> FlowField {
    let scene = Scene::new(world, cam1, k);
    let (w, h) = (k.width, k.height);
    let r1t = cam1.r.transpose();
    let mut tensor = Tensor::zeros(Shape3::new(2, h, w));
    let mut valid = vec![false; w * h];
    let (us, vs) = tensor.data.split_at_mut(w * h);
    us.par_chunks_mut(w).zip(vs.par_chunks_mut(w)).zip(valid.par_chunks_mut(w)).enumerate().for_each(
        |(y, ((us, vs), valid))| {
            for x in 0..w {
                let t0 = depth0[y * w + x];
                let d0 = ray_dir(cam0, k, x as f64, y as f64);
                let sky = !t0.is_finite();
                let q = if sky { r1t * d0 } else { r1t * (cam0.c + d0 * t0 - cam1.c) };
                if q.z <= 1e-3 * q.length() {
                    continue;
                }
                let (x1, y1) = (k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy);
                let (xm, ym) = ((w - 1) as f64, (h - 1) as f64);
                if !(x1 >= -EDGE && x1 <= xm + EDGE && y1 >= -EDGE && y1 <= ym + EDGE) {
                    continue;
                }
                let (x1, y1) = (x1.clamp(0.0, xm), y1.clamp(0.0, ym));
                let d1 = ray_dir(cam1, k, x1, y1);
                let t_far = FAR / d1.length();
                // Beyond FAR the next frame shows haze: not visible, as the renderer has it.
                let visible = if sky {
                    !scene.blocked(cam1.c, d1, t_far)
                } else {
                    q.z <= t_far && !scene.blocked(cam1.c, d1, q.z * (1.0 - VISIBLE_REL))
                };
                if visible {
                    us[x] = (x1 - x as f64) as f32;
                    vs[x] = (y1 - y as f64) as f32;
                    valid[x] = true;
                }
            }
        },
    );
    FlowField { flow: tensor, valid }
}
