//! The dense inverse search on the GPU: the pair schedules of a `GpuFlowStage` (one per slot
//! parity), so a frame is one frame schedule plus one pair schedule in the caller's encoder.

use super::DisConfig;
use crate::cpu::{PatchGrid, PATCH_STATE_PLANES};
use crate::error::{Error, Result};
use crate::flow::pyramid::GpuPyramids;
use crate::flow::GpuFlowStage;
use crate::gpu::{Engine, GpuPatchInit, GpuTensor, Schedule};
use crate::layers::Shape3;

/// One level's solver buffers: two dense flows used in turn and the patch state (vectors and their SSD).
struct LevelBuffers {
    dense: [GpuTensor; 2],
    patches: GpuTensor,
    grid: PatchGrid,
}

/// Dense inverse search on the GPU (`GpuFlowStage` with this method's schedules).
pub type DisFlowGpu = GpuFlowStage<DisConfig>;

impl GpuFlowStage<DisConfig> {
    /// A flow stage for `width` x `height` frames with `channels` (1 grey or 3 RGB) bytes per pixel.
    pub fn new(engine: &Engine, config: &DisConfig, width: usize, height: usize, channels: usize) -> Result<Self> {
        let ctx = &engine.ctx;
        let ops = engine.ops();
        let sizes = config.level_sizes(height, width)?;
        let n = sizes.len();
        let pyramids =
            GpuPyramids::new(engine, "dis", &sizes, (width, height, channels), |l| config.reads_gradient(l))?;
        let slots = &pyramids.slots;

        let output = GpuTensor::zeros(ctx, &[2, height, width], "dis.flow")?;
        // The full-resolution writes after the finest level: the upsampling (which the first
        // Lucas-Kanade step does as it reads, when nothing runs before it), the refinements
        // and the Lucas-Kanade steps, alternating between the output and a second buffer,
        // which exists only when there are two writes or more.
        let (refines, steps) = match config.finest_level {
            0 => (0, 0),
            _ => (config.full_refine_iterations, config.lk_steps),
        };
        let fused = refines == 0 && steps > 0;
        let writes = usize::from(!fused) + refines + steps;
        let full_scratch = if writes > 1 { [2, height, width] } else { [2, 1, 1] };
        let full_scratch = GpuTensor::zeros(ctx, &full_scratch, "dis.full_resolution")?;
        let mut buffers = Vec::new();
        for (l, &(h, w)) in sizes.iter().enumerate() {
            let solved = l >= config.finest_level;
            let grid = config.patch_grid(l, h, w)?;
            let dense_shape = if solved { [2, h, w] } else { [2, 1, 1] };
            let patch_shape = if solved { [PATCH_STATE_PLANES, grid.ny, grid.nx] } else { [PATCH_STATE_PLANES, 1, 1] };
            buffers.push(LevelBuffers {
                dense: [
                    GpuTensor::zeros(ctx, &dense_shape, &format!("dis.l{l}.dense_a"))?,
                    GpuTensor::zeros(ctx, &dense_shape, &format!("dis.l{l}.dense_b"))?,
                ],
                patches: GpuTensor::zeros(ctx, &patch_shape, &format!("dis.l{l}.patches"))?,
                grid,
            });
        }
        let weights = config.refine_weights();
        let mut pair_schedules = [Schedule::new(), Schedule::new()];
        for (cur, sched) in pair_schedules.iter_mut().enumerate() {
            let (f0, f1) = (&slots[1 - cur], &slots[cur]);
            // The latest dense flow: (level, buffer index).
            let mut latest: Option<(usize, usize)> = None;
            for l in (config.finest_level..n).rev() {
                let (h, w) = sizes[l];
                let b = &buffers[l];
                let (i0, i1) = (f0.levels[l].view(), f1.levels[l].view());
                let (g0, g1) = (f0.gradients[l].view(), f1.gradients[l].view());
                let init = if config.searches_level(l, n) {
                    // The search's start and grid: the coarser flow upsampled at stride 1;
                    // at stride 2 the coarser flow itself, on whose grid it searches.
                    let stride = config.search_stride_at(l);
                    let grid = (h.div_ceil(stride), w.div_ceil(stride));
                    let start = match latest {
                        None => {
                            sched.clear_each_run(&b.dense[0]);
                            b.dense[0].view()
                        }
                        Some((cl, ci)) if stride == 1 => {
                            sched.push(ops.flow_upsample(
                                &format!("dis.l{l}.upsample"),
                                buffers[cl].dense[ci].view(),
                                sizes[cl],
                                (h, w),
                                2.0,
                                b.dense[0].view(),
                            )?);
                            b.dense[0].view()
                        }
                        Some((cl, ci)) if sizes[cl] == grid => buffers[cl].dense[ci].view(),
                        Some((cl, _)) => {
                            return Err(Error::shape(format!(
                                "dis flow: level {cl} is {:?}, not the grid {grid:?} of the search on level {l}",
                                sizes[cl]
                            )))
                        }
                    };
                    sched.push(ops.flow_search(
                        &format!("dis.l{l}.search"),
                        h,
                        w,
                        i0,
                        i1,
                        start,
                        stride,
                        config.search_radius_at(l),
                        config.search_patch,
                        b.dense[1].view(),
                    )?);
                    let mut searched = 1;
                    if config.median_radius_at(l) > 0 {
                        sched.push(ops.median_filter(
                            &format!("dis.l{l}.search.median"),
                            b.dense[1].view(),
                            Shape3::new(2, grid.0, grid.1),
                            config.median_radius_at(l),
                            b.dense[0].view(),
                        )?);
                        searched = 0;
                    }
                    GpuPatchInit { flow: Some((b.dense[searched].view(), grid.0, grid.1)), factor: stride as f32 }
                } else {
                    match latest {
                        None => GpuPatchInit { flow: None, factor: 1.0 },
                        Some((cl, ci)) => {
                            let (ch, cw) = sizes[cl];
                            GpuPatchInit { flow: Some((buffers[cl].dense[ci].view(), ch, cw)), factor: 2.0 }
                        }
                    }
                };
                sched.push(ops.dis_patch_search(
                    &format!("dis.l{l}.patches"),
                    b.grid,
                    i0,
                    g0,
                    i1,
                    init,
                    config.iterations,
                    b.patches.view(),
                )?);
                if config.propagates_level(l) {
                    sched.push(ops.dis_propagate(
                        &format!("dis.l{l}.propagate"),
                        b.grid,
                        i0,
                        i1,
                        config.propagation_margin,
                        b.patches.view(),
                    )?);
                }
                // The densified flow goes to the buffer the refinement reads first.
                let mut current = 0;
                sched.push(ops.dis_densify(
                    &format!("dis.l{l}.densify"),
                    b.grid,
                    i0,
                    i1,
                    b.patches.view(),
                    b.dense[current].view(),
                )?);
                for k in 0..config.refine_iterations_at(l) {
                    sched.push(ops.dis_refine(
                        &format!("dis.l{l}.refine{k}"),
                        (h, w),
                        i0,
                        g0,
                        i1,
                        g1,
                        b.dense[current].view(),
                        weights,
                        config.refine_solver(),
                        b.dense[1 - current].view(),
                    )?);
                    current = 1 - current;
                }
                latest = Some((l, current));
            }
            let (l, i) = latest.expect("at least one level");
            let finest = buffers[l].dense[i].view();
            if config.finest_level == 0 {
                // The flow of level 0 is the result: copied to the output (factor 1 is exact).
                sched.push(ops.flow_upsample("dis.output", finest, sizes[0], sizes[0], 1.0, output.view())?);
            } else {
                // Upsampled, refined and stepped at full resolution; write k lands in
                // `targets[(writes - 1 - k) % 2]`, so the last one in `output`.
                let targets = [&output, &full_scratch];
                let target = |k: usize| targets[(writes - 1 - k) % 2].view();
                let mut factor = (1u32 << config.finest_level) as f32;
                let (mut written, mut from) = (0, (finest, sizes[l]));
                if !fused {
                    sched.push(ops.flow_upsample("dis.output", finest, sizes[l], sizes[0], factor, target(0))?);
                    (written, from, factor) = (1, (target(0), sizes[0]), 1.0);
                }
                for k in 0..refines {
                    sched.push(ops.dis_refine(
                        &format!("dis.l0.refine{k}"),
                        sizes[0],
                        f0.levels[0].view(),
                        f0.gradients[0].view(),
                        f1.levels[0].view(),
                        f1.gradients[0].view(),
                        from.0,
                        weights,
                        config.refine_solver(),
                        target(written),
                    )?);
                    (from, written) = ((target(written), sizes[0]), written + 1);
                }
                for k in 0..steps {
                    sched.push(ops.dis_lucas_kanade(
                        &format!("dis.l0.lucas_kanade{k}"),
                        sizes[0],
                        f0.levels[0].view(),
                        f1.levels[0].view(),
                        from,
                        factor,
                        config.lucas_kanade(),
                        target(written),
                    )?);
                    (from, written, factor) = ((target(written), sizes[0]), written + 1, 1.0);
                }
            }
        }
        Ok(GpuFlowStage::from_parts(config.clone(), pyramids, pair_schedules, output))
    }
}
