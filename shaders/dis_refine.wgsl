// Dense inverse search, stage 4: one linearisation of the variational refinement and
// `sweeps` sweeps of its increment, Jacobi or (relaxation > 0) red-black over-relaxed, sweep
// k moving only the pixels with x + y + k even (CPU twin `cpu::dis_refine`, the same terms
// in the same order). A workgroup owns a 16x16 tile and works on the tile grown by `sweeps`
// pixels on every side: the data terms and smoothness weights are pointwise in the input
// flow, and a sweep moves information by one pixel, so after `sweeps` sweeps the tile's
// increments are those of the whole-image sweeps (the ring around it is discarded). The
// ring is recomputed by each workgroup, so the tile is as large as 256 invocations make
// it: 32x32 cells for 16x16 results (an 8x8 tile did 9 cells' work per result). Only the
// increments and the smoothness weights are shared (12 KB); each invocation keeps the 2x2
// systems of its own cells.

const TILE: u32 = 16u;
const INVOCATIONS: u32 = 256u;                     // TILE^2
const MAX_SWEEPS: u32 = 8u;                        // gpu::MAX_REFINE_SWEEPS
const MAX_SIDE: u32 = 32u;                         // TILE + 2 MAX_SWEEPS
const MAX_CELLS: u32 = 1024u;                      // MAX_SIDE^2
const CELLS_PER_INVOCATION: u32 = 4u;              // MAX_CELLS / INVOCATIONS
const ZETA2: f32 = 0.01;                           // cpu::REFINE_ZETA2
const EPS2: f32 = 1e-6;                            // cpu::REFINE_EPS2

#params height, width, sweeps, i0_offset, g0_offset, i1_offset, g1_offset, flow_offset, out_offset, delta: f32, gamma: f32, alpha: f32, relaxation: f32

// Bindings, in order: flow: 2 x H x W; result: flow + increment.
#bindings uniform p: Params; read i0: array<f32>; read grad0: array<f32>; read i1: array<f32>; read grad1: array<f32>; read flow: array<f32>; read_write result: array<f32>

var<workgroup> inc_u: array<f32, MAX_CELLS>;
var<workgroup> inc_v: array<f32, MAX_CELLS>;
var<workgroup> edge_weight: array<f32, MAX_CELLS>;

// Bilinear samples at (x, y) + fraction, indices clamped (cpu::dis_ops's one rule).
#import plane

fn sample_i1(x: i32, y: i32, ax: f32, ay: f32) -> f32 {
    let k = clamped_corners(x, y, p.width, p.height) + p.i1_offset;
    return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], ax, ay);
}

fn sample_g1(channel: u32, x: i32, y: i32, ax: f32, ay: f32) -> f32 {
    let k = clamped_corners(x, y, p.width, p.height) + (p.g1_offset + channel * p.width * p.height);
    return lerp2(grad1[k.x], grad1[k.y], grad1[k.z], grad1[k.w], ax, ay);
}

fn robust(strength: f32, gx: f32, gy: f32, z: f32) -> f32 {
    let norm = gx * gx + gy * gy + ZETA2;
    return 0.5 * strength / sqrt(z * z / norm + EPS2) / norm;
}

// A cell index, clamped into the workgroup arrays (both sides of a select are evaluated).
fn cell_at(i: i32) -> u32 { return u32(clamp(i, 0, i32(MAX_CELLS) - 1)); }

fn flow_u(x: u32, y: u32) -> f32 { return flow[p.flow_offset + y * p.width + x]; }
fn flow_v(x: u32, y: u32) -> f32 { return flow[p.flow_offset + p.width * p.height + y * p.width + x]; }

