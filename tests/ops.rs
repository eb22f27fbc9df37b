//! Every GPU op against its CPU reference twin on random inputs of awkward sizes (odd,
//! not multiples of the 8x8 workgroup tile), with borders and padding, stride 2, dilation,
//! and channel-range reads and writes into larger buffers.
//!
//! Tolerance: |gpu - cpu| <= ATOL + RTOL |cpu| with the constants below (f32 sums in a
//! different order; exp() in the gates).

mod common;

use common::{assert_close, engine, Rng};
use deepavo::cpu::{self, ChannelGateWeights, PixelOrder, SpatialGateWeights, Tensor};

use deepavo::gpu::{
    ContextOptions, Engine, GpuCbam, GpuContext, GpuConv, GpuConvTranspose, GpuHead, GpuPixels, GpuTensor, Schedule,
    Shader,
};
use deepavo::layers::{quadrant_pool_layout, Activation, Conv2dSpec, ConvTranspose2dSpec, PoolSpec, Shape3};

const ATOL: f32 = 1e-5;
const RTOL: f32 = 1e-4;
const SENTINEL: f32 = -777.0;

fn run(d: deepavo::gpu::Dispatch) {
    run_on(&engine().ctx, d);
}

fn run_on(ctx: &GpuContext, d: deepavo::gpu::Dispatch) {
    let mut s = Schedule::new();
    s.push(d);
    s.run(ctx).expect("GPU run");
}

/// A [c_total, h, w] GPU tensor holding `t` at channel `c_off` and SENTINEL elsewhere.
fn embed(t: &Tensor, c_total: usize, c_off: usize) -> GpuTensor {
    embed_on(&engine().ctx, t, c_total, c_off)
}

fn embed_on(ctx: &GpuContext, t: &Tensor, c_total: usize, c_off: usize) -> GpuTensor {
    let mut data = vec![SENTINEL; c_total * t.shape.plane()];
    let p = t.shape.plane();
    data[c_off * p..(c_off + t.shape.c) * p].copy_from_slice(&t.data);
    GpuTensor::from_slice(ctx, &data, &[c_total, t.shape.h, t.shape.w], "test input").unwrap()
}

fn sentinel_tensor(c_total: usize, h: usize, w: usize) -> GpuTensor {
    sentinel_tensor_on(&engine().ctx, c_total, h, w)
}

fn sentinel_tensor_on(ctx: &GpuContext, c_total: usize, h: usize, w: usize) -> GpuTensor {
    GpuTensor::from_slice(ctx, &vec![SENTINEL; c_total * h * w], &[c_total, h, w], "test output").unwrap()
}

/// Checks the written channel range against `expected` and that nothing else changed.
fn check_channel_range(what: &str, out: &GpuTensor, c_off: usize, expected: &Tensor) {
    check_channel_range_on(&engine().ctx, what, out, c_off, expected);
}

fn check_channel_range_on(ctx: &GpuContext, what: &str, out: &GpuTensor, c_off: usize, expected: &Tensor) {
    let all = out.download(ctx).unwrap();
    let p = expected.shape.plane();
    let (lo, hi) = (c_off * p, (c_off + expected.shape.c) * p);
    assert_close(what, &all[lo..hi], &expected.data, ATOL, RTOL);
    let outside = all[..lo].iter().chain(&all[hi..]).filter(|&&v| v != SENTINEL).count();
    assert_eq!(outside, 0, "{what}: {outside} values outside the output channel range were overwritten");
}

/// With the default engine the convolutions run `conv2d.wgsl [SUBGROUP]` where the adapter
/// offers SUBGROUP with subgroups of at least 8 lanes (lavapipe's are 8); the second test
/// runs `conv2d.wgsl`, the path of adapters without them.
#[test]
fn conv2d_matches_cpu() {
    let e = engine();
    let offered = e.ctx.adapter.features().contains(wgpu::Features::SUBGROUP);
    let wide = e.ctx.features.subgroup_min_size as usize >= GpuConv::OUT_CHANNEL_BLOCK;
    let want = if offered && wide { Shader::Conv2dSubgroup } else { Shader::Conv2d };
    conv2d_matches_cpu_on(e, want);
}

