// Dense inverse search, optional last stage: a windowed Gauss-Newton (Lucas-Kanade) step of
// every vector at full resolution (CPU twin `cpu::dis_lucas_kanade`, the same terms in the
// same order). The flow is read from the finest solved level and upsampled as it is read
// (`flow_upsample`'s taps; factor 1 reads a full-resolution flow). Each pixel's increment
// minimises the squared brightness and (weighted by gamma) gradient differences between
// frame 0 and frame 1 warped by the flow over the (2 radius + 1)^2 window around it, with
// `damping` added to the window's Hessian, each component limited to LIMIT; frame 1 is
// warped first and then differenced. A workgroup owns a 16x16 tile and makes the products
// of the tile grown by the radius on every side (zeros outside the frame, in frame 0's
// two-pixel border, and for the residuals of a pixel whose footprint in frame 1 leaves the
// frame), then sums each window from them.

const TILE: u32 = 16u;
const INVOCATIONS: u32 = 256u;                     // TILE^2
const MAX_RADIUS: u32 = 3u;                        // cpu::LucasKanadeStep::MAX_RADIUS
const MAX_SIDE: u32 = 22u;                         // TILE + 2 MAX_RADIUS
const MAX_CELLS: u32 = 484u;                       // MAX_SIDE^2
const CELLS_PER_INVOCATION: u32 = 2u;              // ceil(MAX_CELLS / INVOCATIONS)
const LIMIT: f32 = 0.5;                            // cpu::LucasKanadeStep::LIMIT

#params height, width, radius, flow_offset, flow_height, flow_width, factor: f32, i0_offset, i1_offset, out_offset, damping: f32, gamma: f32

// Bindings, in order: flow: 2 x Hf x Wf; result: 2 x H x W.
#bindings uniform p: Params; read i0: array<f32>; read i1: array<f32>; read flow: array<f32>; read_write result: array<f32>

var<workgroup> t11: array<f32, MAX_CELLS>;
var<workgroup> t12: array<f32, MAX_CELLS>;
var<workgroup> t22: array<f32, MAX_CELLS>;
var<workgroup> tb1: array<f32, MAX_CELLS>;
var<workgroup> tb2: array<f32, MAX_CELLS>;

#import plane

// Channel `ch` of the flow at pixel (x, y), upsampled (`cpu::flow_upsample`'s rule).
fn flow_at(ch: u32, x: u32, y: u32) -> f32 {
    let w = p.flow_width;
    let h = p.flow_height;
    let t = upsample_taps(x, y, p.factor, w, h);
    let k = t.corners + (p.flow_offset + ch * w * h);
    return lerp2(flow[k.x], flow[k.y], flow[k.z], flow[k.w], t.fraction.x, t.fraction.y) * p.factor;
}

fn f0(x: u32, y: u32) -> f32 { return i0[p.i0_offset + y * p.width + x]; }

// Frame 1 sampled bilinearly at pixel (x, y) + (u, v), indices clamped (`cpu::sample`).
fn warped_with(x: u32, y: u32, u: f32, v: f32) -> f32 {
    let fu = floor(u);
    let fv = floor(v);
    let k = clamped_corners(i32(x) + i32(fu), i32(y) + i32(fv), p.width, p.height) + p.i1_offset;
    return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], u - fu, v - fv);
}

fn warped(x: u32, y: u32) -> f32 { return warped_with(x, y, flow_at(0u, x, y), flow_at(1u, x, y)); }

