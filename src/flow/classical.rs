//! Weight-free optical flow by name (`--method tvl1`): coarse-to-fine TV-L1 (Zach, Pock & Bischof 2007, in the form
//! of Sánchez, Meinhardt-Llopis & Facciolo, IPOL 2013) with a median filter after every
//! warp (Wedel et al. 2009), built from the same shader family as PWC-Net.
//!
//! Why this design: the paper derives flow from brightness constancy (its Eq. 2-6); TV-L1
//! keeps that data term but makes it robust (L1, so occlusions and exposure changes do not
//! drag the solution) and adds total-variation smoothness, which gives dense flow with
//! sharp motion boundaries and fills textureless road with its neighbours' motion. Every
//! step is a pointwise or 3x3-stencil kernel, so it maps onto short compute dispatches with
//! no reductions; the whole pair is a fixed list of dispatches recorded once.
//!
//! Per frame (streamed, reused by the next pair): grey conversion, a binomial image pyramid
//! (levels until the short side would drop below `min_size`), and the image gradient of
//! each level. Per pair, from the coarsest level down: upsample the flow (bilinear, values
//! x2); on the coarse levels (index >= `search_min_level`) a discrete search
//! (`flow_search`: every integer offset within `search_radius` of the current flow,
//! zero-mean SAD over a 5x5 patch, best one kept) followed by a median filter; then
//! `warps` times: linearise the data term at the current flow (`tvl1_warp`), run
//! `iterations` primal/dual steps (`tvl1_update_u`, `tvl1_update_p`) and median-filter the
//! flow (5x5).
//!
//! Large displacements: coarse-to-fine alone is not enough. Driving at 15-20 m/s moves the
//! near facades and the road corners by 40-140 px between frames, and TV regularisation
//! shrinks the motion of such thin, fast regions at the coarse levels toward their slower
//! surroundings, a little more with every iteration. The search re-finds it at each coarse
//! level; its reach doubles per level (radius 4 on levels 2-4 of a 614x186 image covers
//! 4 (4 + 8 + 16) = 112 px). On synthetic driving pairs it cuts the mean end-point error
//! of the odometry setting from 8.7 to 6.0 px (`docs/benchmarks.md`, `benches/scripts/synth_flow_eval.py`),
//! and few TV iterations per warp keep what it found.
//!
//! `finest_level` > 0 stops the solver that many levels above full resolution and
//! upsamples the result (cheaper; the pose network's GAP averages 4x4 anyway).

use crate::cpu::{self, Tensor};
use crate::error::{Error, Result};
use crate::flow::pyramid::pyramid_sizes;
pub use crate::flow::pyramid::FramePyramid;
use crate::layers::Shape3;

mod gpu;
pub use gpu::ClassicalFlowGpu;

/// Parameters of the classical flow (defaults: IPOL 2013's λ, θ, τ, and 5 warps).
#[derive(Debug, Clone, PartialEq)]
pub struct ClassicalConfig {
    /// Data-term weight on intensities in [0, 255].
    pub lambda: f32,
    /// Coupling between the data and smoothness sub-problems.
    pub theta: f32,
    /// Dual step size (<= 0.25 for convergence).
    pub tau: f32,
    /// Linearisations per level.
    pub warps: usize,
    /// Primal-dual iterations per warp.
    pub iterations: usize,
    /// Median filter radius after each warp (0 = off, at most 2).
    pub median_radius: usize,
    /// Pyramid levels stop before the short side gets below this.
    pub min_size: usize,
    /// At most this many levels.
    pub max_levels: usize,
    /// Solve down to this level only (0 = full resolution), then upsample.
    pub finest_level: usize,
    /// Discrete search radius (pixels of the level) tried around the upsampled flow before
    /// the warps of each searched level (0 = off).
    pub search_radius: usize,
    /// Radius of the zero-mean SAD patch of the search.
    pub search_patch: usize,
    /// Levels at or above this index are searched (the coarse ones: the search's reach
    /// doubles with every level, and fine levels are left to the variational solver).
    pub search_min_level: usize,
}

impl Default for ClassicalConfig {
    fn default() -> Self {
        ClassicalConfig {
            lambda: 0.15,
            theta: 0.3,
            tau: 0.25,
            warps: 5,
            iterations: 30,
            median_radius: 2,
            min_size: 10,
            max_levels: 8,
            finest_level: 0,
            search_radius: 4,
            search_patch: 2,
            search_min_level: 2,
        }
    }
}

impl ClassicalConfig {
    /// Upper bounds of `warps`, `iterations` and `max_levels`.
    pub const MAX_WARPS: usize = 50;
    pub const MAX_ITERATIONS: usize = 1000;
    pub const MAX_LEVELS: usize = 16;

