//! The classical-flow shaders against their CPU twins on random inputs of awkward sizes.
//! Tolerance: |gpu - cpu| <= 1e-4 + 1e-4 |cpu| (intensities in 0..255).

mod common;

use common::{assert_close, engine, run, upload, Rng};
use deepavo::cpu::{self, Tensor};
use deepavo::gpu::GpuTensor;
use deepavo::layers::Shape3;

const SIZES: [(usize, usize); 4] = [(1, 1), (13, 7), (37, 61), (96, 320)];

#[test]
fn pyramid_down_matches_cpu() {
    let e = engine();
    let mut rng = Rng::new(21);
    for (c, (h, w)) in [(1, SIZES[1]), (1, SIZES[2]), (3, SIZES[3]), (2, (5, 2)), (1, SIZES[0])] {
        let x = rng.tensor(Shape3::new(c, h, w), 0.0, 255.0);
        let want = cpu::pyramid_down(&x);
        let out = GpuTensor::zeros(&e.ctx, &[want.shape.len()], "o").unwrap();
        let (d, shape) = e.ops().pyramid_down("pyr", upload(&x).view(), x.shape, out.view()).unwrap();
        assert_eq!(shape, want.shape);
        run(d);
        assert_close(&format!("pyramid_down {c}x{h}x{w}"), &out.download(&e.ctx).unwrap(), &want.data, 1e-4, 1e-4);
    }
}

#[test]
fn image_gradient_matches_cpu() {
    let e = engine();
    let mut rng = Rng::new(22);
    for (h, w) in SIZES {
        let x = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let want = cpu::image_gradient(&x).unwrap();
        let out = GpuTensor::zeros(&e.ctx, &[2, h, w], "o").unwrap();
        run(e.ops().image_gradient("grad", upload(&x).view(), h, w, out.view()).unwrap());
        assert_close(&format!("image_gradient {h}x{w}"), &out.download(&e.ctx).unwrap(), &want.data, 1e-4, 1e-4);
    }
}

#[test]
fn tvl1_steps_match_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(23);
    for (h, w) in [(13, 7), (37, 61), (9, 30)] {
        let i0 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let i1 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let g1 = cpu::image_gradient(&i1).unwrap();
        // Flows up to 4 px: some samples leave the image.
        let mut flow = rng.tensor(Shape3::new(2, h, w), -4.0, 4.0);
        let mut dual = rng.tensor(Shape3::new(4, h, w), -0.5, 0.5);
        let state = cpu::tvl1_warp(&i0, &i1, &g1, &flow).unwrap();
        let outside = (0..h * w).filter(|&i| state.data[3 * h * w + i] == 0.0).count();
        assert!(outside > 0, "the case should push samples outside the image");

        let (gi0, gi1, gg1, gflow, gdual) = (upload(&i0), upload(&i1), upload(&g1), upload(&flow), upload(&dual));
        let gstate = GpuTensor::zeros(&e.ctx, &[4, h, w], "state").unwrap();
        run(ops.tvl1_warp("warp", h, w, gi0.view(), gi1.view(), gg1.view(), gflow.view(), gstate.view()).unwrap());
        let got_state = gstate.download(&e.ctx).unwrap();
        assert_close(&format!("tvl1_warp {h}x{w}"), &got_state, &state.data, 1e-3, 1e-4);

        // Primal and dual steps from identical (GPU-computed) state.
        let state = Tensor::from_vec(state.shape, got_state);
        cpu::tvl1_update_u(&state, &dual, &mut flow, 0.15, 0.3);
        run(ops.tvl1_update_u("u", h, w, gstate.view(), gdual.view(), gflow.view(), 0.15, 0.3).unwrap());
        assert_close(&format!("tvl1_update_u {h}x{w}"), &gflow.download(&e.ctx).unwrap(), &flow.data, 1e-4, 1e-4);
        let flow = Tensor::from_vec(flow.shape, gflow.download(&e.ctx).unwrap());
        cpu::tvl1_update_p(&flow, &mut dual, 0.25, 0.3);
        run(ops.tvl1_update_p("p", h, w, gflow.view(), gdual.view(), 0.25, 0.3).unwrap());
        assert_close(&format!("tvl1_update_p {h}x{w}"), &gdual.download(&e.ctx).unwrap(), &dual.data, 1e-5, 1e-4);
    }
}

#[test]
fn median_filter_matches_cpu() {
    let e = engine();
    let mut rng = Rng::new(24);
    for (r, (h, w)) in [(2, SIZES[2]), (1, SIZES[1]), (2, (3, 2)), (0, (4, 5))] {
        let x = rng.tensor(Shape3::new(2, h, w), -5.0, 5.0);
        let want = cpu::median_filter(&x, r).unwrap();
        let out = GpuTensor::zeros(&e.ctx, &[2, h, w], "o").unwrap();
        run(e.ops().median_filter("median", upload(&x).view(), x.shape, r, out.view()).unwrap());
        assert_close(&format!("median r{r} {h}x{w}"), &out.download(&e.ctx).unwrap(), &want.data, 0.0, 0.0);
    }
}

