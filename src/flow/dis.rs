//! Weight-free optical flow by dense inverse search (Kroeger, Timofte, Dai & Van Gool,
//! "Fast Optical Flow using Dense Inverse Search", ECCV 2016): the default front end.
//!
//! Per frame (streamed, reused by the next pair): grey conversion, the binomial pyramid and
//! the gradient of every level the solver visits (the classical flow's frame part). Per
//! pair, from the coarsest level down to `finest_level`:
//! 1. on the coarse levels (index >= `search_min_level`, the coarsest only with
//!    `search_coarsest`), the discrete search of the classical flow (`flow_search`: every
//!    integer offset within `search_radius` of the coarser flow, zero-mean SAD) and a
//!    median filter give the start values: DIS alone starts from the coarser level's
//!    flow, which misses the 40-140 px of near road and facades at driving speed. On the
//!    finest searched level the search takes every `fine_search_stride`-th pixel of every
//!    such row of pixels, on the coarser level's grid: the patches read their start
//!    values bilinearly at their centres, so a quarter of the searches gives about the
//!    same flow for a quarter of the time;
//! 2. `dis_patch_search`: a grid of `patch_size` patches at `patch_stride` (at
//!    `coarse_patch_stride` above the finest level), each refined
//!    from its start value by inverse-compositional Gauss-Newton on mean-normalised
//!    patches (robust to exposure changes; the template's Hessian once per patch), keeping
//!    the vector of lowest error seen, with that error (the patch state: u, v, SSD);
//! 3. on the `propagation_levels` finest solved levels, `dis_propagate`: along each row of
//!    the grid, left to right and back, a patch takes its neighbour's vector where that
//!    vector's SSD on it is below `propagation_margin` times its own, which comes with the
//!    patch state and is not evaluated again (DIS's spatial
//!    propagation, which carries vectors found on texture into the textureless patches
//!    beside them);
//! 4. `dis_densify`: every pixel averages the vectors of the patches covering it, weighted
//!    by 1 / max(1, |I1(x + u) - I0(x)|);
//! 5. `refine_iterations` x `dis_refine` (`coarse_refine_iterations` above the finest
//!    level): the variational refinement (brightness and
//!    gradient constancy, smoothness, robust penalties, each linearised once and solved by
//!    `refine_sweeps` sweeps, red-black over-relaxed by `refine_relaxation`).
//!
//! The flow of `finest_level` is then brought to full resolution (`flow_upsample`),
//! refined there `full_refine_iterations` times and corrected by `lk_steps` windowed
//! Gauss-Newton steps (`dis_lucas_kanade`: the sub-pixel accuracy of the full-resolution
//! frames at a fraction of a refinement's cost; the first step upsamples as it reads): by
//! default no refinement there and one step.
//! Every stage is one dispatch on the GPU (`DisFlowGpu`) and one function of `cpu::dis_ops`
//! on the CPU, which is also the CPU backend.

use std::borrow::Cow;

use crate::cpu::{self, LucasKanadeStep, PatchGrid, PatchInit, RefineSweeps, RefineWeights, Tensor};
use crate::error::{Error, Result};
use crate::flow::pyramid::{pyramid_sizes, FramePyramid};
use crate::layers::Shape3;

mod gpu;
pub use gpu::DisFlowGpu;

