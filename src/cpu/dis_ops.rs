//! CPU twins of the dense-inverse-search shaders (`dis_patch_search`, `dis_densify`,
//! `dis_refine`, `flow_upsample`): the reference the GPU tests compare against, and the
//! CPU backend of the default flow (row tasks on rayon; the patch loops are written over
//! fixed-size rows so they vectorise).
//!
//! One sampling rule everywhere: a displacement `d` is split into `floor(d)` and its
//! fraction, the integer part is added to the pixel index, both indices of the bilinear
//! pair are clamped to the image, and the value is
//! `(1 - ay) ((1 - ax) a + ax b) + ay ((1 - ax) c + ax d)`. For a patch moved by one vector
//! every pixel shares the weights, so a patch row is two contiguous loads away from the
//! sides.

use rayon::prelude::*;

use super::Tensor;
use crate::error::{Error, Result};
use crate::layers::Shape3;

/// Largest patch side the patch search has room for (its private arrays on the GPU).
pub const MAX_PATCH_SIZE: usize = 12;

/// Where the patches of one pyramid level lie: patch i starts at `min(i * stride, n - size)`
/// on each axis, so the last patch is flush with the far side and every pixel is covered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PatchGrid {
    pub size: usize,
    pub stride: usize,
    /// Patches per row and per column.
    pub nx: usize,
    pub ny: usize,
    pub width: usize,
    pub height: usize,
}

impl PatchGrid {
    pub fn new(height: usize, width: usize, size: usize, stride: usize) -> Result<Self> {
        if size == 0 || stride == 0 || stride > size || height < size || width < size {
            return Err(Error::shape(format!(
                "patch grid of {size}x{size} patches at stride {stride} on a {width}x{height} level \
                 (the level must be at least one patch and the stride at most the patch size)"
            )));
        }
        let count = |n: usize| (n - size).div_ceil(stride) + 1;
        Ok(PatchGrid { size, stride, nx: count(width), ny: count(height), width, height })
    }

    /// The patch search and the propagation are built for the sizes in `PATCH_SIZES`
    /// (their shaders' arrays and the CPU twins' const generics); other sizes are an error
    /// naming `op`.
    pub fn check_size(&self, op: &str) -> Result<()> {
        if !PATCH_SIZES.contains(&self.size) {
            return Err(Error::shape(format!("{op}: patch size {} is not one of {PATCH_SIZES:?}", self.size)));
        }
        Ok(())
    }

    /// First pixel of patch `i` along an axis of `n` pixels.
    #[inline]
    pub fn origin(&self, i: usize, n: usize) -> usize {
        (i * self.stride).min(n - self.size)
    }

    /// The patches (indices along one axis) whose span covers pixel `p` of an axis with
    /// `count` patches and `n` pixels, as an inclusive range plus the flush last patch when
    /// it covers `p` outside that range.
    #[inline]
    pub fn covering(&self, p: usize, count: usize, n: usize) -> (usize, usize, bool) {
        let (s, size) = (self.stride, self.size);
        let lo = (p + 1).saturating_sub(size).div_ceil(s);
        let hi = (p / s).min(count - 1);
        let last_extra = hi < count - 1 && p >= n - size;
        (lo, hi, last_extra)
    }
}

/// Splits a displacement into its integer part and fraction (the one sampling rule).
#[inline(always)]
fn split(d: f32) -> (isize, f32) {
    let f = d.floor();
    (f as isize, d - f)
}

#[inline(always)]
fn clampi(v: isize, n: usize) -> usize {
    v.clamp(0, n as isize - 1) as usize
}

#[inline(always)]
fn lerp2(a: f32, b: f32, c: f32, d: f32, ax: f32, ay: f32) -> f32 {
    (1.0 - ay) * ((1.0 - ax) * a + ax * b) + ay * ((1.0 - ax) * c + ax * d)
}

/// Bilinear sample of plane `data` (h x w) at integer pixel (x, y) moved by (ix, iy) whole
/// pixels plus the fraction (ax, ay), indices clamped.
#[inline(always)]
pub(crate) fn sample(data: &[f32], h: usize, w: usize, x: isize, y: isize, ax: f32, ay: f32) -> f32 {
    let (x0, x1) = (clampi(x, w), clampi(x + 1, w));
    let (y0, y1) = (clampi(y, h), clampi(y + 1, h));
    lerp2(data[y0 * w + x0], data[y0 * w + x1], data[y1 * w + x0], data[y1 * w + x1], ax, ay)
}

/// `sample` at (sx + dx, sy + dy); `interior` says the whole 2x2 footprint of every offset
/// |dx|, |dy| <= 1 lies in the image, and `base` is then the index of (sx, sy).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn sample_near(
    data: &[f32],
    h: usize,
    w: usize,
    (sx, sy): (isize, isize),
    (dx, dy): (isize, isize),
    (ax, ay): (f32, f32),
    interior: bool,
    base: usize,
) -> f32 {
    if interior {
        let i = (base as isize + dy * w as isize + dx) as usize;
        lerp2(data[i], data[i + 1], data[i + w], data[i + w + 1], ax, ay)
    } else {
        sample(data, h, w, sx + dx, sy + dy, ax, ay)
    }
}

/// Bilinear sample at a real coordinate (sx, sy), clamped into the image first (the
/// coarse-to-fine reads of a coarser flow).
#[inline(always)]
pub(crate) fn sample_at(data: &[f32], h: usize, w: usize, sx: f32, sy: f32) -> f32 {
    let sx = sx.clamp(0.0, (w - 1) as f32);
    let sy = sy.clamp(0.0, (h - 1) as f32);
    let (ix, ax) = split(sx);
    let (iy, ay) = split(sy);
    sample(data, h, w, ix, iy, ax, ay)
}

fn check(name: &str, t: &Tensor, c: usize, h: usize, w: usize, op: &str) -> Result<()> {
    if t.shape != Shape3::new(c, h, w) {
        return Err(Error::shape(format!("{op}: {name} is {} where {c}x{h}x{w} is needed", t.shape)));
    }
    Ok(())
}

/// Where a patch search starts: a dense flow of this level (`factor` 1) or of the next
/// coarser one (`factor` 2, read at half the coordinates and doubled), or zero.
#[derive(Clone, Copy)]
pub struct PatchInit<'a> {
    pub flow: Option<&'a Tensor>,
    pub factor: f32,
}

/// Inverse-compositional Gauss-Newton search of every patch of `grid` (Kroeger et al. 2016):
/// the template is the mean-normalised patch of `i0` with its gradients `grad0` (their
/// 2x2 Hessian once per patch), the patch of `i1` moved by the current vector is sampled
/// and mean-normalised, and the vector moves by -H^-1 sum(g (I1(x + u) - I0(x))).
/// The start value is the initial flow read at the patch centre. `iterations` steps are
/// taken (fewer when a step is below 1e-2 px); the result is the vector with the lowest
/// mean-normalised SSD of all those evaluated, so a patch whose error grows keeps its start
/// value, and so does one whose best vector lies farther than the patch size from the start
/// (it has locked onto other texture). Returns the patch state, 3 x ny x nx: the vectors'
/// u and v planes and, third, each kept vector's mean-normalised SSD (what `dis_propagate`
/// compares against).
pub fn dis_patch_search(
    i0: &Tensor,
    grad0: &Tensor,
    i1: &Tensor,
    init: PatchInit<'_>,
    grid: PatchGrid,
    iterations: usize,
) -> Result<Tensor> {
    let (h, w) = (grid.height, grid.width);
    let op = "dis_patch_search";
    check("i0", i0, 1, h, w, op)?;
    check("grad0", grad0, 2, h, w, op)?;
    check("i1", i1, 1, h, w, op)?;
    if let Some(f) = init.flow {
        if f.shape.c != 2 {
            return Err(Error::shape(format!("{op}: initial flow is {}, needs 2 channels", f.shape)));
        }
    }
    grid.check_size(op)?;
    let n = grid.nx * grid.ny;
    let mut out = Tensor::zeros(Shape3::new(PATCH_STATE_PLANES, grid.ny, grid.nx));
    let (us, rest) = out.data.split_at_mut(n);
    let (vs, ssds) = rest.split_at_mut(n);
    let rows = us.par_chunks_mut(grid.nx).zip(vs.par_chunks_mut(grid.nx)).zip(ssds.par_chunks_mut(grid.nx));
    rows.enumerate().for_each(|(py, ((urow, vrow), ssdrow))| {
        let row = SearchRow { i0, grad0, i1, init, grid: &grid, py, iterations };
        let out = PatchRow { u: urow, v: vrow, ssd: ssdrow };
        match grid.size {
            4 => search_row::<4>(&row, out),
            6 => search_row::<6>(&row, out),
            8 => search_row::<8>(&row, out),
            10 => search_row::<10>(&row, out),
            12 => search_row::<12>(&row, out),
            _ => unreachable!("checked against PATCH_SIZES above"),
        }
    });
    Ok(out)
}

/// Planes of the patch state that `dis_patch_search` writes and `dis_propagate` and
/// `dis_densify` read: u, v, and the mean-normalised SSD of the vector.
pub const PATCH_STATE_PLANES: usize = 3;

/// One grid row of the patch state: its u, v and SSD rows.
struct PatchRow<'a> {
    u: &'a mut [f32],
    v: &'a mut [f32],
    ssd: &'a mut [f32],
}

/// The patch state (3 x ny x nx, as `dis_patch_search` writes it) of the patch vectors
/// `vectors` (2 x ny x nx): the vectors with the mean-normalised SSD of each, the same
/// sums as the patch search's. For vectors that did not come from the patch search.
pub fn dis_patch_state(i0: &Tensor, i1: &Tensor, vectors: &Tensor, grid: PatchGrid) -> Result<Tensor> {
    let (h, w) = (grid.height, grid.width);
    let op = "dis_patch_state";
    check("i0", i0, 1, h, w, op)?;
    check("i1", i1, 1, h, w, op)?;
    check("vectors", vectors, 2, grid.ny, grid.nx, op)?;
    grid.check_size(op)?;
    let n = grid.nx * grid.ny;
    let mut out = Tensor::zeros(Shape3::new(PATCH_STATE_PLANES, grid.ny, grid.nx));
    out.data[..2 * n].copy_from_slice(&vectors.data);
    let (uv, ssds) = out.data.split_at_mut(2 * n);
    let (us, vs) = uv.split_at(n);
    ssds.par_chunks_mut(grid.nx).enumerate().for_each(|(py, ssdrow)| {
        let row = SsdRow { i0: &i0.data, i1: &i1.data, grid: &grid, py };
        let (urow, vrow) = (&us[py * grid.nx..][..grid.nx], &vs[py * grid.nx..][..grid.nx]);
        match grid.size {
            4 => row_ssd::<4>(&row, urow, vrow, ssdrow),
            6 => row_ssd::<6>(&row, urow, vrow, ssdrow),
            8 => row_ssd::<8>(&row, urow, vrow, ssdrow),
            10 => row_ssd::<10>(&row, urow, vrow, ssdrow),
            12 => row_ssd::<12>(&row, urow, vrow, ssdrow),
            _ => unreachable!("checked against PATCH_SIZES above"),
        }
    });
    Ok(out)
}

fn row_ssd<const P: usize>(row: &SsdRow<'_>, urow: &[f32], vrow: &[f32], ssdrow: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { row_ssd_avx2::<P>(row, urow, vrow, ssdrow) };
    }
    row_ssd_any::<P, false>(row, urow, vrow, ssdrow)
}

/// `row_ssd_any` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn row_ssd_avx2<const P: usize>(row: &SsdRow<'_>, urow: &[f32], vrow: &[f32], ssdrow: &mut [f32]) {
    row_ssd_any::<P, true>(row, urow, vrow, ssdrow)
}

#[inline(always)]
fn row_ssd_any<const P: usize, const AVX2: bool>(row: &SsdRow<'_>, urow: &[f32], vrow: &[f32], ssdrow: &mut [f32]) {
    for (px, ssd) in ssdrow.iter_mut().enumerate() {
        *ssd = patch_ssd::<P, AVX2>(row, px, (urow[px], vrow[px]));
    }
}

