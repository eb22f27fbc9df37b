// TV-L1 primal step: pointwise thresholding of the linearised data term, then
// u = v + theta * div(p). Updates the flow in place (each invocation reads and writes only
// its own pixel of u; it reads p at its left/upper neighbours, written by the previous
// dispatch). div uses backward differences with p = 0 outside (IPOL 2013 conventions).

#params height, width, lambda_theta: f32, theta: f32

// Bindings, in order: state: [gx, gy, |g|^2, rho_c]; dual: [p1x, p1y, p2x, p2y].
#bindings uniform p: Params; read state: array<f32>; read dual: array<f32>; read_write flow: array<f32>

fn divergence(cx: u32, cy: u32, base: u32) -> f32 {
    let plane = p.height * p.width;
    let i = cy * p.width + cx;
    var d = 0.0;
    // x component: p_x(x) - p_x(x-1), with p_x = 0 at x = -1 and at the last column.
    let px_here = select(dual[base + i], 0.0, cx == p.width - 1u);
    let px_left = select(0.0, dual[base + i - 1u], cx > 0u);
    d += px_here - px_left;
    let py_here = select(dual[base + plane + i], 0.0, cy == p.height - 1u);
    let py_up = select(0.0, dual[base + plane + i - p.width], cy > 0u);
    d += py_here - py_up;
    return d;
}

#import plane

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = plane_pixel(gid, p.width, p.height);
    if !q.inside { return; }
    let g = vec2<f32>(state[q.index], state[q.plane + q.index]);
    let g2 = state[2u * q.plane + q.index];
    let rho_c = state[3u * q.plane + q.index];
    var uv = vec2<f32>(flow[q.index], flow[q.plane + q.index]);
    // Thresholding: a step of lambda theta along g, or onto rho = 0.
    let rho = rho_c + g.x * uv.x + g.y * uv.y;
    let lt = p.lambda_theta;
    if rho < -lt * g2 {
        uv += lt * g;
    } else if rho > lt * g2 {
        uv -= lt * g;
    } else if g2 > 1e-10 {
        uv -= rho * g / g2;
    }
    flow[q.index] = uv.x + p.theta * divergence(q.x, q.y, 0u);
    flow[q.plane + q.index] = uv.y + p.theta * divergence(q.x, q.y, 2u * q.plane);
}
