// Average pooling with zero padding counted in the divisor (k*k, PyTorch's
// count_include_pad=True) and floor output sizes. Element offsets on both sides let the
// result land directly in a concatenated feature vector.

struct Params {
    in_offset: u32, channels: u32, in_height: u32, in_width: u32,
    out_offset: u32, out_height: u32, out_width: u32, kernel: u32,
    stride: u32, pad: u32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read_write> output: array<f32>;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x;
    let oy = gid.y;
    let c = gid.z;
    if ox >= p.out_width || oy >= p.out_height || c >= p.channels { return; }
    let base = p.in_offset + c * p.in_height * p.in_width;
    let y0 = i32(oy * p.stride) - i32(p.pad);
    let x0 = i32(ox * p.stride) - i32(p.pad);
    var sum = 0.0;
    for (var ky = 0u; ky < p.kernel; ky++) {
        let y = y0 + i32(ky);
        if y < 0 || y >= i32(p.in_height) { continue; }
        for (var kx = 0u; kx < p.kernel; kx++) {
            let x = x0 + i32(kx);
            if x < 0 || x >= i32(p.in_width) { continue; }
            sum += input[base + u32(y) * p.in_width + u32(x)];
        }
    }
    let out_index = p.out_offset + (c * p.out_height + oy) * p.out_width + ox;
    output[out_index] = sum / f32(p.kernel * p.kernel);
}
