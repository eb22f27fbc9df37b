//! The pose network: GPU path vs CPU reference for every attention variant at the full
//! 1226x370 input and a smaller one, and one test per loader error.

mod common;

use std::collections::HashMap;
use std::path::Path;

use common::{assert_close, assert_mentions, engine, loader_error, Named, Rng};
use deepavo::cpu::Tensor;
use deepavo::gpu::{ContextOptions, Engine};
use deepavo::layers::Shape3;
use deepavo::model::pose::{forward_cpu, Attention, FlowSource, PoseConfig, PoseGpu, PoseWeights};
use deepavo::model::{serialize, StoredDtype};

/// A smooth, driving-like flow (expansion from a focus near the centre plus rotation and
/// noise), so activations sit in a realistic range.
fn driving_flow(h: usize, w: usize, seed: u64) -> Tensor {
    let mut rng = Rng::new(seed);
    let (cx, cy) = (w as f32 * rng.uniform(0.4, 0.6), h as f32 * rng.uniform(0.4, 0.6));
    let (zoom, yaw) = (rng.uniform(0.02, 0.08), rng.uniform(-8.0, 8.0));
    let mut t = Tensor::zeros(Shape3::new(2, h, w));
    for y in 0..h {
        for x in 0..w {
            *t.at_mut(0, y, x) = (x as f32 - cx) * zoom + yaw + rng.uniform(-0.5, 0.5);
            *t.at_mut(1, y, x) = (y as f32 - cy) * zoom + rng.uniform(-0.5, 0.5);
        }
    }
    t
}

fn config(h: usize, w: usize, attention: Attention) -> PoseConfig {
    PoseConfig { input_height: h, input_width: w, attention }
}

#[test]
fn gpu_matches_cpu_for_every_variant_and_size() {
    gpu_matches_cpu_on(engine(), &[(370, 1226), (101, 203)]);
}

/// The same on an engine without subgroups: the workgroup-memory channel statistics and
/// conv2d.wgsl's four-branch dispatches (the default engine on lavapipe runs the subgroup
/// shaders).
#[test]
fn gpu_matches_cpu_without_subgroups() {
    let e = Engine::with_options(ContextOptions { subgroup: false }).expect("an engine without subgroups");
    gpu_matches_cpu_on(&e, &[(101, 203)]);
}

fn gpu_matches_cpu_on(e: &Engine, sizes: &[(usize, usize)]) {
    for &(h, w) in sizes {
        for (v, attention) in [Attention::Cbam, Attention::Se, Attention::None].into_iter().enumerate() {
            let weights = PoseWeights::random(config(h, w, attention), &[64, 16], 100 + v as u64).unwrap();
            let flow = driving_flow(h, w, 7 + v as u64);
            let want = forward_cpu(&weights, &flow).unwrap();
            let net = PoseGpu::new(e, &weights, FlowSource::Host).unwrap();
            let got = net.run_host(&e.ctx, &flow.data).unwrap();
            let what = format!("{} at {h}x{w}", attention.name());
            // Features first, so a failure says whether the branches or the head diverge.
            let want_features = deepavo::model::pose::forward_features_cpu(&weights, &flow).unwrap();
            let got_features = net.features().download(&e.ctx).unwrap();
            assert_close(&format!("{what}: branch features"), &got_features, &want_features, 1e-5, 1e-4);
            assert_close(
                &format!("{what}: (dp, dphi)"),
                &[got.delta_p_m, got.delta_phi_rad],
                &[want.delta_p_m, want.delta_phi_rad],
                1e-5,
                1e-4,
            );
            assert!(want.delta_p_m.abs() > 1e-3, "{what}: degenerate output {want:?}");
        }
    }
}

