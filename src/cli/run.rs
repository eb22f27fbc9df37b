//! `deepavo run SEQ_DIR`: images -> flow -> pose network -> trajectory, frame by frame.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use deepavo::camera::Calibration;
use deepavo::eval::align::Align;
use deepavo::eval::evaluate_sequence;
use deepavo::eval::plot::write_path_plot;
use deepavo::io::bag::{is_bag, BagFrames};
use deepavo::io::image::load_rgb8;
use deepavo::io::image::Rgb8;
use deepavo::io::kitti::{read_poses, Pose, PoseWriter};
use deepavo::io::sequence::Sequence;
use deepavo::io::sequence::{check_frame_headers, open_sequence};
use deepavo::io::tum::{read_times, TrajectoryFormat};
use deepavo::io::video::VideoFrames;
use deepavo::model::pwc::{PwcGpu, PwcWeights};
use deepavo::pipeline::{flow_config_for, load_weights, CpuOdometer, CpuPwcOdometer, GpuOdometer, Odometer, Tracker};
use deepavo::{Error, Result};

use super::pose::{engine_for, Backend};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FlowChoice {
    /// The weight-free flow the pose model was trained with (its `flow` metadata): dense
    /// inverse search for the shipped model (default).
    #[value(alias = "classical")]
    Model,
    /// PWC-Net (needs --flow-weights; on the CPU backend it takes seconds per frame).
    Pwc,
}

#[derive(clap::Args)]
pub struct RunArgs {
    /// A KITTI-layout sequence folder (`sequences/XX` with image_2/ or image_0/), a video
    /// file (any container and codec the system ffmpeg reads; its frame times are kept), or
    /// a ROS 2 bag in MCAP (the .mcap file, or the bag folder with its metadata.yaml; the
    /// frames of an Image or CompressedImage topic, their header stamps the times).
    pub seq_dir: PathBuf,
    /// The image topic of a bag [default: its one image topic].
    #[arg(long)]
    pub topic: Option<String>,
    /// The frames' camera, `fx,fy,cx,cy` or `fx,fy,cx,cy,k1,k2,p1,p2[,k3]` in pixels of the
    /// frames (OpenCV's radial-tangential distortion): each frame is resampled into the
    /// camera the model was trained for; `none` takes the frames to be from the model's
    /// camera (only resized). [default: the sequence's calib.txt (P2 for image_2/, P0 for
    /// image_0/) or the bag's CameraInfo; with neither, as `none`]
    #[arg(long, value_name = "FX,FY,CX,CY[,K1,K2,P1,P2[,K3]]|none")]
    pub camera: Option<String>,
    /// Pose-network weights [default: the shipped model weights/deepavo-synth.safetensors,
    /// built into the binary].
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Flow front end.
    #[arg(long, value_enum, default_value_t = FlowChoice::Model)]
    pub flow: FlowChoice,
    /// PWC-Net weights for --flow pwc (weights_format/pwcnet.md).
    #[arg(long)]
    pub flow_weights: Option<PathBuf>,
    /// Where to write the KITTI poses [default: ./XX.txt]. They go to OUT.partial frame by
    /// frame and become OUT when the run succeeds; a failed or interrupted run (Ctrl-C and
    /// SIGTERM stop it between frames, exit code 130) leaves OUT untouched. A device or
    /// /dev/stdout gets the lines as they come.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Trajectory format of --out: kitti (12 numbers a line), tum (`timestamp tx ty tz qx
    /// qy qz qw`) or mcap (ROS 2 PoseStamped per frame and a Path, for Foxglove); the times
    /// come from the sequence's times.txt, else 10 Hz [default: by the extension, .tum or
    /// .mcap, else kitti].
    #[arg(long, value_enum)]
    pub format: Option<TrajectoryFormat>,
    /// Write the x-z trajectory plot (PNG), with the ground truth when known.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Ground-truth poses [default: poses/XX.txt beside sequences/, if present].
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Process at most this many frames.
    #[arg(long)]
    pub max_frames: Option<usize>,
    #[arg(long, value_enum, default_value_t = Backend::Auto)]
    pub backend: Backend,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// What a run produced, for `demo`.
pub struct RunSummary {
    pub poses_path: PathBuf,
    pub frames: usize,
    pub latencies_ms: Vec<f64>,
    pub backend: String,
    pub t_rel_percent: Option<f64>,
    pub r_rel_deg_per_100m: Option<f64>,
}

pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (p / 100.0 * (sorted.len() - 1) as f64).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

/// Says what the network sees of the frames' camera, after the first frame (which applied
/// the calibration).
fn describe_camera(tracker: &Tracker, calibration: Option<&Calibration>, size: (usize, usize)) {
    let model = tracker.model_camera();
    match (calibration, tracker.camera_map()) {
        (Some(calibration), Some(map)) => eprintln!(
            "note: camera {} from {}, resampled into the model's camera ({}); {:.0} % of the model's view is in the frames",
            map.source.describe(),
            calibration.source,
            model.describe(),
            100.0 * map.coverage()
        ),
        (Some(calibration), None) => eprintln!(
            "note: camera from {}: the model's own view at {}x{}, resized to {}x{} ({})",
            calibration.source,
            size.0,
            size.1,
            model.width,
            model.height,
            model.describe()
        ),
        (None, _) => eprintln!(
            "note: no camera calibration (--camera, calib.txt or CameraInfo): the {}x{} frames are resized to {}x{} \
             and taken to be from the model's camera ({})",
            size.0,
            size.1,
            model.width,
            model.height,
            model.describe()
        ),
    }
}

/// The frame rate assumed when a sequence has no times.txt (KITTI's).
const DEFAULT_FRAME_RATE_HZ: f64 = 10.0;

/// What `run` reads: a KITTI-layout sequence folder, or a video file (any container and
/// codec ffmpeg reads).
enum Input {
    /// The frames and each one's time (seconds): from `times.txt` when `timed`, else frame
    /// numbers at 10 Hz.
    Sequence {
        seq: Sequence,
        frames: Vec<PathBuf>,
        times: Vec<f64>,
        timed: bool,
    },
    Video {
        path: PathBuf,
        video: Box<VideoFrames>,
        frames: usize,
    },
    Bag {
        path: PathBuf,
        bag: Box<BagFrames>,
        frames: usize,
    },
}

impl Input {
    /// Opens `path`; a sequence's frame times come from its `times.txt` (KITTI's layout),
    /// else frame numbers at 10 Hz. A video's frames carry their own.
    fn open(path: &std::path::Path, max_frames: Option<usize>, topic: Option<&str>) -> Result<Self> {
        let limit = max_frames.unwrap_or(usize::MAX);
        if is_bag(path) {
            let bag = BagFrames::open(path, topic)?;
            let frames = bag.info().frames.min(limit);
            return Ok(Input::Bag { path: path.to_path_buf(), bag: Box::new(bag), frames });
        }
        if let Some(t) = topic {
            return Err(Error::Invalid(format!("--topic {t} is for a ROS 2 bag; {} is not one", path.display())));
        }
        if path.is_file() {
            let video = VideoFrames::open(path)?;
            let frames = video.info().frames.min(limit);
            return Ok(Input::Video { path: path.to_path_buf(), video: Box::new(video), frames });
        }
        let seq = open_sequence(path)?;
        let frames: Vec<PathBuf> = seq.frames.iter().take(limit).cloned().collect();
        // Every frame's header before the work: a bad frame is named now, not after the others.
        if frames.len() >= 2 {
            check_frame_headers(&frames)?;
        }
        let times_path = seq.dir.join("times.txt");
        let timed = times_path.exists();
        let times = if timed {
            read_times(&times_path, frames.len())?
        } else {
            (0..frames.len()).map(|i| i as f64 / DEFAULT_FRAME_RATE_HZ).collect()
        };
        Ok(Input::Sequence { seq, frames, times, timed })
    }

