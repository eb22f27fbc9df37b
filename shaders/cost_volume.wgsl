// PWC-Net correlation: out[(dy+md)*(2md+1) + (dx+md), y, x] =
//   LeakyReLU_0.1( sum_c f1[c, y, x] * f2[c, y+dy, x+dx] / C ), zero outside the image.
// One invocation per pixel and displacement row dy; it accumulates the 2md+1 values of dx.
// `f1` is declared read_write although only loaded: PWC-Net reads f1 from the same buffer
// the volume is written into (disjoint channel ranges of a decoder's dense-block buffer),
// and wgpu forbids read-only and read-write storage uses of one buffer in one dispatch.

#params f1_offset, f2_offset, channels, height, width, out_offset, max_disp

#bindings uniform p: Params; read_write f1: array<f32>; read f2: array<f32>; read_write output: array<f32>

const MAX_SPAN: u32 = 9u; // max_disp <= 4

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let span = 2u * p.max_disp + 1u;
    if x >= p.width || y >= p.height || gid.z >= span { return; }
    let md = i32(p.max_disp);
    let yy = i32(y) + i32(gid.z) - md;
    let plane = p.height * p.width;
    var acc: array<f32, MAX_SPAN>;
    for (var j = 0u; j < MAX_SPAN; j++) { acc[j] = 0.0; }
    if yy >= 0 && yy < i32(p.height) {
        for (var c = 0u; c < p.channels; c++) {
            let a = f1[p.f1_offset + c * plane + y * p.width + x];
            let row = p.f2_offset + c * plane + u32(yy) * p.width;
            for (var j = 0u; j < span; j++) {
                let xx = i32(x) + i32(j) - md;
                if xx >= 0 && xx < i32(p.width) {
                    acc[j] += a * f2[row + u32(xx)];
                }
            }
        }
    }
    let inv_c = 1.0 / f32(p.channels);
    for (var j = 0u; j < span; j++) {
        var v = acc[j] * inv_c;
        if v < 0.0 { v = 0.1 * v; }
        output[p.out_offset + (gid.z * span + j) * plane + y * p.width + x] = v;
    }
}
