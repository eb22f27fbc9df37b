//! The per-frame pipeline: frame -> flow front end -> pose network -> (Δp, Δφ), on the GPU
//! (one encoder and one submit per frame, 8 bytes read back) or on the CPU reference when
//! no adapter exists. `Tracker` adds what every caller needs around an `Odometer` (any
//! frame layout in, the trajectory integrated): the CLI's `run`, the C ABI and the Python
//! package all go through it.

use std::path::Path;
use std::sync::Arc;

use crate::camera::{Calibration, Camera, CameraMap};
use crate::error::{Error, Result};
use crate::flow::classical::ClassicalConfig;
use crate::flow::pyramid::FramePyramid;
use crate::flow::{grey_from_pixels, FlowConfig, FlowSetting, FlowStage};
use crate::gpu::Engine;
use crate::io::image::{resize_rgb8_pixels, Rgb8};
use crate::io::kitti::Pose;
use crate::layers::{MAX_FRAME_PIXELS, MAX_FRAME_SIDE};
use crate::model::pose::{forward_cpu, FlowSource, PoseGpu, PoseOutput, PoseWeights};
use crate::model::pwc::{PwcGeometry, PwcWeights};
use crate::odometry::{Integrator, Step};

/// Which implementation runs the networks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Backend {
    /// A hardware GPU adapter if there is one, else the CPU backend (with a notice), also when
    /// the only adapter is a software one such as llvmpipe: the CPU backend is faster there.
    #[default]
    Auto,
    /// The GPU; no adapter is an error.
    Gpu,
    /// The CPU backend (the reference ops on rayon + a GEMM).
    Cpu,
}

impl Backend {
    /// Parses "auto", "gpu" or "cpu" (the CLI's spelling), naming the choices if not.
    pub fn parse(name: &str) -> Result<Self> {
        parse_choice("backend", name)
    }
}

pub use crate::error::parse_choice;

/// Creates the GPU engine for `backend`: None means "use the CPU backend".
///
/// `auto` takes the GPU adapter when there is a hardware one. When the only adapter is a
/// software rasteriser (device type Cpu, e.g. llvmpipe) it takes the CPU backend instead,
/// which is faster on the same cores (`deepavo bench --backend cpu|gpu --size 614x186`: the
/// full pipeline about 3.5x faster on the CPU backend than on llvmpipe; PWC-Net too).
/// `gpu` always takes the adapter.
/// The CLI prints why `auto` took the CPU backend to stderr (`choose_engine` returns it
/// instead, for the library front ends, which print nothing).
pub fn engine_for(backend: Backend) -> Result<Option<Engine>> {
    let (engine, why) = choose_engine(backend)?;
    if let Some(warning) = engine.as_ref().and_then(|e| e.ctx.untested_backend()) {
        eprintln!("{warning}");
    }
    match why {
        Some(why @ CpuInstead::SoftwareAdapter(_)) => eprintln!("note: {why} (--backend gpu forces the adapter)"),
        Some(why) => eprintln!("note: {why}"),
        None => {}
    }
    Ok(engine)
}

/// Why `auto` took the CPU backend.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CpuInstead {
    /// The only adapter (named) is a software rasteriser, slower than the CPU backend.
    SoftwareAdapter(String),
    /// No adapter was found (the error's text).
    NoAdapter(String),
}

impl std::fmt::Display for CpuInstead {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CpuInstead::SoftwareAdapter(name) => write!(
                f,
                "the only GPU adapter is a software one ({name}); the CPU backend is faster on the same cores, \
                 so backend auto uses it"
            ),
            CpuInstead::NoAdapter(error) => write!(f, "{error}; running on the CPU backend instead"),
        }
    }
}

/// `engine_for` without printing: the engine (None: the CPU backend) and, when `auto` took
/// the CPU backend, why.
pub fn choose_engine(backend: Backend) -> Result<(Option<Engine>, Option<CpuInstead>)> {
    match backend {
        Backend::Cpu => Ok((None, None)),
        Backend::Gpu => Ok((Some(Engine::new()?), None)),
        Backend::Auto => match Engine::new() {
            Ok(e) if e.ctx.info.device_type == "Cpu" => {
                Ok((None, Some(CpuInstead::SoftwareAdapter(e.ctx.info.name.clone()))))
            }
            Ok(e) => Ok((Some(e), None)),
            Err(e @ Error::NoAdapter { .. }) => Ok((None, Some(CpuInstead::NoAdapter(e.to_string())))),
            Err(e) => Err(e),
        },
    }
}