/// The mean-normalised SSD of patch `px` of the row moved by (u, v): `evaluate_patch`'s,
/// which needs no gradients for it (it takes zeros).
#[inline(always)]
fn patch_ssd<const P: usize, const AVX2: bool>(row: &SsdRow<'_>, px: usize, (u, v): (f32, f32)) -> f32 {
    let SsdRow { i0, i1, grid, py } = *row;
    let (h, w) = (grid.height, grid.width);
    let (ox, oy) = (grid.origin(px, w), grid.origin(py, h));
    let zeros = [[0.0f32; P]; P];
    let mut t = [[0.0f32; P]; P];
    for (r, line) in t.iter_mut().enumerate() {
        line.copy_from_slice(&i0[(oy + r) * w + ox..][..P]);
    }
    let patch = Template { t: &t, gx: &zeros, gy: &zeros, i1, h, w, ox, oy };
    evaluate_patch::<P, AVX2>(&patch, u, v).0
}

/// What the patches of one grid row read.
struct SearchRow<'a> {
    i0: &'a Tensor,
    grad0: &'a Tensor,
    i1: &'a Tensor,
    init: PatchInit<'a>,
    grid: &'a PatchGrid,
    py: usize,
    iterations: usize,
}

fn search_row<const P: usize>(row: &SearchRow<'_>, out: PatchRow<'_>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { search_row_avx2::<P>(row, out) };
    }
    search_row_any::<P, false>(row, out)
}

/// `search_row_any` compiled for AVX2 (a patch row of 8 is one vector, evaluated with
/// intrinsics where the patch lies inside the image).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn search_row_avx2<const P: usize>(row: &SearchRow<'_>, out: PatchRow<'_>) {
    search_row_any::<P, true>(row, out)
}

#[inline(always)]
fn search_row_any<const P: usize, const AVX2: bool>(row: &SearchRow<'_>, out: PatchRow<'_>) {
    for px in 0..row.grid.nx {
        let (u, v, ssd) =
            search_one::<P, AVX2>(row.i0, row.grad0, row.i1, row.init, row.grid, px, row.py, row.iterations);
        (out.u[px], out.v[px], out.ssd[px]) = (u, v, ssd);
    }
}

/// Patch sizes the patch search is built for (the largest is `MAX_PATCH_SIZE`).
pub const PATCH_SIZES: [usize; 5] = [4, 6, 8, 10, MAX_PATCH_SIZE];

/// The initial vector of the patch whose centre is (cx, cy).
#[inline(always)]
pub(crate) fn initial_vector(init: PatchInit<'_>, cx: f32, cy: f32) -> (f32, f32) {
    match init.flow {
        None => (0.0, 0.0),
        Some(f) => {
            let (hc, wc) = (f.shape.h, f.shape.w);
            let plane = hc * wc;
            let (sx, sy) = (cx / init.factor, cy / init.factor);
            let u = sample_at(&f.data[..plane], hc, wc, sx, sy) * init.factor;
            let v = sample_at(&f.data[plane..2 * plane], hc, wc, sx, sy) * init.factor;
            (u, v)
        }
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn search_one<const P: usize, const AVX2: bool>(
    i0: &Tensor,
    grad0: &Tensor,
    i1: &Tensor,
    init: PatchInit<'_>,
    grid: &PatchGrid,
    px: usize,
    py: usize,
    iterations: usize,
) -> (f32, f32, f32) {
    let (h, w) = (grid.height, grid.width);
    let plane = h * w;
    let (ox, oy) = (grid.origin(px, w), grid.origin(py, h));
    let half = (P as f32 - 1.0) * 0.5;
    let (mut u, mut v) = initial_vector(init, ox as f32 + half, oy as f32 + half);

    // Template, its gradients and their means.
    let mut t = [[0.0f32; P]; P];
    let mut gx = [[0.0f32; P]; P];
    let mut gy = [[0.0f32; P]; P];
    for r in 0..P {
        let base = (oy + r) * w + ox;
        t[r].copy_from_slice(&i0.data[base..base + P]);
        gx[r].copy_from_slice(&grad0.data[base..base + P]);
        gy[r].copy_from_slice(&grad0.data[plane + base..plane + base + P]);
    }
    let (mut sgx, mut sgy) = ([0.0f32; P], [0.0f32; P]);
    for r in 0..P {
        for c in 0..P {
            sgx[c] += gx[r][c];
            sgy[c] += gy[r][c];
        }
    }
    let inv_n = 1.0 / (P * P) as f32;
    let (mgx, mgy) = (total(&sgx) * inv_n, total(&sgy) * inv_n);
    let (mut hxx, mut hxy, mut hyy) = ([0.0f32; P], [0.0f32; P], [0.0f32; P]);
    for r in 0..P {
        for c in 0..P {
            gx[r][c] -= mgx;
            gy[r][c] -= mgy;
            hxx[c] += gx[r][c] * gx[r][c];
            hxy[c] += gx[r][c] * gy[r][c];
            hyy[c] += gy[r][c] * gy[r][c];
        }
    }
    let (hxx, hxy, hyy) = (total(&hxx), total(&hxy), total(&hyy));
    // Levenberg-style damping keeps edge patches (aperture problem) moving along their
    // gradient only; a textureless patch barely moves and keeps its start value.
    let damping = 1e-3 * (hxx + hyy) + 1.0;
    let (hxx, hyy) = (hxx + damping, hyy + damping);
    let det = hxx * hyy - hxy * hxy;

    let patch = Template { t: &t, gx: &gx, gy: &gy, i1: &i1.data, h, w, ox, oy };
    let evaluate = |u, v| evaluate_patch::<P, AVX2>(&patch, u, v);
    let (mut best_ssd, mut bx, mut by) = evaluate(u, v);
    let (mut best_u, mut best_v) = (u, v);
    let start = (u, v, best_ssd);
    for _ in 0..iterations {
        let du = (hyy * bx - hxy * by) / det;
        let dv = (hxx * by - hxy * bx) / det;
        u -= du;
        v -= dv;
        let (ssd, nbx, nby) = evaluate(u, v);
        if ssd < best_ssd {
            best_ssd = ssd;
            best_u = u;
            best_v = v;
        }
        (bx, by) = (nbx, nby);
        if du * du + dv * dv < 1e-4 {
            break;
        }
    }
    // A patch that wandered farther than its own size has locked onto something else.
    let (su, sv, _) = start;
    let moved = (best_u - su) * (best_u - su) + (best_v - sv) * (best_v - sv);
    if moved > (P * P) as f32 {
        return start;
    }
    (best_u, best_v, best_ssd)
}

/// Spatial propagation along the rows of the patch grid (the raster passes of Kroeger et
/// al. 2016, in parallel over the rows): in each row, first from left to right, then from
/// right to left, a patch takes its predecessor's vector where that vector's
/// mean-normalised SSD on the patch is below `margin` times the SSD of the vector it holds.
/// So a vector found on texture is carried along a row into the textureless patches beside
/// it, which the patch search cannot anchor. Each row is sequential, so the result is the
/// same for any split of the rows; the SSD is `dis_patch_search`'s, taken the same way.
/// `patches` is the patch state (3 x ny x nx: u, v and the SSD of each vector, as
/// `dis_patch_search` or `dis_patch_state` give it), so a patch's own SSD is not evaluated
/// again. Returns the patch state after the propagation, each SSD that of the vector taken.
pub fn dis_propagate(i0: &Tensor, i1: &Tensor, patches: &Tensor, grid: PatchGrid, margin: f32) -> Result<Tensor> {
    let (h, w) = (grid.height, grid.width);
    let op = "dis_propagate";
    check("i0", i0, 1, h, w, op)?;
    check("i1", i1, 1, h, w, op)?;
    check("patches", patches, PATCH_STATE_PLANES, grid.ny, grid.nx, op)?;
    check_margin(margin, op)?;
    grid.check_size(op)?;
    let n = grid.nx * grid.ny;
    let mut out = patches.clone();
    let (us, rest) = out.data.split_at_mut(n);
    let (vs, ssds) = rest.split_at_mut(n);
    let rows = us.par_chunks_mut(grid.nx).zip(vs.par_chunks_mut(grid.nx)).zip(ssds.par_chunks_mut(grid.nx));
    rows.enumerate().for_each(|(py, ((urow, vrow), ssdrow))| {
        let row = SsdRow { i0: &i0.data, i1: &i1.data, grid: &grid, py };
        let out = PatchRow { u: urow, v: vrow, ssd: ssdrow };
        match grid.size {
            4 => propagate_row::<4>(&row, margin, out),
            6 => propagate_row::<6>(&row, margin, out),
            8 => propagate_row::<8>(&row, margin, out),
            10 => propagate_row::<10>(&row, margin, out),
            12 => propagate_row::<12>(&row, margin, out),
            _ => unreachable!("checked against PATCH_SIZES above"),
        }
    });
    Ok(out)
}

/// The range of `dis_propagate`'s margin: (0, 1] (1: any lower SSD wins).
pub(crate) fn check_margin(margin: f32, op: &str) -> Result<()> {
    if !(margin > 0.0 && margin <= 1.0) {
        return Err(Error::shape(format!("{op}: margin {margin}, expected a number above 0, at most 1")));
    }
    Ok(())
}

/// What the SSDs of one patch row read (`dis_propagate`, `dis_patch_state`).
struct SsdRow<'a> {
    i0: &'a [f32],
    i1: &'a [f32],
    grid: &'a PatchGrid,
    py: usize,
}

fn propagate_row<const P: usize>(row: &SsdRow<'_>, margin: f32, out: PatchRow<'_>) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        return unsafe { propagate_row_avx2::<P>(row, margin, out) };
    }
    propagate_row_any::<P, false>(row, margin, out)
}

/// `propagate_row_any` compiled for AVX2 (the 8x8 patch's SSD in intrinsics).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn propagate_row_avx2<const P: usize>(row: &SsdRow<'_>, margin: f32, out: PatchRow<'_>) {
    propagate_row_any::<P, true>(row, margin, out)
}

#[inline(always)]
fn propagate_row_any<const P: usize, const AVX2: bool>(row: &SsdRow<'_>, margin: f32, out: PatchRow<'_>) {
    let PatchRow { u: urow, v: vrow, ssd: cost } = out;
    let nx = row.grid.nx;
    let mut visit = |px: usize, from: usize| {
        // The same vector would give the same SSD, which is not below the margin's share.
        if (urow[from], vrow[from]) == (urow[px], vrow[px]) {
            return;
        }
        let c = patch_ssd::<P, AVX2>(row, px, (urow[from], vrow[from]));
        if c < margin * cost[px] {
            (urow[px], vrow[px], cost[px]) = (urow[from], vrow[from], c);
        }
    };
    for px in 1..nx {
        visit(px, px - 1);
    }
    for px in (0..nx.saturating_sub(1)).rev() {
        visit(px, px + 1);
    }
}

/// A patch's template (mean not yet removed), its mean-free gradients, and where it lies.
struct Template<'a, const P: usize> {
    t: &'a [[f32; P]; P],
    gx: &'a [[f32; P]; P],
    gy: &'a [[f32; P]; P],
    i1: &'a [f32],
    h: usize,
    w: usize,
    ox: usize,
    oy: usize,
}

/// The mean-normalised residual of the patch moved by (u, v): (SSD, sum gx d, sum gy d).
/// Indexed loops: the same sums in the same order as the shader's (`total`).
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn evaluate_patch<const P: usize, const AVX2: bool>(p: &Template<'_, P>, u: f32, v: f32) -> (f32, f32, f32) {
    let (h, w) = (p.h, p.w);
    let (iu, ax) = split(u);
    let (iv, ay) = split(v);
    let x = p.ox as isize + iu;
    let y = p.oy as isize + iv;
    let mut d = [[0.0f32; P]; P];
    let columns_inside = x >= 0 && x + (P as isize) < w as isize;
    let inside = columns_inside && y >= 0 && y + (P as isize) < h as isize;
    #[cfg(target_arch = "x86_64")]
    if AVX2 && P == 8 {
        // SAFETY: AVX2 is only set by `search_row_avx2` and `propagate_row_avx2`, which run
        // where it was detected.
        return unsafe { evaluate_patch8_avx2(p, x, y, ax, ay) };
    }
    for r in 0..P {
        let yy = y + r as isize;
        if inside {
            let top = &p.i1[yy as usize * w + x as usize..][..P + 1];
            let bottom = &p.i1[(yy as usize + 1) * w + x as usize..][..P + 1];
            for c in 0..P {
                d[r][c] = lerp2(top[c], top[c + 1], bottom[c], bottom[c + 1], ax, ay) - p.t[r][c];
            }
        } else {
            for c in 0..P {
                d[r][c] = sample(p.i1, h, w, x + c as isize, yy, ax, ay) - p.t[r][c];
            }
        }
    }
    let inv_n = 1.0 / (P * P) as f32;
    let mut sd = [0.0f32; P];
    for row in &d {
        for (s, &e) in sd.iter_mut().zip(row) {
            *s += e;
        }
    }
    let md = total(&sd) * inv_n;
    let (mut ssd, mut bx, mut by) = ([0.0f32; P], [0.0f32; P], [0.0f32; P]);
    for r in 0..P {
        for c in 0..P {
            let e = d[r][c] - md;
            ssd[c] += e * e;
            bx[c] += p.gx[r][c] * e;
            by[c] += p.gy[r][c] * e;
        }
    }
    (total(&ssd), total(&bx), total(&by))
}

