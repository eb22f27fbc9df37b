//! Synthetic KITTI-like driving sequences with exact ground truth (`deepavo synth`).
//!
//! KITTI cannot be downloaded everywhere, and without a dataset the pipeline still has to be
//! seen working and measured against ground truth. This module renders deterministic driving
//! sequences in the KITTI odometry layout: a ray caster over a procedural world (terrain,
//! road network, buildings, parked cars, poles, trees, sky), a vehicle moving at 10 Hz with
//! accelerations, stops and real turn rates, and the ground-truth poses and optical flow that
//! follow exactly from the geometry.
//!
//! Output of [`generate`] under the output directory:
//! - `sequences/XX/image_2/NNNNNN.png` (8-bit RGB), `image_0/NNNNNN.png` (8-bit grey, same
//!   viewpoint), `calib.txt` (P0..P3, Tr), `times.txt` (10 Hz);
//! - `poses/XX.txt`: left camera poses, KITTI convention (camera-to-frame-0, x right, y down,
//!   z forward, first pose the identity);
//! - with `gt_flow`: `flow/XX/NNNNNN.flo`, the flow from frame N to N+1 (unknown where the
//!   point leaves the image or is occluded);
//! - `meta.json`: seed, generator version, speeds and world parameters per sequence.
//!
//! Same configuration, byte-identical files: all randomness comes from our own seeded
//! generators and every pixel is a pure function of the frame, whatever the thread count.

// The modules form no import circle; their dependency order (rng, texture, terrain, road,
// params, motion, scene, place, world, trace, shade, render) is checked by a test below.
mod motion;
mod params;
mod place;
mod render;
mod rng;
mod road;
mod scene;
mod shade;
mod terrain;
mod texture;
mod trace;
mod world;

use std::path::{Path, PathBuf};

use glam::DVec3;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ExtendedColorType, ImageEncoder};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::io::flo::{write_flo, FlowField, UNKNOWN_VALUE};
use crate::io::kitti::{write_poses, Pose};
use crate::io::write_atomically;
use motion::{Cam, Motion, Route, Vibration};
pub use params::WorldParams;
use rng::{mix, Rng};
use world::World;

/// Bumped whenever the same arguments would give different output.
pub const GENERATOR_VERSION: &str = "2";
pub const DEFAULT_WIDTH: usize = 1226;
pub const DEFAULT_HEIGHT: usize = 370;
/// KITTI odometry sequences 04-10 (1226x370).
pub const KITTI_FOCAL: f64 = 707.0912;
pub const KITTI_CX: f64 = 601.8873;
pub const KITTI_CY: f64 = 183.1104;
/// KITTI's stereo baseline, used only for the P1/P3 lines of calib.txt (no right images).
pub const KITTI_BASELINE: f64 = 0.537_150_6;
pub const CAMERA_HEIGHT: f64 = motion::CAMERA_HEIGHT;
pub const FRAME_RATE_HZ: f64 = 1.0 / motion::FRAME_DT;
pub const MAX_SPEED: f64 = motion::MAX_SPEED;
pub const DEFAULT_EXPOSURE_JITTER: f64 = 0.04;
pub const DEFAULT_NOISE: f64 = 1.5;
pub const MAX_SEQUENCES: usize = 100;
/// 2.8 hours at 10 Hz; the world is built for the whole route up front.
pub const MAX_FRAMES: usize = 100_000;
pub const MIN_WIDTH: usize = 64;
pub const MIN_HEIGHT: usize = 32;
pub const MAX_WIDTH: usize = 8192;
pub const MAX_HEIGHT: usize = 4096;

