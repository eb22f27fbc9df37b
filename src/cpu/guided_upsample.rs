//! CPU twin of `flow_guided_upsample.wgsl`: the last upsampling of the flow, from half
//! resolution to full, with each pixel's vector chosen by the images instead of only
//! interpolated (`docs/flow.md`, "The guided last upsampling").
//!
//! Pixel x of the full-resolution frames scores its bilinear vector (`flow_upsample`'s)
//! and the level-1 vectors (doubled) of the 4x4 level-1 pixels around its position,
//! `x / 2 + (-1..=2)` on each axis, clamped to the level. A vector's score is the
//! zero-mean SSD of frame 1 against frame 0 over the 5x5 window around x, as a root times
//! the window's size so that it is in grey levels per window pixel times the window:
//! `sqrt(n sum d^2 - (sum d)^2)` with `d = I1(p + vector) - I0(p)` for the window's pixels
//! p (coordinates clamped to the frame; the one sampling rule of `cpu::dis_ops`). The
//! bilinear vector is scored on the residual warped by each window pixel's own bilinear
//! vector (one sample a pixel). A level-1 vector replaces the bilinear one only where its
//! score is lower than the bilinear score minus `GUIDED_MARGIN` grey levels a window
//! pixel; the lowest score wins, ties going to the first candidate in the order
//! (row offset, then column offset). Every window sum is taken down the window's
//! columns, then across, in the shader's order.
//!
//! Each level-1 vector is a candidate of the (up to) 8x8 full-resolution pixels around
//! it, so the CPU scores it once over that block: 12x12 samples of frame 1 at one
//! fraction, then the columns' sums and the window sums of the block's pixels.

use rayon::prelude::*;

use super::dis_ops::{clampi, flow_upsample, lerp2, split};
use super::Tensor;
use crate::error::{Error, Result};
use crate::layers::Shape3;

/// Radius of the score's window (5x5).
pub const GUIDED_RADIUS: usize = 2;
/// Grey levels a window pixel by which a level-1 vector must beat the bilinear one.
pub const GUIDED_MARGIN: f32 = 0.25;
/// Offsets, in level-1 pixels, of the candidates around a pixel's level-1 position.
pub const GUIDED_SPAN: [isize; 4] = [-1, 0, 1, 2];

/// Full-resolution rows a task works on.
const BAND: usize = 8;
/// Side of the sample block of one candidate: its 8 pixels and the window's reach.
const BLOCK: usize = 8 + 2 * GUIDED_RADIUS;

/// The flow of level 1 (2 x ceil(H/2) x ceil(W/2)) brought to the frames' full resolution
/// `i0`, `i1` (1 x H x W) as the module describes: 2 x H x W.
pub fn flow_guided_upsample(flow: &Tensor, i0: &Tensor, i1: &Tensor) -> Result<Tensor> {
    let op = "flow_guided_upsample";
    let Shape3 { h, w, .. } = i0.shape;
    if i0.shape.c != 1 || h == 0 || w == 0 {
        return Err(Error::shape(format!("{op}: i0 is {} where 1xHxW is needed", i0.shape)));
    }
    if i1.shape != i0.shape {
        return Err(Error::shape(format!("{op}: i1 is {} where i0's {} is needed", i1.shape, i0.shape)));
    }
    let level1 = Shape3::new(2, h.div_ceil(2), w.div_ceil(2));
    if flow.shape != level1 {
        return Err(Error::shape(format!(
            "{op}: flow is {} where {level1} (half of the {w}x{h} frames, rounded up) is needed",
            flow.shape
        )));
    }
    let bilinear = flow_upsample(flow, h, w, 2.0)?;
    let plane = h * w;
    // Frame 1 warped by each pixel's own bilinear vector, minus frame 0.
    let mut residual = vec![0.0f32; plane];
    residual.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, r) in row.iter_mut().enumerate() {
            let (iu, au) = split(bilinear.data[y * w + x]);
            let (iv, av) = split(bilinear.data[plane + y * w + x]);
            *r = sample_at(&i1.data, h, w, x as isize + iu, y as isize + iv, au, av) - i0.data[y * w + x];
        }
    });
    let mut out = bilinear.clone();
    let (out_u, out_v) = out.data.split_at_mut(plane);
    let frames = Frames { i0: &i0.data, i1: &i1.data, flow: &flow.data, residual: &residual, h, w };
    out_u.par_chunks_mut(BAND * w).zip(out_v.par_chunks_mut(BAND * w)).enumerate().for_each(|(k, (bu, bv))| {
        upsample_band(&frames, k * BAND, bu, bv);
    });
    Ok(out)
}

