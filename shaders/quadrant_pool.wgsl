// DeepAVO's quadrant split fused with the branch GAP: reads the full 2xHxW flow once and
// writes the four average-pooled quadrants (TL, TR, BL, BR), quadrant q at out_offset[q].
// The split is at floor(H/2), floor(W/2); pooling counts padding in the divisor (k*k).
// The pool's kernel, stride and padding are `override` constants, so the window loops have
// constant trip counts and unroll.

override KERNEL: u32 = 4u;
override STRIDE: u32 = 4u;
override PAD: u32 = 2u;

// per quadrant: (row0, col0, rows, cols)
// per quadrant: (out_height, out_width, out_offset, 0)
#params in_offset, height, width, region: array<vec4<u32>, 4>, pooled: array<vec4<u32>, 4>

#bindings uniform p: Params; read flow: array<f32>; read_write output: array<f32>

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.z / 2u;
    let c = gid.z % 2u;
    let region = p.region[q];
    let pooled = p.pooled[q];
    let ox = gid.x;
    let oy = gid.y;
    if ox >= pooled.y || oy >= pooled.x { return; }
    let plane = p.in_offset + c * p.height * p.width;
    let y0 = i32(oy * STRIDE) - i32(PAD);
    let x0 = i32(ox * STRIDE) - i32(PAD);
    var sum = 0.0;
    for (var ky = 0u; ky < KERNEL; ky++) {
        let y = y0 + i32(ky);
        if y < 0 || y >= i32(region.z) { continue; }
        for (var kx = 0u; kx < KERNEL; kx++) {
            let x = x0 + i32(kx);
            if x < 0 || x >= i32(region.w) { continue; }
            sum += flow[plane + (region.x + u32(y)) * p.width + region.y + u32(x)];
        }
    }
    let out_index = pooled.z + (c * pooled.x + oy) * pooled.y + ox;
    output[out_index] = sum / f32(KERNEL * KERNEL);
}
