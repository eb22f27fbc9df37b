//! Rust-side entries of the dense-inverse-search shaders (patch search, propagation,
//! densification, refinement, flow upsampling), in the style of `ops.rs`.

use bytemuck::{Pod, Zeroable};

use super::ops::{u, Ops};
use super::registry::{params_layout, Shader};
use super::schedule::Dispatch;
use super::tensor::View;
use crate::cpu::{LucasKanadeStep, PatchGrid, RefineSweeps, RefineWeights, PATCH_STATE_PLANES};
use crate::error::{Error, Result};

/// Most sweeps one `dis_refine` dispatch runs (its tile grows by that much).
pub const MAX_REFINE_SWEEPS: usize = 8;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PatchSearchParams {
    height: u32,
    width: u32,
    nx: u32,
    ny: u32,
    stride: u32,
    iterations: u32,
    i0_offset: u32,
    g0_offset: u32,
    i1_offset: u32,
    init_offset: u32,
    init_height: u32,
    init_width: u32,
    init_factor: f32,
    has_init: u32,
    out_offset: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PropagateParams {
    height: u32,
    width: u32,
    nx: u32,
    ny: u32,
    stride: u32,
    i0_offset: u32,
    i1_offset: u32,
    patch_offset: u32,
    margin: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct DensifyParams {
    height: u32,
    width: u32,
    nx: u32,
    ny: u32,
    size: u32,
    stride: u32,
    i0_offset: u32,
    i1_offset: u32,
    patch_offset: u32,
    out_offset: u32,
    _pad0: u32,
    _pad1: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RefineParams {
    height: u32,
    width: u32,
    sweeps: u32,
    i0_offset: u32,
    g0_offset: u32,
    i1_offset: u32,
    g1_offset: u32,
    flow_offset: u32,
    out_offset: u32,
    delta: f32,
    gamma: f32,
    alpha: f32,
    relaxation: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct UpsampleParams {
    in_offset: u32,
    in_height: u32,
    in_width: u32,
    out_offset: u32,
    out_height: u32,
    out_width: u32,
    factor: f32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LucasKanadeParams {
    height: u32,
    width: u32,
    radius: u32,
    flow_offset: u32,
    flow_height: u32,
    flow_width: u32,
    factor: f32,
    i0_offset: u32,
    i1_offset: u32,
    out_offset: u32,
    damping: f32,
    gamma: f32,
}

/// The start of a patch search on the GPU: a flow of `height` x `width` read at the patch
/// centres divided by `factor` (values times `factor`), or zero.
pub struct GpuPatchInit<'a> {
    pub flow: Option<(View<'a>, usize, usize)>,
    pub factor: f32,
}

/// The views every patch stage reads: the two frames of the grid's level and the patch
/// state (`PATCH_STATE_PLANES` x ny x nx).
fn require_patch_views(grid: PatchGrid, i0: View, i1: View, patches: View, label: &str) -> Result<()> {
    let plane = grid.height * grid.width;
    i0.require(plane, label)?;
    i1.require(plane, label)?;
    patches.require(PATCH_STATE_PLANES * grid.nx * grid.ny, label)
}

impl Ops<'_> {
    /// `cpu::dis_patch_search` of every patch of `grid`; the patch state (3 x ny x nx: u, v,
    /// SSD) goes to `output`.
    #[allow(clippy::too_many_arguments)]
    pub fn dis_patch_search(
        &self,
        label: &str,
        grid: PatchGrid,
        i0: View,
        grad0: View,
        i1: View,
        init: GpuPatchInit,
        iterations: usize,
        output: View,
    ) -> Result<Dispatch> {
        grid.check_size(label)?;
        require_patch_views(grid, i0, i1, output, label)?;
        grad0.require(2 * grid.height * grid.width, label)?;
        let (init_view, ih, iw) = match &init.flow {
            Some((v, h, w)) => {
                v.require(2 * h * w, label)?;
                (*v, *h, *w)
            }
            None => (i0, 1, 1),
        };
        let params = PatchSearchParams {
            height: u(grid.height),
            width: u(grid.width),
            nx: u(grid.nx),
            ny: u(grid.ny),
            stride: u(grid.stride),
            iterations: u(iterations),
            i0_offset: u(i0.offset),
            g0_offset: u(grad0.offset),
            i1_offset: u(i1.offset),
            init_offset: u(init_view.offset),
            init_height: u(ih),
            init_width: u(iw),
            init_factor: init.factor,
            has_init: u32::from(init.flow.is_some()),
            out_offset: u(output.offset),
            _pad: 0,
        };
        self.record_specialised(
            Shader::DisPatchSearch,
            &[("PATCH", grid.size as f64)],
            label,
            &params,
            &[
                &i0.tensor.buffer,
                &grad0.tensor.buffer,
                &i1.tensor.buffer,
                &init_view.tensor.buffer,
                &output.tensor.buffer,
            ],
            self.kernels.cover(Shader::DisPatchSearch, [grid.nx, grid.ny, 1]),
        )
    }

    /// `cpu::dis_propagate` of the patch state (3 x ny x nx) in `patches`, in place.
    pub fn dis_propagate(
        &self,
        label: &str,
        grid: PatchGrid,
        i0: View,
        i1: View,
        margin: f32,
        patches: View,
    ) -> Result<Dispatch> {
        grid.check_size(label)?;
        crate::cpu::check_margin(margin, label)?;
        require_patch_views(grid, i0, i1, patches, label)?;
        let params = PropagateParams {
            height: u(grid.height),
            width: u(grid.width),
            nx: u(grid.nx),
            ny: u(grid.ny),
            stride: u(grid.stride),
            i0_offset: u(i0.offset),
            i1_offset: u(i1.offset),
            patch_offset: u(patches.offset),
            margin,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        };
        self.record_specialised(
            Shader::DisPropagate,
            &[("PATCH", grid.size as f64)],
            label,
            &params,
            &[&i0.tensor.buffer, &i1.tensor.buffer, &patches.tensor.buffer],
            self.kernels.cover(Shader::DisPropagate, [grid.ny, 1, 1]),
        )
    }

    /// `cpu::dis_densify`: the dense flow (2 x H x W) from the patch state (3 x ny x nx).
    pub fn dis_densify(
        &self,
        label: &str,
        grid: PatchGrid,
        i0: View,
        i1: View,
        patches: View,
        output: View,
    ) -> Result<Dispatch> {
        require_patch_views(grid, i0, i1, patches, label)?;
        let plane = grid.height * grid.width;
        output.require(2 * plane, label)?;
        let params = DensifyParams {
            height: u(grid.height),
            width: u(grid.width),
            nx: u(grid.nx),
            ny: u(grid.ny),
            size: u(grid.size),
            stride: u(grid.stride),
            i0_offset: u(i0.offset),
            i1_offset: u(i1.offset),
            patch_offset: u(patches.offset),
            out_offset: u(output.offset),
            _pad0: 0,
            _pad1: 0,
        };
        self.record(
            Shader::DisDensify,
            label,
            &params,
            &[&i0.tensor.buffer, &i1.tensor.buffer, &patches.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::DisDensify, [grid.width, grid.height, 1]),
        )
    }

    /// `cpu::dis_refine`: one linearisation and its sweeps (Jacobi or red-black
    /// over-relaxed); flow + increment to `output` (which must not be `flow`).
    #[allow(clippy::too_many_arguments)]
    pub fn dis_refine(
        &self,
        label: &str,
        (height, width): (usize, usize),
        i0: View,
        grad0: View,
        i1: View,
        grad1: View,
        flow: View,
        weights: RefineWeights,
        sweeps: RefineSweeps,
        output: View,
    ) -> Result<Dispatch> {
        let RefineSweeps { count, relaxation } = sweeps;
        if !(1..=MAX_REFINE_SWEEPS).contains(&count) {
            return Err(Error::shape(format!("{label}: {count} sweeps, expected 1 to {MAX_REFINE_SWEEPS}")));
        }
        sweeps.check(label)?;
        let plane = height * width;
        i0.require(plane, label)?;
        grad0.require(2 * plane, label)?;
        i1.require(plane, label)?;
        grad1.require(2 * plane, label)?;
        flow.require(2 * plane, label)?;
        output.require(2 * plane, label)?;
        let params = RefineParams {
            height: u(height),
            width: u(width),
            sweeps: u(count),
            i0_offset: u(i0.offset),
            g0_offset: u(grad0.offset),
            i1_offset: u(i1.offset),
            g1_offset: u(grad1.offset),
            flow_offset: u(flow.offset),
            out_offset: u(output.offset),
            delta: weights.delta,
            gamma: weights.gamma,
            alpha: weights.alpha,
            relaxation,
            _pad0: 0,
            _pad1: 0,
            _pad2: 0,
        };
        self.record(
            Shader::DisRefine,
            label,
            &params,
            &[
                &i0.tensor.buffer,
                &grad0.tensor.buffer,
                &i1.tensor.buffer,
                &grad1.tensor.buffer,
                &flow.tensor.buffer,
                &output.tensor.buffer,
            ],
            self.kernels.cover(Shader::DisRefine, [width, height, 1]),
        )
    }

    /// `cpu::dis_lucas_kanade`: the windowed Gauss-Newton step of the frames' (height x
    /// width) flow, read from `flow` (2 x fh x fw) upsampled by `factor` as it is read;
    /// the stepped flow to `output` (which must not be `flow`).
    #[allow(clippy::too_many_arguments)]
    pub fn dis_lucas_kanade(
        &self,
        label: &str,
        (height, width): (usize, usize),
        i0: View,
        i1: View,
        (flow, (fh, fw)): (View, (usize, usize)),
        factor: f32,
        step: LucasKanadeStep,
        output: View,
    ) -> Result<Dispatch> {
        step.check(label)?;
        let plane = height * width;
        i0.require(plane, label)?;
        i1.require(plane, label)?;
        flow.require(2 * fh * fw, label)?;
        output.require(2 * plane, label)?;
        if fh == 0 || fw == 0 || factor.is_nan() || factor <= 0.0 {
            return Err(Error::shape(format!("{label}: a 2x{fh}x{fw} flow at factor {factor}")));
        }
        let params = LucasKanadeParams {
            height: u(height),
            width: u(width),
            radius: u(step.radius),
            flow_offset: u(flow.offset),
            flow_height: u(fh),
            flow_width: u(fw),
            factor,
            i0_offset: u(i0.offset),
            i1_offset: u(i1.offset),
            out_offset: u(output.offset),
            damping: step.damping,
            gamma: step.gamma,
        };
        self.record(
            Shader::DisLucasKanade,
            label,
            &params,
            &[&i0.tensor.buffer, &i1.tensor.buffer, &flow.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::DisLucasKanade, [width, height, 1]),
        )
    }

    /// `cpu::flow_upsample`: a 2 x h x w flow to 2 x out_h x out_w, read at x / factor.
    pub fn flow_upsample(
        &self,
        label: &str,
        input: View,
        (h, w): (usize, usize),
        (out_h, out_w): (usize, usize),
        factor: f32,
        output: View,
    ) -> Result<Dispatch> {
        input.require(2 * h * w, label)?;
        output.require(2 * out_h * out_w, label)?;
        if h == 0 || w == 0 || factor <= 0.0 {
            return Err(Error::shape(format!("{label}: upsampling a 2x{h}x{w} flow by {factor}")));
        }
        let params = UpsampleParams {
            in_offset: u(input.offset),
            in_height: u(h),
            in_width: u(w),
            out_offset: u(output.offset),
            out_height: u(out_h),
            out_width: u(out_w),
            factor,
            _pad: 0,
        };
        self.record(
            Shader::FlowUpsample,
            label,
            &params,
            &[&input.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::FlowUpsample, [out_w, out_h, 2]),
        )
    }
}

/// The Rust side of every `Params` uniform of this file's shaders, for the contract test.
pub(crate) fn params_layouts() -> Vec<(Shader, super::registry::ParamsLayout)> {
    vec![
        (
            Shader::DisPatchSearch,
            params_layout!(PatchSearchParams {
                height,
                width,
                nx,
                ny,
                stride,
                iterations,
                i0_offset,
                g0_offset,
                i1_offset,
                init_offset,
                init_height,
                init_width,
                init_factor,
                has_init,
                out_offset,
                _pad
            }),
        ),
        (
            Shader::DisPropagate,
            params_layout!(PropagateParams {
                height,
                width,
                nx,
                ny,
                stride,
                i0_offset,
                i1_offset,
                patch_offset,
                margin,
                _pad0,
                _pad1,
                _pad2
            }),
        ),
        (
            Shader::DisDensify,
            params_layout!(DensifyParams {
                height,
                width,
                nx,
                ny,
                size,
                stride,
                i0_offset,
                i1_offset,
                patch_offset,
                out_offset,
                _pad0,
                _pad1
            }),
        ),
        (
            Shader::DisRefine,
            params_layout!(RefineParams {
                height,
                width,
                sweeps,
                i0_offset,
                g0_offset,
                i1_offset,
                g1_offset,
                flow_offset,
                out_offset,
                delta,
                gamma,
                alpha,
                relaxation,
                _pad0,
                _pad1,
                _pad2
            }),
        ),
        (
            Shader::DisLucasKanade,
            params_layout!(LucasKanadeParams {
                height,
                width,
                radius,
                flow_offset,
                flow_height,
                flow_width,
                factor,
                i0_offset,
                i1_offset,
                out_offset,
                damping,
                gamma
            }),
        ),
        (
            Shader::FlowUpsample,
            params_layout!(UpsampleParams {
                in_offset,
                in_height,
                in_width,
                out_offset,
                out_height,
                out_width,
                factor,
                _pad
            }),
        ),
    ]
}
