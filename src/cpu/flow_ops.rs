//! CPU twins of the classical-flow shaders: pyramid step, image gradient, the three TV-L1
//! steps, and the median filter.

use rayon::prelude::*;

use super::Tensor;
use crate::error::{Error, Result};
use crate::layers::Shape3;

const BINOMIAL: [f32; 5] = [0.0625, 0.25, 0.375, 0.25, 0.0625];

/// Rows per rayon task for pointwise work on rows of `width` pixels: a few thousand pixels
/// per task, so the small pyramid levels are not dominated by task overhead.
pub(crate) fn rows_per_task(width: usize) -> usize {
    rows_per_task_costing(width, 1)
}

/// `rows_per_task` for work that costs about `cost` times a pointwise op per pixel (a
/// median, a sampled data term): fewer rows per task, so a small level still splits
/// across the workers.
pub(crate) fn rows_per_task_costing(width: usize, cost: usize) -> usize {
    (4096 / (width.max(1) * cost.max(1))).max(1)
}

/// Output size of one pyramid step.
pub fn pyramid_down_size(n: usize) -> usize {
    n.div_ceil(2)
}

/// 5x5 binomial blur (edges clamped) sampled at even pixels: one pyramid step. Each output
/// is the weighted sum of five row sums (each the weighted sum of five pixels, in tap
/// order), as the shader takes it; a task of several output rows takes each input row's
/// sums once and reuses them in the up to three output rows that read it.
pub fn pyramid_down(input: &Tensor) -> Tensor {
    let Shape3 { c, h, w } = input.shape;
    let (oh, ow) = (pyramid_down_size(h), pyramid_down_size(w));
    let mut out = Tensor::zeros(Shape3::new(c, oh, ow));
    let clampi = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    // The five input columns of each output column.
    let columns: Vec<[usize; 5]> =
        (0..ow).map(|ox| std::array::from_fn(|i| clampi(2 * ox as isize + i as isize - 2, w))).collect();
    // Output columns whose taps are all inside: 2 ox - 2 >= 0 and 2 ox + 2 <= w - 1.
    let inner = 1..ow.min((w.saturating_sub(1)) / 2).max(1);
    let row_sums = |src: &[f32], sums: &mut [f32]| {
        for (ox, (s, taps)) in sums.iter_mut().zip(&columns).enumerate() {
            let mut acc = 0.0f32;
            if inner.contains(&ox) {
                let px = &src[2 * ox - 2..2 * ox + 3];
                for (wx, &p) in BINOMIAL.iter().zip(px) {
                    acc += wx * p;
                }
            } else {
                for (wx, &x) in BINOMIAL.iter().zip(taps) {
                    acc += wx * src[x];
                }
            }
            *s = acc;
        }
    };
    let per_task = rows_per_task(ow);
    out.data.par_chunks_mut(ow.max(1) * per_task).enumerate().for_each(|(task, chunk)| {
        // The row sums of the last five input rows read, input row (of all channels) k in
        // slot k % 5: an output row reads five consecutive rows (or repeats of a clamped
        // one), so they never share a slot.
        let mut keys = [usize::MAX; 5];
        let mut sums = vec![0.0f32; 5 * ow];
        for (k, dst) in chunk.chunks_mut(ow.max(1)).enumerate() {
            let row = task * per_task + k;
            let (ch, oy) = (row / oh, row % oh);
            let slots: [usize; 5] = std::array::from_fn(|j| {
                let key = ch * h + clampi(2 * oy as isize + j as isize - 2, h);
                let slot = key % 5;
                if keys[slot] != key {
                    keys[slot] = key;
                    row_sums(&input.data[key * w..][..w], &mut sums[slot * ow..][..ow]);
                }
                slot
            });
            for (ox, d) in dst.iter_mut().enumerate() {
                let mut sum = 0.0f32;
                for (wy, &slot) in BINOMIAL.iter().zip(&slots) {
                    sum += wy * sums[slot * ow + ox];
                }
                *d = sum;
            }
        }
    });
    out
}

/// Central-difference gradient of a one-channel image (one-sided at borders): [Ix, Iy].
/// Each output row is one slice expression (the interior's halved difference is the
/// division by 2 exactly), so it vectorises.
pub fn image_gradient(image: &Tensor) -> Result<Tensor> {
    let Shape3 { c, h, w } = image.shape;
    if c != 1 {
        return Err(Error::shape(format!("image_gradient takes one channel, got {}", image.shape)));
    }
    let mut out = Tensor::zeros(Shape3::new(2, h, w));
    out.data.par_chunks_mut(w.max(1)).with_min_len(rows_per_task(w)).enumerate().for_each(|(row, dst)| {
        let (ch, y) = (row / h, row % h);
        let line = |yy: usize| &image.data[yy * w..][..w];
        if ch == 0 {
            let src = line(y);
            if w == 1 {
                // (I - I) / 1 of a finite pixel.
                dst[0] = 0.0;
                return;
            }
            dst[0] = src[1] - src[0];
            for ((d, &right), &left) in dst[1..w - 1].iter_mut().zip(&src[2..]).zip(&src[..w - 2]) {
                *d = (right - left) * 0.5;
            }
            dst[w - 1] = src[w - 1] - src[w - 2];
        } else {
            let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
            let scale = if y1 - y0 == 2 { 0.5 } else { 1.0 };
            for ((d, &below), &above) in dst.iter_mut().zip(line(y1)).zip(line(y0)) {
                *d = (below - above) * scale;
            }
        }
    });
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
    // One rayon task per few rows, all four channels' rows at once.
    let n = w.max(1);
    let (first, second) = out.data.split_at_mut(2 * h * w);
    let (gxs, gys) = first.split_at_mut(h * w);
    let (g2s, rhos) = second.split_at_mut(h * w);
    let rows = gxs.par_chunks_mut(n).zip(gys.par_chunks_mut(n)).zip(g2s.par_chunks_mut(n).zip(rhos.par_chunks_mut(n)));
    rows.with_min_len(rows_per_task(w)).enumerate().for_each(|(y, ((gx_row, gy_row), (g2_row, rho_row)))| {
        for x in 0..w {
            let (u, v) = (flow.at(0, y, x), flow.at(1, y, x));
            let (sx, sy) = (x as f32 + u, y as f32 + v);
            if !(sx >= 0.0 && sy >= 0.0 && sx <= (w - 1) as f32 && sy <= (h - 1) as f32) {
                continue;
            }
            let warped = bilinear(i1, 0, sx, sy);
            let gx = bilinear(grad1, 0, sx, sy);
            let gy = bilinear(grad1, 1, sx, sy);
            gx_row[x] = gx;
            gy_row[x] = gy;
            g2_row[x] = gx * gx + gy * gy;
            rho_row[x] = warped - gx * u - gy * v - i0.at(0, y, x);
        }
    });
    Ok(out)
}

