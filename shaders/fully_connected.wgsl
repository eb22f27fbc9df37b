// A fully connected layer, split-K: partial[s][o] = sum over the s-th range of inputs of
// W[o, i] * in[i]. Weights are pre-packed on the host as [in/4][out]
// vec4 (4 consecutive inputs of one output row, zero-padded), so neighbouring invocations
// (neighbouring outputs) read neighbouring vec4s, and the 11-38 MB of weights stream once
// across many workgroups. `fc_reduce.wgsl` adds the partial sums, the bias and the
// activation.

struct Params {
    in_offset: u32, in_features: u32, out_features: u32, chunks_per_split: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> partial: array<f32>;

const WG: u32 = 64u;

fn x_at(i: u32) -> f32 {
    return select(0.0, input[p.in_offset + min(i, p.in_features - 1u)], i < p.in_features);
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let o = wid.x * WG + lid;
    let split = wid.y;
    let chunks = (p.in_features + 3u) / 4u;
    let c0 = split * p.chunks_per_split;
    let c1 = min(c0 + p.chunks_per_split, chunks);
    if o >= p.out_features { return; }
    var acc = vec4<f32>(0.0);
    for (var c = c0; c < c1; c++) {
        let i = 4u * c;
        let x = vec4<f32>(x_at(i), x_at(i + 1u), x_at(i + 2u), x_at(i + 3u));
        acc += weights[c * p.out_features + o] * x;
    }
    partial[split * p.out_features + o] = acc.x + acc.y + acc.z + acc.w;
}
