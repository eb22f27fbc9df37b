//! The weight-free flow: GPU vs CPU reference of the whole algorithm on small images, and
//! recovery of known motions (sub-pixel translation, zoom) to within 0.1 px.

mod common;

use common::engine;
use deepavo::flow::classical::{
    classical_flow_cpu, frame_pyramid_cpu, grey_from_pixels, ClassicalConfig, ClassicalFlowGpu,
};
use deepavo::flow::FlowStage;

/// A smooth multi-scale texture (sum of sinusoids), sampled at (x, y) in pixels.
fn texture(x: f32, y: f32) -> f32 {
    let mut v = 128.0;
    for (k, (fx, fy, a)) in
        [(0.11, 0.07, 40.0), (0.23, -0.19, 25.0), (0.05, 0.13, 35.0), (0.41, 0.37, 12.0)].iter().enumerate()
    {
        v += a * (fx * x + fy * y + k as f32).sin();
    }
    v
}

/// A non-periodic texture: value noise (hashed lattice values, bilinearly interpolated)
/// at 32, 12 and 5 px, so coarse pyramid levels keep structure and no shift is ambiguous.
fn noise_texture(x: f32, y: f32) -> f32 {
    let lattice = |i: i64, j: i64, octave: i64| {
        let mut z = (i.wrapping_mul(73_856_093) ^ j.wrapping_mul(19_349_663) ^ octave.wrapping_mul(83_492_791)) as u64;
        z = (z ^ (z >> 33)).wrapping_mul(0xff51_afd7_ed55_8ccd);
        z = (z ^ (z >> 33)).wrapping_mul(0xc4ce_b9fe_1a85_ec53);
        (z >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    let mut v = 128.0;
    for (octave, (cell, amplitude)) in [(32.0f32, 120.0f32), (12.0, 70.0), (5.0, 40.0)].iter().enumerate() {
        let (gx, gy) = (x / cell, y / cell);
        let (i, j) = (gx.floor() as i64, gy.floor() as i64);
        let (ax, ay) = (gx - gx.floor(), gy - gy.floor());
        let o = octave as i64;
        let top = (1.0 - ax) * lattice(i, j, o) + ax * lattice(i + 1, j, o);
        let bottom = (1.0 - ax) * lattice(i, j + 1, o) + ax * lattice(i + 1, j + 1, o);
        v += amplitude * ((1.0 - ay) * top + ay * bottom);
    }
    v
}

/// Grey frame of `texture` seen through the map (x, y) -> source position.
fn render(w: usize, h: usize, map: impl Fn(f32, f32) -> (f32, f32)) -> Vec<u8> {
    render_with(texture, w, h, map)
}

fn render_with(texture: fn(f32, f32) -> f32, w: usize, h: usize, map: impl Fn(f32, f32) -> (f32, f32)) -> Vec<u8> {
    let mut px = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (sx, sy) = map(x as f32, y as f32);
            px.push(texture(sx, sy).round().clamp(0.0, 255.0) as u8);
        }
    }
    px
}

/// Mean end-point error against a known flow, over pixels at least `margin` from the border.
fn interior_epe(flow: &[f32], w: usize, h: usize, margin: usize, truth: impl Fn(f32, f32) -> (f32, f32)) -> f32 {
    let n = w * h;
    let (mut sum, mut count) = (0.0, 0);
    for y in margin..h - margin {
        for x in margin..w - margin {
            let (tu, tv) = truth(x as f32, y as f32);
            let i = y * w + x;
            sum += (flow[i] - tu).hypot(flow[n + i] - tv);
            count += 1;
        }
    }
    sum / count as f32
}

#[test]
fn gpu_matches_the_cpu_reference() {
    let e = engine();
    let (w, h) = (53, 41);
    let config = ClassicalConfig { warps: 2, iterations: 10, ..Default::default() };
    let a = render(w, h, |x, y| (x, y));
    let b = render(w, h, |x, y| (x - 1.6, y + 0.7));
    let want = classical_flow_cpu(
        &config,
        &frame_pyramid_cpu(&config, &grey_from_pixels(&a, w, h, 1).unwrap()).unwrap(),
        &frame_pyramid_cpu(&config, &grey_from_pixels(&b, w, h, 1).unwrap()).unwrap(),
    )
    .unwrap();
    let mut stage = ClassicalFlowGpu::new(e, &config, w, h, 1).unwrap();
    stage.compute_pair(&e.ctx, &a, &b).unwrap();
    let got = stage.flow().download(&e.ctx).unwrap();
    let worst = got.iter().zip(&want.data).map(|(g, c)| (g - c).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 2e-3, "GPU and CPU flows differ by up to {worst} px (tolerance 2e-3 px)");
}

