// CBAM spatial gate: s = sigmoid(conv7x7([mean, max]) + bias) per pixel (2 -> 1 channel,
// zero padding k/2), then out[c, y, x] = s[y, x] * in[c, y, x] for every channel.
// One invocation per pixel: the gate is computed once and applied to all channels.

struct Params {
    in_offset: u32, channels: u32, height: u32, width: u32,
    out_offset: u32, kernel: u32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> pooled: array<f32>;
@group(0) @binding(3) var<storage, read> weight: array<f32>; // [1, 2, k, k]
@group(0) @binding(4) var<storage, read> bias: array<f32>;   // [1]
@group(0) @binding(5) var<storage, read_write> output: array<f32>;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= p.width || gid.y >= p.height { return; }
    let plane = p.height * p.width;
    let half = i32(p.kernel / 2u);
    var z = bias[0];
    for (var ch = 0u; ch < 2u; ch++) {
        for (var ky = 0u; ky < p.kernel; ky++) {
            let y = i32(gid.y) + i32(ky) - half;
            if y < 0 || y >= i32(p.height) { continue; }
            for (var kx = 0u; kx < p.kernel; kx++) {
                let x = i32(gid.x) + i32(kx) - half;
                if x < 0 || x >= i32(p.width) { continue; }
                z += weight[(ch * p.kernel + ky) * p.kernel + kx]
                    * pooled[ch * plane + u32(y) * p.width + u32(x)];
            }
        }
    }
    let s = 1.0 / (1.0 + exp(-z));
    let pix = gid.y * p.width + gid.x;
    for (var c = 0u; c < p.channels; c++) {
        output[p.out_offset + c * plane + pix] = input[p.in_offset + c * plane + pix] * s;
    }
}
