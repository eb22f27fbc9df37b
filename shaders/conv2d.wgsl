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

override KERNEL: u32 = 3u;
override STRIDE: u32 = 1u;
override DILATION: u32 = 1u;
override PAD: u32 = 1u;
// 0 none, 1 ReLU, 2 LeakyReLU(SLOPE).
override ACTIVATION: u32 = 0u;
override SLOPE: f32 = 0.1;

const PX: u32 = 4u;
const OCV: u32 = 2u;
const OCB: u32 = 8u;

const MAX_PROBLEMS: u32 = 4u;

struct Params {
    in_channels: u32, out_channels: u32, count: u32, groups: u32,
    // Problem b: [2b] = (in_offset, in_height, in_width, out_offset),
    // [2b + 1] = (out_height, out_width, weight offset in vec4s, bias offset).
    problems: array<vec4<u32>, 8>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> input: array<f32>;
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> output: array<f32>;

fn activate(v: vec4<f32>) -> vec4<f32> {
    if ACTIVATION == 1u { return max(v, vec4<f32>(0.0)); }
    if ACTIVATION == 2u { return select(v * SLOPE, v, v >= vec4<f32>(0.0)); }
    return v;
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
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
}
