//! CPU twins of the classical-flow shaders: pyramid step, image gradient, the three TV-L1
//! steps, and the median filter.

use rayon::prelude::*;

use super::Tensor;
use crate::error::{Error, Result};
use crate::layers::Shape3;

const BINOMIAL: [f32; 5] = [0.0625, 0.25, 0.375, 0.25, 0.0625];

/// Output size of one pyramid step.
pub fn pyramid_down_size(n: usize) -> usize {
    n.div_ceil(2)
}

/// 5x5 binomial blur (edges clamped) sampled at even pixels: one pyramid step.
pub fn pyramid_down(input: &Tensor) -> Tensor {
    let Shape3 { c, h, w } = input.shape;
    let (oh, ow) = (pyramid_down_size(h), pyramid_down_size(w));
    let mut out = Tensor::zeros(Shape3::new(c, oh, ow));
    let clampi = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    for ch in 0..c {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut sum = 0.0f32;
                for (j, wy) in BINOMIAL.iter().enumerate() {
                    let y = clampi(2 * oy as isize + j as isize - 2, h);
                    let mut row = 0.0f32;
                    for (i, wx) in BINOMIAL.iter().enumerate() {
                        let x = clampi(2 * ox as isize + i as isize - 2, w);
                        row += wx * input.at(ch, y, x);
                    }
                    sum += wy * row;
                }
                *out.at_mut(ch, oy, ox) = sum;
            }
        }
    }
    out
}

/// Central-difference gradient of a one-channel image (one-sided at borders): [Ix, Iy].
pub fn image_gradient(image: &Tensor) -> Result<Tensor> {
    let Shape3 { c, h, w } = image.shape;
    if c != 1 {
        return Err(Error::shape(format!("image_gradient takes one channel, got {}", image.shape)));
    }
    let mut out = Tensor::zeros(Shape3::new(2, h, w));
    for y in 0..h {
        for x in 0..w {
            let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
            *out.at_mut(0, y, x) = (image.at(0, y, x1) - image.at(0, y, x0)) / (x1 - x0).max(1) as f32;
            *out.at_mut(1, y, x) = (image.at(0, y1, x) - image.at(0, y0, x)) / (y1 - y0).max(1) as f32;
        }
    }
    Ok(out)
}

fn bilinear(t: &Tensor, ch: usize, sx: f32, sy: f32) -> f32 {
    let (h, w) = (t.shape.h, t.shape.w);
    let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (ax, ay) = (sx - sx.floor(), sy - sy.floor());
    (1.0 - ay) * ((1.0 - ax) * t.at(ch, y0, x0) + ax * t.at(ch, y0, x1))
        + ay * ((1.0 - ax) * t.at(ch, y1, x0) + ax * t.at(ch, y1, x1))
}

/// TV-L1 linearisation around `flow`: [gx, gy, |g|^2, rho_c] per pixel, zeros where x + u0
/// falls outside the image.
pub fn tvl1_warp(i0: &Tensor, i1: &Tensor, grad1: &Tensor, flow: &Tensor) -> Result<Tensor> {
    let Shape3 { h, w, .. } = i0.shape;
    for (name, t, c) in [("i1", i1, 1), ("grad1", grad1, 2), ("flow", flow, 2)] {
        if t.shape != Shape3::new(c, h, w) {
            return Err(Error::shape(format!("tvl1_warp: {name} is {} for a {h}x{w} image", t.shape)));
        }
    }
    let mut out = Tensor::zeros(Shape3::new(4, h, w));
    for y in 0..h {
        for x in 0..w {
            let (u, v) = (flow.at(0, y, x), flow.at(1, y, x));
            let (sx, sy) = (x as f32 + u, y as f32 + v);
            if !(sx >= 0.0 && sy >= 0.0 && sx <= (w - 1) as f32 && sy <= (h - 1) as f32) {
                continue;
            }
            let warped = bilinear(i1, 0, sx, sy);
            let gx = bilinear(grad1, 0, sx, sy);
            let gy = bilinear(grad1, 1, sx, sy);
            *out.at_mut(0, y, x) = gx;
            *out.at_mut(1, y, x) = gy;
            *out.at_mut(2, y, x) = gx * gx + gy * gy;
            *out.at_mut(3, y, x) = warped - gx * u - gy * v - i0.at(0, y, x);
        }
    }
    Ok(out)
}