    /// The frames' calibration: `--camera` (or none with `--camera none`), else a
    /// sequence's calib.txt or a bag's CameraInfo.
    fn calibration(&self, flag: Option<&str>) -> Result<Option<Calibration>> {
        match flag {
            Some("none") => return Ok(None),
            Some(text) => return Calibration::parse(text, "--camera").map(Some),
            None => {}
        }
        match self {
            Input::Sequence { seq, .. } => seq.calibration(),
            Input::Video { .. } => Ok(None),
            Input::Bag { bag, .. } => match &bag.info().camera {
                Some(info) => info.calibration(),
                None => Ok(None),
            },
        }
    }

    /// Frames to run (a video's packet count, which its decoding may fall short of).
    fn frames(&self) -> usize {
        match self {
            Input::Sequence { frames, .. } => frames.len(),
            Input::Video { frames, .. } | Input::Bag { frames, .. } => *frames,
        }
    }

    /// The name of the default output, `NAME.txt`.
    fn name(&self) -> String {
        match self {
            Input::Sequence { seq, .. } => seq.name.clone(),
            Input::Video { path, .. } | Input::Bag { path, .. } => {
                path.file_stem().map_or_else(|| "recording".to_string(), |s| s.to_string_lossy().into_owned())
            }
        }
    }

    fn describe(&self) -> String {
        match self {
            Input::Sequence { seq, .. } => seq.image_dir.display().to_string(),
            Input::Video { path, video, .. } => {
                let info = video.info();
                format!("{} ({}x{} video)", path.display(), info.width, info.height)
            }
            Input::Bag { path, bag, .. } => format!("{} (topic {})", path.display(), bag.info().topic),
        }
    }

