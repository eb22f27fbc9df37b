//! PWC-Net: the GPU path against the CPU reference stage by stage (pyramid levels, each
//! decoder's volume / upsampled inputs / dense block / flow, the refined flow and the final
//! flow) at a size that is resized (100x150 -> 128x192) and one that is not (128x192);
//! streaming equivalence; loader errors. Run with `cargo test --release --test pwc`
//! (the CPU reference is slow in debug builds).
//!
//! Weights are random with gain 1.4 (pwcnet.md, "Random weights for tests") so that every
//! stage does real work: the test also checks that warps move samples and mask pixels.

mod common;

use std::collections::HashMap;
use std::path::Path;

use common::{assert_mentions, engine, loader_error, Named, Rng};
use deepavo::cpu::Tensor;
use deepavo::model::pwc::{
    decoder_cpu, decoder_feature_channels, forward_cpu, refine_cpu, upscale_cpu, FrameSlot, PwcCpuOutput, PwcGpu,
    PwcWeights, BOTTOM_LEVEL, DENSE_TOTAL, TOP_LEVEL, VOLUME_CHANNELS,
};
use deepavo::model::{serialize, StoredDtype};

const GAIN: f32 = 1.4;

/// A smooth colour texture (random sinusoids and blobs), sampled through a similarity
/// motion: frame k shows the texture at (x, y) -> centre + (1 + k zoom) R(k rot) (p - centre) + k shift.
struct Scene {
    waves: Vec<[f32; 7]>,
}

impl Scene {
    fn new(seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let waves = (0..24)
            .map(|_| {
                let wavelength = rng.uniform(5.0, 40.0);
                let angle = rng.uniform(0.0, std::f32::consts::TAU);
                let k = std::f32::consts::TAU / wavelength;
                [
                    k * angle.cos(),
                    k * angle.sin(),
                    rng.uniform(0.0, 6.3),
                    rng.uniform(0.1, 1.0),
                    rng.uniform(0.1, 1.0),
                    rng.uniform(0.1, 1.0),
                    0.0,
                ]
            })
            .collect();
        Scene { waves }
    }

    /// RGB bytes of frame `k`.
    fn frame(&self, h: usize, w: usize, k: f32) -> Vec<u8> {
        let (cx, cy) = (w as f32 * 0.5, h as f32 * 0.45);
        let (zoom, rot, shift) = (1.0 + 0.03 * k, 0.02 * k, (3.0 * k, -1.5 * k));
        let (s, c) = rot.sin_cos();
        let mut out = Vec::with_capacity(h * w * 3);
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f32 - cx, y as f32 - cy);
                let tx = cx + zoom * (c * px - s * py) + shift.0;
                let ty = cy + zoom * (s * px + c * py) + shift.1;
                let mut rgb = [0.0f32; 3];
                for wv in &self.waves {
                    let v = (wv[0] * tx + wv[1] * ty + wv[2]).sin();
                    for (ch, acc) in rgb.iter_mut().enumerate() {
                        *acc += v * wv[3 + ch];
                    }
                }
                for acc in rgb {
                    out.push((128.0 + 30.0 * acc).clamp(0.0, 255.0) as u8);
                }
            }
        }
        out
    }
}

/// One comparison: max |gpu - cpu| against the scale of the reference.
struct Stage {
    what: String,
    max_err: f32,
    max_ref: f32,
    tol: f32,
}

impl Stage {
    fn ok(&self) -> bool {
        self.max_err <= self.tol * self.max_ref.max(1e-3)
    }
}

#[derive(Default)]
struct Report {
    stages: Vec<Stage>,
}

