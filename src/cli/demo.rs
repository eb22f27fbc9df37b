//! `deepavo demo`: the whole pipeline on a fresh machine with nothing downloaded —
//! render a synthetic sequence (seed not used in training), run it with the shipped
//! weights and the weight-free flow, evaluate against its ground truth, write the
//! trajectory plot and a flow colour image.

use std::path::PathBuf;
use std::time::Instant;

use deepavo::eval::plot::write_flow_image;
use deepavo::flow::flow_pair;
use deepavo::io::flo::FlowField;
use deepavo::io::image::{load_rgb8, resize_rgb8};
use deepavo::pipeline::{choose_engine, flow_config_for, load_weights, Backend};
use deepavo::synth::{generate_with_progress, SynthConfig};
use deepavo::{Error, Result};

use super::run::{run_sequence, FlowChoice, RunArgs};

/// Seed of the demo sequence: 300 frames of it are a 276 m drive with a right and a left
/// turn. The shipped model's training seeds are 1000-1008 (training/README.md), its
/// evaluation seeds 9000-9001 and the flow's tuning seed 9100.
pub const DEMO_SEED: u64 = 4106;

/// The longest demo drive (10 minutes at 10 Hz).
const MAX_DEMO_FRAMES: usize = 6000;

#[derive(clap::Args)]
pub struct DemoArgs {
    /// Folder for everything the demo writes [default: a new folder in the system temp dir].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Frames of the synthetic sequence (10 Hz).
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// Pose weights [default: the shipped model, built into the binary].
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
}

pub fn run(args: DemoArgs) -> Result<()> {
    let t0 = Instant::now();
    // Before rendering anything: a trajectory needs two frames, the plot's metric 100 m.
    if !(2..=MAX_DEMO_FRAMES).contains(&args.frames) {
        return Err(Error::Invalid(format!("--frames {}: expected 2 to {MAX_DEMO_FRAMES}", args.frames)));
    }
    let weights_path = args.weights.clone();
    let weights = load_weights(weights_path.as_deref())?;
    let (h, w) = (weights.config.input_height, weights.config.input_width);
    let out =
        args.out.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("deepavo-demo-{}", std::process::id())));
    if out.exists() && std::fs::read_dir(&out).map_err(|e| Error::io(&out, e))?.next().is_some() {
        return Err(Error::file(&out, "demo folder exists and is not empty; pick another --out"));
    }
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;
    let kitti = out.join("kitti");
    outln!(
        "1/4 rendering a {}-frame synthetic sequence (seed {DEMO_SEED}, {w}x{h}) into {}",
        args.frames,
        kitti.display()
    )?;
    let config = SynthConfig { frames: args.frames, seed: DEMO_SEED, width: w, height: h, ..Default::default() };
    let summary = generate_with_progress(&config, &kitti, |p| {
        if p.frames_done % 50 == 0 || p.frames_done == p.frames {
            eprint!("\r    frame {}/{}", p.frames_done, p.frames);
        }
    })?;
    eprintln!();
    let s = &summary.sequences[0];
    outln!("    {:.0} m, speed {:.1}..{:.1} m/s", s.path_length_m, s.speed_min_mps, s.speed_max_mps)?;

    outln!("2/4 running flow + pose network frame by frame")?;
    let seq_dir = kitti.join("sequences").join("00");
    let run_args = RunArgs {
        seq_dir: seq_dir.clone(),
        topic: None,
        camera: None,
        weights: weights_path,
        flow: FlowChoice::Model,
        flow_weights: None,
        out: Some(out.join("estimate_00.txt")),
        format: None,
        plot: Some(out.join("trajectory_00.png")),
        gt: None,
        max_frames: None,
        backend: args.backend,
        quiet: false,
    };
    let result = run_sequence(&run_args)?;

    // A fifth of the way in: on a straight stretch of the default drive, where the flow
    // shows the expansion of forward motion.
    let k = (args.frames / 5).min(args.frames.saturating_sub(2));
    outln!("3/4 flow colour image of frames {k} -> {}", k + 1)?;
    let frame = |i: usize| -> Result<Vec<u8>> {
        Ok(resize_rgb8(&load_rgb8(&seq_dir.join("image_2").join(format!("{i:06}.png")))?, w, h).data)
    };
    let (a, b) = (frame(k)?, frame(k + 1)?);
    let flow_config = flow_config_for(&weights)?;
    // The run above already said which backend `auto` took.
    let (engine, _) = choose_engine(args.backend)?;
    let flow = flow_pair(engine.as_ref(), &flow_config, &a, &b, (w, h), 3)?;
    let field = FlowField::from_tensor(flow);
    let flow_png = out.join(format!("flow_{k:06}.png"));
    let scale = write_flow_image(&flow_png, &field)?;

    outln!("4/4 summary")?;
    let mut lat = result.latencies_ms.clone();
    lat.sort_by(f64::total_cmp);
    outln!("    backend                 {}", result.backend)?;
    outln!("    frames                  {}", result.frames)?;
    outln!(
        "    latency p50 / p95 (ms)  {:.1} / {:.1}",
        super::run::percentile(&lat, 50.0),
        super::run::percentile(&lat, 95.0)
    )?;
    match (result.t_rel_percent, result.r_rel_deg_per_100m) {
        (Some(t), Some(r)) if t.is_finite() => {
            outln!("    t_rel / r_rel           {t:.2} % / {r:.2} deg/100 m (KITTI metric)")?
        }
        _ => outln!("    t_rel / r_rel           n/a (the path is shorter than the metric's 100 m segments)")?,
    }
    outln!("    estimate                {}", result.poses_path.display())?;
    outln!("    ground truth            {}", kitti.join("poses").join("00.txt").display())?;
    outln!("    trajectory plot         {}", out.join("trajectory_00.png").display())?;
    outln!("    flow colour image       {} (full saturation at {scale:.1} px)", flow_png.display())?;
    outln!("    total time              {:.0} s", t0.elapsed().as_secs_f64())?;
    Ok(())
}