/// TV-L1 primal step, in place on `flow`: thresholding, then u = v + theta div p.
pub fn tvl1_update_u(state: &Tensor, dual: &Tensor, flow: &mut Tensor, lambda: f32, theta: f32) {
    let (h, w) = (flow.shape.h, flow.shape.w);
    let lt = lambda * theta;
    // Pointwise in `flow`: one rayon task per row, both channels' rows at once.
    let (us, vs) = flow.data.split_at_mut(h * w);
    let rows = us.par_chunks_mut(w.max(1)).zip(vs.par_chunks_mut(w.max(1)));
    fn row_of(t: &Tensor, ch: usize, y: usize) -> &[f32] {
        let w = t.shape.w;
        &t.data[(ch * t.shape.h + y) * w..][..w]
    }
    // The dual rows `divergence` reads, with zeros where it reads none (p = 0 outside and
    // across the last row).
    let zeros = vec![0.0f32; w];
    rows.with_min_len(rows_per_task(w)).enumerate().for_each(|(y, (urow, vrow))| {
        let py_here = |ch: usize| if y == h - 1 { &zeros[..] } else { row_of(dual, ch, y) };
        let py_above = |ch: usize| if y > 0 { row_of(dual, ch, y - 1) } else { &zeros[..] };
        let row = PrimalRow {
            gx: row_of(state, 0, y),
            gy: row_of(state, 1, y),
            g2: row_of(state, 2, y),
            rho_c: row_of(state, 3, y),
            p1x: row_of(dual, 0, y),
            p2x: row_of(dual, 2, y),
            p1y_here: py_here(1),
            p2y_here: py_here(3),
            p1y_above: py_above(1),
            p2y_above: py_above(3),
        };
        primal_row(&row, urow, vrow, lt, theta);
    });
}

/// The rows `tvl1_update_u` reads for one output row.
struct PrimalRow<'a> {
    gx: &'a [f32],
    gy: &'a [f32],
    g2: &'a [f32],
    rho_c: &'a [f32],
    p1x: &'a [f32],
    p2x: &'a [f32],
    p1y_here: &'a [f32],
    p2y_here: &'a [f32],
    p1y_above: &'a [f32],
    p2y_above: &'a [f32],
}

fn primal_row(row: &PrimalRow<'_>, urow: &mut [f32], vrow: &mut [f32], lt: f32, theta: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { primal_row_avx2(row, urow, vrow, lt, theta) };
    }
    primal_row_any(row, urow, vrow, lt, theta)
}

/// `primal_row_any` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn primal_row_avx2(row: &PrimalRow<'_>, urow: &mut [f32], vrow: &mut [f32], lt: f32, theta: f32) {
    primal_row_any(row, urow, vrow, lt, theta)
}

/// One row of `tvl1_update_u`: thresholding, then u = v + theta div p with backward
/// differences (p = 0 left of the first and across the last column). The two edge pixels
/// are taken out of the loop so that it vectorises; each pixel's arithmetic is the same.
#[inline(always)]
fn primal_row_any(r: &PrimalRow<'_>, urow: &mut [f32], vrow: &mut [f32], lt: f32, theta: f32) {
    let w = urow.len();
    if w == 0 {
        return;
    }
    // One pixel, given p1x and p2x here and to the left (0 where div reads none); the
    // thresholding is written as selects so that the loop vectorises.
    #[inline(always)]
    fn pixel(
        (gx, gy, g2, rho_c): (f32, f32, f32, f32),
        (u, v): (f32, f32),
        div1: f32,
        div2: f32,
        lt: f32,
        theta: f32,
    ) -> (f32, f32) {
        let rho = rho_c + gx * u + gy * v;
        let (uu, vv) = if rho < -lt * g2 {
            (u + lt * gx, v + lt * gy)
        } else if rho > lt * g2 {
            (u - lt * gx, v - lt * gy)
        } else if g2 > 1e-10 {
            (u - rho * gx / g2, v - rho * gy / g2)
        } else {
            (u, v)
        };
        (uu + theta * div1, vv + theta * div2)
    }
    let state = |x: usize| (r.gx[x], r.gy[x], r.g2[x], r.rho_c[x]);
    let last = w - 1;
    let here = |p: &[f32], x: usize| if x == last { 0.0 } else { p[x] };
    let left = |p: &[f32], x: usize| if x > 0 { p[x - 1] } else { 0.0 };
    let vertical = |x: usize| (r.p1y_here[x] - r.p1y_above[x], r.p2y_here[x] - r.p2y_above[x]);
    let mut edge = |x: usize| {
        let (dy1, dy2) = vertical(x);
        let div1 = (here(r.p1x, x) - left(r.p1x, x)) + dy1;
        let div2 = (here(r.p2x, x) - left(r.p2x, x)) + dy2;
        (urow[x], vrow[x]) = pixel(state(x), (urow[x], vrow[x]), div1, div2, lt, theta);
    };
    edge(0);
    if last > 0 {
        edge(last);
    }
    if last < 2 {
        return;
    }
    // The interior, 1..last, on slices of one length (no bounds checks in the loop).
    let n = last - 1;
    let (gx, gy, g2, rho_c) = (&r.gx[1..][..n], &r.gy[1..][..n], &r.g2[1..][..n], &r.rho_c[1..][..n]);
    let (p1, p1_left, p2, p2_left) = (&r.p1x[1..][..n], &r.p1x[..n], &r.p2x[1..][..n], &r.p2x[..n]);
    let (p1y, p1y_above) = (&r.p1y_here[1..][..n], &r.p1y_above[1..][..n]);
    let (p2y, p2y_above) = (&r.p2y_here[1..][..n], &r.p2y_above[1..][..n]);
    let (us, vs) = (&mut urow[1..][..n], &mut vrow[1..][..n]);
    for i in 0..n {
        let div1 = (p1[i] - p1_left[i]) + (p1y[i] - p1y_above[i]);
        let div2 = (p2[i] - p2_left[i]) + (p2y[i] - p2y_above[i]);
        (us[i], vs[i]) = pixel((gx[i], gy[i], g2[i], rho_c[i]), (us[i], vs[i]), div1, div2, lt, theta);
    }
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
    let plane = h * w;
    first.zip(second).with_min_len(rows_per_task(w)).enumerate().for_each(|(y, ((a, b), (c, d)))| {
        for (ch, (pxs, pys)) in [(0, (a, b)), (1, (c, d))] {
            let here_row = &flow.data[ch * plane + y * w..][..w];
            let below_row = (y + 1 < h).then(|| &flow.data[ch * plane + (y + 1) * w..][..w]);
            dual_row(here_row, below_row, pxs, pys, k);
        }
    });
}