/// Which weight-free flow a pipeline runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FlowPreset {
    /// The flow the pose model was trained with (its `flow` metadata; TV-L1 `odometry` when
    /// it records none, as files from before the metadata). Any other setting feeds the
    /// model a flow it has not seen.
    #[default]
    Model,
    /// One of the named weight-free settings.
    Named(FlowSetting),
}

impl FlowPreset {
    /// Parses "model" or a `FlowSetting` name (dis, odometry, accurate), naming the choices
    /// if neither.
    pub fn parse(name: &str) -> Result<Self> {
        if name == "model" {
            return Ok(FlowPreset::Model);
        }
        FlowSetting::parse(name)
            .map(FlowPreset::Named)
            .map_err(|_| Error::Invalid(format!("flow '{name}': expected one of model, dis, odometry, accurate")))
    }

    /// The configuration this preset means for `weights`.
    pub fn config(self, weights: &PoseWeights) -> Result<FlowConfig> {
        match self {
            FlowPreset::Model => flow_config_for(weights),
            FlowPreset::Named(setting) => Ok(setting.config()),
        }
    }
}

/// The flow configuration a model was trained with (its `flow` metadata), or the TV-L1
/// odometry setting when it records none.
pub fn flow_config_for(weights: &PoseWeights) -> Result<FlowConfig> {
    match weights.metadata.get("flow") {
        Some(spec) => FlowConfig::from_spec(spec),
        None => Ok(FlowConfig::Tvl1(ClassicalConfig::odometry())),
    }
}

/// The pose model at `path`, or the shipped model built into the library when `path` is None.
pub fn load_weights(path: Option<&Path>) -> Result<PoseWeights> {
    match path {
        Some(path) if path.as_os_str().is_empty() => Err(Error::Invalid(
            "an empty weights path: name a pose model file, or leave it out for the shipped one".into(),
        )),
        Some(path) if !path.exists() => {
            Err(Error::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "weights file not found")))
        }
        Some(path) => {
            let weights = PoseWeights::load(path)?;
            // The recorded flow is what `run` will use: a spec this build cannot run is an
            // error naming the file now, not a bare INVALID_ARGUMENT later.
            if let Some(spec) = weights.metadata.get("flow") {
                FlowConfig::from_spec(spec).map_err(|e| Error::Weights {
                    path: path.to_path_buf(),
                    message: format!("__metadata__ 'flow' ('{spec}') is not a flow this build runs: {e}"),
                })?;
            }
            Ok(weights)
        }
        None => PoseWeights::shipped(),
    }
}

/// Frames in, one pose step per frame pair out.
pub trait Odometer: Send {
    /// Pushes one RGB8 frame of the model's input size; returns the step from the previous
    /// frame (None for the first frame).
    fn push_frame(&mut self, rgb: &[u8]) -> Result<Option<PoseOutput>>;
    /// Which backend and adapter run it.
    fn describe(&self) -> String;
    /// Starts a new sequence.
    fn reset(&mut self);
    /// Takes frames of `map.source` from now on, resampled into the model's camera on the
    /// GPU; false when it cannot (the `Tracker` resamples on the CPU and pushes frames of
    /// the model's size).
    fn set_camera(&mut self, _map: &CameraMap) -> Result<bool> {
        Ok(false)
    }
}

pub struct GpuOdometer {
    engine: Arc<Engine>,
    flow: Box<dyn FlowStage + Send>,
    pose: PoseGpu,
    flow_name: String,
}

impl GpuOdometer {
    /// Builds the pipeline around any flow stage whose size is the model's input size.
    pub fn new(
        engine: Arc<Engine>,
        flow: Box<dyn FlowStage + Send>,
        flow_name: &str,
        weights: &PoseWeights,
    ) -> Result<Self> {
        let (w, h) = flow.size();
        weights.check_input(h, w, "the flow stage")?;
        let pose = PoseGpu::new(&engine, weights, FlowSource::Gpu(flow.flow()))?;
        Ok(GpuOdometer { engine, flow, pose, flow_name: flow_name.to_string() })
    }

    /// The default pipeline: a weight-free flow + the pose network.
    pub fn weight_free(engine: Arc<Engine>, config: &FlowConfig, weights: &PoseWeights) -> Result<Self> {
        let (h, w) = (weights.config.input_height, weights.config.input_width);
        let flow = config.gpu_stage(&engine, w, h, 3)?;
        Self::new(engine, flow, config.method(), weights)
    }

