// The end of a pose-network stage for up to 4 maps (the branches) in one dispatch: CBAM's
// spatial gate s = sigmoid(conv_kxk([mean, max]) + bias) (zero padding k/2), the channel
// gate g from `cbam_gate_spatial_pool.wgsl`, and average pooling (divisor PK^2, zero
// padding counted, floor sizes) of g[c] * s[y, x] * in[c, y, x], written straight into the
// feature vector. A workgroup computes the 8x8 pooled cells of one tile for every channel;
// it first evaluates s once for every pixel under the tile into workgroup memory. Either
// gate may be off (flags bit 0: channel gate, bit 1: spatial gate). Workgroups: (tile x,
// tile y, map).

// The spatial gate's kernel and the pool's kernel, stride and padding are `override`
// constants, so their loops have constant trip counts and unroll.
override KERNEL: u32 = 7u;
override POOL_KERNEL: u32 = 4u;
override POOL_STRIDE: u32 = 4u;
override POOL_PAD: u32 = 2u;

// Map b: [3b] = (input offset, height, width, output offset),
// [3b + 1] = (pooled height, pooled width, gate offset, spatial map offset),
// [3b + 2] = (spatial weights offset: [2, k, k] then the bias, 0, 0, 0).
#params channels, count, flags, maps: array<vec4<u32>, 12>

#bindings uniform p: Params; read input: array<f32>; read gates: array<f32>; read spatial_map: array<f32>; read spatial_weights: array<f32>; read_write output: array<f32>

const TILE: u32 = 8u;
// Pixels under one tile: (TILE - 1) * POOL_STRIDE + POOL_KERNEL per side, at most 32.
const MAX_REGION_SIDE: u32 = 32u;
// Taps of one pool window, POOL_KERNEL^2, at most.
const MAX_POOL_TAPS: u32 = 16u;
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
    let ry0 = i32(wid.y * TILE * POOL_STRIDE) - i32(POOL_PAD);
    let rx0 = i32(wid.x * TILE * POOL_STRIDE) - i32(POOL_PAD);
    let side = (TILE - 1u) * POOL_STRIDE + POOL_KERNEL;
    let half = i32(KERNEL / 2u);
    for (var i = lid; i < side * side; i += TILE * TILE) {
        let y = ry0 + i32(i / side);
        let x = rx0 + i32(i % side);
        var s = 1.0;
        if (p.flags & 2u) != 0u && y >= 0 && y < i32(height) && x >= 0 && x < i32(width) {
            var z = spatial_weights[g2.x + 2u * KERNEL * KERNEL];
            for (var ch = 0u; ch < 2u; ch++) {
                for (var ky = 0u; ky < KERNEL; ky++) {
                    let yy = y + i32(ky) - half;
                    if yy < 0 || yy >= i32(height) { continue; }
                    for (var kx = 0u; kx < KERNEL; kx++) {
                        let xx = x + i32(kx) - half;
                        if xx < 0 || xx >= i32(width) { continue; }
                        z += spatial_weights[g2.x + (ch * KERNEL + ky) * KERNEL + kx]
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
    // This cell's window inside the tile region: each tap's spatial gate value (0 outside
    // the map, so those taps add nothing) and pixel offset, taken once for all channels.
    let ty = lid3.y * POOL_STRIDE;
    let tx = lid3.x * POOL_STRIDE;
    var sw: array<f32, MAX_POOL_TAPS>;
    var at: array<u32, MAX_POOL_TAPS>;
    for (var ky = 0u; ky < POOL_KERNEL; ky++) {
        for (var kx = 0u; kx < POOL_KERNEL; kx++) {
            let y = ry0 + i32(ty + ky);
            let x = rx0 + i32(tx + kx);
            let inside = y >= 0 && y < i32(height) && x >= 0 && x < i32(width);
            let t = ky * POOL_KERNEL + kx;
            sw[t] = select(0.0, s_tile[(ty + ky) * side + tx + kx], inside);
            at[t] = u32(clamp(y, 0, i32(height) - 1)) * width + u32(clamp(x, 0, i32(width) - 1));
        }
    }
    let div = f32(POOL_KERNEL * POOL_KERNEL);
    for (var c = 0u; c < p.channels; c++) {
        let base = g0.x + c * plane;
        var sum = 0.0;
        for (var t = 0u; t < POOL_KERNEL * POOL_KERNEL; t++) {
            sum += input[base + at[t]] * sw[t];
        }
        var g = 1.0;
        if (p.flags & 1u) != 0u { g = gates[g1.z + c]; }
        output[g0.w + (c * g1.x + oy) * g1.y + ox] = g * sum / div;
    }
}
