// Median filter of each channel over a (2r+1) x (2r+1) window (r <= 2), edges clamped.
// Removes flow outliers between pyramid levels (Wedel et al. 2009).

#params in_offset, channels, height, width, out_offset, radius

#bindings uniform p: Params; read input: array<f32>; read_write output: array<f32>

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = gid.z;
    if gid.x >= p.width || gid.y >= p.height || c >= p.channels { return; }
    let r = i32(min(p.radius, 2u));
    let base = p.in_offset + c * p.height * p.width;
    var vals: array<f32, 25>;
    var n = 0u;
    for (var dy = -r; dy <= r; dy++) {
        let y = u32(clamp(i32(gid.y) + dy, 0, i32(p.height) - 1));
        for (var dx = -r; dx <= r; dx++) {
            let x = u32(clamp(i32(gid.x) + dx, 0, i32(p.width) - 1));
            vals[n] = input[base + y * p.width + x];
            n++;
        }
    }
    // Insertion sort of at most 25 values. The inner loop tests `j == 0` before it reads
    // vals[j - 1]: written as one `while j > 0u && vals[j - 1u] > key` condition, the sort
    // came out wrong on Mesa's OpenGL driver.
    for (var i = 1u; i < n; i++) {
        let key = vals[i];
        var j = i;
        loop {
            if j == 0u { break; }
            let previous = vals[j - 1u];
            if !(previous > key) { break; }
            vals[j] = previous;
            j--;
        }
        vals[j] = key;
    }
    output[p.out_offset + (c * p.height + gid.y) * p.width + gid.x] = vals[n / 2u];
}
