// Backward warp (PWC-Net): out[c, y, x] = bilinear(input[c], x + s*u, y + s*v) with pixel
// centres at integer coordinates (align_corners=True), zero outside; then the pixel is
// zeroed for all channels unless the in-bounds corner weights sum to more than 0.999.

#params in_offset, channels, height, width, flow_offset, out_offset, flow_scale: f32

#bindings uniform p: Params; read input: array<f32>; read flow: array<f32>; read_write output: array<f32>

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= p.width || gid.y >= p.height { return; }
    let plane = p.height * p.width;
    let pix = gid.y * p.width + gid.x;
    let sx = f32(gid.x) + p.flow_scale * flow[p.flow_offset + pix];
    let sy = f32(gid.y) + p.flow_scale * flow[p.flow_offset + plane + pix];
    let fx = floor(sx);
    let fy = floor(sy);
    let ax = sx - fx;
    let ay = sy - fy;
    let x0 = i32(fx);
    let y0 = i32(fy);
    let w = array<f32, 4>((1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay);
    let cx = array<i32, 4>(x0, x0 + 1, x0, x0 + 1);
    let cy = array<i32, 4>(y0, y0, y0 + 1, y0 + 1);
    var inside = array<bool, 4>(false, false, false, false);
    var weight_sum = 0.0;
    for (var k = 0u; k < 4u; k++) {
        inside[k] = cx[k] >= 0 && cx[k] < i32(p.width) && cy[k] >= 0 && cy[k] < i32(p.height);
        if inside[k] { weight_sum += w[k]; }
    }
    let valid = weight_sum > 0.999;
    for (var c = 0u; c < p.channels; c++) {
        var v = 0.0;
        if valid {
            let base = p.in_offset + c * plane;
            for (var k = 0u; k < 4u; k++) {
                if inside[k] {
                    v += w[k] * input[base + u32(cy[k]) * p.width + u32(cx[k])];
                }
            }
        }
        output[p.out_offset + c * plane + pix] = v;
    }
}
