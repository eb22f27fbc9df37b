//! `deepavo flow IMG1 IMG2`: dense optical flow between two frames.

use std::path::PathBuf;
use std::time::Instant;

use deepavo::flow::classical::{ClassicalConfig, ClassicalFlowGpu};
use deepavo::flow::FlowStage;
use deepavo::gpu::Engine;
use deepavo::io::flo::{read_flo, write_flo, FlowField};
use deepavo::io::flow_color::flow_to_rgb;
use deepavo::io::image::{load_rgb8, save_png_rgb8};
use deepavo::model::pwc::{PwcGpu, PwcWeights};
use deepavo::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// Weight-free coarse-to-fine TV-L1 (the default).
    Classical,
    /// PWC-Net with the official weights converted by weights_format/convert_pwc.py (--weights).
    Pwc,
}

#[derive(clap::Args)]
pub struct FlowArgs {
    /// First frame (PNG or JPEG).
    pub img1: PathBuf,
    /// Second frame, same size.
    pub img2: PathBuf,
    #[arg(long, value_enum, default_value_t = Method::Classical)]
    pub method: Method,
    /// PWC-Net weights (safetensors, weights_format/pwcnet.md); required with --method pwc.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Output flow (.flo).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the Middlebury colour-wheel image of the flow (PNG).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Ground-truth flow (.flo): print the mean end-point error over its known pixels.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Classical flow: primal-dual iterations per warp.
    #[arg(long, default_value_t = ClassicalConfig::default().iterations)]
    pub iterations: usize,
    /// Classical flow: warps per pyramid level.
    #[arg(long, default_value_t = ClassicalConfig::default().warps)]
    pub warps: usize,
    /// Classical flow: solve down to this pyramid level only (0 = full resolution).
    #[arg(long, default_value_t = 0)]
    pub finest_level: usize,
    /// Classical flow: radius of the discrete search at the coarse levels (0 = off).
    #[arg(long, default_value_t = ClassicalConfig::default().search_radius)]
    pub search_radius: usize,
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

pub fn run(args: FlowArgs) -> Result<()> {
    let a = load_rgb8(&args.img1)?;
    let b = load_rgb8(&args.img2)?;
    if (a.width, a.height) != (b.width, b.height) {
        return Err(Error::file(
            &args.img2,
            format!("is {}x{}, the first frame is {}x{}", b.width, b.height, a.width, a.height),
        ));
    }
    let engine = Engine::new()?;
    let config = ClassicalConfig {
        iterations: args.iterations,
        warps: args.warps,
        finest_level: args.finest_level,
        search_radius: args.search_radius,
        ..Default::default()
    };
    let start = Instant::now();
    let flow = match args.method {
        Method::Classical => {
            let mut stage = ClassicalFlowGpu::new(&engine, &config, a.width, a.height, 3)?;
            stage.compute_pair(&engine.ctx, &a.data, &b.data)?;
            stage.flow().download(&engine.ctx)?
        }
        Method::Pwc => {
            let path = args
                .weights
                .as_ref()
                .ok_or_else(|| Error::Invalid("--method pwc needs --weights PWC.safetensors".into()))?;
            let weights = PwcWeights::load(path)?;
            let mut net = PwcGpu::new(&engine, &weights, a.height, a.width)?;
            net.flow_pair(&engine.ctx, &a.data, &b.data)?.data
        }
    };
    let elapsed = start.elapsed();
    let field = FlowField::from_tensor(deepavo::cpu::Tensor::from_vec(
        deepavo::layers::Shape3::new(2, a.height, a.width),
        flow,
    ));
    write_flo(&args.out, &field)?;
    outln!(
        "flow {}x{} written to {} ({:.1} ms on {})",
        a.width,
        a.height,
        args.out.display(),
        elapsed.as_secs_f64() * 1e3,
        engine.ctx.info.name
    )?;
    if let Some(png) = &args.png {
        let (rgb, scale) = flow_to_rgb(&field, None);
        save_png_rgb8(png, a.width, a.height, &rgb)?;
        outln!("colour image written to {} (full saturation at {scale:.2} px)", png.display())?;
    }
    if let Some(gt_path) = &args.gt {
        let gt = read_flo(gt_path)?;
        let (epe, bad, count) = endpoint_error(&field, &gt)?;
        outln!("EPE {epe:.4} px over {count} known pixels; {:.2} % above 3 px", bad * 100.0)?;
    }
    Ok(())
}