const STREAM_SEQUENCE: u64 = 0x5E9;
const STREAM_EXPOSURE: u64 = 0xE7905;
const STREAM_NOISE: u64 = 0x4015E;

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    pub sequences: usize,
    /// Name of the first sequence (the rest count up from it). Names only: the worlds come
    /// from the seed and the position in this run, so new worlds need another seed (the same
    /// seed with `first_id` 12 renders the worlds of 00, 01, ... again, named 12, 13, ...).
    pub first_id: usize,
    pub frames: usize,
    pub seed: u64,
    pub width: usize,
    pub height: usize,
    /// Also write the ground-truth flow of every frame to the next.
    pub gt_flow: bool,
    /// Write into a non-empty output directory (replacing the sequences of the same number).
    pub force: bool,
    /// Standard deviation of the per-frame log exposure gain (0 = constant exposure); the
    /// gain is an AR(1) process with correlation 0.7 between consecutive frames.
    pub exposure_jitter: f64,
    /// Standard deviation of the additive sensor noise in 8-bit levels (0 = none).
    pub noise: f64,
    /// The camera's intrinsics (fx, fy, cx, cy) in pixels of the rendered frames; None:
    /// KITTI's, scaled to the frame size (`Intrinsics::kitti`).
    pub intrinsics: Option<[f64; 4]>,
    /// Height of the camera above the road (m).
    pub camera_height: f64,
    /// Downward tilt of the camera from the vehicle's forward axis (degrees).
    pub camera_pitch_deg: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            sequences: 1,
            first_id: 0,
            frames: 100,
            seed: 0,
            width: DEFAULT_WIDTH,
            height: DEFAULT_HEIGHT,
            gt_flow: false,
            force: false,
            exposure_jitter: DEFAULT_EXPOSURE_JITTER,
            noise: DEFAULT_NOISE,
            intrinsics: None,
            camera_height: CAMERA_HEIGHT,
            camera_pitch_deg: 0.0,
        }
    }
}

impl SynthConfig {
    /// Checks every argument; the messages name the command-line flag.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Invalid(format!("synth: {m}")));
        if self.sequences == 0 || self.sequences > MAX_SEQUENCES {
            return bad(format!("--sequences must be 1..={MAX_SEQUENCES} (two-digit names), got {}", self.sequences));
        }
        if self.first_id > MAX_SEQUENCES - self.sequences {
            return bad(format!(
                "--first-id {} with --sequences {} names sequences past {} (two-digit names)",
                self.first_id,
                self.sequences,
                MAX_SEQUENCES - 1
            ));
        }
        if self.frames == 0 || self.frames > MAX_FRAMES {
            return bad(format!("--frames must be 1..={MAX_FRAMES} (six-digit names), got {}", self.frames));
        }
        for (flag, v, lo, hi) in
            [("--width", self.width, MIN_WIDTH, MAX_WIDTH), ("--height", self.height, MIN_HEIGHT, MAX_HEIGHT)]
        {
            if v < lo || v > hi {
                return bad(format!("{flag} must be {lo}..={hi}, got {v}"));
            }
            if v % 2 == 1 {
                return bad(format!(
                    "{flag} must be even (images are split into quadrants and halved by flow pyramids), got {v}"
                ));
            }
        }
        if !(self.exposure_jitter.is_finite() && (0.0..=0.5).contains(&self.exposure_jitter)) {
            return bad(format!("--exposure-jitter must be in [0, 0.5], got {:?}", self.exposure_jitter));
        }
        if !(self.noise.is_finite() && (0.0..=64.0).contains(&self.noise)) {
            return bad(format!("--noise must be in [0, 64] grey levels, got {}", self.noise));
        }
        if let Some(k) = self.intrinsics {
            let [fx, fy, cx, cy] = k;
            if !k.iter().all(|v| v.is_finite()) || fx <= 0.0 || fy <= 0.0 {
                return bad(format!("--camera {fx},{fy},{cx},{cy}: expected finite numbers with fx, fy > 0"));
            }
            // The renderer's fan of rays stays below 170 degrees.
            let (across, down) = self.camera_intrinsics().fov_deg();
            if across > 170.0 || down > 170.0 {
                return bad(format!("--camera {fx},{fy},{cx},{cy}: a field of view over 170 degrees"));
            }
        }
        if !(self.camera_height.is_finite() && (0.3..=5.0).contains(&self.camera_height)) {
            return bad(format!("--camera-height must be in [0.3, 5] m, got {}", self.camera_height));
        }
        if !(self.camera_pitch_deg.is_finite() && (-30.0..=30.0).contains(&self.camera_pitch_deg)) {
            return bad(format!("--camera-pitch must be in [-30, 30] degrees, got {}", self.camera_pitch_deg));
        }
        Ok(())
    }

    /// The rendered camera's intrinsics.
    pub fn camera_intrinsics(&self) -> Intrinsics {
        match self.intrinsics {
            Some([fx, fy, cx, cy]) => Intrinsics { width: self.width, height: self.height, fx, fy, cx, cy },
            None => Intrinsics::kitti(self.width, self.height),
        }
    }
}