/// One row of `tvl1_update_p` for one flow channel: forward differences (0 across the last
/// column, and across the last row when `below` is None). The edges are taken out of the
/// loop so that it vectorises; each pixel's arithmetic is the same.
fn dual_row(here: &[f32], below: Option<&[f32]>, pxs: &mut [f32], pys: &mut [f32], k: f32) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { dual_row_avx2(here, below, pxs, pys, k) };
    }
    dual_row_any(here, below, pxs, pys, k)
}

/// `dual_row_any` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn dual_row_avx2(here: &[f32], below: Option<&[f32]>, pxs: &mut [f32], pys: &mut [f32], k: f32) {
    dual_row_any(here, below, pxs, pys, k)
}

#[inline(always)]
fn dual_row_any(here: &[f32], below: Option<&[f32]>, pxs: &mut [f32], pys: &mut [f32], k: f32) {
    let w = here.len();
    if w == 0 {
        return;
    }
    let step = |px: &mut f32, py: &mut f32, dx: f32, dy: f32| {
        let denom = 1.0 + k * (dx * dx + dy * dy).sqrt();
        *px = (*px + k * dx) / denom;
        *py = (*py + k * dy) / denom;
    };
    let (inner_px, last_px) = pxs.split_at_mut(w - 1);
    let (inner_py, last_py) = pys.split_at_mut(w - 1);
    let pairs = here[..w - 1].iter().zip(&here[1..]);
    match below {
        Some(below) => {
            for (((px, py), (&c, &right)), &b) in inner_px.iter_mut().zip(inner_py.iter_mut()).zip(pairs).zip(below) {
                step(px, py, right - c, b - c);
            }
            step(&mut last_px[0], &mut last_py[0], 0.0, below[w - 1] - here[w - 1]);
        }
        None => {
            for ((px, py), (&c, &right)) in inner_px.iter_mut().zip(inner_py.iter_mut()).zip(pairs) {
                step(px, py, right - c, 0.0);
            }
            step(&mut last_px[0], &mut last_py[0], 0.0, 0.0);
        }
    }
}

/// Median of each channel over a (2r+1)^2 window, edges clamped (r <= 2).
pub fn median_filter(input: &Tensor, radius: usize) -> Result<Tensor> {
    if radius > 2 {
        return Err(Error::shape(format!("median_filter radius {radius}, at most 2")));
    }
    let Shape3 { h, w, .. } = input.shape;
    let r = radius as isize;
    let side = 2 * radius + 1;
    let taps = side * side;
    let mut out = Tensor::zeros(input.shape);
    // A NaN has no place in the comparison network's order: such inputs take the plain
    // selection, which sorts in total order like the shader.
    let network = (!input.data.iter().any(|v| v.is_nan())).then(|| median_network(radius));
    // One rayon task per few output rows (of any channel).
    out.data.par_chunks_mut(w.max(1)).with_min_len(rows_per_task_costing(w, 8)).enumerate().for_each(|(row, dst)| {
        let (ch, y) = (row / h, row % h);
        let rows: Vec<&[f32]> = (-r..=r)
            .map(|dy| {
                let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                &input.data[(ch * h + yy) * w..][..w]
            })
            .collect();
        let offsets: Vec<(usize, isize)> = (0..taps).map(|k| (k / side, (k % side) as isize - r)).collect();
        let tap = |k: usize, x: usize| {
            let (dy, dx) = offsets[k];
            rows[dy][(x as isize + dx).clamp(0, w as isize - 1) as usize]
        };
        match &network {
            Some(net) => {
                // MEDIAN_LANES pixels side by side through the network (vectorised). The
                // window's rows are padded with their edge values (what clamping reads) and
                // by a block past the end, so every block loads contiguous runs; the lanes
                // past the row's end are computed and dropped.
                let padded: Vec<Vec<f32>> = rows
                    .iter()
                    .map(|row| {
                        let mut p = Vec::with_capacity(w + 2 * radius + MEDIAN_LANES);
                        p.extend(std::iter::repeat_n(row[0], radius));
                        p.extend_from_slice(row);
                        p.extend(std::iter::repeat_n(row[w - 1], radius + MEDIAN_LANES));
                        p
                    })
                    .collect();
                let mut v = vec![[f32::INFINITY; MEDIAN_LANES]; net.wires];
                for x0 in (0..w).step_by(MEDIAN_LANES) {
                    let lanes = MEDIAN_LANES.min(w - x0);
                    for (k, wire) in v.iter_mut().enumerate() {
                        if k >= taps {
                            *wire = [f32::INFINITY; MEDIAN_LANES];
                        } else {
                            // Tap (dy, dx) of pixel x0 + lane is padded[dy][x0 + lane + dx + radius].
                            let (dy, dx) = offsets[k];
                            let start = (x0 as isize + dx + r) as usize;
                            wire.copy_from_slice(&padded[dy][start..start + MEDIAN_LANES]);
                        }
                    }
                    net.run(&mut v);
                    dst[x0..x0 + lanes].copy_from_slice(&v[taps / 2][..lanes]);
                }
            }
            None => {
                let mut vals = Vec::with_capacity(taps);
                for (x, d) in dst.iter_mut().enumerate() {
                    vals.clear();
                    vals.extend((0..taps).map(|k| tap(k, x)));
                    // The element of rank n/2 in total order: what a full sort would put there.
                    let mid = vals.len() / 2;
                    *d = *vals.select_nth_unstable_by(mid, f32::total_cmp).1;
                }
            }
        }
    });
    Ok(out)
}

/// Pixels one pass of the median network handles side by side: 32, four AVX2 vectors a
/// wire, so each comparator's four min/max pairs are independent and the network runs at
/// the vector units' throughput rather than at the latency of its chain of dependent
/// comparators (with 8 the median was about 25 % of the CPU pipeline's time, with 32 about
/// 7 %, in `perf record` of `deepavo run` at 614x186).
const MEDIAN_LANES: usize = 32;

/// A comparison network whose wire `taps / 2` ends up holding the median of `taps` inputs:
/// Batcher's odd-even merge sort over the next power of two (the extra wires hold +inf),
/// pruned to the comparators that can reach the median wire.
struct MedianNetwork {
    wires: usize,
    comparators: Vec<(usize, usize)>,
}

impl MedianNetwork {
    /// Runs the comparators over `wires` (each MEDIAN_LANES pixels wide).
    fn run(&self, wires: &mut [[f32; MEDIAN_LANES]]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected at run time.
            return unsafe { run_comparators_avx2(&self.comparators, wires) };
        }
        run_comparators(&self.comparators, wires)
    }
}