    pub fn flow_stage(&self) -> &dyn FlowStage {
        self.flow.as_ref()
    }
    pub fn pose(&self) -> &PoseGpu {
        &self.pose
    }
}

impl Odometer for GpuOdometer {
    fn push_frame(&mut self, rgb: &[u8]) -> Result<Option<PoseOutput>> {
        let ctx = &self.engine.ctx;
        let mut encoder = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("frame") });
        let has_flow = self.flow.encode_frame(ctx, &mut encoder, rgb)?;
        if has_flow {
            self.pose.encode(&mut encoder);
        }
        ctx.queue.submit([encoder.finish()]);
        if has_flow {
            Ok(Some(self.pose.read(ctx)?))
        } else {
            ctx.wait()?;
            Ok(None)
        }
    }
    fn describe(&self) -> String {
        format!("GPU {} ({} flow)", self.engine.ctx.describe(), self.flow_name)
    }
    fn reset(&mut self) {
        self.flow.reset();
    }
    fn set_camera(&mut self, map: &CameraMap) -> Result<bool> {
        self.flow.set_camera(&self.engine, map)
    }
}

/// The same pipeline on the CPU reference (no GPU adapter).
pub struct CpuOdometer {
    config: FlowConfig,
    weights: PoseWeights,
    previous: Option<FramePyramid>,
}

impl CpuOdometer {
    pub fn new(config: &FlowConfig, weights: &PoseWeights) -> Result<Self> {
        config.level_sizes(weights.config.input_height, weights.config.input_width)?;
        Ok(CpuOdometer { config: config.clone(), weights: weights.clone(), previous: None })
    }
}

impl Odometer for CpuOdometer {
    fn push_frame(&mut self, rgb: &[u8]) -> Result<Option<PoseOutput>> {
        let (h, w) = (self.weights.config.input_height, self.weights.config.input_width);
        if rgb.len() != w * h * 3 {
            return Err(Error::shape(format!("frame of {} bytes for a {w}x{h} RGB model input", rgb.len())));
        }
        // The whole frame on one rayon worker (`cpu::on_worker`): one hand-over a frame.
        let (config, weights, previous) = (&self.config, &self.weights, &self.previous);
        let (pyramid, out) = crate::cpu::on_worker(|| -> Result<_> {
            let pyramid = config.frame_pyramid_cpu(&grey_from_pixels(rgb, w, h, 3)?)?;
            let out = match previous {
                None => None,
                Some(prev) => Some(forward_cpu(weights, &config.flow_cpu(prev, &pyramid)?)?),
            };
            Ok((pyramid, out))
        })?;
        self.previous = Some(pyramid);
        Ok(out)
    }
    fn describe(&self) -> String {
        format!("CPU backend ({} flow)", self.config.method())
    }
    fn reset(&mut self) {
        self.previous = None;
    }
}

/// PWC-Net + the pose network on the CPU backend. Each pair runs both frames' pyramids
/// (`model::pwc::forward_cpu` takes the two frames), so it is slow: seconds per frame.
pub struct CpuPwcOdometer {
    pwc: PwcWeights,
    weights: PoseWeights,
    previous: Option<Vec<u8>>,
}

impl CpuPwcOdometer {
    pub fn new(pwc: PwcWeights, weights: &PoseWeights) -> Result<Self> {
        PwcGeometry::new(weights.config.input_height, weights.config.input_width)?;
        Ok(CpuPwcOdometer { pwc, weights: weights.clone(), previous: None })
    }
}

impl Odometer for CpuPwcOdometer {
    fn push_frame(&mut self, rgb: &[u8]) -> Result<Option<PoseOutput>> {
        let (h, w) = (self.weights.config.input_height, self.weights.config.input_width);
        if rgb.len() != w * h * 3 {
            return Err(Error::shape(format!("frame of {} bytes for a {w}x{h} RGB model input", rgb.len())));
        }
        let out = match &self.previous {
            None => None,
            Some(prev) => {
                let flow = crate::model::pwc::forward_cpu(&self.pwc, prev, rgb, h, w)?.flow;
                Some(crate::cpu::on_worker(|| forward_cpu(&self.weights, &flow))?)
            }
        };
        self.previous = Some(rgb.to_vec());
        Ok(out)
    }
    fn describe(&self) -> String {
        "CPU backend (pwc flow)".to_string()
    }
    fn reset(&mut self) {
        self.previous = None;
    }
}