/// Pinhole intrinsics (pixels; pixel centres at integer coordinates).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Intrinsics {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// KITTI 04-10 intrinsics at 1226x370; at other sizes scaled as a resize with pixel-area
    /// alignment (PyTorch align_corners=False) maps them, so a W x H sequence is exactly the
    /// 1226x370 geometry resized.
    pub fn kitti(width: usize, height: usize) -> Self {
        let k = Intrinsics {
            width: DEFAULT_WIDTH,
            height: DEFAULT_HEIGHT,
            fx: KITTI_FOCAL,
            fy: KITTI_FOCAL,
            cx: KITTI_CX,
            cy: KITTI_CY,
        };
        k.scaled_to(width, height)
    }

    /// The same view at `width` x `height`: scaled as a resize with pixel-area alignment
    /// maps pixel coordinates (x' = (x + 0.5) s - 0.5).
    pub fn scaled_to(&self, width: usize, height: usize) -> Self {
        let (sx, sy) = (width as f64 / self.width as f64, height as f64 / self.height as f64);
        Intrinsics {
            width,
            height,
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx + 0.5) * sx - 0.5,
            cy: (self.cy + 0.5) * sy - 0.5,
        }
    }

    /// The (horizontal, vertical) field of view in degrees.
    pub fn fov_deg(&self) -> (f64, f64) {
        let fov = |n: usize, f: f64| 2.0 * (n as f64 / (2.0 * f)).atan().to_degrees();
        (fov(self.width, self.fx), fov(self.height, self.fy))
    }

    /// The 3x4 projection matrix K [I | (-fx b, 0, 0)] of a camera `baseline` metres to the right.
    pub fn projection(&self, baseline: f64) -> [f64; 12] {
        // `0.0 -` keeps a zero baseline +0 (KITTI files never print -0).
        [self.fx, 0.0, self.cx, 0.0 - self.fx * baseline, 0.0, self.fy, self.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    }
}

/// One rendered frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    /// Interleaved 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
    /// 8-bit grey of the same view (BT.601 weights, its own sensor noise).
    pub grey: Vec<u8>,
    /// z-depth in the camera frame (m) of the surface seen at each pixel centre; infinite
    /// for sky (and for anything beyond the 450 m haze limit).
    pub depth: Vec<f32>,
}

/// Statistics of one generated sequence (also written to `meta.json`).
#[derive(Debug, Clone, Serialize)]
pub struct SequenceSummary {
    pub id: String,
    pub frames: usize,
    pub path_length_m: f64,
    pub speed_min_mps: f64,
    pub speed_mean_mps: f64,
    pub speed_max_mps: f64,
    pub max_yaw_rate_rad_s: f64,
    pub stops: usize,
    pub turns_planned: usize,
    pub crossings_planned: usize,
    pub world: WorldParams,
}

/// What [`generate`] wrote.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    pub frames: usize,
    pub flow_files: usize,
    pub sequences: Vec<SequenceSummary>,
}

/// Progress of [`generate_with_progress`].
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub sequence: usize,
    pub sequences: usize,
    pub frames_done: usize,
    pub frames: usize,
}

/// One synthetic sequence: its world, trajectory and sensor settings. Rendering a frame or
/// its flow is independent of every other frame, so any subset can be produced in any order.
pub struct Sequence {
    index: usize,
    first_id: usize,
    seed: u64,
    world: World,
    route: Route,
    motion: Motion,
    cams: Vec<Cam>,
    gains: Vec<f64>,
    noise: f64,
    intrinsics: Intrinsics,
}