// The linearised data term at pixel (x, y): A11, A12, A22, b1, b2 (`refine_derivatives` and `data_system` in cpu::dis_ops).
fn data_term(x: u32, y: u32) -> array<f32, 5> {
    let u = flow_u(x, y);
    let v = flow_v(x, y);
    let fu = floor(u);
    let fv = floor(v);
    let ax = u - fu;
    let ay = v - fv;
    let sx = i32(x) + i32(fu);
    let sy = i32(y) + i32(fv);
    let at = y * p.width + x;
    let plane = p.width * p.height;
    let i0v = i0[p.i0_offset + at];
    let i0x = grad0[p.g0_offset + at];
    let i0y = grad0[p.g0_offset + plane + at];
    let wx = sample_g1(0u, sx, sy, ax, ay);
    let wy = sample_g1(1u, sx, sy, ax, ay);
    let iz = sample_i1(sx, sy, ax, ay) - i0v;
    let ix = 0.5 * (wx + i0x);
    let iy = 0.5 * (wy + i0y);
    let ixx = 0.5 * (sample_g1(0u, sx + 1, sy, ax, ay) - sample_g1(0u, sx - 1, sy, ax, ay));
    let iyy = 0.5 * (sample_g1(1u, sx, sy + 1, ax, ay) - sample_g1(1u, sx, sy - 1, ax, ay));
    let ixy = 0.25 * ((sample_g1(0u, sx, sy + 1, ax, ay) - sample_g1(0u, sx, sy - 1, ax, ay))
        + (sample_g1(1u, sx + 1, sy, ax, ay) - sample_g1(1u, sx - 1, sy, ax, ay)));
    let ixz = wx - i0x;
    let iyz = wy - i0y;
    let wb = robust(p.delta, ix, iy, iz);
    let wgx = robust(p.gamma, ixx, ixy, ixz);
    let wgy = robust(p.gamma, ixy, iyy, iyz);
    return array<f32, 5>(
        wb * ix * ix + wgx * ixx * ixx + wgy * ixy * ixy,
        wb * ix * iy + wgx * ixx * ixy + wgy * ixy * iyy,
        wb * iy * iy + wgx * ixy * ixy + wgy * iyy * iyy,
        -(wb * ix * iz + wgx * ixx * ixz + wgy * ixy * iyz),
        -(wb * iy * iz + wgx * ixy * ixz + wgy * iyy * iyz));
}

