//! The dense-inverse-search shaders against their CPU twins (`cpu::dis_ops`) on inputs of
//! awkward sizes, the whole GPU stage against the CPU flow, and the algorithm on a shift
//! it must recover. Images are smooth random textures (0..255): on white noise a
//! Gauss-Newton step is chaotic, and the last-bit differences the shader compiler may make
//! (contractions, division) would pick other vectors.

mod common;

use common::{assert_close, engine, run, upload, Rng};
use deepavo::cpu::{self, LucasKanadeStep, PatchGrid, PatchInit, RefineSweeps, RefineWeights, Tensor};
use deepavo::flow::dis::{DisConfig, DisFlowGpu};
use deepavo::flow::{flow_pair, FlowConfig, FlowStage};
use deepavo::gpu::{GpuPatchInit, GpuTensor};
use deepavo::layers::Shape3;

/// A smooth random texture: noise blurred by three pyramid-style binomial passes at full
/// resolution, scaled to 0..255.
fn texture(rng: &mut Rng, h: usize, w: usize) -> Tensor {
    let mut t = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
    for _ in 0..3 {
        let mut next = t.clone();
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                let mut n = 0.0;
                for (dy, dx) in [(0i64, 0i64), (-1, 0), (1, 0), (0, -1), (0, 1)] {
                    let (yy, xx) = (y as i64 + dy, x as i64 + dx);
                    if yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w {
                        s += t.at(0, yy as usize, xx as usize);
                        n += 1.0;
                    }
                }
                *next.at_mut(0, y, x) = s / n;
            }
        }
        t = next;
    }
    let (lo, hi) = t.data.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    for v in &mut t.data {
        *v = (*v - lo) / (hi - lo).max(1e-6) * 255.0;
    }
    t
}

/// The texture moved by (dx, dy) pixels (bilinear, edges clamped): I1(x) = I0(x - d).
fn shifted(t: &Tensor, dx: f32, dy: f32) -> Tensor {
    let Shape3 { h, w, .. } = t.shape;
    let mut out = t.clone();
    for y in 0..h {
        for x in 0..w {
            let sx = (x as f32 - dx).clamp(0.0, (w - 1) as f32);
            let sy = (y as f32 - dy).clamp(0.0, (h - 1) as f32);
            let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (ax, ay) = (sx - x0 as f32, sy - y0 as f32);
            *out.at_mut(0, y, x) = (1.0 - ay) * ((1.0 - ax) * t.at(0, y0, x0) + ax * t.at(0, y0, x1))
                + ay * ((1.0 - ax) * t.at(0, y1, x0) + ax * t.at(0, y1, x1));
        }
    }
    out
}

/// A smooth random flow field of up to `reach` px.
fn smooth_flow(rng: &mut Rng, h: usize, w: usize, reach: f32) -> Tensor {
    let (a, b, c) = (rng.uniform(-reach, reach), rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
    let (d, e) = (rng.uniform(-reach, reach), rng.uniform(-1.0, 1.0));
    let mut f = Tensor::zeros(Shape3::new(2, h, w));
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 / w as f32, y as f32 / h as f32);
            *f.at_mut(0, y, x) = a + reach * 0.3 * (b * (6.0 * fx).sin() + c * (5.0 * fy).cos());
            *f.at_mut(1, y, x) = d + reach * 0.3 * e * (4.0 * (fx + fy)).sin();
        }
    }
    f
}

#[test]
fn patch_grid_covers_every_pixel_with_patches_that_contain_it() {
    for (n, size, stride) in [(8usize, 8usize, 3usize), (20, 8, 3), (21, 8, 3), (37, 6, 4), (100, 12, 12), (9, 4, 1)] {
        let grid = PatchGrid::new(n, n, size, stride).unwrap();
        assert!(
            grid.origin(grid.nx - 1, n) + size == n,
            "the last patch is flush with the side ({n}, {size}, {stride})"
        );
        for p in 0..n {
            let (lo, hi, extra) = grid.covering(p, grid.nx, n);
            let listed: Vec<usize> = (lo..=hi).chain(extra.then_some(grid.nx - 1)).collect();
            let truth: Vec<usize> =
                (0..grid.nx).filter(|&i| grid.origin(i, n) <= p && p < grid.origin(i, n) + size).collect();
            assert_eq!(listed, truth, "pixel {p} of {n}, patches of {size} at stride {stride}");
        }
    }
    assert!(PatchGrid::new(7, 20, 8, 3).is_err(), "a level smaller than a patch");
    assert!(PatchGrid::new(20, 20, 8, 9).is_err(), "a stride above the patch size");
}

