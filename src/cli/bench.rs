//! `deepavo bench`: per-frame latency of the pose network, PWC-Net, the weight-free flows
//! (the default dense inverse search, TV-L1) and the full pipeline, on the GPU or on the CPU backend. Wall time per frame always (median,
//! p95, p99); on the GPU also the time of every dispatch from timestamp queries where the
//! adapter has them, which gives the per-layer table (ms and GFLOP/s = 2·M·N·K / time) and the
//! per-stage and per-shader sums; on the CPU the pose network's layers are timed one by one.
//! `--conv` times single convolutions instead (the per-layer comparison with ONNX Runtime in
//! `benches/scripts/pose_vs_ort.py`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use deepavo::cpu::{self, ConvWeights, Tensor};
use deepavo::flow::classical::{ClassicalConfig, ClassicalFlowGpu};
use deepavo::flow::dis::DisFlowGpu;
use deepavo::flow::{grey_from_pixels, FlowConfig, FlowStage};
use deepavo::gpu::{Engine, GpuConv, GpuTensor, Profiler, Schedule};
use deepavo::layers::{Activation, Conv2dSpec, Shape3};
use deepavo::model::pose::{
    forward_cpu, Attention, FlowSource, PoseConfig, PoseGeometry, PoseGpu, PoseWeights, CONV1, CONV2,
};
use deepavo::model::pwc::{self, PwcGpu, PwcWeights};
use deepavo::pipeline::{engine_for, flow_config_for, load_weights, Backend, CpuOdometer, GpuOdometer, Odometer};
use deepavo::{Error, Result};
use serde::Serialize;

use super::run::percentile;
use deepavo::layers::parse_size;

const TARGET_MS: f64 = 12.0;
/// Upper bound of --frames and --slow-frames.
const MAX_FRAMES: usize = 100_000;

/// The backend a run took.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
enum BenchBackend {
    Gpu,
    Cpu,
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// Frame size WxH, with random weights shaped like the shipped model's [default: the
    /// input size of the pose file, 614x186 for the shipped model].
    #[arg(long)]
    pub size: Option<String>,
    /// Timed frames per measurement (after warm-up frames), at most 100000.
    #[arg(long, default_value_t = 30)]
    pub frames: usize,
    /// Timed frames of the slow entries (PWC-Net, the accurate TV-L1 flow), at most 100000.
    #[arg(long, default_value_t = 3)]
    pub slow_frames: usize,
    /// Which implementation to time (auto: as `run` chooses; the CPU backend when the only
    /// adapter is a software one).
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// Time this pose-network file at its input size [default: the shipped model].
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Entries to run, comma-separated: pose, flow, pipeline (the default), tvl1,
    /// tvl1-accurate, pwc (the last two slow: --slow-frames).
    #[arg(long, default_value = DEFAULT_ENTRIES)]
    pub only: String,
    /// Time single convolutions instead: IC,H,W,OC,K,STRIDE,PAD,DILATION (repeatable; random
    /// weights, LeakyReLU 0.1).
    #[arg(long)]
    pub conv: Vec<String>,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// One layer (GPU: one dispatch) of an entry.
#[derive(Serialize)]
struct Layer {
    name: String,
    ms: f64,
    flops: u64,
    gflop_per_s: Option<f64>,
}

#[derive(Serialize)]
struct Timing {
    name: String,
    /// The entry of the default flow (what `deepavo flow`, `run` and the bindings use).
    default: bool,
    wall_ms_p50: f64,
    wall_ms_p95: f64,
    wall_ms_p99: f64,
    /// Sum of per-dispatch GPU times of one frame (timestamp queries).
    gpu_ms: Option<f64>,
    /// GPU ms per stage (dispatch-label prefix) and per shader.
    gpu_ms_by_stage: BTreeMap<String, f64>,
    gpu_ms_by_shader: BTreeMap<String, f64>,
    /// Dispatches per frame (GPU backend only).
    dispatches: Option<usize>,
    /// Floating-point operations per frame where counted (convs and fully connected layers).
    flops: Option<u64>,
    layers: Vec<Layer>,
}

impl Timing {
    fn new(name: &str, ms: Vec<f64>) -> Self {
        let (p50, p95, p99) = wall_stats(ms);
        Timing {
            name: name.to_string(),
            default: false,
            wall_ms_p50: p50,
            wall_ms_p95: p95,
            wall_ms_p99: p99,
            gpu_ms: None,
            gpu_ms_by_stage: BTreeMap::new(),
            gpu_ms_by_shader: BTreeMap::new(),
            dispatches: None,
            flops: None,
            layers: Vec::new(),
        }
    }

