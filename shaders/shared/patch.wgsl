// The patches of the dense inverse search (`dis_patch_search.wgsl`, `dis_propagate.wgsl`):
// their limits, their sums and the bilinear sample of frame 1 they read. The importer
// declares `override PATCH` (the side, one of cpu::PATCH_SIZES), a `p` with `width`,
// `height`, `stride`, `i0_offset` and `i1_offset`, and the bindings `i0` and `i1`.

#import plane

const MAX_PATCH_SIDE: u32 = 12u;          // cpu::MAX_PATCH_SIZE
const MAX_PATCH_PIXELS: u32 = 144u;       // its square

// Per-column partial sums of a patch (zero-initialised); a patch sum is the sum of its
// column sums in column order (`cpu::dis_ops::total`).
alias Columns = array<f32, MAX_PATCH_SIDE>;

fn total(columns: Columns) -> f32 {
    var s = 0.0;
    for (var c = 0u; c < PATCH; c++) {
        s += columns[c];
    }
    return s;
}

// First pixel of patch `i` along an axis of `n` pixels: the last patch is flush with the far
// side (`cpu::PatchGrid::origin`).
fn patch_origin(i: u32, n: u32) -> u32 {
    return min(i * p.stride, n - PATCH);
}

// Frame 1 at pixel (x, y) plus the fraction (ax, ay), indices clamped (`cpu::dis_ops::sample`).
fn sample_i1(x: i32, y: i32, ax: f32, ay: f32) -> f32 {
    let k = clamped_corners(x, y, p.width, p.height) + p.i1_offset;
    return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], ax, ay);
}

// The difference of frame 1 moved by (u, v) and frame 0 over patch (ox, oy), into `diff`
// (row-major), and its mean: the first half of every patch evaluation
// (`cpu::dis_ops::evaluate_patch`).
var<private> diff: array<f32, MAX_PATCH_PIXELS>;

fn patch_difference(ox: u32, oy: u32, u: f32, v: f32) -> f32 {
    let fu = floor(u);
    let fv = floor(v);
    let ax = u - fu;
    let ay = v - fv;
    let x = i32(ox) + i32(fu);
    let y = i32(oy) + i32(fv);
    var sd: Columns;
    for (var r = 0u; r < PATCH; r++) {
        for (var c = 0u; c < PATCH; c++) {
            let t = i0[p.i0_offset + (oy + r) * p.width + ox + c];
            let e = sample_i1(x + i32(c), y + i32(r), ax, ay) - t;
            diff[r * PATCH + c] = e;
            sd[c] += e;
        }
    }
    return total(sd) * (1.0 / f32(PATCH * PATCH));
}