#[test]
fn flow_upsample_matches_cpu() {
    let e = engine();
    let mut rng = Rng::new(41);
    for ((h, w), (oh, ow), factor) in
        [((1, 1), (2, 1), 2.0), ((7, 13), (13, 25), 2.0), ((12, 39), (47, 154), 4.0), ((5, 6), (5, 6), 1.0)]
    {
        let x = rng.tensor(Shape3::new(2, h, w), -20.0, 20.0);
        let want = cpu::flow_upsample(&x, oh, ow, factor).unwrap();
        let out = GpuTensor::zeros(&e.ctx, &[2, oh, ow], "o").unwrap();
        run(e.ops().flow_upsample("up", upload(&x).view(), (h, w), (oh, ow), factor, out.view()).unwrap());
        assert_close(
            &format!("flow_upsample {h}x{w} -> {oh}x{ow}"),
            &out.download(&e.ctx).unwrap(),
            &want.data,
            1e-5,
            1e-5,
        );
    }
    // Factor 1 onto the same size is an exact copy (the stage's level-0 output).
    let x = rng.tensor(Shape3::new(2, 9, 11), -5.0, 5.0);
    assert_eq!(cpu::flow_upsample(&x, 9, 11, 1.0).unwrap(), x);
}

#[test]
fn dis_densify_matches_cpu() {
    let e = engine();
    let mut rng = Rng::new(42);
    for ((h, w), size, stride) in [((8, 8), 8, 3), ((13, 29), 6, 4), ((47, 61), 8, 3), ((24, 77), 12, 5)] {
        let i0 = texture(&mut rng, h, w);
        let i1 = texture(&mut rng, h, w);
        let grid = PatchGrid::new(h, w, size, stride).unwrap();
        let vectors = smooth_flow(&mut rng, grid.ny, grid.nx, 6.0);
        let patches = cpu::dis_patch_state(&i0, &i1, &vectors, grid).unwrap();
        let want = cpu::dis_densify(&i0, &i1, &patches, grid).unwrap();
        let out = GpuTensor::zeros(&e.ctx, &[2, h, w], "o").unwrap();
        let (g0, g1, gp) = (upload(&i0), upload(&i1), upload(&patches));
        run(e.ops().dis_densify("densify", grid, g0.view(), g1.view(), gp.view(), out.view()).unwrap());
        assert_close(&format!("dis_densify {h}x{w}"), &out.download(&e.ctx).unwrap(), &want.data, 1e-4, 1e-4);
    }
}

#[test]
fn dis_refine_matches_cpu_for_every_sweep_count() {
    let e = engine();
    let mut rng = Rng::new(43);
    let weights = RefineWeights { delta: 5.0, gamma: 10.0, alpha: 10.0 };
    // Jacobi (relaxation 0) and red-black sweeps, odd and even counts, tiles cut by the sides.
    for ((h, w), count, relaxation) in [
        ((1, 1), 1, 0.0),
        ((5, 3), 2, 0.0),
        ((13, 29), 8, 0.0),
        ((37, 61), 5, 0.0),
        ((47, 154), 8, 0.0),
        ((20, 9), 3, 0.0),
        ((1, 1), 1, 1.8),
        ((13, 29), 8, 1.8),
        ((37, 61), 5, 1.5),
        ((47, 154), 8, 1.8),
        ((20, 9), 2, 1.0),
    ] {
        let sweeps = RefineSweeps { count, relaxation };
        let i0 = texture(&mut rng, h, w);
        let i1 = texture(&mut rng, h, w);
        let (g0, g1) = (cpu::image_gradient(&i0).unwrap(), cpu::image_gradient(&i1).unwrap());
        let flow = smooth_flow(&mut rng, h, w, 3.0);
        let want = cpu::dis_refine(&i0, &g0, &i1, &g1, &flow, weights, sweeps).unwrap();
        let out = GpuTensor::zeros(&e.ctx, &[2, h, w], "o").unwrap();
        let bufs = [upload(&i0), upload(&g0), upload(&i1), upload(&g1), upload(&flow)];
        run(e
            .ops()
            .dis_refine(
                "refine",
                (h, w),
                bufs[0].view(),
                bufs[1].view(),
                bufs[2].view(),
                bufs[3].view(),
                bufs[4].view(),
                weights,
                sweeps,
                out.view(),
            )
            .unwrap());
        assert_close(
            &format!("dis_refine {h}x{w}, {count} sweeps, relaxation {relaxation}"),
            &out.download(&e.ctx).unwrap(),
            &want.data,
            2e-3,
            1e-3,
        );
    }
}

#[test]
fn dis_lucas_kanade_matches_cpu() {
    let e = engine();
    let mut rng = Rng::new(47);
    // Read from a half-size flow (upsampled as it is read) and from a full-size one; every
    // radius; frames smaller than the two-pixel border, tiles cut by the sides, vectors
    // that take footprints out of frame 1.
    for ((h, w), factor, radius) in [
        ((3, 4), 1.0, 2),
        ((5, 5), 2.0, 0),
        ((13, 29), 2.0, 2),
        ((37, 61), 1.0, 3),
        ((47, 154), 2.0, 1),
        ((20, 9), 2.0, 3),
    ] {
        let step = LucasKanadeStep { radius, damping: 1000.0, gamma: 10.0 };
        let i0 = texture(&mut rng, h, w);
        let i1 = texture(&mut rng, h, w);
        let (fh, fw) = if factor == 2.0 { (h.div_ceil(2), w.div_ceil(2)) } else { (h, w) };
        let flow = smooth_flow(&mut rng, fh, fw, 3.0);
        let want = cpu::dis_lucas_kanade(&i0, &i1, &flow, factor, step).unwrap();
        let out = GpuTensor::zeros(&e.ctx, &[2, h, w], "o").unwrap();
        let bufs = [upload(&i0), upload(&i1), upload(&flow)];
        run(e
            .ops()
            .dis_lucas_kanade(
                "lucas_kanade",
                (h, w),
                bufs[0].view(),
                bufs[1].view(),
                (bufs[2].view(), (fh, fw)),
                factor,
                step,
                out.view(),
            )
            .unwrap());
        assert_close(
            &format!("dis_lucas_kanade {h}x{w}, factor {factor}, radius {radius}"),
            &out.download(&e.ctx).unwrap(),
            &want.data,
            1e-3,
            1e-4,
        );
    }
}

