// 2-D convolution, NCHW (batch 1), bias and a fused activation, register-blocked: each
// invocation computes PX consecutive output pixels of one row for OCB = 4 * OCV
// consecutive output channels (PX * OCV vec4 accumulators), so every input value it loads
// feeds OCB multiply-adds and every weight vec4 feeds PX.
// The pipeline is specialised per layer with `override` constants (kernel, stride,
// dilation, padding, activation), so the tap loops have constant trip counts and unroll;
// only the channel counts and sizes stay in the uniform.
// One dispatch runs up to MAX_PROBLEMS convolutions of the same kernel and channel counts
// (the pose network's four branches; z = problem * groups + channel group), each with its
// own sizes, offsets and weights. Input and output are element offsets into larger
// buffers, so a conv can read a channel range and write a channel range (dense blocks,
// branch concat). `input` is declared
// read_write although the shader only loads from it: wgpu forbids binding one buffer as
// read-only and read-write storage in the same dispatch, and a PWC-Net dense-block conv
// reads and writes (disjoint) channel ranges of ONE buffer.
// Weights are pre-packed on the host as [oc/OCB][ic][kh][kw][OCV] vec4 (zero-padded), so
// all invocations of a workgroup with the same z read the same weight address.

// Define SUBGROUP (adapters with SUBGROUP and subgroups of at least OCB invocations) for
// subgroup weight sharing, with the same Params, bindings, weight layout and batch. Each invocation computes PX consecutive output pixels of the
// row-major order for OCB consecutive output channels. For every tap, lane l of a subgroup loads the weight of output channel
// l % OCB (one load per lane instead of OCB per invocation) and the lanes share the OCB
// values by subgroupBroadcast. On llvmpipe a subgroup is one SIMD vector and every storage
// load whose address is not a constant is a per-lane gather, so this cuts the loads per
// multiply-add several times; on a GPU it trades loads for register shuffles.
// No invocation leaves early and the borders are handled with clamps and selects: a
// broadcast reads other lanes' values, so every lane of a subgroup must reach it.

override KERNEL: u32 = 3u;
override STRIDE: u32 = 1u;
override DILATION: u32 = 1u;
override PAD: u32 = 1u;
// 0 none, 1 ReLU, 2 LeakyReLU(SLOPE).
override ACTIVATION: u32 = 0u;
override SLOPE: f32 = 0.1;

// PX = 4: the subgroup variant's four pixels' accumulators are named variables.
const PX: u32 = 4u;
const OCV: u32 = 2u;
const OCB: u32 = 8u;
// The subgroup variant's 1-D workgroup.
const WG: u32 = 64u;

const MAX_PROBLEMS: u32 = 4u;

// Problem b: [2b] = (in_offset, in_height, in_width, out_offset),
// [2b + 1] = (out_height, out_width, weight offset in vec4s, bias offset).
#params in_channels, out_channels, count, groups, problems: array<vec4<u32>, 8>

#ifdef SUBGROUP
alias Weights = array<f32>;
#else
alias Weights = array<vec4<f32>>;
#endif
#bindings uniform p: Params; read_write input: array<f32>; read weights: Weights; read bias: array<f32>; read_write output: array<f32>

#ifdef SUBGROUP
// The input coordinate of output coordinate o's first tap.
fn origin(o: u32) -> i32 {
    return i32(o * STRIDE) - i32(PAD);
}

// Input value at column x of the row starting at `row`, 0 outside the map.
fn tap(row: u32, row_inside: bool, x: i32, last_x: i32) -> f32 {
    return select(0.0, input[row + u32(clamp(x, 0, last_x))], row_inside && x >= 0 && x <= last_x);
}

fn activate(v: f32) -> f32 {
    if ACTIVATION == 1u { return max(v, 0.0); }
    if ACTIVATION == 2u { return select(v * SLOPE, v, v >= 0.0); }
    return v;
}

// The OCB weights of one tap, lane c's value to every lane (subgroupBroadcast takes a
// constant lane index), as channels 0-3 and 4-7.
fn share_lo(w: f32) -> vec4<f32> {
    return vec4<f32>(subgroupBroadcast(w, 0u), subgroupBroadcast(w, 1u), subgroupBroadcast(w, 2u), subgroupBroadcast(w, 3u));
}
fn share_hi(w: f32) -> vec4<f32> {
    return vec4<f32>(subgroupBroadcast(w, 4u), subgroupBroadcast(w, 5u), subgroupBroadcast(w, 6u), subgroupBroadcast(w, 7u));
}