/// min to wire a, max to wire b, lane by lane (no NaN: the caller checked).
#[inline(always)]
fn run_comparators(comparators: &[(usize, usize)], v: &mut [[f32; MEDIAN_LANES]]) {
    for &(a, b) in comparators {
        let (lo, hi) = (v[a], v[b]);
        for lane in 0..MEDIAN_LANES {
            let (p, q) = (lo[lane], hi[lane]);
            v[a][lane] = if q < p { q } else { p };
            v[b][lane] = if q < p { p } else { q };
        }
    }
}

/// `run_comparators` compiled for AVX2 (one vector per wire).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_comparators_avx2(comparators: &[(usize, usize)], v: &mut [[f32; MEDIAN_LANES]]) {
    run_comparators(comparators, v)
}

/// The network of a (2 radius + 1)^2 window (radius <= 2), built once per radius.
fn median_network(radius: usize) -> &'static MedianNetwork {
    static NETWORKS: [std::sync::OnceLock<MedianNetwork>; 3] =
        [std::sync::OnceLock::new(), std::sync::OnceLock::new(), std::sync::OnceLock::new()];
    NETWORKS[radius].get_or_init(|| build_median_network((2 * radius + 1) * (2 * radius + 1)))
}

fn build_median_network(taps: usize) -> MedianNetwork {
    let n = taps.next_power_of_two();
    let mut all = Vec::new();
    let mut p = 1;
    while p < n {
        let mut k = p;
        while k >= 1 {
            let mut j = k % p;
            while j + k < n {
                for i in 0..k.min(n - j - k) {
                    if (i + j) / (2 * p) == (i + j + k) / (2 * p) {
                        all.push((i + j, i + j + k));
                    }
                }
                j += 2 * k;
            }
            k /= 2;
        }
        p *= 2;
    }
    // Forwards: a comparator whose second wire still holds the +inf padding changes nothing.
    let mut padding: Vec<bool> = (0..n).map(|i| i >= taps).collect();
    all.retain(|&(a, b)| {
        if padding[b] {
            return false;
        }
        // The smaller goes to a, the larger to b: if a held padding, b holds it now.
        padding[b] = padding[a];
        padding[a] = false;
        true
    });
    // Backwards from the median wire: keep what can influence it.
    let mut live = vec![false; n];
    live[taps / 2] = true;
    let mut comparators: Vec<(usize, usize)> = all
        .into_iter()
        .rev()
        .filter(|&(a, b)| {
            let needed = live[a] || live[b];
            if needed {
                live[a] = true;
                live[b] = true;
            }
            needed
        })
        .collect();
    comparators.reverse();
    MedianNetwork { wires: n, comparators }
}

/// One axis of a bilinear sample at `s`, clamped into [0, n - 1]: the two pixel indices
/// and the weight of the second (`bilinear`'s arithmetic, with floor taken by truncation:
/// equal for non-negative values, and no libm call in the search's innermost loop).
#[derive(Clone, Copy)]
struct AxisTap {
    i0: usize,
    i1: usize,
    a: f32,
}

impl AxisTap {
    #[inline(always)]
    fn new(s: f32, n: usize) -> Self {
        let s = s.clamp(0.0, (n - 1) as f32);
        // In [0, n - 1], so the signed conversion (cheaper than the unsigned one) is exact.
        let i = s as i32;
        let i0 = i as usize;
        AxisTap { i0, i1: (i0 + 1).min(n - 1), a: s - i as f32 }
    }
}

/// The search for one row of its grid (`flow_search`'s per-row work) with patch radius `PR`
/// (a constant, so the window loops unroll and the sums stay in registers), inlined into
/// each of the instruction-set variants below.
#[inline(always)]
fn search_row<const PR: usize>(inputs: &SearchInputs<'_>, y: usize, simd: Simd) -> Vec<(f32, f32)> {
    let SearchInputs { i0, i1, flow, stride, radius } = *inputs;
    let Shape3 { h, w, .. } = i0.shape;
    // Output pixel (x, y) searches around image pixel (stride x, stride y).
    let (grid_w, sy, scale) = (flow.shape.w, y * stride, stride as f32);
    let clampi = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let (r, pr) = (radius as isize, PR as isize);
    let side = 2 * PR + 1;
    let reach = r + pr;
    let grid_side = (2 * reach + 1) as usize;
    // Every window start kx has SEARCH_LANES samples after it in a grid row; the cells and
    // lanes past the n candidates stay zero and are ignored.
    let mut p0 = [0.0f32; SEARCH_PATCH_CELLS];
    let mut grid = [0.0f32; SEARCH_GRID_ROWS * SEARCH_GRID_STRIDE];
    let mut xs = [AxisTap { i0: 0, i1: 0, a: 0.0 }; SEARCH_GRID_ROWS];
    let (mut xa, mut xb) = ([0.0f32; SEARCH_GRID_ROWS], [0.0f32; SEARCH_GRID_ROWS]);
    // Lane l scores dx = l - radius.
    let dx2: [f32; SEARCH_LANES] = std::array::from_fn(|l| ((l as isize - r) * (l as isize - r)) as f32);
    let mut out = Vec::with_capacity(grid_w);
    for gx in 0..grid_w {
        out.push({
            let x = gx * stride;
            for (k, (qy, qx)) in (-pr..=pr).flat_map(|qy| (-pr..=pr).map(move |qx| (qy, qx))).enumerate() {
                p0[k] = i0.at(0, clampi(sy as isize + qy, h), clampi(x as isize + qx, w));
            }
            let mean0 = p0[..side * side].iter().sum::<f32>() / (side * side) as f32;
            // Times a power of two and back: exact, so stride 1 is the plain search.
            let (u, v) = (flow.at(0, y, gx) * scale, flow.at(1, y, gx) * scale);
            // The grid's sample columns and rows, each worked out once; each sample is then
            // `bilinear`'s expression over them.
            for (g, tap) in xs[..grid_side].iter_mut().enumerate() {
                *tap = AxisTap::new((x as isize + g as isize - reach) as f32 + u, w);
            }
            // Away from the image's sides the columns are consecutive pixels: contiguous
            // loads, which the compiler vectorises.
            let first = xs[0].i0;
            let consecutive = xs[..grid_side].iter().enumerate().all(|(g, c)| c.i0 == first + g && c.i1 == c.i0 + 1);
            for (g, c) in xs[..grid_side].iter().enumerate() {
                (xa[g], xb[g]) = (c.a, 1.0 - c.a);
            }
            for gy in 0..grid_side {
                let row = AxisTap::new((sy as isize + gy as isize - reach) as f32 + v, h);
                let (ra, rb) = (row.a, 1.0 - row.a);
                let row0 = &i1.data[row.i0 * w..][..w];
                let row1 = &i1.data[row.i1 * w..][..w];
                let cells = &mut grid[gy * SEARCH_GRID_STRIDE..][..grid_side];
                if consecutive {
                    let (r0, r1) = (&row0[first..][..grid_side + 1], &row1[first..][..grid_side + 1]);
                    #[cfg(target_arch = "x86_64")]
                    if !matches!(simd, Simd::Portable) {
                        // SAFETY: a SIMD build runs only where AVX2 was detected.
                        unsafe { sample_grid_row_avx2([r0, r1], [&xa, &xb], (ra, rb), cells) };
                        continue;
                    }
                    for g in 0..grid_side {
                        cells[g] = rb * (xb[g] * r0[g] + xa[g] * r0[g + 1]) + ra * (xb[g] * r1[g] + xa[g] * r1[g + 1]);
                    }
                } else {
                    for (g, (cell, c)) in cells.iter_mut().zip(&xs).enumerate() {
                        *cell = rb * (xb[g] * row0[c.i0] + xa[g] * row0[c.i1])
                            + ra * (xb[g] * row1[c.i0] + xa[g] * row1[c.i1]);
                    }
                }
            }
            let best = best_candidate::<PR>(&Scoring { grid: &grid, p0: &p0, mean0, r, dx2: &dx2 }, simd);
            ((u + best.1 as f32) / scale, (v + best.2 as f32) / scale)
        });
    }
    out
}