struct Frames<'a> {
    i0: &'a [f32],
    i1: &'a [f32],
    /// The level-1 flow, 2 x ceil(h/2) x ceil(w/2).
    flow: &'a [f32],
    residual: &'a [f32],
    h: usize,
    w: usize,
}

/// Bilinear sample of plane `data` at whole pixel (x, y) plus the fraction (ax, ay),
/// indices clamped: the one sampling rule.
#[inline(always)]
fn sample_at(data: &[f32], h: usize, w: usize, x: isize, y: isize, ax: f32, ay: f32) -> f32 {
    let (x0, x1) = (clampi(x, w), clampi(x + 1, w));
    let (y0, y1) = (clampi(y, h), clampi(y + 1, h));
    lerp2(data[y0 * w + x0], data[y0 * w + x1], data[y1 * w + x0], data[y1 * w + x1], ax, ay)
}

/// The score of window sums `s1` (differences) and `s2` (squares) of `n` pixels.
#[inline(always)]
pub(crate) fn guided_score(s1: f32, s2: f32, n: f32) -> f32 {
    (n * s2 - s1 * s1).max(0.0).sqrt()
}

/// The first offset of `GUIDED_SPAN` that takes level-1 position `c` to `k` (clamped to
/// `n`), as an index into the span.
#[inline(always)]
fn span_index(c: usize, k: usize, n: usize) -> usize {
    GUIDED_SPAN.iter().position(|&d| clampi(c as isize + d, n) == k).expect("k is a candidate of c")
}

/// Rows `y0..` of the result (whole rows in `out_u`, `out_v`, holding the bilinear flow).
fn upsample_band(f: &Frames<'_>, y0: usize, out_u: &mut [f32], out_v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { upsample_band_avx2(f, y0, out_u, out_v) };
    }
    upsample_band_any(f, y0, out_u, out_v)
}

/// `upsample_band_any` compiled for AVX2 (its fixed-size loops vectorise).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn upsample_band_avx2(f: &Frames<'_>, y0: usize, out_u: &mut [f32], out_v: &mut [f32]) {
    upsample_band_any(f, y0, out_u, out_v)
}