#[test]
fn gpu_reads_the_flow_from_a_gpu_buffer_without_a_copy() {
    let e = engine();
    let (h, w) = (64, 130);
    let weights = PoseWeights::random(config(h, w, Attention::Cbam), &[32], 5).unwrap();
    let flow = driving_flow(h, w, 3);
    // The flow sits at an offset of a larger buffer, as a flow stage's output might.
    let mut data = vec![9.0; 10];
    data.extend_from_slice(&flow.data);
    let buffer = deepavo::gpu::GpuTensor::from_slice(&e.ctx, &data, &[data.len()], "flow stage output").unwrap();
    let net = PoseGpu::new(e, &weights, FlowSource::Gpu(buffer.slice(10, flow.data.len()).unwrap())).unwrap();
    let got = net.run(&e.ctx).unwrap();
    let want = forward_cpu(&weights, &flow).unwrap();
    assert_close(
        "gpu-buffer flow",
        &[got.delta_p_m, got.delta_phi_rad],
        &[want.delta_p_m, want.delta_phi_rad],
        1e-5,
        1e-4,
    );
    assert!(net.run_host(&e.ctx, &flow.data).is_err(), "a GPU-fed network has no host input");
}

#[test]
fn save_and_load_round_trip_in_every_dtype() {
    let weights = PoseWeights::random(config(64, 130, Attention::Cbam), &[32], 9).unwrap();
    let flow = driving_flow(64, 130, 1);
    let want = forward_cpu(&weights, &flow).unwrap();
    for (dtype, tol) in [(StoredDtype::F32, 0.0), (StoredDtype::F16, 2e-2), (StoredDtype::Bf16, 1e-1)] {
        let bytes = weights.to_bytes(dtype).unwrap();
        let loaded = PoseWeights::from_bytes(&bytes, Path::new("mem.safetensors")).unwrap();
        assert_eq!(loaded.stored_dtype, dtype);
        if dtype == StoredDtype::F32 {
            assert_eq!(loaded.branches, weights.branches);
            assert_eq!(loaded.head, weights.head);
        }
        let got = forward_cpu(&loaded, &flow).unwrap();
        let err = (got.delta_p_m - want.delta_p_m).abs().max((got.delta_phi_rad - want.delta_phi_rad).abs());
        assert!(err <= tol * (1.0 + want.delta_p_m.abs()), "{dtype:?}: output moved by {err}");
    }
}

// ---- loader errors: each names the tensor or key and what was expected ----

fn valid_parts() -> (Named, HashMap<String, String>) {
    let w = PoseWeights::random(config(64, 130, Attention::Cbam), &[32], 11).unwrap();
    (w.named_tensors(), w.file_metadata())
}

fn load_err(tensors: &Named, meta: &HashMap<String, String>) -> String {
    loader_error(tensors, meta, PoseWeights::from_bytes)
}

#[test]
fn the_valid_parts_load() {
    let (t, m) = valid_parts();
    let bytes = serialize(&t, m, StoredDtype::F32).unwrap();
    PoseWeights::from_bytes(&bytes, Path::new("ok.safetensors")).unwrap();
}

#[test]
fn missing_tensor_is_named() {
    let (mut t, m) = valid_parts();
    t.retain(|(n, _, _)| n != "branch2.att1.channel.fc2.weight");
    assert_mentions(&load_err(&t, &m), &["missing tensor", "branch2.att1.channel.fc2.weight"]);
}

#[test]
fn unexpected_tensor_is_named() {
    let (mut t, m) = valid_parts();
    t.push(("branch1.conv3.weight".into(), vec![2], vec![0.0, 1.0]));
    assert_mentions(&load_err(&t, &m), &["unexpected tensor", "branch1.conv3.weight"]);
}

#[test]
fn spatial_tensors_in_an_se_file_are_unexpected() {
    let (t, mut m) = valid_parts();
    m.insert("attention".into(), "se".into());
    assert_mentions(&load_err(&t, &m), &["unexpected tensor", "spatial"]);
}

