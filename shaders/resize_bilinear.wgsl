// Bilinear resize with align_corners=False (half-pixel centres, source coordinate clamped
// at 0 as PyTorch does, no antialias). For flow fields, channel 0 is multiplied by
// scale_c0 and channel 1 by scale_c1 (u *= W_out/W_in, v *= H_out/H_in); other channels
// and images use 1.

#params in_offset, channels, in_height, in_width, out_offset, out_height, out_width, scale_c0: f32, scale_c1: f32

#bindings uniform p: Params; read input: array<f32>; read_write output: array<f32>

fn source_coord(dst: u32, in_size: u32, out_size: u32) -> f32 {
    let s = (f32(dst) + 0.5) * f32(in_size) / f32(out_size) - 0.5;
    return max(s, 0.0);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.z;
    if gid.x >= p.out_width || gid.y >= p.out_height || c >= p.channels { return; }
    let sx = source_coord(gid.x, p.in_width, p.out_width);
    let sy = source_coord(gid.y, p.in_height, p.out_height);
    let x0 = min(u32(sx), p.in_width - 1u);
    let y0 = min(u32(sy), p.in_height - 1u);
    let x1 = min(x0 + 1u, p.in_width - 1u);
    let y1 = min(y0 + 1u, p.in_height - 1u);
    let ax = sx - f32(x0);
    let ay = sy - f32(y0);
    let base = p.in_offset + c * p.in_height * p.in_width;
    let top = (1.0 - ax) * input[base + y0 * p.in_width + x0] + ax * input[base + y0 * p.in_width + x1];
    let bottom = (1.0 - ax) * input[base + y1 * p.in_width + x0] + ax * input[base + y1 * p.in_width + x1];
    var v = (1.0 - ay) * top + ay * bottom;
    if c == 0u { v *= p.scale_c0; }
    if c == 1u { v *= p.scale_c1; }
    output[p.out_offset + (c * p.out_height + gid.y) * p.out_width + gid.x] = v;
}
