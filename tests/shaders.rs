//! Every shader parses and validates with naga (all validation flags), and the binding
//! list in the Rust registry mirrors the shader's declarations.

use deepavo::gpu::registry::{
    params_layouts, reflect_bindings, reflect_params, validate, Binding, ParamsLayout, ShaderSpec, SHADERS,
};
use deepavo::gpu::Shader;

#[test]
fn every_shader_validates_with_naga() {
    let mut failures = Vec::new();
    for spec in SHADERS {
        if let Err(e) = validate(spec) {
            failures.push(e.to_string());
        }
    }
    assert!(failures.is_empty(), "naga rejected shaders:\n{}", failures.join("\n"));
}

#[test]
fn registry_bindings_mirror_the_shaders() {
    for spec in SHADERS {
        let module = validate(spec).unwrap();
        let found = reflect_bindings(&module);
        let expected: Vec<(u32, Binding)> = spec.bindings.iter().enumerate().map(|(i, b)| (i as u32, *b)).collect();
        assert_eq!(found, expected, "{}: shader bindings differ from the registry", spec.file);
    }
}

#[test]
fn every_wgsl_file_is_registered() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".wgsl") {
            assert!(SHADERS.iter().any(|s| s.file == name), "{name} is in shaders/ but not in the registry");
        }
    }
}

#[test]
fn a_broken_shader_fails_with_nagas_message() {
    let broken = ShaderSpec {
        shader: SHADERS[0].shader,
        file: "broken.wgsl",
        source: "@compute @workgroup_size(1) fn main() { let x: f32 = 1u; }",
        bindings: &[],
        subgroup: false,
    };
    let err = validate(&broken).unwrap_err().to_string();
    assert!(err.contains("broken.wgsl"), "error does not name the shader: {err}");
    assert!(err.contains("f32") || err.contains("type"), "error does not carry naga's message: {err}");
}

#[test]
fn flow_search_arrays_fit_the_rust_limits() {
    // The shader's private arrays are sized by its MAX_* constants; the op entry refuses
    // radii beyond MAX_SEARCH_*. The two must describe the same bound.
    use deepavo::gpu::{MAX_SEARCH_PATCH, MAX_SEARCH_RADIUS};
    let source = Shader::FlowSearch.spec().source;
    let constant = |name: &str| -> usize {
        let line = source.lines().find(|l| l.starts_with(&format!("const {name}: u32 = "))).expect(name);
        let value = line.split('=').nth(1).unwrap().trim().split('u').next().unwrap();
        value.parse().unwrap_or_else(|_| panic!("{name}: cannot read '{line}'"))
    };
    assert_eq!(constant("MAX_PATCH_SIDE"), 2 * MAX_SEARCH_PATCH + 1);
    assert_eq!(constant("MAX_GRID_SIDE"), 2 * (MAX_SEARCH_RADIUS + MAX_SEARCH_PATCH) + 1);
}

/// Compares a Rust `Params` layout with naga's layout of the WGSL struct: equal size, and
/// the same named (non-padding) fields at the same offsets with the same sizes.
fn compare_params(file: &str, rust: &ParamsLayout, wgsl: &(usize, Vec<(String, usize, usize)>)) -> Result<(), String> {
    if rust.size != wgsl.0 {
        return Err(format!("{file}: Rust Params is {} bytes, WGSL {}", rust.size, wgsl.0));
    }
    let named = |v: Vec<(String, usize, usize)>| -> Vec<(String, usize, usize)> {
        v.into_iter().filter(|f| !f.0.starts_with('_')).collect()
    };
    let rs = named(rust.fields.iter().map(|&(n, o, s)| (n.to_string(), o, s)).collect());
    let ws = named(wgsl.1.clone());
    if rs != ws {
        return Err(format!("{file}: Rust Params fields (name, offset, size)\n  {rs:?}\ndiffer from WGSL\n  {ws:?}"));
    }
    Ok(())
}