#[test]
fn the_lucas_kanade_step_finds_a_subpixel_shift_and_reads_as_the_upsampling_does() {
    let mut rng = Rng::new(48);
    let (h, w) = (56, 88);
    let i0 = texture(&mut rng, h, w);
    // A whole-pixel shift, which the bilinear warp reproduces exactly at the right vector.
    let i1 = shifted(&i0, 2.0, -1.0);
    let step = LucasKanadeStep { radius: 2, damping: 1.0, gamma: 10.0 };
    // From (1.7, -1.4), 0.5 px away: one step brings the interior within 0.1 px of the
    // shift (the pixels near the sides see the clamped edge of the shifted frame).
    let mut flow = Tensor::zeros(Shape3::new(2, h, w));
    flow.data[..h * w].fill(1.7);
    flow.data[h * w..].fill(-1.4);
    let stepped = cpu::dis_lucas_kanade(&i0, &i1, &flow, 1.0, step).unwrap();
    let (mut err, mut n) = (0.0f64, 0usize);
    for y in 8..h - 8 {
        for x in 8..w - 8 {
            let i = y * w + x;
            err += ((stepped.data[i] - 2.0).hypot(stepped.data[h * w + i] + 1.0)) as f64;
            n += 1;
        }
    }
    assert!(err / (n as f64) < 0.1, "interior EPE {} px after a step", err / n as f64);
    // One step moves no component by more than the limit.
    let once = cpu::dis_lucas_kanade(&i0, &i1, &flow, 1.0, step).unwrap();
    assert!(once.data.iter().zip(&flow.data).all(|(a, b)| (a - b).abs() <= LucasKanadeStep::LIMIT));
    // A half-size flow read by factor 2 steps exactly as its upsampling read by factor 1.
    let half = smooth_flow(&mut rng, h / 2, w / 2, 2.0);
    let up = cpu::flow_upsample(&half, h, w, 2.0).unwrap();
    let fused = cpu::dis_lucas_kanade(&i0, &i1, &half, 2.0, step).unwrap();
    assert!(fused.data == cpu::dis_lucas_kanade(&i0, &i1, &up, 1.0, step).unwrap().data);
    // Bad input names the op and what it expected.
    let err = cpu::dis_lucas_kanade(&i0, &i1, &half, 0.0, step).unwrap_err().to_string();
    assert!(err.contains("dis_lucas_kanade") && err.contains("factor"), "{err}");
    let wide = LucasKanadeStep { radius: LucasKanadeStep::MAX_RADIUS + 1, ..step };
    let err = cpu::dis_lucas_kanade(&i0, &i1, &flow, 1.0, wide).unwrap_err().to_string();
    assert!(err.contains("radius 4 (at most 3)"), "{err}");
    let err = cpu::dis_lucas_kanade(&i0, &i0, &Tensor::zeros(Shape3::new(1, h, w)), 1.0, step).unwrap_err();
    assert!(err.to_string().contains("expected 2 x H x W"), "{err}");
}