#else
fn activate(v: vec4<f32>) -> vec4<f32> {
    if ACTIVATION == 1u { return max(v, vec4<f32>(0.0)); }
    if ACTIVATION == 2u { return select(v * SLOPE, v, v >= vec4<f32>(0.0)); }
    return v;
}

#endif

#ifdef SUBGROUP
// One-dimensional: subgroup builtins require it.
@compute @workgroup_size(WG, 1, 1)
fn main(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
#else
@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
#endif
    // Uniform over the workgroup, so leaving here keeps whole subgroups together.
    let problem = wid.z / p.groups;
    let group = wid.z % p.groups;
    if problem >= p.count { return; }
    let geo_in = p.problems[2u * problem];
    let geo_out = p.problems[2u * problem + 1u];
    let in_offset = geo_in.x;
    let in_height = geo_in.y;
    let in_width = geo_in.z;
    let out_offset = geo_in.w;
    let out_height = geo_out.x;
    let out_width = geo_out.y;
#ifdef SUBGROUP
    let out_plane = out_height * out_width;
    // Output pixels are numbered row-major over the whole map and each invocation takes PX
    // consecutive ones (they may span two rows), so small maps waste no invocations.
    let q0 = (wid.x * WG + lid) * PX;
    let oc0 = group * OCB;
    // A subgroup with no pixel of the map leaves (all its lanes together); a subgroup that
    // has one keeps every lane for the broadcasts.
    if subgroupAll(q0 >= out_plane) { return; }

    let plane = in_height * in_width;
    let taps = KERNEL * KERNEL;
    // The accumulators are named variables, not arrays: an array indexed by a loop counter
    // that the driver does not unroll lives in memory.
    var a0l = vec4<f32>(0.0); var a0h = vec4<f32>(0.0);
    var a1l = vec4<f32>(0.0); var a1h = vec4<f32>(0.0);
    var a2l = vec4<f32>(0.0); var a2h = vec4<f32>(0.0);
    var a3l = vec4<f32>(0.0); var a3h = vec4<f32>(0.0);
    // Each pixel's top-left input position (pixels past the map repeat the last one).
    let last_q = out_plane - 1u;
    let q1 = min(q0 + 1u, last_q); let q2 = min(q0 + 2u, last_q); let q3 = min(q0 + 3u, last_q);
    let qa = min(q0, last_q);
    let y0 = origin(qa / out_width); let x0 = origin(qa % out_width);
    let y1 = origin(q1 / out_width); let x1 = origin(q1 % out_width);
    let y2 = origin(q2 / out_width); let x2 = origin(q2 % out_width);
    let y3 = origin(q3 / out_width); let x3 = origin(q3 % out_width);
    let last_x = i32(in_width) - 1;
    let last_y = i32(in_height) - 1;
    let my_channel = lane % OCB;
    for (var ic = 0u; ic < p.in_channels; ic++) {
        let in_base = in_offset + ic * plane;
        let w_base = geo_out.z * 4u + (group * p.in_channels + ic) * taps * OCB + my_channel;
        for (var ky = 0u; ky < KERNEL; ky++) {
            let dy = i32(ky * DILATION);
            let r0 = y0 + dy; let r1 = y1 + dy; let r2 = y2 + dy; let r3 = y3 + dy;
            let in0 = r0 >= 0 && r0 <= last_y; let in1 = r1 >= 0 && r1 <= last_y;
            let in2 = r2 >= 0 && r2 <= last_y; let in3 = r3 >= 0 && r3 <= last_y;
            let row0 = in_base + u32(clamp(r0, 0, last_y)) * in_width;
            let row1 = in_base + u32(clamp(r1, 0, last_y)) * in_width;
            let row2 = in_base + u32(clamp(r2, 0, last_y)) * in_width;
            let row3 = in_base + u32(clamp(r3, 0, last_y)) * in_width;
            for (var kx = 0u; kx < KERNEL; kx++) {
                let wv = weights[w_base + (ky * KERNEL + kx) * OCB];
                let wl = share_lo(wv);
                let wh = share_hi(wv);
                let dx = i32(kx * DILATION);
                let v0 = vec4<f32>(tap(row0, in0, x0 + dx, last_x));
                let v1 = vec4<f32>(tap(row1, in1, x1 + dx, last_x));
                let v2 = vec4<f32>(tap(row2, in2, x2 + dx, last_x));
                let v3 = vec4<f32>(tap(row3, in3, x3 + dx, last_x));
                a0l = fma(v0, wl, a0l); a0h = fma(v0, wh, a0h);
                a1l = fma(v1, wl, a1l); a1h = fma(v1, wh, a1h);
                a2l = fma(v2, wl, a2l); a2h = fma(v2, wh, a2h);
                a3l = fma(v3, wl, a3l); a3h = fma(v3, wh, a3h);
            }
        }
    }
    let acc = array<array<vec4<f32>, 2>, PX>(
        array<vec4<f32>, 2>(a0l, a0h), array<vec4<f32>, 2>(a1l, a1h),
        array<vec4<f32>, 2>(a2l, a2h), array<vec4<f32>, 2>(a3l, a3h),
    );
    let b0 = geo_out.w;
    for (var c = 0u; c < OCB; c++) {
        let oc = oc0 + c;
        if oc >= p.out_channels { break; }
        let b = bias[b0 + oc];
        for (var j = 0u; j < PX; j++) {
            let q = q0 + j;
            if q >= out_plane { break; }
            output[out_offset + oc * out_plane + q] = activate(acc[j][c / 4u][c % 4u] + b);
        }
    }
#else
    let ox0 = gid.x * PX;
    let oy = gid.y;
    let oc0 = group * OCB;
    if ox0 >= out_width || oy >= out_height || oc0 >= p.out_channels { return; }

    let plane = in_height * in_width;
    let taps = KERNEL * KERNEL;
    var acc: array<array<vec4<f32>, OCV>, PX>;
    let iy0 = i32(oy * STRIDE) - i32(PAD);
    let ix0 = i32(ox0 * STRIDE) - i32(PAD);
    for (var ic = 0u; ic < p.in_channels; ic++) {
        let in_base = in_offset + ic * plane;
        let w_base = geo_out.z + (group * p.in_channels + ic) * taps * OCV;
        for (var ky = 0u; ky < KERNEL; ky++) {
            let iy = iy0 + i32(ky * DILATION);
            if iy < 0 || iy >= i32(in_height) { continue; }
            let row = in_base + u32(iy) * in_width;
            for (var kx = 0u; kx < KERNEL; kx++) {
                let wi = w_base + (ky * KERNEL + kx) * OCV;
                var w: array<vec4<f32>, OCV>;
                for (var v = 0u; v < OCV; v++) { w[v] = weights[wi + v]; }
                for (var j = 0u; j < PX; j++) {
                    let ix = ix0 + i32(j * STRIDE + kx * DILATION);
                    let inside = ix >= 0 && ix < i32(in_width);
                    let x = select(0.0, input[row + u32(clamp(ix, 0, i32(in_width) - 1))], inside);
                    for (var v = 0u; v < OCV; v++) { acc[j][v] += x * w[v]; }
                }
            }
        }
    }
    let out_plane = out_height * out_width;
    let b0 = geo_out.w;
    for (var v = 0u; v < OCV; v++) {
        let c0 = oc0 + 4u * v;
        if c0 >= p.out_channels { break; }
        let last = p.out_channels - 1u;
        let b = vec4<f32>(
            bias[b0 + min(c0, last)], bias[b0 + min(c0 + 1u, last)],
            bias[b0 + min(c0 + 2u, last)], bias[b0 + min(c0 + 3u, last)],
        );
        for (var j = 0u; j < PX; j++) {
            let ox = ox0 + j;
            if ox >= out_width { break; }
            let r = activate(acc[j][v] + b);
            let base = out_offset + oy * out_width + ox;
            for (var c = 0u; c < 4u; c++) {
                if c0 + c < p.out_channels { output[base + (c0 + c) * out_plane] = r[c]; }
            }
        }
    }
#endif
}