    /// Adds the GPU profile of the frame's schedules (stage = first `depth` label parts).
    fn with_gpu(mut self, engine: &Engine, schedules: &[&Schedule], depth: usize) -> Result<Self> {
        let mut merged = Schedule::new();
        for s in schedules {
            merged.extend((*s).clone());
        }
        self.dispatches = Some(merged.len());
        let flops: u64 = merged.dispatches.iter().map(|d| d.flops).sum();
        self.flops = (flops > 0).then_some(flops);
        let Some(profiler) = Profiler::new(&engine.ctx, merged.len()) else { return Ok(self) };
        let ns = profiler.run(&engine.ctx, &merged)?;
        for (d, t) in merged.dispatches.iter().zip(&ns) {
            let ms = t / 1e6;
            let stage: Vec<&str> = d.label.split('.').take(depth).collect();
            *self.gpu_ms_by_stage.entry(stage.join(".")).or_insert(0.0) += ms;
            *self.gpu_ms_by_shader.entry(d.shader.spec().name.to_string()).or_insert(0.0) += ms;
            self.layers.push(layer(&d.label, ms, d.flops));
        }
        self.gpu_ms = Some(ns.iter().sum::<f64>() / 1e6);
        Ok(self)
    }
}

fn layer(name: &str, ms: f64, flops: u64) -> Layer {
    let gflop_per_s = (flops > 0 && ms > 0.0).then(|| flops as f64 / (ms * 1e6));
    Layer { name: name.to_string(), ms, flops, gflop_per_s }
}

#[derive(Serialize)]
struct Report {
    adapter: String,
    backend: BenchBackend,
    device_type: String,
    width: usize,
    height: usize,
    frames: usize,
    target_ms: f64,
    /// GPU memory allocated by the engine (GPU backend only).
    gpu_memory_bytes: Option<u64>,
    timings: Vec<Timing>,
}

fn wall_stats(mut ms: Vec<f64>) -> (f64, f64, f64) {
    ms.sort_by(f64::total_cmp);
    (percentile(&ms, 50.0), percentile(&ms, 95.0), percentile(&ms, 99.0))
}

fn median_ms(n: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let ms = time_frames(n, |_| f())?;
    Ok(wall_stats(ms).0)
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

/// Wall ms of `n` frames after min(n, 3) warm-up frames (pipelines, caches, pools).
fn time_frames(n: usize, mut f: impl FnMut(usize) -> Result<()>) -> Result<Vec<f64>> {
    let warm = n.min(3);
    for i in 0..warm {
        f(i)?;
    }
    let mut ms = Vec::with_capacity(n);
    for i in 0..n {
        let t = Instant::now();
        f(i + warm)?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(ms)
}

/// A parsed `--conv IC,H,W,OC,K,STRIDE,PAD,DILATION`.
fn parse_conv(s: &str) -> Result<(Shape3, usize, Conv2dSpec)> {
    let bad = || {
        Error::Invalid(format!(
            "--conv '{s}': expected IC,H,W,OC,K,STRIDE,PAD,DILATION, positive integers (PAD >= 0) up to 8192"
        ))
    };
    let v: Vec<usize> = s.split(',').map(|x| x.trim().parse::<usize>().map_err(|_| bad())).collect::<Result<_>>()?;
    if v.len() != 8 || v.iter().enumerate().any(|(i, &x)| (x == 0 && i != 6) || x > 8192) {
        return Err(bad());
    }
    let spec = Conv2dSpec::new(v[4], v[5], v[6], v[7], Activation::LeakyRelu(0.1));
    let shape = Shape3::new(v[0], v[1], v[2]);
    spec.out_size(shape.h).and(spec.out_size(shape.w)).map_err(|e| Error::Invalid(format!("--conv '{s}': {e}")))?;
    if shape.len() > 1 << 26 || v[3] * v[0] * v[4] * v[4] > 1 << 26 {
        return Err(Error::Invalid(format!("--conv '{s}': input or weights over 2^26 values")));
    }
    Ok((shape, v[3], spec))
}

/// Deterministic weights for timing (the values do not change the time).
fn timing_conv(in_c: usize, out_c: usize, k: usize) -> ConvWeights {
    let n = out_c * in_c * k * k;
    let a = (3.0 / (in_c * k * k) as f32).sqrt();
    ConvWeights {
        out_channels: out_c,
        in_channels: in_c,
        kernel: k,
        weight: (0..n).map(|i| a * (((i * 7919) % 2001) as f32 / 1000.0 - 1.0)).collect(),
        bias: (0..out_c).map(|i| 0.01 * i as f32).collect(),
    }
}

fn timing_tensor(shape: Shape3) -> Tensor {
    Tensor::from_vec(shape, (0..shape.len()).map(|i| ((i * 104729) % 2003) as f32 / 1001.0 - 1.0).collect())
}

/// `--conv`: one entry per convolution.
fn bench_convs(args: &BenchArgs, engine: Option<&Engine>) -> Result<Vec<Timing>> {
    let mut out = Vec::new();
    for c in &args.conv {
        let (shape, oc, spec) = parse_conv(c)?;
        let w = timing_conv(shape.c, oc, spec.kernel);
        let x = timing_tensor(shape);
        let out_shape = Shape3::new(oc, spec.out_size(shape.h)?, spec.out_size(shape.w)?);
        let flops = 2 * (out_shape.len() * shape.c * spec.kernel * spec.kernel) as u64;
        let name = format!("conv {c}");
        let mut t = match engine {
            None => Timing::new(&name, time_frames(args.frames, |_| cpu::conv2d(&x, &w, &spec).map(|_| ()))?),
            Some(engine) => {
                let ctx = &engine.ctx;
                let input = GpuTensor::from_slice(ctx, &x.data, &[shape.len()], "bench.conv.input")?;
                let output = GpuTensor::zeros(ctx, &[out_shape.len()], "bench.conv.output")?;
                let gw = GpuConv::upload(ctx, &w, "bench.conv")?;
                let (d, _) = engine.ops().conv2d("bench.conv", &spec, &gw, input.view(), shape, output.view())?;
                let mut schedule = Schedule::new();
                schedule.push(d);
                let ms = time_frames(args.frames, |_| {
                    let mut encoder = ctx.device.create_command_encoder(&Default::default());
                    schedule.encode(&mut encoder);
                    ctx.queue.submit([encoder.finish()]);
                    ctx.wait()
                })?;
                Timing::new(&name, ms).with_gpu(engine, &[&schedule], 2)?
            }
        };
        t.flops = Some(flops);
        t.layers = vec![layer(&name, t.gpu_ms.unwrap_or(t.wall_ms_p50), flops)];
        out.push(t);
    }
    Ok(out)
}

/// The pose network's layers one by one on the CPU backend (convs and fully connected).
fn pose_layers_cpu(weights: &PoseWeights, frames: usize) -> Result<Vec<Layer>> {
    let g = PoseGeometry::new(weights.config.input_height, weights.config.input_width)?;
    let runs = frames.clamp(1, 10);
    let mut layers = Vec::new();
    for (q, (b, bg)) in weights.branches.iter().zip(&g.branches).enumerate() {
        let name = ["tl", "tr", "bl", "br"][q];
        for (label, w, spec, shape, out) in
            [("fe1", &b.conv1, &CONV1, bg.gap, bg.conv1), ("fe2", &b.conv2, &CONV2, bg.pool1, bg.conv2)]
        {
            let x = timing_tensor(shape);
            let ms = median_ms(runs, || cpu::conv2d(&x, w, spec).map(|_| ()))?;
            let flops = 2 * (out.len() * shape.c * spec.kernel * spec.kernel) as u64;
            layers.push(layer(&format!("pose.{name}.{label}.conv"), ms, flops));
        }
    }
    let mut x = vec![0.5f32; g.feature_len];
    for (i, fc) in weights.head.iter().enumerate() {
        let ms = median_ms(runs, || cpu::linear(&x, fc, Activation::Relu).map(|_| ()))?;
        layers.push(layer(&format!("pose.head.fc{i}"), ms, 2 * (fc.in_features * fc.out_features) as u64));
        x = vec![0.5f32; fc.out_features];
    }
    Ok(layers)
}

/// Every entry `--only` takes, in the order they run: (name, what it times). The first
/// three are the default.
const ENTRIES: [(&str, &str); 6] = [
    ("pose", "the pose network on one flow field"),
    ("flow", "the default flow (dense inverse search): one frame's grey image and pyramid + the pair's flow"),
    ("pipeline", "a whole frame as `run` does it: grey, pyramid, flow, pose network"),
    ("tvl1", "the TV-L1 flow, odometry preset"),
    ("tvl1-accurate", "the TV-L1 flow, accurate preset (slow: --slow-frames)"),
    ("pwc", "PWC-Net with random weights of the official shapes (slow: --slow-frames)"),
];
const DEFAULT_ENTRIES: &str = "pose,flow,pipeline";

/// Prints each entry as it finishes (the table, unless --json) and shows a progress bar on
/// a terminal while an entry runs.
struct Reporter {
    json: bool,
    timings: Vec<Timing>,
}

impl Reporter {
    fn time(&self, name: &str, n: usize, mut f: impl FnMut(usize) -> Result<()>) -> Result<Vec<f64>> {
        let bar = indicatif::ProgressBar::new((n + n.min(3)) as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("  {msg:<40} {bar:30} {pos}/{len} frames  ETA {eta}")
                .expect("valid template"),
        );
        bar.set_message(name.to_string());
        let ms = time_frames(n, |i| {
            let r = f(i);
            bar.inc(1);
            r
        });
        bar.finish_and_clear();
        ms
    }

    fn push(&mut self, t: Timing) -> Result<()> {
        if !self.json {
            super::write_stdout(&row(&t))?;
        }
        self.timings.push(t);
        Ok(())
    }
}

pub fn run(args: BenchArgs) -> Result<()> {
    for (name, n) in [("--frames", args.frames), ("--slow-frames", args.slow_frames)] {
        if n == 0 || n > MAX_FRAMES {
            return Err(Error::Invalid(format!("{name} {n}: expected 1 to {MAX_FRAMES}")));
        }
    }
    let entries: Vec<&str> = args.only.split(',').map(str::trim).collect();
    for e in &entries {
        if !ENTRIES.iter().any(|(name, _)| name == e) {
            let names: Vec<&str> = ENTRIES.iter().map(|(n, _)| *n).collect();
            return Err(Error::Invalid(format!("--only: unknown entry '{e}' ({})", names.join(", "))));
        }
    }
    let want = |e: &str| entries.contains(&e);
    // No --size: the pose file's size (the shipped model's by default). --size alone: random
    // weights shaped like the shipped model's at that size.
    let weights = match (&args.size, &args.weights) {
        (Some(s), None) => {
            let (width, height) = parse_size(s)?;
            let config = PoseConfig { input_height: height, input_width: width, attention: Attention::Cbam };
            PoseWeights::random(config, &[256, 64], 1)?
        }
        (size, path) => {
            let w = load_weights(path.as_deref())?;
            if let Some(s) = size {
                let (wd, h) = parse_size(s)?;
                if (wd, h) != (w.config.input_width, w.config.input_height) {
                    return Err(Error::Invalid(format!(
                        "--size {s}: the pose file {} takes {}x{} (WxH); leave --size out to use it",
                        path.as_ref().map(|p| p.display().to_string()).unwrap_or_else(|| "(shipped)".into()),
                        w.config.input_width,
                        w.config.input_height
                    )));
                }
            }
            w
        }
    };
    let (width, height) = (weights.config.input_width, weights.config.input_height);
    // The pipeline runs the flow the model was trained on; random weights take the default.
    let model_flow =
        if weights.metadata.contains_key("flow") { flow_config_for(&weights)? } else { FlowConfig::default() };
    let engine = if args.conv.is_empty() {
        engine_for(args.backend)?
    } else {
        // --conv times one backend's convolution: auto means the adapter if there is one.
        match args.backend {
            Backend::Cpu => None,
            Backend::Gpu => Some(Engine::new()?),
            Backend::Auto => Engine::new().ok(),
        }
    }
    .map(std::sync::Arc::new);
    let backend = if engine.is_some() { BenchBackend::Gpu } else { BenchBackend::Cpu };
    let (adapter, device_type) = match &engine {
        Some(e) => (e.ctx.info.name.clone(), e.ctx.info.device_type.clone()),
        None => (format!("CPU backend, {} rayon threads", rayon::current_num_threads()), "Cpu".to_string()),
    };
    let mut rep = Reporter { json: args.json, timings: Vec::new() };
    if !args.json {
        let on = engine.as_deref().map(|e| e.ctx.describe()).unwrap_or_else(|| adapter.clone());
        outln!(
            "deepavo bench: {width}x{height} frames, {} timed frames each (slow entries {}), on {on}",
            args.frames,
            args.slow_frames
        )?;
        outln!(
            "{:<44} {:>10} {:>10} {:>10} {:>10} {:>7}   target",
            "entry",
            "wall p50",
            "p95",
            "p99",
            "GPU ms",
            "disp."
        )?;
    }
    if !args.conv.is_empty() {
        for t in bench_convs(&args, engine.as_deref())? {
            rep.push(t)?;
        }
    } else {
        let pose_name = format!("pose network ({})", weights.config.attention.name());
        let [f0, f1] = frames(width, height);
        let frame = |i: usize| if i.is_multiple_of(2) { &f0 } else { &f1 };
        let flow_host: Vec<f32> = (0..2 * width * height).map(|i| ((i % 97) as f32 - 48.0) * 0.1).collect();
        // (entry, name, configuration, timed frames, the default flow).
        let flow_configs = [
            ("flow", "dis flow (default)", FlowConfig::default(), args.frames, true),
            ("tvl1", "tvl1 flow (odometry)", FlowConfig::Tvl1(ClassicalConfig::odometry()), args.frames, false),
            (
                "tvl1-accurate",
                "tvl1 flow (accurate)",
                FlowConfig::Tvl1(ClassicalConfig::default()),
                args.slow_frames,
                false,
            ),
        ];
        let pipeline_name = if model_flow == FlowConfig::default() {
            "full pipeline (default flow + pose)".to_string()
        } else {
            format!("full pipeline (the model's {} flow + pose)", model_flow.method())
        };
        let pipeline_name = pipeline_name.as_str();
        match &engine {
            Some(engine) => {
                let ctx = &engine.ctx;
                if want("pose") {
                    let pose = PoseGpu::new(engine, &weights, FlowSource::Host)?;
                    pose.run_host(ctx, &flow_host)?;
                    let ms = rep.time(&pose_name, args.frames, |_| pose.run(ctx).map(|_| ()))?;
                    rep.push(Timing::new(&pose_name, ms).with_gpu(engine, &[pose.schedule()], 2)?)?;
                }
                for (entry, name, cfg, n, default) in &flow_configs {
                    if !want(entry) {
                        continue;
                    }
                    let mut stage = GpuFlow::new(engine, cfg, width, height)?;
                    let ms = rep.time(name, *n, |i| {
                        let mut encoder = ctx.device.create_command_encoder(&Default::default());
                        stage.as_stage().encode_frame(ctx, &mut encoder, frame(i))?;
                        ctx.queue.submit([encoder.finish()]);
                        ctx.wait()
                    })?;
                    let (fs, pair) = stage.schedules();
                    let mut t = Timing::new(name, ms).with_gpu(engine, &[fs, pair], 3)?;
                    t.default = *default;
                    rep.push(t)?;
                }
                if want("pipeline") {
                    let flow = GpuFlow::new(engine, &model_flow, width, height)?;
                    let flow_dispatches = flow.schedules().0.len() + flow.schedules().1.len();
                    let mut odo = GpuOdometer::new(engine.clone(), flow.into_stage(), model_flow.method(), &weights)?;
                    let ms = rep.time(pipeline_name, args.frames, |i| odo.push_frame(frame(i)).map(|_| ()))?;
                    let mut t = Timing::new(pipeline_name, ms);
                    t.dispatches = Some(flow_dispatches + odo.pose().schedule().len());
                    rep.push(t)?;
                }
                if want("pwc") {
                    let name = "pwc-net (random weights, official shapes)";
                    let pw = PwcWeights::random(1, 1.4);
                    let mut net = PwcGpu::new(engine, &pw, height, width)?;
                    let ms = rep.time(name, args.slow_frames, |i| {
                        net.run_frame(ctx, frame(i))?;
                        ctx.wait()
                    })?;
                    rep.push(Timing::new(name, ms).with_gpu(engine, &[net.frame_schedule()], 2)?)?;
                }
            }
            None => {
                if want("pose") {
                    let flow = Tensor::from_vec(Shape3::new(2, height, width), flow_host.clone());
                    let ms = rep.time(&pose_name, args.frames, |_| forward_cpu(&weights, &flow).map(|_| ()))?;
                    let mut t = Timing::new(&pose_name, ms);
                    t.layers = pose_layers_cpu(&weights, args.frames)?;
                    t.flops = Some(t.layers.iter().map(|l| l.flops).sum());
                    rep.push(t)?;
                }
                for (entry, name, cfg, n, default) in &flow_configs {
                    if !want(entry) {
                        continue;
                    }
                    // The frame's pyramid and the pair's flow on one worker, as the
                    // pipeline runs them.
                    let mut previous = cfg.frame_pyramid_cpu(&grey_from_pixels(&f1, width, height, 3)?)?;
                    let ms = rep.time(name, *n, |i| {
                        let next = cpu::on_worker(|| -> Result<_> {
                            let next = cfg.frame_pyramid_cpu(&grey_from_pixels(frame(i), width, height, 3)?)?;
                            cfg.flow_cpu(&previous, &next)?;
                            Ok(next)
                        })?;
                        previous = next;
                        Ok(())
                    })?;
                    let mut t = Timing::new(name, ms);
                    t.default = *default;
                    rep.push(t)?;
                }
                if want("pipeline") {
                    let mut odo = CpuOdometer::new(&model_flow, &weights)?;
                    let ms = rep.time(pipeline_name, args.frames, |i| odo.push_frame(frame(i)).map(|_| ()))?;
                    rep.push(Timing::new(pipeline_name, ms))?;
                }
                if want("pwc") {
                    let name = "pwc-net (random weights, official shapes; both pyramids per pair)";
                    let pw = PwcWeights::random(1, 1.4);
                    let ms = rep.time(name, args.slow_frames, |i| {
                        pwc::forward_cpu(&pw, frame(i), frame(i + 1), height, width).map(|_| ())
                    })?;
                    rep.push(Timing::new(name, ms))?;
                }
            }
        }
    }
    let report = Report {
        adapter,
        backend,
        device_type,
        width,
        height,
        frames: args.frames,
        target_ms: TARGET_MS,
        gpu_memory_bytes: engine.as_ref().map(|e| e.ctx.allocated_bytes()),
        timings: rep.timings,
    };
    if args.json {
        let text = serde_json::to_string_pretty(&report).map_err(|e| Error::Invalid(e.to_string()))?;
        return super::write_stdout(&format!("{text}\n"));
    }
    super::write_stdout(&details(&report, args.conv.is_empty(), &entries))
}

/// One line of the table.
fn row(t: &Timing) -> String {
    let gpu = t.gpu_ms.map(|g| format!("{g:.3}")).unwrap_or_else(|| "-".into());
    let disp = t.dispatches.map(|d| d.to_string()).unwrap_or_else(|| "-".into());
    let verdict = if t.wall_ms_p50 <= TARGET_MS { "<= 12 ms" } else { "> 12 ms" };
    format!(
        "{:<44} {:>10.3} {:>10.3} {:>10.3} {:>10} {:>7}   {verdict}\n",
        t.name, t.wall_ms_p50, t.wall_ms_p95, t.wall_ms_p99, gpu, disp
    )
}

/// What follows the table: what the columns and entries mean, then each entry's costliest
/// layers and its GPU time by shader.
fn details(report: &Report, entries_run: bool, entries: &[&str]) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    if let Some(b) = report.gpu_memory_bytes {
        let _ = writeln!(o, "GPU memory allocated by the engine: {:.1} MiB", b as f64 / (1 << 20) as f64);
    }
    let _ = writeln!(
        o,
        "\nwall p50/p95/p99: milliseconds per frame, after 3 warm-up frames. GPU ms: the sum of the frame's \
         dispatch times (timestamp queries). disp.: dispatches per frame.\n\
         target: {TARGET_MS} ms per frame, the DeepAVO paper's pose-network time on a Titan XP GPU."
    );
    if entries_run {
        for (name, what) in ENTRIES.iter().filter(|(n, _)| entries.contains(n)) {
            let _ = writeln!(o, "  {name:<14} {what}");
        }
        if entries.iter().any(|e| ["flow", "pipeline", "tvl1", "tvl1-accurate"].contains(e)) {
            let _ = writeln!(
                o,
                "  The flow and pipeline entries build each frame's pyramid once and keep it for the next pair, as \
                 `run` does; `deepavo flow IMG1 IMG2` builds both frames' pyramids, so it takes longer."
            );
        }
        let named: Vec<&str> = ENTRIES.iter().map(|(n, _)| *n).filter(|n| !entries.contains(n)).collect();
        if !named.is_empty() {
            let _ = writeln!(o, "  Not run (name them with --only): {}.", named.join(", "));
        }
    }
    for t in &report.timings {
        if !t.layers.is_empty() {
            let mut layers: Vec<&Layer> = t.layers.iter().collect();
            layers.sort_by(|a, b| b.ms.total_cmp(&a.ms));
            let shown = layers.len().min(12);
            let _ = writeln!(o, "\n{}: costliest layers ({shown} of {})", t.name, layers.len());
            for l in &layers[..shown] {
                let g = l.gflop_per_s.map(|g| format!("{g:.2} GFLOP/s")).unwrap_or_default();
                let _ = writeln!(o, "  {:<40} {:>9.3} ms  {g}", l.name, l.ms);
            }
        }
        if !t.gpu_ms_by_shader.is_empty() {
            let _ = writeln!(o, "{}: GPU ms by shader", t.name);
            for (k, v) in &t.gpu_ms_by_shader {
                let _ = writeln!(o, "  {k:<40} {v:>9.3}");
            }
        }
    }
    o
}

/// A weight-free flow stage of either method, with its schedules for the profile.
enum GpuFlow {
    Dis(DisFlowGpu),
    Tvl1(ClassicalFlowGpu),
}

impl GpuFlow {
    fn new(engine: &Engine, config: &FlowConfig, width: usize, height: usize) -> Result<Self> {
        Ok(match config {
            FlowConfig::Dis(c) => GpuFlow::Dis(DisFlowGpu::new(engine, c, width, height, 3)?),
            FlowConfig::Tvl1(c) => GpuFlow::Tvl1(ClassicalFlowGpu::new(engine, c, width, height, 3)?),
        })
    }
    fn schedules(&self) -> (&Schedule, &Schedule) {
        match self {
            GpuFlow::Dis(s) => s.schedules(),
            GpuFlow::Tvl1(s) => s.schedules(),
        }
    }
    fn as_stage(&mut self) -> &mut dyn FlowStage {
        match self {
            GpuFlow::Dis(s) => s,
            GpuFlow::Tvl1(s) => s,
        }
    }
    fn into_stage(self) -> Box<dyn FlowStage + Send> {
        match self {
            GpuFlow::Dis(s) => Box::new(s),
            GpuFlow::Tvl1(s) => Box::new(s),
        }
    }
}