#[test]
fn dis_patch_search_matches_cpu_and_finds_the_shift() {
    let e = engine();
    let mut rng = Rng::new(44);
    for ((h, w), size, stride, shift) in [
        ((8, 8), 8, 3, (1.0, -1.0)),
        ((29, 43), 6, 2, (1.0, 1.0)),
        ((47, 61), 8, 3, (-2.0, 1.0)),
        ((40, 50), 12, 4, (0.0, 2.0)),
    ] {
        let i0 = texture(&mut rng, h, w);
        let i1 = shifted(&i0, shift.0, shift.1);
        let g0 = cpu::image_gradient(&i0).unwrap();
        let grid = PatchGrid::new(h, w, size, stride).unwrap();
        // Start from a coarser flow near the shift (factor 2: read at half the coordinates).
        let (hc, wc) = (h.div_ceil(2), w.div_ceil(2));
        let mut coarse = Tensor::zeros(Shape3::new(2, hc, wc));
        for (i, v) in coarse.data.iter_mut().enumerate() {
            *v = if i < hc * wc { shift.0 / 2.0 - 0.3 } else { shift.1 / 2.0 + 0.2 };
        }
        let init = PatchInit { flow: Some(&coarse), factor: 2.0 };
        let want = cpu::dis_patch_search(&i0, &g0, &i1, init, grid, 25).unwrap();
        // The SSD plane is the SSD of the vector kept, bit for bit: what the propagation
        // compares against instead of evaluating it again.
        let n = grid.nx * grid.ny;
        let vectors = Tensor::from_vec(Shape3::new(2, grid.ny, grid.nx), want.data[..2 * n].to_vec());
        assert_eq!(cpu::dis_patch_state(&i0, &i1, &vectors, grid).unwrap(), want, "{h}x{w}: the SSD plane");
        let out = GpuTensor::zeros(&e.ctx, &[cpu::PATCH_STATE_PLANES, grid.ny, grid.nx], "o").unwrap();
        let (b0, bg, b1, bc) = (upload(&i0), upload(&g0), upload(&i1), upload(&coarse));
        let gpu_init = GpuPatchInit { flow: Some((bc.view(), hc, wc)), factor: 2.0 };
        run(e
            .ops()
            .dis_patch_search("patches", grid, b0.view(), bg.view(), b1.view(), gpu_init, 25, out.view())
            .unwrap());
        let got = out.download(&e.ctx).unwrap();
        assert_close(&format!("dis_patch_search {h}x{w} patch {size}/{stride}"), &got, &want.data, 2e-3, 1e-3);
        // Away from the sides (where the shifted image repeats its edge) the vectors are
        // the shift: on average to 0.1 px, each to 0.5 px.
        let (mut checked, mut sum) = (0, 0.0f32);
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                let (ox, oy) = (grid.origin(i, w), grid.origin(j, h));
                if ox < 4 || oy < 4 || ox + size + 4 > w || oy + size + 4 > h {
                    continue;
                }
                let (u, v) = (want.data[j * grid.nx + i], want.data[n + j * grid.nx + i]);
                let err = (u - shift.0).hypot(v - shift.1);
                assert!(err < 0.5, "patch ({i}, {j}): ({u}, {v}) for {shift:?}");
                sum += err;
                checked += 1;
            }
        }
        assert!(checked > 0 || h < 20, "no interior patch checked on {h}x{w}");
        assert!(checked == 0 || sum / (checked as f32) < 0.1, "{h}x{w}: mean error {} px", sum / checked as f32);
    }
    // No start flow: zero.
    let i0 = texture(&mut rng, 16, 16);
    let g0 = cpu::image_gradient(&i0).unwrap();
    let grid = PatchGrid::new(16, 16, 8, 4).unwrap();
    let none = PatchInit { flow: None, factor: 1.0 };
    let same = cpu::dis_patch_search(&i0, &g0, &i0, none, grid, 5).unwrap();
    assert!(same.data.iter().all(|v| v.abs() < 1e-3), "identical frames give zero vectors: {:?}", same.data);
}

#[test]
fn dis_propagate_matches_cpu() {
    let e = engine();
    let mut rng = Rng::new(48);
    // Rows of one patch and of many, grids whose last patch is pulled flush with the
    // side, every margin kind; vectors that take patches out of the frame.
    for ((h, w), size, stride, margin) in [
        ((8, 8), 8, 3, 0.8),
        ((13, 29), 6, 4, 1.0),
        ((29, 43), 4, 2, 0.5),
        ((47, 154), 8, 3, 0.8),
        ((40, 50), 12, 5, 0.9),
    ] {
        let i0 = texture(&mut rng, h, w);
        let i1 = shifted(&i0, 1.5, -0.75);
        let grid = PatchGrid::new(h, w, size, stride).unwrap();
        // Half the vectors near the shift, half anywhere within 4 px.
        let mut vectors = smooth_flow(&mut rng, grid.ny, grid.nx, 4.0);
        let n = grid.nx * grid.ny;
        for i in (0..n).filter(|i| i % 2 == 0) {
            vectors.data[i] = 1.5 + rng.uniform(-0.2, 0.2);
            vectors.data[n + i] = -0.75 + rng.uniform(-0.2, 0.2);
        }
        let patches = cpu::dis_patch_state(&i0, &i1, &vectors, grid).unwrap();
        let want = cpu::dis_propagate(&i0, &i1, &patches, grid, margin).unwrap();
        assert!(want != patches || n == 1, "{h}x{w}: some vector moves");
        let (b0, b1, bp) = (upload(&i0), upload(&i1), upload(&patches));
        run(e.ops().dis_propagate("propagate", grid, b0.view(), b1.view(), margin, bp.view()).unwrap());
        let label = format!("dis_propagate {h}x{w} patch {size}/{stride}, margin {margin}");
        assert_close(&label, &bp.download(&e.ctx).unwrap(), &want.data, 1e-6, 1e-6);
    }
}