    /// The TV-L1 driving setting (`--method tvl1`; the default before dense inverse search):
    /// solved down to a quarter of the input resolution (the pose network's first layer
    /// averages 4x4 blocks anyway), with
    /// the coarse-level search and only 5 TV iterations per warp (more of them shrink the
    /// large motions the search found; also cheaper on long sequences).
    pub fn odometry() -> Self {
        ClassicalConfig { warps: 3, iterations: 5, finest_level: 2, ..Default::default() }
    }

    /// Checks every parameter against its stated range (the bounds also bound the work a
    /// frame records: warps x iterations dispatches per level). The error names the
    /// parameter, its value and the range.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, value: String, range: String| {
            Err(Error::Invalid(format!("classical flow parameter '{name}' = {value}: expected {range}")))
        };
        for (name, v, hi) in [("lambda", self.lambda, 1e3), ("theta", self.theta, 1e3), ("tau", self.tau, 0.25)] {
            if !(v > 0.0 && v <= hi) {
                return bad(name, v.to_string(), format!("a number in (0, {hi}]"));
            }
        }
        let max_search_radius = crate::gpu::MAX_SEARCH_RADIUS;
        let max_search_patch = crate::gpu::MAX_SEARCH_PATCH;
        for (name, v, lo, hi) in [
            ("warps", self.warps, 1, Self::MAX_WARPS),
            ("iterations", self.iterations, 1, Self::MAX_ITERATIONS),
            ("median_radius", self.median_radius, 0, 2),
            ("min_size", self.min_size, 2, 4096),
            // finest_level first: max_levels' range depends on it.
            ("finest_level", self.finest_level, 0, Self::MAX_LEVELS - 1),
            ("max_levels", self.max_levels, self.finest_level + 1, Self::MAX_LEVELS),
            ("search_radius", self.search_radius, 0, max_search_radius),
            ("search_patch", self.search_patch, 1, max_search_patch),
            ("search_min_level", self.search_min_level, 0, Self::MAX_LEVELS),
        ] {
            if !(lo..=hi).contains(&v) {
                let range = if name == "max_levels" {
                    format!("finest_level + 1 ({lo}) to {hi}")
                } else {
                    format!("{lo} to {hi}")
                };
                return bad(name, v.to_string(), range);
            }
        }
        Ok(())
    }

    /// Whether pyramid level `level` starts with the discrete search.
    pub fn searches_level(&self, level: usize) -> bool {
        self.search_radius > 0 && level >= self.search_min_level
    }

    /// (height, width) of each pyramid level, finest first.
    pub fn level_sizes(&self, height: usize, width: usize) -> Result<Vec<(usize, usize)>> {
        self.validate()?;
        pyramid_sizes(height, width, self.min_size, self.max_levels, self.finest_level, "classical")
    }
}

pub fn frame_pyramid_cpu(config: &ClassicalConfig, grey: &Tensor) -> Result<FramePyramid> {
    let levels = config.level_sizes(grey.shape.h, grey.shape.w)?.len();
    crate::flow::pyramid::frame_pyramid_cpu(grey, levels, |l| l >= config.finest_level)
}

/// The classical flow's two named settings (`deepavo flow --preset`, the bindings).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ClassicalPreset {
    /// The TV-L1 driving setting (`ClassicalConfig::odometry()`: 3 warps
    /// of 5 iterations, solved down to a quarter of the resolution, coarse-level search).
    Odometry,
    /// The full-resolution setting (30 iterations, 5 warps): better on small, smooth motion
    /// (Middlebury), worse on driving.
    Accurate,
}

impl ClassicalPreset {
    pub fn config(self) -> ClassicalConfig {
        match self {
            ClassicalPreset::Odometry => ClassicalConfig::odometry(),
            ClassicalPreset::Accurate => ClassicalConfig::default(),
        }
    }
    /// The name `--preset` and the bindings take.
    pub fn name(self) -> &'static str {
        match self {
            ClassicalPreset::Odometry => "odometry",
            ClassicalPreset::Accurate => "accurate",
        }
    }
    /// Parses a preset name, listing the names when it is none of them.
    pub fn parse(name: &str) -> Result<Self> {
        crate::error::parse_choice("flow preset", name)
    }
}

/// The CPU reference of the whole algorithm: flow from frame 0 to frame 1.
pub fn classical_flow_cpu(config: &ClassicalConfig, f0: &FramePyramid, f1: &FramePyramid) -> Result<Tensor> {
    cpu::on_worker(|| classical_flow_on_worker(config, f0, f1))
}