#[test]
fn params_structs_match_the_wgsl_layouts() {
    let layouts = params_layouts();
    let mut failures = Vec::new();
    for spec in SHADERS {
        let module = validate(spec).unwrap();
        let wgsl = reflect_params(&module).unwrap_or_else(|| panic!("{}: no uniform struct at binding 0", spec.file));
        let Some((_, rust)) = layouts.iter().find(|(s, _)| *s == spec.shader) else {
            failures.push(format!("{}: no Rust Params layout registered", spec.file));
            continue;
        };
        if let Err(e) = compare_params(spec.file, rust, &wgsl) {
            failures.push(e);
        }
    }
    assert_eq!(layouts.len(), SHADERS.len(), "one Rust Params layout per shader");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_params_check_catches_a_drifted_field() {
    // The check itself can fail: move one field, drop one, or grow the struct.
    let module = validate(Shader::Conv2d.spec()).unwrap();
    let wgsl = reflect_params(&module).unwrap();
    let (_, good) = params_layouts().into_iter().find(|(s, _)| *s == Shader::Conv2d).unwrap();
    assert!(compare_params("conv2d.wgsl", &good, &wgsl).is_ok());
    let mut moved = good.clone();
    moved.fields[1].1 += 4;
    assert!(compare_params("conv2d.wgsl", &moved, &wgsl).is_err());
    let mut dropped = good.clone();
    dropped.fields.pop();
    assert!(compare_params("conv2d.wgsl", &dropped, &wgsl).is_err());
    let mut grown = good;
    grown.size += 16;
    assert!(compare_params("conv2d.wgsl", &grown, &wgsl).is_err());
}

fn workgroup_size(shader: Shader) -> [u32; 3] {
    validate(shader.spec()).unwrap().entry_points[0].workgroup_size
}

/// The literal a shader's `const NAME` is initialised with.
fn const_literal(shader: Shader, name: &str) -> naga::Literal {
    let module = validate(shader.spec()).unwrap();
    let (_, c) = module
        .constants
        .iter()
        .find(|(_, c)| c.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{}: no const {name}", shader.spec().file));
    match module.global_expressions[c.init] {
        naga::Expression::Literal(literal) => literal,
        ref e => panic!("{}: const {name} is {e:?}", shader.spec().file),
    }
}

fn const_u32(shader: Shader, name: &str) -> u32 {
    match const_literal(shader, name) {
        naga::Literal::U32(v) => v,
        other => panic!("{}: const {name} is {other:?}, not u32", shader.spec().file),
    }
}

fn const_f32(shader: Shader, name: &str) -> f32 {
    match const_literal(shader, name) {
        naga::Literal::F32(v) => v,
        other => panic!("{}: const {name} is {other:?}, not f32", shader.spec().file),
    }
}

#[test]
fn workgroup_sizes_and_blocks_match_the_dispatch_arithmetic() {
    use deepavo::gpu::head::{REDUCE_WORKGROUP, SPLIT_K_WORKGROUP};
    use deepavo::gpu::GpuConv;
    let [wx, wy] = GpuConv::WORKGROUP;
    assert_eq!(workgroup_size(Shader::Conv2d), [wx as u32, wy as u32, 1]);
    assert_eq!(const_u32(Shader::Conv2d, "PX") as usize, GpuConv::PIXEL_BLOCK);
    assert_eq!(const_u32(Shader::Conv2d, "OCB") as usize, GpuConv::OUT_CHANNEL_BLOCK);
    assert_eq!(const_u32(Shader::Conv2d, "OCV") * 4, const_u32(Shader::Conv2d, "OCB"));
    // The subgroup convolution shares conv2d.wgsl's weight packing and blocks; its 1-D
    // workgroup covers SUBGROUP_WORKGROUP * PIXEL_BLOCK pixels of the row-major order.
    let sg = Shader::Conv2dSubgroup;
    assert_eq!(workgroup_size(sg), [GpuConv::SUBGROUP_WORKGROUP as u32, 1, 1]);
    assert_eq!(const_u32(sg, "WG") as usize, GpuConv::SUBGROUP_WORKGROUP);
    assert_eq!(const_u32(sg, "PX") as usize, GpuConv::PIXEL_BLOCK);
    assert_eq!(const_u32(sg, "OCB") as usize, GpuConv::OUT_CHANNEL_BLOCK);
    assert_eq!(const_u32(sg, "MAX_PROBLEMS") as usize, GpuConv::MAX_BATCH);
    assert_eq!(workgroup_size(Shader::FullyConnected), [SPLIT_K_WORKGROUP as u32, 1, 1]);
    assert_eq!(const_u32(Shader::FullyConnected, "WG") as usize, SPLIT_K_WORKGROUP);
    assert_eq!(workgroup_size(Shader::FcReduce), [REDUCE_WORKGROUP as u32, 1, 1]);
    assert_eq!(const_u32(Shader::FullyConnected, "SPLIT") as usize, deepavo::gpu::head::SPLIT_K_INPUTS);
    // The subgroup variant: the same split and workgroup, SUBGROUP_SHARE lanes per round.
    let fc = Shader::FullyConnectedSubgroup;
    assert_eq!(workgroup_size(fc), [SPLIT_K_WORKGROUP as u32, 1, 1]);
    assert_eq!(const_u32(fc, "WG") as usize, SPLIT_K_WORKGROUP);
    assert_eq!(const_u32(fc, "SPLIT") as usize, deepavo::gpu::head::SPLIT_K_INPUTS);
    assert_eq!(const_u32(fc, "SHARE") as usize, deepavo::gpu::head::SUBGROUP_SHARE);
    // The CBAM shaders' limits and blocks.
    use deepavo::gpu::cbam;
    assert_eq!(const_u32(Shader::CbamGateSpatialPool, "MAX_CHANNELS") as usize, cbam::MAX_CHANNELS);
    assert_eq!(const_u32(Shader::CbamGateSpatialPool, "MAX_HIDDEN") as usize, cbam::MAX_HIDDEN);
    assert_eq!(const_u32(Shader::CbamGateSpatialPool, "WG") as usize, cbam::GATE_WORKGROUP);
    assert_eq!(workgroup_size(Shader::CbamGateSpatialPool), [cbam::GATE_WORKGROUP as u32, 1, 1]);
    assert_eq!(const_u32(Shader::CbamGatePool, "TILE") as usize, cbam::POOL_TILE);
    assert_eq!(workgroup_size(Shader::CbamGatePool), [cbam::POOL_TILE as u32, cbam::POOL_TILE as u32, 1]);
    assert_eq!(const_u32(Shader::CbamGatePool, "MAX_REGION_SIDE") as usize, cbam::POOL_MAX_REGION_SIDE);
    assert_eq!(
        const_u32(Shader::CbamGatePool, "MAX_POOL_TAPS") as usize,
        cbam::POOL_MAX_KERNEL * cbam::POOL_MAX_KERNEL
    );
    assert_eq!(const_u32(Shader::Conv2d, "MAX_PROBLEMS") as usize, GpuConv::MAX_BATCH);
    // The dense-inverse-search shaders: 2-D tiles of the dispatch arithmetic, and the
    // limits their private and workgroup arrays are sized for.
    use deepavo::gpu::ops::TILE;
    for shader in [Shader::DisPatchSearch, Shader::DisDensify, Shader::DisRefine, Shader::FlowUpsample] {
        assert_eq!(workgroup_size(shader), [TILE, TILE, 1], "{}", shader.spec().file);
    }
    let max_patch = deepavo::cpu::MAX_PATCH_SIZE as u32;
    assert_eq!(const_u32(Shader::DisPatchSearch, "MAX_PATCH_PIXELS"), max_patch * max_patch);
    let refine = Shader::DisRefine;
    let sweeps = deepavo::gpu::MAX_REFINE_SWEEPS as u32;
    assert_eq!(const_u32(refine, "TILE"), TILE);
    assert_eq!(const_u32(refine, "MAX_SWEEPS"), sweeps);
    assert_eq!(const_u32(refine, "MAX_SIDE"), TILE + 2 * sweeps);
    assert_eq!(const_u32(refine, "MAX_CELLS"), (TILE + 2 * sweeps) * (TILE + 2 * sweeps));
    assert!(const_u32(refine, "CELLS_PER_INVOCATION") * TILE * TILE >= const_u32(refine, "MAX_CELLS"));
    assert_eq!(const_f32(refine, "ZETA2"), deepavo::cpu::REFINE_ZETA2);
    assert_eq!(const_f32(refine, "EPS2"), deepavo::cpu::REFINE_EPS2);
}