#[test]
fn conv2d_matches_cpu_without_subgroups() {
    let e = Engine::with_options(ContextOptions { subgroup: false }).expect("an engine without subgroups");
    conv2d_matches_cpu_on(&e, Shader::Conv2d);
}

fn conv2d_matches_cpu_on(e: &Engine, shader: Shader) {
    let ops = e.ops();
    let ctx = &e.ctx;
    let mut rng = Rng::new(1);
    // (in_c, h, w, out_c, kernel, stride, pad, dilation, activation, in extra channels, out extra)
    let cases = [
        (2, 47, 154, 64, 9, 2, 4, 1, Activation::Relu, (0, 0), (0, 0)),
        (2, 23, 77, 64, 9, 2, 4, 1, Activation::Relu, (0, 0), (0, 0)),
        (5, 13, 11, 7, 3, 1, 1, 1, Activation::LeakyRelu(0.1), (3, 2), (2, 5)),
        (6, 17, 23, 5, 3, 1, 4, 4, Activation::None, (1, 0), (0, 3)),
        (3, 21, 19, 9, 3, 1, 16, 16, Activation::LeakyRelu(0.1), (0, 2), (4, 0)),
        (4, 9, 15, 3, 7, 2, 3, 1, Activation::Relu, (2, 2), (1, 1)),
        (64, 24, 77, 20, 3, 2, 1, 1, Activation::Relu, (0, 0), (0, 0)),
        (64, 5, 19, 20, 3, 2, 1, 1, Activation::Relu, (0, 0), (0, 0)),
        (17, 1, 1, 11, 3, 1, 1, 1, Activation::None, (0, 0), (0, 0)),
    ];
    for (n, &(ic, h, w, oc, k, s, p, d, act, (in_before, in_after), (out_before, out_after))) in
        cases.iter().enumerate()
    {
        let spec = Conv2dSpec::new(k, s, p, d, act);
        let x = rng.tensor(Shape3::new(ic, h, w), -1.0, 1.0);
        let wts = rng.conv(oc, ic, k, 1.0);
        let want = cpu::conv2d(&x, &wts, &spec).unwrap();
        let input = embed_on(ctx, &x, in_before + ic + in_after, in_before);
        let out = sentinel_tensor_on(ctx, out_before + oc + out_after, want.shape.h, want.shape.w);
        let gw = GpuConv::upload(ctx, &wts, "conv").unwrap();
        let (dispatch, shape) = ops
            .conv2d(
                "conv",
                &spec,
                &gw,
                input.channels(in_before, ic).unwrap(),
                x.shape,
                out.channels(out_before, oc).unwrap(),
            )
            .unwrap();
        assert_eq!(shape, want.shape);
        assert_eq!(dispatch.shader, shader, "the convolution shader this engine should use");
        run_on(ctx, dispatch);
        let what = format!("conv2d case {n} ({ic}x{h}x{w} -> {oc}, k{k} s{s} p{p} d{d}) on {shader:?}");
        check_channel_range_on(ctx, &what, &out, out_before, &want);
    }
}

#[test]
fn conv_transpose2d_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(2);
    let spec = ConvTranspose2dSpec { kernel: 4, stride: 2, pad: 1 };
    for (n, &(ic, oc, h, w, out_before)) in
        [(2, 2, 7, 9, 0), (5, 2, 13, 6, 3), (33, 2, 5, 11, 1), (3, 7, 1, 1, 2)].iter().enumerate()
    {
        let x = rng.tensor(Shape3::new(ic, h, w), -1.0, 1.0);
        let wts = rng.conv_transpose(ic, oc, 4, 1.0);
        let want = cpu::conv_transpose2d(&x, &wts, &spec).unwrap();
        assert_eq!((want.shape.h, want.shape.w), (2 * h, 2 * w));
        let input = embed(&x, ic + 1, 1);
        let out = sentinel_tensor(out_before + oc + 2, want.shape.h, want.shape.w);
        let gw = GpuConvTranspose::upload(&e.ctx, &wts, "deconv").unwrap();
        let (dispatch, _) = ops
            .conv_transpose2d(
                "deconv",
                &spec,
                &gw,
                input.channels(1, ic).unwrap(),
                x.shape,
                out.channels(out_before, oc).unwrap(),
            )
            .unwrap();
        run(dispatch);
        check_channel_range(&format!("conv_transpose2d case {n} ({ic}x{h}x{w} -> {oc})"), &out, out_before, &want);
    }
}