/// div p with backward differences, p = 0 outside and across the last column/row.
fn divergence(dual: &Tensor, base: usize, x: usize, y: usize) -> f32 {
    let (h, w) = (dual.shape.h, dual.shape.w);
    let px_here = if x == w - 1 { 0.0 } else { dual.at(base, y, x) };
    let px_left = if x > 0 { dual.at(base, y, x - 1) } else { 0.0 };
    let py_here = if y == h - 1 { 0.0 } else { dual.at(base + 1, y, x) };
    let py_up = if y > 0 { dual.at(base + 1, y - 1, x) } else { 0.0 };
    (px_here - px_left) + (py_here - py_up)
}

/// TV-L1 primal step, in place on `flow`: thresholding, then u = v + theta div p.
pub fn tvl1_update_u(state: &Tensor, dual: &Tensor, flow: &mut Tensor, lambda: f32, theta: f32) {
    let (h, w) = (flow.shape.h, flow.shape.w);
    let lt = lambda * theta;
    // Pointwise in `flow`: one rayon task per row, both channels' rows at once.
    let (us, vs) = flow.data.split_at_mut(h * w);
    us.par_chunks_mut(w.max(1)).zip(vs.par_chunks_mut(w.max(1))).enumerate().for_each(|(y, (urow, vrow))| {
        for x in 0..w {
            let (gx, gy, g2, rho_c) = (state.at(0, y, x), state.at(1, y, x), state.at(2, y, x), state.at(3, y, x));
            let (mut u, mut v) = (urow[x], vrow[x]);
            let rho = rho_c + gx * u + gy * v;
            if rho < -lt * g2 {
                u += lt * gx;
                v += lt * gy;
            } else if rho > lt * g2 {
                u -= lt * gx;
                v -= lt * gy;
            } else if g2 > 1e-10 {
                u -= rho * gx / g2;
                v -= rho * gy / g2;
            }
            urow[x] = u + theta * divergence(dual, 0, x, y);
            vrow[x] = v + theta * divergence(dual, 2, x, y);
        }
    });
}

/// TV-L1 dual step, in place on `dual` ([p1x, p1y, p2x, p2y]).
pub fn tvl1_update_p(flow: &Tensor, dual: &mut Tensor, tau: f32, theta: f32) {
    let (h, w) = (flow.shape.h, flow.shape.w);
    let k = tau / theta;
    // Pointwise in `dual`: one rayon task per row, all four channels' rows at once.
    let (p1, p2) = dual.data.split_at_mut(2 * h * w);
    let (p1x, p1y) = p1.split_at_mut(h * w);
    let (p2x, p2y) = p2.split_at_mut(h * w);
    let n = w.max(1);
    let first = p1x.par_chunks_mut(n).zip(p1y.par_chunks_mut(n));
    let second = p2x.par_chunks_mut(n).zip(p2y.par_chunks_mut(n));
    first.zip(second).enumerate().for_each(|(y, ((a, b), (c, d)))| {
        for (ch, (pxs, pys)) in [(0, (a, b)), (1, (c, d))] {
            for x in 0..w {
                let here = flow.at(ch, y, x);
                let dx = if x + 1 < w { flow.at(ch, y, x + 1) - here } else { 0.0 };
                let dy = if y + 1 < h { flow.at(ch, y + 1, x) - here } else { 0.0 };
                let denom = 1.0 + k * (dx * dx + dy * dy).sqrt();
                pxs[x] = (pxs[x] + k * dx) / denom;
                pys[x] = (pys[x] + k * dy) / denom;
            }
        }
    });
}

/// Median of each channel over a (2r+1)^2 window, edges clamped (r <= 2).
pub fn median_filter(input: &Tensor, radius: usize) -> Result<Tensor> {
    if radius > 2 {
        return Err(Error::shape(format!("median_filter radius {radius}, at most 2")));
    }
    let Shape3 { h, w, .. } = input.shape;
    let r = radius as isize;
    let mut out = Tensor::zeros(input.shape);
    // One rayon task per output row (of any channel).
    out.data.par_chunks_mut(w.max(1)).enumerate().for_each(|(row, dst)| {
        let (ch, y) = (row / h, row % h);
        let mut vals = Vec::with_capacity(25);
        for (x, d) in dst.iter_mut().enumerate() {
            vals.clear();
            for dy in -r..=r {
                let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                for dx in -r..=r {
                    let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                    vals.push(input.at(ch, yy, xx));
                }
            }
            // The element of rank n/2 in total order: what a full sort would put there.
            let mid = vals.len() / 2;
            *d = *vals.select_nth_unstable_by(mid, f32::total_cmp).1;
        }
    });
    Ok(out)
}