#[test]
fn wrong_rank_is_reported() {
    let (mut t, m) = valid_parts();
    let e = t.iter_mut().find(|(n, _, _)| n == "branch0.conv2.weight").unwrap();
    e.1 = vec![20, 64 * 9];
    assert_mentions(&load_err(&t, &m), &["branch0.conv2.weight", "rank 2", "expected [20, 64, 3, 3]"]);
}

#[test]
fn wrong_shape_is_reported() {
    let (mut t, m) = valid_parts();
    let e = t.iter_mut().find(|(n, _, _)| n == "branch3.conv1.weight").unwrap();
    e.1 = vec![64, 3, 9, 6];
    assert_mentions(&load_err(&t, &m), &["branch3.conv1.weight", "[64, 3, 9, 6]", "expected [64, 2, 9, 9]"]);
}

#[test]
fn inconsistent_hidden_width_is_reported() {
    let (mut t, m) = valid_parts();
    for name in ["branch1.att1.channel.fc1.weight", "branch1.att1.channel.fc1.bias", "branch1.att1.channel.fc2.weight"]
    {
        let e = t.iter_mut().find(|(n, _, _)| n == name).unwrap();
        e.1 = e.1.iter().map(|&d| if d == 4 { 5 } else { d }).collect();
        e.2 = vec![0.1; e.1.iter().product()];
    }
    assert_mentions(&load_err(&t, &m), &["branch1.att1.channel.fc1", "R1 = 4"]);
}

#[test]
fn input_size_that_does_not_match_the_first_fc_layer_is_reported() {
    let (t, mut m) = valid_parts();
    m.insert("input_height".into(), "370".into());
    m.insert("input_width".into(), "1226".into());
    assert_mentions(&load_err(&t, &m), &["1226x370", "37280 features", "head.fc0.weight"]);
}

#[test]
fn nan_and_inf_are_reported() {
    for bad in [f32::NAN, f32::INFINITY] {
        let (mut t, m) = valid_parts();
        let e = t.iter_mut().find(|(n, _, _)| n == "head.fc1.bias").unwrap();
        e.2[1] = bad;
        assert_mentions(&load_err(&t, &m), &["head.fc1.bias", "non-finite"]);
    }
}

#[test]
fn wrong_dtype_is_reported() {
    let (t, m) = valid_parts();
    let bytes = serialize(&t, m, StoredDtype::F32).unwrap();
    // Re-encode one tensor as I32 with the raw safetensors API.
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut owned: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> =
        st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
    let e = owned.iter_mut().find(|x| x.0 == "branch0.conv1.bias").unwrap();
    e.1 = safetensors::Dtype::I32;
    let views: Vec<(String, safetensors::tensor::TensorView)> = owned
        .iter()
        .map(|(n, d, s, b)| (n.clone(), safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap()))
        .collect();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let bad = safetensors::serialize(views, meta.metadata().clone()).unwrap();
    let err = PoseWeights::from_bytes(&bad, Path::new("bad.safetensors")).unwrap_err().to_string();
    assert_mentions(&err, &["branch0.conv1.bias", "I32", "F32, F16, BF16"]);
}

#[test]
fn truncated_and_foreign_files_are_reported() {
    let (t, m) = valid_parts();
    let bytes = serialize(&t, m, StoredDtype::F32).unwrap();
    let err = PoseWeights::from_bytes(&bytes[..bytes.len() / 2], Path::new("bad.safetensors")).unwrap_err().to_string();
    assert_mentions(&err, &["tensor '", "end past the", "(truncated?)"]);
    let err = PoseWeights::from_bytes(&bytes[..20], Path::new("bad.safetensors")).unwrap_err().to_string();
    assert_mentions(&err, &["not a valid safetensors file"]);
    let err = PoseWeights::from_bytes(b"PIEH this is a flow file, not weights", Path::new("bad.safetensors"))
        .unwrap_err()
        .to_string();
    assert_mentions(&err, &["not a valid safetensors file"]);
    let missing = PoseWeights::load(Path::new("/nonexistent/deepavo.safetensors")).unwrap_err().to_string();
    assert!(missing.contains("/nonexistent/deepavo.safetensors"), "{missing}");
}

