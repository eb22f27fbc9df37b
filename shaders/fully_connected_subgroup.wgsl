// fully_connected.wgsl with subgroup input sharing, for adapters with SUBGROUP and
// subgroups of at least SHARE invocations: the same contract (Params, bindings, the
// [in/4][out] vec4 weights, split-K partial sums, the input staged in workgroup memory).
// In the multiply-add loop lane l reads staged input chunk l % SHARE and the subgroup
// shares the SHARE chunks by subgroupBroadcast, so each invocation loads one input vec4 per
// SHARE weight vec4s instead of one per weight vec4; on llvmpipe every workgroup-memory
// load is a loop over the lanes, so this halves the loads of the head's first layer.
// Every invocation stays to the end (a broadcast reads other lanes' values); outputs past
// the layer's width compute on a clamped row and store nothing.

struct Params {
    in_offset: u32, in_features: u32, out_features: u32, chunks_per_split: u32,
    in_splits: u32, in_activation: u32, out_direct: u32, out_activation: u32,
    out_offset: u32, slope: f32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> in_bias: array<f32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read_write> output: array<f32>;

const WG: u32 = 64u;
// Input chunks shared per subgroupBroadcast round (the lanes that load them).
const SHARE: u32 = 8u;
const SPLIT: u32 = 512u;
// As vec4s: on llvmpipe every workgroup-memory load is a loop over the lanes, so one
// vec4 load costs about what one f32 load does.
var<workgroup> xs: array<vec4<f32>, SPLIT / 4u>;

fn activate(v: f32, code: u32) -> f32 {
    if code == 1u { return max(v, 0.0); }
    if code == 2u && v < 0.0 { return v * p.slope; }
    return v;
}

// Input i of this layer (0 past the end).
fn input_value(i: u32) -> f32 {
    if i >= p.in_features { return 0.0; }
    if p.in_splits == 0u { return input[p.in_offset + i]; }
    var x = in_bias[i];
    for (var s = 0u; s < p.in_splits; s++) { x += input[s * p.in_features + i]; }
    return activate(x, p.in_activation);
}

@compute @workgroup_size(WG, 1, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let split = wid.y;
    let chunks = (p.in_features + 3u) / 4u;
    let c0 = split * p.chunks_per_split;
    let c1 = min(c0 + p.chunks_per_split, chunks);
    let i0 = 4u * c0;
    for (var k = lid; k < c1 - c0; k += WG) {
        var x = vec4<f32>(0.0);
        for (var j = 0u; j < 4u; j++) { x[j] = input_value(i0 + 4u * k + j); }
        xs[k] = x;
    }
    workgroupBarrier();
    let o_raw = wid.x * WG + lid;
    let o = min(o_raw, p.out_features - 1u);
    let n = c1 - c0;
    var acc = vec4<f32>(0.0);
    for (var k0 = 0u; k0 < n; k0 += SHARE) {
        // Chunks past this split's range are zero for every lane.
        let k = k0 + lane % SHARE;
        let mine = select(vec4<f32>(0.0), xs[min(k, n - 1u)], k < n);
        let row = (c0 + k0) * p.out_features + o;
        let last = (c1 - 1u) * p.out_features + o;
        acc = fma(weights[row], subgroupBroadcast(mine, 0u), acc);
        acc = fma(weights[min(row + p.out_features, last)], subgroupBroadcast(mine, 1u), acc);
        acc = fma(weights[min(row + 2u * p.out_features, last)], subgroupBroadcast(mine, 2u), acc);
        acc = fma(weights[min(row + 3u * p.out_features, last)], subgroupBroadcast(mine, 3u), acc);
        acc = fma(weights[min(row + 4u * p.out_features, last)], subgroupBroadcast(mine, 4u), acc);
        acc = fma(weights[min(row + 5u * p.out_features, last)], subgroupBroadcast(mine, 5u), acc);
        acc = fma(weights[min(row + 6u * p.out_features, last)], subgroupBroadcast(mine, 6u), acc);
        acc = fma(weights[min(row + 7u * p.out_features, last)], subgroupBroadcast(mine, 7u), acc);
    }
    if o_raw >= p.out_features { return; }
    let sum = acc.x + acc.y + acc.z + acc.w;
    if p.out_direct == 1u {
        output[p.out_offset + o] = activate(bias[o] + sum, p.out_activation);
    } else {
        output[split * p.out_features + o] = sum;
    }
}