impl Sequence {
    /// Builds sequence `index` (0-based) of `config`: world, route and motion; renders nothing.
    pub fn new(config: &SynthConfig, index: usize) -> Result<Sequence> {
        config.validate()?;
        if index >= config.sequences {
            return Err(Error::Invalid(format!(
                "synth: sequence {index} requested of a configuration with {} sequences",
                config.sequences
            )));
        }
        let seed = mix(mix(config.seed, STREAM_SEQUENCE), index as u64);
        let params = WorldParams::random(seed);
        // Enough road for the fastest possible drive plus the visible distance ahead.
        let needed = config.frames as f64 * motion::FRAME_DT * MAX_SPEED + scene::FAR + 200.0;
        let route = Route::plan(seed, needed, &params);
        let world = World::build(seed, params, &route);
        let motion = motion::simulate(seed, &route, config.frames);
        let vib = Vibration::new(seed);
        let mount = motion::Mount { height: config.camera_height, pitch: config.camera_pitch_deg.to_radians() };
        let cams = (0..config.frames)
            .map(|i| {
                let t = i as f64 * motion::FRAME_DT;
                motion::camera_pose(&route, &world.terrain, &vib, &mount, motion.s[i], t, motion.v[i])
            })
            .collect();
        let mut r = Rng::derive(seed, STREAM_EXPOSURE, 0);
        let rho: f64 = 0.7;
        let mut a = r.normal();
        let gains = (0..config.frames)
            .map(|_| {
                let g = (config.exposure_jitter * a).exp();
                a = rho * a + (1.0 - rho * rho).sqrt() * r.normal();
                g
            })
            .collect();
        Ok(Sequence {
            index,
            first_id: config.first_id,
            seed,
            world,
            route,
            motion,
            cams,
            gains,
            noise: config.noise,
            intrinsics: config.camera_intrinsics(),
        })
    }

    /// The KITTI sequence name: "00", "01", ... counted from the configuration's `first_id`.
    pub fn id(&self) -> String {
        format!("{:02}", self.first_id + self.index)
    }

    pub fn frames(&self) -> usize {
        self.cams.len()
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.intrinsics
    }

    pub fn world_params(&self) -> &WorldParams {
        &self.world.params
    }

    /// Vehicle speed at each frame (m/s).
    pub fn speeds(&self) -> &[f64] {
        &self.motion.v
    }

    /// Exposure gain of each frame (1 = nominal).
    pub fn exposure_gains(&self) -> &[f64] {
        &self.gains
    }

    /// KITTI poses: the left camera of frame i in the camera frame of frame 0.
    pub fn poses(&self) -> Vec<Pose> {
        let c0 = self.cams[0];
        let r0t = c0.r.transpose();
        self.cams
            .iter()
            .enumerate()
            .map(|(i, c)| {
                if i == 0 {
                    return Pose::IDENTITY;
                }
                let r = r0t * c.r;
                let t = r0t * (c.c - c0.c);
                Pose([
                    r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x, r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y, r.x_axis.z,
                    r.y_axis.z, r.z_axis.z, t.z,
                ])
            })
            .collect()
    }

    fn check_frame(&self, i: usize, what: &str) -> Result<()> {
        if i >= self.frames() {
            return Err(Error::Invalid(format!(
                "synth: {what} of frame {i} requested, sequence {} has {} frames",
                self.id(),
                self.frames()
            )));
        }
        Ok(())
    }

    fn render_raw(&self, i: usize) -> render::Raw {
        let finish = render::Finish {
            gain: self.gains[i],
            noise: self.noise,
            seed: mix(mix(self.seed, STREAM_NOISE), i as u64),
        };
        render::render(&self.world, &self.cams[i], &self.intrinsics, &finish)
    }

    /// Renders frame i (multi-threaded over rows).
    pub fn render_frame(&self, i: usize) -> Result<Frame> {
        self.check_frame(i, "rendering")?;
        let raw = self.render_raw(i);
        Ok(Frame {
            width: self.intrinsics.width,
            height: self.intrinsics.height,
            rgb: raw.rgb,
            grey: raw.grey,
            depth: raw.depth.iter().map(|&d| d as f32).collect(),
        })
    }

    /// Ground-truth flow from frame i to frame i+1. Computes frame i's depth itself; it
    /// does not shade.
    pub fn ground_truth_flow(&self, i: usize) -> Result<FlowField> {
        self.check_frame(i + 1, "flow to the next")?;
        Ok(self.flow_with_depth(i, &self.depth(i)))
    }