#[test]
fn recovers_a_subpixel_translation() {
    let e = engine();
    let (w, h) = (160, 120);
    let (tu, tv) = (2.35f32, -1.6f32);
    let a = render(w, h, |x, y| (x, y));
    // Frame 2 shows the texture moved by (tu, tv): I1(x) = I0(x - t).
    let b = render(w, h, |x, y| (x - tu, y - tv));
    let mut stage = ClassicalFlowGpu::new(e, &ClassicalConfig::default(), w, h, 1).unwrap();
    stage.compute_pair(&e.ctx, &a, &b).unwrap();
    let flow = stage.flow().download(&e.ctx).unwrap();
    let epe = interior_epe(&flow, w, h, 8, |_, _| (tu, tv));
    assert!(epe <= 0.1, "translation ({tu}, {tv}): interior EPE {epe} px > 0.1 px");
}

#[test]
fn recovers_a_zoom() {
    let e = engine();
    let (w, h) = (160, 120);
    let (cx, cy, s) = (83.0f32, 57.0f32, 1.04f32);
    let a = render(w, h, |x, y| (x, y));
    // Zoom by s about (cx, cy): the point at p in frame 1 appears at c + s (p - c).
    let b = render(w, h, |x, y| (cx + (x - cx) / s, cy + (y - cy) / s));
    let mut stage = ClassicalFlowGpu::new(e, &ClassicalConfig::default(), w, h, 1).unwrap();
    stage.compute_pair(&e.ctx, &a, &b).unwrap();
    let flow = stage.flow().download(&e.ctx).unwrap();
    let epe = interior_epe(&flow, w, h, 10, |x, y| ((s - 1.0) * (x - cx), (s - 1.0) * (y - cy)));
    assert!(epe <= 0.1, "zoom x{s}: interior EPE {epe} px > 0.1 px");
}

#[test]
fn streaming_reuses_the_previous_frame() {
    let e = engine();
    let (w, h) = (64, 48);
    let config = ClassicalConfig { warps: 2, iterations: 8, ..Default::default() };
    let frames: Vec<Vec<u8>> = (0..3).map(|k| render(w, h, |x, y| (x - 1.1 * k as f32, y + 0.4 * k as f32))).collect();
    let mut stream = ClassicalFlowGpu::new(e, &config, w, h, 1).unwrap();
    let mut streamed = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        let mut encoder = e.ctx.device.create_command_encoder(&Default::default());
        let has_flow = stream.encode_frame(&e.ctx, &mut encoder, f).unwrap();
        assert_eq!(has_flow, k > 0);
        e.ctx.queue.submit([encoder.finish()]);
        if has_flow {
            streamed.push(stream.flow().download(&e.ctx).unwrap());
        }
    }
    let mut pair = ClassicalFlowGpu::new(e, &config, w, h, 1).unwrap();
    for k in 0..2 {
        pair.compute_pair(&e.ctx, &frames[k], &frames[k + 1]).unwrap();
        let fresh = pair.flow().download(&e.ctx).unwrap();
        assert_eq!(fresh, streamed[k], "streamed flow of pair {k} differs from a fresh computation");
    }
}

#[test]
fn bad_frames_are_rejected() {
    let e = engine();
    let mut stage = ClassicalFlowGpu::new(e, &ClassicalConfig::default(), 64, 48, 3).unwrap();
    let mut encoder = e.ctx.device.create_command_encoder(&Default::default());
    let err = stage.encode_frame(&e.ctx, &mut encoder, &[0u8; 10]).unwrap_err().to_string();
    assert!(err.contains("10 bytes") && err.contains("64x48"), "{err}");
    assert!(ClassicalFlowGpu::new(e, &ClassicalConfig::default(), 5, 5, 1).is_err(), "too small an image");
}

