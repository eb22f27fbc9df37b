// Image gradient by central differences (one-sided at the borders):
// out[0] = dI/dx, out[1] = dI/dy, for a single-channel H x W image.

#params in_offset, height, width, out_offset

#bindings uniform p: Params; read image: array<f32>; read_write output: array<f32>

fn at(x: u32, y: u32) -> f32 {
    return image[p.in_offset + y * p.width + x];
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if x >= p.width || y >= p.height { return; }
    let x0 = select(x - 1u, 0u, x == 0u);
    let x1 = min(x + 1u, p.width - 1u);
    let y0 = select(y - 1u, 0u, y == 0u);
    let y1 = min(y + 1u, p.height - 1u);
    let gx = (at(x1, y) - at(x0, y)) / f32(max(x1 - x0, 1u));
    let gy = (at(x, y1) - at(x, y0)) / f32(max(y1 - y0, 1u));
    let plane = p.height * p.width;
    output[p.out_offset + y * p.width + x] = gx;
    output[p.out_offset + plane + y * p.width + x] = gy;
}