/// The weight-free-flow pipeline on `backend` (see `choose_engine`), and why `auto` took
/// the CPU backend when it did.
pub fn weight_free_odometer(
    backend: Backend,
    config: &FlowConfig,
    weights: &PoseWeights,
) -> Result<(Box<dyn Odometer>, Option<CpuInstead>)> {
    let (engine, why) = choose_engine(backend)?;
    let odometer: Box<dyn Odometer> = match engine {
        Some(engine) => Box::new(GpuOdometer::weight_free(Arc::new(engine), config, weights)?),
        None => Box::new(CpuOdometer::new(config, weights)?),
    };
    Ok((odometer, why))
}

/// How a frame's pixels are laid out: 8-bit samples, rows `stride` bytes apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    /// Interleaved R, G, B.
    Rgb8,
    /// One grey sample per pixel.
    Grey8,
}

impl PixelFormat {
    pub fn channels(self) -> usize {
        match self {
            PixelFormat::Rgb8 => 3,
            PixelFormat::Grey8 => 1,
        }
    }
}

/// A borrowed frame: `height` rows of `width` pixels, row r starting at byte `r * stride`.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    pub pixels: &'a [u8],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    pub format: PixelFormat,
}

impl Frame<'_> {
    /// The bytes a frame of this layout spans (`stride * (height - 1) + width * channels`),
    /// or an error naming what does not fit: a side of 0 or above `MAX_FRAME_SIDE`, more than
    /// `MAX_FRAME_PIXELS` pixels, a stride shorter than a row, a span above `isize::MAX`
    /// bytes (no buffer can be that long, so a C caller's pointer cannot be taken for one).
    pub fn required_len(width: usize, height: usize, stride: usize, format: PixelFormat) -> Result<usize> {
        if width == 0 || height == 0 || width > MAX_FRAME_SIDE || height > MAX_FRAME_SIDE {
            return Err(Error::shape(format!(
                "frame of {width}x{height} pixels: expected 1..={MAX_FRAME_SIDE} pixels per side"
            )));
        }
        if width * height > MAX_FRAME_PIXELS {
            return Err(Error::shape(format!(
                "frame of {width}x{height} pixels: expected at most {MAX_FRAME_PIXELS} pixels in all"
            )));
        }
        let row = width * format.channels();
        if stride < row {
            return Err(Error::shape(format!(
                "row stride {stride} bytes is less than a row of {width} {format:?} pixels ({row} bytes)"
            )));
        }
        stride
            .checked_mul(height - 1)
            .and_then(|n| n.checked_add(row))
            .filter(|&n| n <= isize::MAX as usize)
            .ok_or_else(|| {
                Error::shape(format!(
                    "row stride {stride} bytes x {height} rows spans more than isize::MAX bytes, longer than any buffer"
                ))
            })
    }

    /// Checks the layout against the buffer, naming what is wrong.
    pub fn validate(&self) -> Result<()> {
        let needed = Self::required_len(self.width, self.height, self.stride, self.format)?;
        if self.pixels.len() < needed {
            return Err(Error::shape(format!(
                "frame buffer of {} bytes for {}x{} {:?} pixels with a row stride of {} bytes (needs {needed})",
                self.pixels.len(),
                self.width,
                self.height,
                self.format,
                self.stride
            )));
        }
        Ok(())
    }

    /// The frame as packed RGB8 (grey replicated into the three channels).
    pub fn to_rgb8(&self) -> Result<Rgb8> {
        self.validate()?;
        let channels = self.format.channels();
        let mut data = Vec::with_capacity(self.width * self.height * 3);
        for r in 0..self.height {
            let row = &self.pixels[r * self.stride..r * self.stride + self.width * channels];
            match self.format {
                PixelFormat::Rgb8 => data.extend_from_slice(row),
                PixelFormat::Grey8 => data.extend(row.iter().flat_map(|&g| [g, g, g])),
            }
        }
        Ok(Rgb8 { width: self.width, height: self.height, data })
    }
}

/// A streaming odometer: frames of any size and layout in (resized to the model's input),
/// the trajectory integrated from the identity, KITTI camera axes.
pub struct Tracker {
    odometer: Box<dyn Odometer>,
    frame_size: Option<(usize, usize)>,
    integrator: Integrator,
    last_step: Option<Step>,
    frames: usize,
    /// The last frame's time (seconds), when it was pushed with one (`push_timed`).
    time: Option<f64>,
    /// Why `auto` took the CPU backend, when it did (part of `describe`).
    backend_note: Option<CpuInstead>,
    /// The camera the model was trained for (`model_camera`), at the model's input size.
    model_camera: Camera,
    /// The frames' camera when it is calibrated and not the model's (`set_camera`).
    camera: Option<CameraResampling>,
    /// A calibration to apply at the first frame, whose size it needs (`set_calibration`).
    pending_calibration: Option<Calibration>,
}

