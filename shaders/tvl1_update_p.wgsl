// TV-L1 dual step: p = (p + tau/theta * grad u) / (1 + tau/theta * |grad u|) for both flow
// components, forward differences with grad = 0 across the last column/row. In place:
// each invocation writes only its own pixel of p.

struct Params {
    height: u32, width: u32, tau_over_theta: f32, _pad0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> flow: array<f32>;
@group(0) @binding(2) var<storage, read_write> dual: array<f32>;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    if x >= p.width || y >= p.height { return; }
    let plane = p.height * p.width;
    let i = y * p.width + x;
    let k = p.tau_over_theta;
    for (var c = 0u; c < 2u; c++) {
        let f = c * plane;
        let here = flow[f + i];
        let dx = select(0.0, flow[f + i + 1u] - here, x + 1u < p.width);
        let dy = select(0.0, flow[f + i + p.width] - here, y + 1u < p.height);
        let norm = sqrt(dx * dx + dy * dy);
        let d = 2u * c * plane;
        let denom = 1.0 + k * norm;
        dual[d + i] = (dual[d + i] + k * dx) / denom;
        dual[d + plane + i] = (dual[d + plane + i] + k * dy) / denom;
    }
}