// alpha/2 / sqrt(|grad u|^2 + |grad v|^2 + eps^2), forward differences (cpu::smoothness_weight).
fn smoothness_weight(x: u32, y: u32) -> f32 {
    var ux = 0.0;
    var vx = 0.0;
    var uy = 0.0;
    var vy = 0.0;
    if x + 1u < p.width {
        ux = flow_u(x + 1u, y) - flow_u(x, y);
        vx = flow_v(x + 1u, y) - flow_v(x, y);
    }
    if y + 1u < p.height {
        uy = flow_u(x, y + 1u) - flow_u(x, y);
        vy = flow_v(x, y + 1u) - flow_v(x, y);
    }
    return 0.5 * p.alpha / sqrt(ux * ux + uy * uy + vx * vx + vy * vy + EPS2);
}

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) tid: u32) {
    let k = p.sweeps;
    let side = TILE + 2u * k;
    let cells = side * side;
    let x0 = i32(wg.x * TILE) - i32(k);
    let y0 = i32(wg.y * TILE) - i32(k);
    var systems: array<array<f32, 5>, CELLS_PER_INVOCATION>;
    for (var j = 0u; j < CELLS_PER_INVOCATION; j++) {
        let cell = tid + INVOCATIONS * j;
        if cell >= cells { break; }
        let gx = x0 + i32(cell % side);
        let gy = y0 + i32(cell / side);
        var s = 0.0;
        if gx >= 0 && gy >= 0 && gx < i32(p.width) && gy < i32(p.height) {
            systems[j] = data_term(u32(gx), u32(gy));
            s = smoothness_weight(u32(gx), u32(gy));
        }
        edge_weight[cell] = s;
        inc_u[cell] = 0.0;
        inc_v[cell] = 0.0;
    }
    workgroupBarrier();

    var next_u: array<f32, CELLS_PER_INVOCATION>;
    var next_v: array<f32, CELLS_PER_INVOCATION>;
    for (var sweep = 0u; sweep < k; sweep++) {
        for (var j = 0u; j < CELLS_PER_INVOCATION; j++) {
            let cell = tid + INVOCATIONS * j;
            if cell >= cells { break; }
            let lx = cell % side;
            let ly = cell / side;
            let gx = x0 + i32(lx);
            let gy = y0 + i32(ly);
            next_u[j] = 0.0;
            next_v[j] = 0.0;
            if gx < 0 || gy < 0 || gx >= i32(p.width) || gy >= i32(p.height) { continue; }
            let x = u32(gx);
            let y = u32(gy);
            let uc = flow_u(x, y);
            let vc = flow_v(x, y);
            // Neighbours in the order left, right, above, below; an edge out of the image
            // has weight 0, one out of the grown tile (its ring, discarded) reads 0.
            let has_l = x > 0u;
            let has_r = x + 1u < p.width;
            let has_u = y > 0u;
            let has_d = y + 1u < p.height;
            let in_l = lx > 0u;
            let in_r = lx + 1u < side;
            let in_u = ly > 0u;
            let in_d = ly + 1u < side;
            let wl = select(0.0, select(0.0, edge_weight[cell_at(i32(cell) - 1)], in_l), has_l);
            let wr = select(0.0, edge_weight[cell], has_r);
            let wu = select(0.0, select(0.0, edge_weight[cell_at(i32(cell) - i32(side))], in_u), has_u);
            let wd = select(0.0, edge_weight[cell], has_d);
            let xl = select(x, x - 1u, has_l);
            let xr = select(x, x + 1u, has_r);
            let ya = select(y, y - 1u, has_u);
            let yb = select(y, y + 1u, has_d);
            let dul = select(0.0, inc_u[cell_at(i32(cell) - 1)], in_l);
            let dvl = select(0.0, inc_v[cell_at(i32(cell) - 1)], in_l);
            let dur = select(0.0, inc_u[cell_at(i32(cell) + 1)], in_r);
            let dvr = select(0.0, inc_v[cell_at(i32(cell) + 1)], in_r);
            let duu = select(0.0, inc_u[cell_at(i32(cell) - i32(side))], in_u);
            let dvu = select(0.0, inc_v[cell_at(i32(cell) - i32(side))], in_u);
            let dud = select(0.0, inc_u[cell_at(i32(cell) + i32(side))], in_d);
            let dvd = select(0.0, inc_v[cell_at(i32(cell) + i32(side))], in_d);
            let sys = systems[j];
            var sum = wl;
            var ru = sys[3] + wl * (flow_u(xl, y) + dul - uc);
            var rv = sys[4] + wl * (flow_v(xl, y) + dvl - vc);
            sum += wr;
            ru += wr * (flow_u(xr, y) + dur - uc);
            rv += wr * (flow_v(xr, y) + dvr - vc);
            sum += wu;
            ru += wu * (flow_u(x, ya) + duu - uc);
            rv += wu * (flow_v(x, ya) + dvu - vc);
            sum += wd;
            ru += wd * (flow_u(x, yb) + dud - uc);
            rv += wd * (flow_v(x, yb) + dvd - vc);
            let m11 = sys[0] + sum;
            let m12 = sys[1];
            let m22 = sys[2] + sum;
            let det = m11 * m22 - m12 * m12;
            let inv = select(0.0, 1.0 / det, abs(det) >= 1e-20);
            var nu = (m22 * ru - m12 * rv) * inv;
            var nv = (m11 * rv - m12 * ru) * inv;
            if p.relaxation > 0.0 {
                // Red-black: this sweep's colour moves, over-relaxed; the other keeps its
                // value (cpu::dis_ops::relax_row).
                let du = inc_u[cell];
                let dv = inc_v[cell];
                let moves = ((x + y + sweep) & 1u) == 0u;
                nu = select(du, du + p.relaxation * (nu - du), moves);
                nv = select(dv, dv + p.relaxation * (nv - dv), moves);
            }
            next_u[j] = nu;
            next_v[j] = nv;
        }
        workgroupBarrier();
        for (var j = 0u; j < CELLS_PER_INVOCATION; j++) {
            let cell = tid + INVOCATIONS * j;
            if cell >= cells { break; }
            inc_u[cell] = next_u[j];
            inc_v[cell] = next_v[j];
        }
        workgroupBarrier();
    }

    // The tile itself: flow + increment.
    let lx = tid % TILE + k;
    let ly = tid / TILE + k;
    let gx = x0 + i32(lx);
    let gy = y0 + i32(ly);
    if gx >= i32(p.width) || gy >= i32(p.height) { return; }
    let cell = ly * side + lx;
    let x = u32(gx);
    let y = u32(gy);
    let at = y * p.width + x;
    result[p.out_offset + at] = flow_u(x, y) + inc_u[cell];
    result[p.out_offset + p.width * p.height + at] = flow_v(x, y) + inc_v[cell];
}
