// Median filter of each channel over a (2r+1) x (2r+1) window (r <= 2), edges clamped.
// Removes flow outliers between pyramid levels (Wedel et al. 2009).

struct Params {
    in_offset: u32, channels: u32, height: u32, width: u32,
    out_offset: u32, radius: u32, _pad0: u32, _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read_write> output: array<f32>;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.z;
    if gid.x >= p.width || gid.y >= p.height || c >= p.channels { return; }
    let r = i32(min(p.radius, 2u));
    let base = p.in_offset + c * p.height * p.width;
    var vals: array<f32, 25>;
    var n = 0u;
    for (var dy = -r; dy <= r; dy++) {
        let y = u32(clamp(i32(gid.y) + dy, 0, i32(p.height) - 1));
        for (var dx = -r; dx <= r; dx++) {
            let x = u32(clamp(i32(gid.x) + dx, 0, i32(p.width) - 1));
            vals[n] = input[base + y * p.width + x];
            n++;
        }
    }
    // The value at sorted position n / 2: the one with at most n / 2 values below it and
    // more than n / 2 at or below it (a selection by counting, with no writes into `vals`:
    // an insertion sort's shifting writes came out wrong on Mesa's GL driver).
    let k = n / 2u;
    var median = vals[0];
    for (var i = 0u; i < n; i++) {
        var below = 0u;
        var at_or_below = 0u;
        for (var j = 0u; j < n; j++) {
            below += select(0u, 1u, vals[j] < vals[i]);
            at_or_below += select(0u, 1u, vals[j] <= vals[i]);
        }
        if below <= k && k < at_or_below {
            median = vals[i];
        }
    }
    output[p.out_offset + (c * p.height + gid.y) * p.width + gid.x] = median;
}