/// `evaluate_patch` for an 8x8 patch in AVX2 intrinsics, a patch row per vector: the same
/// operations in the same order (`lerp2` of the clamped rows and columns, then the column
/// sums and `total`), so the same results. (x, y) is the sample's top-left pixel; a
/// footprint that reaches past a side reads the clamped pixels `sample` reads, copied into
/// a row buffer first.
///
/// # Safety
/// The CPU must support AVX2 and P must be 8.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn evaluate_patch8_avx2<const P: usize>(
    p: &Template<'_, P>,
    x: isize,
    y: isize,
    ax: f32,
    ay: f32,
) -> (f32, f32, f32) {
    use std::arch::x86_64::*;
    let (h, w) = (p.h, p.w);
    assert!(P == 8 && p.i1.len() == h * w);
    // The footprint's 9 rows, each 9 samples from column x (clamped).
    let mut clamped = [[0.0f32; 9]; 9];
    let columns_inside = x >= 0 && x + 8 < w as isize;
    let start = |r: usize| clampi(y + r as isize, h) * w;
    if !columns_inside {
        for (r, buffer) in clamped.iter_mut().enumerate() {
            let line = &p.i1[start(r)..start(r) + w];
            for (c, v) in buffer.iter_mut().enumerate() {
                *v = line[clampi(x + c as isize, w)];
            }
        }
    }
    // A plain loop: `array::from_fn`'s closure was left a call per row (5 % of a pair's
    // time in `perf record`).
    let mut lines = [std::ptr::null::<f32>(); 9];
    for (r, l) in lines.iter_mut().enumerate() {
        *l = match columns_inside {
            true => p.i1[start(r) + x as usize..][..9].as_ptr(),
            false => clamped[r].as_ptr(),
        };
    }
    let line = |r: isize| lines[(r - y) as usize];
    let row = |a: &[f32; P]| _mm256_loadu_ps(a.as_ptr());
    let (bx0, bx1) = (_mm256_set1_ps(1.0 - ax), _mm256_set1_ps(ax));
    let (by0, by1) = (_mm256_set1_ps(1.0 - ay), _mm256_set1_ps(ay));
    let mut d = [_mm256_setzero_ps(); 8];
    let mut sd = _mm256_setzero_ps();
    for (r, dr) in d.iter_mut().enumerate() {
        let (top, bottom) = (line(y + r as isize), line(y + r as isize + 1));
        let corners = [
            _mm256_loadu_ps(top),
            _mm256_loadu_ps(top.add(1)),
            _mm256_loadu_ps(bottom),
            _mm256_loadu_ps(bottom.add(1)),
        ];
        let sample = super::lerp2_avx2(corners, [bx0, bx1], [by0, by1]);
        *dr = _mm256_sub_ps(sample, row(&p.t[r]));
        sd = _mm256_add_ps(sd, *dr);
    }
    let columns = |v: __m256| {
        let mut c = [0.0f32; P];
        _mm256_storeu_ps(c.as_mut_ptr(), v);
        total(&c)
    };
    let md = _mm256_set1_ps(columns(sd) * (1.0 / (P * P) as f32));
    let (mut ssd, mut bx, mut by) = (_mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps());
    for (r, &dr) in d.iter().enumerate() {
        let e = _mm256_sub_ps(dr, md);
        ssd = _mm256_add_ps(ssd, _mm256_mul_ps(e, e));
        bx = _mm256_add_ps(bx, _mm256_mul_ps(row(&p.gx[r]), e));
        by = _mm256_add_ps(by, _mm256_mul_ps(row(&p.gy[r]), e));
    }
    (columns(ssd), columns(bx), columns(by))
}

/// The sum of a patch's column sums, in column order. Every patch sum is taken this way
/// (down each column, then across), as in the shader: a patch row is one vector here, and
/// the rows are added lane by lane instead of in one dependent chain.
#[inline(always)]
fn total<const P: usize>(columns: &[f32; P]) -> f32 {
    columns.iter().fold(0.0, |s, &c| s + c)
}

/// Densification: each pixel's flow is the average of the vectors of the patches that cover
/// it, each weighted by 1 / max(1, |I1(x + u_i) - I0(x)|). `patches` is the patch state
/// (3 x ny x nx; its SSD plane is not read). Returns 2 x h x w.
pub fn dis_densify(i0: &Tensor, i1: &Tensor, patches: &Tensor, grid: PatchGrid) -> Result<Tensor> {
    let (h, w) = (grid.height, grid.width);
    let op = "dis_densify";
    check("i0", i0, 1, h, w, op)?;
    check("i1", i1, 1, h, w, op)?;
    check("patches", patches, PATCH_STATE_PLANES, grid.ny, grid.nx, op)?;
    let mut out = Tensor::zeros(Shape3::new(2, h, w));
    let (us, vs) = out.data.split_at_mut(h * w);
    let rows = us.par_chunks_mut(w).zip(vs.par_chunks_mut(w)).enumerate();
    rows.with_min_len(super::flow_ops::rows_per_task_costing(w, 8)).for_each(|(y, (urow, vrow))| {
        let row = DensifyRow { i0, i1, patches, grid: &grid, y };
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected at run time.
            return unsafe { densify_row_avx2(&row, urow, vrow) };
        }
        densify_row_any::<false>(&row, urow, vrow)
    });
    Ok(out)
}

struct DensifyRow<'a> {
    i0: &'a Tensor,
    i1: &'a Tensor,
    patches: &'a Tensor,
    grid: &'a PatchGrid,
    y: usize,
}

/// `densify_row_any` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn densify_row_avx2(row: &DensifyRow<'_>, urow: &mut [f32], vrow: &mut [f32]) {
    densify_row_any::<true>(row, urow, vrow)
}

/// Patch by patch along the row: pixel x gathers the patches covering it in the order of
/// their indices (rows j, then columns i), as `covering` lists them, so the sums are those
/// of a per-pixel gather; a patch's span is then one run of consecutive pixels (one vector
/// for an 8-pixel patch inside the image when `AVX2` is set).
#[inline(always)]
fn densify_row_any<const AVX2: bool>(row: &DensifyRow<'_>, urow: &mut [f32], vrow: &mut [f32]) {
    let DensifyRow { i0, i1, patches, grid, y } = *row;
    let (h, w) = (grid.height, grid.width);
    let (np, size) = (grid.nx * grid.ny, grid.size);
    let (ylo, yhi, ylast) = grid.covering(y, grid.ny, h);
    let i0row = &i0.data[y * w..][..w];
    let mut sw = vec![0.0f32; w];
    urow.fill(0.0);
    vrow.fill(0.0);
    for j in (ylo..=yhi).chain(ylast.then_some(grid.ny - 1)) {
        for i in 0..grid.nx {
            let (pu, pv) = (patches.data[j * grid.nx + i], patches.data[np + j * grid.nx + i]);
            let (iu, ax) = split(pu);
            let (iv, ay) = split(pv);
            let ox = grid.origin(i, w);
            let span = ox..ox + size;
            let first = ox as isize + iu;
            let (r0, r1) = (clampi(y as isize + iv, h), clampi(y as isize + iv + 1, h));
            let (r0, r1) = (&i1.data[r0 * w..][..w], &i1.data[r1 * w..][..w]);
            let (su, sv, sw, i0s) =
                (&mut urow[span.clone()], &mut vrow[span.clone()], &mut sw[span.clone()], &i0row[span]);
            let mut add = |k: usize, warped: f32| {
                let weight = 1.0 / (warped - i0s[k]).abs().max(1.0);
                su[k] += weight * pu;
                sv[k] += weight * pv;
                sw[k] += weight;
            };
            if first >= 0 && first as usize + size < w {
                let (a, b) = (&r0[first as usize..][..size + 1], &r1[first as usize..][..size + 1]);
                #[cfg(target_arch = "x86_64")]
                if AVX2 && size == 8 {
                    // SAFETY: AVX2 is only set by `densify_row_avx2`, which runs where it was
                    // detected; every slice holds the 8 (a and b: 9) values read.
                    unsafe { densify_span8_avx2([a, b], i0s, [su, sv, sw], (pu, pv), (ax, ay)) };
                    continue;
                }
                for k in 0..size {
                    add(k, lerp2(a[k], a[k + 1], b[k], b[k + 1], ax, ay));
                }
            } else {
                for k in 0..size {
                    let (c0, c1) = (clampi(first + k as isize, w), clampi(first + k as isize + 1, w));
                    add(k, lerp2(r0[c0], r0[c1], r1[c0], r1[c1], ax, ay));
                }
            }
        }
    }
    for ((u, v), &s) in urow.iter_mut().zip(vrow.iter_mut()).zip(&sw) {
        *u /= s;
        *v /= s;
    }
}

/// One 8-pixel patch row of `densify_row_any` in AVX2 intrinsics: `lerp2` of the rows `a`
/// and `b` (9 values each), the weight and the three sums, each operation the scalar one's
/// (the absolute value clears the sign bit; `max` and the division are exact), so the same
/// results.
///
/// # Safety
/// The CPU must support AVX2; `a` and `b` hold at least 9 values, the other slices 8.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn densify_span8_avx2(
    [a, b]: [&[f32]; 2],
    i0: &[f32],
    [su, sv, sw]: [&mut [f32]; 3],
    (pu, pv): (f32, f32),
    (ax, ay): (f32, f32),
) {
    use std::arch::x86_64::*;
    assert!(a.len() >= 9 && b.len() >= 9 && i0.len() >= 8 && su.len() >= 8 && sv.len() >= 8 && sw.len() >= 8);
    let (bx0, bx1) = (_mm256_set1_ps(1.0 - ax), _mm256_set1_ps(ax));
    let (by0, by1) = (_mm256_set1_ps(1.0 - ay), _mm256_set1_ps(ay));
    let load = |s: &[f32], k: usize| _mm256_loadu_ps(s.as_ptr().add(k));
    let warped = super::lerp2_avx2([load(a, 0), load(a, 1), load(b, 0), load(b, 1)], [bx0, bx1], [by0, by1]);
    let magnitude = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    let one = _mm256_set1_ps(1.0);
    let error = _mm256_and_ps(_mm256_sub_ps(warped, load(i0, 0)), magnitude);
    let weight = _mm256_div_ps(one, _mm256_max_ps(error, one));
    for (sum, value) in
        [(su, _mm256_mul_ps(weight, _mm256_set1_ps(pu))), (sv, _mm256_mul_ps(weight, _mm256_set1_ps(pv))), (sw, weight)]
    {
        _mm256_storeu_ps(sum.as_mut_ptr(), _mm256_add_ps(load(sum, 0), value));
    }
}

/// Weights of the variational refinement (OpenCV's `VariationalRefinement`, intensities in
/// 0..255): brightness constancy `delta`, gradient constancy `gamma`, smoothness `alpha`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineWeights {
    pub delta: f32,
    pub gamma: f32,
    pub alpha: f32,
}

/// How the refinement solves for its increment: `count` sweeps over the grid, each of which
/// moves information by one pixel (so a GPU tile grown by `count` pixels sees all it
/// needs). `relaxation` 0: Jacobi sweeps, every pixel from its neighbours' previous values.
/// `relaxation` w in (0, 2): red-black successive over-relaxation, sweep k updating only
/// the pixels with x + y + k even (whose neighbours are all of the other colour) to
/// d + w (d_jacobi - d), the others kept: half the updates of a Jacobi sweep, and
/// over-relaxed (w above 1) a faster convergence to the same solution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineSweeps {
    pub count: usize,
    pub relaxation: f32,
}

