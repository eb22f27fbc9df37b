// CBAM channel pooling: mean and max over H x W for every channel.
// One workgroup per channel; pooled[c] = mean, pooled[channels + c] = max.

struct Params {
    in_offset: u32, channels: u32, plane: u32, _pad0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read_write> pooled: array<f32>;

const WG: u32 = 256u;
var<workgroup> sums: array<f32, WG>;
var<workgroup> maxes: array<f32, WG>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let c = wid.x;
    let base = p.in_offset + c * p.plane;
    var s = 0.0;
    var m = -3.402823e38;
    for (var i = lid; i < p.plane; i += WG) {
        let v = input[base + i];
        s += v;
        m = max(m, v);
    }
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
    if lid == 0u && c < p.channels {
        pooled[c] = sums[0] / f32(p.plane);
        pooled[p.channels + c] = maxes[0];
    }
}
