// Image preparation: interleaved 8-bit pixels (1 = grey or 3 = RGB channels, packed four
// bytes per u32 word) -> planar float CHW times `scale` (1/255 or 1).
// Output modes: 0 = RGB, 1 = BGR (PWC-Net), 2 = one grey channel (Rec. 601 luma,
// 0.299 R + 0.587 G + 0.114 B). Grey input is replicated in the colour modes.
// The channel count and the mode are `override` constants, not uniforms: with them in the
// uniform buffer, llvmpipe grew by about 115 KB per dispatch of this shader (found with
// benches/scripts/soak.sh; a uniform-dependent branch on these values was enough).

override SRC_CHANNELS: u32 = 3u;
override MODE: u32 = 2u;

#params width, height, out_offset, scale: f32

#bindings uniform p: Params; read pixels: array<u32>; read_write output: array<f32>

fn byte_at(i: u32) -> f32 {
    return f32((pixels[i / 4u] >> ((i % 4u) * 8u)) & 0xffu);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= p.width || gid.y >= p.height { return; }
    let pix = gid.y * p.width + gid.x;
    let plane = p.width * p.height;
    var rgb: vec3<f32>;
    if SRC_CHANNELS == 1u {
        rgb = vec3<f32>(byte_at(pix));
    } else {
        rgb = vec3<f32>(byte_at(pix * 3u), byte_at(pix * 3u + 1u), byte_at(pix * 3u + 2u));
    }
    if MODE == 2u {
        var grey = rgb.x;
        if SRC_CHANNELS != 1u { grey = 0.299 * rgb.x + 0.587 * rgb.y + 0.114 * rgb.z; }
        output[p.out_offset + pix] = grey * p.scale;
        return;
    }
    if MODE == 1u { rgb = rgb.zyx; }
    output[p.out_offset + pix] = rgb.x * p.scale;
    output[p.out_offset + plane + pix] = rgb.y * p.scale;
    output[p.out_offset + 2u * plane + pix] = rgb.z * p.scale;
}