impl RefineSweeps {
    /// The relaxations accepted: 0 (Jacobi) or in (0, 2), where over-relaxation converges.
    pub const RELAXATIONS: std::ops::Range<f32> = 0.0..2.0;

    /// The relaxation is one of `RELAXATIONS`; `op` names the caller in the error.
    pub fn check(&self, op: &str) -> Result<()> {
        if Self::RELAXATIONS.contains(&self.relaxation) {
            Ok(())
        } else {
            Err(Error::shape(format!("{op}: relaxation {}, expected 0 (Jacobi) to below 2", self.relaxation)))
        }
    }
}

/// Normalisation of each data term by its gradient magnitude (zeta^2) and the robust
/// penalty's epsilon^2 (both OpenCV's).
pub const REFINE_ZETA2: f32 = 0.01;
pub const REFINE_EPS2: f32 = 1e-6;

/// What the data term of one pixel is made of, at flow (u, v): [ix, iy, iz, ixx, iyy, ixy,
/// ixz, iyz] (the image derivatives averaged over both frames, the temporal difference,
/// the gradient's derivatives and its temporal differences).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn refine_derivatives(
    i0: &[f32],
    g0: &[f32],
    i1: &[f32],
    g1: &[f32],
    h: usize,
    w: usize,
    x: usize,
    y: usize,
    u: f32,
    v: f32,
) -> [f32; 8] {
    let plane = h * w;
    let (g1x, g1y) = (&g1[..plane], &g1[plane..]);
    let (iu, ax) = split(u);
    let (iv, ay) = split(v);
    let (sx, sy) = (x as isize + iu, y as isize + iv);
    // Away from the sides every index of the 4x4 neighbourhood is in the image: no clamps
    // (the same values, so the same result).
    let interior = sx >= 1 && sy >= 1 && sx + 2 < w as isize && sy + 2 < h as isize;
    let base = if interior { sy as usize * w + sx as usize } else { 0 };
    let s = |d: &[f32], dx: isize, dy: isize| sample_near(d, h, w, (sx, sy), (dx, dy), (ax, ay), interior, base);
    let p = y * w + x;
    let (i0v, i0x, i0y) = (i0[p], g0[p], g0[plane + p]);
    let (wx, wy) = (s(g1x, 0, 0), s(g1y, 0, 0));
    let iz = s(i1, 0, 0) - i0v;
    let ix = 0.5 * (wx + i0x);
    let iy = 0.5 * (wy + i0y);
    let ixx = 0.5 * (s(g1x, 1, 0) - s(g1x, -1, 0));
    let iyy = 0.5 * (s(g1y, 0, 1) - s(g1y, 0, -1));
    let ixy = 0.25 * ((s(g1x, 0, 1) - s(g1x, 0, -1)) + (s(g1y, 1, 0) - s(g1y, -1, 0)));
    [ix, iy, iz, ixx, iyy, ixy, wx - i0x, wy - i0y]
}

/// `refine_derivatives` of the 8 pixels from (x, row.y), written to lanes `k..k + 8` of
/// the derivative planes, in AVX2 intrinsics: the pixels that share an integer
/// displacement (most of a group, where the flow is smooth) read their 4x4 neighbourhoods
/// as consecutive columns, so each sample of all of them is four vector loads and one
/// `lerp2` with each lane's own fractions, the same operations in the same order as the
/// scalar code, so the same results. One pass per distinct displacement, at most three;
/// pixels left over, or whose neighbourhood reaches a side, take `refine_derivatives`.
///
/// # Safety
/// The CPU must support AVX2, and x + 8 <= the row's width, k + 8 <= CHUNK.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn refine_derivatives8_avx2<const CHUNK: usize>(
    row: &TermsRow<'_>,
    x: usize,
    out: &mut [[f32; CHUNK]; 8],
    k: usize,
) {
    use std::arch::x86_64::*;
    let TermsRow { i0, grad0, i1, grad1, u, v, y, .. } = *row;
    let Shape3 { h, w, .. } = i0.shape;
    let plane = h * w;
    let p = y * w + x;
    assert!(x + 8 <= w && k + 8 <= CHUNK && grad0.data.len() == 2 * plane && grad1.data.len() == 2 * plane);
    let load = |s: &[f32], at: usize| _mm256_loadu_ps(s[at..at + 8].as_ptr());
    let (uf, vf) = (load(u, p), load(v, p));
    let (fu, fv) = (_mm256_floor_ps(uf), _mm256_floor_ps(vf));
    let (ax, ay) = (_mm256_sub_ps(uf, fu), _mm256_sub_ps(vf, fv));
    let one = _mm256_set1_ps(1.0);
    let (bx, by) = (_mm256_sub_ps(one, ax), _mm256_sub_ps(one, ay));
    let (mut fus, mut fvs) = ([0.0f32; 8], [0.0f32; 8]);
    _mm256_storeu_ps(fus.as_mut_ptr(), fu);
    _mm256_storeu_ps(fvs.as_mut_ptr(), fv);
    let (g1x, g1y) = (&grad1.data[..plane], &grad1.data[plane..]);
    let (i0v, i0x, i0y) = (load(&i0.data, p), load(&grad0.data, p), load(&grad0.data, plane + p));
    let (half, quarter) = (_mm256_set1_ps(0.5), _mm256_set1_ps(0.25));
    let mut values = [_mm256_setzero_ps(); 8];
    let mut left: u32 = 0xff;
    for _ in 0..3 {
        if left == 0 {
            break;
        }
        let lane = left.trailing_zeros() as usize;
        let (du, dv) = (fus[lane], fvs[lane]);
        let same = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_EQ_OQ>(fu, _mm256_set1_ps(du)),
            _mm256_cmp_ps::<_CMP_EQ_OQ>(fv, _mm256_set1_ps(dv)),
        );
        let mask = _mm256_movemask_ps(same) as u32 & left;
        // Lane 0's sample column and row; every lane's 4x4 neighbourhood and the vectors
        // loaded for it (columns c - 1 to c + 9, rows r - 1 to r + 2) inside the image.
        // (A displacement too large for i32 fails the test.)
        let (c, r) = (x as f64 + du as f64, y as f64 + dv as f64);
        if !(c >= 1.0 && c + 9.0 <= (w - 1) as f64 && r >= 1.0 && r + 2.0 <= (h - 1) as f64) {
            break;
        }
        let (c, r) = (c as usize, r as usize);
        // `lerp2` of the 2x2 footprints at (c + dx + lane, r + dy).
        let sample = |data: &[f32], dx: isize, dy: isize| {
            let at = ((r as isize + dy) as usize) * w + (c as isize + dx) as usize;
            let corners = [at, at + 1, at + w, at + w + 1].map(|q| load(data, q));
            super::lerp2_avx2(corners, [bx, ax], [by, ay])
        };
        let (wx, wy) = (sample(g1x, 0, 0), sample(g1y, 0, 0));
        let iz = _mm256_sub_ps(sample(&i1.data, 0, 0), i0v);
        let ix = _mm256_mul_ps(half, _mm256_add_ps(wx, i0x));
        let iy = _mm256_mul_ps(half, _mm256_add_ps(wy, i0y));
        let ixx = _mm256_mul_ps(half, _mm256_sub_ps(sample(g1x, 1, 0), sample(g1x, -1, 0)));
        let iyy = _mm256_mul_ps(half, _mm256_sub_ps(sample(g1y, 0, 1), sample(g1y, 0, -1)));
        let ixy = _mm256_mul_ps(
            quarter,
            _mm256_add_ps(
                _mm256_sub_ps(sample(g1x, 0, 1), sample(g1x, 0, -1)),
                _mm256_sub_ps(sample(g1y, 1, 0), sample(g1y, -1, 0)),
            ),
        );
        let pass = [ix, iy, iz, ixx, iyy, ixy, _mm256_sub_ps(wx, i0x), _mm256_sub_ps(wy, i0y)];
        let take = _mm256_castsi256_ps(_mm256_cmpgt_epi32(
            _mm256_and_si256(_mm256_set1_epi32(mask as i32), _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128)),
            _mm256_setzero_si256(),
        ));
        for (value, new) in values.iter_mut().zip(pass) {
            *value = _mm256_blendv_ps(*value, new, take);
        }
        left &= !mask;
    }
    for (plane, value) in out.iter_mut().zip(values) {
        _mm256_storeu_ps(plane[k..k + 8].as_mut_ptr(), value);
    }
    while left != 0 {
        let lane = left.trailing_zeros() as usize;
        let q = p + lane;
        let d = refine_derivatives(&i0.data, &grad0.data, &i1.data, &grad1.data, h, w, x + lane, y, u[q], v[q]);
        for (plane, value) in out.iter_mut().zip(d) {
            plane[k + lane] = value;
        }
        left &= left - 1;
    }
}

/// The linearised data term of one pixel, [A11, A12, A22, b1, b2] of the 2x2 system
/// A (du, dv) = b, from `refine_derivatives`' values: each constancy term is normalised by its
/// gradient's magnitude and robustly weighted. No branch and no sampling, so a row of
/// pixels vectorises (square roots and divisions are exact in every vector width).
#[inline(always)]
fn data_system([ix, iy, iz, ixx, iyy, ixy, ixz, iyz]: [f32; 8], weights: RefineWeights) -> [f32; 5] {
    let robust = |strength: f32, gx: f32, gy: f32, z: f32| {
        let norm = gx * gx + gy * gy + REFINE_ZETA2;
        0.5 * strength / (z * z / norm + REFINE_EPS2).sqrt() / norm
    };
    let wb = robust(weights.delta, ix, iy, iz);
    let wgx = robust(weights.gamma, ixx, ixy, ixz);
    let wgy = robust(weights.gamma, ixy, iyy, iyz);
    [
        wb * ix * ix + wgx * ixx * ixx + wgy * ixy * ixy,
        wb * ix * iy + wgx * ixx * ixy + wgy * ixy * iyy,
        wb * iy * iy + wgx * ixy * ixy + wgy * iyy * iyy,
        -(wb * ix * iz + wgx * ixx * ixz + wgy * ixy * iyz),
        -(wb * iy * iz + wgx * ixy * ixz + wgy * iyy * iyz),
    ]
}

/// Smoothness weight of pixel (x, y): alpha/2 / sqrt(|grad u|^2 + |grad v|^2 + eps^2), forward
/// differences (0 past the last column and row). It weighs the edges to the right and
/// below neighbours.
#[inline(always)]
pub(crate) fn smoothness_weight(u: &[f32], v: &[f32], h: usize, w: usize, x: usize, y: usize, alpha: f32) -> f32 {
    let p = y * w + x;
    let (mut ux, mut vx, mut uy, mut vy) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    if x + 1 < w {
        ux = u[p + 1] - u[p];
        vx = v[p + 1] - v[p];
    }
    if y + 1 < h {
        uy = u[p + w] - u[p];
        vy = v[p + w] - v[p];
    }
    smoothness(ux, uy, vx, vy, alpha)
}

/// The smoothness weight of the forward differences (ux, uy) and (vx, vy).
#[inline(always)]
fn smoothness(ux: f32, uy: f32, vx: f32, vy: f32, alpha: f32) -> f32 {
    0.5 * alpha / (ux * ux + uy * uy + vx * vx + vy * vy + REFINE_EPS2).sqrt()
}

