// Row-major planes: the pixel an invocation of a 2-D grid owns, clamped indexing and
// bilinear sampling, shared by the flow shaders. The rules are those of the CPU twins
// (`cpu::flow_ops`, `cpu::dis_ops`): the same interpolation in the same order, so a shader
// matches its twin to rounding.

// Pixel (x, y) of a width x height plane, its row-major index and the plane's size;
// `inside` is false for the invocations of a workgroup past the plane's edges.
struct Pixel {
    x: u32,
    y: u32,
    index: u32,
    plane: u32,
    inside: bool,
}

fn plane_pixel(gid: vec3<u32>, width: u32, height: u32) -> Pixel {
    return Pixel(gid.x, gid.y, gid.y * width + gid.x, width * height, gid.x < width && gid.y < height);
}

// `i` clamped into 0..n-1.
fn clamp_index(i: i32, n: u32) -> u32 {
    return u32(clamp(i, 0, i32(n) - 1));
}

// Row-major indices in a width x height plane of the corners (x, y), (x + 1, y),
// (x, y + 1) and (x + 1, y + 1), each coordinate clamped into the plane.
fn clamped_corners(x: i32, y: i32, width: u32, height: u32) -> vec4<u32> {
    let x0 = clamp_index(x, width);
    let x1 = clamp_index(x + 1, width);
    let r0 = clamp_index(y, height) * width;
    let r1 = clamp_index(y + 1, height) * width;
    return vec4<u32>(r0 + x0, r0 + x1, r1 + x0, r1 + x1);
}

// Bilinear interpolation of the corners a (0, 0), b (1, 0), c (0, 1), d (1, 1) at the
// fraction (ax, ay).
fn lerp2(a: f32, b: f32, c: f32, d: f32, ax: f32, ay: f32) -> f32 {
    return (1.0 - ay) * ((1.0 - ax) * a + ax * b) + ay * ((1.0 - ax) * c + ax * d);
}

// The bilinear taps of pixel (x, y) of a flow upsampled by `factor` from a width x height
// one (`cpu::flow_upsample`'s rule: read at (x, y) / factor, the coordinate clamped): the
// four corners' indices and the fractions.
struct UpsampleTaps {
    corners: vec4<u32>,
    fraction: vec2<f32>,
}

fn upsample_taps(x: u32, y: u32, factor: f32, width: u32, height: u32) -> UpsampleTaps {
    let sx = clamp(f32(x) / factor, 0.0, f32(width - 1u));
    let sy = clamp(f32(y) / factor, 0.0, f32(height - 1u));
    let fx = floor(sx);
    let fy = floor(sy);
    return UpsampleTaps(clamped_corners(i32(fx), i32(fy), width, height), vec2<f32>(sx - fx, sy - fy));
}
