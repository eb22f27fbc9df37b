//! Every shader parses and validates with naga (all validation flags), and the binding
//! list in the Rust registry mirrors the shader's declarations.

use deepavo::gpu::registry::{reflect_bindings, validate, Binding, ShaderSpec, SHADERS};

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
    };
    let err = validate(&broken).unwrap_err().to_string();
    assert!(err.contains("broken.wgsl"), "error does not name the shader: {err}");
    assert!(err.contains("f32") || err.contains("type"), "error does not carry naga's message: {err}");
}

#[test]
fn flow_search_arrays_fit_the_rust_limits() {
    // The shader's private arrays are sized by its MAX_* constants; the op entry refuses
    // radii beyond MAX_SEARCH_*. The two must describe the same bound.
    use deepavo::gpu::{Shader, MAX_SEARCH_PATCH, MAX_SEARCH_RADIUS};
    let source = Shader::FlowSearch.spec().source;
    let constant = |name: &str| -> usize {
        let line = source.lines().find(|l| l.starts_with(&format!("const {name}: u32 = "))).expect(name);
        let value = line.split('=').nth(1).unwrap().trim().split('u').next().unwrap();
        value.parse().unwrap_or_else(|_| panic!("{name}: cannot read '{line}'"))
    };
    assert_eq!(constant("MAX_PATCH_SIDE"), 2 * MAX_SEARCH_PATCH + 1);
    assert_eq!(constant("MAX_GRID_SIDE"), 2 * (MAX_SEARCH_RADIUS + MAX_SEARCH_PATCH) + 1);
}