/// One row of `search_row`'s sample grid where its columns are consecutive pixels, in AVX2
/// intrinsics: `cells[g]` from `r0[g..g + 2]` and `r1[g..g + 2]`, 8 cells a vector, the
/// last vector masked (no read or write past the slices); each operation the portable
/// loop's, so the same results.
///
/// # Safety
/// The CPU must support AVX2; `r0` and `r1` hold `cells.len() + 1` values and the weight
/// rows at least `cells.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sample_grid_row_avx2(
    [r0, r1]: [&[f32]; 2],
    [xa, xb]: [&[f32; SEARCH_GRID_ROWS]; 2],
    (ra, rb): (f32, f32),
    cells: &mut [f32],
) {
    use std::arch::x86_64::*;
    let n = cells.len();
    assert!(r0.len() > n && r1.len() > n && n <= SEARCH_GRID_ROWS);
    let (ra, rb) = (_mm256_set1_ps(ra), _mm256_set1_ps(rb));
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    for g in (0..n).step_by(8) {
        // Lanes g + l < n: for `cells` and the weights; the second sample of a pair reads
        // one further, which `r0` and `r1` hold.
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32((n - g) as i32), lanes);
        let load = |s: &[f32], k: usize| _mm256_maskload_ps(s.as_ptr().add(k), mask);
        let (wa, wb) = (load(xa, g), load(xb, g));
        let corners = [load(r0, g), load(r0, g + 1), load(r1, g), load(r1, g + 1)];
        let cell = super::lerp2_avx2(corners, [wb, wa], [rb, ra]);
        _mm256_maskstore_ps(cells.as_mut_ptr().add(g), mask, cell);
    }
}

/// Which build of the candidate scoring runs.
#[derive(Clone, Copy)]
enum Simd {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512F: a row of up to 16 candidates (radii 4 to 7) in one vector; smaller radii
    /// score as `Avx2` does.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// `search_row` compiled for AVX2, scoring with AVX2 intrinsics: the same operations in the
/// same order, so the same results.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn search_row_avx2<const PR: usize>(inputs: &SearchInputs<'_>, y: usize) -> Vec<(f32, f32)> {
    search_row::<PR>(inputs, y, Simd::Avx2)
}

/// `search_row` compiled for AVX-512F (and AVX2), scoring rows of more than 8 candidates
/// with AVX-512 intrinsics: the same operations in the same order, so the same results.
///
/// # Safety
/// The CPU must support AVX-512F and AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
unsafe fn search_row_avx512<const PR: usize>(inputs: &SearchInputs<'_>, y: usize) -> Vec<(f32, f32)> {
    search_row::<PR>(inputs, y, Simd::Avx512)
}

fn search_row_best<const PR: usize>(inputs: &SearchInputs<'_>, y: usize) -> Vec<(f32, f32)> {
    #[cfg(target_arch = "x86_64")]
    if 2 * inputs.radius >= 8
        && std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx2")
    {
        // SAFETY: AVX-512F and AVX2 were detected at run time.
        return unsafe { search_row_avx512::<PR>(inputs, y) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { search_row_avx2::<PR>(inputs, y) };
    }
    search_row::<PR>(inputs, y, Simd::Portable)
}

/// What the rows of one search read.
#[derive(Clone, Copy)]
struct SearchInputs<'a> {
    i0: &'a Tensor,
    i1: &'a Tensor,
    flow: &'a Tensor,
    stride: usize,
    radius: usize,
}

/// What the candidate scoring of one pixel reads: its sample grid, its zero-mean patch's
/// cells and mean, the radius and each lane's dx^2.
struct Scoring<'a> {
    grid: &'a [f32; SEARCH_GRID_ROWS * SEARCH_GRID_STRIDE],
    p0: &'a [f32; SEARCH_PATCH_CELLS],
    mean0: f32,
    r: isize,
    dx2: &'a [f32; SEARCH_LANES],
}

/// Each lane's best candidate so far: its cost, |d|^2 and dy.
struct LaneBest {
    cost: [f32; SEARCH_LANES],
    length2: [f32; SEARCH_LANES],
    dy: [f32; SEARCH_LANES],
}

