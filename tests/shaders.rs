//! Every shader composes, parses and validates with naga (all validation flags), its
//! interface can be read from it (the registry holds no binding list), and the Rust side's
//! `Params` structs, limits and dispatch arithmetic agree with what naga reads.

use deepavo::gpu::compose::{compose, SHARED_MODULES};
use deepavo::gpu::registry::{
    params_layouts, reflect_bindings, reflect_params, reflect_workgroup_size, validate, Binding, ParamsLayout,
    ShaderSpec, SHADERS,
};
use deepavo::gpu::Shader;

fn module(shader: Shader) -> naga::Module {
    validate(shader.spec()).unwrap().1
}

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
fn every_shader_declares_bindings_the_engine_can_derive() {
    // Params uniform at binding 0, then storage buffers numbered 1, 2, ...: what
    // `Kernels` builds the layouts from. A variant keeps its stage's interface.
    for spec in SHADERS {
        let (_, m) = validate(spec).unwrap();
        let bindings = reflect_bindings(spec.name, &m).unwrap_or_else(|e| panic!("{e}"));
        assert!(bindings[1..].iter().all(|b| *b != Binding::Uniform), "{}: {bindings:?}", spec.name);
        reflect_workgroup_size(spec.name, &m).unwrap_or_else(|e| panic!("{e}"));
    }
    for (variant, base) in [
        (Shader::Conv2dSubgroup, Shader::Conv2d),
        (Shader::CbamChannelPoolSubgroup, Shader::CbamChannelPool),
        (Shader::FullyConnectedSubgroup, Shader::FullyConnected),
    ] {
        let read = |s: Shader| reflect_bindings(s.spec().name, &module(s)).unwrap();
        assert_eq!(read(variant), read(base), "{}", variant.spec().name);
        assert_eq!(variant.spec().file, base.spec().file, "a variant is a define of its stage's source");
    }
}

#[test]
fn bindings_the_engine_cannot_bind_are_refused() {
    let parse = |src: &str| naga::front::wgsl::parse_str(src).unwrap();
    let gap = parse(
        "struct P { n: u32 }
        @group(0) @binding(0) var<uniform> p: P;
        @group(0) @binding(2) var<storage, read_write> out: array<f32>;
        @compute @workgroup_size(8) fn main() { out[0] = f32(p.n); }",
    );
    let err = reflect_bindings("gap.wgsl", &gap).unwrap_err().to_string();
    assert!(err.contains("gap.wgsl") && err.contains("@binding(2)"), "{err}");
    let no_uniform = parse(
        "@group(0) @binding(0) var<storage, read_write> out: array<f32>;
        @compute @workgroup_size(8) fn main() { out[0] = 1.0; }",
    );
    assert!(reflect_bindings("u.wgsl", &no_uniform).unwrap_err().to_string().contains("uniform"));
    let overridden = parse(
        "override WG: u32 = 8u;
        @compute @workgroup_size(WG) fn main() { }",
    );
    assert!(reflect_workgroup_size("o.wgsl", &overridden).unwrap_err().to_string().contains("constant"));
}

#[test]
fn every_wgsl_file_is_registered() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    for entry in std::fs::read_dir(&root).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".wgsl") {
            assert!(SHADERS.iter().any(|s| s.file == name), "{name} is in shaders/ but not in the registry");
        }
    }
    // Every shared module is known to the composer and imported by some stage.
    for entry in std::fs::read_dir(root.join("shared")).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        let module = name.strip_suffix(".wgsl").unwrap_or_else(|| panic!("shaders/shared/{name} is not WGSL"));
        assert!(SHARED_MODULES.iter().any(|(n, _)| *n == module), "shaders/shared/{name} is not in SHARED_MODULES");
        let import = format!("#import {module}");
        assert!(SHADERS.iter().any(|s| s.source.contains(&import)), "no shader imports {module}");
    }
}

