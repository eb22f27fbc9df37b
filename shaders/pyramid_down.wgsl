// Image pyramid step: 5x5 binomial blur ([1 4 6 4 1]/16 separable, edges clamped) fused
// with 2x decimation. out[y, x] samples the blurred input at (2y, 2x); output size is
// ceil(n / 2). Operates on every channel of a CHW map.

#params in_offset, channels, in_height, in_width, out_offset, out_height, out_width

#bindings uniform p: Params; read input: array<f32>; read_write output: array<f32>

const TAPS = array<f32, 5>(0.0625, 0.25, 0.375, 0.25, 0.0625);

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.z;
    if gid.x >= p.out_width || gid.y >= p.out_height || c >= p.channels { return; }
    let base = p.in_offset + c * p.in_height * p.in_width;
    let cy = i32(gid.y * 2u);
    let cx = i32(gid.x * 2u);
    var sum = 0.0;
    for (var j = 0; j < 5; j++) {
        let y = u32(clamp(cy + j - 2, 0, i32(p.in_height) - 1));
        var row = 0.0;
        for (var i = 0; i < 5; i++) {
            let x = u32(clamp(cx + i - 2, 0, i32(p.in_width) - 1));
            row += TAPS[i] * input[base + y * p.in_width + x];
        }
        sum += TAPS[j] * row;
    }
    output[p.out_offset + (c * p.out_height + gid.y) * p.out_width + gid.x] = sum;
}