/// One outer iteration of the variational refinement: the data term is linearised at
/// `flow` (I1 and its gradients sampled at x + u; second derivatives by central differences
/// of the sampled gradients), the robust weights are taken there too, and `sweeps` (Jacobi
/// or red-black over-relaxed, `RefineSweeps`) solve for the increment, each pixel's 2x2
/// system solved exactly with its neighbours' increments from the previous sweep:
///   [A11 + S, A12; A12, A22 + S] (du, dv) = b + sum_n w_n (u_n + du_n - u),  S = sum_n w_n,
/// the neighbours taken left, right, above, below (an edge out of the image has weight 0).
/// Returns flow + increment.
pub fn dis_refine(
    i0: &Tensor,
    grad0: &Tensor,
    i1: &Tensor,
    grad1: &Tensor,
    flow: &Tensor,
    weights: RefineWeights,
    sweeps: RefineSweeps,
) -> Result<Tensor> {
    let Shape3 { h, w, .. } = i0.shape;
    let op = "dis_refine";
    sweeps.check(op)?;
    check("i0", i0, 1, h, w, op)?;
    check("grad0", grad0, 2, h, w, op)?;
    check("i1", i1, 1, h, w, op)?;
    check("grad1", grad1, 2, h, w, op)?;
    check("flow", flow, 2, h, w, op)?;
    let plane = h * w;
    let (u, v) = flow.data.split_at(plane);
    // A sweep's row costs a few pointwise ops per pixel (four neighbours, a 2x2 solve):
    // smaller tasks keep both workers busy on the coarse levels (at the pointwise size,
    // level 2's 47 rows were two tasks of 26 and 21).
    let per_task = super::flow_ops::rows_per_task_costing(w, 4);
    // Data terms (A11, A12, A22, b1, b2 planes) and smoothness weights at the current flow.
    let mut terms = vec![0.0f32; 6 * plane];
    {
        let (a11, rest) = terms.split_at_mut(plane);
        let (a12, rest) = rest.split_at_mut(plane);
        let (a22, rest) = rest.split_at_mut(plane);
        let (b1, rest) = rest.split_at_mut(plane);
        let (b2, smooth) = rest.split_at_mut(plane);
        let rows = a11
            .par_chunks_mut(w)
            .zip(a12.par_chunks_mut(w))
            .zip(a22.par_chunks_mut(w))
            .zip(b1.par_chunks_mut(w))
            .zip(b2.par_chunks_mut(w))
            .zip(smooth.par_chunks_mut(w))
            .enumerate();
        rows.with_min_len(super::flow_ops::rows_per_task_costing(w, 16)).for_each(
            |(y, (((((r11, r12), r22), rb1), rb2), rs))| {
                let row = TermsRow { i0, grad0, i1, grad1, u, v, weights, y };
                let out = [r11, r12, r22, rb1, rb2, rs];
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 was detected at run time.
                    return unsafe { terms_row_avx2(&row, out) };
                }
                terms_row_any::<false>(&row, out)
            },
        );
    }
    let system = System { terms: &terms, plane, u, v, h, w };
    let mut du = vec![0.0f32; 2 * plane];
    let mut next = vec![0.0f32; 2 * plane];
    let omega = sweeps.relaxation;
    for sweep in 0..sweeps.count {
        let (nu, nv) = next.split_at_mut(plane);
        let (du_u, du_v) = du.split_at(plane);
        nu.par_chunks_mut(w).zip(nv.par_chunks_mut(w)).enumerate().with_min_len(per_task).for_each(
            |(y, (urow, vrow))| {
                #[cfg(target_arch = "x86_64")]
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 was detected at run time.
                    unsafe { jacobi_row_avx2(&system, du_u, du_v, y, urow, vrow) };
                    if omega > 0.0 {
                        // SAFETY: as above.
                        unsafe { relax_row_avx2(omega, (y + sweep) % 2, &du_u[y * w..][..w], urow) };
                        unsafe { relax_row_avx2(omega, (y + sweep) % 2, &du_v[y * w..][..w], vrow) };
                    }
                    return;
                }
                jacobi_row_any(&system, du_u, du_v, y, urow, vrow);
                if omega > 0.0 {
                    relax_row(omega, (y + sweep) % 2, &du_u[y * w..][..w], urow);
                    relax_row(omega, (y + sweep) % 2, &du_v[y * w..][..w], vrow);
                }
            },
        );
        std::mem::swap(&mut du, &mut next);
    }
    let mut out = flow.clone();
    for (o, d) in out.data.iter_mut().zip(&du) {
        *o += d;
    }
    Ok(out)
}

struct TermsRow<'a> {
    i0: &'a Tensor,
    grad0: &'a Tensor,
    i1: &'a Tensor,
    grad1: &'a Tensor,
    u: &'a [f32],
    v: &'a [f32],
    weights: RefineWeights,
    y: usize,
}

/// `terms_row_any` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn terms_row_avx2(row: &TermsRow<'_>, out: [&mut [f32]; 6]) {
    terms_row_any::<true>(row, out)
}

/// One row of the data terms: the derivatives of each pixel first (every pixel samples
/// where its own flow points; with AVX2, 8 pixels at a time where they share a few
/// integer displacements), then the systems and the smoothness weights of the whole row,
/// which vectorise.
#[inline(always)]
fn terms_row_any<const AVX2: bool>(row: &TermsRow<'_>, out: [&mut [f32]; 6]) {
    let TermsRow { i0, grad0, i1, grad1, u, v, weights, y } = *row;
    let Shape3 { h, w, .. } = i0.shape;
    let [r11, r12, r22, rb1, rb2, rs] = out;
    // Chunks of the row on the stack, so no row allocates.
    const CHUNK: usize = 64;
    // One plane per derivative, so the systems' loop reads each as a vector.
    let mut derivatives = [[0.0f32; CHUNK]; 8];
    for x0 in (0..w).step_by(CHUNK) {
        let n = CHUNK.min(w - x0);
        let mut k = 0;
        while k < n {
            #[cfg(target_arch = "x86_64")]
            if AVX2 && k + 8 <= n {
                // SAFETY: AVX2 is only set by `terms_row_avx2`, which runs where it was
                // detected; the 8 pixels lie in the row and in the chunk.
                unsafe { refine_derivatives8_avx2(row, x0 + k, &mut derivatives, k) };
                k += 8;
                continue;
            }
            let (x, p) = (x0 + k, y * w + x0 + k);
            let d = refine_derivatives(&i0.data, &grad0.data, &i1.data, &grad1.data, h, w, x, y, u[p], v[p]);
            for (plane, value) in derivatives.iter_mut().zip(d) {
                plane[k] = value;
            }
            k += 1;
        }
        let span = x0..x0 + n;
        let (o11, o12, o22) = (&mut r11[span.clone()], &mut r12[span.clone()], &mut r22[span.clone()]);
        let (ob1, ob2) = (&mut rb1[span.clone()], &mut rb2[span]);
        for k in 0..n {
            let t = data_system(std::array::from_fn(|j| derivatives[j][k]), weights);
            (o11[k], o12[k], o22[k], ob1[k], ob2[k]) = (t[0], t[1], t[2], t[3], t[4]);
        }
    }
    // The smoothness weights: the interior of the row (both forward differences present)
    // vectorises; the last column and the last row lose their missing differences.
    let p = y * w;
    let (uc, vc) = (&u[p..p + w], &v[p..p + w]);
    let (ub, vb) = if y + 1 < h { (&u[p + w..p + 2 * w], &v[p + w..p + 2 * w]) } else { (uc, vc) };
    for x in 0..w.saturating_sub(1) {
        let (ux, vx) = (uc[x + 1] - uc[x], vc[x + 1] - vc[x]);
        let (uy, vy) = (ub[x] - uc[x], vb[x] - vc[x]);
        rs[x] = smoothness(ux, uy, vx, vy, weights.alpha);
    }
    rs[w - 1] = smoothness_weight(u, v, h, w, w - 1, y, weights.alpha);
}

/// The refinement's linear system: six planes (A11, A12, A22, b1, b2, smoothness weight)
/// and the flow it was linearised at.
struct System<'a> {
    terms: &'a [f32],
    plane: usize,
    u: &'a [f32],
    v: &'a [f32],
    h: usize,
    w: usize,
}

/// `jacobi_row_any` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn jacobi_row_avx2(s: &System<'_>, du: &[f32], dv: &[f32], y: usize, urow: &mut [f32], vrow: &mut [f32]) {
    jacobi_row_any(s, du, dv, y, urow, vrow)
}

/// A red-black sweep's row: `jacobi` holds the Jacobi values of the whole row; the pixels
/// of this sweep's colour (x + `parity` even) take d + w (jacobi - d), the others keep
/// their previous increment `previous`.
#[inline(always)]
fn relax_row(omega: f32, parity: usize, previous: &[f32], jacobi: &mut [f32]) {
    for (x, (j, &d)) in jacobi.iter_mut().zip(previous).enumerate() {
        *j = if (x + parity).is_multiple_of(2) { d + omega * (*j - d) } else { d };
    }
}

/// `relax_row` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relax_row_avx2(omega: f32, parity: usize, previous: &[f32], jacobi: &mut [f32]) {
    relax_row(omega, parity, previous, jacobi)
}

/// One row of a Jacobi sweep. The edge pixels are taken out of the loop (their missing
/// neighbours have weight 0, which adds exactly nothing), so the interior vectorises.
#[inline(always)]
fn jacobi_row_any(s: &System<'_>, du: &[f32], dv: &[f32], y: usize, urow: &mut [f32], vrow: &mut [f32]) {
    let (w, h, plane) = (s.w, s.h, s.plane);
    let row = |k: usize, yy: usize| &s.terms[k * plane + yy * w..][..w];
    let (a11, a12, a22, b1, b2, sm) = (row(0, y), row(1, y), row(2, y), row(3, y), row(4, y), row(5, y));
    let above = y.saturating_sub(1);
    let below = (y + 1).min(h - 1);
    let up_scale = if y > 0 { 1.0 } else { 0.0 };
    let down_scale = if y + 1 < h { 1.0 } else { 0.0 };
    let sm_up = row(5, above);
    fn line(d: &[f32], yy: usize, w: usize) -> &[f32] {
        &d[yy * w..][..w]
    }
    let (u, v) = (line(s.u, y, w), line(s.v, y, w));
    let (uu, vu, ud, vd) = (line(s.u, above, w), line(s.v, above, w), line(s.u, below, w), line(s.v, below, w));
    let (du_, dv_) = (line(du, y, w), line(dv, y, w));
    let (duu, dvu, dud, dvd) = (line(du, above, w), line(dv, above, w), line(du, below, w), line(dv, below, w));
    let r = JacobiRows { a11, a12, a22, b1, b2, sm, sm_up, u, v, uu, vu, ud, vd, du_, dv_, duu, dvu, dud, dvd };
    let pixel = |x, xl, xr, wl, wr| jacobi_pixel(&r, x, xl, xr, wl, wr, up_scale, down_scale);
    if w == 1 {
        (urow[0], vrow[0]) = pixel(0, 0, 0, 0.0, 0.0);
        return;
    }
    (urow[0], vrow[0]) = pixel(0, 0, 1, 0.0, sm[0]);
    for x in 1..w - 1 {
        (urow[x], vrow[x]) = jacobi_pixel(&r, x, x - 1, x + 1, sm[x - 1], sm[x], up_scale, down_scale);
    }
    (urow[w - 1], vrow[w - 1]) = pixel(w - 1, w - 2, w - 1, sm[w - 2], 0.0);
}

/// The rows one Jacobi row reads: the system's planes (this row, and the smoothness
/// weights of the row above), the flow and the increment on this row and the rows above
/// and below.
struct JacobiRows<'a> {
    a11: &'a [f32],
    a12: &'a [f32],
    a22: &'a [f32],
    b1: &'a [f32],
    b2: &'a [f32],
    sm: &'a [f32],
    sm_up: &'a [f32],
    u: &'a [f32],
    v: &'a [f32],
    uu: &'a [f32],
    vu: &'a [f32],
    ud: &'a [f32],
    vd: &'a [f32],
    du_: &'a [f32],
    dv_: &'a [f32],
    duu: &'a [f32],
    dvu: &'a [f32],
    dud: &'a [f32],
    dvd: &'a [f32],
}

/// One pixel of a Jacobi sweep: its left and right neighbours are `xl` and `xr` with edge
/// weights `wl` and `wr`, the rows above and below count with `up` and `down` (0 or 1).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn jacobi_pixel(
    r: &JacobiRows<'_>,
    x: usize,
    xl: usize,
    xr: usize,
    wl: f32,
    wr: f32,
    up: f32,
    down: f32,
) -> (f32, f32) {
    let wu = up * r.sm_up[x];
    let wd = down * r.sm[x];
    let (uc, vc) = (r.u[x], r.v[x]);
    let mut sum = wl;
    let mut ru = r.b1[x] + wl * (r.u[xl] + r.du_[xl] - uc);
    let mut rv = r.b2[x] + wl * (r.v[xl] + r.dv_[xl] - vc);
    sum += wr;
    ru += wr * (r.u[xr] + r.du_[xr] - uc);
    rv += wr * (r.v[xr] + r.dv_[xr] - vc);
    sum += wu;
    ru += wu * (r.uu[x] + r.duu[x] - uc);
    rv += wu * (r.vu[x] + r.dvu[x] - vc);
    sum += wd;
    ru += wd * (r.ud[x] + r.dud[x] - uc);
    rv += wd * (r.vd[x] + r.dvd[x] - vc);
    solve2(r.a11[x] + sum, r.a12[x], r.a22[x] + sum, ru, rv)
}

