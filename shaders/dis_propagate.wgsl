// Dense inverse search, stage 2: spatial propagation along the rows of the patch grid, in
// place (one invocation per patch row; CPU twin `cpu::dis_propagate`, same sums in the same
// order). In each row, first from left to right, then from right to left, a patch takes its
// predecessor's vector where that vector's mean-normalised SSD on the patch is below
// `margin` times the SSD of the vector it holds. A row is sequential: each step reads the
// vector its predecessor holds after its own step. The SSD of the vector a patch holds
// comes with it in the patch state (the patch search's, then the one taken here).

override PATCH: u32 = 8u;                 // patch side, one of cpu::PATCH_SIZES

#params height, width, nx, ny, stride, i0_offset, i1_offset, patch_offset, margin: f32

// Bindings, in order: i0: first image; i1: second image; patches: the patch state,
// 3 x ny x nx (u, v, SSD), read and rewritten.
#bindings uniform p: Params; read i0: array<f32>; read i1: array<f32>; read_write patches: array<f32>

#import patch

// The SSD of the mean-normalised difference of patch (ox, oy) moved by (u, v).
fn patch_ssd(ox: u32, oy: u32, u: f32, v: f32) -> f32 {
    let md = patch_difference(ox, oy, u, v);
    var ssd: Columns;
    for (var r = 0u; r < PATCH; r++) {
        for (var c = 0u; c < PATCH; c++) {
            let e = diff[r * PATCH + c] - md;
            ssd[c] += e * e;
        }
    }
    return total(ssd);
}

// Patch `to` of row `py` takes the vector of patch `source` where that vector's SSD is
// below the margin times the SSD of the vector it holds, and that SSD with it.
fn visit(py: u32, oy: u32, to: u32, source: u32) {
    let row = p.patch_offset + py * p.nx;
    let plane = p.nx * p.ny;
    let u = patches[row + source];
    let v = patches[row + source + plane];
    let own_u = patches[row + to];
    let own_v = patches[row + to + plane];
    // The same vector would give the same SSD, which is not below the margin's share.
    if u == own_u && v == own_v { return; }
    let ox = patch_origin(to, p.width);
    let c = patch_ssd(ox, oy, u, v);
    if c < p.margin * patches[row + to + 2u * plane] {
        patches[row + to] = u;
        patches[row + to + plane] = v;
        patches[row + to + 2u * plane] = c;
    }
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let py = gid.x;
    if py >= p.ny { return; }
    let oy = patch_origin(py, p.height);
    for (var px = 1u; px < p.nx; px++) {
        visit(py, oy, px, px - 1u);
    }
    for (var px = p.nx - 1u; px > 0u; px--) {
        visit(py, oy, px - 1u, px);
    }
}