#[inline(always)]
fn upsample_band_any(f: &Frames<'_>, y0: usize, out_u: &mut [f32], out_v: &mut [f32]) {
    const SIDE: usize = 2 * GUIDED_RADIUS + 1;
    let (h, w) = (f.h, f.w);
    let (h1, w1) = (h.div_ceil(2), w.div_ceil(2));
    let rows = out_u.len() / w;
    let y1 = y0 + rows;
    let radius = GUIDED_RADIUS as isize;
    let n = (SIDE * SIDE) as f32;
    let clamp_row = |y: isize| clampi(y, h);
    let clamp_col = |x: isize| clampi(x, w);
    // The bilinear vector's score, less the margin: what a candidate must beat.
    let mut best = vec![0.0f32; rows * w];
    let mut best_order = vec![-1i32; rows * w];
    let (mut c1, mut c2) = (vec![0.0f32; w], vec![0.0f32; w]);
    for y in y0..y1 {
        c1.fill(0.0);
        c2.fill(0.0);
        for oy in -radius..=radius {
            let r = &f.residual[clamp_row(y as isize + oy) * w..][..w];
            for ((a, b), &v) in c1.iter_mut().zip(c2.iter_mut()).zip(r) {
                *a += v;
                *b += v * v;
            }
        }
        for x in 0..w {
            let (mut s1, mut s2) = (0.0f32, 0.0f32);
            for ox in -radius..=radius {
                let c = clamp_col(x as isize + ox);
                s1 += c1[c];
                s2 += c2[c];
            }
            best[(y - y0) * w + x] = guided_score(s1, s2, n) - GUIDED_MARGIN * n;
        }
    }
    let plane1 = h1 * w1;
    let ky_lo = clampi((y0 / 2) as isize - 1, h1);
    let ky_hi = clampi(((y1 - 1) / 2) as isize + 2, h1);
    let mut d = [[0.0f32; BLOCK]; BLOCK];
    for ky in ky_lo..=ky_hi {
        // Level-1 row ky is a candidate of the pixel rows 2 ky - 4 ..= 2 ky + 3 (those
        // whose level-1 row is ky - 2 ..= ky + 1): the block's rows, from `by`.
        let by = 2 * ky as isize - 4;
        let ylo = y0.max(by.max(0) as usize);
        let yhi = (y1 - 1).min(2 * ky + 3);
        if ylo > yhi {
            continue;
        }
        let sample_rows: [usize; BLOCK] = std::array::from_fn(|j| clamp_row(by - radius + j as isize));
        // Each block row's candidate order (row offset); rows outside the frame are unused.
        let row_order: [i32; 8] = std::array::from_fn(|j| {
            let y = by + j as isize;
            if (0..h as isize).contains(&y) {
                span_index(y as usize / 2, ky, h1) as i32
            } else {
                0
            }
        });
        for kx in 0..w1 {
            let bx = 2 * kx as isize - 4;
            let (cu, cv) = (2.0 * f.flow[ky * w1 + kx], 2.0 * f.flow[plane1 + ky * w1 + kx]);
            let (iu, au) = split(cu);
            let (iv, av) = split(cv);
            let (bu, bv) = (1.0 - au, 1.0 - av);
            // The differences at the block's 12x12 window pixels (coordinates clamped).
            let first = bx - radius;
            let inside = first >= 0 && first + BLOCK as isize <= w as isize;
            let reach = first + iu;
            let contiguous = inside && reach >= 0 && reach + (BLOCK as isize) < w as isize;
            for (j, drow) in d.iter_mut().enumerate() {
                let py = sample_rows[j];
                let (r0, r1) = (clampi(py as isize + iv, h) * w, clampi(py as isize + iv + 1, h) * w);
                let i0row = &f.i0[py * w..][..w];
                if contiguous {
                    let (first, reach) = (first as usize, reach as usize);
                    let a = &f.i1[r0 + reach..][..BLOCK + 1];
                    let c = &f.i1[r1 + reach..][..BLOCK + 1];
                    let z = &i0row[first..][..BLOCK];
                    for i in 0..BLOCK {
                        drow[i] = bv * (bu * a[i] + au * a[i + 1]) + av * (bu * c[i] + au * c[i + 1]) - z[i];
                    }
                } else {
                    for (i, dv) in drow.iter_mut().enumerate() {
                        let px = clamp_col(first + i as isize);
                        let (x0, x1) = (clampi(px as isize + iu, w), clampi(px as isize + iu + 1, w));
                        let v = lerp2(f.i1[r0 + x0], f.i1[r0 + x1], f.i1[r1 + x0], f.i1[r1 + x1], au, av);
                        *dv = v - i0row[px];
                    }
                }
            }
            let col_order: [i32; 8] = std::array::from_fn(|i| {
                let x = bx + i as isize;
                if (0..w as isize).contains(&x) {
                    span_index(x as usize / 2, kx, w1) as i32
                } else {
                    0
                }
            });
            let (xlo, xhi) = (bx.max(0) as usize, (w - 1).min(2 * kx + 3));
            for yy in ylo..=yhi {
                let j0 = (yy as isize - by) as usize;
                // The window's column sums, then across: eight pixels at a time.
                let (mut col1, mut col2) = ([0.0f32; BLOCK], [0.0f32; BLOCK]);
                for drow in &d[j0..j0 + SIDE] {
                    for i in 0..BLOCK {
                        col1[i] += drow[i];
                        col2[i] += drow[i] * drow[i];
                    }
                }
                let (mut s1, mut s2) = ([0.0f32; 8], [0.0f32; 8]);
                for ox in 0..SIDE {
                    for i in 0..8 {
                        s1[i] += col1[i + ox];
                        s2[i] += col2[i + ox];
                    }
                }
                let oy = row_order[j0] * GUIDED_SPAN.len() as i32;
                let scores: [f32; 8] = std::array::from_fn(|i| guided_score(s1[i], s2[i], n));
                let orders: [i32; 8] = std::array::from_fn(|i| oy + col_order[i]);
                // The block's pixels in the frame, as lanes `lane..`, updated without branches.
                let lane = (xlo as isize - bx) as usize;
                let span = (yy - y0) * w + xlo..(yy - y0) * w + xhi + 1;
                let lanes = best[span.clone()].iter_mut().zip(&mut best_order[span.clone()]);
                let outs = out_u[span.clone()].iter_mut().zip(&mut out_v[span]);
                for (((b, bo), (ou, ov)), (&score, &order)) in
                    lanes.zip(outs).zip(scores[lane..].iter().zip(&orders[lane..]))
                {
                    let better = score < *b || (score == *b && order < *bo);
                    *b = if better { score } else { *b };
                    *bo = if better { order } else { *bo };
                    *ou = if better { cu } else { *ou };
                    *ov = if better { cv } else { *ov };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::test_rng::Rng;

    /// The rule of the module's comment, pixel by pixel: the candidates in their order,
    /// each window sum taken down the columns, then across, the first lowest score kept.
    fn per_pixel(flow: &Tensor, i0: &Tensor, i1: &Tensor) -> Tensor {
        let Shape3 { h, w, .. } = i0.shape;
        let (h1, w1) = (h.div_ceil(2), w.div_ceil(2));
        let bilinear = flow_upsample(flow, h, w, 2.0).unwrap();
        let r = GUIDED_RADIUS as isize;
        let n = ((2 * r + 1) * (2 * r + 1)) as f32;
        let difference = |x: usize, y: usize, (u, v): (f32, f32)| {
            let ((iu, au), (iv, av)) = (split(u), split(v));
            sample_at(&i1.data, h, w, x as isize + iu, y as isize + iv, au, av) - i0.data[y * w + x]
        };
        let window = |x: usize, y: usize, vector: &dyn Fn(usize, usize) -> (f32, f32)| {
            let (mut s1, mut s2) = (0.0f32, 0.0f32);
            for ox in -r..=r {
                let cx = clampi(x as isize + ox, w);
                let (mut c1, mut c2) = (0.0f32, 0.0f32);
                for oy in -r..=r {
                    let cy = clampi(y as isize + oy, h);
                    let d = difference(cx, cy, vector(cx, cy));
                    c1 += d;
                    c2 += d * d;
                }
                s1 += c1;
                s2 += c2;
            }
            guided_score(s1, s2, n)
        };
        let own = |x: usize, y: usize| (bilinear.data[y * w + x], bilinear.data[h * w + y * w + x]);
        let mut out = bilinear.clone();
        for y in 0..h {
            for x in 0..w {
                let mut best = window(x, y, &own) - GUIDED_MARGIN * n;
                let mut seen = Vec::new();
                for dy in GUIDED_SPAN {
                    for dx in GUIDED_SPAN {
                        let (ky, kx) = (clampi((y / 2) as isize + dy, h1), clampi((x / 2) as isize + dx, w1));
                        if seen.contains(&(ky, kx)) {
                            continue;
                        }
                        seen.push((ky, kx));
                        let c = (2.0 * flow.data[ky * w1 + kx], 2.0 * flow.data[h1 * w1 + ky * w1 + kx]);
                        let score = window(x, y, &|_, _| c);
                        if score < best {
                            best = score;
                            (out.data[y * w + x], out.data[h * w + y * w + x]) = c;
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn blocks_give_the_per_pixel_rule_bit_for_bit() {
        // Awkward sizes (odd, narrower than a block, one row), flows that reach past the
        // sides (the clamped samples) and ones that stay inside (the contiguous rows).
        let mut rng = Rng::new(71);
        for (h, w, reach) in [(1, 5, 3.0), (3, 4, 2.0), (9, 13, 4.0), (23, 37, 1.5), (30, 41, 12.0), (17, 64, 0.7)] {
            let image = |rng: &mut Rng| {
                let data = (0..h * w)
                    .map(|i| {
                        let (x, y) = ((i % w) as f64, (i / w) as f64);
                        (120.0 + 80.0 * (0.37 * x + 0.21 * y).sin() * (0.19 * y).cos() + rng.range(-6.0, 6.0)) as f32
                    })
                    .collect();
                Tensor::from_vec(Shape3::new(1, h, w), data)
            };
            let (i0, i1) = (image(&mut rng), image(&mut rng));
            let (h1, w1) = (h.div_ceil(2), w.div_ceil(2));
            let flow = Tensor::from_vec(
                Shape3::new(2, h1, w1),
                (0..2 * h1 * w1).map(|_| rng.range(-reach, reach) as f32).collect(),
            );
            let got = flow_guided_upsample(&flow, &i0, &i1).unwrap();
            let want = per_pixel(&flow, &i0, &i1);
            let bilinear = flow_upsample(&flow, h, w, 2.0).unwrap();
            let moved = got.data.iter().zip(&bilinear.data).filter(|(a, b)| a != b).count();
            assert!(got.data == want.data, "{h}x{w} (reach {reach}): blocks differ from the per-pixel rule");
            if h * w > 100 {
                assert!(moved > 0, "{h}x{w}: no pixel took a level-1 vector, so the test shows nothing");
            }
        }
    }

    #[test]
    fn shapes_are_checked() {
        let i0 = Tensor::zeros(Shape3::new(1, 7, 9));
        let flow = Tensor::zeros(Shape3::new(2, 3, 5));
        let err = flow_guided_upsample(&flow, &i0, &i0).unwrap_err().to_string();
        assert!(err.contains("flow is 2x3x5 where 2x4x5"), "{err}");
        let other = Tensor::zeros(Shape3::new(1, 7, 8));
        let err = flow_guided_upsample(&Tensor::zeros(Shape3::new(2, 4, 5)), &i0, &other).unwrap_err().to_string();
        assert!(err.contains("i1 is 1x7x8"), "{err}");
    }
}