#[test]
fn quadrant_pool_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(4);
    let spec = PoolSpec::new(4, 4, 2);
    for &(h, w) in &[(370, 1226), (37, 51), (96, 320), (15, 22)] {
        let flow = rng.tensor(Shape3::new(2, h, w), -30.0, 30.0);
        let want = cpu::quadrant_pool(&flow, &spec).unwrap();
        let layout = quadrant_pool_layout(h, w, &spec).unwrap();
        let total: usize = layout.iter().map(|(s, _)| s.len()).sum();
        let input = embed(&flow, 3, 1);
        let out = GpuTensor::from_slice(&e.ctx, &vec![SENTINEL; total], &[total], "q").unwrap();
        run(ops.quadrant_pool("quadrants", &spec, input.channels(1, 2).unwrap(), h, w, out.view()).unwrap());
        let got = out.download(&e.ctx).unwrap();
        for q in 0..4 {
            let (shape, off) = layout[q];
            assert_eq!(shape, want[q].shape, "quadrant {q} shape at {h}x{w}");
            assert_close(
                &format!("quadrant_pool {h}x{w} quadrant {q}"),
                &got[off..off + shape.len()],
                &want[q].data,
                1e-4,
                RTOL,
            );
        }
    }
}

fn gate_weights(rng: &mut Rng, c: usize, hidden: usize) -> ChannelGateWeights {
    ChannelGateWeights { fc1: rng.linear(hidden, c, 1.0), fc2: rng.linear(c, hidden, 1.0) }
}

/// The CBAM dispatches of one pose-network stage, for 1 to 4 maps of different sizes in
/// one buffer (at an offset), pooled into one flat output at offsets, against the CPU's
/// channel gate -> spatial gate -> average pool.
/// With the default engine the channel statistics use subgroup reductions where the adapter
/// offers SUBGROUP (lavapipe does); the second test runs the workgroup-memory fallback.
#[test]
fn cbam_stage_matches_cpu_for_every_variant() {
    let e = engine();
    let offered = e.ctx.adapter.features().contains(wgpu::Features::SUBGROUP);
    assert_eq!(e.ctx.features.subgroup, offered, "the engine takes SUBGROUP exactly when it is offered");
    cbam_stage_matches_cpu(e);
}

#[test]
fn cbam_stage_matches_cpu_without_subgroups() {
    let e = Engine::with_options(ContextOptions { subgroup: false }).expect("an engine without subgroups");
    assert!(!e.ctx.features.subgroup);
    cbam_stage_matches_cpu(&e);
}