/// A safetensors file with a hand-written header: (name, dtype, shape, [begin, end]) and
/// `data_len` zero bytes of data.
fn raw_file(tensors: &[(&str, &str, &[u64], [u64; 2])], data_len: usize) -> Vec<u8> {
    let entries: Vec<String> = tensors
        .iter()
        .map(|(n, d, s, [b, e])| format!(r#""{n}":{{"dtype":"{d}","shape":{s:?},"data_offsets":[{b},{e}]}}"#))
        .collect();
    let header = format!("{{{}}}", entries.join(","));
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes.resize(bytes.len() + data_len, 0);
    bytes
}

#[test]
fn bad_data_offsets_name_the_tensor_at_fault() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(Vec<u8>, &[&str]); 5] = [
        // 'b' runs past the end of a 12-byte data section.
        (
            raw_file(&[("a", "F32", &[2], [0, 8]), ("b", "F32", &[2], [8, 16])], 12),
            &["tensor 'b'", "[8, 16]", "end past the 12 data bytes", "(truncated?)"],
        ),
        // 'z' leaves a gap after 'a' ('z' sorts after 'a' by name, 'm' would be between).
        (
            raw_file(&[("a", "F32", &[2], [0, 8]), ("z", "F32", &[2], [12, 20])], 20),
            &["tensor 'z'", "begin at byte 12", "tensor 'a' ends at byte 8", "a gap"],
        ),
        // 'b' overlaps 'a'.
        (
            raw_file(&[("a", "F32", &[2], [0, 8]), ("b", "F32", &[2], [4, 12])], 12),
            &["tensor 'b'", "tensor 'a' ends at byte 8", "an overlap"],
        ),
        // 'w' is two F16 values but spans 8 bytes.
        (raw_file(&[("w", "F16", &[2], [0, 8])], 8), &["tensor 'w'", "needs 4 bytes", "span 8"]),
        // Offsets that run backwards.
        (raw_file(&[("w", "F32", &[0], [8, 0])], 8), &["tensor 'w'", "run backwards"]),
    ];
    for (k, (bytes, parts)) in cases.iter().enumerate() {
        let from_bytes = PoseWeights::from_bytes(bytes, Path::new("bad.safetensors")).unwrap_err().to_string();
        assert_mentions(&from_bytes, parts);
        let path = dir.path().join(format!("case{k}/bad.safetensors"));
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, bytes).unwrap();
        assert_mentions(&PoseWeights::load(&path).unwrap_err().to_string(), parts);
    }
}

#[test]
fn metadata_errors_name_the_key() {
    for (key, value, expect) in [
        ("format", Some("pwcnet"), "'format' is 'pwcnet'"),
        ("attention", Some("nonlocal"), "cbam, se, none"),
        ("output", Some("se3"), "'planar'"),
        ("input_height", Some("-3"), "positive integer"),
        ("input_width", None, "missing __metadata__ key 'input_width'"),
        ("format_version", Some("7"), "version 1"),
    ] {
        let (t, mut m) = valid_parts();
        match value {
            Some(v) => m.insert(key.into(), v.into()),
            None => m.remove(key),
        };
        assert_mentions(&load_err(&t, &m), &[expect]);
    }
}