/// Discrete matching step for large displacements: for every pixel p, tries the integer
/// offsets d in [-radius, radius]^2 around its current flow u and keeps u + d with the
/// lowest zero-mean SAD between the (2 patch + 1)^2 patch of `i0` at p and that of `i1`
/// at p + u + d (bilinear, sample coordinates clamped to the image). The patch mean is
/// removed so exposure changes do not bias the choice. Ties keep the shorter offset (then
/// the first in row-major order), so flat regions keep their flow.
///
/// All candidates of one pixel share u's fractional part, so their patches are windows of
/// one (2 (radius + patch) + 1)^2 grid of `i1` samples taken once.
pub fn flow_search(i0: &Tensor, i1: &Tensor, flow: &Tensor, radius: usize, patch: usize) -> Result<Tensor> {
    let Shape3 { h, w, .. } = i0.shape;
    for (name, t, c) in [("i0", i0, 1), ("i1", i1, 1), ("flow", flow, 2)] {
        if t.shape != Shape3::new(c, h, w) {
            return Err(Error::shape(format!("flow_search: {name} is {} for a {h}x{w} image", t.shape)));
        }
    }
    if patch == 0 {
        // A one-pixel zero-mean patch is always 0: every offset would tie.
        return Err(Error::shape("flow_search: patch radius 0 has no zero-mean cost; use 1 or more".to_string()));
    }
    let clampi = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let (r, pr) = (radius as isize, patch as isize);
    let side = (2 * pr + 1) as usize;
    let area = (side * side) as f32;
    let reach = r + pr;
    let grid_side = (2 * reach + 1) as usize;
    // One rayon task per row; each keeps its own patch and grid scratch.
    let rows: Vec<Vec<(f32, f32)>> = (0..h)
        .into_par_iter()
        .map(|y| {
            let mut p0 = vec![0.0f32; side * side];
            let mut grid = vec![0.0f32; grid_side * grid_side];
            let n = (2 * r + 1) as usize;
            let (mut sum1, mut mean1, mut cost) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
            (0..w)
                .map(|x| {
                    for (k, (qy, qx)) in (-pr..=pr).flat_map(|qy| (-pr..=pr).map(move |qx| (qy, qx))).enumerate() {
                        p0[k] = i0.at(0, clampi(y as isize + qy, h), clampi(x as isize + qx, w));
                    }
                    let mean0 = p0.iter().sum::<f32>() / area;
                    let (u, v) = (flow.at(0, y, x), flow.at(1, y, x));
                    for gy in 0..grid_side {
                        let sy = ((y as isize + gy as isize - reach) as f32 + v).clamp(0.0, (h - 1) as f32);
                        for gx in 0..grid_side {
                            let sx = ((x as isize + gx as isize - reach) as f32 + u).clamp(0.0, (w - 1) as f32);
                            grid[gy * grid_side + gx] = bilinear(i1, 0, sx, sy);
                        }
                    }
                    // Best so far: (cost, dx, dy, |d|^2). The costs of one row of candidates
                    // (all dx for one dy) are summed side by side, each in patch order.
                    let mut best = (f32::INFINITY, 0isize, 0isize, 0isize);
                    for dy in -r..=r {
                        let cy = (dy + r) as usize;
                        sum1.fill(0.0);
                        for ky in 0..side {
                            let row = &grid[(cy + ky) * grid_side..][..grid_side];
                            for kx in 0..side {
                                for (s, &g) in sum1.iter_mut().zip(&row[kx..kx + n]) {
                                    *s += g;
                                }
                            }
                        }
                        for (m, &s) in mean1.iter_mut().zip(&sum1) {
                            *m = s / area;
                        }
                        cost.fill(0.0);
                        for ky in 0..side {
                            let row = &grid[(cy + ky) * grid_side..][..grid_side];
                            for kx in 0..side {
                                let a = p0[ky * side + kx] - mean0;
                                for ((c, &g), &m) in cost.iter_mut().zip(&row[kx..kx + n]).zip(&mean1) {
                                    *c += (a - (g - m)).abs();
                                }
                            }
                        }
                        for (i, &c) in cost.iter().enumerate() {
                            let dx = i as isize - r;
                            let length2 = dx * dx + dy * dy;
                            if c < best.0 || (c == best.0 && length2 < best.3) {
                                best = (c, dx, dy, length2);
                            }
                        }
                    }
                    (u + best.1 as f32, v + best.2 as f32)
                })
                .collect()
        })
        .collect();
    let mut out = flow.clone();
    for (y, row) in rows.iter().enumerate() {
        for (x, &(u, v)) in row.iter().enumerate() {
            *out.at_mut(0, y, x) = u;
            *out.at_mut(1, y, x) = v;
        }
    }
    Ok(out)
}
