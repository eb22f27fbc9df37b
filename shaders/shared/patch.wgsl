// The patches of the dense inverse search (`dis_patch_search.wgsl`, `dis_propagate.wgsl`):
// their limits, their sums and the bilinear sample of frame 1 they read. The importer
// declares `override PATCH` (the side, one of cpu::PATCH_SIZES), a `p` with `width`,
// `height` and `i1_offset`, and the binding `i1`.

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

// Frame 1 at pixel (x, y) plus the fraction (ax, ay), indices clamped (`cpu::dis_ops::sample`).
fn sample_i1(x: i32, y: i32, ax: f32, ay: f32) -> f32 {
    let k = clamped_corners(x, y, p.width, p.height) + p.i1_offset;
    return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], ax, ay);
}