/// How a calibrated camera's frames reach the model: resampled on the GPU by the odometer,
/// or here on the CPU.
struct CameraResampling {
    map: CameraMap,
    on_gpu: bool,
}

/// The camera a pose model was trained for: its `camera` metadata (`fx,fy,cx,cy` at its
/// input size), else the generator's camera at its input size (`deepavo synth`'s).
pub fn model_camera(weights: &PoseWeights) -> Result<Camera> {
    let size = (weights.config.input_width, weights.config.input_height);
    match weights.metadata.get("camera") {
        Some(text) => Calibration::parse(text, "the pose model's 'camera' metadata")?.camera(size),
        None => Ok(Camera::synthetic(size.0, size.1)),
    }
}

impl Tracker {
    /// Wraps an odometer whose model takes `input_width` x `input_height` frames.
    pub fn new(odometer: Box<dyn Odometer>, weights: &PoseWeights) -> Self {
        Tracker {
            odometer,
            frame_size: None,
            integrator: Integrator::new(),
            last_step: None,
            frames: 0,
            time: None,
            backend_note: None,
            // A loaded file's 'camera' was checked by `PoseWeights::load`.
            model_camera: model_camera(weights)
                .unwrap_or(Camera::synthetic(weights.config.input_width, weights.config.input_height)),
            camera: None,
            pending_calibration: None,
        }
    }

    /// The camera the model was trained for.
    pub fn model_camera(&self) -> &Camera {
        &self.model_camera
    }

    /// `set_camera` with the camera `calibration` gives for the first frame's size, at the
    /// first frame (a calibration for another size fails that frame). Only before the first
    /// frame.
    pub fn set_calibration(&mut self, calibration: Calibration) -> Result<()> {
        if self.frames > 0 {
            return Err(Error::Invalid("the camera is set before the first frame of a sequence".into()));
        }
        self.pending_calibration = Some(calibration);
        Ok(())
    }

    /// The resampling of the frames' camera into the model's, when one is set.
    pub fn camera_map(&self) -> Option<&CameraMap> {
        self.camera.as_ref().map(|c| &c.map)
    }

    /// The frames come from `camera` (calibrated): each is resampled into the model's
    /// camera before the flow (on the GPU when the odometer can, else on the CPU), and
    /// every frame must have the camera's size (also after `reset`). Returns false when the
    /// camera is the model's own at any size: its frames are resized as uncalibrated ones
    /// are. Only before the first frame.
    pub fn set_camera(&mut self, camera: &Camera) -> Result<bool> {
        if self.frames > 0 {
            return Err(Error::Invalid("the camera is set before the first frame of a sequence".into()));
        }
        let model = &self.model_camera;
        if camera.scaled_to(model.width, model.height).same_as(model) {
            // The model's own view at another size: a resize, as for uncalibrated frames.
            self.camera = None;
            return Ok(false);
        }
        let map = CameraMap::new(camera, &self.model_camera)?;
        let on_gpu = self.odometer.set_camera(&map)?;
        self.camera = Some(CameraResampling { map, on_gpu });
        Ok(true)
    }

    /// The weight-free-flow tracker: `weights` (None: the built-in shipped model) on `backend`.
    pub fn weight_free(weights: Option<&Path>, backend: Backend, preset: FlowPreset) -> Result<Self> {
        let weights = load_weights(weights)?;
        let config = preset.config(&weights)?;
        let (odometer, why) = weight_free_odometer(backend, &config, &weights)?;
        let mut tracker = Self::new(odometer, &weights);
        tracker.backend_note = why;
        Ok(tracker)
    }

    /// Pushes the next frame; returns the step from the previous one (None for the first
    /// frame of a sequence). Every frame of a sequence must have the first one's size.
    pub fn push(&mut self, frame: &Frame<'_>) -> Result<Option<Step>> {
        frame.validate()?;
        let packed = frame.format == PixelFormat::Rgb8 && frame.stride == frame.width * 3;
        if packed {
            // Already the layout the odometer takes: no copy.
            let len = frame.width * frame.height * 3;
            return self.push_packed(&frame.pixels[..len], frame.width, frame.height);
        }
        let rgb = frame.to_rgb8()?;
        self.push_packed(&rgb.data, rgb.width, rgb.height)
    }

