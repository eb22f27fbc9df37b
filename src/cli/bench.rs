//! `deepavo bench`: per-frame latency of the pose network, each flow front end and the full
//! pipeline on the GPU. Wall time per submitted frame always (median, p95, p99); GPU time
//! per stage and per shader from timestamp queries where the adapter has them; GPU memory
//! the engine allocated; the paper's 12 ms target beside the figures.

use std::collections::BTreeMap;
use std::time::Instant;

use deepavo::flow::classical::{ClassicalConfig, ClassicalFlowGpu};
use deepavo::flow::FlowStage;
use deepavo::gpu::{Engine, Profiler, Schedule};
use deepavo::model::pose::{Attention, FlowSource, PoseConfig, PoseGpu, PoseWeights};
use deepavo::pipeline::{GpuOdometer, Odometer};
use deepavo::{Error, Result};
use serde::Serialize;

use super::features::parse_size;
use super::run::percentile;

const TARGET_MS: f64 = 12.0;

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Frame size WxH.
    #[arg(long, default_value = "1226x370")]
    pub size: String,
    /// Timed frames per measurement (after 3 warm-up frames).
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Timing {
    name: String,
    wall_ms_p50: f64,
    wall_ms_p95: f64,
    wall_ms_p99: f64,
    /// Sum of per-dispatch GPU times of one frame (timestamp queries).
    gpu_ms: Option<f64>,
    /// GPU ms per stage (dispatch-label prefix) and per shader.
    gpu_ms_by_stage: BTreeMap<String, f64>,
    gpu_ms_by_shader: BTreeMap<String, f64>,
    dispatches: usize,
}

#[derive(Serialize)]
struct Report {
    adapter: String,
    backend: String,
    device_type: String,
    width: usize,
    height: usize,
    frames: usize,
    target_ms: f64,
    gpu_memory_bytes: u64,
    timings: Vec<Timing>,
}

fn wall_stats(mut ms: Vec<f64>) -> (f64, f64, f64) {
    ms.sort_by(f64::total_cmp);
    (percentile(&ms, 50.0), percentile(&ms, 95.0), percentile(&ms, 99.0))
}

/// Total GPU ms of one frame, and ms per stage and per shader.
type Profile = (f64, BTreeMap<String, f64>, BTreeMap<String, f64>);

/// GPU time per stage: dispatch labels look like `pose.tl.fe1.conv`; the stage is the
/// first `depth` dot-separated parts.
fn profile(engine: &Engine, schedules: &[&Schedule], depth: usize) -> Result<Option<Profile>> {
    let mut merged = Schedule::new();
    for s in schedules {
        merged.extend((*s).clone());
    }
    let Some(profiler) = Profiler::new(&engine.ctx, merged.len()) else { return Ok(None) };
    let ns = profiler.run(&engine.ctx, &merged)?;
    let (mut by_stage, mut by_shader) = (BTreeMap::new(), BTreeMap::new());
    for (d, t) in merged.dispatches.iter().zip(&ns) {
        let stage: Vec<&str> = d.label.split('.').take(depth).collect();
        *by_stage.entry(stage.join(".")).or_insert(0.0) += t / 1e6;
        *by_shader.entry(d.shader.spec().file.to_string()).or_insert(0.0) += t / 1e6;
    }
    Ok(Some((ns.iter().sum::<f64>() / 1e6, by_stage, by_shader)))
}

/// A textured test frame pair (a smooth pattern shifted and zoomed), RGB8.
fn frames(width: usize, height: usize) -> [Vec<u8>; 2] {
    let pattern = |x: f32, y: f32| {
        let v =
            128.0 + 50.0 * (0.07 * x + 0.05 * y).sin() + 40.0 * (0.19 * x - 0.13 * y).cos() + 20.0 * (0.41 * y).sin();
        v.clamp(0.0, 255.0) as u8
    };
    let make = |s: f32, dx: f32| {
        let (cx, cy) = (width as f32 / 2.0, height as f32 / 2.0);
        let mut px = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            for x in 0..width {
                let v = pattern(cx + (x as f32 - cx) / s - dx, cy + (y as f32 - cy) / s);
                px.extend_from_slice(&[v, v, v]);
            }
        }
        px
    };
    [make(1.0, 0.0), make(1.03, 2.0)]
}