/// The best candidate of one pixel's sample grid: (cost, dx, dy). The costs of one row of
/// candidates (all dx for one dy, one per lane) are summed side by side, each in patch
/// order. Each lane keeps its best candidate: the lowest cost, ties to the shorter offset,
/// then to the first row; the lanes are compared the same way at the end, ties to the
/// first lane. That is a row-major scan's choice, without a branch per candidate.
#[inline(always)]
fn best_candidate<const PR: usize>(s: &Scoring<'_>, simd: Simd) -> (f32, isize, isize) {
    let Scoring { grid, p0, mean0, r, dx2 } = *s;
    let mut lanes =
        LaneBest { cost: [f32::INFINITY; SEARCH_LANES], length2: [0.0; SEARCH_LANES], dy: [0.0; SEARCH_LANES] };
    match simd {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Simd::Avx2` and `Simd::Avx512` are only chosen where AVX2 (and
        // AVX-512F) were detected. One AVX2 vector of lanes covers radii up to 3.
        Simd::Avx2 | Simd::Avx512 => unsafe {
            if 2 * r >= 8 && matches!(simd, Simd::Avx512) {
                score_rows_avx512::<PR>(s, &mut lanes)
            } else if 2 * r < 8 {
                score_rows_avx2::<PR, 1>(s, &mut lanes)
            } else {
                score_rows_avx2::<PR, 2>(s, &mut lanes)
            }
        },
        Simd::Portable => {
            let side = 2 * PR + 1;
            let area = (side * side) as f32;
            for dy in -r..=r {
                let rows = &grid[(dy + r) as usize * SEARCH_GRID_STRIDE..];
                let window = |ky: usize, kx: usize| &rows[ky * SEARCH_GRID_STRIDE + kx..][..SEARCH_LANES];
                let mut sum1 = [0.0f32; SEARCH_LANES];
                for ky in 0..side {
                    for kx in 0..side {
                        for (s, &g) in sum1.iter_mut().zip(window(ky, kx)) {
                            *s += g;
                        }
                    }
                }
                let mean1 = sum1.map(|s| s / area);
                let mut cost = [0.0f32; SEARCH_LANES];
                for ky in 0..side {
                    for kx in 0..side {
                        let a = p0[ky * side + kx] - mean0;
                        for ((c, &g), &m) in cost.iter_mut().zip(window(ky, kx)).zip(&mean1) {
                            *c += (a - (g - m)).abs();
                        }
                    }
                }
                let (dyf, dy2) = (dy as f32, (dy * dy) as f32);
                for l in 0..SEARCH_LANES {
                    let length2 = dx2[l] + dy2;
                    let (c, bc) = (cost[l], lanes.cost[l]);
                    if c < bc || (c == bc && length2 < lanes.length2[l]) {
                        (lanes.cost[l], lanes.length2[l], lanes.dy[l]) = (c, length2, dyf);
                    }
                }
            }
        }
    }
    let mut best = (f32::INFINITY, 0.0f32, 0isize, 0.0f32);
    for i in 0..(2 * r + 1) as usize {
        let (c, length2, dyf) = (lanes.cost[i], lanes.length2[i], lanes.dy[i]);
        if c < best.0 || (c == best.0 && (length2 < best.1 || (length2 == best.1 && dyf < best.3))) {
            best = (c, length2, i as isize - r, dyf);
        }
    }
    (best.0, best.2, best.3 as isize)
}

/// `best_candidate`'s rows in AVX2 intrinsics: lanes 0-7 (and 8-15 when `HALVES` is 2) in
/// one vector each, each operation the portable one's (the absolute value clears the sign
/// bit, as `f32::abs`). Lanes past the vectors keep the caller's values.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn score_rows_avx2<const PR: usize, const HALVES: usize>(s: &Scoring<'_>, lanes: &mut LaneBest) {
    use std::arch::x86_64::*;
    let Scoring { grid, p0, mean0, r, dx2 } = *s;
    let side = 2 * PR + 1;
    let area = _mm256_set1_ps((side * side) as f32);
    let magnitude = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    let a: [__m256; SEARCH_PATCH_CELLS] = std::array::from_fn(|k| _mm256_set1_ps(p0[k] - mean0));
    let dx2: [__m256; HALVES] = std::array::from_fn(|h| _mm256_loadu_ps(dx2.as_ptr().add(8 * h)));
    // Per half: (cost, |d|^2, dy) of each lane's best candidate.
    let mut best = [[_mm256_set1_ps(f32::INFINITY), _mm256_setzero_ps(), _mm256_setzero_ps()]; HALVES];
    let base = grid.as_ptr();
    for dy in -r..=r {
        let rows = base.add((dy + r) as usize * SEARCH_GRID_STRIDE);
        // Every window lies inside the grid: its rows are SEARCH_GRID_STRIDE long and a
        // window starts at most 2 PR cells in.
        let window = |ky: usize, kx: usize, h: usize| _mm256_loadu_ps(rows.add(ky * SEARCH_GRID_STRIDE + kx + 8 * h));
        let mut sum = [_mm256_setzero_ps(); HALVES];
        for ky in 0..side {
            for kx in 0..side {
                for (h, s) in sum.iter_mut().enumerate() {
                    *s = _mm256_add_ps(*s, window(ky, kx, h));
                }
            }
        }
        let mean = sum.map(|s| _mm256_div_ps(s, area));
        let mut cost = [_mm256_setzero_ps(); HALVES];
        for ky in 0..side {
            for kx in 0..side {
                let ak = a[ky * side + kx];
                for (h, c) in cost.iter_mut().enumerate() {
                    let d = _mm256_sub_ps(ak, _mm256_sub_ps(window(ky, kx, h), mean[h]));
                    *c = _mm256_add_ps(*c, _mm256_and_ps(d, magnitude));
                }
            }
        }
        let (dyf, dy2) = (_mm256_set1_ps(dy as f32), _mm256_set1_ps((dy * dy) as f32));
        for h in 0..HALVES {
            let b = &mut best[h];
            let length2 = _mm256_add_ps(dx2[h], dy2);
            let lower = _mm256_cmp_ps::<_CMP_LT_OQ>(cost[h], b[0]);
            let tie =
                _mm256_and_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(cost[h], b[0]), _mm256_cmp_ps::<_CMP_LT_OQ>(length2, b[1]));
            let better = _mm256_or_ps(lower, tie);
            b[0] = _mm256_blendv_ps(b[0], cost[h], better);
            b[1] = _mm256_blendv_ps(b[1], length2, better);
            b[2] = _mm256_blendv_ps(b[2], dyf, better);
        }
    }
    for (k, out) in [&mut lanes.cost, &mut lanes.length2, &mut lanes.dy].into_iter().enumerate() {
        for (h, b) in best.iter().enumerate() {
            _mm256_storeu_ps(out.as_mut_ptr().add(8 * h), b[k]);
        }
    }
}

/// `score_rows_avx2` with all 16 lanes in one AVX-512 vector: each operation the portable
/// one's (the absolute value clears the sign bit, as `f32::abs`).
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn score_rows_avx512<const PR: usize>(s: &Scoring<'_>, lanes: &mut LaneBest) {
    use std::arch::x86_64::*;
    let Scoring { grid, p0, mean0, r, dx2 } = *s;
    const _: () = assert!(SEARCH_LANES == 16, "one AVX-512 vector of lanes");
    let side = 2 * PR + 1;
    let area = _mm512_set1_ps((side * side) as f32);
    let a: [__m512; SEARCH_PATCH_CELLS] = std::array::from_fn(|k| _mm512_set1_ps(p0[k] - mean0));
    let dx2 = _mm512_loadu_ps(dx2.as_ptr());
    let (mut best_cost, mut best_length2, mut best_dy) =
        (_mm512_set1_ps(f32::INFINITY), _mm512_setzero_ps(), _mm512_setzero_ps());
    let base = grid.as_ptr();
    for dy in -r..=r {
        let rows = base.add((dy + r) as usize * SEARCH_GRID_STRIDE);
        // Every window lies inside the grid (see `score_rows_avx2`).
        let window = |ky: usize, kx: usize| _mm512_loadu_ps(rows.add(ky * SEARCH_GRID_STRIDE + kx));
        let mut sum = _mm512_setzero_ps();
        for ky in 0..side {
            for kx in 0..side {
                sum = _mm512_add_ps(sum, window(ky, kx));
            }
        }
        let mean = _mm512_div_ps(sum, area);
        let mut cost = _mm512_setzero_ps();
        for ky in 0..side {
            for kx in 0..side {
                let d = _mm512_sub_ps(a[ky * side + kx], _mm512_sub_ps(window(ky, kx), mean));
                cost = _mm512_add_ps(cost, _mm512_abs_ps(d));
            }
        }
        let length2 = _mm512_add_ps(dx2, _mm512_set1_ps((dy * dy) as f32));
        let lower = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(cost, best_cost);
        let tie =
            _mm512_cmp_ps_mask::<_CMP_EQ_OQ>(cost, best_cost) & _mm512_cmp_ps_mask::<_CMP_LT_OQ>(length2, best_length2);
        let better = lower | tie;
        best_cost = _mm512_mask_blend_ps(better, best_cost, cost);
        best_length2 = _mm512_mask_blend_ps(better, best_length2, length2);
        best_dy = _mm512_mask_blend_ps(better, best_dy, _mm512_set1_ps(dy as f32));
    }
    _mm512_storeu_ps(lanes.cost.as_mut_ptr(), best_cost);
    _mm512_storeu_ps(lanes.length2.as_mut_ptr(), best_length2);
    _mm512_storeu_ps(lanes.dy.as_mut_ptr(), best_dy);
}

/// The largest search radius and patch radius the CPU search is built for (the GPU's).
const SEARCH_MAX_RADIUS: usize = crate::gpu::MAX_SEARCH_RADIUS;
const SEARCH_MAX_PATCH: usize = crate::gpu::MAX_SEARCH_PATCH;
/// Cells of the largest zero-mean patch.
const SEARCH_PATCH_CELLS: usize = (2 * SEARCH_MAX_PATCH + 1) * (2 * SEARCH_MAX_PATCH + 1);
/// Rows (and used columns) of the largest sample grid of one pixel.
const SEARCH_GRID_ROWS: usize = 2 * (SEARCH_MAX_RADIUS + SEARCH_MAX_PATCH) + 1;
const _: () =
    assert!(2 * SEARCH_MAX_RADIUS < SEARCH_LANES && SEARCH_MAX_PATCH == 2, "flow_search's lanes and patch radii");
/// A grid row holds every window start's SEARCH_LANES samples.
const SEARCH_GRID_STRIDE: usize = if SEARCH_GRID_ROWS > 2 * SEARCH_MAX_PATCH + SEARCH_LANES {
    SEARCH_GRID_ROWS
} else {
    2 * SEARCH_MAX_PATCH + SEARCH_LANES
};

/// Candidates of one row (all dx for one dy) the search scores side by side.
const SEARCH_LANES: usize = 16;

/// The strides `flow_search` takes (powers of two, so its scaling is exact).
pub const SEARCH_STRIDES: [usize; 2] = [1, 2];

/// Discrete matching step for large displacements: for every pixel p, tries the integer
/// offsets d in [-radius, radius]^2 around its current flow u and keeps u + d with the
/// lowest zero-mean SAD between the (2 patch + 1)^2 patch of `i0` at p and that of `i1`
/// at p + u + d (bilinear, sample coordinates clamped to the image). The patch mean is
/// removed so exposure changes do not bias the choice. Ties keep the shorter offset (then
/// the first in row-major order), so flat regions keep their flow.
///
/// With `stride` s above 1 only every s-th pixel of every s-th row is searched: `flow` is
/// then the coarser grid of those pixels, 2 x ceil(H / s) x ceil(W / s) in its own units
/// (the next pyramid level's flow for s = 2), grid pixel (x, y) searches around image pixel
/// (s x, s y) from s times its vector, and the result is on that grid in its units. Each
/// searched pixel's result is the stride-1 search's at that pixel from
/// `flow_upsample(flow, H, W, s)` divided by s, bit for bit (s is a power of two).
///
/// All candidates of one pixel share u's fractional part, so their patches are windows of
/// one (2 (radius + patch) + 1)^2 grid of `i1` samples taken once.
pub fn flow_search(
    i0: &Tensor,
    i1: &Tensor,
    flow: &Tensor,
    stride: usize,
    radius: usize,
    patch: usize,
) -> Result<Tensor> {
    let Shape3 { h, w, .. } = i0.shape;
    if !SEARCH_STRIDES.contains(&stride) {
        return Err(Error::shape(format!("flow_search: stride {stride}, expected one of {SEARCH_STRIDES:?}")));
    }
    let (gh, gw) = (h.div_ceil(stride), w.div_ceil(stride));
    for (name, t, c, th, tw) in [("i0", i0, 1, h, w), ("i1", i1, 1, h, w), ("flow", flow, 2, gh, gw)] {
        if t.shape != Shape3::new(c, th, tw) {
            return Err(Error::shape(format!(
                "flow_search: {name} is {}, expected {} for a {h}x{w} image at stride {stride}",
                t.shape,
                Shape3::new(c, th, tw)
            )));
        }
    }
    if patch == 0 {
        // A one-pixel zero-mean patch is always 0: every offset would tie.
        return Err(Error::shape("flow_search: patch radius 0 has no zero-mean cost; use 1 or more".to_string()));
    }
    if radius > SEARCH_MAX_RADIUS || patch > SEARCH_MAX_PATCH {
        return Err(Error::shape(format!(
            "flow_search: radius {radius} and patch radius {patch}: at most {SEARCH_MAX_RADIUS} and {SEARCH_MAX_PATCH}"
        )));
    }
    // One rayon task per row.
    let inputs = SearchInputs { i0, i1, flow, stride, radius };
    let row = |y| match patch {
        1 => search_row_best::<1>(&inputs, y),
        _ => search_row_best::<2>(&inputs, y),
    };
    let rows: Vec<Vec<(f32, f32)>> = (0..gh).into_par_iter().map(row).collect();
    let mut out = flow.clone();
    for (y, row) in rows.iter().enumerate() {
        for (x, &(u, v)) in row.iter().enumerate() {
            *out.at_mut(0, y, x) = u;
            *out.at_mut(1, y, x) = v;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::test_rng::Rng;

    /// `image_gradient` against the definition: (I(x + 1) - I(x - 1)) / 2 inside, the
    /// one-sided difference at a side, 0 across a side of one pixel; bit for bit.
    #[test]
    fn the_image_gradient_is_the_central_difference() {
        let mut rng = Rng::new(17);
        for (h, w) in [(1, 1), (1, 7), (6, 1), (2, 2), (13, 29), (37, 70)] {
            let data: Vec<f32> = (0..h * w).map(|_| rng.range(0.0, 255.0) as f32).collect();
            let image = Tensor::from_vec(Shape3::new(1, h, w), data);
            let g = image_gradient(&image).unwrap();
            for y in 0..h {
                for x in 0..w {
                    let (x0, x1) = (x.saturating_sub(1), (x + 1).min(w - 1));
                    let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
                    let gx = (image.at(0, y, x1) - image.at(0, y, x0)) / (x1 - x0).max(1) as f32;
                    let gy = (image.at(0, y1, x) - image.at(0, y0, x)) / (y1 - y0).max(1) as f32;
                    assert_eq!((g.at(0, y, x), g.at(1, y, x)), (gx, gy), "{h}x{w} at ({x}, {y})");
                }
            }
        }
    }

    /// Random 0..255 images of an awkward size and a random start flow reaching past the
    /// sides, so both the consecutive and the clamped grid paths run.
    fn inputs(h: usize, w: usize, seed: u64) -> (Tensor, Tensor, Tensor) {
        let mut rng = Rng::new(seed);
        let mut plane = |c: usize, scale: f64| {
            let data = (0..c * h * w).map(|_| rng.range(0.0, scale) as f32).collect();
            Tensor::from_vec(Shape3::new(c, h, w), data)
        };
        let (i0, i1) = (plane(1, 255.0), plane(1, 255.0));
        let mut flow = plane(2, 14.0);
        flow.data.iter_mut().for_each(|f| *f -= 7.0);
        (i0, i1, flow)
    }

    #[test]
    fn the_simd_scoring_chooses_what_the_portable_one_does() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            for (seed, radius) in [(1u64, 0usize), (2, 3), (4, 4), (5, 5), (3, SEARCH_MAX_RADIUS)] {
                let (i0, i1, flow) = inputs(13, 29, seed);
                for y in 0..13 {
                    let inputs = SearchInputs { i0: &i0, i1: &i1, flow: &flow, stride: 1, radius };
                    // SAFETY: AVX2 was detected above.
                    for (pr, portable, simd) in unsafe {
                        [
                            (1, search_row::<1>(&inputs, y, Simd::Portable), search_row_avx2::<1>(&inputs, y)),
                            (2, search_row::<2>(&inputs, y, Simd::Portable), search_row_avx2::<2>(&inputs, y)),
                        ]
                    } {
                        assert_eq!(portable, simd, "row {y}, radius {radius}, patch radius {pr}");
                    }
                    if std::arch::is_x86_feature_detected!("avx512f") {
                        // SAFETY: AVX-512F and AVX2 were detected.
                        for (pr, portable, simd) in unsafe {
                            [
                                (1, search_row::<1>(&inputs, y, Simd::Portable), search_row_avx512::<1>(&inputs, y)),
                                (2, search_row::<2>(&inputs, y, Simd::Portable), search_row_avx512::<2>(&inputs, y)),
                            ]
                        } {
                            assert_eq!(portable, simd, "AVX-512: row {y}, radius {radius}, patch radius {pr}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn the_pyramid_step_reusing_row_sums_equals_the_direct_sum() {
        // The 25-tap sum of every output pixel, written out, against the row-sum form, on
        // sizes whose tasks cross channels and whose sides clamp (1 and 2 wide too).
        for (c, h, w, seed) in [(2, 37, 29, 1u64), (1, 5, 1, 2), (3, 2, 7, 3), (1, 93, 307, 4)] {
            let mut rng = Rng::new(seed);
            let data = (0..c * h * w).map(|_| rng.range(0.0, 255.0) as f32).collect();
            let input = Tensor::from_vec(Shape3::new(c, h, w), data);
            let out = pyramid_down(&input);
            let clampi = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
            for ch in 0..c {
                for oy in 0..out.shape.h {
                    for ox in 0..out.shape.w {
                        let mut sum = 0.0f32;
                        for (j, wy) in BINOMIAL.iter().enumerate() {
                            let y = clampi(2 * oy as isize + j as isize - 2, h);
                            let mut row = 0.0f32;
                            for (i, wx) in BINOMIAL.iter().enumerate() {
                                row += wx * input.at(ch, y, clampi(2 * ox as isize + i as isize - 2, w));
                            }
                            sum += wy * row;
                        }
                        assert_eq!(out.at(ch, oy, ox), sum, "{c}x{h}x{w}: ({ch}, {oy}, {ox})");
                    }
                }
            }
        }
    }

    #[test]
    fn the_lane_scoring_keeps_the_row_major_choice() {
        // Flat images: every candidate ties, so the shortest offset (zero) must win; a
        // copy shifted by (2, -1) must be found exactly.
        let (h, w) = (11, 23);
        let flat = Tensor::from_vec(Shape3::new(1, h, w), vec![7.0; h * w]);
        let zero = Tensor::zeros(Shape3::new(2, h, w));
        assert!(flow_search(&flat, &flat, &zero, 1, 4, 1).unwrap().data.iter().all(|&f| f == 0.0));
        let (i0, _, _) = inputs(h, w, 9);
        let mut i1 = i0.clone();
        for y in 0..h {
            for x in 0..w {
                let (sx, sy) = ((x as isize - 2).clamp(0, w as isize - 1), (y as isize + 1).clamp(0, h as isize - 1));
                *i1.at_mut(0, y, x) = i0.at(0, sy as usize, sx as usize);
            }
        }
        let found = flow_search(&i0, &i1, &zero, 1, 4, 1).unwrap();
        for y in 3..h - 3 {
            for x in 4..w - 4 {
                assert_eq!((found.at(0, y, x), found.at(1, y, x)), (2.0, -1.0), "pixel ({x}, {y})");
            }
        }
        // Rows alternating between two values, the second frame one row on: dy = -1 and
        // dy = +1 match exactly and are equally short, so the first row (dy = -1) wins.
        let stripes = |phase: usize| {
            let data = (0..h * w).map(|i| if (i / w + phase).is_multiple_of(2) { 10.0 } else { 50.0 }).collect();
            Tensor::from_vec(Shape3::new(1, h, w), data)
        };
        let found = flow_search(&stripes(0), &stripes(1), &zero, 1, 4, 1).unwrap();
        for y in 5..h - 5 {
            for x in 0..w {
                assert_eq!((found.at(0, y, x), found.at(1, y, x)), (0.0, -1.0), "pixel ({x}, {y})");
            }
        }
    }
}
