// The last upsampling of the flow, half resolution to full, each pixel's vector chosen by
// the images: the bilinear vector (as `flow_upsample.wgsl` gives it) or one of the 4x4
// level-1 vectors around the pixel's level-1 position (doubled), whichever has the lowest
// zero-mean SSD over the 5x5 window, a level-1 vector only where it beats the bilinear one
// by the margin. CPU twin `cpu::flow_guided_upsample` (its module says the rule): the same
// candidates in the same order, every window sum down the columns, then across.

#params height, width, i0_offset, i1_offset, flow_offset, out_offset, radius, margin: f32

// Bindings, in order: i0, i1: 1 x H x W; flow: 2 x ceil(H/2) x ceil(W/2); result: 2 x H x W.
#bindings uniform p: Params; read i0: array<f32>; read i1: array<f32>; read flow: array<f32>; read_write result: array<f32>

#import plane

fn sample_i1(x: i32, y: i32, ax: f32, ay: f32) -> f32 {
    let k = clamped_corners(x, y, p.width, p.height) + p.i1_offset;
    return lerp2(i1[k.x], i1[k.y], i1[k.z], i1[k.w], ax, ay);
}

// The level-1 flow's vector at (x, y), doubled.
fn level1_vector(x: u32, y: u32) -> vec2<f32> {
    let w1 = (p.width + 1u) / 2u;
    let h1 = (p.height + 1u) / 2u;
    let at = p.flow_offset + y * w1 + x;
    return vec2<f32>(2.0 * flow[at], 2.0 * flow[at + w1 * h1]);
}

// The bilinear vector of full-resolution pixel (x, y): `flow_upsample.wgsl` by 2.
fn bilinear_vector(x: u32, y: u32) -> vec2<f32> {
    let w1 = (p.width + 1u) / 2u;
    let h1 = (p.height + 1u) / 2u;
    let sx = clamp(f32(x) / 2.0, 0.0, f32(w1 - 1u));
    let sy = clamp(f32(y) / 2.0, 0.0, f32(h1 - 1u));
    let fx = floor(sx);
    let fy = floor(sy);
    let k = clamped_corners(i32(fx), i32(fy), w1, h1) + p.flow_offset;
    let plane1 = w1 * h1;
    let u = lerp2(flow[k.x], flow[k.y], flow[k.z], flow[k.w], sx - fx, sy - fy) * 2.0;
    let v = lerp2(flow[k.x + plane1], flow[k.y + plane1], flow[k.z + plane1], flow[k.w + plane1], sx - fx, sy - fy) * 2.0;
    return vec2<f32>(u, v);
}

// I1 at pixel (x, y) moved by `d`, minus I0 there.
fn difference(x: u32, y: u32, d: vec2<f32>) -> f32 {
    let f = floor(d);
    return sample_i1(i32(x) + i32(f.x), i32(y) + i32(f.y), d.x - f.x, d.y - f.y) - i0[p.i0_offset + y * p.width + x];
}

// The window's pixel count, (2 radius + 1)^2.
fn window() -> f32 {
    let side = f32(2u * p.radius + 1u);
    return side * side;
}

fn score(s1: f32, s2: f32) -> f32 {
    return sqrt(max(window() * s2 - s1 * s1, 0.0));
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let px = plane_pixel(gid, p.width, p.height);
    if !px.inside { return; }
    let x = i32(px.x);
    let y = i32(px.y);
    let r = i32(p.radius);
    // The bilinear vector, scored on the residual warped by each window pixel's own vector.
    var s1 = 0.0;
    var s2 = 0.0;
    for (var ox = -r; ox <= r; ox++) {
        let cx = clamp_index(x + ox, p.width);
        var c1 = 0.0;
        var c2 = 0.0;
        for (var oy = -r; oy <= r; oy++) {
            let cy = clamp_index(y + oy, p.height);
            let e = difference(cx, cy, bilinear_vector(cx, cy));
            c1 += e;
            c2 += e * e;
        }
        s1 += c1;
        s2 += c2;
    }
    var best_vector = bilinear_vector(px.x, px.y);
    var best = score(s1, s2) - p.margin * window();
    let w1 = (p.width + 1u) / 2u;
    let h1 = (p.height + 1u) / 2u;
    let lx = i32(px.x / 2u);
    let ly = i32(px.y / 2u);
    for (var dy = -1; dy <= 2; dy++) {
        let ky = clamp_index(ly + dy, h1);
        // A clamped offset repeats the one before it: the same vector, already scored.
        if dy > -1 && ky == clamp_index(ly + dy - 1, h1) { continue; }
        for (var dx = -1; dx <= 2; dx++) {
            let kx = clamp_index(lx + dx, w1);
            if dx > -1 && kx == clamp_index(lx + dx - 1, w1) { continue; }
            let d = level1_vector(kx, ky);
            var t1 = 0.0;
            var t2 = 0.0;
            for (var ox = -r; ox <= r; ox++) {
                let cx = clamp_index(x + ox, p.width);
                var c1 = 0.0;
                var c2 = 0.0;
                for (var oy = -r; oy <= r; oy++) {
                    let e = difference(cx, clamp_index(y + oy, p.height), d);
                    c1 += e;
                    c2 += e * e;
                }
                t1 += c1;
                t2 += c2;
            }
            let candidate = score(t1, t2);
            if candidate < best {
                best = candidate;
                best_vector = d;
            }
        }
    }
    result[p.out_offset + px.index] = best_vector.x;
    result[p.out_offset + px.plane + px.index] = best_vector.y;
}
