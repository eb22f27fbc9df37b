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
    GpuChannelGate, GpuConv, GpuConvTranspose, GpuHead, GpuPixels, GpuSpatialGate, GpuTensor, Schedule,
};
use deepavo::layers::{quadrant_pool_layout, Activation, Conv2dSpec, ConvTranspose2dSpec, PoolSpec, Shape3};

const ATOL: f32 = 1e-5;
const RTOL: f32 = 1e-4;
const SENTINEL: f32 = -777.0;

fn run(d: deepavo::gpu::Dispatch) {
    let e = engine();
    let mut s = Schedule::new();
    s.push(d);
    s.run(&e.ctx).expect("GPU run");
}

/// A [c_total, h, w] GPU tensor holding `t` at channel `c_off` and SENTINEL elsewhere.
fn embed(t: &Tensor, c_total: usize, c_off: usize) -> GpuTensor {
    let mut data = vec![SENTINEL; c_total * t.shape.plane()];
    let p = t.shape.plane();
    data[c_off * p..(c_off + t.shape.c) * p].copy_from_slice(&t.data);
    GpuTensor::from_slice(&engine().ctx, &data, &[c_total, t.shape.h, t.shape.w], "test input").unwrap()
}

fn sentinel_tensor(c_total: usize, h: usize, w: usize) -> GpuTensor {
    GpuTensor::from_slice(&engine().ctx, &vec![SENTINEL; c_total * h * w], &[c_total, h, w], "test output").unwrap()
}

/// Checks the written channel range against `expected` and that nothing else changed.
fn check_channel_range(what: &str, out: &GpuTensor, c_off: usize, expected: &Tensor) {
    let all = out.download(&engine().ctx).unwrap();
    let p = expected.shape.plane();
    let (lo, hi) = (c_off * p, (c_off + expected.shape.c) * p);
    assert_close(what, &all[lo..hi], &expected.data, ATOL, RTOL);
    let outside = all[..lo].iter().chain(&all[hi..]).filter(|&&v| v != SENTINEL).count();
    assert_eq!(outside, 0, "{what}: {outside} values outside the output channel range were overwritten");
}

