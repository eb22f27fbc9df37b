// Dense inverse search, stage 1: inverse-compositional Gauss-Newton of every patch of the
// grid (one invocation per patch; CPU twin `cpu::dis_patch_search`, same sums in the same
// order). The template is the patch of i0 at its origin, its gradients (from `grad0`) are
// made mean-free and give the 2x2 Hessian once; each step samples the patch of i1 moved by
// the current vector (one shared bilinear fraction, indices clamped), mean-normalises the
// difference and moves by -H^-1 sum(g d). The result is the evaluated vector of lowest
// SSD, or the start value when that lies farther than the patch size from it, with the SSD
// of the vector kept (the propagation compares against it and need not evaluate it again).

override PATCH: u32 = 8u;                 // patch side, one of cpu::PATCH_SIZES

#params height, width, nx, ny, stride, iterations, i0_offset, g0_offset, i1_offset, init_offset, init_height, init_width, init_factor: f32, has_init, out_offset

// Bindings, in order: i0: first image; grad0: its gradient, 2 x H x W; i1: second image;
// init: start flow, 2 x Hi x Wi; result: the patch state, 3 x ny x nx (u, v, SSD).
#bindings uniform p: Params; read i0: array<f32>; read grad0: array<f32>; read i1: array<f32>; read init: array<f32>; read_write result: array<f32>

#import patch

// The start flow at a real coordinate, clamped into it first (cpu::sample_at).
fn sample_init(channel: u32, sx_in: f32, sy_in: f32) -> f32 {
    let w = p.init_width;
    let h = p.init_height;
    let sx = clamp(sx_in, 0.0, f32(w - 1u));
    let sy = clamp(sy_in, 0.0, f32(h - 1u));
    let fx = floor(sx);
    let fy = floor(sy);
    let k = clamped_corners(i32(fx), i32(fy), w, h) + (p.init_offset + channel * w * h);
    return lerp2(init[k.x], init[k.y], init[k.z], init[k.w], sx - fx, sy - fy);
}

// (SSD, sum gx d, sum gy d) of the mean-normalised difference at (u, v).
fn evaluate(ox: u32, oy: u32, u: f32, v: f32, mgx: f32, mgy: f32) -> vec3<f32> {
    let md = patch_difference(ox, oy, u, v);
    let plane = p.height * p.width;
    var ssd: Columns;
    var bx: Columns;
    var by: Columns;
    for (var r = 0u; r < PATCH; r++) {
        for (var c = 0u; c < PATCH; c++) {
            let at = p.g0_offset + (oy + r) * p.width + ox + c;
            let e = diff[r * PATCH + c] - md;
            ssd[c] += e * e;
            bx[c] += (grad0[at] - mgx) * e;
            by[c] += (grad0[plane + at] - mgy) * e;
        }
    }
    return vec3<f32>(total(ssd), total(bx), total(by));
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let px = gid.x;
    let py = gid.y;
    if px >= p.nx || py >= p.ny { return; }
    let ox = patch_origin(px, p.width);
    let oy = patch_origin(py, p.height);
    let half = (f32(PATCH) - 1.0) * 0.5;
    var u = 0.0;
    var v = 0.0;
    if p.has_init != 0u {
        let sx = (f32(ox) + half) / p.init_factor;
        let sy = (f32(oy) + half) / p.init_factor;
        u = sample_init(0u, sx, sy) * p.init_factor;
        v = sample_init(1u, sx, sy) * p.init_factor;
    }

    let plane = p.height * p.width;
    let inv_n = 1.0 / f32(PATCH * PATCH);
    var sgx: Columns;
    var sgy: Columns;
    for (var r = 0u; r < PATCH; r++) {
        for (var c = 0u; c < PATCH; c++) {
            let at = p.g0_offset + (oy + r) * p.width + ox + c;
            sgx[c] += grad0[at];
            sgy[c] += grad0[plane + at];
        }
    }
    let mgx = total(sgx) * inv_n;
    let mgy = total(sgy) * inv_n;
    var cxx: Columns;
    var cxy: Columns;
    var cyy: Columns;
    for (var r = 0u; r < PATCH; r++) {
        for (var c = 0u; c < PATCH; c++) {
            let at = p.g0_offset + (oy + r) * p.width + ox + c;
            let gx = grad0[at] - mgx;
            let gy = grad0[plane + at] - mgy;
            cxx[c] += gx * gx;
            cxy[c] += gx * gy;
            cyy[c] += gy * gy;
        }
    }
    var hxx = total(cxx);
    let hxy = total(cxy);
    var hyy = total(cyy);
    let damping = 1e-3 * (hxx + hyy) + 1.0;
    hxx += damping;
    hyy += damping;
    let det = hxx * hyy - hxy * hxy;

    var first = evaluate(ox, oy, u, v, mgx, mgy);
    var best_ssd = first.x;
    var bx = first.y;
    var by = first.z;
    var best_u = u;
    var best_v = v;
    let start_u = u;
    let start_v = v;
    for (var it = 0u; it < p.iterations; it++) {
        let du = (hyy * bx - hxy * by) / det;
        let dv = (hxx * by - hxy * bx) / det;
        u -= du;
        v -= dv;
        let e = evaluate(ox, oy, u, v, mgx, mgy);
        if e.x < best_ssd {
            best_ssd = e.x;
            best_u = u;
            best_v = v;
        }
        bx = e.y;
        by = e.z;
        if du * du + dv * dv < 1e-4 { break; }
    }
    let moved = (best_u - start_u) * (best_u - start_u) + (best_v - start_v) * (best_v - start_v);
    if moved > f32(PATCH * PATCH) {
        best_u = start_u;
        best_v = start_v;
        best_ssd = first.x;
    }
    let cell = py * p.nx + px;
    let cells = p.nx * p.ny;
    result[p.out_offset + cell] = best_u;
    result[p.out_offset + cells + cell] = best_v;
    result[p.out_offset + 2u * cells + cell] = best_ssd;
}
