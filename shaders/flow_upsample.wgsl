// A flow brought to a finer pyramid level: output pixel x reads the input at x / factor
// (the pyramid keeps the even pixels), bilinear with the coordinate clamped, values times
// `factor`. CPU twin `cpu::flow_upsample`.

#params in_offset, in_height, in_width, out_offset, out_height, out_width, factor: f32

// Bindings, in order: flow: 2 x Hi x Wi; result: 2 x Ho x Wo.
#bindings uniform p: Params; read flow: array<f32>; read_write result: array<f32>

#import plane

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let x = gid.x;
    let y = gid.y;
    let ch = gid.z;
    if x >= p.out_width || y >= p.out_height || ch >= 2u { return; }
    let w = p.in_width;
    let h = p.in_height;
    let t = upsample_taps(x, y, p.factor, w, h);
    let k = t.corners + (p.in_offset + ch * w * h);
    let value = lerp2(flow[k.x], flow[k.y], flow[k.z], flow[k.w], t.fraction.x, t.fraction.y);
    result[p.out_offset + ch * p.out_width * p.out_height + y * p.out_width + x] = value * p.factor;
}
