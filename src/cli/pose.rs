//! `deepavo pose` (one flow field through the pose network) and `deepavo weights info`.

use std::path::PathBuf;

use deepavo::cpu::resize_bilinear;
use deepavo::io::flo::read_flo;
use deepavo::model::pose::{forward_cpu, FlowSource, PoseGpu, PoseOutput, PoseWeights};
pub use deepavo::pipeline::{engine_for, load_weights, Backend};
use deepavo::{Error, Result};

#[derive(clap::Args)]
pub struct PoseArgs {
    /// Pose-network weights (safetensors, see weights_format/README.md) [default: the
    /// shipped model weights/deepavo-synth.safetensors, built into the binary].
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Optical flow from the first frame to the second (Middlebury .flo); resized
    /// (bilinear, u/v rescaled) to the model's input size if it differs. Unknown pixels
    /// enter as zero flow (a warning above 10 %); an all-unknown flow is an error.
    #[arg(long)]
    pub flow: PathBuf,
    /// Print {"delta_p_m": ..., "delta_phi_rad": ...}.
    #[arg(long)]
    pub json: bool,
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
}

/// Above this share of unknown flow pixels `pose` warns (they enter the network as zero).
pub const UNKNOWN_SHARE_WARNING: f64 = 0.10;

pub fn run(args: PoseArgs) -> Result<()> {
    let weights = load_weights(args.weights.as_deref())?;
    let field = read_flo(&args.flow)?;
    let unknown = field.valid.iter().filter(|&&v| !v).count();
    if unknown == field.valid.len() {
        return Err(Error::file(
            &args.flow,
            "every pixel of the flow is unknown (NaN, Inf or |value| > 1e9): the pose network needs a flow",
        ));
    }
    let share = unknown as f64 / field.valid.len() as f64;
    if share > UNKNOWN_SHARE_WARNING {
        eprintln!(
            "warning: {:.1} % of the flow's pixels in {} are unknown; they enter the network as zero flow",
            100.0 * share,
            args.flow.display()
        );
    }
    let (h, w) = (weights.config.input_height, weights.config.input_width);
    let mut flow = field.flow;
    if (flow.shape.h, flow.shape.w) != (h, w) {
        let scale = [w as f32 / flow.shape.w as f32, h as f32 / flow.shape.h as f32];
        eprintln!("note: resizing the {}x{} flow to the model's {w}x{h}", flow.shape.w, flow.shape.h);
        flow = resize_bilinear(&flow, h, w, scale)?;
    }
    let out: PoseOutput = match engine_for(args.backend)? {
        Some(engine) => PoseGpu::new(&engine, &weights, FlowSource::Host)?.run_host(&engine.ctx, &flow.data)?,
        None => forward_cpu(&weights, &flow)?,
    };
    if !(out.delta_p_m.is_finite() && out.delta_phi_rad.is_finite()) {
        return Err(Error::Invalid(format!(
            "the pose network gave a non-finite result ({}, {}) for {}",
            out.delta_p_m,
            out.delta_phi_rad,
            args.flow.display()
        )));
    }
    if args.json {
        outln!("{}", serde_json::to_string(&out).map_err(|e| Error::Invalid(e.to_string()))?)?;
    } else {
        outln!("delta_p   = {:.6} m", out.delta_p_m)?;
        outln!("delta_phi = {:.6} rad ({:.4} deg)", out.delta_phi_rad, out.delta_phi_rad.to_degrees())?;
    }
    Ok(())
}

#[derive(clap::Subcommand)]
pub enum WeightsCommand {
    /// Print variant, input size, layer sizes, parameter count and dtype, or the
    /// validation errors of the file.
    Info {
        /// A pose-network safetensors file.
        file: PathBuf,
    },
}

pub fn run_weights(cmd: WeightsCommand) -> Result<()> {
    match cmd {
        WeightsCommand::Info { file } => {
            let w = PoseWeights::load(&file)?;
            let g = w.geometry()?;
            outln!("file:        {}", file.display())?;
            outln!("format:      deepavo-pose v1, output planar (delta_p m, delta_phi rad)")?;
            outln!("attention:   {}", w.config.attention.name())?;
            outln!("input:       {}x{} (W x H) flow", w.config.input_width, w.config.input_height)?;
            outln!("stored as:   {}", w.stored_dtype.name())?;
            outln!("parameters:  {}", w.parameter_count())?;
            let b = &g.branches[0];
            outln!(
                "branch TL:   GAP {} -> conv1 {} -> pool1 {} -> conv2 {} -> pool2 {} ({} features)",
                b.gap,
                b.conv1,
                b.pool1,
                b.conv2,
                b.pool2,
                b.feature_len()
            )?;
            if let Some(gate) = &w.branches[0].gate1 {
                let g2 = w.branches[0].gate2.as_ref().map(|g| g.fc1.out_features).unwrap_or(0);
                outln!("gate hidden: {} (after conv1), {g2} (after conv2)", gate.fc1.out_features)?;
            }
            let sizes: Vec<String> = std::iter::once(g.feature_len.to_string())
                .chain(w.head.iter().map(|l| l.out_features.to_string()))
                .collect();
            outln!("head:        {}", sizes.join(" -> "))?;
            let mut keys: Vec<_> = w.metadata.iter().collect();
            keys.sort();
            for (k, v) in keys {
                outln!("metadata:    {k} = {v}")?;
            }
            Ok(())
        }
    }
}