fn cbam_stage_matches_cpu(e: &Engine) {
    let ops = e.ops();
    let mut rng = Rng::new(5);
    // (channels, hidden, map sizes, pool, variant: 0 cbam, 1 se, 2 none)
    type Case = (usize, usize, Vec<(usize, usize)>, PoolSpec, usize);
    let cases: [Case; 6] = [
        (64, 4, vec![(24, 77), (24, 77), (25, 77), (25, 78)], PoolSpec::new(4, 4, 2), 0),
        (20, 1, vec![(4, 10), (4, 10), (4, 11), (5, 10)], PoolSpec::new(2, 2, 1), 0),
        (37, 3, vec![(9, 13), (1, 1), (30, 33)], PoolSpec::new(3, 2, 1), 0),
        (300, 18, vec![(3, 5)], PoolSpec::new(4, 4, 2), 0),
        (64, 4, vec![(12, 39), (13, 40)], PoolSpec::new(4, 4, 2), 1),
        (20, 1, vec![(6, 19), (7, 20), (6, 20), (7, 19)], PoolSpec::new(2, 2, 1), 2),
    ];
    for (n, (c, hidden, sizes, pool, variant)) in cases.iter().enumerate() {
        let (c, hidden, variant) = (*c, *hidden, *variant);
        let xs: Vec<Tensor> = sizes.iter().map(|&(h, w)| rng.tensor(Shape3::new(c, h, w), -1.0, 1.5)).collect();
        let gates: Vec<ChannelGateWeights> = xs.iter().map(|_| gate_weights(&mut rng, c, hidden)).collect();
        let spatial: Vec<SpatialGateWeights> =
            xs.iter().map(|_| SpatialGateWeights { conv: rng.conv(1, 2, 7, 1.0) }).collect();
        // The maps end to end after 11 unused values.
        let mut flat = vec![SENTINEL; 11];
        let mut offsets = Vec::new();
        for x in &xs {
            offsets.push(flat.len());
            flat.extend_from_slice(&x.data);
        }
        let input = GpuTensor::from_slice(&e.ctx, &flat, &[flat.len()], "maps").unwrap();
        let maps: Vec<_> =
            xs.iter().zip(&offsets).map(|(x, &o)| (input.slice(o, x.shape.len()).unwrap(), x.shape)).collect();
        let wants: Vec<Tensor> = xs
            .iter()
            .enumerate()
            .map(|(b, x)| {
                let mut y = x.clone();
                if variant < 2 {
                    y = cpu::cbam_channel_gate(&y, &gates[b]).unwrap();
                }
                if variant == 0 {
                    y = cpu::cbam_spatial_gate(&y, &spatial[b]).unwrap();
                }
                cpu::avg_pool2d(&y, pool).unwrap()
            })
            .collect();
        let mut out_offsets = Vec::new();
        let mut total = 5;
        for w in &wants {
            out_offsets.push(total);
            total += w.data.len() + 3;
        }
        let out = GpuTensor::from_slice(&e.ctx, &vec![SENTINEL; total], &[total], "features").unwrap();
        let outputs: Vec<_> =
            wants.iter().zip(&out_offsets).map(|(w, &o)| out.slice(o, w.data.len()).unwrap()).collect();
        let k = xs.len();
        let cbam = (variant < 2).then(|| {
            let g: Vec<_> = gates.iter().map(Some).collect();
            let sp: Vec<_> = spatial.iter().map(|s| (variant == 0).then_some(s)).collect();
            GpuCbam::upload(&e.ctx, c, &g, &sp, "att").unwrap()
        });
        let pooled = GpuTensor::zeros(&e.ctx, &[2 * c * k], "pooled").unwrap();
        let gate_buf = GpuTensor::zeros(&e.ctx, &[c * k], "gates").unwrap();
        let map_len: usize = xs.iter().map(|x| 2 * x.shape.plane()).sum();
        let smap = GpuTensor::zeros(&e.ctx, &[map_len], "smap").unwrap();
        let mut s = Schedule::new();
        if let Some(w) = &cbam {
            s.push(ops.cbam_channel_pool("pool", &maps, pooled.view()).unwrap());
            s.push(ops.cbam_gate_spatial_pool("gate", w, &maps, pooled.view(), gate_buf.view(), smap.view()).unwrap());
        }
        let (d, shapes) = ops
            .cbam_gate_pool("gate_pool", cbam.as_ref(), pool, &maps, Some(gate_buf.view()), Some(smap.view()), &outputs)
            .unwrap();
        s.push(d);
        s.run(&e.ctx).unwrap();
        let got = out.download(&e.ctx).unwrap();
        if cbam.is_some() {
            let p = pooled.download(&e.ctx).unwrap();
            for (b, x) in xs.iter().enumerate() {
                let (mean, max) = cpu::cbam_channel_pool(x);
                assert_close(
                    &format!("case {n} map {b}: channel mean"),
                    &p[2 * c * b..2 * c * b + c],
                    &mean,
                    ATOL,
                    RTOL,
                );
                assert_close(
                    &format!("case {n} map {b}: channel max"),
                    &p[2 * c * b + c..2 * c * (b + 1)],
                    &max,
                    ATOL,
                    RTOL,
                );
            }
        }
        let mut written = vec![false; total];
        for (b, (w, &o)) in wants.iter().zip(&out_offsets).enumerate() {
            assert_eq!(shapes[b], w.shape, "case {n} map {b}: pooled shape");
            assert_close(
                &format!("case {n} map {b} ({} {pool:?}, variant {variant})", xs[b].shape),
                &got[o..o + w.data.len()],
                &w.data,
                ATOL,
                RTOL,
            );
            written[o..o + w.data.len()].iter_mut().for_each(|v| *v = true);
        }
        assert!(got.iter().zip(&written).all(|(&v, &w)| w || v == SENTINEL), "case {n} wrote outside its outputs");
    }
}

