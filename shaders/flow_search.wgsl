// Discrete matching step of the classical flow, for large displacements: each pixel tries
// the integer offsets d in [-radius, radius]^2 around its current flow u and keeps u + d
// with the lowest zero-mean SAD between its (2 patch + 1)^2 patch in the first image and
// the patch at p + u + d in the second (bilinear, sample coordinates clamped to the image).
// Ties keep the shorter offset, then the first in row-major order. All candidates share
// u's fractional part, so the second image is sampled once on a grid covering every
// candidate's patch. Summation order matches the CPU twin (`cpu::flow_search`). With
// stride s above 1 the flow and the result are the grid of every s-th pixel of every s-th
// row (grid_height x grid_width, ceil(height / s) x ceil(width / s)) in its own units: grid
// pixel (x, y) searches around image pixel (s x, s y) from s times its vector.

const MAX_PATCH_SIDE: u32 = 5u;   // 2 patch + 1 with patch <= MAX_SEARCH_PATCH (src/gpu/flow_ops.rs)
const MAX_GRID_SIDE: u32 = 17u;   // 2 (radius + patch) + 1 with radius <= MAX_SEARCH_RADIUS

#params height, width, grid_height, grid_width, stride, radius, patch_radius, i0_offset, i1_offset, flow_offset, out_offset

// Bindings, in order: i0: first image; i1: second image; flow: u, 2 x grid_height x
// grid_width; result: u + best d, the same shape.
#bindings uniform p: Params; read i0: array<f32>; read i1: array<f32>; read flow: array<f32>; read_write result: array<f32>

#import plane

// At a coordinate inside the image (the caller clamps it).
fn sample_i1(sx: f32, sy: f32) -> f32 {
    let k = clamped_corners(i32(floor(sx)), i32(floor(sy)), p.width, p.height) + p.i1_offset;
    return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], sx - floor(sx), sy - floor(sy));
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = plane_pixel(gid, p.grid_width, p.grid_height);
    if !q.inside { return; }
    // The image pixel searched around; a power of two scales exactly.
    let ix = i32(q.x * p.stride);
    let iy = i32(q.y * p.stride);
    let scale = f32(p.stride);
    let r = i32(p.radius);
    let pr = i32(p.patch_radius);
    let side = u32(2 * pr + 1);
    let count = side * side;
    let area = f32(count);
    let reach = r + pr;
    let grid_side = u32(2 * reach + 1);
    let last_x = i32(p.width) - 1;
    let last_y = i32(p.height) - 1;

    var p0: array<f32, MAX_PATCH_SIDE * MAX_PATCH_SIDE>;
    var sum0 = 0.0;
    for (var k = 0u; k < count; k++) {
        let qy = i32(k / side) - pr;
        let qx = i32(k % side) - pr;
        let yy = u32(clamp(iy + qy, 0, last_y));
        let xx = u32(clamp(ix + qx, 0, last_x));
        p0[k] = i0[p.i0_offset + yy * p.width + xx];
        sum0 += p0[k];
    }
    let mean0 = sum0 / area;

    let u = flow[p.flow_offset + q.index] * scale;
    let v = flow[p.flow_offset + q.plane + q.index] * scale;
    var grid: array<f32, MAX_GRID_SIDE * MAX_GRID_SIDE>;
    for (var gy = 0u; gy < grid_side; gy++) {
        let sy = clamp(f32(iy + i32(gy) - reach) + v, 0.0, f32(last_y));
        for (var gx = 0u; gx < grid_side; gx++) {
            let sx = clamp(f32(ix + i32(gx) - reach) + u, 0.0, f32(last_x));
            grid[gy * grid_side + gx] = sample_i1(sx, sy);
        }
    }

    var best_cost = 3.4e38;
    var best_dx = 0;
    var best_dy = 0;
    var best_len2 = 0;
    for (var dy = -r; dy <= r; dy++) {
        for (var dx = -r; dx <= r; dx++) {
            let cx = u32(dx + r);
            let cy = u32(dy + r);
            var sum1 = 0.0;
            for (var k = 0u; k < count; k++) {
                sum1 += grid[(cy + k / side) * grid_side + cx + k % side];
            }
            let mean1 = sum1 / area;
            var cost = 0.0;
            for (var k = 0u; k < count; k++) {
                let b = grid[(cy + k / side) * grid_side + cx + k % side];
                cost += abs((p0[k] - mean0) - (b - mean1));
            }
            let len2 = dx * dx + dy * dy;
            if cost < best_cost || (cost == best_cost && len2 < best_len2) {
                best_cost = cost;
                best_dx = dx;
                best_dy = dy;
                best_len2 = len2;
            }
        }
    }
    result[p.out_offset + q.index] = (u + f32(best_dx)) / scale;
    result[p.out_offset + q.plane + q.index] = (v + f32(best_dy)) / scale;
}