/// Parameters of the dense inverse search.
#[derive(Debug, Clone, PartialEq)]
pub struct DisConfig {
    /// Side of the square patches (one of `cpu::PATCH_SIZES`).
    pub patch_size: usize,
    /// Distance between patch origins on the finest solved level (1 to `patch_size`).
    pub patch_stride: usize,
    /// Distance between patch origins on the coarser levels (0 = `patch_stride`): they are
    /// small, so a denser grid there costs little.
    pub coarse_patch_stride: usize,
    /// Gauss-Newton iterations per patch.
    pub iterations: usize,
    /// The spatial propagation runs on this many solved levels, from the finest up (0 =
    /// none).
    pub propagation_levels: usize,
    /// A patch takes its neighbour's vector where that vector's SSD is below this times
    /// its own (0 to 1; 1: any lower SSD).
    pub propagation_margin: f32,
    /// The solver stops this many levels above full resolution, then upsamples.
    pub finest_level: usize,
    /// Pyramid levels stop before the short side gets below this (and below a patch).
    pub min_size: usize,
    /// At most this many levels.
    pub max_levels: usize,
    /// Discrete search radius on the coarse levels (0 = off).
    pub search_radius: usize,
    /// Discrete search radius on its finest level (`search_min_level`), where the coarser
    /// levels' search has already found the large motions (0 = `search_radius`).
    pub fine_search_radius: usize,
    /// On its finest level (`search_min_level`) the search takes every this-many-th pixel
    /// of every such row (1 or 2; `cpu::flow_search`'s stride): at 2 it searches the
    /// coarser level's grid, and the median there takes radius `median_radius / 2`, the
    /// same extent in pixels.
    pub fine_search_stride: usize,
    /// Radius of the search's zero-mean SAD patch.
    pub search_patch: usize,
    /// Levels at or above this index start with the discrete search.
    pub search_min_level: usize,
    /// Whether the coarsest level starts with the search too (otherwise its patches start
    /// from zero): there an 8x8 patch covers most of the frame, so a search there hands a
    /// near object's motion to the textureless sky and road around it.
    pub search_coarsest: bool,
    /// Median radius after the search (0 = off, at most 2).
    pub median_radius: usize,
    /// Linearisations of the variational refinement on the finest solved level (0 = no
    /// refinement).
    pub refine_iterations: usize,
    /// Linearisations of the variational refinement on each coarser level.
    pub coarse_refine_iterations: usize,
    /// Sweeps per linearisation (each moves information by one pixel).
    pub refine_sweeps: usize,
    /// 0: Jacobi sweeps; w in (0, 2): red-black over-relaxation, each sweep updating one
    /// colour (`cpu::RefineSweeps`).
    pub refine_relaxation: f32,
    /// Linearisations of the refinement at full resolution, after the flow of
    /// `finest_level` is upsampled (0 = none).
    pub full_refine_iterations: usize,
    /// Windowed Gauss-Newton (Lucas-Kanade) steps at full resolution, last (0 = none;
    /// `cpu::dis_lucas_kanade`).
    pub lk_steps: usize,
    /// Radius of their window.
    pub lk_radius: usize,
    /// Damping added to their window's Hessian (grey levels squared per pixel, summed).
    pub lk_damping: f32,
    /// Weight of their gradient channels against the brightness channel.
    pub lk_gamma: f32,
    /// Brightness-constancy weight.
    pub delta: f32,
    /// Gradient-constancy weight.
    pub gamma: f32,
    /// Smoothness weight.
    pub alpha: f32,
}

impl Default for DisConfig {
    /// The default flow of the engine (`docs/flow.md` says how it was chosen).
    fn default() -> Self {
        DisConfig {
            patch_size: 8,
            patch_stride: 3,
            coarse_patch_stride: 2,
            iterations: 4,
            propagation_levels: 1,
            propagation_margin: 0.8,
            finest_level: 1,
            min_size: 12,
            max_levels: 8,
            search_radius: 5,
            fine_search_radius: 3,
            fine_search_stride: 2,
            search_patch: 1,
            search_min_level: 2,
            search_coarsest: false,
            median_radius: 2,
            refine_iterations: 2,
            coarse_refine_iterations: 4,
            refine_sweeps: 8,
            refine_relaxation: 1.6,
            full_refine_iterations: 0,
            lk_steps: 1,
            lk_radius: 3,
            lk_damping: 3000.0,
            lk_gamma: 10.0,
            delta: 2.0,
            gamma: 10.0,
            alpha: 10.0,
        }
    }
}

impl DisConfig {
    pub const MAX_ITERATIONS: usize = 200;
    pub const MAX_REFINE: usize = 50;
    pub const MAX_SWEEPS: usize = crate::gpu::MAX_REFINE_SWEEPS;
    pub const MAX_LEVELS: usize = 16;