#[test]
fn cbam_entries_reject_what_their_shaders_cannot_hold() {
    let e = engine();
    let mut rng = Rng::new(6);
    let wide = gate_weights(&mut rng, 2000, 4);
    let err = GpuCbam::upload(&e.ctx, 2000, &[Some(&wide)], &[None], "att").unwrap_err().to_string();
    assert!(err.contains("1024"), "{err}");
    let deep = gate_weights(&mut rng, 16, 200);
    let err = GpuCbam::upload(&e.ctx, 16, &[Some(&deep)], &[None], "att").unwrap_err().to_string();
    assert!(err.contains("128 hidden"), "{err}");
    let g = gate_weights(&mut rng, 16, 2);
    let err = GpuCbam::upload(&e.ctx, 16, &[Some(&g), None], &[None, None], "att").unwrap_err().to_string();
    assert!(err.contains("different attention"), "{err}");
    let x = GpuTensor::zeros(&e.ctx, &[16 * 40 * 40], "x").unwrap();
    let out = GpuTensor::zeros(&e.ctx, &[16 * 40 * 40], "o").unwrap();
    let pool_err = |spec: PoolSpec| {
        e.ops()
            .cbam_gate_pool("p", None, &spec, &[(x.view(), Shape3::new(16, 40, 40))], None, None, &[out.view()])
            .unwrap_err()
            .to_string()
    };
    let err = pool_err(PoolSpec::new(8, 8, 0));
    assert!(err.contains("at most 32"), "{err}");
    // A 5x5 window fits the tile region (7 * 3 + 5 = 26 pixels) but not MAX_POOL_TAPS.
    let err = pool_err(PoolSpec::new(5, 3, 0));
    assert!(err.contains("kernel at most 4"), "{err}");
}

/// With the default engine the layers run `fully_connected.wgsl [SUBGROUP]` where the adapter
/// has subgroups of at least 8 lanes (lavapipe does); the second test runs
/// `fully_connected.wgsl`.
#[test]
fn head_matches_cpu() {
    let e = engine();
    let offered = e.ctx.adapter.features().contains(wgpu::Features::SUBGROUP);
    let wide = e.ctx.features.subgroup_min_size as usize >= deepavo::gpu::head::SUBGROUP_SHARE;
    let want = if offered && wide { Shader::FullyConnectedSubgroup } else { Shader::FullyConnected };
    head_matches_cpu_on(e, want);
}

#[test]
fn head_matches_cpu_without_subgroups() {
    let e = Engine::with_options(ContextOptions { subgroup: false }).expect("an engine without subgroups");
    head_matches_cpu_on(&e, Shader::FullyConnected);
}

