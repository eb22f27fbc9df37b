// TV-L1 warping step (Zach et al. 2007; Sanchez et al., IPOL 2013): linearise the data
// term around the current flow u0. Samples the second image and its gradient at x + u0
// (bilinear, pixel centres at integers) and writes, per pixel,
//   [gx, gy, |g|^2, rho_c] with rho_c = I1(x + u0) - g . u0 - I0(x),
// so that rho(u) = rho_c + g . u. Samples falling outside the image get g = 0 and
// rho_c = 0: no data term there, the smoothness term fills them in.

#params height, width, i0_offset, i1_offset, grad_offset, flow_offset, out_offset

// Bindings, in order: i0: first image; i1: second image; grad1: [dI1/dx, dI1/dy]; flow:
// u0, 2 x H x W; state: 4 x H x W.
#bindings uniform p: Params; read i0: array<f32>; read i1: array<f32>; read grad1: array<f32>; read flow: array<f32>; read_write state: array<f32>

#import plane

// Samples of i1 (`which` 0) or grad1 at a coordinate inside the image.
fn bilinear(buf_offset: u32, sx: f32, sy: f32, which: u32) -> f32 {
    let k = clamped_corners(i32(floor(sx)), i32(floor(sy)), p.width, p.height) + buf_offset;
    let ax = sx - floor(sx);
    let ay = sy - floor(sy);
    if which == 0u {
        return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], ax, ay);
    }
    return lerp2(grad1[k.x], grad1[k.y], grad1[k.z], grad1[k.w], ax, ay);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = plane_pixel(gid, p.width, p.height);
    if !q.inside { return; }
    let u = flow[p.flow_offset + q.index];
    let v = flow[p.flow_offset + q.plane + q.index];
    let sx = f32(q.x) + u;
    let sy = f32(q.y) + v;
    var gx = 0.0;
    var gy = 0.0;
    var rho_c = 0.0;
    if sx >= 0.0 && sy >= 0.0 && sx <= f32(p.width - 1u) && sy <= f32(p.height - 1u) {
        let w1 = bilinear(p.i1_offset, sx, sy, 0u);
        gx = bilinear(p.grad_offset, sx, sy, 1u);
        gy = bilinear(p.grad_offset + q.plane, sx, sy, 1u);
        rho_c = w1 - gx * u - gy * v - i0[p.i0_offset + q.index];
    }
    state[p.out_offset + q.index] = gx;
    state[p.out_offset + q.plane + q.index] = gy;
    state[p.out_offset + 2u * q.plane + q.index] = gx * gx + gy * gy;
    state[p.out_offset + 3u * q.plane + q.index] = rho_c;
}