#[test]
fn conv2d_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(1);
    // (in_c, h, w, out_c, kernel, stride, pad, dilation, activation, in extra channels, out extra)
    let cases = [
        (2, 47, 154, 64, 9, 2, 4, 1, Activation::Relu, (0, 0), (0, 0)),
        (5, 13, 11, 7, 3, 1, 1, 1, Activation::LeakyRelu(0.1), (3, 2), (2, 5)),
        (6, 17, 23, 5, 3, 1, 4, 4, Activation::None, (1, 0), (0, 3)),
        (3, 21, 19, 9, 3, 1, 16, 16, Activation::LeakyRelu(0.1), (0, 2), (4, 0)),
        (4, 9, 15, 3, 7, 2, 3, 1, Activation::Relu, (2, 2), (1, 1)),
        (64, 24, 77, 20, 3, 2, 1, 1, Activation::Relu, (0, 0), (0, 0)),
    ];
    for (n, &(ic, h, w, oc, k, s, p, d, act, (in_before, in_after), (out_before, out_after))) in
        cases.iter().enumerate()
    {
        let spec = Conv2dSpec::new(k, s, p, d, act);
        let x = rng.tensor(Shape3::new(ic, h, w), -1.0, 1.0);
        let wts = rng.conv(oc, ic, k, 1.0);
        let want = cpu::conv2d(&x, &wts, &spec).unwrap();
        let input = embed(&x, in_before + ic + in_after, in_before);
        let out = sentinel_tensor(out_before + oc + out_after, want.shape.h, want.shape.w);
        let gw = GpuConv::upload(&e.ctx, &wts, "conv").unwrap();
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
        run(dispatch);
        check_channel_range(
            &format!("conv2d case {n} ({ic}x{h}x{w} -> {oc}, k{k} s{s} p{p} d{d})"),
            &out,
            out_before,
            &want,
        );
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
fn avg_pool2d_matches_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(3);
    for (n, &(c, h, w, k, s, p)) in
        [(64, 24, 77, 4, 4, 2), (20, 4, 10, 2, 2, 1), (3, 13, 29, 3, 2, 1), (2, 185, 613, 4, 4, 2), (1, 5, 5, 5, 1, 2)]
            .iter()
            .enumerate()
    {
        let spec = PoolSpec::new(k, s, p);
        let x = rng.tensor(Shape3::new(c, h, w), -2.0, 2.0);
        let want = cpu::avg_pool2d(&x, &spec).unwrap();
        let input = embed(&x, c + 2, 2);
        // Write at an element offset of a flat vector, as the pose net's feature concat does.
        let offset = 37;
        let out = GpuTensor::from_slice(
            &e.ctx,
            &vec![SENTINEL; offset + want.data.len() + 5],
            &[offset + want.data.len() + 5],
            "o",
        )
        .unwrap();
        let (dispatch, shape) = ops
            .avg_pool2d(
                "pool",
                &spec,
                input.channels(2, c).unwrap(),
                x.shape,
                out.slice(offset, want.data.len()).unwrap(),
            )
            .unwrap();
        assert_eq!(shape, want.shape);
        run(dispatch);
        let got = out.download(&e.ctx).unwrap();
        assert_close(
            &format!("avg_pool2d case {n} ({c}x{h}x{w} k{k} s{s} p{p})"),
            &got[offset..offset + want.data.len()],
            &want.data,
            ATOL,
            RTOL,
        );
        assert!(
            got[..offset].iter().chain(&got[offset + want.data.len()..]).all(|&v| v == SENTINEL),
            "avg_pool2d case {n} wrote outside its range"
        );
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

#[test]
fn cbam_channel_pool_and_gate_match_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(5);
    for (n, &(c, h, w, hidden)) in [(64, 24, 77, 4), (20, 4, 10, 1), (37, 9, 13, 3), (300, 3, 5, 18)].iter().enumerate()
    {
        let x = rng.tensor(Shape3::new(c, h, w), -1.5, 1.0);
        let wts = gate_weights(&mut rng, c, hidden);
        let (mean, max) = cpu::cbam_channel_pool(&x);
        let want = cpu::cbam_channel_gate(&x, &wts).unwrap();
        let input = embed(&x, c + 3, 3);
        let pooled = GpuTensor::zeros(&e.ctx, &[2 * c], "pooled").unwrap();
        let out = sentinel_tensor(c + 1, h, w);
        let gw = GpuChannelGate::upload(&e.ctx, &wts, "gate").unwrap();
        let mut s = Schedule::new();
        s.push(ops.cbam_channel_pool("pool", input.channels(3, c).unwrap(), x.shape, pooled.view()).unwrap());
        s.push(
            ops.cbam_channel_gate(
                "gate",
                &gw,
                input.channels(3, c).unwrap(),
                x.shape,
                pooled.view(),
                out.channels(1, c).unwrap(),
            )
            .unwrap(),
        );
        s.run(&e.ctx).unwrap();
        let p = pooled.download(&e.ctx).unwrap();
        assert_close(&format!("cbam channel mean case {n}"), &p[..c], &mean, ATOL, RTOL);
        assert_close(&format!("cbam channel max case {n}"), &p[c..], &max, ATOL, RTOL);
        check_channel_range(&format!("cbam channel gate case {n} ({c}x{h}x{w}, hidden {hidden})"), &out, 1, &want);
    }
}

#[test]
fn cbam_spatial_pool_and_gate_match_cpu() {
    let e = engine();
    let ops = e.ops();
    let mut rng = Rng::new(6);
    for (n, &(c, h, w)) in [(64, 24, 77), (20, 4, 10), (5, 11, 3), (9, 1, 1)].iter().enumerate() {
        let x = rng.tensor(Shape3::new(c, h, w), -1.0, 1.0);
        let wts = SpatialGateWeights { conv: rng.conv(1, 2, 7, 1.0) };
        let want_pool = cpu::cbam_spatial_pool(&x);
        let want = cpu::cbam_spatial_gate(&x, &wts).unwrap();
        let input = embed(&x, c + 2, 1);
        let pooled = GpuTensor::zeros(&e.ctx, &[2, h, w], "pooled").unwrap();
        let out = sentinel_tensor(c + 2, h, w);
        let gw = GpuSpatialGate::upload(&e.ctx, &wts, "sgate").unwrap();
        let mut s = Schedule::new();
        s.push(ops.cbam_spatial_pool("pool", input.channels(1, c).unwrap(), x.shape, pooled.view()).unwrap());
        s.push(
            ops.cbam_spatial_gate(
                "gate",
                &gw,
                input.channels(1, c).unwrap(),
                x.shape,
                pooled.view(),
                out.channels(2, c).unwrap(),
            )
            .unwrap(),
        );
        s.run(&e.ctx).unwrap();
        assert_close(
            &format!("cbam spatial pool case {n}"),
            &pooled.download(&e.ctx).unwrap(),
            &want_pool.data,
            ATOL,
            RTOL,
        );
        check_channel_range(&format!("cbam spatial gate case {n} ({c}x{h}x{w})"), &out, 2, &want);
    }
}

#[test]
fn head_matches_cpu() {
    let e = engine();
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
        for d in ops.head("head", &head, input.slice(3, i).unwrap(), out.slice(2, o).unwrap()).unwrap() {
            run(d);
        }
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
