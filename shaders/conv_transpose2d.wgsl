// Transposed 2-D convolution (PyTorch ConvTranspose2d semantics, batch 1):
// out[o, s*iy - pad + ky, s*ix - pad + kx] += in[i, iy, ix] * w[i, o, ky, kx], plus bias[o].
// Written as a gather: each invocation owns one output pixel and 4 output channels.
// Weights are packed on the host as [oc/4][ic][kh][kw] vec4 (same packing as conv2d).

#params in_offset, in_channels, in_height, in_width, out_offset, out_channels, out_height, out_width, kernel, stride, pad

#bindings uniform p: Params; read input: array<f32>; read weights: array<vec4<f32>>; read bias: array<f32>; read_write output: array<f32>

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ox = gid.x;
    let oy = gid.y;
    let group = gid.z;
    let oc0 = group * 4u;
    if ox >= p.out_width || oy >= p.out_height || oc0 >= p.out_channels { return; }

    let plane = p.in_height * p.in_width;
    let taps = p.kernel * p.kernel;
    let s = i32(p.stride);
    var acc = vec4<f32>(0.0);
    for (var ky = 0u; ky < p.kernel; ky++) {
        let ty = i32(oy + p.pad) - i32(ky);
        if ty < 0 || ty % s != 0 { continue; }
        let iy = ty / s;
        if iy >= i32(p.in_height) { continue; }
        for (var kx = 0u; kx < p.kernel; kx++) {
            let tx = i32(ox + p.pad) - i32(kx);
            if tx < 0 || tx % s != 0 { continue; }
            let ix = tx / s;
            if ix >= i32(p.in_width) { continue; }
            let pix = u32(iy) * p.in_width + u32(ix);
            for (var ic = 0u; ic < p.in_channels; ic++) {
                let w = weights[(group * p.in_channels + ic) * taps + ky * p.kernel + kx];
                acc += input[p.in_offset + ic * plane + pix] * w;
            }
        }
    }
    let out_plane = p.out_height * p.out_width;
    let out_base = p.out_offset + oy * p.out_width + ox;
    for (var j = 0u; j < 4u; j++) {
        if oc0 + j < p.out_channels {
            output[out_base + (oc0 + j) * out_plane] = acc[j] + bias[oc0 + j];
        }
    }
}