#[test]
fn the_composer_keeps_the_defined_blocks_and_pastes_imports_once() {
    let source = "#import plane\n#import plane\na\n#ifdef X\nb\n#ifndef Y\nc\n#else\nd\n#endif\n#else\ne\n#endif\nf\n";
    let kept = |defines: &[&str]| -> Vec<String> {
        compose("t.wgsl", source, defines)
            .unwrap()
            .lines()
            .filter(|l| l.len() == 1 && *l != "}")
            .map(str::to_string)
            .collect()
    };
    assert_eq!(kept(&[]), ["a", "e", "f"]);
    assert_eq!(kept(&["X"]), ["a", "b", "c", "f"]);
    assert_eq!(kept(&["X", "Y"]), ["a", "b", "d", "f"]);
    let once = compose("t.wgsl", source, &[]).unwrap();
    assert_eq!(once.matches("fn lerp2(").count(), 1, "an import is pasted once");
    // Directive lines stay lines, so a line keeps its number when nothing above it is imported.
    assert_eq!(compose("t.wgsl", "#ifdef X\nb\n#endif\nc\n", &[]).unwrap(), "\n\n\nc\n");
}

#[test]
fn the_composer_names_the_file_and_line_of_a_bad_directive() {
    for (source, expected) in [
        ("a\n#import nowhere\n", "line 2: no shared module 'nowhere'"),
        ("#ifdef X\na\n", "line 1: #ifdef without #endif"),
        ("#endif\n", "line 1: #endif without #ifdef"),
        ("#ifdef X\n#else\n#else\n#endif\n", "line 3: a second #else"),
        ("#define X\n", "line 1: unknown directive #define"),
        ("#ifdef\n#endif\n", "line 1: #ifdef needs a define"),
        ("#ifdef X Y\n#endif\n", "line 1: unexpected 'Y'"),
        ("a\n#bindings uniform p: P; write x: array<f32>\n", "line 2: #bindings: 'write' in 'write x: array<f32>'"),
        ("#bindings read x\n", "line 1: #bindings: 'read x' is not 'kind name: type'"),
        ("#bindings\n", "line 1: #bindings lists nothing"),
        ("#params a, 2b\n", "line 1: #params: '2b' in '2b' is not a field name"),
        ("#params a, m: mat4x4<f32>\n", "line 1: #params: 'mat4x4<f32>' of 'm' is not u32"),
        ("#params\n", "line 1: #params lists nothing"),
        ("#paramsx a\n", "line 1: unknown directive #paramsx"),
    ] {
        let err = compose("bad.wgsl", source, &[]).unwrap_err().to_string();
        assert!(err.contains("bad.wgsl") && err.contains(expected), "{source:?}: {err}");
    }
}

#[test]
fn bindings_are_numbered_in_their_order_on_one_line() {
    let source =
        "// x\n#bindings uniform p: Params; read a: array<f32>;  read_write out: array<vec4<f32>>\nfn f() {}\n";
    let composed = compose("b.wgsl", source, &[]).unwrap();
    let lines: Vec<&str> = composed.lines().collect();
    assert_eq!(lines.len(), 3, "the line count is kept: {composed}");
    assert_eq!(
        lines[1],
        "@group(0) @binding(0) var<uniform> p: Params; @group(0) @binding(1) var<storage, read> a: array<f32>; \
         @group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;"
    );
    // Inside a block that is not kept, nothing is declared.
    let composed = compose("b.wgsl", "#ifdef X\n#bindings read a: array<f32>\n#endif\n", &[]).unwrap();
    assert!(!composed.contains("@binding"), "{composed}");
}

#[test]
fn params_derive_the_uniform_padding() {
    // Vector fields start on 16 bytes and the struct ends on 16; naga agrees with the offsets.
    let source = "#params a, s: f32, v: vec2<f32>, maps: array<vec4<u32>, 2>, b\n\
                  @group(0) @binding(0) var<uniform> p: Params;\n\
                  @compute @workgroup_size(1) fn main() { _ = p.a; }\n";
    let composed = compose("p.wgsl", source, &[]).unwrap();
    assert_eq!(
        composed.lines().next().unwrap(),
        "struct Params { a: u32, s: f32, v: vec2<f32>, maps: array<vec4<u32>, 2>, b: u32, _pad0: u32, _pad1: u32, _pad2: u32 }"
    );
    let module = naga::front::wgsl::parse_str(&composed).unwrap();
    let (size, fields) = reflect_params(&module).unwrap();
    let offsets: Vec<(&str, usize)> = fields.iter().map(|(n, o, _)| (n.as_str(), *o)).collect();
    assert_eq!(size, 64);
    assert_eq!(&offsets[..5], [("a", 0), ("s", 4), ("v", 8), ("maps", 16), ("b", 48)]);
    let composed = compose("p.wgsl", "#params a, m: vec4<f32>\n", &[]).unwrap();
    assert_eq!(composed, "struct Params { a: u32, _pad0: u32, _pad1: u32, _pad2: u32, m: vec4<f32> }\n");
}

