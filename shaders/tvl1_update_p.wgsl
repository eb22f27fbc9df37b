// TV-L1 dual step: p = (p + tau/theta * grad u) / (1 + tau/theta * |grad u|) for both flow
// components, forward differences with grad = 0 across the last column/row. In place:
// each invocation writes only its own pixel of p.

#params height, width, tau_over_theta: f32

#bindings uniform p: Params; read flow: array<f32>; read_write dual: array<f32>

#import plane

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = plane_pixel(gid, p.width, p.height);
    if !q.inside { return; }
    let k = p.tau_over_theta;
    for (var c = 0u; c < 2u; c++) {
        let f = c * q.plane;
        let here = flow[f + q.index];
        let dx = select(0.0, flow[f + q.index + 1u] - here, q.x + 1u < p.width);
        let dy = select(0.0, flow[f + q.index + p.width] - here, q.y + 1u < p.height);
        let norm = sqrt(dx * dx + dy * dy);
        let d = 2u * c * q.plane;
        let denom = 1.0 + k * norm;
        dual[d + q.index] = (dual[d + q.index] + k * dx) / denom;
        dual[d + q.plane + q.index] = (dual[d + q.plane + q.index] + k * dy) / denom;
    }
}