fn classical_flow_on_worker(config: &ClassicalConfig, f0: &FramePyramid, f1: &FramePyramid) -> Result<Tensor> {
    let n = f0.levels.len();
    let mut flow: Option<Tensor> = None;
    for l in (config.finest_level..n).rev() {
        let (h, w) = (f0.levels[l].shape.h, f0.levels[l].shape.w);
        let mut u = match flow.take() {
            None => Tensor::zeros(Shape3::new(2, h, w)),
            Some(coarse) => {
                let scale = [w as f32 / coarse.shape.w as f32, h as f32 / coarse.shape.h as f32];
                cpu::resize_bilinear(&coarse, h, w, scale)?
            }
        };
        if config.searches_level(l) {
            u = cpu::flow_search(&f0.levels[l], &f1.levels[l], &u, 1, config.search_radius, config.search_patch)?;
            if config.median_radius > 0 {
                u = cpu::median_filter(&u, config.median_radius)?;
            }
        }
        let mut dual = Tensor::zeros(Shape3::new(4, h, w));
        for _ in 0..config.warps {
            let grad = f1.gradients[l].as_ref().expect("a gradient for every solved level");
            let state = cpu::tvl1_warp(&f0.levels[l], &f1.levels[l], grad, &u)?;
            for _ in 0..config.iterations {
                cpu::tvl1_update_u(&state, &dual, &mut u, config.lambda, config.theta);
                cpu::tvl1_update_p(&u, &mut dual, config.tau, config.theta);
            }
            if config.median_radius > 0 {
                u = cpu::median_filter(&u, config.median_radius)?;
            }
        }
        flow = Some(u);
    }
    let flow = flow.expect("at least one level");
    let (h, w) = (f0.levels[0].shape.h, f0.levels[0].shape.w);
    if (flow.shape.h, flow.shape.w) == (h, w) {
        return Ok(flow);
    }
    let scale = [w as f32 / flow.shape.w as f32, h as f32 / flow.shape.h as f32];
    cpu::resize_bilinear(&flow, h, w, scale)
}

pub use crate::flow::grey_from_pixels;

impl ClassicalConfig {
    /// A one-line description (`key=value` pairs) stored in trained weights' metadata, so
    /// inference uses the flow the model was trained on.
    pub fn to_spec(&self) -> String {
        format!(
            "classical lambda={} theta={} tau={} warps={} iterations={} median_radius={} min_size={} max_levels={} finest_level={} search_radius={} search_patch={} search_min_level={}",
            self.lambda,
            self.theta,
            self.tau,
            self.warps,
            self.iterations,
            self.median_radius,
            self.min_size,
            self.max_levels,
            self.finest_level,
            self.search_radius,
            self.search_patch,
            self.search_min_level
        )
    }

    /// Parses `to_spec` output; unknown keys or bad values are errors naming them.
    pub fn from_spec(spec: &str) -> Result<Self> {
        let mut parts = spec.split_whitespace();
        if parts.next() != Some("classical") {
            return Err(Error::Invalid(format!("flow spec '{spec}' does not start with 'classical'")));
        }
        // Specs written before the search existed have no search keys: they mean "off".
        let mut c = ClassicalConfig { search_radius: 0, ..Default::default() };
        for kv in parts {
            let (k, v) =
                kv.split_once('=').ok_or_else(|| Error::Invalid(format!("flow spec item '{kv}' is not key=value")))?;
            let bad = || Error::Invalid(format!("flow spec: bad value '{v}' for '{k}'"));
            match k {
                "lambda" => c.lambda = v.parse().map_err(|_| bad())?,
                "theta" => c.theta = v.parse().map_err(|_| bad())?,
                "tau" => c.tau = v.parse().map_err(|_| bad())?,
                "warps" => c.warps = v.parse().map_err(|_| bad())?,
                "iterations" => c.iterations = v.parse().map_err(|_| bad())?,
                "median_radius" => c.median_radius = v.parse().map_err(|_| bad())?,
                "min_size" => c.min_size = v.parse().map_err(|_| bad())?,
                "max_levels" => c.max_levels = v.parse().map_err(|_| bad())?,
                "finest_level" => c.finest_level = v.parse().map_err(|_| bad())?,
                "search_radius" => c.search_radius = v.parse().map_err(|_| bad())?,
                "search_patch" => c.search_patch = v.parse().map_err(|_| bad())?,
                "search_min_level" => c.search_min_level = v.parse().map_err(|_| bad())?,
                _ => return Err(Error::Invalid(format!("flow spec: unknown key '{k}'"))),
            }
        }
        c.validate()?;
        Ok(c)
    }
}
