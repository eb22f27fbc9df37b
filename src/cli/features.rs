//! `deepavo features`: the training set export (see `deepavo::dataset`).

use std::path::PathBuf;
use std::time::Instant;

use deepavo::dataset::export_sequence;
use deepavo::flow::FlowConfig;
use deepavo::io::npy::{write_npy_f32, write_npy_f64};
use deepavo::io::sequence::{check_frame_headers, open_sequence};
use deepavo::{Error, Result};

use super::pose::{engine_for, Backend};

#[derive(clap::Args)]
pub struct FeaturesArgs {
    /// KITTI-layout sequence folders (`.../sequences/XX`).
    #[arg(required = true)]
    pub seq_dirs: Vec<PathBuf>,
    /// Output folder: XX.quadrants.npy (f32 [pairs, gap]), XX.targets.npy (f64 [pairs, 2]
    /// = delta_p m, delta_phi rad) and XX.json per sequence.
    #[arg(long)]
    pub out: PathBuf,
    /// Model input size WxH (frames are resized to it), as everywhere else.
    #[arg(long, default_value = "614x186")]
    pub size: String,
    /// Flow configuration (the `to_spec` line); stored in the export and, by the trainer,
    /// in the model, so inference uses the same flow [default: the default flow,
    /// `dis` with its default parameters].
    #[arg(long)]
    pub flow: Option<String>,
    /// Flow backend: the CPU backend is faster than llvmpipe on machines without a GPU.
    #[arg(long, value_enum, default_value_t = Backend::Cpu)]
    pub backend: Backend,
    /// Use every N-th frame (frame subsampling, the paper's HighSpeed+ augmentation); the
    /// export is named XX_sN.
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
}

pub fn run(args: FeaturesArgs) -> Result<()> {
    let (width, height) = deepavo::layers::parse_size(&args.size)?;
    if height > width {
        eprintln!("note: --size {}: {width} px wide and {height} px high, a portrait input (sizes are WxH)", args.size);
    }
    let flow = match &args.flow {
        Some(spec) => FlowConfig::from_spec(spec)?,
        None => FlowConfig::default(),
    };
    if args.out.exists() && !args.out.is_dir() {
        return Err(Error::file(&args.out, "--out is not a folder: the export writes several files into a folder"));
    }
    std::fs::create_dir_all(&args.out).map_err(|e| Error::io(&args.out, e))?;
    let engine = engine_for(args.backend)?;
    for dir in &args.seq_dirs {
        let seq = open_sequence(dir)?;
        check_frame_headers(&seq.frames)?;
        // The camera the network will learn: the sequence's, scaled as the frames are resized.
        let camera = match (seq.calibration()?, seq.frames.first()) {
            (Some(c), Some(first)) => {
                let (w, h) = deepavo::io::image::header_size(first)?;
                let k = c.camera((w as usize, h as usize))?.scaled_to(width, height);
                Some(format!("{},{},{},{}", k.fx, k.fy, k.cx, k.cy))
            }
            _ => None,
        };
        let start = Instant::now();
        let f = export_sequence(&seq, height, width, &flow, engine.as_ref(), args.stride, |done, total| {
            eprint!("\r{}: {done}/{total} frames", seq.name);
        })?;
        eprintln!();
        let name = if args.stride == 1 { seq.name.clone() } else { format!("{}_s{}", seq.name, args.stride) };
        let stem = args.out.join(&name);
        write_npy_f32(&stem.with_extension("quadrants.npy"), &[f.pairs, f.gap_len], &f.quadrants)?;
        if let Some(t) = &f.targets {
            write_npy_f64(&stem.with_extension("targets.npy"), &[f.pairs, 2], t)?;
        }
        let meta = serde_json::json!({
            "sequence": seq.dir.display().to_string(),
            "stride": args.stride,
            "pairs": f.pairs,
            "input_height": height,
            "input_width": width,
            "gap_len": f.gap_len,
            "flow": flow.to_spec(),
            "has_targets": f.targets.is_some(),
            "camera": camera,
        });
        let text = serde_json::to_string_pretty(&meta).map_err(|e| Error::Invalid(e.to_string()))?;
        deepavo::io::write_atomically(&stem.with_extension("json"), text.as_bytes())?;
        outln!("{}: {} pairs in {:.1} s -> {}", seq.name, f.pairs, start.elapsed().as_secs_f64(), stem.display())?;
    }
    Ok(())
}