impl Report {
    /// Max-norm comparison relative to max |cpu| (flows and features have no natural atol).
    fn compare(&mut self, what: impl Into<String>, gpu: &[f32], cpu: &[f32], tol: f32) {
        let what = what.into();
        assert_eq!(gpu.len(), cpu.len(), "{what}: GPU {} values, CPU {}", gpu.len(), cpu.len());
        let max_err = gpu.iter().zip(cpu).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, e| {
            if e.is_nan() {
                f32::INFINITY
            } else {
                m.max(e)
            }
        });
        let max_ref = cpu.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        self.stages.push(Stage { what, max_err, max_ref, tol });
    }

    fn table(&self) -> String {
        self.stages
            .iter()
            .map(|s| {
                format!(
                    "{:<4} {:<44} max|err| {:>10.3e}  max|cpu| {:>10.3e}  rel {:>9.2e} (tol {:.0e})",
                    if s.ok() { "ok" } else { "FAIL" },
                    s.what,
                    s.max_err,
                    s.max_ref,
                    s.max_err / s.max_ref.max(1e-3),
                    s.tol
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[track_caller]
    fn finish(&self, title: &str) {
        let table = self.table();
        println!("{title}\n{table}");
        if let Some(first) = self.stages.iter().find(|s| !s.ok()) {
            panic!("{title}: first divergence at '{}'\n{table}", first.what);
        }
    }
}

/// Tolerances (relative to the stage's max |cpu|). Isolated stages only carry their own
/// f32 summation-order differences; the chained comparison carries everything upstream.
const TOL_ISOLATED: f32 = 1e-4;
const TOL_CHAINED: f32 = 2e-3;

fn compare_decoder(
    r: &mut Report,
    prefix: &str,
    level: usize,
    gpu_feature: &Tensor,
    gpu_flow: &Tensor,
    cpu: &deepavo::model::pwc::DecoderCpu,
    tol: f32,
) {
    let volume_at = DENSE_TOTAL;
    r.compare(
        format!("{prefix}dec{level}.volume"),
        &gpu_feature.channels(volume_at, VOLUME_CHANNELS).data,
        &cpu.volume.data,
        tol,
    );
    if let (Some(upflow), Some(upfeat)) = (&cpu.upflow, &cpu.upfeat) {
        let c = decoder_feature_channels(level);
        r.compare(format!("{prefix}dec{level}.upflow"), &gpu_feature.channels(c - 4, 2).data, &upflow.data, tol);
        r.compare(format!("{prefix}dec{level}.upfeat"), &gpu_feature.channels(c - 2, 2).data, &upfeat.data, tol);
    }
    r.compare(
        format!("{prefix}dec{level}.dense"),
        &gpu_feature.channels(0, DENSE_TOTAL).data,
        &cpu.feature.channels(0, DENSE_TOTAL).data,
        tol,
    );
    r.compare(format!("{prefix}dec{level}.flow"), &gpu_flow.data, &cpu.flow.data, tol);
}

fn gpu_matches_cpu_at(h: usize, w: usize, seed: u64) {
    let e = engine();
    let ctx = &e.ctx;
    let weights = PwcWeights::random(seed, GAIN);
    let scene = Scene::new(seed + 1);
    let (rgb1, rgb2) = (scene.frame(h, w, 0.0), scene.frame(h, w, 1.0));
    let want: PwcCpuOutput = forward_cpu(&weights, &rgb1, &rgb2, h, w).unwrap();
    let mut net = PwcGpu::new(e, &weights, h, w).unwrap();
    let mut r = Report::default();

    // Frame 1: its pyramid (level 1 is only kept for the frame pushed last).
    assert!(!net.run_frame(ctx, &rgb1).unwrap(), "the first frame has no flow");
    for level in 1..=6 {
        let got = net.download_pyramid(ctx, FrameSlot::Current, level).unwrap();
        r.compare(format!("frame1.pyramid.l{level}"), &got.data, &want.pyramid1[level - 1].data, TOL_ISOLATED);
    }
    // Frame 2: its pyramid, frame 1's still in place, then every stage of the pair.
    assert!(net.run_frame(ctx, &rgb2).unwrap(), "the second frame gives a flow");
    let mut gpu_pyr = [Vec::new(), Vec::new()];
    for level in 1..=6 {
        let got = net.download_pyramid(ctx, FrameSlot::Current, level).unwrap();
        r.compare(format!("frame2.pyramid.l{level}"), &got.data, &want.pyramid2[level - 1].data, TOL_ISOLATED);
        gpu_pyr[1].push(got);
        if level >= 2 {
            let kept = net.download_pyramid(ctx, FrameSlot::Previous, level).unwrap();
            r.compare(
                format!("frame1.pyramid.l{level} (kept)"),
                &kept.data,
                &want.pyramid1[level - 1].data,
                TOL_ISOLATED,
            );
            gpu_pyr[0].push(kept);
        } else {
            gpu_pyr[0].push(want.pyramid1[0].clone());
        }
    }
    let mut gpu_dec: Vec<(Tensor, Tensor)> = Vec::new(); // (feature, flow), level 6 first
    for level in (BOTTOM_LEVEL..=TOP_LEVEL).rev() {
        let feature = net.download_feature(ctx, level).unwrap();
        let flow = net.download_decoder_flow(ctx, level).unwrap();
        compare_decoder(&mut r, "", level, &feature, &flow, want.decoder(level), TOL_CHAINED);
        gpu_dec.push((feature, flow));
    }
    let refined = net.download_refined(ctx).unwrap();
    r.compare("refined (flow2 + refiner)", &refined.data, &want.refined.data, TOL_CHAINED);
    let flow = net.download_flow(ctx).unwrap();
    r.compare("final flow", &flow.data, &want.flow.data, TOL_CHAINED);

    // Isolated: each decoder / the refiner / the resize on the CPU from the GPU's own inputs.
    for (i, level) in (BOTTOM_LEVEL..=TOP_LEVEL).rev().enumerate() {
        let previous = (i > 0).then(|| (&gpu_dec[i - 1].1, &gpu_dec[i - 1].0));
        let cpu =
            decoder_cpu(weights.decoder(level), &gpu_pyr[0][level - 1], &gpu_pyr[1][level - 1], previous).unwrap();
        compare_decoder(&mut r, "isolated ", level, &gpu_dec[i].0, &gpu_dec[i].1, &cpu, TOL_ISOLATED);
    }
    let (feature2, flow2) = gpu_dec.last().unwrap();
    let cpu_refined = refine_cpu(&weights, feature2, flow2).unwrap();
    r.compare("isolated refined", &refined.data, &cpu_refined.data, TOL_ISOLATED);
    let cpu_flow = upscale_cpu(&refined, &want.geometry).unwrap();
    r.compare("isolated resize", &flow.data, &cpu_flow.data, TOL_ISOLATED);

    let stats: Vec<String> = want
        .decoders
        .iter()
        .rev()
        .map(|d| format!("L{}: max warp {:.2} px, {} masked", d.level, d.max_warp, d.masked_pixels))
        .collect();
    let max_flow = want.flow.data.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    r.finish(&format!(
        "PWC-Net GPU vs CPU at {h}x{w} ({}; {}; max |final flow| {max_flow:.1} px)",
        e.ctx.info.name,
        stats.join(", ")
    ));

    // The weights must exercise the warp (pwcnet.md: weak weights let a no-warp port pass).
    assert!(want.decoders.iter().any(|d| d.max_warp > 1.0), "warps never move a sample: {stats:?}");
    assert!(want.decoders.iter().any(|d| d.masked_pixels > 0), "warps never mask a pixel: {stats:?}");
    assert!(max_flow > 1.0, "degenerate final flow ({max_flow} px)");
}

#[test]
fn gpu_matches_cpu_stage_by_stage_resized_100x150() {
    gpu_matches_cpu_at(100, 150, 11);
}

#[test]
fn gpu_matches_cpu_stage_by_stage_unresized_128x192() {
    gpu_matches_cpu_at(128, 192, 23);
}

#[test]
fn streaming_reuses_each_pyramid_and_gives_the_pair_flow() {
    let e = engine();
    let ctx = &e.ctx;
    // Small (llvmpipe in CI runs this network slowly): 50x70 -> 64x128, level 6 is 1x2.
    let (h, w) = (50, 70);
    let weights = PwcWeights::random(5, GAIN);
    let scene = Scene::new(6);
    let frames: Vec<Vec<u8>> = (0..3).map(|k| scene.frame(h, w, k as f32)).collect();
    let mut stream = PwcGpu::new(e, &weights, h, w).unwrap();

    // The extractor runs once per frame: a steady-state frame holds one pyramid (6 levels x 3 convs).
    let pyramid_convs =
        stream.frame_schedule().dispatches.iter().filter(|d| d.label.starts_with("pwc.pyramid.")).count();
    assert_eq!(pyramid_convs, 18);

    let mut streamed = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let mut encoder = ctx.device.create_command_encoder(&Default::default());
        let pair = stream.push_frame(ctx, &mut encoder, f).unwrap();
        assert_eq!(pair, k > 0);
        if pair {
            stream.encode_readback(&mut encoder);
        }
        ctx.queue.submit([encoder.finish()]);
        if pair {
            streamed.push(stream.read_flow(ctx).unwrap());
        }
    }
    assert_eq!(stream.frames(), 3);
    // The last pair on its own (both pyramids computed), on a second network and on the
    // first one after a reset: there frame 1 lands in the other parity's buffers.
    let mut fresh = PwcGpu::new(e, &weights, h, w).unwrap();
    let alone = fresh.flow_pair(ctx, &frames[1], &frames[2]).unwrap();
    assert_eq!(alone.data, streamed[1].data, "pair (1, 2): the streamed flow differs from the pair alone");
    let again = stream.flow_pair(ctx, &frames[1], &frames[2]).unwrap();
    assert_eq!(again.data, streamed[1].data, "pair (1, 2) after a reset differs");
    let want = forward_cpu(&weights, &frames[1], &frames[2], h, w).unwrap();
    let mut r = Report::default();
    r.compare("streamed pair (1, 2) final flow", &streamed[1].data, &want.flow.data, TOL_CHAINED);
    r.finish("streaming");
}

#[test]
fn frames_of_the_wrong_size_and_early_downloads_are_rejected() {
    let e = engine();
    let weights = PwcWeights::random(1, GAIN);
    let mut net = PwcGpu::new(e, &weights, 64, 64).unwrap();
    let err = net.run_frame(&e.ctx, &[0u8; 64 * 64 * 3 - 1]).unwrap_err().to_string();
    assert!(err.contains("12287 bytes"), "{err}");
    assert_eq!(net.frames(), 0);
    assert!(net.download_flow(&e.ctx).is_err());
    net.run_frame(&e.ctx, &[100u8; 64 * 64 * 3]).unwrap();
    assert!(net.download_pyramid(&e.ctx, FrameSlot::Previous, 3).is_err());
    assert!(net.download_feature(&e.ctx, 4).is_err());
    assert!(PwcGpu::new(e, &weights, 0, 64).is_err());
}

// ---- weights file ----

fn valid_parts() -> (Named, HashMap<String, String>) {
    let w = PwcWeights::random(3, GAIN);
    (w.named_tensors(), w.file_metadata())
}

fn load_err(tensors: &Named, meta: &HashMap<String, String>) -> String {
    loader_error(tensors, meta, PwcWeights::from_bytes)
}

#[test]
fn weights_round_trip_with_the_official_names_and_count() {
    let w = PwcWeights::random(7, GAIN);
    let named = w.named_tensors();
    assert_eq!(named.len(), 126);
    assert_eq!(w.parameter_count(), 9_374_274);
    assert_eq!(named[0].0, "netExtractor.netOne.0.weight");
    assert!(named.iter().any(|(n, s, _)| n == "netFiv.netUpfeat.weight" && s == &vec![529, 2, 4, 4]));
    for (dtype, tol) in [(StoredDtype::F32, 0.0f32), (StoredDtype::F16, 1e-3), (StoredDtype::Bf16, 1e-2)] {
        let loaded = PwcWeights::from_bytes(&w.to_bytes(dtype).unwrap(), Path::new("mem.safetensors")).unwrap();
        assert_eq!(loaded.stored_dtype, dtype);
        assert_eq!(loaded.metadata.get("format").map(String::as_str), Some("deepavo-pwcnet"));
        if dtype == StoredDtype::F32 {
            assert_eq!(loaded.extractor, w.extractor);
            assert_eq!(loaded.decoders, w.decoders);
            assert_eq!(loaded.refiner, w.refiner);
        }
        let a = &w.decoder(3).dense[2].weight;
        let b = &loaded.decoder(3).dense[2].weight;
        let err = a.iter().zip(b).map(|(x, y)| (x - y).abs() / (x.abs() + 1e-3)).fold(0.0f32, f32::max);
        assert!(err <= tol.max(1e-7) * 8.0, "{dtype:?}: weights moved by {err}");
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pwc.safetensors");
    w.save(&path, StoredDtype::F16).unwrap();
    let loaded = PwcWeights::load(&path).unwrap();
    assert_eq!(loaded.stored_dtype, StoredDtype::F16);
}

#[test]
fn the_valid_parts_load() {
    let (t, m) = valid_parts();
    let bytes = serialize(&t, m, StoredDtype::F32).unwrap();
    PwcWeights::from_bytes(&bytes, Path::new("ok.safetensors")).unwrap();
}

#[test]
fn missing_tensor_is_named() {
    let (mut t, m) = valid_parts();
    t.retain(|(n, _, _)| n != "netTwo.netUpfeat.bias");
    assert_mentions(&load_err(&t, &m), &["missing tensor 'netTwo.netUpfeat.bias'", "1 of 126"]);
}

#[test]
fn extra_tensor_is_named() {
    let (mut t, m) = valid_parts();
    t.push(("netSix.netUpflow.weight".into(), vec![2, 2, 4, 4], vec![0.0; 64]));
    assert_mentions(&load_err(&t, &m), &["unexpected tensor 'netSix.netUpflow.weight'"]);
}

#[test]
fn misshaped_tensor_is_named() {
    let (mut t, m) = valid_parts();
    let e = t.iter_mut().find(|(n, _, _)| n == "netFiv.netUpfeat.weight").unwrap();
    e.1 = vec![528, 2, 4, 4];
    e.2.truncate(528 * 32);
    assert_mentions(
        &load_err(&t, &m),
        &["tensor 'netFiv.netUpfeat.weight'", "[528, 2, 4, 4]", "expected [529, 2, 4, 4]"],
    );
    // Same element count, wrong layout (a transposed conv stored as [out, in, k, k]).
    let (mut t, m) = valid_parts();
    let e = t.iter_mut().find(|(n, _, _)| n == "netThr.netUpfeat.weight").unwrap();
    e.1 = vec![2, 629, 4, 4];
    assert_mentions(
        &load_err(&t, &m),
        &["tensor 'netThr.netUpfeat.weight'", "[2, 629, 4, 4]", "expected [629, 2, 4, 4]"],
    );
}

#[test]
fn unconverted_module_names_are_explained() {
    let (t, m) = valid_parts();
    let old: Named = t.into_iter().map(|(n, s, d)| (n.replace("net", "module"), s, d)).collect();
    let err = load_err(&old, &m);
    assert_mentions(&err, &["unexpected tensors 'moduleExtractor.", "convert_pwc.py", "missing tensors", "126 of 126"]);
}

#[test]
fn metadata_errors_name_the_key() {
    for (key, value, expect) in [
        ("format", Some("deepavo-pose"), "'format' is 'deepavo-pose', expected 'deepavo-pwcnet'"),
        ("format", None, "missing __metadata__ key 'format'"),
        ("format_version", Some("2"), "reads version 1"),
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
fn nan_in_a_tensor_is_named() {
    let (mut t, m) = valid_parts();
    t.iter_mut().find(|(n, _, _)| n == "netRefiner.netMain.12.bias").unwrap().2[1] = f32::NAN;
    assert_mentions(&load_err(&t, &m), &["netRefiner.netMain.12.bias", "non-finite"]);
}

/// The dense block's premise: a conv (and the cost volume) may read and write disjoint
/// channel ranges of ONE buffer. wgpu rejects a buffer bound read-only and read-write in
/// one dispatch, which is why the conv shaders' `input` and cost_volume.wgsl's `f1` are
/// declared read_write.
#[test]
fn conv_and_cost_volume_read_and_write_one_buffer() {
    one_buffer_on(engine());
}

/// The same with conv2d.wgsl, the convolution of adapters without subgroups.
#[test]
fn conv_and_cost_volume_read_and_write_one_buffer_without_subgroups() {
    use deepavo::gpu::{ContextOptions, Engine};
    one_buffer_on(&Engine::with_options(ContextOptions { subgroup: false }).expect("an engine without subgroups"));
}

fn one_buffer_on(e: &deepavo::gpu::Engine) {
    use deepavo::cpu;
    use deepavo::gpu::{GpuConv, GpuTensor, Schedule};
    use deepavo::layers::Shape3;
    use deepavo::model::pwc::DENSE_SPEC;
    let mut rng = Rng::new(77);
    let (h, w) = (9, 13);
    let x = rng.tensor(Shape3::new(6, h, w), -1.0, 1.0);
    let f2 = rng.tensor(Shape3::new(6, h, w), -1.0, 1.0);
    let wts = rng.conv(5, 6, 3, 1.0);
    // [conv out (5) | volume (81) | x (6)] in one buffer.
    let mut data = vec![0.0; (5 + 81) * h * w];
    data.extend_from_slice(&x.data);
    let buf = GpuTensor::from_slice(&e.ctx, &data, &[92, h, w], "one buffer").unwrap();
    let f2g = GpuTensor::from_slice(&e.ctx, &f2.data, &[6, h, w], "f2").unwrap();
    let gw = GpuConv::upload(&e.ctx, &wts, "conv").unwrap();
    let ops = e.ops();
    let scope = e.ctx.device.push_error_scope(wgpu::ErrorFilter::Validation);
    let mut s = Schedule::new();
    s.push(
        ops.cost_volume("vol", buf.channels(86, 6).unwrap(), f2g.view(), x.shape, 4, buf.channels(5, 81).unwrap())
            .unwrap()
            .0,
    );
    s.push(
        ops.conv2d("conv", &DENSE_SPEC, &gw, buf.channels(86, 6).unwrap(), x.shape, buf.channels(0, 5).unwrap())
            .unwrap()
            .0,
    );
    s.run(&e.ctx).unwrap();
    assert!(pollster::block_on(scope.pop()).is_none(), "wgpu rejected the in-place dispatches");
    let got = buf.download(&e.ctx).unwrap();
    let p = h * w;
    let mut r = Report::default();
    r.compare("in-place conv", &got[..5 * p], &cpu::conv2d(&x, &wts, &DENSE_SPEC).unwrap().data, TOL_ISOLATED);
    r.compare("in-place volume", &got[5 * p..86 * p], &cpu::cost_volume(&x, &f2, 4).unwrap().data, TOL_ISOLATED);
    r.compare("input untouched", &got[86 * p..], &x.data, 0.0);
    r.finish("one buffer");
}
