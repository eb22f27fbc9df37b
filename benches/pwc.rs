//! PWC-Net per frame at 1226x370 (1280x384 internally) on the GPU path, streaming: one
//! encoder and one submit per frame holding the new frame's pyramid and the five decoders
//! against the previous frame's pyramid, the refiner and the resize (the flow stays on the
//! GPU; a second case adds the 3.6 MB flow readback). Then a per-stage breakdown from
//! timestamp queries (`Profiler`: one pass per dispatch, GPU time only), medians over
//! frames, grouped by dispatch label: input, pyramid, dec6..dec2, refiner, resize.
//!
//! Run: `cargo bench --bench pwc` (`DEEPAVO_BENCH_PWC_SIZE=HxW` for another input size,
//! e.g. a small one on a CPU adapter; `DEEPAVO_BENCH_PWC_SAMPLES=N`, default 20, at least
//! 10; `DEEPAVO_BENCH_PWC_PROFILE_FRAMES=N`, default 30).
//! The weights are random (gain 1.4): the timing does not depend on their values.

use std::collections::BTreeMap;

use criterion::{criterion_group, criterion_main, Criterion};
use deepavo::gpu::{Engine, Profiler};
use deepavo::model::pwc::{PwcGpu, PwcWeights};

fn size() -> (usize, usize) {
    std::env::var("DEEPAVO_BENCH_PWC_SIZE")
        .ok()
        .and_then(|s| {
            let (h, w) = s.split_once('x')?;
            Some((h.trim().parse().ok()?, w.trim().parse().ok()?))
        })
        .unwrap_or((370, 1226))
}

fn env_usize(key: &str, default: usize) -> usize {
    std::env::var(key).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

/// A textured frame moving right by `k` pixels per frame.
fn frame(h: usize, w: usize, k: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(h * w * 3);
    for y in 0..h {
        for x in 0..w {
            let xx = (x + 3 * k) as f32;
            let v = 128.0 + 60.0 * (xx * 0.11).sin() * (y as f32 * 0.07).cos() + 40.0 * ((xx + y as f32) * 0.031).sin();
            out.extend_from_slice(&[v as u8, (v * 0.8) as u8, (255.0 - v) as u8]);
        }
    }
    out
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).expect("finite timings"));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The profiler's stage of a dispatch label: `pwc.pyramid.l3.conv1` -> `pyramid`, `pwc.dec4.conv2` -> `dec4`.
fn stage(label: &str) -> String {
    label.split('.').nth(1).unwrap_or(label).to_string()
}

fn stage_order(s: &str) -> usize {
    match s {
        "input" => 0,
        "pyramid" => 1,
        "dec6" => 2,
        "dec5" => 3,
        "dec4" => 4,
        "dec3" => 5,
        "dec2" => 6,
        "refiner" => 7,
        "resize" => 8,
        _ => 9,
    }
}

fn profile(engine: &Engine, net: &PwcGpu, frames: usize) {
    let ctx = &engine.ctx;
    let schedule = net.frame_schedule();
    let Some(profiler) = Profiler::new(ctx, schedule.len()) else {
        println!("pwc per-stage breakdown: the adapter has no timestamp queries ({})", ctx.describe());
        return;
    };
    profiler.run(ctx, schedule).expect("profiled warm-up frame");
    let mut per_dispatch: Vec<Vec<f64>> = vec![Vec::new(); schedule.len()];
    let mut per_stage: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut totals = Vec::new();
    for _ in 0..frames {
        let ns = profiler.run(ctx, schedule).expect("profiled frame");
        let mut sums: BTreeMap<String, f64> = BTreeMap::new();
        for (i, (d, t)) in schedule.dispatches.iter().zip(&ns).enumerate() {
            per_dispatch[i].push(*t);
            *sums.entry(stage(&d.label)).or_default() += t;
        }
        totals.push(ns.iter().sum::<f64>());
        for (s, t) in sums {
            per_stage.entry(s).or_default().push(t);
        }
    }
    let g = net.geometry();
    println!(
        "\npwc per-stage GPU time at {}x{} ({}x{} internally), median of {frames} frames, {} dispatches [{}]",
        g.height,
        g.width,
        g.internal_height,
        g.internal_width,
        schedule.len(),
        ctx.describe()
    );
    let mut stages: Vec<(String, Vec<f64>)> = per_stage.into_iter().collect();
    stages.sort_by_key(|(s, _)| stage_order(s));
    let total = median(&mut totals);
    for (s, mut v) in stages {
        let m = median(&mut v);
        println!("  {s:<10} {:>9.3} ms  {:>5.1} %", m * 1e-6, 100.0 * m / total);
    }
    println!("  {:<10} {:>9.3} ms  (sum of dispatch times; excludes inter-pass gaps)", "total", total * 1e-6);
    let mut top: Vec<(String, f64)> =
        schedule.dispatches.iter().zip(per_dispatch.iter_mut()).map(|(d, v)| (d.label.clone(), median(v))).collect();
    top.sort_by(|a, b| b.1.partial_cmp(&a.1).expect("finite"));
    println!("  slowest dispatches:");
    for (label, t) in top.iter().take(10) {
        println!("    {label:<28} {:>8.3} ms", t * 1e-6);
    }
}

fn pwc(c: &mut Criterion) {
    let engine = Engine::new().expect("the pwc bench needs a GPU adapter");
    let ctx = &engine.ctx;
    let (h, w) = size();
    let weights = PwcWeights::random(1, 1.4);
    let mut net = PwcGpu::new(&engine, &weights, h, w).expect("PWC-Net on this adapter");
    let frames: Vec<Vec<u8>> = (0..2).map(|k| frame(h, w, k)).collect();
    for f in &frames {
        net.run_frame(ctx, f).unwrap();
    }
    ctx.wait().unwrap();

    let mut group = c.benchmark_group(format!("pwc_{h}x{w}"));
    group.sample_size(env_usize("DEEPAVO_BENCH_PWC_SAMPLES", 20).max(10));
    let mut k = 0usize;
    group.bench_function(format!("gpu frame [{}]", ctx.info.name), |b| {
        b.iter(|| {
            k += 1;
            net.run_frame(ctx, &frames[k % 2]).unwrap();
            ctx.wait().unwrap();
        })
    });
    group.bench_function(format!("gpu frame + flow readback [{}]", ctx.info.name), |b| {
        b.iter(|| {
            k += 1;
            let mut encoder = ctx.device.create_command_encoder(&Default::default());
            net.push_frame(ctx, &mut encoder, &frames[k % 2]).unwrap();
            net.encode_readback(&mut encoder);
            ctx.queue.submit([encoder.finish()]);
            net.read_flow(ctx).unwrap()
        })
    });
    group.finish();

    profile(&engine, &net, env_usize("DEEPAVO_BENCH_PWC_PROFILE_FRAMES", 30).max(1));
}

criterion_group!(benches, pwc);
criterion_main!(benches);
