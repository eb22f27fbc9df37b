// Fully connected layer for one sample: out[o] = act(sum_i W[o, i] * in[i] + b[o]),
// W in PyTorch layout [out, in]. One workgroup per output row: 256 invocations stride
// over the row (coalesced reads of the 37280-wide pose-head weights) and reduce in
// workgroup memory.

struct Params {
    in_offset: u32, in_features: u32, out_offset: u32, out_features: u32,
    activation: u32, slope: f32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> weights: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> output: array<f32>;

const WG: u32 = 256u;
var<workgroup> partial: array<f32, WG>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = wid.x;
    var s = 0.0;
    if row < p.out_features {
        let base = row * p.in_features;
        for (var i = lid; i < p.in_features; i += WG) {
            s += weights[base + i] * input[p.in_offset + i];
        }
    }
    partial[lid] = s;
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride /= 2u) {
        if lid < stride {
            partial[lid] += partial[lid + stride];
        }
        workgroupBarrier();
    }
    if lid == 0u && row < p.out_features {
        var v = partial[0] + bias[row];
        if p.activation == 1u { v = max(v, 0.0); }
        if p.activation == 2u && v < 0.0 { v = v * p.slope; }
        output[p.out_offset + row] = v;
    }
}
