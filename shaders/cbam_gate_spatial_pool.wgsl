// CBAM channel gate and spatial pooling, for up to 4 maps (the pose network's branches):
// g = sigmoid(MLP(mean) + MLP(max)) with one shared MLP Linear(C, hidden) + bias, ReLU,
// Linear(hidden, C) + bias, from `cbam_channel_pool.wgsl`'s statistics; then per pixel the
// mean and the max of g[c] * in[c] across channels, as a [mean, max] map (the paper's
// Eq. 13). Every workgroup recomputes the (tiny) MLP into workgroup memory; workgroup 0 of
// each map also stores g for `cbam_gate_pool.wgsl`. Without a spatial gate (SE) only g is
// written. Workgroups: (pixel blocks of 64, map). 64 invocations, not 256: llvmpipe ran this
// shader 90x slower with 256 (13 ms against 0.15 ms for the pose network's second stage).

// Map b: [2b] = (input offset, plane, pooled-statistics offset, gate output offset),
// [2b + 1] = (spatial map output offset, MLP weights offset, 0, 0). The MLP weights of
// a map are w1 [hidden, C], b1 [hidden], w2 [C, hidden], b2 [C], consecutive.
#params channels, hidden, count, spatial, maps: array<vec4<u32>, 8>

#bindings uniform p: Params; read input: array<f32>; read pooled: array<f32>; read mlp: array<f32>; read_write gates: array<f32>; read_write spatial_map: array<f32>

const WG: u32 = 64u;
const MAX_HIDDEN: u32 = 128u;
const MAX_CHANNELS: u32 = 1024u;
var<workgroup> hidden_act: array<f32, 256>; // [mean descriptor | max descriptor]
var<workgroup> gate: array<f32, MAX_CHANNELS>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = min(wid.y, 3u);
    let geo = p.maps[2u * b];
    let geo2 = p.maps[2u * b + 1u];
    let c_count = p.channels;
    let hid = p.hidden;
    let w1 = geo2.y;
    let b1 = w1 + hid * c_count;
    let w2 = b1 + hid;
    let b2 = w2 + c_count * hid;
    // hidden_act[j] for the mean descriptor, hidden_act[MAX_HIDDEN + j] for the max one.
    for (var base = 0u; base < 2u * hid; base += WG) {
        let k = base + lid;
        if k < 2u * hid {
            let which = k / hid;
            let j = k % hid;
            var h = mlp[b1 + j];
            for (var c = 0u; c < c_count; c++) {
                h += mlp[w1 + j * c_count + c] * pooled[geo.z + which * c_count + c];
            }
            hidden_act[which * MAX_HIDDEN + j] = max(h, 0.0);
        }
    }
    workgroupBarrier();
    // Loops with uniform trip counts and no early return: llvmpipe runs divergent loops
    // after a barrier many times slower (measured: 7 ms against 0.1 ms for 20 channels).
    for (var base = 0u; base < c_count; base += WG) {
        let c = base + lid;
        if c < c_count {
            var z = 2.0 * mlp[b2 + c];
            for (var j = 0u; j < hid; j++) {
                z += mlp[w2 + c * hid + j] * (hidden_act[j] + hidden_act[MAX_HIDDEN + j]);
            }
            let g = 1.0 / (1.0 + exp(-z));
            gate[c] = g;
            if wid.x == 0u && wid.y < p.count { gates[geo.w + c] = g; }
        }
    }
    workgroupBarrier();
    let plane = geo.y;
    let pix = wid.x * WG + lid;
    if p.spatial != 0u && wid.y < p.count && pix < plane {
        var s = 0.0;
        var m = -3.402823e38;
        for (var c = 0u; c < c_count; c++) {
            let v = input[geo.x + c * plane + pix] * gate[c];
            s += v;
            m = max(m, v);
        }
        spatial_map[geo2.x + pix] = s / f32(c_count);
        spatial_map[geo2.x + plane + pix] = m;
    }
}