    fn depth(&self, i: usize) -> Vec<f64> {
        let k = &self.intrinsics;
        let cam = &self.cams[i];
        let scene = trace::Scene::new(&self.world, cam, k);
        (0..k.height)
            .into_par_iter()
            .flat_map_iter(|y| {
                let scene = &scene;
                (0..k.width).map(move |x| scene.cast(cam.c, trace::ray_dir(cam, k, x as f64, y as f64)).t)
            })
            .collect()
    }

    fn flow_with_depth(&self, i: usize, depth: &[f64]) -> FlowField {
        render::flow(&self.world, &self.intrinsics, &self.cams[i], depth, &self.cams[i + 1])
    }

    /// Speed, yaw-rate and path statistics.
    pub fn summary(&self) -> SequenceSummary {
        let v = &self.motion.v;
        let path: f64 = self.cams.windows(2).map(|w| (w[1].c - w[0].c).length()).sum();
        let heading = |c: &Cam| {
            let f: DVec3 = c.r.z_axis;
            f.x.atan2(f.z)
        };
        let yaw_rate = self
            .cams
            .windows(2)
            .map(|w| {
                let d = heading(&w[1]) - heading(&w[0]);
                (d - std::f64::consts::TAU * ((d + std::f64::consts::PI) / std::f64::consts::TAU).floor()).abs()
                    * FRAME_RATE_HZ
            })
            .fold(0.0, f64::max);
        SequenceSummary {
            id: self.id(),
            frames: self.frames(),
            path_length_m: path,
            speed_min_mps: v.iter().copied().fold(f64::INFINITY, f64::min),
            speed_mean_mps: v.iter().sum::<f64>() / v.len() as f64,
            speed_max_mps: v.iter().copied().fold(0.0, f64::max),
            max_yaw_rate_rad_s: yaw_rate,
            stops: self.motion.stops,
            turns_planned: self.route.turns,
            crossings_planned: self.route.crossings,
            world: self.world.params.clone(),
        }
    }
}

/// Generates the dataset described by `config` under `out`.
pub fn generate(config: &SynthConfig, out: &Path) -> Result<SynthSummary> {
    generate_with_progress(config, out, |_| {})
}

/// [`generate`], calling `progress` after each batch of frames.
pub fn generate_with_progress(
    config: &SynthConfig,
    out: &Path,
    progress: impl Fn(&Progress) + Sync,
) -> Result<SynthSummary> {
    config.validate()?;
    prepare_out(out, config.force)?;
    let mut summary = SynthSummary { frames: 0, flow_files: 0, sequences: Vec::new() };
    let batch = 4 * rayon::current_num_threads().max(1);
    for index in 0..config.sequences {
        let seq = Sequence::new(config, index)?;
        let id = seq.id();
        let seq_dir = out.join("sequences").join(&id);
        let pose_path = out.join("poses").join(format!("{id}.txt"));
        let flow_dir = out.join("flow").join(&id);
        if config.force {
            for dir in [&seq_dir, &flow_dir] {
                remove_if_present(dir, true)?;
            }
            remove_if_present(&pose_path, false)?;
        }
        for dir in [seq_dir.join("image_0"), seq_dir.join("image_2"), out.join("poses")] {
            create_dir(&dir)?;
        }
        if config.gt_flow {
            create_dir(&flow_dir)?;
        }
        let n = seq.frames();
        let mut done = 0;
        while done < n {
            let end = (done + batch).min(n);
            (done..end).into_par_iter().try_for_each(|i| write_frame(&seq, i, &seq_dir, &flow_dir, config.gt_flow))?;
            done = end;
            progress(&Progress { sequence: index, sequences: config.sequences, frames_done: done, frames: n });
        }
        write_atomically(&seq_dir.join("calib.txt"), calib_text(&seq.intrinsics()).as_bytes())?;
        let times: String = (0..n).map(|i| format!("{}\n", c_sci(i as f64 * motion::FRAME_DT, 6))).collect();
        write_atomically(&seq_dir.join("times.txt"), times.as_bytes())?;
        write_poses(&pose_path, &seq.poses())?;
        summary.frames += n;
        if config.gt_flow {
            summary.flow_files += n - 1;
        }
        summary.sequences.push(seq.summary());
    }
    let meta = Meta {
        generator: "deepavo synth",
        version: GENERATOR_VERSION,
        seed: config.seed,
        sequences: config.sequences,
        first_id: config.first_id,
        frames: config.frames,
        intrinsics: config.camera_intrinsics(),
        camera_height_m: config.camera_height,
        camera_pitch_deg: config.camera_pitch_deg,
        frame_rate_hz: FRAME_RATE_HZ,
        exposure_jitter: config.exposure_jitter,
        noise_std_grey_levels: config.noise,
        gt_flow: config.gt_flow,
        flow_unknown_value: UNKNOWN_VALUE,
        notes: "image_0 (grey) and image_2 (colour) are rendered from the same viewpoint, so P0 = P2; \
                P1/P3 give the KITTI baseline but no right images are rendered; Tr is nominal (no LiDAR); \
                depth beyond 450 m is haze (sky in the flow). Flow N is from frame N to N+1.",
        sequence_summaries: &summary.sequences,
    };
    let json = serde_json::to_string_pretty(&meta).map_err(|e| Error::file(out.join("meta.json"), e.to_string()))?;
    write_atomically(&out.join("meta.json"), format!("{json}\n").as_bytes())?;
    Ok(summary)
}

