// CBAM channel gate: g = sigmoid(MLP(mean) + MLP(max)) with one shared MLP
// Linear(C, hidden) + bias, ReLU, Linear(hidden, C) + bias; out[c, y, x] = g[c] * in[c, y, x].
// Every workgroup recomputes the (tiny) MLP into workgroup memory, then scales its
// 256 elements, so no extra dispatch or buffer is needed for the gate vector.

struct Params {
    in_offset: u32, channels: u32, plane: u32, hidden: u32,
    out_offset: u32, _pad0: u32, _pad1: u32, _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> pooled: array<f32>;
@group(0) @binding(3) var<storage, read> w1: array<f32>; // [hidden, C]
@group(0) @binding(4) var<storage, read> b1: array<f32>; // [hidden]
@group(0) @binding(5) var<storage, read> w2: array<f32>; // [C, hidden]
@group(0) @binding(6) var<storage, read> b2: array<f32>; // [C]
@group(0) @binding(7) var<storage, read_write> output: array<f32>;

const WG: u32 = 256u;
const MAX_HIDDEN: u32 = 128u; // 2 * MAX_HIDDEN <= WG: one invocation per hidden unit and descriptor
const MAX_CHANNELS: u32 = 1024u;
var<workgroup> hidden_act: array<f32, 256>;
var<workgroup> gate: array<f32, MAX_CHANNELS>;

@compute @workgroup_size(256, 1, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    // hidden_act[j] for the mean descriptor, hidden_act[MAX_HIDDEN + j] for the max one.
    if lid < 2u * MAX_HIDDEN {
        let which = lid / MAX_HIDDEN;
        let j = lid % MAX_HIDDEN;
        var h = 0.0;
        if j < p.hidden {
            h = b1[j];
            for (var c = 0u; c < p.channels; c++) {
                h += w1[j * p.channels + c] * pooled[which * p.channels + c];
            }
            h = max(h, 0.0);
        }
        hidden_act[lid] = h;
    }
    workgroupBarrier();
    for (var c = lid; c < p.channels; c += WG) {
        var z = 2.0 * b2[c];
        for (var j = 0u; j < p.hidden; j++) {
            z += w2[c * p.hidden + j] * (hidden_act[j] + hidden_act[MAX_HIDDEN + j]);
        }
        gate[c] = 1.0 / (1.0 + exp(-z));
    }
    workgroupBarrier();
    let index = (wid.y * nwg.x + wid.x) * WG + lid;
    if index < p.channels * p.plane {
        let c = index / p.plane;
        output[p.out_offset + index] = input[p.in_offset + index] * gate[c];
    }
}