fn time_frames(n: usize, mut f: impl FnMut(usize) -> Result<()>) -> Result<Vec<f64>> {
    for i in 0..3 {
        f(i)?;
    }
    let mut ms = Vec::with_capacity(n);
    for i in 0..n {
        let t = Instant::now();
        f(i + 3)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(ms)
}

pub fn run(args: BenchArgs) -> Result<()> {
    let (width, height) = parse_size(&args.size, "WxH")?;
    if args.frames == 0 {
        return Err(Error::Invalid("--frames must be at least 1".into()));
    }
    let engine = Engine::new()?;
    let ctx = &engine.ctx;
    let mut timings = Vec::new();
    let config = PoseConfig { input_height: height, input_width: width, attention: Attention::Cbam };
    let weights = PoseWeights::random(config, &[256, 64], 1)?;
    let [f0, f1] = frames(width, height);

    // Pose network alone, flow already on the GPU.
    {
        let pose = PoseGpu::new(&engine, &weights, FlowSource::Host)?;
        let flow: Vec<f32> = (0..2 * width * height).map(|i| ((i % 97) as f32 - 48.0) * 0.1).collect();
        pose.run_host(ctx, &flow)?;
        let ms = time_frames(args.frames, |_| pose.run(ctx).map(|_| ()))?;
        let (p50, p95, p99) = wall_stats(ms);
        let prof = profile(&engine, &[pose.schedule()], 2)?;
        timings.push(timing("pose network (cbam)", p50, p95, p99, prof, pose.schedule().len()));
    }
    // Each flow front end alone, then the full pipeline.
    for (name, cfg) in [
        ("classical flow (odometry)", ClassicalConfig::odometry()),
        ("classical flow (full)", ClassicalConfig::default()),
    ] {
        let mut stage = ClassicalFlowGpu::new(&engine, &cfg, width, height, 3)?;
        let ms = time_frames(args.frames, |i| {
            let mut encoder = ctx.device.create_command_encoder(&Default::default());
            stage.encode_frame(ctx, &mut encoder, if i % 2 == 0 { &f0 } else { &f1 })?;
            ctx.queue.submit([encoder.finish()]);
            ctx.wait()
        })?;
        let (p50, p95, p99) = wall_stats(ms);
        let (frame, pair) = stage.schedules();
        let prof = profile(&engine, &[frame, pair], 3)?;
        timings.push(timing(name, p50, p95, p99, prof, frame.len() + pair.len()));
    }
    {
        let mut odo = GpuOdometer::classical(&engine, &ClassicalConfig::odometry(), &weights)?;
        let ms = time_frames(args.frames, |i| odo.push_frame(if i % 2 == 0 { &f0 } else { &f1 }).map(|_| ()))?;
        let (p50, p95, p99) = wall_stats(ms);
        timings.push(timing("full pipeline (odometry flow + pose)", p50, p95, p99, None, 0));
    }
    let report = Report {
        adapter: ctx.info.name.clone(),
        backend: ctx.info.backend.clone(),
        device_type: ctx.info.device_type.clone(),
        width,
        height,
        frames: args.frames,
        target_ms: TARGET_MS,
        gpu_memory_bytes: ctx.allocated_bytes(),
        timings,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report).map_err(|e| Error::Invalid(e.to_string()))?);
        return Ok(());
    }
    println!("deepavo bench: {}x{} frames, {} timed frames each, on {}", width, height, args.frames, ctx.describe());
    println!("GPU memory allocated by the engine: {:.1} MiB", report.gpu_memory_bytes as f64 / (1 << 20) as f64);
    println!("{:<40} {:>10} {:>10} {:>10} {:>10} {:>8}   target", "stage", "wall p50", "p95", "p99", "GPU ms", "disp.");
    for t in &report.timings {
        let gpu = t.gpu_ms.map(|g| format!("{g:.3}")).unwrap_or_else(|| "-".into());
        let verdict = if t.wall_ms_p50 <= TARGET_MS { "<= 12 ms" } else { "> 12 ms" };
        println!(
            "{:<40} {:>10.3} {:>10.3} {:>10.3} {:>10} {:>8}   {verdict}",
            t.name, t.wall_ms_p50, t.wall_ms_p95, t.wall_ms_p99, gpu, t.dispatches
        );
    }
    for t in &report.timings {
        if !t.gpu_ms_by_stage.is_empty() {
            println!("\n{}: GPU ms by stage", t.name);
            for (k, v) in &t.gpu_ms_by_stage {
                println!("  {k:<38} {v:>9.3}");
            }
            println!("{}: GPU ms by shader", t.name);
            for (k, v) in &t.gpu_ms_by_shader {
                println!("  {k:<38} {v:>9.3}");
            }
        }
    }
    Ok(())
}

fn timing(name: &str, p50: f64, p95: f64, p99: f64, prof: Option<Profile>, dispatches: usize) -> Timing {
    let (gpu_ms, by_stage, by_shader) = match prof {
        Some((g, s, sh)) => (Some(g), s, sh),
        None => (None, BTreeMap::new(), BTreeMap::new()),
    };
    Timing {
        name: name.to_string(),
        wall_ms_p50: p50,
        wall_ms_p95: p95,
        wall_ms_p99: p99,
        gpu_ms,
        gpu_ms_by_stage: by_stage,
        gpu_ms_by_shader: by_shader,
        dispatches,
    }
}