/// A smooth random texture (sum of random sinusoids) rendered moved by (tu, tv):
/// image(x) = texture(x - t).
fn moved_texture(seed: u64, h: usize, w: usize, tu: f32, tv: f32) -> Tensor {
    let mut rng = Rng::new(seed);
    let waves: Vec<[f32; 4]> = (0..6)
        .map(|_| [rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(0.0, 6.3), rng.uniform(10.0, 30.0)])
        .collect();
    let mut t = Tensor::zeros(Shape3::new(1, h, w));
    for y in 0..h {
        for x in 0..w {
            let (sx, sy) = (x as f32 - tu, y as f32 - tv);
            *t.at_mut(0, y, x) =
                128.0 + waves.iter().map(|[fx, fy, ph, a]| a * (fx * sx + fy * sy + ph).sin()).sum::<f32>();
        }
    }
    t
}

#[test]
fn flow_search_matches_cpu() {
    // The search is an argmin: the GPU must pick the same offset. Costs are summed in the
    // same order on both sides; a pixel whose two best costs agree to the last bits could
    // still flip, so up to 0.5 % of pixels may differ, and only by whole offsets.
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(25);
    let cases = [(1, 4, 2, (37, 61)), (1, 1, 1, (13, 7)), (1, 6, 2, (9, 30)), (1, 3, 1, (48, 40))];
    // Stride 2 (the flow on the grid of every second pixel) on odd and even sizes.
    let strided = [(2, 3, 1, (47, 77)), (2, 5, 2, (13, 8)), (2, 2, 1, (3, 9))];
    for (stride, radius, patch, (h, w)) in cases.into_iter().chain(strided) {
        let i0 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let i1 = rng.tensor(Shape3::new(1, h, w), 0.0, 255.0);
        let (gh, gw) = (h.div_ceil(stride), w.div_ceil(stride));
        let flow = rng.tensor(Shape3::new(2, gh, gw), -4.0, 4.0);
        let want = cpu::flow_search(&i0, &i1, &flow, stride, radius, patch).unwrap();
        let out = GpuTensor::zeros(&e.ctx, &[2, gh, gw], "o").unwrap();
        let (gi0, gi1, gflow) = (upload(&i0), upload(&i1), upload(&flow));
        let (a, b, f, o) = (gi0.view(), gi1.view(), gflow.view(), out.view());
        run(ops.flow_search("search", h, w, a, b, f, stride, radius, patch, o).unwrap());
        let got = out.download(&e.ctx).unwrap();
        let n = gh * gw;
        let case = format!("stride {stride}, r{radius} p{patch}, {h}x{w} image ({gh}x{gw} grid)");
        let mut differing = 0;
        for i in 0..n {
            let (du, dv) = (got[i] - want.data[i], got[n + i] - want.data[n + i]);
            if du.abs() > 1e-4 || dv.abs() > 1e-4 {
                differing += 1;
                assert!(
                    // An offset on the grid is a whole image offset divided by the stride.
                    [du, dv].iter().all(|d| (d * stride as f32 - (d * stride as f32).round()).abs() < 1e-4),
                    "{case}: pixel {i} differs by ({du}, {dv}), not a whole offset"
                );
            }
        }
        assert!(differing * 200 <= n, "{case}: {differing} of {n} pixels chose another offset than the CPU");
        let moved = (0..2 * n).filter(|&i| (want.data[i] - flow.data[i]).abs() > 0.25).count();
        assert!(moved > 0, "{case}: the case should move some pixels");
    }
}

#[test]
fn flow_search_finds_a_shift_within_its_radius() {
    // Frame 2 is frame 1 moved by (4.5, -3) px; starting from u = (1.5, 0) the search must
    // add exactly (3, -3) wherever the patches stay inside both images, and keep the flow
    // where it is already right.
    let (h, w) = (40, 52);
    let (tu, tv) = (4.5f32, -3.0f32);
    let i0 = moved_texture(26, h, w, 0.0, 0.0);
    let i1 = moved_texture(26, h, w, tu, tv);
    let mut start = Tensor::zeros(Shape3::new(2, h, w));
    for i in 0..h * w {
        start.data[i] = 1.5;
    }
    let found = cpu::flow_search(&i0, &i1, &start, 1, 4, 2).unwrap();
    let exact = cpu::flow_search(&i0, &i1, &found, 1, 4, 2).unwrap();
    for y in 8..h - 8 {
        for x in 6..w - 12 {
            assert_eq!((found.at(0, y, x), found.at(1, y, x)), (tu, tv), "pixel ({x}, {y})");
            assert_eq!((exact.at(0, y, x), exact.at(1, y, x)), (tu, tv), "pixel ({x}, {y}) moved off the match");
        }
    }
}