/// The solution of [m11, m12; m12, m22] (a, b) = (r1, r2); 0 for a singular system.
#[inline(always)]
pub(crate) fn solve2(m11: f32, m12: f32, m22: f32, r1: f32, r2: f32) -> (f32, f32) {
    let det = m11 * m22 - m12 * m12;
    let ok = det.abs() >= 1e-20;
    let inv = if ok { 1.0 / det } else { 0.0 };
    ((m22 * r1 - m12 * r2) * inv, (m11 * r2 - m12 * r1) * inv)
}

/// The windowed Gauss-Newton step at full resolution (`cpu::dis_lucas_kanade`): the
/// window's radius, the damping added to the window's Hessian, the weight of the gradient
/// channels against the brightness channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LucasKanadeStep {
    pub radius: usize,
    pub damping: f32,
    pub gamma: f32,
}

impl LucasKanadeStep {
    /// Largest window radius (the GPU tile holds the window's halo).
    pub const MAX_RADIUS: usize = 3;
    /// Most a step moves either component of a vector, in pixels: the step corrects
    /// sub-pixel error, and a window across a motion boundary must not throw it far.
    pub const LIMIT: f32 = 0.5;

    pub fn check(&self, op: &str) -> Result<()> {
        if self.radius > Self::MAX_RADIUS
            || !(self.damping > 0.0 && self.damping.is_finite())
            || !self.gamma.is_finite()
        {
            return Err(Error::shape(format!(
                "{op}: radius {} (at most {}), damping {} (above 0), gamma {}",
                self.radius,
                Self::MAX_RADIUS,
                self.damping,
                self.gamma
            )));
        }
        Ok(())
    }
}

/// Frame 1 warped by one row of the flow (`u`, `v`: w values each, row `y`): `warped[x]` is
/// `sample` of frame 1 (h x w) at pixel (x, y) + its vector, and `valid[x]` is 1 where that
/// footprint lies in the frame (columns 0..w - 1 and rows 0..h - 1 hold both of its
/// columns and rows; a vector that is not finite is not valid), 0 elsewhere. With AVX2
/// (`AVX2`) 8 pixels at a time, the footprint's four corners gathered at clamped indices:
/// the scalar code's values bit for bit.
#[inline(always)]
fn warp_row<const AVX2: bool>(
    i1: &[f32],
    (h, w): (usize, usize),
    y: usize,
    (u, v): (&[f32], &[f32]),
    warped: &mut [f32],
    valid: &mut [f32],
) {
    let mut x = 0;
    #[cfg(target_arch = "x86_64")]
    if AVX2 {
        while x + 8 <= w {
            // SAFETY: AVX2 is only set by `lucas_kanade_band_avx2`, which runs where it was
            // detected; the 8 pixels lie in the row.
            unsafe { warp8_avx2(i1, (h, w), y, x, (u, v), warped, valid) };
            x += 8;
        }
    }
    for x in x..w {
        let (iu, ax) = split(u[x]);
        let (iv, ay) = split(v[x]);
        let (sx, sy) = (x as isize + iu, y as isize + iv);
        warped[x] = sample(i1, h, w, sx, sy, ax, ay);
        let inside =
            u[x].is_finite() && v[x].is_finite() && sx >= 0 && sy >= 0 && sx + 2 <= w as isize && sy + 2 <= h as isize;
        valid[x] = if inside { 1.0 } else { 0.0 };
    }
}

/// `warp_row` of pixels x..x + 8.
///
/// # Safety
/// The CPU must support AVX2, and x + 8 <= w.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn warp8_avx2(
    i1: &[f32],
    (h, w): (usize, usize),
    y: usize,
    x: usize,
    (u, v): (&[f32], &[f32]),
    warped: &mut [f32],
    valid: &mut [f32],
) {
    use std::arch::x86_64::*;
    assert!(x + 8 <= w && u.len() == w && v.len() == w && warped.len() == w && valid.len() == w);
    assert!(i1.len() == h * w && h * w < i32::MAX as usize);
    let (uf, vf) = (_mm256_loadu_ps(u[x..].as_ptr()), _mm256_loadu_ps(v[x..].as_ptr()));
    let (fu, fv) = (_mm256_floor_ps(uf), _mm256_floor_ps(vf));
    let (ax, ay) = (_mm256_sub_ps(uf, fu), _mm256_sub_ps(vf, fv));
    let one = _mm256_set1_ps(1.0);
    let (bx, by) = (_mm256_sub_ps(one, ax), _mm256_sub_ps(one, ay));
    // The footprint's column and row as floats (exact: fewer than 2^24 of each), kept to
    // -1..=w and -1..=h before the conversion, so the clamped indices are `sample`'s for
    // every finite vector.
    let columns = _mm256_add_ps(_mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0), _mm256_set1_ps(x as f32));
    let sx = _mm256_add_ps(columns, fu);
    let sy = _mm256_add_ps(_mm256_set1_ps(y as f32), fv);
    let (wf, hf) = (w as f32, h as f32);
    let inside = _mm256_and_ps(
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(sx, _mm256_setzero_ps()),
            _mm256_cmp_ps::<_CMP_LE_OQ>(sx, _mm256_set1_ps(wf - 2.0)),
        ),
        _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(sy, _mm256_setzero_ps()),
            _mm256_cmp_ps::<_CMP_LE_OQ>(sy, _mm256_set1_ps(hf - 2.0)),
        ),
    );
    let to_index = |s: __m256, n: f32| {
        _mm256_cvttps_epi32(_mm256_min_ps(_mm256_max_ps(s, _mm256_set1_ps(-1.0)), _mm256_set1_ps(n)))
    };
    let (cx, cy) = (to_index(sx, wf), to_index(sy, hf));
    let clamp = |i: __m256i, n: usize| {
        _mm256_min_epi32(_mm256_max_epi32(i, _mm256_setzero_si256()), _mm256_set1_epi32(n as i32 - 1))
    };
    let one_i = _mm256_set1_epi32(1);
    let (x0, x1) = (clamp(cx, w), clamp(_mm256_add_epi32(cx, one_i), w));
    let wide = _mm256_set1_epi32(w as i32);
    let (r0, r1) =
        (_mm256_mullo_epi32(clamp(cy, h), wide), _mm256_mullo_epi32(clamp(_mm256_add_epi32(cy, one_i), h), wide));
    let base = i1.as_ptr();
    let at = |row: __m256i, col: __m256i| _mm256_i32gather_ps::<4>(base, _mm256_add_epi32(row, col));
    let corners = [at(r0, x0), at(r0, x1), at(r1, x0), at(r1, x1)];
    _mm256_storeu_ps(warped[x..].as_mut_ptr(), super::lerp2_avx2(corners, [bx, ax], [by, ay]));
    // A vector that is not finite fails the comparisons: not valid.
    _mm256_storeu_ps(valid[x..].as_mut_ptr(), _mm256_and_ps(one, inside));
}

/// One pixel's share of the window sums: [A11, A12, A22, b1, b2] of the brightness channel
/// (gradient gx, gy) and, weighted by `gamma`, the two gradient channels (gradients (gxx,
/// gxy) and (gyx, gyy)), from the residuals r.
#[inline(always)]
fn lucas_kanade_products([gx, gy, gxx, gxy, gyx, gyy]: [f32; 6], [r0, r1, r2]: [f32; 3], gamma: f32) -> [f32; 5] {
    [
        gx * gx + gamma * (gxx * gxx + gyx * gyx),
        gx * gy + gamma * (gxx * gxy + gyx * gyy),
        gy * gy + gamma * (gxy * gxy + gyy * gyy),
        gx * r0 + gamma * (gxx * r1 + gyx * r2),
        gy * r0 + gamma * (gxy * r1 + gyy * r2),
    ]
}

/// The five product planes' row `y` from frame 0 (h x w) and frame 1 warped (`warped`: its
/// rows y - 1, y, y + 1; `valid`: row y's): frame 0's gradient and its derivatives
/// (`image_gradient`'s central differences, of the frame and again of the gradient
/// planes), the warped frame's gradient (central differences of the warped rows), the
/// residuals and the products, a loop over slices that vectorises. Frame 0's second
/// derivatives need two pixels on every side: the two-pixel border gives no terms (zeros),
/// and a pixel whose footprint is not valid gives no residual (its Hessian terms count).
#[inline(always)]
fn lucas_kanade_row(
    i0: &[f32],
    (h, w): (usize, usize),
    y: usize,
    [up, here, down]: [&[f32]; 3],
    valid: &[f32],
    gamma: f32,
    out: [&mut [f32]; 5],
) {
    let [o0, o1, o2, o3, o4] = out;
    if y < 2 || y + 2 >= h || w < 5 {
        for o in [o0, o1, o2, o3, o4] {
            o.fill(0.0);
        }
        return;
    }
    for o in [&mut *o0, &mut *o1, &mut *o2, &mut *o3, &mut *o4] {
        o[..2].fill(0.0);
        o[w - 2..].fill(0.0);
    }
    // Columns 2..w - 2.
    let n = w - 4;
    let first = y * w + 2;
    let iw = w as isize;
    let at = |dx: isize, dy: isize| {
        let start = (first as isize + dy * iw + dx) as usize;
        &i0[start..start + n]
    };
    let (c, l, r, u, d) = (at(0, 0), at(-1, 0), at(1, 0), at(0, -1), at(0, 1));
    let (ll, rr, uu, dd) = (at(-2, 0), at(2, 0), at(0, -2), at(0, 2));
    let (ul, ur, dl, dr) = (at(-1, -1), at(1, -1), at(-1, 1), at(1, 1));
    let (wc, wl, wr) = (&here[2..2 + n], &here[1..1 + n], &here[3..3 + n]);
    let (wu, wd, ok) = (&up[2..2 + n], &down[2..2 + n], &valid[2..2 + n]);
    let (p0, p1, p2) = (&mut o0[2..2 + n], &mut o1[2..2 + n], &mut o2[2..2 + n]);
    let (p3, p4) = (&mut o3[2..2 + n], &mut o4[2..2 + n]);
    for j in 0..n {
        let gx = (r[j] - l[j]) * 0.5;
        let gy = (d[j] - u[j]) * 0.5;
        let gxx = ((rr[j] - c[j]) * 0.5 - (c[j] - ll[j]) * 0.5) * 0.5;
        let gxy = ((dr[j] - dl[j]) * 0.5 - (ur[j] - ul[j]) * 0.5) * 0.5;
        let gyx = ((dr[j] - ur[j]) * 0.5 - (dl[j] - ul[j]) * 0.5) * 0.5;
        let gyy = ((dd[j] - c[j]) * 0.5 - (c[j] - uu[j]) * 0.5) * 0.5;
        let wgx = (wr[j] - wl[j]) * 0.5;
        let wgy = (wd[j] - wu[j]) * 0.5;
        let take = ok[j] != 0.0;
        let residuals = [
            if take { wc[j] - c[j] } else { 0.0 },
            if take { wgx - gx } else { 0.0 },
            if take { wgy - gy } else { 0.0 },
        ];
        let t = lucas_kanade_products([gx, gy, gxx, gxy, gyx, gyy], residuals, gamma);
        (p0[j], p1[j], p2[j], p3[j], p4[j]) = (t[0], t[1], t[2], t[3], t[4]);
    }
}

/// The damped window solve of `dis_lucas_kanade`: the increment -(A + damping I)^-1 b,
/// each component limited to `LucasKanadeStep::LIMIT`.
#[inline(always)]
fn lucas_kanade_increment([a11, a12, a22, b1, b2]: [f32; 5], damping: f32) -> (f32, f32) {
    let (m11, m22) = (a11 + damping, a22 + damping);
    // A is a sum of outer products (positive semi-definite), so det >= damping^2 > 0.
    let inv = 1.0 / (m11 * m22 - a12 * a12);
    let limit = LucasKanadeStep::LIMIT;
    let du = -(m22 * b1 - a12 * b2) * inv;
    let dv = -(m11 * b2 - a12 * b1) * inv;
    (du.clamp(-limit, limit), dv.clamp(-limit, limit))
}