#[test]
fn propagation_carries_a_vector_along_its_row_and_keeps_better_ones() {
    let mut rng = Rng::new(49);
    let (h, w, shift) = (40, 64, (2.0f32, -1.0f32));
    let i0 = texture(&mut rng, h, w);
    let i1 = shifted(&i0, shift.0, shift.1);
    let grid = PatchGrid::new(h, w, 8, 3).unwrap();
    let n = grid.nx * grid.ny;
    // Only the middle patch of each row has the shift; the rest start at zero.
    let mid = grid.nx / 2;
    let mut vectors = Tensor::zeros(Shape3::new(2, grid.ny, grid.nx));
    for py in 0..grid.ny {
        vectors.data[py * grid.nx + mid] = shift.0;
        vectors.data[n + py * grid.nx + mid] = shift.1;
    }
    let patches = cpu::dis_patch_state(&i0, &i1, &vectors, grid).unwrap();
    // The SSD plane that comes out is that of the vectors that come out.
    let state_of = |out: &Tensor| {
        let vectors = Tensor::from_vec(Shape3::new(2, grid.ny, grid.nx), out.data[..2 * n].to_vec());
        cpu::dis_patch_state(&i0, &i1, &vectors, grid).unwrap()
    };
    for margin in [1.0, 0.8] {
        let out = cpu::dis_propagate(&i0, &i1, &patches, grid, margin).unwrap();
        assert_eq!(state_of(&out), out, "margin {margin}: the SSD plane");
        // Both ways along the row, away from the sides (where the shifted image repeats its
        // edge): every patch there takes the shift.
        for py in 0..grid.ny {
            for px in 0..grid.nx {
                let (ox, oy) = (grid.origin(px, w), grid.origin(py, h));
                if ox < 3 || oy < 3 || ox + 8 + 3 > w || oy + 8 + 3 > h {
                    continue;
                }
                let i = py * grid.nx + px;
                assert_eq!((out.data[i], out.data[n + i]), shift, "patch ({px}, {py}), margin {margin}");
            }
        }
    }
    // A patch whose own vector fits better keeps it: with the shift everywhere, a wrong
    // vector in the middle is not carried on, and is itself replaced.
    let mut right = Tensor::zeros(Shape3::new(2, grid.ny, grid.nx));
    right.data[..n].fill(shift.0);
    right.data[n..].fill(shift.1);
    let at = 2 * grid.nx + mid;
    right.data[at] = -3.0;
    right.data[n + at] = 2.0;
    let right = cpu::dis_patch_state(&i0, &i1, &right, grid).unwrap();
    let out = cpu::dis_propagate(&i0, &i1, &right, grid, 0.8).unwrap();
    assert!(out.data[..n].iter().all(|&u| u == shift.0), "u: {:?}", &out.data[..n]);
    assert!(out.data[n..2 * n].iter().all(|&v| v == shift.1), "v: {:?}", &out.data[n..2 * n]);
    assert_eq!(state_of(&out), out, "the SSD plane");
    // Bad input: the margin's range, the patch state's shape (the vectors alone are not
    // enough), the vectors' shape for the state.
    for margin in [0.0, -0.5, 1.5, f32::NAN] {
        let err = cpu::dis_propagate(&i0, &i1, &patches, grid, margin).unwrap_err().to_string();
        assert!(err.contains("dis_propagate") && err.contains("margin"), "{err}");
    }
    let err = cpu::dis_propagate(&i0, &i1, &Tensor::zeros(Shape3::new(2, 3, 3)), grid, 0.8).unwrap_err();
    assert!(err.to_string().contains("patches"), "{err}");
    let err = cpu::dis_propagate(&i0, &i1, &vectors, grid, 0.8).unwrap_err().to_string();
    assert!(err.contains("patches") && err.contains(&format!("3x{}x{}", grid.ny, grid.nx)), "{err}");
    let err = cpu::dis_patch_state(&i0, &i1, &patches, grid).unwrap_err().to_string();
    assert!(err.contains("dis_patch_state") && err.contains("vectors"), "{err}");
}

