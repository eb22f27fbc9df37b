// Finishes a split-K fully connected layer (`fully_connected.wgsl`): out[o] =
// act(bias[o] + sum over splits of partial[s][o]).

#params splits, out_features, out_offset, activation, slope: f32

#bindings uniform p: Params; read partial: array<f32>; read bias: array<f32>; read_write output: array<f32>

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let o = gid.x;
    if o >= p.out_features { return; }
    var s = bias[o];
    for (var k = 0u; k < p.splits; k++) { s += partial[k * p.out_features + o]; }
    if p.activation == 1u { s = max(s, 0.0); }
    if p.activation == 2u && s < 0.0 { s = s * p.slope; }
    output[p.out_offset + o] = s;
}