#[test]
fn a_broken_shader_fails_with_nagas_message() {
    let broken = ShaderSpec {
        shader: SHADERS[0].shader,
        name: "broken.wgsl",
        file: "broken.wgsl",
        source: "@compute @workgroup_size(1) fn main() { let x: f32 = 1u; }",
        defines: &[],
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
        let (_, module) = validate(spec).unwrap();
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
    let wgsl = reflect_params(&module(Shader::Conv2d)).unwrap();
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
    reflect_workgroup_size(shader.spec().name, &module(shader)).unwrap()
}

/// The literal a shader's `const NAME` is initialised with.
fn const_literal(shader: Shader, name: &str) -> naga::Literal {
    let module = module(shader);
    let (_, c) = module
        .constants
        .iter()
        .find(|(_, c)| c.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{}: no const {name}", shader.spec().name));
    match module.global_expressions[c.init] {
        naga::Expression::Literal(literal) => literal,
        ref e => panic!("{}: const {name} is {e:?}", shader.spec().name),
    }
}

fn const_u32(shader: Shader, name: &str) -> u32 {
    match const_literal(shader, name) {
        naga::Literal::U32(v) => v,
        other => panic!("{}: const {name} is {other:?}, not u32", shader.spec().name),
    }
}

fn const_f32(shader: Shader, name: &str) -> f32 {
    match const_literal(shader, name) {
        naga::Literal::F32(v) => v,
        other => panic!("{}: const {name} is {other:?}, not f32", shader.spec().name),
    }
}

#[test]
fn workgroup_sizes_and_blocks_match_the_dispatch_arithmetic() {
    // The ops cover their invocations with the workgroup size naga reads from each shader
    // (`Kernels::cover`); what the Rust side still states are the blocks an invocation
    // takes and the limits the shaders' arrays are sized for.
    use deepavo::gpu::GpuConv;
    for conv in [Shader::Conv2d, Shader::Conv2dSubgroup] {
        assert_eq!(const_u32(conv, "PX") as usize, GpuConv::PIXEL_BLOCK);
        assert_eq!(const_u32(conv, "OCB") as usize, GpuConv::OUT_CHANNEL_BLOCK);
        assert_eq!(const_u32(conv, "MAX_PROBLEMS") as usize, GpuConv::MAX_BATCH);
    }
    assert_eq!(const_u32(Shader::Conv2d, "OCV") * 4, const_u32(Shader::Conv2d, "OCB"));
    // The subgroup variant is one-dimensional (subgroup builtins require it).
    assert_eq!(workgroup_size(Shader::Conv2dSubgroup), [const_u32(Shader::Conv2dSubgroup, "WG"), 1, 1]);
    for fc in [Shader::FullyConnected, Shader::FullyConnectedSubgroup] {
        // One output per invocation along x, one split per workgroup along y.
        assert_eq!(workgroup_size(fc), [const_u32(fc, "WG"), 1, 1]);
        assert_eq!(const_u32(fc, "SPLIT") as usize, deepavo::gpu::head::SPLIT_K_INPUTS);
        assert_eq!(const_u32(fc, "SHARE") as usize, deepavo::gpu::head::SUBGROUP_SHARE);
    }
    assert_eq!(workgroup_size(Shader::FcReduce)[1..], [1, 1]);
    for pool in [Shader::CbamChannelPool, Shader::CbamChannelPoolSubgroup] {
        // One workgroup per (channel, map), whatever its size.
        assert_eq!(workgroup_size(pool), [const_u32(pool, "WG"), 1, 1]);
    }
    // The CBAM shaders' limits and blocks.
    use deepavo::gpu::cbam;
    assert_eq!(const_u32(Shader::CbamGateSpatialPool, "MAX_CHANNELS") as usize, cbam::MAX_CHANNELS);
    assert_eq!(const_u32(Shader::CbamGateSpatialPool, "MAX_HIDDEN") as usize, cbam::MAX_HIDDEN);
    assert_eq!(workgroup_size(Shader::CbamGateSpatialPool), [const_u32(Shader::CbamGateSpatialPool, "WG"), 1, 1]);
    assert_eq!(const_u32(Shader::CbamGatePool, "TILE") as usize, cbam::POOL_TILE);
    assert_eq!(workgroup_size(Shader::CbamGatePool), [cbam::POOL_TILE as u32, cbam::POOL_TILE as u32, 1]);
    assert_eq!(const_u32(Shader::CbamGatePool, "MAX_REGION_SIDE") as usize, cbam::POOL_MAX_REGION_SIDE);
    assert_eq!(
        const_u32(Shader::CbamGatePool, "MAX_POOL_TAPS") as usize,
        cbam::POOL_MAX_KERNEL * cbam::POOL_MAX_KERNEL
    );
    // The dense-inverse-search shaders: the limits their private and workgroup arrays are
    // sized for; dis_refine's tile is its workgroup.
    let refine = Shader::DisRefine;
    let tile = const_u32(refine, "TILE");
    assert_eq!(workgroup_size(refine), [tile, tile, 1]);
    assert_eq!(const_u32(refine, "INVOCATIONS"), tile * tile);
    let max_patch = deepavo::cpu::MAX_PATCH_SIZE as u32;
    assert_eq!(const_u32(Shader::DisPatchSearch, "MAX_PATCH_SIDE"), max_patch);
    assert_eq!(const_u32(Shader::DisPatchSearch, "MAX_PATCH_PIXELS"), max_patch * max_patch);
    assert_eq!(const_u32(Shader::DisPropagate, "MAX_PATCH_SIDE"), max_patch);
    assert_eq!(const_u32(Shader::DisPropagate, "MAX_PATCH_PIXELS"), max_patch * max_patch);
    let sweeps = deepavo::gpu::MAX_REFINE_SWEEPS as u32;
    assert_eq!(const_u32(refine, "MAX_SWEEPS"), sweeps);
    assert_eq!(const_u32(refine, "MAX_SIDE"), tile + 2 * sweeps);
    assert_eq!(const_u32(refine, "MAX_CELLS"), (tile + 2 * sweeps) * (tile + 2 * sweeps));
    assert!(const_u32(refine, "CELLS_PER_INVOCATION") * tile * tile >= const_u32(refine, "MAX_CELLS"));
    // Its workgroup memory (increments u, v and the smoothness weights) fits WebGPU's
    // default limit, the one every adapter offers.
    assert!(3 * 4 * const_u32(refine, "MAX_CELLS") <= 16384);
    assert_eq!(const_f32(refine, "ZETA2"), deepavo::cpu::REFINE_ZETA2);
    assert_eq!(const_f32(refine, "EPS2"), deepavo::cpu::REFINE_EPS2);
    // The Lucas-Kanade step: its tile is its workgroup, grown by the largest radius the
    // Rust side accepts; its five product planes fit the default workgroup memory.
    use deepavo::cpu::LucasKanadeStep;
    let lk = Shader::DisLucasKanade;
    let tile = const_u32(lk, "TILE");
    assert_eq!(workgroup_size(lk), [tile, tile, 1]);
    assert_eq!(const_u32(lk, "INVOCATIONS"), tile * tile);
    let radius = LucasKanadeStep::MAX_RADIUS as u32;
    assert_eq!(const_u32(lk, "MAX_RADIUS"), radius);
    assert_eq!(const_u32(lk, "MAX_SIDE"), tile + 2 * radius);
    assert_eq!(const_u32(lk, "MAX_CELLS"), (tile + 2 * radius) * (tile + 2 * radius));
    assert!(const_u32(lk, "CELLS_PER_INVOCATION") * tile * tile >= const_u32(lk, "MAX_CELLS"));
    assert!(5 * 4 * const_u32(lk, "MAX_CELLS") <= 16384);
    assert_eq!(const_f32(lk, "LIMIT"), LucasKanadeStep::LIMIT);
}