/// The whole stage (pyramids, search, patches, densification, refinement, upsampling)
/// against the CPU flow on a textured pair moved by a smooth field; both recover it.
#[test]
fn dis_stage_matches_the_cpu_flow() {
    let e = engine();
    let mut rng = Rng::new(45);
    for (h, w) in [(48, 64), (61, 93)] {
        let i0 = texture(&mut rng, h, w);
        let i1 = shifted(&i0, 2.5, -1.25);
        let to_u8 = |t: &Tensor| t.data.iter().map(|v| v.round().clamp(0.0, 255.0) as u8).collect::<Vec<u8>>();
        let (a, b) = (to_u8(&i0), to_u8(&i1));
        let base = DisConfig { min_size: 8, ..DisConfig::default() };
        // The default, and the variants that take other paths through the stage: solved at
        // full resolution (the level-0 copy), refined or stepped (Lucas-Kanade: upsampling
        // as it reads, and after a refinement) at full resolution, no search, no
        // refinement, odd refinement counts, the search on the coarsest level, one grid and
        // one refinement count on every level, the plain last upsampling (no Lucas-Kanade
        // step), the finest search on every pixel (stride 1) and strided on the coarsest
        // level (from zero: no coarser grid; median radius 1 halves to none).
        let variants = [
            base.clone(),
            DisConfig { search_coarsest: true, coarse_patch_stride: 0, coarse_refine_iterations: 1, ..base.clone() },
            DisConfig { finest_level: 0, ..base.clone() },
            DisConfig { full_refine_iterations: 2, lk_steps: 0, ..base.clone() },
            DisConfig { full_refine_iterations: 1, refine_iterations: 1, ..base.clone() },
            DisConfig { propagation_levels: 0, ..base.clone() },
            DisConfig { propagation_levels: 3, propagation_margin: 1.0, ..base.clone() },
            DisConfig { lk_steps: 0, ..base.clone() },
            DisConfig { lk_steps: 2, lk_radius: 3, ..base.clone() },
            DisConfig { full_refine_iterations: 1, lk_steps: 1, ..base.clone() },
            DisConfig { search_radius: 0, refine_iterations: 0, ..base.clone() },
            DisConfig { fine_search_radius: 2, search_min_level: 1, ..base.clone() },
            DisConfig { median_radius: 0, patch_size: 6, patch_stride: 2, refine_sweeps: 3, ..base.clone() },
            DisConfig { fine_search_stride: 1, ..base.clone() },
            DisConfig { max_levels: 3, search_coarsest: true, median_radius: 1, ..base.clone() },
        ];
        let mut cpu_flow = None;
        for (k, variant) in variants.into_iter().enumerate() {
            let config = FlowConfig::Dis(variant);
            let want = flow_pair(None, &config, &a, &b, (w, h), 1).unwrap();
            let got = flow_pair(Some(e), &config, &a, &b, (w, h), 1).unwrap();
            let plane = h * w;
            let (mut sum, mut near) = (0.0f64, 0usize);
            for i in 0..plane {
                let d = (got.data[i] - want.data[i]).hypot(got.data[plane + i] - want.data[plane + i]);
                sum += d as f64;
                near += usize::from(d < 0.05);
            }
            let spec = config.to_spec();
            assert!(sum / (plane as f64) < 0.01, "{h}x{w} {spec}: mean |gpu - cpu| {} px", sum / plane as f64);
            assert!(near as f64 > 0.98 * plane as f64, "{h}x{w} {spec}: {near} of {plane} pixels within 0.05 px");
            if k == 0 {
                cpu_flow = Some(want);
            }
        }
        let cpu_flow = cpu_flow.unwrap();
        let plane = h * w;
        // Interior pixels recover the shift.
        let (mut err, mut n) = (0.0f64, 0usize);
        for y in 6..h - 6 {
            for x in 6..w - 6 {
                let i = y * w + x;
                err += ((cpu_flow.data[i] - 2.5).hypot(cpu_flow.data[plane + i] + 1.25)) as f64;
                n += 1;
            }
        }
        assert!(err / (n as f64) < 0.15, "{h}x{w}: interior EPE {} px", err / n as f64);
    }
}

#[test]
fn dis_stage_streams_pairs_and_rejects_bad_frames() {
    let e = engine();
    let config = DisConfig { min_size: 8, ..DisConfig::default() };
    let mut stage = DisFlowGpu::new(e, &config, 64, 48, 3).unwrap();
    let mut encoder = e.ctx.device.create_command_encoder(&Default::default());
    assert!(!stage.encode_frame(&e.ctx, &mut encoder, &vec![7u8; 64 * 48 * 3]).unwrap(), "the first frame has no pair");
    assert!(stage.encode_frame(&e.ctx, &mut encoder, &vec![9u8; 64 * 48 * 3]).unwrap(), "the second one has");
    let err = stage.encode_frame(&e.ctx, &mut encoder, &[0u8; 5]).unwrap_err().to_string();
    assert!(err.contains("frame of 5 bytes"), "{err}");
    assert!(DisFlowGpu::new(e, &DisConfig::default(), 7, 7, 1).is_err(), "an image smaller than a patch");
}

/// The default flow's dispatches per pair at the shipped model's size (the budget:
/// at most 40, the frame part included).
#[test]
fn default_flow_records_at_most_40_dispatches_per_pair_at_614x186() {
    let stage = DisFlowGpu::new(engine(), &DisConfig::default(), 614, 186, 3).unwrap();
    let (frame, pair) = stage.schedules();
    let total = frame.len() + pair.len();
    assert!(total <= 40, "{} frame + {} pair dispatches", frame.len(), pair.len());
    // The default's Lucas-Kanade step replaces the last upsampling (it upsamples as it
    // reads) and needs no full-resolution gradient: the same count without it.
    assert!(DisConfig::default().lk_steps > 0, "the default takes the step");
    let unstepped = DisConfig { lk_steps: 0, ..DisConfig::default() };
    let stage = DisFlowGpu::new(engine(), &unstepped, 614, 186, 3).unwrap();
    let (frame, pair) = stage.schedules();
    assert_eq!(frame.len() + pair.len(), total, "with lk_steps=0");
    // The strided finest search reads the coarser flow as it is: one upsampling fewer.
    let full_search = DisConfig { fine_search_stride: 1, ..DisConfig::default() };
    let stage = DisFlowGpu::new(engine(), &full_search, 614, 186, 3).unwrap();
    let (frame, pair) = stage.schedules();
    assert_eq!(frame.len() + pair.len(), total + 1, "with fine_search_stride=1");
}