    /// Checks every parameter against its stated range; the error names the parameter, its
    /// value and the range.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, value: String, range: String| {
            Err(Error::Invalid(format!("dis flow parameter '{name}' = {value}: expected {range}")))
        };
        if !cpu::PATCH_SIZES.contains(&self.patch_size) {
            let sizes: Vec<String> = cpu::PATCH_SIZES.iter().map(|s| s.to_string()).collect();
            return bad("patch_size", self.patch_size.to_string(), format!("one of {}", sizes.join(", ")));
        }
        for (name, v, lo, hi) in [
            ("patch_stride", self.patch_stride, 1, self.patch_size),
            ("coarse_patch_stride", self.coarse_patch_stride, 0, self.patch_size),
            ("iterations", self.iterations, 1, Self::MAX_ITERATIONS),
            ("propagation_levels", self.propagation_levels, 0, Self::MAX_LEVELS),
            ("finest_level", self.finest_level, 0, Self::MAX_LEVELS - 1),
            ("min_size", self.min_size, 2, 4096),
            ("max_levels", self.max_levels, self.finest_level + 1, Self::MAX_LEVELS),
            ("search_radius", self.search_radius, 0, crate::gpu::MAX_SEARCH_RADIUS),
            ("fine_search_radius", self.fine_search_radius, 0, crate::gpu::MAX_SEARCH_RADIUS),
            ("search_patch", self.search_patch, 1, crate::gpu::MAX_SEARCH_PATCH),
            ("search_min_level", self.search_min_level, 0, Self::MAX_LEVELS),
            ("median_radius", self.median_radius, 0, 2),
            ("fine_search_stride", self.fine_search_stride, cpu::SEARCH_STRIDES[0], cpu::SEARCH_STRIDES[1]),
            ("refine_iterations", self.refine_iterations, 0, Self::MAX_REFINE),
            ("coarse_refine_iterations", self.coarse_refine_iterations, 0, Self::MAX_REFINE),
            ("refine_sweeps", self.refine_sweeps, 1, Self::MAX_SWEEPS),
            ("full_refine_iterations", self.full_refine_iterations, 0, Self::MAX_REFINE),
            ("lk_steps", self.lk_steps, 0, Self::MAX_REFINE),
            ("lk_radius", self.lk_radius, 0, LucasKanadeStep::MAX_RADIUS),
        ] {
            if !(lo..=hi).contains(&v) {
                return bad(name, v.to_string(), format!("{lo} to {hi}"));
            }
        }
        if !RefineSweeps::RELAXATIONS.contains(&self.refine_relaxation) {
            return bad(
                "refine_relaxation",
                self.refine_relaxation.to_string(),
                "0 (Jacobi sweeps) or a number between 0 and 2 (red-black sweeps)".to_string(),
            );
        }
        for (name, v) in
            [("delta", self.delta), ("gamma", self.gamma), ("alpha", self.alpha), ("lk_gamma", self.lk_gamma)]
        {
            if !(0.0..=1e4).contains(&v) {
                return bad(name, v.to_string(), "a number in [0, 10000]".to_string());
            }
        }
        if !(self.propagation_margin > 0.0 && self.propagation_margin <= 1.0) {
            return bad(
                "propagation_margin",
                self.propagation_margin.to_string(),
                "a number above 0, at most 1".to_string(),
            );
        }
        if !(self.lk_damping > 0.0 && self.lk_damping <= 1e9) {
            return bad("lk_damping", self.lk_damping.to_string(), "a number above 0, at most 1e9".to_string());
        }
        Ok(())
    }

    /// (height, width) of each pyramid level, finest first: levels stop before the short
    /// side drops below `min_size` or a patch.
    pub fn level_sizes(&self, height: usize, width: usize) -> Result<Vec<(usize, usize)>> {
        self.validate()?;
        pyramid_sizes(height, width, self.min_size.max(self.patch_size), self.max_levels, self.finest_level, "dis")
    }

    /// Whether the solver reads the gradient of pyramid level `l`: the solved levels, and
    /// level 0 when the flow is refined at full resolution (the Lucas-Kanade step takes
    /// its gradients from the grey planes).
    pub fn reads_gradient(&self, l: usize) -> bool {
        l >= self.finest_level || (l == 0 && self.finest_level > 0 && self.full_refine_iterations > 0)
    }

    /// The full-resolution Lucas-Kanade step.
    pub fn lucas_kanade(&self) -> LucasKanadeStep {
        LucasKanadeStep { radius: self.lk_radius, damping: self.lk_damping, gamma: self.lk_gamma }
    }

    /// Whether the patch vectors of solved level `level` are propagated.
    pub fn propagates_level(&self, level: usize) -> bool {
        level >= self.finest_level && level < self.finest_level + self.propagation_levels
    }

    /// Whether level `level` of `levels` starts with the discrete search.
    pub fn searches_level(&self, level: usize, levels: usize) -> bool {
        self.search_radius > 0 && level >= self.search_min_level && (self.search_coarsest || level + 1 < levels)
    }

    /// The patch grid of level `level`, `height` x `width` (the coarse stride above the
    /// finest solved level).
    pub fn patch_grid(&self, level: usize, height: usize, width: usize) -> Result<PatchGrid> {
        let stride = match self.coarse_patch_stride {
            s if s > 0 && level > self.finest_level => s,
            _ => self.patch_stride,
        };
        PatchGrid::new(height, width, self.patch_size, stride)
    }

    /// Linearisations of the refinement on solved level `level`.
    pub fn refine_iterations_at(&self, level: usize) -> usize {
        if level > self.finest_level {
            self.coarse_refine_iterations
        } else {
            self.refine_iterations
        }
    }

    /// The search's stride on level `level` (`fine_search_stride` on the finest searched
    /// level, 1 elsewhere).
    pub fn search_stride_at(&self, level: usize) -> usize {
        if level == self.search_min_level {
            self.fine_search_stride
        } else {
            1
        }
    }

    /// The median's radius after the search on level `level`: the same extent in pixels
    /// on the search's grid, rounded down (`median_radius` 1 at stride 2: no median there).
    pub fn median_radius_at(&self, level: usize) -> usize {
        self.median_radius / self.search_stride_at(level)
    }

    /// The discrete search radius of level `level` (one that `searches_level`).
    pub fn search_radius_at(&self, level: usize) -> usize {
        match self.fine_search_radius {
            r if r > 0 && level == self.search_min_level => r,
            _ => self.search_radius,
        }
    }

    pub fn refine_weights(&self) -> RefineWeights {
        RefineWeights { delta: self.delta, gamma: self.gamma, alpha: self.alpha }
    }

    /// The refinement's sweeps per linearisation.
    pub fn refine_solver(&self) -> RefineSweeps {
        RefineSweeps { count: self.refine_sweeps, relaxation: self.refine_relaxation }
    }

    /// A one-line description (`key=value` pairs), stored in trained weights' metadata.
    pub fn to_spec(&self) -> String {
        format!(
            "dis patch_size={} patch_stride={} coarse_patch_stride={} iterations={} propagation_levels={} \
             propagation_margin={} finest_level={} min_size={} \
             max_levels={} search_radius={} fine_search_radius={} fine_search_stride={} search_patch={} \
             search_min_level={} search_coarsest={} \
             median_radius={} refine_iterations={} coarse_refine_iterations={} refine_sweeps={} refine_relaxation={} \
             full_refine_iterations={} lk_steps={} lk_radius={} lk_damping={} lk_gamma={} delta={} gamma={} alpha={}",
            self.patch_size,
            self.patch_stride,
            self.coarse_patch_stride,
            self.iterations,
            self.propagation_levels,
            self.propagation_margin,
            self.finest_level,
            self.min_size,
            self.max_levels,
            self.search_radius,
            self.fine_search_radius,
            self.fine_search_stride,
            self.search_patch,
            self.search_min_level,
            u8::from(self.search_coarsest),
            self.median_radius,
            self.refine_iterations,
            self.coarse_refine_iterations,
            self.refine_sweeps,
            self.refine_relaxation,
            self.full_refine_iterations,
            self.lk_steps,
            self.lk_radius,
            self.lk_damping,
            self.lk_gamma,
            self.delta,
            self.gamma,
            self.alpha
        )
    }

    /// Parses `to_spec` output (keys may be left out: they keep the default, except those
    /// that came later, which take the one value of the specs written before them, so a
    /// model trained then runs the flow it was trained on: `fine_search_radius` 0,
    /// `fine_search_stride` 1,
    /// `coarse_patch_stride` 0, `search_coarsest` 1, `coarse_refine_iterations` =
    /// `refine_iterations`, `refine_relaxation` 0, `propagation_levels` 0, `lk_steps` 0);
    /// unknown keys or bad values are errors naming them.
    pub fn from_spec(spec: &str) -> Result<Self> {
        let mut parts = spec.split_whitespace();
        if parts.next() != Some("dis") {
            return Err(Error::Invalid(format!("flow spec '{spec}' does not start with 'dis'")));
        }
        let mut c = DisConfig {
            fine_search_radius: 0,
            fine_search_stride: 1,
            coarse_patch_stride: 0,
            search_coarsest: true,
            refine_relaxation: 0.0,
            propagation_levels: 0,
            lk_steps: 0,
            ..DisConfig::default()
        };
        let mut coarse_refine = None;
        for kv in parts {
            let (k, v) =
                kv.split_once('=').ok_or_else(|| Error::Invalid(format!("flow spec item '{kv}' is not key=value")))?;
            let bad = || Error::Invalid(format!("flow spec: bad value '{v}' for '{k}'"));
            let int = || v.parse::<usize>().map_err(|_| bad());
            let real = || v.parse::<f32>().map_err(|_| bad());
            let flag = || match v {
                "0" => Ok(false),
                "1" => Ok(true),
                _ => Err(Error::Invalid(format!("flow spec: bad value '{v}' for '{k}' (expected 0 or 1)"))),
            };
            match k {
                "patch_size" => c.patch_size = int()?,
                "patch_stride" => c.patch_stride = int()?,
                "coarse_patch_stride" => c.coarse_patch_stride = int()?,
                "iterations" => c.iterations = int()?,
                "propagation_levels" => c.propagation_levels = int()?,
                "propagation_margin" => c.propagation_margin = real()?,
                "finest_level" => c.finest_level = int()?,
                "min_size" => c.min_size = int()?,
                "max_levels" => c.max_levels = int()?,
                "search_radius" => c.search_radius = int()?,
                "fine_search_radius" => c.fine_search_radius = int()?,
                "fine_search_stride" => c.fine_search_stride = int()?,
                "search_patch" => c.search_patch = int()?,
                "search_min_level" => c.search_min_level = int()?,
                "search_coarsest" => c.search_coarsest = flag()?,
                "median_radius" => c.median_radius = int()?,
                "refine_iterations" => c.refine_iterations = int()?,
                "coarse_refine_iterations" => coarse_refine = Some(int()?),
                "refine_sweeps" => c.refine_sweeps = int()?,
                "refine_relaxation" => c.refine_relaxation = real()?,
                "full_refine_iterations" => c.full_refine_iterations = int()?,
                "lk_steps" => c.lk_steps = int()?,
                "lk_radius" => c.lk_radius = int()?,
                "lk_damping" => c.lk_damping = real()?,
                "lk_gamma" => c.lk_gamma = real()?,
                "delta" => c.delta = real()?,
                "gamma" => c.gamma = real()?,
                "alpha" => c.alpha = real()?,
                _ => return Err(Error::Invalid(format!("flow spec: unknown key '{k}'"))),
            }
        }
        c.coarse_refine_iterations = coarse_refine.unwrap_or(c.refine_iterations);
        c.validate()?;
        Ok(c)
    }
}

