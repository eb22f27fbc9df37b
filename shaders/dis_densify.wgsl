// Dense inverse search, stage 3: every pixel averages the vectors of the patches that
// cover it (gathered, not scattered), each weighted by 1 / max(1, |I1(x + u_i) - I0(x)|).
// CPU twin `cpu::dis_densify`: the same patches in the same order.

#params height, width, nx, ny, size, stride, i0_offset, i1_offset, patch_offset, out_offset

// Bindings, in order: patches: the patch state, 3 x ny x nx (its SSD plane is not read);
// result: 2 x H x W.
#bindings uniform p: Params; read i0: array<f32>; read i1: array<f32>; read patches: array<f32>; read_write result: array<f32>

#import plane

fn sample_i1(x: i32, y: i32, ax: f32, ay: f32) -> f32 {
    let k = clamped_corners(x, y, p.width, p.height) + p.i1_offset;
    return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], ax, ay);
}

// The patches covering pixel `q` of an axis of `n` pixels and `count` patches: lo..=hi,
// and (z = 1) the flush last patch when it covers q outside that range.
fn covering(q: u32, count: u32, n: u32) -> vec3<u32> {
    let lo = (max(q + 1u, p.size) - p.size + p.stride - 1u) / p.stride;
    let hi = min(q / p.stride, count - 1u);
    let extra = select(0u, 1u, hi < count - 1u && q >= n - p.size);
    return vec3<u32>(lo, hi, extra);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if x >= p.width || y >= p.height { return; }
    let cy = covering(y, p.ny, p.height);
    let cx = covering(x, p.nx, p.width);
    let np = p.nx * p.ny;
    let i0v = i0[p.i0_offset + y * p.width + x];
    var su = 0.0;
    var sv = 0.0;
    var sw = 0.0;
    let j_end = cy.y + 1u + cy.z;
    let i_end = cx.y + 1u + cx.z;
    for (var jj = cy.x; jj < j_end; jj++) {
        let j = select(jj, p.ny - 1u, jj > cy.y);
        for (var ii = cx.x; ii < i_end; ii++) {
            let i = select(ii, p.nx - 1u, ii > cx.y);
            let at = p.patch_offset + j * p.nx + i;
            let pu = patches[at];
            let pv = patches[at + np];
            let fu = floor(pu);
            let fv = floor(pv);
            let warped = sample_i1(i32(x) + i32(fu), i32(y) + i32(fv), pu - fu, pv - fv);
            let weight = 1.0 / max(abs(warped - i0v), 1.0);
            su += weight * pu;
            sv += weight * pv;
            sw += weight;
        }
    }
    let plane = p.height * p.width;
    result[p.out_offset + y * p.width + x] = su / sw;
    result[p.out_offset + plane + y * p.width + x] = sv / sw;
}