/// What each solved level does, finest first: (starts with the search, patch stride,
/// linearisations of the refinement), the plan the CPU flow and the GPU schedule both read.
fn level_plan(c: &DisConfig, height: usize, width: usize) -> Vec<(bool, usize, usize)> {
    let sizes = c.level_sizes(height, width).unwrap();
    let n = sizes.len();
    (c.finest_level..n)
        .map(|l| {
            let (h, w) = sizes[l];
            (c.searches_level(l, n), c.patch_grid(l, h, w).unwrap().stride, c.refine_iterations_at(l))
        })
        .collect()
}

#[test]
fn the_default_searches_below_the_coarsest_level_and_works_the_coarse_levels_longer() {
    // At the shipped model's size: levels 1-4 solved, 2 and 3 searched, the coarse ones
    // on a denser grid with more linearisations.
    let plan = level_plan(&DisConfig::default(), 186, 614);
    assert_eq!(plan, [(false, 3, 2), (true, 2, 4), (true, 2, 4), (false, 2, 4)]);
    // The finest searched level (2) searches every second pixel of every second row,
    // with the median over the same extent in pixels; level 3 every pixel.
    let c = DisConfig::default();
    assert_eq!([c.search_stride_at(2), c.median_radius_at(2)], [2, c.median_radius / 2]);
    assert_eq!([c.search_stride_at(3), c.median_radius_at(3)], [1, c.median_radius]);
    // At KITTI's size one more level, also left to its patches.
    let plan = level_plan(&DisConfig::default(), 370, 1226);
    assert_eq!(plan, [(false, 3, 2), (true, 2, 4), (true, 2, 4), (true, 2, 4), (false, 2, 4)]);
    // A spec from before these keys: the search down from level 2 including the coarsest,
    // one grid and one refinement count everywhere.
    let FlowConfig::Dis(older) = FlowConfig::from_spec("dis").unwrap() else { unreachable!() };
    assert_eq!(level_plan(&older, 186, 614), [(false, 3, 2), (true, 3, 2), (true, 3, 2), (true, 3, 2)]);
}

#[test]
fn flow_specs_name_the_method_and_round_trip() {
    let dis = FlowConfig::default();
    assert!(matches!(dis, FlowConfig::Dis(_)), "the default flow is dense inverse search");
    assert_eq!(FlowConfig::from_spec(&dis.to_spec()).unwrap(), dis);
    let tvl1 = deepavo::flow::FlowSetting::Odometry.config();
    assert_eq!(FlowConfig::from_spec(&tvl1.to_spec()).unwrap(), tvl1);
    // Keys left out keep their defaults, except those a spec from before them did not have:
    // one search radius, stride, patch grid and refinement count on every level, the
    // search on the coarsest level too, Jacobi sweeps, no propagation, no Lucas-Kanade
    // step; unknown keys, bad values and ranges are named.
    let FlowConfig::Dis(default) = &dis else { unreachable!() };
    assert!(default.fine_search_radius > 0 && default.coarse_patch_stride > 0 && !default.search_coarsest);
    assert!(default.refine_relaxation > 0.0, "the default sweeps are red-black");
    assert_ne!(default.coarse_refine_iterations, default.refine_iterations);
    assert!(default.propagation_levels > 0, "the default propagates");
    assert!(default.fine_search_stride > 1, "the default's finest search is strided");
    let older = FlowConfig::Dis(DisConfig {
        fine_search_radius: 0,
        fine_search_stride: 1,
        coarse_patch_stride: 0,
        search_coarsest: true,
        coarse_refine_iterations: default.refine_iterations,
        refine_relaxation: 0.0,
        propagation_levels: 0,
        lk_steps: 0,
        ..default.clone()
    });
    assert_eq!(FlowConfig::from_spec("dis").unwrap(), older);
    let mut old_spec = dis.to_spec();
    for key in [
        "fine_search_radius",
        "fine_search_stride",
        "coarse_patch_stride",
        "search_coarsest",
        "coarse_refine_iterations",
        "refine_relaxation",
        "propagation_levels",
        "lk_steps",
    ] {
        let at = old_spec.find(&format!(" {key}=")).unwrap();
        let end = old_spec[at + 1..].find(' ').map_or(old_spec.len(), |e| at + 1 + e);
        old_spec.replace_range(at..end, "");
    }
    assert_eq!(FlowConfig::from_spec(&old_spec).unwrap(), older);
    let FlowConfig::Dis(refined) = FlowConfig::from_spec("dis refine_iterations=3").unwrap() else { unreachable!() };
    assert_eq!((refined.refine_iterations, refined.coarse_refine_iterations), (3, 3));
    let strided = FlowConfig::from_spec("dis patch_stride=4").unwrap();
    assert!(matches!(strided, FlowConfig::Dis(ref c) if c.patch_stride == 4 && c.patch_size == 8));
    for (spec, needle) in [
        ("dis colour=3", "unknown key 'colour'"),
        ("dis patch_size=7", "'patch_size' = 7: expected one of 4, 6, 8, 10, 12"),
        ("dis patch_stride=9", "'patch_stride' = 9: expected 1 to 8"),
        ("dis refine_sweeps=9", "'refine_sweeps' = 9: expected 1 to 8"),
        ("dis fine_search_radius=7", "'fine_search_radius' = 7: expected 0 to 6"),
        ("dis fine_search_stride=3", "'fine_search_stride' = 3: expected 1 to 2"),
        ("dis fine_search_stride=0", "'fine_search_stride' = 0: expected 1 to 2"),
        ("dis coarse_patch_stride=9", "'coarse_patch_stride' = 9: expected 0 to 8"),
        ("dis coarse_refine_iterations=51", "'coarse_refine_iterations' = 51: expected 0 to 50"),
        ("dis search_coarsest=2", "bad value '2' for 'search_coarsest' (expected 0 or 1)"),
        (
            "dis refine_relaxation=2",
            "'refine_relaxation' = 2: expected 0 (Jacobi sweeps) or a number between 0 and 2 (red-black sweeps)",
        ),
        ("dis refine_relaxation=-0.5", "'refine_relaxation' = -0.5"),
        ("dis alpha=-1", "'alpha' = -1"),
        ("dis propagation_margin=0", "'propagation_margin' = 0: expected a number above 0, at most 1"),
        ("dis propagation_margin=1.5", "'propagation_margin' = 1.5"),
        ("dis propagation_levels=17", "'propagation_levels' = 17: expected 0 to 16"),
        ("dis iterations=x", "bad value 'x' for 'iterations'"),
        ("farneback x=1", "starts with neither 'dis' nor 'classical'"),
    ] {
        let err = FlowConfig::from_spec(spec).unwrap_err().to_string();
        assert!(err.contains(needle), "{spec}: {err}");
    }
}