/// The gradient of level `l`: the frame part (`FlowConfig::frame_pyramid_cpu`) computes every
/// one the solver reads (`DisConfig::reads_gradient`).
fn gradient(p: &FramePyramid, l: usize) -> Result<&Tensor> {
    p.gradients
        .get(l)
        .and_then(Option::as_ref)
        .ok_or_else(|| Error::shape(format!("dis flow: the frame pyramid has no gradient of level {l}")))
}

/// The discrete search's start on an h x w level at `stride`: zeros with no coarser flow;
/// else the coarser level's flow, upsampled at stride 1 and as it is at stride 2 (its grid
/// is the searched one).
pub fn search_start(coarse: Option<&Tensor>, h: usize, w: usize, stride: usize) -> Result<Cow<'_, Tensor>> {
    let grid = Shape3::new(2, h.div_ceil(stride), w.div_ceil(stride));
    match coarse {
        None => Ok(Cow::Owned(Tensor::zeros(grid))),
        Some(c) if stride == 1 => Ok(Cow::Owned(cpu::flow_upsample(c, h, w, 2.0)?)),
        Some(c) if c.shape == grid => Ok(Cow::Borrowed(c)),
        Some(c) => Err(Error::shape(format!(
            "dis flow: the coarser flow is {}, expected {grid} (the grid of a {h}x{w} level at search stride {stride})",
            c.shape
        ))),
    }
}

