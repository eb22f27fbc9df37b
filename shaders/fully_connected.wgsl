// A fully connected layer, split-K: workgroup (i, s) computes outputs 64 i .. 64 i + 63
// over the s-th range of SPLIT inputs. Weights are pre-packed on the host as [in/4][out]
// vec4 (4 consecutive inputs of one output row, zero-padded), so neighbouring invocations
// (neighbouring outputs) read neighbouring vec4s, and the 11-38 MB of a pose head's first
// layer stream once across many workgroups.
// Input: plain (`in_splits` 0), or the partial sums of a previous split layer, reduced on
// the way in: x[i] = act_in(in_bias[i] + sum over its splits of input[s * in + i]).
// Output: partial sums per split (`out_direct` 0: output[s * out + o]), or, with one split,
// act_out(bias[o] + sum) at `out_offset`. Each workgroup stages its input range in
// workgroup memory first.
// Define SUBGROUP (adapters with SUBGROUP and subgroups of at least SHARE invocations):
// in the multiply-add loop lane l reads staged input chunk l % SHARE and the subgroup
// shares the SHARE chunks by subgroupBroadcast, so each invocation loads one input vec4 per
// SHARE weight vec4s instead of one per weight vec4; on llvmpipe every workgroup-memory
// load is a loop over the lanes, so this halves the loads of the head's first layer.
// Every invocation then stays to the end (a broadcast reads other lanes' values); outputs
// past the layer's width compute on a clamped row and store nothing.

#params in_offset, in_features, out_features, chunks_per_split, in_splits, in_activation, out_direct, out_activation, out_offset, slope: f32

#bindings uniform p: Params; read input: array<f32>; read weights: array<vec4<f32>>; read in_bias: array<f32>; read bias: array<f32>; read_write output: array<f32>

const WG: u32 = 64u;
const SPLIT: u32 = 512u;
// Input chunks shared per subgroupBroadcast round (the lanes that load them).
const SHARE: u32 = 8u;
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
    @builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32,
#ifdef SUBGROUP
    @builtin(subgroup_invocation_id) lane: u32,
#endif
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
    var acc = vec4<f32>(0.0);
#ifdef SUBGROUP
    let o_raw = wid.x * WG + lid;
    let o = min(o_raw, p.out_features - 1u);
    let n = c1 - c0;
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
#else
    let o = wid.x * WG + lid;
    if o >= p.out_features { return; }
    for (var c = c0; c < c1; c++) {
        acc = fma(weights[c * p.out_features + o], xs[c - c0], acc);
    }
#endif
    let sum = acc.x + acc.y + acc.z + acc.w;
    if p.out_direct == 1u {
        output[p.out_offset + o] = activate(bias[o] + sum, p.out_activation);
    } else {
        output[split * p.out_features + o] = sum;
    }
}