#[test]
fn the_cli_prints_the_flow_it_ran_and_bench_marks_the_default() {
    use std::process::Command;
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (common::sliding_frame(dir.path(), 0), common::sliding_frame(dir.path(), 1));
    let flow = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_deepavo"))
            .arg("flow")
            .arg(&a)
            .arg(&b)
            .arg("--out")
            .arg(dir.path().join("f.flo"))
            .args(["--backend", "cpu"])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = flow(&[]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("dis flow: default setting (dis patch_size=8"), "{text}");
    let out = flow(&["--set", "patch_stride=4"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("with overrides (dis patch_size=8 patch_stride=4"));
    let out = flow(&["--method", "tvl1"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("tvl1 flow: preset odometry (classical "));
    // --repeat times the warm flow and says so; the flow written is the same.
    let once = std::fs::read(dir.path().join("f.flo")).unwrap();
    let out = flow(&["--method", "tvl1", "--repeat", "3"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("on the CPU backend, median of 3 repeats)"));
    assert_eq!(std::fs::read(dir.path().join("f.flo")).unwrap(), once);
    for (extra, needle) in [
        (vec!["--method", "dis", "--preset", "accurate"], "--preset is a TV-L1 setting"),
        (vec!["--warps", "2"], "--warps is a TV-L1 parameter"),
        (vec!["--set", "patch_size"], "--set: flow setting 'patch_size': expected KEY=VALUE"),
        (vec!["--set", "stride=2"], "unknown key 'stride'"),
        (vec!["--repeat", "1001"], "--repeat"),
    ] {
        let out = flow(&extra);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(needle), "{extra:?}: {err}");
    }
    let bench = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args([
            "bench",
            "--backend",
            "cpu",
            "--only",
            "flow",
            "--size",
            "96x64",
            "--frames",
            "1",
            "--slow-frames",
            "1",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(bench.status.success(), "{}", String::from_utf8_lossy(&bench.stderr));
    let report: serde_json::Value = serde_json::from_slice(&bench.stdout).unwrap();
    let defaults: Vec<&str> = report["timings"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["default"] == serde_json::Value::Bool(true))
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    assert_eq!(defaults, ["dis flow (default)"], "{report}");
}

/// The default flow on a real pair, GPU against the CPU backend (which made the shipped
/// model's training data). The discrete search is an argmin, so a pixel whose two best
/// costs agree to the last bits may take another offset: the bounds are on the mean and on
/// the share of values off by more than 0.01 px.
#[test]
fn default_flow_on_the_gpu_matches_the_cpu_backend_on_a_real_pair() {
    let e = engine();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/middlebury/RubberWhale");
    let load = |name: &str| deepavo::io::image::load_rgb8(&dir.join(name)).unwrap();
    let (a, b) = (load("frame10.png"), load("frame11.png"));
    let config = FlowConfig::default();
    let want = flow_pair(None, &config, &a.data, &b.data, (a.width, a.height), 3).unwrap();
    let got = flow_pair(Some(e), &config, &a.data, &b.data, (a.width, a.height), 3).unwrap();
    let diffs: Vec<f32> = got.data.iter().zip(&want.data).map(|(g, c)| (g - c).abs()).collect();
    let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
    let off = diffs.iter().filter(|&&d| d > 0.01).count() as f32 / diffs.len() as f32;
    eprintln!("dis default, RubberWhale: mean |GPU - CPU| {mean} px, {off} of values > 0.01 px");
    assert!(mean <= 1e-3, "mean |GPU - CPU| = {mean} px (tolerance 1e-3 px)");
    assert!(off <= 0.02, "{:.3} % of flow values differ by > 0.01 px (tolerance 2 %)", 100.0 * off);
}