#[derive(Serialize)]
struct Meta<'a> {
    generator: &'static str,
    version: &'static str,
    seed: u64,
    sequences: usize,
    first_id: usize,
    frames: usize,
    intrinsics: Intrinsics,
    camera_height_m: f64,
    /// Only when the camera is tilted (a level camera's meta.json is as before).
    #[serde(skip_serializing_if = "is_level")]
    camera_pitch_deg: f64,
    frame_rate_hz: f64,
    exposure_jitter: f64,
    noise_std_grey_levels: f64,
    gt_flow: bool,
    flow_unknown_value: f32,
    notes: &'static str,
    #[serde(rename = "sequence")]
    sequence_summaries: &'a [SequenceSummary],
}

fn is_level(pitch: &f64) -> bool {
    *pitch == 0.0
}

fn write_frame(seq: &Sequence, i: usize, seq_dir: &Path, flow_dir: &Path, gt_flow: bool) -> Result<()> {
    let raw = seq.render_raw(i);
    let k = seq.intrinsics();
    let name = format!("{i:06}");
    let rgb_path = seq_dir.join("image_2").join(format!("{name}.png"));
    write_atomically(&rgb_path, &encode_png(&raw.rgb, &k, ExtendedColorType::Rgb8, &rgb_path)?)?;
    let grey_path = seq_dir.join("image_0").join(format!("{name}.png"));
    write_atomically(&grey_path, &encode_png(&raw.grey, &k, ExtendedColorType::L8, &grey_path)?)?;
    if gt_flow && i + 1 < seq.frames() {
        write_flo(&flow_dir.join(format!("{name}.flo")), &seq.flow_with_depth(i, &raw.depth))?;
    }
    Ok(())
}

/// PNG with fast (fdeflate) compression and the Sub filter: the noisy images barely
/// compress anyway (adaptive filtering saves under 4 % of the size for a quarter more
/// encoding time), and the default level would cost more than rendering.
fn encode_png(pixels: &[u8], k: &Intrinsics, colour: ExtendedColorType, path: &Path) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    PngEncoder::new_with_quality(&mut buf, CompressionType::Fast, FilterType::Sub)
        .write_image(pixels, k.width as u32, k.height as u32, colour)
        .map_err(|e| Error::file(path, format!("PNG encoding failed: {e}")))?;
    Ok(buf)
}

/// The output directory must be empty or absent (then it is created; its parent must
/// exist, so nothing outside it is created), unless `force`.
fn prepare_out(out: &Path, force: bool) -> Result<()> {
    match std::fs::metadata(out) {
        Ok(m) if !m.is_dir() => Err(Error::file(out, "--out exists and is not a directory")),
        Ok(_) => {
            let mut entries = std::fs::read_dir(out).map_err(|e| Error::io(out, e))?;
            if entries.next().is_some() && !force {
                return Err(Error::file(
                    out,
                    "--out is not empty; pass --force to write into it (sequences of the same number are replaced)",
                ));
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => std::fs::create_dir(out)
            .map_err(|e| Error::file(out, format!("cannot create the --out directory (its parent must exist): {e}"))),
        Err(e) => Err(Error::io(out, e)),
    }
}

fn create_dir(dir: &PathBuf) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))
}