fn head_matches_cpu_on(e: &Engine, shader: Shader) {
    let ops = e.ops();
    let mut rng = Rng::new(7);
    // Layer widths from the input on: the shipped shape, one layer only, awkward sizes
    // (inputs not a multiple of 4 or of the split-K block), the widest and deepest allowed.
    for (n, widths) in [
        vec![37280, 128, 32, 2],
        vec![12001, 256, 64, 2],
        vec![3, 5],
        vec![1000, 77, 2],
        vec![513, 1024, 2049, 9],
        vec![130, 7, 6, 5, 4, 3, 2, 2, 2, 2],
    ]
    .iter()
    .enumerate()
    {
        let i = widths[0];
        let o = *widths.last().unwrap();
        let x = rng.vec(i, -1.0, 1.0);
        let layers: Vec<_> = widths.windows(2).map(|w| rng.linear(w[1], w[0], 1.0)).collect();
        let mut want = x.clone();
        for (l, w) in layers.iter().enumerate() {
            let act = if l + 1 == layers.len() { Activation::None } else { Activation::Relu };
            want = cpu::linear(&want, w, act).unwrap();
        }
        let mut padded = vec![SENTINEL; 3];
        padded.extend_from_slice(&x);
        let input = GpuTensor::from_slice(&e.ctx, &padded, &[i + 3], "x").unwrap();
        let out = GpuTensor::from_slice(&e.ctx, &vec![SENTINEL; o + 4], &[o + 4], "y").unwrap();
        let head = GpuHead::upload(&e.ctx, &layers, "head").unwrap();
        let mut schedule = Schedule::new();
        for d in ops.head("head", &head, input.slice(3, i).unwrap(), out.slice(2, o).unwrap()).unwrap() {
            assert!(d.shader == shader || d.shader == Shader::FcReduce, "head case {n}: ran {:?}", d.shader);
            schedule.push(d);
        }
        schedule.run(&e.ctx).expect("GPU run");
        let got = out.download(&e.ctx).unwrap();
        assert_close(&format!("head case {n} ({widths:?})"), &got[2..2 + o], &want, 1e-4, RTOL);
        assert!(got[..2].iter().chain(&got[2 + o..]).all(|&v| v == SENTINEL), "head case {n} wrote outside its range");
    }
}

#[test]
fn head_rejects_widths_that_do_not_chain() {
    let e = engine();
    let mut rng = Rng::new(8);
    let mismatched = [rng.linear(8, 16, 1.0), rng.linear(2, 7, 1.0)];
    let err = GpuHead::upload(&e.ctx, &mismatched, "head").unwrap_err().to_string();
    assert!(err.contains("head.fc1") && err.contains("7 -> 2 after 8"), "{err}");
    assert!(GpuHead::upload(&e.ctx, &[], "head").is_err());
}

#[test]
fn cost_volume_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(8);
    for (n, &(c, h, w, out_before)) in
        [(196, 6, 20, 0), (32, 13, 9, 7), (5, 3, 4, 2), (96, 24, 17, 1)].iter().enumerate()
    {
        let f1 = rng.tensor(Shape3::new(c, h, w), -1.0, 1.0);
        let f2 = rng.tensor(Shape3::new(c, h, w), -1.0, 1.0);
        let want = cpu::cost_volume(&f1, &f2, 4).unwrap();
        let g1 = embed(&f1, c + 1, 1);
        let g2 = embed(&f2, c + 2, 0);
        let out = sentinel_tensor(out_before + 81 + 3, h, w);
        let (d, shape) = ops
            .cost_volume(
                "corr",
                g1.channels(1, c).unwrap(),
                g2.channels(0, c).unwrap(),
                f1.shape,
                4,
                out.channels(out_before, 81).unwrap(),
            )
            .unwrap();
        assert_eq!(shape, want.shape);
        run(d);
        check_channel_range(&format!("cost_volume case {n} ({c}x{h}x{w})"), &out, out_before, &want);
    }
}

#[test]
fn backward_warp_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(9);
    // (c, h, w, flow range, scale): large flows push samples outside, so the mask is exercised.
    for (n, &(c, h, w, range, scale)) in
        [(16, 12, 20, 3.0, 1.0), (3, 17, 9, 8.0, 0.625), (2, 5, 31, 1.5, 5.0), (33, 24, 40, 30.0, 1.25)]
            .iter()
            .enumerate()
    {
        let x = rng.tensor(Shape3::new(c, h, w), -1.0, 1.0);
        let mut flow = rng.tensor(Shape3::new(2, h, w), -range, range);
        // A few exact integer and zero flows: corner weights of exactly 0 and 1.
        flow.data[0] = 0.0;
        flow.data[1] = 1.0;
        flow.data[h * w + 1] = -1.0;
        let want = cpu::backward_warp(&x, &flow, scale).unwrap();
        let masked = (0..h * w).filter(|&i| (0..c).all(|ch| want.data[ch * h * w + i] == 0.0)).count();
        let input = embed(&x, c + 1, 1);
        let gflow = embed(&flow, 5, 3);
        let out = sentinel_tensor(c + 2, h, w);
        run(ops
            .backward_warp(
                "warp",
                input.channels(1, c).unwrap(),
                x.shape,
                gflow.channels(3, 2).unwrap(),
                scale,
                out.channels(2, c).unwrap(),
            )
            .unwrap());
        check_channel_range(&format!("backward_warp case {n} ({c}x{h}x{w}, {masked} masked pixels)"), &out, 2, &want);
        if n == 3 {
            assert!(masked > 0, "case 3 is meant to push samples outside the image");
        }
    }
}

