// CBAM spatial pooling: for every pixel the mean and the max across channels, written as
// a 2 x H x W map in the order [mean, max] (the paper's Eq. 13).

struct Params {
    in_offset: u32, channels: u32, height: u32, width: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read_write> pooled: array<f32>;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= p.width || gid.y >= p.height { return; }
    let plane = p.height * p.width;
    let pix = gid.y * p.width + gid.x;
    var s = 0.0;
    var m = -3.402823e38;
    for (var c = 0u; c < p.channels; c++) {
        let v = input[p.in_offset + c * plane + pix];
        s += v;
        m = max(m, v);
    }
    pooled[pix] = s / f32(p.channels);
    pooled[plane + pix] = m;
}