    /// `push` of a frame taken at `time` seconds: times must be finite (below 1e15) and increase within
    /// a sequence (a frame of another sequence needs `reset` first). The time is checked
    /// before the frame is used, so a refused frame changes nothing.
    pub fn push_timed(&mut self, frame: &Frame<'_>, time: f64) -> Result<Option<Step>> {
        // Unix times are about 1.8e9 s; the bound keeps a TUM line under 256 bytes.
        if !time.is_finite() || time.abs() >= 1e15 {
            return Err(Error::Invalid(format!(
                "frame {}: time {time:?} s is not finite or not below 1e15",
                self.frames
            )));
        }
        if let Some(previous) = self.time {
            if time <= previous {
                return Err(Error::Invalid(format!(
                    "frame {}: time {time} s does not follow the previous frame's {previous} s (reset to start a new sequence)",
                    self.frames
                )));
            }
        }
        let step = self.push(frame)?;
        self.time = Some(time);
        Ok(step)
    }

    /// The last frame's pose as a TUM line (`timestamp tx ty tz qx qy qz qw`), for frames
    /// pushed with `push_timed`.
    pub fn tum_line(&self) -> Result<String> {
        if self.frames == 0 {
            return Err(Error::Invalid("no frame pushed yet".into()));
        }
        let time = self.time.ok_or_else(|| {
            Error::Invalid(
                "the last frame was pushed without a time: push frames with their times for TUM lines".into(),
            )
        })?;
        Ok(crate::io::tum::format_tum(time, &self.pose()))
    }

    /// `push` for a packed RGB8 frame.
    pub fn push_rgb(&mut self, rgb: &Rgb8) -> Result<Option<Step>> {
        self.push_packed(&rgb.data, rgb.width, rgb.height)
    }

    /// Packed RGB8 pixels of a `width` x `height` frame: resized only when the model's input
    /// size differs.
    fn push_packed(&mut self, rgb: &[u8], width: usize, height: usize) -> Result<Option<Step>> {
        let size = (width, height);
        match self.frame_size {
            Some(first) if first != size => {
                return Err(Error::shape(format!(
                    "frame {} is {}x{}, the sequence's first frame is {}x{} (reset to start a new sequence)",
                    self.frames, size.0, size.1, first.0, first.1
                )));
            }
            _ => {}
        }
        if let Some(calibration) = self.pending_calibration.take() {
            self.set_camera(&calibration.camera(size)?)?;
        }
        let resized;
        let input = match &self.camera {
            Some(c) if (c.map.source.width, c.map.source.height) != size => {
                return Err(Error::shape(format!(
                    "frame {} is {}x{}, the camera calibration is for {}x{} frames",
                    self.frames, size.0, size.1, c.map.source.width, c.map.source.height
                )));
            }
            Some(c) if c.on_gpu => rgb,
            Some(c) => {
                resized = crate::cpu::camera_remap(rgb, 3, &c.map)?;
                &resized
            }
            None if size == self.input_size() => rgb,
            None => {
                resized = resize_rgb8_pixels(rgb, size, self.input_size());
                &resized
            }
        };
        let step = self
            .odometer
            .push_frame(input)?
            .map(|out| Step { delta_p: out.delta_p_m as f64, delta_phi: out.delta_phi_rad as f64 });
        if let Some(step) = step {
            self.integrator.step(step);
        }
        self.frame_size = Some(size);
        self.last_step = step;
        self.frames += 1;
        // A frame pushed without a time has none (`push_timed` sets it after this).
        self.time = None;
        Ok(step)
    }

    /// The step of the last frame pair (None before the second frame).
    pub fn last_step(&self) -> Option<Step> {
        self.last_step
    }

    /// The pose of the last frame, 3x4 row-major, relative to the sequence's first frame.
    pub fn pose(&self) -> Pose {
        self.integrator.pose()
    }

    /// Frames pushed since the start of the sequence.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The model's input size (width, height).
    pub fn input_size(&self) -> (usize, usize) {
        (self.model_camera.width, self.model_camera.height)
    }

    pub fn describe(&self) -> String {
        match &self.backend_note {
            Some(why) => format!("{} ({why})", self.odometer.describe()),
            None => self.odometer.describe(),
        }
    }

    /// Starts a new sequence: the next frame is frame 0 at the identity, of any size.
    pub fn reset(&mut self) {
        self.odometer.reset();
        self.integrator = Integrator::new();
        self.frame_size = None;
        self.last_step = None;
        self.frames = 0;
        self.time = None;
    }
}
