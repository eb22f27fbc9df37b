// 2-D convolution, NCHW (batch 1), any kernel / stride / padding / dilation, bias and a
// fused activation. Input and output are element offsets into larger buffers, so a conv
// can read a channel range and write a channel range (dense blocks, branch concat).
// `input` is declared read_write although the shader only loads from it: wgpu forbids
// binding one buffer as read-only and read-write storage in the same dispatch, and a
// PWC-Net dense-block conv reads and writes (disjoint) channel ranges of ONE buffer.
// Each invocation computes one output pixel for 4 consecutive output channels; weights
// are pre-packed on the host as [oc/4][ic][kh][kw] vec4 so every invocation of a
// workgroup reads the same weight address (broadcast).

struct Params {
    in_offset: u32, in_channels: u32, in_height: u32, in_width: u32,
    out_offset: u32, out_channels: u32, out_height: u32, out_width: u32,
    kernel_h: u32, kernel_w: u32, stride_y: u32, stride_x: u32,
    pad_y: u32, pad_x: u32, dilation_y: u32, dilation_x: u32,
    activation: u32, slope: f32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> input: array<f32>;
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> output: array<f32>;

fn activate(v: vec4<f32>) -> vec4<f32> {
    if p.activation == 1u { return max(v, vec4<f32>(0.0)); }
    if p.activation == 2u { return select(v * p.slope, v, v >= vec4<f32>(0.0)); }
    return v;
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x;
    let oy = gid.y;
    let group = gid.z;
    let oc0 = group * 4u;
    if ox >= p.out_width || oy >= p.out_height || oc0 >= p.out_channels { return; }

    let plane = p.in_height * p.in_width;
    let taps = p.kernel_h * p.kernel_w;
    var acc = vec4<f32>(0.0);
    let iy0 = i32(oy * p.stride_y) - i32(p.pad_y);
    let ix0 = i32(ox * p.stride_x) - i32(p.pad_x);
    for (var ic = 0u; ic < p.in_channels; ic++) {
        let in_base = p.in_offset + ic * plane;
        let w_base = (group * p.in_channels + ic) * taps;
        for (var ky = 0u; ky < p.kernel_h; ky++) {
            let iy = iy0 + i32(ky * p.dilation_y);
            if iy < 0 || iy >= i32(p.in_height) { continue; }
            let row = in_base + u32(iy) * p.in_width;
            for (var kx = 0u; kx < p.kernel_w; kx++) {
                let ix = ix0 + i32(kx * p.dilation_x);
                if ix < 0 || ix >= i32(p.in_width) { continue; }
                acc += input[row + u32(ix)] * weights[w_base + ky * p.kernel_w + kx];
            }
        }
    }
    let bias4 = vec4<f32>(
        bias[min(oc0, p.out_channels - 1u)],
        bias[min(oc0 + 1u, p.out_channels - 1u)],
        bias[min(oc0 + 2u, p.out_channels - 1u)],
        bias[min(oc0 + 3u, p.out_channels - 1u)],
    );
    let v = activate(acc + bias4);
    let out_plane = p.out_height * p.out_width;
    let out_base = p.out_offset + oy * p.out_width + ox;
    for (var j = 0u; j < 4u; j++) {
        if oc0 + j < p.out_channels {
            output[out_base + (oc0 + j) * out_plane] = v[j];
        }
    }
}
