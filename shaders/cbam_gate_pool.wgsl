// The end of a pose-network stage for up to 4 maps (the branches) in one dispatch: CBAM's
// spatial gate s = sigmoid(conv_kxk([mean, max]) + bias) (zero padding k/2), the channel
// gate g from `cbam_gate_spatial_pool.wgsl`, and average pooling (divisor PK^2, zero
// padding counted, floor sizes) of g[c] * s[y, x] * in[c, y, x], written straight into the
// feature vector. A workgroup computes the 8x8 pooled cells of one tile for every channel;
// it first evaluates s once for every pixel under the tile into workgroup memory. Either
// gate may be off (flags bit 0: channel gate, bit 1: spatial gate). Workgroups: (tile x,
// tile y, map).

struct Params {
    channels: u32, count: u32, flags: u32, kernel: u32,
    pool_kernel: u32, pool_stride: u32, pool_pad: u32, _pad0: u32,
    // Map b: [3b] = (input offset, height, width, output offset),
    // [3b + 1] = (pooled height, pooled width, gate offset, spatial map offset),
    // [3b + 2] = (spatial weights offset: [2, k, k] then the bias, 0, 0, 0).
    maps: array<vec4<u32>, 12>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> input: array<f32>;
@group(0) @binding(2) var<storage, read> gates: array<f32>;
@group(0) @binding(3) var<storage, read> spatial_map: array<f32>;
@group(0) @binding(4) var<storage, read> spatial_weights: array<f32>;
@group(0) @binding(5) var<storage, read_write> output: array<f32>;

const TILE: u32 = 8u;
// Pixels under one tile: (TILE - 1) * pool_stride + pool_kernel per side, at most 32.
const MAX_REGION_SIDE: u32 = 32u;
var<workgroup> s_tile: array<f32, MAX_REGION_SIDE * MAX_REGION_SIDE>;

@compute @workgroup_size(8, 8, 1)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_id) lid3: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let b = min(wid.z, 3u);
    let g0 = p.maps[3u * b];
    let g1 = p.maps[3u * b + 1u];
    let g2 = p.maps[3u * b + 2u];
    let height = g0.y;
    let width = g0.z;
    let plane = height * width;
    // The tile's pixel region starts here (may be negative: padding).
    let ry0 = i32(wid.y * TILE * p.pool_stride) - i32(p.pool_pad);
    let rx0 = i32(wid.x * TILE * p.pool_stride) - i32(p.pool_pad);
    let side = (TILE - 1u) * p.pool_stride + p.pool_kernel;
    let half = i32(p.kernel / 2u);
    for (var i = lid; i < side * side; i += TILE * TILE) {
        let y = ry0 + i32(i / side);
        let x = rx0 + i32(i % side);
        var s = 1.0;
        if (p.flags & 2u) != 0u && y >= 0 && y < i32(height) && x >= 0 && x < i32(width) {
            var z = spatial_weights[g2.x + 2u * p.kernel * p.kernel];
            for (var ch = 0u; ch < 2u; ch++) {
                for (var ky = 0u; ky < p.kernel; ky++) {
                    let yy = y + i32(ky) - half;
                    if yy < 0 || yy >= i32(height) { continue; }
                    for (var kx = 0u; kx < p.kernel; kx++) {
                        let xx = x + i32(kx) - half;
                        if xx < 0 || xx >= i32(width) { continue; }
                        z += spatial_weights[g2.x + (ch * p.kernel + ky) * p.kernel + kx]
                            * spatial_map[g1.w + ch * plane + u32(yy) * width + u32(xx)];
                    }
                }
            }
            s = 1.0 / (1.0 + exp(-z));
        }
        s_tile[i] = s;
    }
    workgroupBarrier();
    let ox = wid.x * TILE + lid3.x;
    let oy = wid.y * TILE + lid3.y;
    if wid.z >= p.count || ox >= g1.y || oy >= g1.x { return; }
    // This cell's window inside the tile region.
    let ty = lid3.y * p.pool_stride;
    let tx = lid3.x * p.pool_stride;
    let div = f32(p.pool_kernel * p.pool_kernel);
    for (var c = 0u; c < p.channels; c++) {
        var sum = 0.0;
        for (var ky = 0u; ky < p.pool_kernel; ky++) {
            let y = ry0 + i32(ty + ky);
            if y < 0 || y >= i32(height) { continue; }
            for (var kx = 0u; kx < p.pool_kernel; kx++) {
                let x = rx0 + i32(tx + kx);
                if x < 0 || x >= i32(width) { continue; }
                sum += input[g0.x + c * plane + u32(y) * width + u32(x)] * s_tile[(ty + ky) * side + tx + kx];
            }
        }
        var g = 1.0;
        if (p.flags & 1u) != 0u { g = gates[g1.z + c]; }
        output[g0.w + (c * g1.x + oy) * g1.y + ox] = g * sum / div;
    }
}
