//! `deepavo flow IMG1 IMG2`: dense optical flow between two frames.

use std::path::PathBuf;
use std::time::Instant;

use deepavo::eval::plot::write_flow_image;
use deepavo::flow::classical::ClassicalPreset;
use deepavo::flow::{flow_pair, FlowConfig};
use deepavo::io::flo::{read_flo, write_flo, FlowField};
use deepavo::io::image::load_rgb8;
use deepavo::model::pwc::{PwcGpu, PwcWeights};
use deepavo::pipeline::{engine_for, Backend};
use deepavo::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// Weight-free dense inverse search (the default).
    Dis,
    /// Weight-free coarse-to-fine TV-L1 (`--preset` picks its setting).
    #[value(alias = "classical")]
    Tvl1,
    /// PWC-Net with the official weights converted by weights_format/convert_pwc.py (--weights).
    Pwc,
}

#[derive(clap::Args)]
pub struct FlowArgs {
    /// First frame (PNG or JPEG).
    pub img1: PathBuf,
    /// Second frame, same size.
    pub img2: PathBuf,
    /// The flow method [default: dis; tvl1 when --preset is given].
    #[arg(long, value_enum)]
    pub method: Option<Method>,
    /// PWC-Net weights (safetensors, weights_format/pwcnet.md); required with --method pwc.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Output flow (.flo).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the Middlebury colour-wheel image of the flow (PNG).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Ground-truth flow, Middlebury .flo or KITTI flow PNG (16-bit, validity in blue): print
    /// the mean end-point error over its known pixels. Read and checked before the work.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// TV-L1: the setting to start from [default: odometry] (the flags below override
    /// single values; the line printed names the result).
    #[arg(long, value_enum)]
    pub preset: Option<ClassicalPreset>,
    /// Gauss-Newton iterations per patch (dis) or primal-dual iterations per warp (tvl1)
    /// [default: the setting's].
    #[arg(long)]
    pub iterations: Option<usize>,
    /// TV-L1: warps per pyramid level [default: the preset's].
    #[arg(long)]
    pub warps: Option<usize>,
    /// Solve down to this pyramid level only, 0 = full resolution [default: the setting's].
    #[arg(long)]
    pub finest_level: Option<usize>,
    /// Radius of the discrete search at the coarse levels, 0 = off (the dense inverse
    /// search's last searched level takes `--set fine_search_radius=R`) [default: the setting's].
    #[arg(long)]
    pub search_radius: Option<usize>,
    /// Any parameter of the method's spec as KEY=VALUE (repeatable; the keys are those of
    /// the printed spec line, e.g. `--set patch_stride=4 --set alpha=10`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Where the flow runs (PWC-Net on the CPU backend takes seconds per pair).
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// Compute the flow this many more times after the first and print the median of those
    /// times (the first includes starting the thread pool and, on the GPU, compiling the
    /// pipelines; each GPU repeat still sets up its buffers); at most 1000.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=1000))]
    pub repeat: u32,
}

/// Mean end-point error over the pixels known in `gt`, and the share above 3 px.
pub fn endpoint_error(est: &FlowField, gt: &FlowField) -> Result<(f64, f64, usize)> {
    if (est.width(), est.height()) != (gt.width(), gt.height()) {
        return Err(Error::Invalid(format!(
            "flow is {}x{} but the ground truth is {}x{}",
            est.width(),
            est.height(),
            gt.width(),
            gt.height()
        )));
    }
    let n = gt.width() * gt.height();
    let (mut sum, mut count, mut bad) = (0.0f64, 0usize, 0usize);
    for i in 0..n {
        if gt.valid[i] {
            let du = (est.flow.data[i] - gt.flow.data[i]) as f64;
            let dv = (est.flow.data[n + i] - gt.flow.data[n + i]) as f64;
            let e = du.hypot(dv);
            sum += e;
            count += 1;
            if e > 3.0 {
                bad += 1;
            }
        }
    }
    if count == 0 {
        return Err(Error::Invalid("the ground truth has no known pixels".into()));
    }
    Ok((sum / count as f64, bad as f64 / count as f64, count))
}

/// Ground-truth flow: a Middlebury `.flo`, or a KITTI flow PNG (16-bit, validity in blue).
fn read_ground_truth(path: &std::path::Path) -> Result<FlowField> {
    let png = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if png {
        deepavo::io::kitti_flow::read_kitti_flow_png(path)
    } else {
        read_flo(path)
    }
}

/// An output path must be writable where it points: a stream (a device, /dev/stdout), or
/// a file whose folder exists.
fn check_output_path(path: &std::path::Path) -> Result<()> {
    let deepavo::io::Destination::File(target) = deepavo::io::destination(path)? else { return Ok(()) };
    match target.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(parent) if !parent.is_dir() => {
            Err(Error::file(path, format!("folder {} does not exist", parent.display())))
        }
        _ => Ok(()),
    }
}

