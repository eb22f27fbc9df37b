// CBAM channel pooling: mean and max over H x W for every channel, for up to 4 maps in
// one dispatch (the pose network's branches). One workgroup per (channel, map):
// pooled[out + c] = mean, pooled[out + channels + c] = max. 64 invocations per workgroup:
// llvmpipe runs workgroups of 256 with barriers many times slower.
// Two variants: a log2(64)-step tree in workgroup memory with a barrier per step, and
// (define SUBGROUP, for adapters with SUBGROUP) subgroup reductions with one
// workgroup-memory exchange between subgroups. The subgroup variant adds the partial sums
// in another order, so the two agree to rounding.

// Map b: (input offset, plane size, output offset, 0).
#params channels, count, maps: array<vec4<u32>, 4>

#bindings uniform p: Params; read input: array<f32>; read_write pooled: array<f32>

const WG: u32 = 64u;
// One slot per invocation (tree) or per subgroup (at most WG of them, for a subgroup
// size of 1).
var<workgroup> sums: array<f32, WG>;
var<workgroup> maxes: array<f32, WG>;

@compute @workgroup_size(WG, 1, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
#ifdef SUBGROUP
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(subgroup_id) subgroup: u32,
    @builtin(num_subgroups) subgroups: u32,
#endif
) {
    let c = wid.x;
    let map = p.maps[min(wid.y, 3u)];
    let plane = map.y;
    let base = map.x + c * plane;
    var s = 0.0;
    var m = -3.402823e38;
    for (var i = lid; i < plane; i += WG) {
        let v = input[base + i];
        s += v;
        m = max(m, v);
    }
#ifdef SUBGROUP
    let s_group = subgroupAdd(s);
    let m_group = subgroupMax(m);
    if lane == 0u {
        sums[subgroup] = s_group;
        maxes[subgroup] = m_group;
    }
    workgroupBarrier();
    if lid == 0u && c < p.channels && wid.y < p.count {
        var total = 0.0;
        var largest = -3.402823e38;
        for (var g = 0u; g < subgroups; g++) {
            total += sums[g];
            largest = max(largest, maxes[g]);
        }
        pooled[map.z + c] = total / f32(plane);
        pooled[map.z + p.channels + c] = largest;
    }
#else
    sums[lid] = s;
    maxes[lid] = m;
    workgroupBarrier();
    for (var stride = WG / 2u; stride > 0u; stride /= 2u) {
        if lid < stride {
            sums[lid] += sums[lid + stride];
            maxes[lid] = max(maxes[lid], maxes[lid + stride]);
        }
        workgroupBarrier();
    }
    if lid == 0u && c < p.channels && wid.y < p.count {
        pooled[map.z + c] = sums[0] / f32(plane);
        pooled[map.z + p.channels + c] = maxes[0];
    }
#endif
}