/// Pixel (x, y)'s window sums of the product rows in `ring` (row yy of the image in slot
/// yy mod `slots`, five planes of w each), down the columns first over the window's rows
/// inside the image in index order, then across its columns inside the image in index
/// order; solved and added to the flow's row `y` (`urow`, `vrow`, updated in place).
/// `scratch` holds 10 rows.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn lucas_kanade_solve_row(
    ring: &[f32],
    slots: usize,
    (h, w): (usize, usize),
    y: usize,
    step: LucasKanadeStep,
    scratch: &mut [f32],
    urow: &mut [f32],
    vrow: &mut [f32],
) {
    let r = step.radius;
    let (columns, sums) = scratch.split_at_mut(5 * w);
    columns.fill(0.0);
    sums.fill(0.0);
    for (k, col) in columns.chunks_mut(w).enumerate() {
        for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
            for (c, &t) in col.iter_mut().zip(&ring[((yy % slots) * 5 + k) * w..][..w]) {
                *c += t;
            }
        }
    }
    for (col, sum) in columns.chunks(w).zip(sums.chunks_mut(w)) {
        // Offset d adds column x + d to pixel x, for d from -r to r: each pixel's terms in
        // index order.
        for d in -(r as isize)..=r as isize {
            let lo = ((-d).max(0) as usize).min(w);
            let hi = ((w as isize - d.max(0)).max(0) as usize).max(lo);
            let from = (lo as isize + d) as usize;
            for (s, &c) in sum[lo..hi].iter_mut().zip(&col[from..from + (hi - lo)]) {
                *s += c;
            }
        }
    }
    let plane_of = |k: usize| &sums[k * w..][..w];
    let (s0, s1, s2, s3, s4) = (plane_of(0), plane_of(1), plane_of(2), plane_of(3), plane_of(4));
    for x in 0..w {
        let (du, dv) = lucas_kanade_increment([s0[x], s1[x], s2[x], s3[x], s4[x]], step.damping);
        urow[x] += du;
        vrow[x] += dv;
    }
}

/// The inputs of one `dis_lucas_kanade`.
struct LucasKanadeInput<'a> {
    i0: &'a [f32],
    i1: &'a [f32],
    flow: &'a Tensor,
    factor: f32,
    columns: &'a [UpsampleTap],
    h: usize,
    w: usize,
    step: LucasKanadeStep,
}

/// Output rows `rows` of `dis_lucas_kanade` (their u and v rows, `out_u`, `out_v`). Each row
/// of the flow the band reaches is upsampled and frame 1 warped by it once, a row ahead of
/// the product rows (which read the warped rows above and below); each product row the
/// band's windows reach is made once, into a ring of 2 radius + 1 rows; each output row is
/// solved once the last row of its window is in.
#[inline(always)]
fn lucas_kanade_band<const AVX2: bool>(
    input: &LucasKanadeInput<'_>,
    rows: std::ops::Range<usize>,
    out_u: &mut [f32],
    out_v: &mut [f32],
) {
    let LucasKanadeInput { i0, i1, flow, factor, columns, h, w, step } = *input;
    let r = step.radius;
    // Product rows yy - 2 r..=yy; flow rows from the oldest output row (yy - r) to the
    // newest warped row (yy + 1); warped rows yy - 1..=yy + 1.
    let (slots, flow_slots, warp_slots) = (2 * r + 1, r + 2, 3);
    let mut ring = vec![0.0f32; slots * 5 * w];
    let mut flow_ring = vec![0.0f32; flow_slots * 2 * w];
    let mut warp_ring = vec![0.0f32; warp_slots * 2 * w];
    let mut scratch = vec![0.0f32; 10 * w];
    let first = rows.start.saturating_sub(r);
    let last = (rows.end + r).min(h);
    let mut next_warp = first.saturating_sub(1);
    for yy in first..last {
        while next_warp <= (yy + 1).min(h - 1) {
            let (fu, fv) = flow_ring[(next_warp % flow_slots) * 2 * w..][..2 * w].split_at_mut(w);
            upsample_row(flow, 0, next_warp, factor, columns, fu);
            upsample_row(flow, 1, next_warp, factor, columns, fv);
            let (warped, valid) = warp_ring[(next_warp % warp_slots) * 2 * w..][..2 * w].split_at_mut(w);
            warp_row::<AVX2>(i1, (h, w), next_warp, (fu, fv), warped, valid);
            next_warp += 1;
        }
        let warped = |row: usize| &warp_ring[(row % warp_slots) * 2 * w..][..w];
        let (up, down) = (warped(yy.saturating_sub(1)), warped((yy + 1).min(h - 1)));
        let valid = &warp_ring[(yy % warp_slots) * 2 * w + w..][..w];
        let mut products = ring[(yy % slots) * 5 * w..][..5 * w].chunks_mut(w);
        let out: [&mut [f32]; 5] = std::array::from_fn(|_| products.next().expect("five rows"));
        lucas_kanade_row(i0, (h, w), yy, [up, warped(yy), down], valid, step.gamma, out);
        // The output rows whose windows end with this product row: y + r == yy, and at the
        // image's last row every row whose window the bottom cuts.
        let ready = match yy {
            _ if yy + 1 == h => yy.saturating_sub(r)..h,
            _ if yy >= r => yy - r..yy - r + 1,
            _ => 0..0,
        };
        for y in ready.filter(|y| rows.contains(y)) {
            let at = (y - rows.start) * w;
            let (urow, vrow) = (&mut out_u[at..at + w], &mut out_v[at..at + w]);
            let own = &flow_ring[(y % flow_slots) * 2 * w..][..2 * w];
            urow.copy_from_slice(&own[..w]);
            vrow.copy_from_slice(&own[w..]);
            lucas_kanade_solve_row(&ring, slots, (h, w), y, step, &mut scratch, urow, vrow);
        }
    }
}

/// `lucas_kanade_band` compiled for AVX2.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lucas_kanade_band_avx2(
    input: &LucasKanadeInput<'_>,
    rows: std::ops::Range<usize>,
    out_u: &mut [f32],
    out_v: &mut [f32],
) {
    lucas_kanade_band::<true>(input, rows, out_u, out_v)
}

/// A windowed Gauss-Newton (Lucas-Kanade) step of every vector of a full-resolution flow,
/// the flow taken from `flow` (2 x hf x wf) brought to the frames' size as
/// `flow_upsample(flow, h, w, factor)` does (factor 1: a flow of the frames' size): each
/// pixel's increment minimises the squared differences of brightness and, weighted by
/// `step.gamma`, of both gradient components between frame 0 and frame 1 warped by the
/// flow, summed over the (2 radius + 1)^2 window around it (the part inside the image),
/// with `step.damping` added to the window's Hessian so that a textureless window hardly
/// moves; frame 0's derivatives make the Hessian (inverse compositional), and each
/// component of the increment is limited to `LucasKanadeStep::LIMIT`. The gradients are
/// central differences halved (`image_gradient`'s inside the frame): of frame 0 and, for
/// its second derivatives, of its gradient, and of frame 1 warped by the flow (warped
/// first, then differenced, so one bilinear sample a pixel). They are taken from the grey
/// planes as they are needed, so the frame part makes no full-resolution gradient. Frame
/// 0's two-pixel border gives no terms, nor does a pixel whose footprint in frame 1 leaves
/// the frame: frame 1 says nothing there. The sub-pixel accuracy of the full-resolution
/// frames for a fraction of a refinement's cost: one pass over the frames, no sweeps, and
/// the upsampling in the same pass.
pub fn dis_lucas_kanade(i0: &Tensor, i1: &Tensor, flow: &Tensor, factor: f32, step: LucasKanadeStep) -> Result<Tensor> {
    let Shape3 { h, w, .. } = i0.shape;
    let op = "dis_lucas_kanade";
    step.check(op)?;
    check("i0", i0, 1, h, w, op)?;
    check("i1", i1, 1, h, w, op)?;
    if flow.shape.c != 2 || flow.shape.h == 0 || flow.shape.w == 0 || factor.is_nan() || factor <= 0.0 {
        return Err(Error::shape(format!(
            "{op}: flow is {} at factor {factor}, expected 2 x H x W and a factor above 0",
            flow.shape
        )));
    }
    let columns = upsample_taps(w, flow.shape.w, factor);
    let input = LucasKanadeInput { i0: &i0.data, i1: &i1.data, flow, factor, columns: &columns, h, w, step };
    // Bands of rows, each making the product rows its windows reach: 2 radius rows of
    // every band are made twice, so one band a worker (the results do not depend on the
    // bands: every row is made and summed alike).
    let band = h.div_ceil(rayon::current_num_threads().max(1)).max(4 * step.radius).max(1);
    let mut out = Tensor::zeros(Shape3::new(2, h, w));
    let (ou, ov) = out.data.split_at_mut(h * w);
    ou.par_chunks_mut(band * w).zip(ov.par_chunks_mut(band * w)).enumerate().for_each(|(b, (bu, bv))| {
        let rows = b * band..(b * band + band).min(h);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected at run time.
            return unsafe { lucas_kanade_band_avx2(&input, rows, bu, bv) };
        }
        lucas_kanade_band::<false>(&input, rows, bu, bv)
    });
    Ok(out)
}

/// One output pixel's bilinear taps along an axis of `flow_upsample`: the two source
/// indices and the weight of the second.
pub(crate) type UpsampleTap = (usize, usize, f32);

/// `flow_upsample`'s taps of the `out` output pixels of an axis of `n` source pixels.
pub(crate) fn upsample_taps(out: usize, n: usize, factor: f32) -> Vec<UpsampleTap> {
    (0..out).map(|x| upsample_tap(x as f32 / factor, n)).collect()
}

#[inline(always)]
fn upsample_tap(s: f32, n: usize) -> UpsampleTap {
    let (i, a) = split(s.clamp(0.0, (n - 1) as f32));
    (clampi(i, n), clampi(i + 1, n), a)
}

/// Row `y` of channel `ch` of `flow_upsample(flow, .., factor)` into `dst`, the columns'
/// taps given.
#[inline(always)]
fn upsample_row(flow: &Tensor, ch: usize, y: usize, factor: f32, columns: &[UpsampleTap], dst: &mut [f32]) {
    let Shape3 { h, w, .. } = flow.shape;
    let src = &flow.data[ch * h * w..(ch + 1) * h * w];
    let (y0, y1, ay) = upsample_tap(y as f32 / factor, h);
    let (r0, r1) = (&src[y0 * w..][..w], &src[y1 * w..][..w]);
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if factor == 2.0 && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: AVX2 was detected at run time.
        done = unsafe { upsample_row2_avx2(r0, r1, ay, dst) };
    }
    for (d, &(x0, x1, ax)) in dst[done..].iter_mut().zip(&columns[done..]) {
        *d = lerp2(r0[x0], r0[x1], r1[x0], r1[x1], ax, ay) * factor;
    }
}

/// The first pixels of an `upsample_row` by 2 from source rows `r0`, `r1` (weight `ay` on
/// the second): output pixel x has the taps (x / 2, x / 2 + 1) at weight 0 (x even) or 0.5
/// (odd) while x / 2 + 1 is inside, so 8 outputs are `lerp2` of 4 + 1 sources spread by a
/// permutation, the scalar operations in their order. Returns how many it wrote (a
/// multiple of 8).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn upsample_row2_avx2(r0: &[f32], r1: &[f32], ay: f32, dst: &mut [f32]) -> usize {
    use std::arch::x86_64::*;
    let w = r0.len();
    assert!(r1.len() == w);
    let spread = _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3);
    let ax = _mm256_setr_ps(0.0, 0.5, 0.0, 0.5, 0.0, 0.5, 0.0, 0.5);
    let one = _mm256_set1_ps(1.0);
    let bx = _mm256_sub_ps(one, ax);
    let (ayv, by) = (_mm256_set1_ps(ay), _mm256_set1_ps(1.0 - ay));
    let two = _mm256_set1_ps(2.0);
    let mut x = 0;
    // Sources i..i + 4 and their right neighbours i + 1..i + 5 are read 8 at a time.
    while x + 8 <= dst.len() && x / 2 + 9 <= w {
        let i = x / 2;
        let load = |r: &[f32], at: usize| _mm256_permutevar8x32_ps(_mm256_loadu_ps(r[at..at + 8].as_ptr()), spread);
        let corners = [load(r0, i), load(r0, i + 1), load(r1, i), load(r1, i + 1)];
        let value = _mm256_mul_ps(super::lerp2_avx2(corners, [bx, ax], [by, ayv]), two);
        _mm256_storeu_ps(dst[x..x + 8].as_mut_ptr(), value);
        x += 8;
    }
    x
}