pub fn run(args: FlowArgs) -> Result<()> {
    let a = load_rgb8(&args.img1)?;
    let b = load_rgb8(&args.img2)?;
    if (a.width, a.height) != (b.width, b.height) {
        return Err(Error::file(
            &args.img2,
            format!("is {}x{}, the first frame is {}x{}", b.width, b.height, a.width, a.height),
        ));
    }
    // Inputs and outputs are checked before the work, not after it.
    let gt = match &args.gt {
        Some(p) => {
            let gt = read_ground_truth(p)?;
            if (gt.width(), gt.height()) != (a.width, a.height) {
                return Err(Error::file(
                    p,
                    format!("is {}x{}, the frames are {}x{}", gt.width(), gt.height(), a.width, a.height),
                ));
            }
            Some(gt)
        }
        None => None,
    };
    for out in std::iter::once(&args.out).chain(args.png.as_ref()) {
        check_output_path(out)?;
    }
    let mut outputs = vec![("--out", args.out.as_path())];
    outputs.extend(args.png.as_deref().map(|p| ("--png", p)));
    let mut inputs = vec![("IMG1", args.img1.as_path()), ("IMG2", args.img2.as_path())];
    inputs.extend(args.gt.as_deref().map(|p| ("--gt", p)));
    inputs.extend(args.weights.as_deref().map(|p| ("--weights", p)));
    deepavo::io::refuse_collisions(&outputs, &inputs)?;
    super::keep_stdout_for_data(std::iter::once(args.out.as_path()).chain(args.png.as_deref()));
    let engine = engine_for(args.backend)?;
    let method = args.method.unwrap_or(if args.preset.is_some() { Method::Tvl1 } else { Method::Dis });
    let config = match method {
        Method::Pwc => None,
        Method::Dis if args.preset.is_some() => {
            return Err(Error::Invalid("--preset is a TV-L1 setting: use it with --method tvl1".into()));
        }
        Method::Dis | Method::Tvl1 => Some(flow_config(&args, method)?),
    };
    if let Some(config) = &config {
        let base = match method {
            Method::Dis => "default setting".to_string(),
            _ => format!("preset {}", args.preset.unwrap_or(ClassicalPreset::Odometry).name()),
        };
        let changed = config != &base_config(&args, method);
        outln!(
            "{} flow: {base}{} ({})",
            config.method(),
            if changed { " with overrides" } else { "" },
            config.to_spec()
        )?;
    }
    let pwc = match config {
        Some(_) => None,
        None => {
            let path = args
                .weights
                .as_ref()
                .ok_or_else(|| Error::Invalid("--method pwc needs --weights PWC.safetensors".into()))?;
            Some(PwcWeights::load(path)?)
        }
    };
    let compute = || -> Result<_> {
        Ok(match (&config, &engine) {
            (Some(config), engine) => flow_pair(engine.as_ref(), config, &a.data, &b.data, (a.width, a.height), 3)?,
            (None, engine) => {
                let weights = pwc.as_ref().expect("loaded above for --method pwc");
                match engine {
                    Some(engine) => {
                        PwcGpu::new(engine, weights, a.height, a.width)?.flow_pair(&engine.ctx, &a.data, &b.data)?
                    }
                    None => deepavo::model::pwc::forward_cpu(weights, &a.data, &b.data, a.height, a.width)?.flow,
                }
            }
        })
    };
    let start = Instant::now();
    let flow = compute()?;
    let first = start.elapsed();
    let mut repeats = Vec::with_capacity(args.repeat as usize);
    for _ in 0..args.repeat {
        let start = Instant::now();
        compute()?;
        repeats.push(start.elapsed());
    }
    repeats.sort();
    let (elapsed, timing) = match repeats.get(repeats.len() / 2) {
        Some(&median) => (median, format!(", median of {} repeats", repeats.len())),
        None => (first, String::new()),
    };
    let field = FlowField::from_tensor(flow);
    write_flo(&args.out, &field)?;
    outln!(
        "flow {}x{} written to {} ({:.1} ms on {}{timing})",
        a.width,
        a.height,
        args.out.display(),
        elapsed.as_secs_f64() * 1e3,
        engine.as_ref().map_or("the CPU backend".to_string(), |e| e.ctx.info.name.clone())
    )?;
    if let Some(png) = &args.png {
        let scale = write_flow_image(png, &field)?;
        outln!("colour image written to {} (with its key: full saturation at {scale:.2} px)", png.display())?;
    }
    if let Some(gt) = &gt {
        let (epe, bad, count) = endpoint_error(&field, gt)?;
        outln!("EPE {epe:.4} px over {count} known pixels; {:.2} % above 3 px", bad * 100.0)?;
    }
    Ok(())
}

/// The setting `--method`/`--preset` name, before the single-value flags.
fn base_config(args: &FlowArgs, method: Method) -> FlowConfig {
    match method {
        Method::Tvl1 => FlowConfig::Tvl1(args.preset.unwrap_or(ClassicalPreset::Odometry).config()),
        _ => FlowConfig::default(),
    }
}

/// The flow configuration the flags describe: the setting, then `--iterations` and the
/// other single-value flags, then every `--set KEY=VALUE` (applied through the spec, so
/// the keys and their checks are the spec's).
fn flow_config(args: &FlowArgs, method: Method) -> Result<FlowConfig> {
    let mut config = base_config(args, method);
    match &mut config {
        FlowConfig::Tvl1(c) => {
            c.iterations = args.iterations.unwrap_or(c.iterations);
            c.warps = args.warps.unwrap_or(c.warps);
            c.finest_level = args.finest_level.unwrap_or(c.finest_level);
            c.search_radius = args.search_radius.unwrap_or(c.search_radius);
        }
        FlowConfig::Dis(c) => {
            if args.warps.is_some() {
                return Err(Error::Invalid("--warps is a TV-L1 parameter: use it with --method tvl1".into()));
            }
            c.iterations = args.iterations.unwrap_or(c.iterations);
            c.finest_level = args.finest_level.unwrap_or(c.finest_level);
            c.search_radius = args.search_radius.unwrap_or(c.search_radius);
        }
    }
    config.validate()?;
    config.with_settings(&args.set).map_err(|e| match e {
        Error::Invalid(m) => Error::Invalid(format!("--set: {m}")),
        other => other,
    })
}
