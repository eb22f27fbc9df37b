// A frame from a calibrated camera resampled into the camera the pose model was trained
// for (CPU twin `cpu::camera_remap`, the same sums in the same order). Each target pixel has
// SAMPLES points in the source image (`camera::CameraMap`: the rays of a grid over the
// pixel, distortion applied, clamped into the image); each output byte is its channel's
// mean over the bilinear samples at those points, rounded half up. Pixels are interleaved
// 8-bit, four bytes per u32 word, so one invocation writes one whole output word.

override CHANNELS: u32 = 3u;

#params src_width, src_height, dst_width, dst_height, samples, words

// Bindings, in order: source: src_width x src_height x CHANNELS bytes; points: (x, y) x
// samples per target pixel; result: dst_width x dst_height x CHANNELS bytes.
#bindings uniform p: Params; read source: array<u32>; read points: array<f32>; read_write result: array<u32>

fn byte_at(pixel: u32, channel: u32) -> f32 {
    let i = pixel * CHANNELS + channel;
    return f32((source[i / 4u] >> ((i % 4u) * 8u)) & 0xffu);
}

#import plane

// Byte `i` of the target: its pixel's channel averaged over the pixel's map points.
fn remap_byte(i: u32) -> u32 {
    let pixel = i / CHANNELS;
    let channel = i % CHANNELS;
    let w = p.src_width;
    let h = p.src_height;
    var sum = 0.0;
    for (var k = 0u; k < p.samples; k++) {
        let at = (pixel * p.samples + k) * 2u;
        let sx = points[at];
        let sy = points[at + 1u];
        let fx = floor(sx);
        let fy = floor(sy);
        let c = clamped_corners(i32(fx), i32(fy), w, h);
        sum += lerp2(byte_at(c.x, channel), byte_at(c.y, channel), byte_at(c.z, channel), byte_at(c.w, channel),
                     sx - fx, sy - fy);
    }
    return u32(clamp(floor(sum / f32(p.samples) + 0.5), 0.0, 255.0));
}

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let word = gid.x;
    if word >= p.words { return; }
    let bytes = p.dst_width * p.dst_height * CHANNELS;
    var packed = 0u;
    for (var b = 0u; b < 4u; b++) {
        let i = word * 4u + b;
        if i < bytes {
            packed |= remap_byte(i) << (b * 8u);
        }
    }
    result[word] = packed;
}
