//! Rust-side entries of the classical-flow shaders (pyramid, gradient, TV-L1 steps,
//! median filter), in the style of `ops.rs`.

use bytemuck::{Pod, Zeroable};

use super::ops::{u, Ops};
use super::registry::{params_layout, Shader};
use super::schedule::Dispatch;
use super::tensor::View;
use crate::cpu::pyramid_down_size;
use crate::error::Result;
use crate::layers::Shape3;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PyramidParams {
    in_offset: u32,
    channels: u32,
    in_height: u32,
    in_width: u32,
    out_offset: u32,
    out_height: u32,
    out_width: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GradientParams {
    in_offset: u32,
    height: u32,
    width: u32,
    out_offset: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct WarpParams {
    height: u32,
    width: u32,
    i0_offset: u32,
    i1_offset: u32,
    grad_offset: u32,
    flow_offset: u32,
    out_offset: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SearchParams {
    height: u32,
    width: u32,
    grid_height: u32,
    grid_width: u32,
    stride: u32,
    radius: u32,
    patch_radius: u32,
    i0_offset: u32,
    i1_offset: u32,
    flow_offset: u32,
    out_offset: u32,
    _pad0: u32,
}

/// Largest search radius and patch radius `flow_search.wgsl` has room for.
pub const MAX_SEARCH_RADIUS: usize = 6;
pub const MAX_SEARCH_PATCH: usize = 2;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct UpdateUParams {
    height: u32,
    width: u32,
    lambda_theta: f32,
    theta: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct UpdatePParams {
    height: u32,
    width: u32,
    tau_over_theta: f32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct MedianParams {
    in_offset: u32,
    channels: u32,
    height: u32,
    width: u32,
    out_offset: u32,
    radius: u32,
    _pad: [u32; 2],
}

/// Requires whole-tensor views (the TV-L1 shaders index from 0).
fn whole(v: &View, label: &str) -> Result<()> {
    if v.offset != 0 {
        return Err(crate::Error::shape(format!("{label}: TV-L1 state buffers must be whole tensors")));
    }
    Ok(())
}

impl Ops<'_> {
    /// One pyramid step of every channel: blur + 2x decimation, output ceil(n/2).
    pub fn pyramid_down(&self, label: &str, input: View, shape: Shape3, output: View) -> Result<(Dispatch, Shape3)> {
        let out = Shape3::new(shape.c, pyramid_down_size(shape.h), pyramid_down_size(shape.w));
        input.require(shape.len(), label)?;
        output.require(out.len(), label)?;
        let params = PyramidParams {
            in_offset: u(input.offset),
            channels: u(shape.c),
            in_height: u(shape.h),
            in_width: u(shape.w),
            out_offset: u(output.offset),
            out_height: u(out.h),
            out_width: u(out.w),
            _pad: 0,
        };
        let d = self.record(
            Shader::PyramidDown,
            label,
            &params,
            &[&input.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::PyramidDown, [out.w, out.h, out.c]),
        )?;
        Ok((d, out))
    }

    /// [dI/dx, dI/dy] of a one-channel h x w image.
    pub fn image_gradient(&self, label: &str, image: View, h: usize, w: usize, output: View) -> Result<Dispatch> {
        image.require(h * w, label)?;
        output.require(2 * h * w, label)?;
        let params =
            GradientParams { in_offset: u(image.offset), height: u(h), width: u(w), out_offset: u(output.offset) };
        self.record(
            Shader::ImageGradient,
            label,
            &params,
            &[&image.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::ImageGradient, [w, h, 1]),
        )
    }

    /// TV-L1 linearisation around `flow` into `state` (4 x h x w, whole tensor).
    #[allow(clippy::too_many_arguments)]
    pub fn tvl1_warp(
        &self,
        label: &str,
        h: usize,
        w: usize,
        i0: View,
        i1: View,
        grad1: View,
        flow: View,
        state: View,
    ) -> Result<Dispatch> {
        let n = h * w;
        i0.require(n, label)?;
        i1.require(n, label)?;
        grad1.require(2 * n, label)?;
        flow.require(2 * n, label)?;
        state.require(4 * n, label)?;
        let params = WarpParams {
            height: u(h),
            width: u(w),
            i0_offset: u(i0.offset),
            i1_offset: u(i1.offset),
            grad_offset: u(grad1.offset),
            flow_offset: u(flow.offset),
            out_offset: u(state.offset),
            _pad: 0,
        };
        self.record(
            Shader::Tvl1Warp,
            label,
            &params,
            &[&i0.tensor.buffer, &i1.tensor.buffer, &grad1.tensor.buffer, &flow.tensor.buffer, &state.tensor.buffer],
            self.kernels.cover(Shader::Tvl1Warp, [w, h, 1]),
        )
    }

    /// TV-L1 primal step on `flow` in place (all three views whole tensors).
    #[allow(clippy::too_many_arguments)]
    pub fn tvl1_update_u(
        &self,
        label: &str,
        h: usize,
        w: usize,
        state: View,
        dual: View,
        flow: View,
        lambda: f32,
        theta: f32,
    ) -> Result<Dispatch> {
        for v in [&state, &dual, &flow] {
            whole(v, label)?;
        }
        state.require(4 * h * w, label)?;
        dual.require(4 * h * w, label)?;
        flow.require(2 * h * w, label)?;
        let params = UpdateUParams { height: u(h), width: u(w), lambda_theta: lambda * theta, theta };
        self.record(
            Shader::Tvl1UpdateU,
            label,
            &params,
            &[&state.tensor.buffer, &dual.tensor.buffer, &flow.tensor.buffer],
            self.kernels.cover(Shader::Tvl1UpdateU, [w, h, 1]),
        )
    }

    /// TV-L1 dual step on `dual` in place (whole tensors).
    #[allow(clippy::too_many_arguments)]
    pub fn tvl1_update_p(
        &self,
        label: &str,
        h: usize,
        w: usize,
        flow: View,
        dual: View,
        tau: f32,
        theta: f32,
    ) -> Result<Dispatch> {
        whole(&flow, label)?;
        whole(&dual, label)?;
        flow.require(2 * h * w, label)?;
        dual.require(4 * h * w, label)?;
        let params = UpdatePParams { height: u(h), width: u(w), tau_over_theta: tau / theta, _pad: 0 };
        self.record(
            Shader::Tvl1UpdateP,
            label,
            &params,
            &[&flow.tensor.buffer, &dual.tensor.buffer],
            self.kernels.cover(Shader::Tvl1UpdateP, [w, h, 1]),
        )
    }

    /// Per-channel median over a (2r+1)^2 window (r <= 2).
    pub fn median_filter(
        &self,
        label: &str,
        input: View,
        shape: Shape3,
        radius: usize,
        output: View,
    ) -> Result<Dispatch> {
        if radius > 2 {
            return Err(crate::Error::shape(format!("{label}: median radius {radius}, at most 2")));
        }
        input.require(shape.len(), label)?;
        output.require(shape.len(), label)?;
        let params = MedianParams {
            in_offset: u(input.offset),
            channels: u(shape.c),
            height: u(shape.h),
            width: u(shape.w),
            out_offset: u(output.offset),
            radius: u(radius),
            _pad: [0; 2],
        };
        self.record(
            Shader::MedianFilter,
            label,
            &params,
            &[&input.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::MedianFilter, [shape.w, shape.h, shape.c]),
        )
    }

    /// Discrete search around `flow` (see `cpu::flow_search`: at `stride` 2, `flow` and
    /// `output` are the grid of every second pixel of every second row), written to
    /// `output`.
    #[allow(clippy::too_many_arguments)]
    pub fn flow_search(
        &self,
        label: &str,
        height: usize,
        width: usize,
        i0: View,
        i1: View,
        flow: View,
        stride: usize,
        radius: usize,
        patch: usize,
        output: View,
    ) -> Result<Dispatch> {
        if radius > MAX_SEARCH_RADIUS || !(1..=MAX_SEARCH_PATCH).contains(&patch) {
            return Err(crate::Error::shape(format!(
                "{label}: search radius {radius} / patch {patch}: at most {MAX_SEARCH_RADIUS} / 1 to {MAX_SEARCH_PATCH}"
            )));
        }
        if !crate::cpu::SEARCH_STRIDES.contains(&stride) {
            return Err(crate::Error::shape(format!(
                "{label}: search stride {stride}, expected one of {:?}",
                crate::cpu::SEARCH_STRIDES
            )));
        }
        let (grid_h, grid_w) = (height.div_ceil(stride), width.div_ceil(stride));
        let plane = height * width;
        i0.require(plane, label)?;
        i1.require(plane, label)?;
        flow.require(2 * grid_h * grid_w, label)?;
        output.require(2 * grid_h * grid_w, label)?;
        let params = SearchParams {
            height: u(height),
            width: u(width),
            grid_height: u(grid_h),
            grid_width: u(grid_w),
            stride: u(stride),
            radius: u(radius),
            patch_radius: u(patch),
            i0_offset: u(i0.offset),
            i1_offset: u(i1.offset),
            flow_offset: u(flow.offset),
            out_offset: u(output.offset),
            _pad0: 0,
        };
        self.record(
            Shader::FlowSearch,
            label,
            &params,
            &[&i0.tensor.buffer, &i1.tensor.buffer, &flow.tensor.buffer, &output.tensor.buffer],
            self.kernels.cover(Shader::FlowSearch, [grid_w, grid_h, 1]),
        )
    }
}

/// The Rust side of every `Params` uniform of this file's shaders, for the contract test
/// against naga's reflection of the WGSL structs.
pub(crate) fn params_layouts() -> Vec<(Shader, super::registry::ParamsLayout)> {
    vec![
        (
            Shader::PyramidDown,
            params_layout!(PyramidParams {
                in_offset,
                channels,
                in_height,
                in_width,
                out_offset,
                out_height,
                out_width,
                _pad
            }),
        ),
        (Shader::ImageGradient, params_layout!(GradientParams { in_offset, height, width, out_offset })),
        (
            Shader::Tvl1Warp,
            params_layout!(WarpParams {
                height,
                width,
                i0_offset,
                i1_offset,
                grad_offset,
                flow_offset,
                out_offset,
                _pad
            }),
        ),
        (
            Shader::FlowSearch,
            params_layout!(SearchParams {
                height,
                width,
                grid_height,
                grid_width,
                stride,
                radius,
                patch_radius,
                i0_offset,
                i1_offset,
                flow_offset,
                out_offset,
                _pad0
            }),
        ),
        (Shader::Tvl1UpdateU, params_layout!(UpdateUParams { height, width, lambda_theta, theta })),
        (Shader::Tvl1UpdateP, params_layout!(UpdatePParams { height, width, tau_over_theta, _pad })),
        (
            Shader::MedianFilter,
            params_layout!(MedianParams { in_offset, channels, height, width, out_offset, radius, _pad }),
        ),
    ]
}