    fn ground_truth(&self) -> Option<PathBuf> {
        match self {
            Input::Sequence { seq, .. } => seq.ground_truth.clone(),
            Input::Video { .. } | Input::Bag { .. } => None,
        }
    }

    /// The files read, for the collision check against the outputs.
    fn paths(&self) -> Vec<(&'static str, &std::path::Path)> {
        match self {
            Input::Sequence { frames, .. } => frames.iter().map(|f| ("a frame", f.as_path())).collect(),
            Input::Video { path, .. } => vec![("the video", path.as_path())],
            Input::Bag { bag, .. } => bag.info().files.iter().map(|f| ("the bag", f.as_path())).collect(),
        }
    }

    /// Frame `i` and its time; None when a video ends early.
    fn next_frame(&mut self, i: usize) -> Result<Option<(Rgb8, f64)>> {
        match self {
            Input::Sequence { frames, times, .. } => Ok(Some((load_rgb8(&frames[i])?, times[i]))),
            Input::Video { video, .. } => video.next_frame().transpose(),
            Input::Bag { bag, .. } => bag.next_frame().transpose(),
        }
    }
}

pub fn run(args: RunArgs) -> Result<()> {
    run_sequence(&args).map(|_| ())
}

pub fn run_sequence(args: &RunArgs) -> Result<RunSummary> {
    let mut input = Input::open(&args.seq_dir, args.max_frames, args.topic.as_deref())?;
    let calibration = input.calibration(args.camera.as_deref())?;
    let weights = load_weights(args.weights.as_deref())?;
    let flow_config = flow_config_for(&weights)?;
    let (h, w) = (weights.config.input_height, weights.config.input_width);
    let engine = engine_for(args.backend)?;
    let pwc_weights = || -> Result<PwcWeights> {
        let path = args
            .flow_weights
            .as_ref()
            .ok_or_else(|| Error::Invalid("--flow pwc needs --flow-weights PWC.safetensors".into()))?;
        PwcWeights::load(path)
    };
    let odometer: Box<dyn Odometer> = match (engine.map(Arc::new), args.flow) {
        (Some(e), FlowChoice::Model) => Box::new(GpuOdometer::weight_free(e, &flow_config, &weights)?),
        (Some(e), FlowChoice::Pwc) => {
            let net = PwcGpu::new(&e, &pwc_weights()?, h, w)?;
            Box::new(GpuOdometer::new(e, Box::new(net), "pwc", &weights)?)
        }
        (None, FlowChoice::Model) => Box::new(CpuOdometer::new(&flow_config, &weights)?),
        (None, FlowChoice::Pwc) => Box::new(CpuPwcOdometer::new(pwc_weights()?, &weights)?),
    };
    let count = input.frames();
    if count < 2 {
        return Err(Error::Invalid(format!(
            "{}: {count} frame(s){}; a trajectory needs at least 2",
            input.describe(),
            if args.max_frames.is_some() { " with --max-frames" } else { "" }
        )));
    }
    let out_path = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("{}.txt", input.name())));
    if let Some(parent) = out_path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    // The ground truth is read before the work, so a bad file costs nothing.
    let gt_path = args.gt.clone().or(input.ground_truth());
    let gt = match &gt_path {
        Some(p) => {
            let mut gt = read_poses(p)?;
            if gt.len() < count {
                return Err(Error::file(p, format!("{} poses for {count} frames", gt.len())));
            }
            gt.truncate(count);
            Some(gt)
        }
        None => None,
    };
    if let Some(plot) = &args.plot {
        deepavo::io::destination(plot)?;
    }
    let partial = PoseWriter::partial_path(&out_path);
    let mut outputs: Vec<(&str, &std::path::Path)> = vec![("--out", &out_path), ("--out's .partial file", &partial)];
    outputs.extend(args.plot.as_deref().map(|p| ("--plot", p)));
    let mut inputs = input.paths();
    inputs.extend(gt_path.as_deref().map(|p| ("the ground truth", p)));
    inputs.extend(args.weights.as_deref().map(|p| ("--weights", p)));
    inputs.extend(args.flow_weights.as_deref().map(|p| ("--flow-weights", p)));
    deepavo::io::refuse_collisions(&outputs, &inputs)?;
    let format = args.format.unwrap_or_else(|| TrajectoryFormat::for_output(&out_path));
    if let Input::Sequence { seq, timed: false, .. } = &input {
        if format != TrajectoryFormat::Kitti {
            eprintln!(
                "note: {} has no times.txt; the times are frame numbers at {DEFAULT_FRAME_RATE_HZ} Hz",
                seq.dir.display()
            );
        }
    }
    let mut writer = PoseWriter::create(&out_path, format)?;
    super::keep_stdout_for_data([out_path.as_path()]);
    let mut tracker = Tracker::new(odometer, &weights);
    if let Some(calibration) = &calibration {
        tracker.set_calibration(calibration.clone())?;
    }
    let mut poses: Vec<Pose> = Vec::with_capacity(count);
    let mut latencies_ms = Vec::with_capacity(count);
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let bar = indicatif::ProgressBar::new(count as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames  {per_sec}  ETA {eta}  {msg}")
                .expect("valid template"),
        );
        bar
    };
    eprintln!(
        "deepavo run: {} frames of {} on {}, model {}x{} ({})",
        count,
        input.describe(),
        tracker.describe(),
        w,
        h,
        weights.config.attention.name()
    );
    // Ctrl-C or SIGTERM stops the run between frames, so it can say where its poses are.
    let interrupted = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = interrupted.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, std::sync::atomic::Ordering::Relaxed));
    let mut frame_loop = || -> Result<()> {
        for i in 0..count {
            if interrupted.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(Error::Invalid("interrupted".into()));
            }
            let Some((img, time)) = input.next_frame(i)? else { break };
            let start = Instant::now();
            if tracker.push_rgb(&img)?.is_some() {
                latencies_ms.push(start.elapsed().as_secs_f64() * 1e3);
            }
            if i == 0 {
                bar.suspend(|| describe_camera(&tracker, calibration.as_ref(), (img.width, img.height)));
            }
            let pose = tracker.pose();
            writer.push(time, &pose)?;
            poses.push(pose);
            bar.inc(1);
        }
        Ok(())
    };
    if let Err(e) = frame_loop() {
        bar.abandon();
        if writer.is_stream() {
            eprintln!(
                "note: the run stopped after {} of {} frames; their poses went to {}",
                poses.len(),
                count,
                out_path.display()
            );
        } else {
            eprintln!(
                "note: the run stopped after {} of {} frames; their poses are in {} ({} was not touched)",
                poses.len(),
                count,
                writer.lines_path().display(),
                out_path.display()
            );
        }
        if interrupted.load(std::sync::atomic::Ordering::Relaxed) {
            // 128 + SIGINT, as a shell reports a command stopped by Ctrl-C.
            eprintln!("error: {e}");
            std::process::exit(130);
        }
        return Err(e);
    }
    let out_path = writer.finish()?;
    bar.finish_and_clear();
    let mut sorted = latencies_ms.clone();
    sorted.sort_by(f64::total_cmp);
    outln!("poses: {} ({} frames)", out_path.display(), poses.len())?;
    outln!(
        "per-frame latency (resize + flow + pose, ms): p50 {:.2}  p95 {:.2}  p99 {:.2}  on {}",
        percentile(&sorted, 50.0),
        percentile(&sorted, 95.0),
        percentile(&sorted, 99.0),
        tracker.describe()
    )?;
    let mut summary = RunSummary {
        poses_path: out_path,
        frames: poses.len(),
        latencies_ms,
        backend: tracker.describe(),
        t_rel_percent: None,
        r_rel_deg_per_100m: None,
    };
    if let Some(gt) = &gt {
        if poses.len() < gt.len() {
            return Err(Error::Invalid(format!(
                "{}: {} frames decoded of the {} the ground truth was read for",
                input.describe(),
                poses.len(),
                gt.len()
            )));
        }
        let report = evaluate_sequence(&input.name(), gt, &poses, Align::None)?;
        let gt_shown = gt_path.as_ref().expect("gt path").display();
        if report.kitti.segments == 0 {
            let length: f64 = gt
                .windows(2)
                .map(|w| {
                    let (a, b) = (w[0].translation(), w[1].translation());
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
                })
                .sum();
            outln!(
                "KITTI metric vs {gt_shown}: n/a: the path is {length:.1} m, shorter than the 100 m KITTI segment; \
                 ATE (no alignment) rmse {:.3} m",
                report.ate.error_m.rmse
            )?;
        } else {
            summary.t_rel_percent = Some(report.kitti.t_rel_percent);
            summary.r_rel_deg_per_100m = Some(report.kitti.r_rel_deg_per_100m);
            outln!(
                "KITTI metric vs {gt_shown}: t_rel {:.3} %  r_rel {:.3} deg/100 m  ({} segments)",
                report.kitti.t_rel_percent,
                report.kitti.r_rel_deg_per_100m,
                report.kitti.segments
            )?;
        }
    }
    if let Some(plot) = &args.plot {
        let gt_slice: &[Pose] = gt.as_deref().unwrap_or(&[]);
        write_path_plot(plot, &input.name(), gt_slice, &[("deepavo", &poses)])?;
        outln!("trajectory plot: {}", plot.display())?;
    }
    Ok(summary)
}