#[test]
fn recovers_a_large_translation() {
    // 41 px is 5.2 px on the coarsest level of a 4-level pyramid, beyond what the
    // linearised solver reaches from zero; the discrete search (reach 4 (8 + 4) = 48 px
    // over levels 3 and 2) must bring it in.
    let e = engine();
    let (w, h) = (200, 150);
    let (tu, tv) = (41.3f32, -17.6f32);
    let a = render_with(noise_texture, w, h, |x, y| (x, y));
    let b = render_with(noise_texture, w, h, |x, y| (x - tu, y - tv));
    let epe_with = |config: ClassicalConfig| {
        let mut stage = ClassicalFlowGpu::new(e, &config, w, h, 1).unwrap();
        stage.compute_pair(&e.ctx, &a, &b).unwrap();
        let flow = stage.flow().download(&e.ctx).unwrap();
        // Pixels whose match lies outside frame 2 have no answer: keep 45 px away.
        interior_epe(&flow, w, h, 45, |_, _| (tu, tv))
    };
    let config = ClassicalConfig { max_levels: 4, ..Default::default() };
    let epe = epe_with(config.clone());
    assert!(epe <= 0.1, "translation ({tu}, {tv}): interior EPE {epe} px > 0.1 px");
    let without = epe_with(ClassicalConfig { search_radius: 0, ..config });
    assert!(without > 1.0, "without the search the EPE is {without} px: the case does not need the search");
}

#[test]
fn flow_spec_round_trips_and_old_specs_keep_their_meaning() {
    for config in [
        ClassicalConfig::default(),
        ClassicalConfig::odometry(),
        ClassicalConfig { search_radius: 0, ..Default::default() },
    ] {
        assert_eq!(ClassicalConfig::from_spec(&config.to_spec()).unwrap(), config);
    }
    // Models trained before the search existed carry specs without its keys: no search.
    let old = "classical lambda=0.15 theta=0.3 tau=0.25 warps=3 iterations=15 median_radius=2 min_size=10 max_levels=8 finest_level=2";
    let parsed = ClassicalConfig::from_spec(old).unwrap();
    assert_eq!(parsed.search_radius, 0);
    assert_eq!(parsed.iterations, 15);
    for (bad, needle) in [
        ("classical search_radius=7", "'search_radius' = 7: expected 0 to 6"),
        ("classical search_patch=0", "'search_patch' = 0: expected 1 to 2"),
        ("classical iterations=1000000000", "'iterations' = 1000000000: expected 1 to 1000"),
        ("classical warps=0", "'warps' = 0: expected 1 to 50"),
        ("classical lambda=nan", "'lambda' = NaN"),
        ("classical tau=0.3", "'tau' = 0.3: expected a number in (0, 0.25]"),
        ("classical finest_level=3 max_levels=3", "'max_levels' = 3: expected finest_level + 1 (4) to 16"),
        ("classical search_radius=x", "'search_radius'"),
        ("classical speed=1", "unknown key 'speed'"),
    ] {
        let err = ClassicalConfig::from_spec(bad).unwrap_err().to_string();
        assert!(err.contains(needle), "{bad}: '{err}' should mention {needle}");
    }
}

#[test]
fn gpu_matches_the_cpu_reference_on_a_real_pair_with_the_odometry_setting() {
    // Models are trained on CPU-reference flow and run on GPU flow, so the two must agree on
    // real images with the shipped setting (search included). The search is an argmin: a
    // pixel whose two best patch costs agree to the last bits may pick another offset on
    // the GPU, so the bound is on the mean and on the share of pixels off by > 0.01 px.
    let e = engine();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/middlebury/RubberWhale");
    let load = |name: &str| deepavo::io::image::load_rgb8(&dir.join(name)).unwrap();
    let (a, b) = (load("frame10.png"), load("frame11.png"));
    let (w, h) = (a.width, a.height);
    let config = ClassicalConfig::odometry();
    let pyramid = |img: &deepavo::io::image::Rgb8| {
        frame_pyramid_cpu(&config, &grey_from_pixels(&img.data, w, h, 3).unwrap()).unwrap()
    };
    let want = classical_flow_cpu(&config, &pyramid(&a), &pyramid(&b)).unwrap();
    let mut stage = ClassicalFlowGpu::new(e, &config, w, h, 3).unwrap();
    stage.compute_pair(&e.ctx, &a.data, &b.data).unwrap();
    let got = stage.flow().download(&e.ctx).unwrap();
    let diffs: Vec<f32> = got.iter().zip(&want.data).map(|(g, c)| (g - c).abs()).collect();
    let mean = diffs.iter().sum::<f32>() / diffs.len() as f32;
    let off = diffs.iter().filter(|&&d| d > 0.01).count() as f32 / diffs.len() as f32;
    eprintln!("odometry setting, RubberWhale: mean |GPU - CPU| {mean} px, {off} of values > 0.01 px");
    assert!(mean <= 1e-3, "mean |GPU - CPU| = {mean} px (tolerance 1e-3 px)");
    assert!(off <= 0.005, "{:.3} % of flow values differ by > 0.01 px (tolerance 0.5 %)", 100.0 * off);
}