// Pixel (x, y)'s products [A11, A12, A22, b1, b2] (`lucas_kanade_row` in cpu::dis_ops).
fn products(x: u32, y: u32) -> array<f32, 5> {
    if x < 2u || y < 2u || x + 2u >= p.width || y + 2u >= p.height {
        return array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
    }
    let c = f0(x, y);
    let gx = (f0(x + 1u, y) - f0(x - 1u, y)) * 0.5;
    let gy = (f0(x, y + 1u) - f0(x, y - 1u)) * 0.5;
    let gxx = ((f0(x + 2u, y) - c) * 0.5 - (c - f0(x - 2u, y)) * 0.5) * 0.5;
    let gxy = ((f0(x + 1u, y + 1u) - f0(x - 1u, y + 1u)) * 0.5 - (f0(x + 1u, y - 1u) - f0(x - 1u, y - 1u)) * 0.5) * 0.5;
    let gyx = ((f0(x + 1u, y + 1u) - f0(x + 1u, y - 1u)) * 0.5 - (f0(x - 1u, y + 1u) - f0(x - 1u, y - 1u)) * 0.5) * 0.5;
    let gyy = ((f0(x, y + 2u) - c) * 0.5 - (c - f0(x, y - 2u)) * 0.5) * 0.5;
    // Frame 1 warped at this pixel and its four neighbours (each by its own vector), the
    // warped frame's central differences; no residual where this pixel's footprint leaves
    // the frame (false for a vector that is not finite too).
    let u = flow_at(0u, x, y);
    let v = flow_at(1u, x, y);
    let sxf = f32(x) + floor(u);
    let syf = f32(y) + floor(v);
    var r0 = 0.0;
    var r1 = 0.0;
    var r2 = 0.0;
    if sxf >= 0.0 && sxf <= f32(p.width) - 2.0 && syf >= 0.0 && syf <= f32(p.height) - 2.0 {
        let wgx = (warped(x + 1u, y) - warped(x - 1u, y)) * 0.5;
        let wgy = (warped(x, y + 1u) - warped(x, y - 1u)) * 0.5;
        r0 = warped_with(x, y, u, v) - c;
        r1 = wgx - gx;
        r2 = wgy - gy;
    }
    let g = p.gamma;
    return array<f32, 5>(
        gx * gx + g * (gxx * gxx + gyx * gyx),
        gx * gy + g * (gxx * gxy + gyx * gyy),
        gy * gy + g * (gxy * gxy + gyy * gyy),
        gx * r0 + g * (gxx * r1 + gyx * r2),
        gy * r0 + g * (gxy * r1 + gyy * r2));
}

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(local_invocation_index) tid: u32) {
    let r = p.radius;
    let side = TILE + 2u * r;
    let cells = side * side;
    let x0 = i32(wg.x * TILE) - i32(r);
    let y0 = i32(wg.y * TILE) - i32(r);
    for (var j = 0u; j < CELLS_PER_INVOCATION; j++) {
        let cell = tid + INVOCATIONS * j;
        if cell >= cells { break; }
        let gx = x0 + i32(cell % side);
        let gy = y0 + i32(cell / side);
        var t = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
        if gx >= 0 && gy >= 0 && gx < i32(p.width) && gy < i32(p.height) {
            t = products(u32(gx), u32(gy));
        }
        t11[cell] = t[0];
        t12[cell] = t[1];
        t22[cell] = t[2];
        tb1[cell] = t[3];
        tb2[cell] = t[4];
    }
    workgroupBarrier();

    let x = wg.x * TILE + lid.x;
    let y = wg.y * TILE + lid.y;
    if x >= p.width || y >= p.height { return; }
    // Down each column of the window, then across (cells outside the frame hold zeros,
    // which add nothing): the CPU's order.
    var s = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
    for (var dx = 0u; dx <= 2u * r; dx++) {
        var col = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
        for (var dy = 0u; dy <= 2u * r; dy++) {
            let cell = (lid.y + dy) * side + lid.x + dx;
            col[0] += t11[cell];
            col[1] += t12[cell];
            col[2] += t22[cell];
            col[3] += tb1[cell];
            col[4] += tb2[cell];
        }
        for (var k = 0u; k < 5u; k++) { s[k] += col[k]; }
    }
    let m11 = s[0] + p.damping;
    let m22 = s[2] + p.damping;
    let inv = 1.0 / (m11 * m22 - s[1] * s[1]);
    let du = clamp(-(m22 * s[3] - s[1] * s[4]) * inv, -LIMIT, LIMIT);
    let dv = clamp(-(m11 * s[4] - s[1] * s[3]) * inv, -LIMIT, LIMIT);
    let plane = p.width * p.height;
    let at = p.out_offset + y * p.width + x;
    result[at] = flow_at(0u, x, y) + du;
    result[at + plane] = flow_at(1u, x, y) + dv;
}