fn remove_if_present(path: &Path, dir: bool) -> Result<()> {
    let r = if dir { std::fs::remove_dir_all(path) } else { std::fs::remove_file(path) };
    match r {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(path, e)),
        _ => Ok(()),
    }
}

/// C's `%.{prec}e` (mantissa, sign and at least two exponent digits), KITTI's number format.
fn c_sci(v: f64, prec: usize) -> String {
    let s = format!("{v:.prec$e}");
    let (mantissa, exp) = s.split_once('e').unwrap_or((&s, "0"));
    let exp: i32 = exp.parse().unwrap_or(0);
    format!("{mantissa}e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs())
}

fn calib_text(k: &Intrinsics) -> String {
    let line = |name: &str, m: &[f64; 12]| {
        let nums: Vec<String> = m.iter().map(|&v| c_sci(v, 12)).collect();
        format!("{name}: {}\n", nums.join(" "))
    };
    let (p0, p1) = (k.projection(0.0), k.projection(KITTI_BASELINE));
    // A nominal LiDAR-to-camera transform (x forward, y left, z up to x right, y down, z forward).
    let tr = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, -0.08, 1.0, 0.0, 0.0, -0.27];
    [line("P0", &p0), line("P1", &p1), line("P2", &p0), line("P3", &p1), line("Tr", &tr)].concat()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The generator's modules form no import circle: listed in dependency order, each
    /// module's `use super::m` names only modules listed before it.
    #[test]
    fn modules_only_use_modules_declared_before_them() {
        let sources = [
            ("rng", include_str!("rng.rs")),
            ("texture", include_str!("texture.rs")),
            ("terrain", include_str!("terrain.rs")),
            ("road", include_str!("road.rs")),
            ("params", include_str!("params.rs")),
            ("motion", include_str!("motion.rs")),
            ("scene", include_str!("scene.rs")),
            ("place", include_str!("place.rs")),
            ("world", include_str!("world.rs")),
            ("trace", include_str!("trace.rs")),
            ("shade", include_str!("shade.rs")),
            ("render", include_str!("render.rs")),
        ];
        let mut declared: Vec<&str> = include_str!("mod.rs")
            .lines()
            .filter_map(|l| l.strip_prefix("mod ").and_then(|m| m.strip_suffix(';')))
            .collect();
        let names: Vec<&str> = sources.iter().map(|(n, _)| *n).collect();
        let mut listed = names.clone();
        declared.sort_unstable();
        listed.sort_unstable();
        assert_eq!(declared, listed, "the modules of src/synth/mod.rs changed; update this test");
        for (i, (name, text)) in sources.iter().enumerate() {
            // Only the module itself, not its tests, counts.
            let code = text.split("#[cfg(test)]").next().unwrap_or(text);
            for line in code.lines().filter_map(|l| l.trim().strip_prefix("use super::")) {
                let used = line.split(|c: char| !c.is_alphanumeric() && c != '_').next().unwrap_or("");
                if let Some(j) = names.iter().position(|n| *n == used) {
                    assert!(j < i, "synth::{name} uses synth::{used}, which is declared after it");
                }
            }
        }
    }

    #[test]
    fn c_style_scientific() {
        assert_eq!(c_sci(0.0, 6), "0.000000e+00");
        assert_eq!(c_sci(0.1, 6), "1.000000e-01");
        assert_eq!(c_sci(707.0912, 12), "7.070912000000e+02");
        assert_eq!(c_sci(-380.0, 3), "-3.800e+02");
    }

    #[test]
    fn default_intrinsics_are_kitti() {
        let k = Intrinsics::kitti(DEFAULT_WIDTH, DEFAULT_HEIGHT);
        assert!((k.fx - KITTI_FOCAL).abs() < 1e-12 && (k.cx - KITTI_CX).abs() < 1e-9 && (k.cy - KITTI_CY).abs() < 1e-9);
    }
}