#[test]
fn batch_norm_is_folded_and_incomplete_groups_are_rejected() {
    let (mut t, m) = valid_parts();
    // gamma = 2, beta = 0.5, mean = 0.25, var = 3: conv1 of branch 0 becomes w * 2/sqrt(3 + eps).
    let before = PoseWeights::from_bytes(&serialize(&t, m.clone(), StoredDtype::F32).unwrap(), Path::new("a")).unwrap();
    for (suffix, v) in [("weight", 2.0), ("bias", 0.5), ("running_mean", 0.25), ("running_var", 3.0)] {
        t.push((format!("branch0.bn1.{suffix}"), vec![64], vec![v; 64]));
    }
    let after = PoseWeights::from_bytes(&serialize(&t, m.clone(), StoredDtype::F32).unwrap(), Path::new("b")).unwrap();
    let s = 2.0 / (3.0f32 + 1e-5).sqrt();
    let (b, a) = (&before.branches[0].conv1, &after.branches[0].conv1);
    assert!((a.weight[17] - b.weight[17] * s).abs() < 1e-6);
    assert!((a.bias[5] - ((b.bias[5] - 0.25) * s + 0.5)).abs() < 1e-6);
    t.retain(|(n, _, _)| n != "branch0.bn1.running_var");
    assert_mentions(&load_err(&t, &m), &["missing tensor 'branch0.bn1.running_var'", "batch-norm group"]);
}

#[test]
fn batch_norm_that_would_fold_to_nan_is_rejected() {
    // A negative running_var (var + eps <= 0) would make NaN weights that ReLU hides.
    let (mut t, m) = valid_parts();
    for (suffix, v) in [("weight", 1.0), ("bias", 0.0), ("running_mean", 0.0), ("running_var", 1.0)] {
        let mut values = vec![v; 20];
        if suffix == "running_var" {
            values[7] = -0.5;
        }
        t.push((format!("branch2.bn2.{suffix}"), vec![20], values));
    }
    assert_mentions(&load_err(&t, &m), &["branch2.bn2.running_var[7]", "must be positive"]);
    // A huge gamma over a tiny variance overflows to infinity.
    let (mut t, m) = valid_parts();
    for (suffix, v) in [("weight", 3.0e38), ("bias", 0.0), ("running_mean", 0.0), ("running_var", 1.0e-12)] {
        t.push((format!("branch1.bn1.{suffix}"), vec![64], vec![v; 64]));
    }
    assert_mentions(&load_err(&t, &m), &["branch1.conv1 folded with branch1.bn1 is not finite"]);
}

#[test]
fn a_file_is_checked_against_its_header_before_it_is_read_whole() {
    let dir = tempfile::tempdir().unwrap();
    // A 1 GiB sparse file whose first 8 bytes claim a 10^12-byte header: refused from its
    // first 8 bytes.
    let huge = dir.path().join("bad.safetensors");
    let f = std::fs::File::create(&huge).unwrap();
    f.set_len(1 << 30).unwrap();
    {
        use std::io::{Seek, Write};
        let mut f = f;
        f.seek(std::io::SeekFrom::Start(0)).unwrap();
        f.write_all(&1_000_000_000_000u64.to_le_bytes()).unwrap();
    }
    let err = PoseWeights::load(&huge).unwrap_err().to_string();
    assert_mentions(&err, &["bad.safetensors", "a header of 1000000000000 bytes does not fit"]);
    // A valid file with bytes appended, or cut short: the header's sizes disagree.
    let (t, m) = valid_parts();
    let mut bytes = serialize(&t, m, StoredDtype::F32).unwrap();
    let full = bytes.len();
    bytes.extend_from_slice(&[0u8; 16]);
    let padded = dir.path().join("padded/bad.safetensors");
    std::fs::create_dir_all(padded.parent().unwrap()).unwrap();
    std::fs::write(&padded, &bytes).unwrap();
    assert_mentions(
        &PoseWeights::load(&padded).unwrap_err().to_string(),
        &["the tensors end at byte", "bytes no tensor of the header covers"],
    );
    let cut = dir.path().join("cut/bad.safetensors");
    std::fs::create_dir_all(cut.parent().unwrap()).unwrap();
    std::fs::write(&cut, &bytes[..full - 100]).unwrap();
    assert_mentions(&PoseWeights::load(&cut).unwrap_err().to_string(), &["bad.safetensors", "truncated"]);
    std::fs::write(&cut, b"tiny").unwrap();
    assert_mentions(&PoseWeights::load(&cut).unwrap_err().to_string(), &["fewer than the 8-byte header length"]);
}