#[test]
fn resize_bilinear_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(10);
    // (c, h, w, out_h, out_w): up, down, mixed, the PWC-Net sizes.
    for (n, &(c, h, w, oh, ow)) in
        [(2, 96, 320, 370, 1226), (3, 370, 1226, 384, 1280), (2, 13, 7, 5, 19), (1, 5, 5, 5, 5), (4, 31, 17, 62, 9)]
            .iter()
            .enumerate()
    {
        let x = rng.tensor(Shape3::new(c, h, w), -10.0, 10.0);
        let scale = if c == 2 { [ow as f32 / w as f32, oh as f32 / h as f32] } else { [1.0, 1.0] };
        let want = cpu::resize_bilinear(&x, oh, ow, scale).unwrap();
        let input = embed(&x, c + 1, 1);
        let out = sentinel_tensor(c + 1, oh, ow);
        let (d, shape) = ops
            .resize_bilinear(
                "resize",
                input.channels(1, c).unwrap(),
                x.shape,
                oh,
                ow,
                scale,
                out.channels(0, c).unwrap(),
            )
            .unwrap();
        assert_eq!(shape, want.shape);
        run(d);
        check_channel_range(&format!("resize_bilinear case {n} ({c}x{h}x{w} -> {oh}x{ow})"), &out, 0, &want);
    }
}

#[test]
fn image_prepare_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(11);
    for (n, &(w, h, src_c, order, scale)) in [
        (1226, 370, 3, PixelOrder::Bgr, 1.0 / 255.0),
        (13, 7, 3, PixelOrder::Rgb, 1.0),
        (9, 11, 1, PixelOrder::Bgr, 1.0 / 255.0),
        (17, 5, 3, PixelOrder::Grey, 1.0),
        (3, 3, 1, PixelOrder::Grey, 1.0 / 255.0),
    ]
    .iter()
    .enumerate()
    {
        let pixels: Vec<u8> = (0..w * h * src_c).map(|_| rng.usize(256) as u8).collect();
        let want = cpu::prepare_image(&pixels, w, h, src_c, order, scale).unwrap();
        let gp = GpuPixels::new(&e.ctx, w, h, src_c, "pixels").unwrap();
        gp.upload(&e.ctx, &pixels).unwrap();
        let out = sentinel_tensor(want.shape.c + 1, h, w);
        let (d, shape) = ops.image_prepare("prep", &gp, order, scale, out.channels(1, want.shape.c).unwrap()).unwrap();
        assert_eq!(shape, want.shape);
        run(d);
        check_channel_range(&format!("image_prepare case {n} ({w}x{h}x{src_c} {order:?})"), &out, 1, &want);
    }
}

#[test]
fn op_entries_reject_mismatched_views() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(12);
    let wts = GpuConv::upload(&e.ctx, &rng.conv(4, 3, 3, 1.0), "c").unwrap();
    let input = GpuTensor::zeros(&e.ctx, &[3, 8, 8], "in").unwrap();
    let small = GpuTensor::zeros(&e.ctx, &[4, 4, 4], "small").unwrap();
    let spec = Conv2dSpec::new(3, 1, 1, 1, Activation::None);
    let err = ops.conv2d("too-small", &spec, &wts, input.view(), Shape3::new(3, 8, 8), small.view()).unwrap_err();
    assert!(err.to_string().contains("too-small"), "{err}");
    let err = ops.conv2d("wrong-c", &spec, &wts, input.view(), Shape3::new(2, 8, 8), small.view()).unwrap_err();
    assert!(err.to_string().contains("wrong-c"), "{err}");
    assert!(input.channels(2, 2).is_err(), "a channel range past the end must be rejected");
}
