//! The classical flow on the GPU: per-frame pyramids in two slots used in turn, and two
//! pre-recorded pair schedules (one per slot parity), so a frame is one frame schedule
//! plus one pair schedule in the caller's encoder and nothing is created per frame.

use super::ClassicalConfig;
use crate::error::Result;
use crate::flow::pyramid::GpuPyramids;
use crate::flow::GpuFlowStage;
use crate::gpu::{Engine, GpuTensor, Schedule};
use crate::layers::Shape3;

/// TV-L1 on the GPU (`GpuFlowStage` with this method's schedules).
pub type ClassicalFlowGpu = GpuFlowStage<ClassicalConfig>;

impl GpuFlowStage<ClassicalConfig> {
    /// A flow stage for `width` x `height` frames with `channels` (1 grey or 3 RGB) bytes per pixel.
    pub fn new(
        engine: &Engine,
        config: &ClassicalConfig,
        width: usize,
        height: usize,
        channels: usize,
    ) -> Result<Self> {
        let ctx = &engine.ctx;
        let ops = engine.ops();
        let sizes = config.level_sizes(height, width)?;
        // Gradients only where the solver runs (levels below finest_level are never read).
        let pyramids =
            GpuPyramids::new(engine, "classical", &sizes, (width, height, channels), |l| l >= config.finest_level)?;
        let slots = &pyramids.slots;

        // Solver buffers, shared by both parities (frames run one after another).
        let output = GpuTensor::zeros(ctx, &[2, height, width], "classical.flow")?;
        struct LevelBuffers {
            flow: [GpuTensor; 2],
            dual: GpuTensor,
            state: GpuTensor,
        }
        let mut buffers = Vec::new();
        for (l, &(h, w)) in sizes.iter().enumerate() {
            buffers.push(LevelBuffers {
                flow: [
                    GpuTensor::zeros(ctx, &[2, h, w], &format!("classical.l{l}.flow_a"))?,
                    GpuTensor::zeros(ctx, &[2, h, w], &format!("classical.l{l}.flow_b"))?,
                ],
                dual: GpuTensor::zeros(ctx, &[4, h, w], &format!("classical.l{l}.dual"))?,
                state: GpuTensor::zeros(ctx, &[4, h, w], &format!("classical.l{l}.state"))?,
            });
        }
        let coarsest = sizes.len() - 1;
        let mut pair_schedules = [Schedule::new(), Schedule::new()];
        for (cur, sched) in pair_schedules.iter_mut().enumerate() {
            let (f0, f1) = (&slots[1 - cur], &slots[cur]);
            sched.clear_each_run(&buffers[coarsest].flow[0]);
            // Which flow buffer of the current level holds the latest flow.
            let mut latest: Option<(usize, usize)> = None; // (level, buffer index)
            for l in (config.finest_level..=coarsest).rev() {
                let (h, w) = sizes[l];
                let b = &buffers[l];
                sched.clear_each_run(&b.dual);
                let mut current = 0;
                if let Some((cl, ci)) = latest {
                    let (ch, cw) = sizes[cl];
                    let scale = [w as f32 / cw as f32, h as f32 / ch as f32];
                    let (d, _) = ops.resize_bilinear(
                        &format!("classical.l{l}.upsample"),
                        buffers[cl].flow[ci].view(),
                        Shape3::new(2, ch, cw),
                        h,
                        w,
                        scale,
                        b.flow[0].view(),
                    )?;
                    sched.push(d);
                }
                if config.searches_level(l) {
                    sched.push(ops.flow_search(
                        &format!("classical.l{l}.search"),
                        h,
                        w,
                        f0.levels[l].view(),
                        f1.levels[l].view(),
                        b.flow[current].view(),
                        1,
                        config.search_radius,
                        config.search_patch,
                        b.flow[1 - current].view(),
                    )?);
                    current = 1 - current;
                    if config.median_radius > 0 {
                        sched.push(ops.median_filter(
                            &format!("classical.l{l}.search.median"),
                            b.flow[current].view(),
                            Shape3::new(2, h, w),
                            config.median_radius,
                            b.flow[1 - current].view(),
                        )?);
                        current = 1 - current;
                    }
                }
                for k in 0..config.warps {
                    let flow = &b.flow[current];
                    sched.push(ops.tvl1_warp(
                        &format!("classical.l{l}.w{k}.warp"),
                        h,
                        w,
                        f0.levels[l].view(),
                        f1.levels[l].view(),
                        f1.gradients[l].view(),
                        flow.view(),
                        b.state.view(),
                    )?);
                    for i in 0..config.iterations {
                        sched.push(ops.tvl1_update_u(
                            &format!("classical.l{l}.w{k}.i{i}.primal"),
                            h,
                            w,
                            b.state.view(),
                            b.dual.view(),
                            flow.view(),
                            config.lambda,
                            config.theta,
                        )?);
                        sched.push(ops.tvl1_update_p(
                            &format!("classical.l{l}.w{k}.i{i}.dual"),
                            h,
                            w,
                            flow.view(),
                            b.dual.view(),
                            config.tau,
                            config.theta,
                        )?);
                    }
                    if config.median_radius > 0 {
                        let last = l == config.finest_level && k + 1 == config.warps && config.finest_level == 0;
                        let target = if last { &output } else { &b.flow[1 - current] };
                        sched.push(ops.median_filter(
                            &format!("classical.l{l}.w{k}.median"),
                            flow.view(),
                            Shape3::new(2, h, w),
                            config.median_radius,
                            target.view(),
                        )?);
                        current = 1 - current;
                    }
                }
                latest = Some((l, current));
            }
            // Bring the result to the output buffer at full resolution.
            let (l, i) = latest.expect("at least one level");
            let finished_in_output = config.median_radius > 0 && config.finest_level == 0;
            if !finished_in_output {
                let (h, w) = sizes[l];
                let scale = [width as f32 / w as f32, height as f32 / h as f32];
                let (d, _) = ops.resize_bilinear(
                    "classical.output",
                    buffers[l].flow[i].view(),
                    Shape3::new(2, h, w),
                    height,
                    width,
                    scale,
                    output.view(),
                )?;
                sched.push(d);
            }
        }
        Ok(GpuFlowStage::from_parts(config.clone(), pyramids, pair_schedules, output))
    }
}