/// A flow at level k of the pyramid brought to a finer level: output pixel x reads the
/// input at x / factor (the pyramid keeps the even pixels, so pixel x of a level is pixel
/// 2x of the one below), bilinear with the coordinate clamped, values times `factor`.
pub fn flow_upsample(flow: &Tensor, out_h: usize, out_w: usize, factor: f32) -> Result<Tensor> {
    let Shape3 { c, h, w } = flow.shape;
    if c != 2 || h == 0 || w == 0 || out_h == 0 || out_w == 0 || factor <= 0.0 {
        return Err(Error::shape(format!("flow_upsample of {} to {out_h}x{out_w} by {factor}", flow.shape)));
    }
    // `sample_at`'s taps, worked out once per column and once per row: the same values in
    // the same expression, so the same results as sampling pixel by pixel.
    let columns = upsample_taps(out_w, w, factor);
    let mut out = Tensor::zeros(Shape3::new(2, out_h, out_w));
    out.data
        .par_chunks_mut(out_w)
        .with_min_len(super::flow_ops::rows_per_task(out_w))
        .enumerate()
        .for_each(|(row, dst)| upsample_row(flow, row / out_h, row % out_h, factor, &columns, dst));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::test_rng::Rng;

    /// 128 + 60 sin(fx x + phase) cos(fy y) plus uniform noise of +-`noise`, h x w: texture
    /// that Gauss-Newton steps and the refinement's derivatives can follow.
    fn smooth_image(h: usize, w: usize, rng: &mut Rng, [fx, fy, phase]: [f32; 3], noise: f64) -> Tensor {
        let data = (0..h * w)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                128.0 + 60.0 * (fx * x + phase).sin() * (fy * y).cos() + rng.range(-noise, noise) as f32
            })
            .collect();
        Tensor::from_vec(Shape3::new(1, h, w), data)
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_vector_warp_is_the_scalar_one() {
        // Vectors inside the frame, reaching past every side, huge and not finite: the
        // gathered warp and its validity equal the scalar code's bit for bit.
        if !std::arch::is_x86_feature_detected!("avx2") {
            return;
        }
        let mut rng = Rng::new(37);
        for (h, w) in [(1, 8), (5, 9), (13, 29), (20, 64)] {
            let i1: Vec<f32> = (0..h * w).map(|_| rng.range(0.0, 255.0) as f32).collect();
            for y in 0..h {
                let mut vector = |reach: f64| -> Vec<f32> { (0..w).map(|_| rng.range(-reach, reach) as f32).collect() };
                let (mut u, mut v) = (vector(2.0 * w as f64), vector(2.0 * h as f64));
                u[0] = f32::NAN;
                v[w / 2] = f32::INFINITY;
                u[w - 1] = 3.0e9;
                v[w - 1] = -3.0e9;
                let run = |avx2: bool| {
                    let (mut warped, mut valid) = (vec![0.0f32; w], vec![0.0f32; w]);
                    if avx2 {
                        warp_row::<true>(&i1, (h, w), y, (&u, &v), &mut warped, &mut valid);
                    } else {
                        warp_row::<false>(&i1, (h, w), y, (&u, &v), &mut warped, &mut valid);
                    }
                    (warped.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), valid)
                };
                assert_eq!(run(true), run(false), "{h}x{w}, row {y}");
            }
        }
    }

    #[test]
    fn flow_upsample_is_sample_at_pixel_by_pixel() {
        // Every factor (by 2 the rows take the vector path inside and the scalar taps at
        // the end), odd and even sizes: bit for bit `sample_at` at x / factor, times factor.
        let mut rng = Rng::new(31);
        for ((h, w), (out_h, out_w), factor) in [
            ((1, 1), (2, 2), 2.0),
            ((3, 5), (5, 9), 2.0),
            ((24, 77), (47, 154), 2.0),
            ((93, 307), (186, 614), 2.0),
            ((9, 13), (9, 13), 1.0),
            ((12, 39), (47, 154), 4.0),
            ((7, 11), (20, 31), 3.0),
        ] {
            let flow =
                Tensor::from_vec(Shape3::new(2, h, w), (0..2 * h * w).map(|_| rng.range(-40.0, 40.0) as f32).collect());
            let out = flow_upsample(&flow, out_h, out_w, factor).unwrap();
            for ch in 0..2 {
                let plane = &flow.data[ch * h * w..(ch + 1) * h * w];
                for y in 0..out_h {
                    for x in 0..out_w {
                        let want = sample_at(plane, h, w, x as f32 / factor, y as f32 / factor) * factor;
                        let got = out.data[ch * out_h * out_w + y * out_w + x];
                        assert_eq!(got.to_bits(), want.to_bits(), "{h}x{w} by {factor}: ({ch}, {y}, {x})");
                    }
                }
            }
        }
    }

    #[test]
    fn red_black_sweeps_reach_the_jacobi_solution_sooner() {
        // One linearisation's linear system: Jacobi sweeps run long enough to converge
        // give its solution; red-black sweeps reach the same one, and over-relaxed they
        // get nearer it in the few sweeps a linearisation has.
        let (h, w) = (21, 34);
        let mut rng = Rng::new(29);
        let i0 = smooth_image(h, w, &mut rng, [0.25, 0.19, 0.0], 2.0);
        let i1 = smooth_image(h, w, &mut rng, [0.25, 0.19, 0.5], 2.0);
        let (g0, g1) = (crate::cpu::image_gradient(&i0).unwrap(), crate::cpu::image_gradient(&i1).unwrap());
        let flow =
            Tensor::from_vec(Shape3::new(2, h, w), (0..2 * h * w).map(|_| rng.range(-1.0, 1.0) as f32).collect());
        let weights = RefineWeights { delta: 5.0, gamma: 10.0, alpha: 10.0 };
        let solve = |count, relaxation| {
            dis_refine(&i0, &g0, &i1, &g1, &flow, weights, RefineSweeps { count, relaxation }).unwrap()
        };
        let solution = solve(3000, 0.0);
        let distance = |t: &Tensor| {
            let sum: f32 = t.data.iter().zip(&solution.data).map(|(a, b)| (a - b).abs()).sum();
            sum / t.data.len() as f32
        };
        for relaxation in [1.0, 1.5, 1.8] {
            let d = distance(&solve(3000, relaxation));
            assert!(d < 1e-5, "red-black sweeps relaxed by {relaxation}: {d} px from the solution");
        }
        let (jacobi, relaxed) = (distance(&solve(8, 0.0)), distance(&solve(8, 1.5)));
        assert!(relaxed < 0.5 * jacobi, "8 sweeps: Jacobi {jacobi} px from the solution, over-relaxed {relaxed}");
        assert!(
            dis_refine(&i0, &g0, &i1, &g1, &flow, weights, RefineSweeps { count: 1, relaxation: 2.0 }).is_err(),
            "a relaxation of 2 or more diverges and is refused"
        );
    }

    #[test]
    fn the_avx2_patch_evaluation_gives_the_portable_results() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // A smooth random image (so the Gauss-Newton steps move), a second frame
            // with noise, and start vectors that put some patches across the sides.
            let (h, w) = (37, 53);
            let mut rng = Rng::new(5);
            let i0 = smooth_image(h, w, &mut rng, [0.3, 0.23, 0.0], 5.0);
            let mut noise = |scale: f64| rng.range(-scale, scale) as f32;
            let i1 = Tensor::from_vec(i0.shape, i0.data.iter().map(|&v| v + noise(8.0)).collect());
            let grad0 = crate::cpu::image_gradient(&i0).unwrap();
            let start: Vec<f32> = (0..2 * h * w).map(|_| noise(6.0)).collect();
            let start = Tensor::from_vec(Shape3::new(2, h, w), start);
            let grid = PatchGrid::new(h, w, 8, 3).unwrap();
            let init = PatchInit { flow: Some(&start), factor: 1.0 };
            for py in 0..grid.ny {
                let row = SearchRow { i0: &i0, grad0: &grad0, i1: &i1, init, grid: &grid, py, iterations: 6 };
                let mut portable = [vec![0.0; grid.nx], vec![0.0; grid.nx], vec![0.0; grid.nx]];
                let mut avx2 = portable.clone();
                let [u0, v0, s0] = &mut portable;
                search_row_any::<8, false>(&row, PatchRow { u: u0, v: v0, ssd: s0 });
                let [u1, v1, s1] = &mut avx2;
                // SAFETY: AVX2 was detected above.
                unsafe { search_row_avx2::<8>(&row, PatchRow { u: u1, v: v1, ssd: s1 }) };
                assert_eq!(portable, avx2, "patch row {py}");
            }
        }
    }

    #[test]
    fn the_avx2_data_terms_give_the_portable_results() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // Smooth random images and two flows: a smooth one (groups of 8 pixels share
            // one to three integer displacements) and a rough one reaching past every
            // side (more, and clamped neighbourhoods), on a width that leaves a remainder.
            let (h, w) = (23, 61);
            let mut rng = Rng::new(17);
            let i0 = smooth_image(h, w, &mut rng, [0.21, 0.17, 0.0], 4.0);
            let i1 = smooth_image(h, w, &mut rng, [0.21, 0.17, 0.4], 4.0);
            let mut noise = |scale: f64| rng.range(-scale, scale) as f32;
            let (grad0, grad1) = (crate::cpu::image_gradient(&i0).unwrap(), crate::cpu::image_gradient(&i1).unwrap());
            let smooth: Vec<f32> =
                (0..2 * h * w).map(|i| 2.3 + 0.09 * (i % w) as f32 - 0.05 * (i / w % h) as f32).collect();
            let rough: Vec<f32> = (0..2 * h * w).map(|_| noise(9.0)).collect();
            let weights = RefineWeights { delta: 5.0, gamma: 10.0, alpha: 10.0 };
            for flow in [smooth, rough] {
                let (u, v) = flow.split_at(h * w);
                for y in 0..h {
                    let row = TermsRow { i0: &i0, grad0: &grad0, i1: &i1, grad1: &grad1, u, v, weights, y };
                    let mut a = vec![vec![0.0f32; w]; 6];
                    let mut b = vec![vec![0.0f32; w]; 6];
                    fn planes(p: &mut [Vec<f32>]) -> [&mut [f32]; 6] {
                        let mut it = p.iter_mut().map(|r| r.as_mut_slice());
                        std::array::from_fn(|_| it.next().unwrap())
                    }
                    terms_row_any::<false>(&row, planes(&mut a));
                    // SAFETY: AVX2 was detected above.
                    unsafe { terms_row_avx2(&row, planes(&mut b)) };
                    assert_eq!(a, b, "row {y}");
                }
            }
        }
    }

    #[test]
    fn the_avx2_densification_gives_the_portable_results() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // Random images and patch vectors reaching past every side, so both the
            // vector spans and the clamped ones run; a stride that leaves a last patch
            // flush with the side.
            let (h, w) = (29, 47);
            let mut rng = Rng::new(11);
            let mut plane =
                |n: usize, lo: f64, hi: f64| -> Vec<f32> { (0..n).map(|_| rng.range(lo, hi) as f32).collect() };
            let i0 = Tensor::from_vec(Shape3::new(1, h, w), plane(h * w, 0.0, 255.0));
            let i1 = Tensor::from_vec(Shape3::new(1, h, w), plane(h * w, 0.0, 255.0));
            let grid = PatchGrid::new(h, w, 8, 3).unwrap();
            let patches = Tensor::from_vec(Shape3::new(2, grid.ny, grid.nx), plane(2 * grid.ny * grid.nx, -9.0, 9.0));
            for y in 0..h {
                let row = DensifyRow { i0: &i0, i1: &i1, patches: &patches, grid: &grid, y };
                let (mut u0, mut v0) = (vec![0.0; w], vec![0.0; w]);
                let (mut u1, mut v1) = (vec![0.0; w], vec![0.0; w]);
                densify_row_any::<false>(&row, &mut u0, &mut v0);
                // SAFETY: AVX2 was detected above.
                unsafe { densify_row_avx2(&row, &mut u1, &mut v1) };
                assert_eq!((u0, v0), (u1, v1), "row {y}");
            }
        }
    }
}