/// The CPU flow (reference and CPU backend): frame 0 to frame 1, 2 x H x W.
pub fn dis_flow_cpu(config: &DisConfig, f0: &FramePyramid, f1: &FramePyramid) -> Result<Tensor> {
    cpu::on_worker(|| dis_flow_on_worker(config, f0, f1))
}

fn dis_flow_on_worker(config: &DisConfig, f0: &FramePyramid, f1: &FramePyramid) -> Result<Tensor> {
    let n = f0.levels.len();
    if f1.levels.len() != n || n <= config.finest_level {
        return Err(Error::shape(format!(
            "dis flow: pyramids of {} and {} levels for finest level {}",
            n,
            f1.levels.len(),
            config.finest_level
        )));
    }
    let weights = config.refine_weights();
    let mut flow: Option<Tensor> = None;
    for l in (config.finest_level..n).rev() {
        let (i0, i1) = (&f0.levels[l], &f1.levels[l]);
        let (h, w) = (i0.shape.h, i0.shape.w);
        let (g0, g1) = (gradient(f0, l)?, gradient(f1, l)?);
        let searched;
        let init = if config.searches_level(l, n) {
            let stride = config.search_stride_at(l);
            let (start, radius) = (search_start(flow.as_ref(), h, w, stride)?, config.search_radius_at(l));
            let mut s = cpu::flow_search(i0, i1, &start, stride, radius, config.search_patch)?;
            if config.median_radius_at(l) > 0 {
                s = cpu::median_filter(&s, config.median_radius_at(l))?;
            }
            searched = s;
            // On the coarser grid at stride 2: read as the coarser level's flow is.
            PatchInit { flow: Some(&searched), factor: stride as f32 }
        } else {
            PatchInit { flow: flow.as_ref(), factor: 2.0 }
        };
        let grid = config.patch_grid(l, h, w)?;
        let mut patches = cpu::dis_patch_search(i0, g0, i1, init, grid, config.iterations)?;
        if config.propagates_level(l) {
            patches = cpu::dis_propagate(i0, i1, &patches, grid, config.propagation_margin)?;
        }
        let mut dense = cpu::dis_densify(i0, i1, &patches, grid)?;
        for _ in 0..config.refine_iterations_at(l) {
            dense = cpu::dis_refine(i0, g0, i1, g1, &dense, weights, config.refine_solver())?;
        }
        flow = Some(dense);
    }
    let flow = flow.expect("at least one level");
    let (h, w) = (f0.levels[0].shape.h, f0.levels[0].shape.w);
    if config.finest_level == 0 {
        return Ok(flow);
    }
    // The Lucas-Kanade step upsamples as it reads: the first one that runs straight on the
    // finest level's flow takes it with its factor.
    let (mut flow, mut factor) = (flow, (1u32 << config.finest_level) as f32);
    let (i0, i1) = (&f0.levels[0], &f1.levels[0]);
    if config.full_refine_iterations > 0 {
        flow = cpu::flow_upsample(&flow, h, w, factor)?;
        factor = 1.0;
        let (g0, g1) = (gradient(f0, 0)?, gradient(f1, 0)?);
        for _ in 0..config.full_refine_iterations {
            flow = cpu::dis_refine(i0, g0, i1, g1, &flow, weights, config.refine_solver())?;
        }
    }
    for _ in 0..config.lk_steps {
        flow = cpu::dis_lucas_kanade(i0, i1, &flow, factor, config.lucas_kanade())?;
        factor = 1.0;
    }
    if factor != 1.0 {
        flow = cpu::flow_upsample(&flow, h, w, factor)?;
    }
    Ok(flow)
}
