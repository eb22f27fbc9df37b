//! `deepavo synth`: render synthetic KITTI-layout sequences with exact ground truth.

use std::path::PathBuf;
use std::time::Instant;

use deepavo::synth::{self, SynthConfig};

#[derive(clap::Args)]
pub struct SynthArgs {
    /// Output directory; created if absent (its parent must exist), must be empty unless --force.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of sequences (named 00, 01, ...).
    #[arg(long, default_value_t = 1)]
    pub sequences: usize,
    /// Name of the first sequence: with --first-id 12 they are 12, 13, ... Names only: the
    /// worlds come from --seed and the position in this run, so new worlds need another --seed.
    #[arg(long, default_value_t = 0)]
    pub first_id: usize,
    /// Frames per sequence (10 Hz).
    #[arg(long, default_value_t = 100)]
    pub frames: usize,
    /// Seed: the same arguments give byte-identical output.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image width (even); the KITTI 04-10 intrinsics are scaled to it unless --camera.
    #[arg(long, default_value_t = synth::DEFAULT_WIDTH)]
    pub width: usize,
    /// Image height (even).
    #[arg(long, default_value_t = synth::DEFAULT_HEIGHT)]
    pub height: usize,
    /// Also write the ground-truth flow from each frame to the next (flow/XX/NNNNNN.flo,
    /// 3.6 MB a frame at 1226x370).
    #[arg(long)]
    pub gt_flow: bool,
    /// Write into a non-empty output directory, replacing the sequences of the same number.
    #[arg(long)]
    pub force: bool,
    /// Standard deviation of the per-frame log exposure gain (0 = constant exposure).
    #[arg(long, default_value_t = synth::DEFAULT_EXPOSURE_JITTER, allow_negative_numbers = true)]
    pub exposure_jitter: f64,
    /// Standard deviation of the sensor noise in grey levels (0 = none).
    #[arg(long, default_value_t = synth::DEFAULT_NOISE, allow_negative_numbers = true)]
    pub noise: f64,
    /// The camera's intrinsics in pixels of the frames, `fx,fy,cx,cy` (pinhole; calib.txt
    /// records them) [default: KITTI's, scaled to --width x --height].
    #[arg(long, value_name = "FX,FY,CX,CY")]
    pub camera: Option<String>,
    /// Height of the camera above the road (m).
    #[arg(long, default_value_t = synth::CAMERA_HEIGHT)]
    pub camera_height: f64,
    /// Downward tilt of the camera (degrees; negative looks up).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub camera_pitch: f64,
}

/// `fx,fy,cx,cy` (a distortion-free camera: the renderer is a pinhole).
fn parse_intrinsics(text: &str) -> deepavo::Result<[f64; 4]> {
    let c = deepavo::camera::Calibration::parse(text, "synth: --camera")?;
    if !c.distortion.is_none() {
        return Err(deepavo::Error::Invalid(format!(
            "synth: --camera {text}: the renderer is a pinhole camera; give fx,fy,cx,cy only"
        )));
    }
    Ok(c.intrinsics)
}

pub fn run(args: SynthArgs) -> deepavo::Result<()> {
    let config = SynthConfig {
        sequences: args.sequences,
        first_id: args.first_id,
        frames: args.frames,
        seed: args.seed,
        width: args.width,
        height: args.height,
        gt_flow: args.gt_flow,
        force: args.force,
        exposure_jitter: args.exposure_jitter,
        noise: args.noise,
        intrinsics: args.camera.as_deref().map(parse_intrinsics).transpose()?,
        camera_height: args.camera_height,
        camera_pitch_deg: args.camera_pitch,
    };
    config.validate()?;
    let start = Instant::now();
    let summary = synth::generate_with_progress(&config, &args.out, |p| {
        eprint!("\rsequence {}/{}: frame {}/{}   ", p.sequence + 1, p.sequences, p.frames_done, p.frames);
        if p.frames_done == p.frames {
            eprintln!();
        }
    })?;
    let secs = start.elapsed().as_secs_f64();
    for s in &summary.sequences {
        outln!(
            "{}: {} frames, {:.0} m, speed {:.1}..{:.1} m/s (mean {:.1}), max yaw rate {:.2} rad/s, {} stops",
            s.id,
            s.frames,
            s.path_length_m,
            s.speed_min_mps,
            s.speed_max_mps,
            s.speed_mean_mps,
            s.max_yaw_rate_rad_s,
            s.stops
        )?;
    }
    outln!(
        "wrote {} frames{} to {} in {:.1} s: {:.1} frames/s",
        summary.frames,
        if config.gt_flow { format!(" and {} flow files", summary.flow_files) } else { String::new() },
        args.out.display(),
        secs,
        summary.frames as f64 / secs
    )?;
    Ok(())
}
