//! The native half of the `deepavo` Python package: thin PyO3 wrappers over
//! `deepavo::pipeline::Tracker`, `deepavo::flow` and `deepavo::eval`. Arrays are
//! checked and converted in `python/deepavo/__init__.py`; this side takes packed bytes and
//! releases the GIL while the engine works.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use engine::camera::Calibration;
use engine::eval::align::Align;
use engine::flow::{flow_pair, FlowSetting};
use engine::gpu::Engine;
use engine::io::kitti::Pose;
use engine::pipeline::{choose_engine, Backend, FlowPreset, Frame, PixelFormat, Tracker};
use engine::Error;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

fn to_py(e: Error) -> PyErr {
    let message = e.to_string();
    match e {
        Error::Io { ref source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(message)
        }
        Error::File { .. } | Error::Io { .. } => PyOSError::new_err(message),
        Error::Shape(_) | Error::Invalid(_) | Error::Weights { .. } => PyValueError::new_err(message),
        Error::NoAdapter { .. } | Error::DeviceRequest { .. } | Error::Gpu(_) | Error::Shader { .. } => {
            PyRuntimeError::new_err(message)
        }
    }
}

fn pixel_format(channels: usize) -> PyResult<PixelFormat> {
    match channels {
        3 => Ok(PixelFormat::Rgb8),
        1 => Ok(PixelFormat::Grey8),
        other => Err(PyValueError::new_err(format!("{other} channels: expected 3 (RGB) or 1 (grey)"))),
    }
}

/// The streaming odometer (see deepavo.Odometer).
#[pyclass(module = "deepavo._native")]
struct NativeOdometer {
    tracker: Mutex<Tracker>,
}

#[pymethods]
impl NativeOdometer {
    /// `camera`: the frames' calibration as `run --camera` takes it (None or "none": the
    /// frames are the model's camera).
    #[new]
    #[pyo3(signature = (weights, backend, flow, camera=None))]
    fn new(
        py: Python<'_>,
        weights: Option<PathBuf>,
        backend: &str,
        flow: &str,
        camera: Option<String>,
    ) -> PyResult<Self> {
        let backend = Backend::parse(backend).map_err(to_py)?;
        let preset = FlowPreset::parse(flow).map_err(to_py)?;
        let calibration = match camera.as_deref() {
            None | Some("none") => None,
            Some(text) => Some(Calibration::parse(text, "camera").map_err(|e| PyValueError::new_err(e.to_string()))?),
        };
        let mut tracker = py.detach(|| Tracker::weight_free(weights.as_deref(), backend, preset)).map_err(to_py)?;
        if let Some(c) = calibration {
            tracker.set_calibration(c).map_err(to_py)?;
        }
        Ok(NativeOdometer { tracker: Mutex::new(tracker) })
    }

    /// Pushes packed `height` x `width` x `channels` uint8 pixels taken at `time` seconds
    /// (None: no time); (dp, dphi) or None.
    #[pyo3(signature = (pixels, width, height, channels, time=None))]
    fn push(
        &self,
        py: Python<'_>,
        pixels: &Bound<'_, PyBytes>,
        width: usize,
        height: usize,
        channels: usize,
        time: Option<f64>,
    ) -> PyResult<Option<(f64, f64)>> {
        let format = pixel_format(channels)?;
        let pixels = pixels.as_bytes();
        let frame = Frame { pixels, width, height, stride: width * channels, format };
        let step = py
            .detach(|| {
                let mut tracker = self.lock();
                match time {
                    Some(t) => tracker.push_timed(&frame, t),
                    None => tracker.push(&frame),
                }
            })
            .map_err(to_py)?;
        Ok(step.map(|s| (s.delta_p, s.delta_phi)))
    }

    /// The last frame's pose as a TUM line (frames pushed with their times).
    fn tum_line(&self) -> PyResult<String> {
        self.lock().tum_line().map_err(to_py)
    }

    /// The current pose, 12 numbers (3x4 row-major).
    fn pose(&self) -> Vec<f64> {
        self.lock().pose().0.to_vec()
    }

    fn frames(&self) -> usize {
        self.lock().frames()
    }

    fn input_size(&self) -> (usize, usize) {
        self.lock().input_size()
    }

    fn reset(&self) {
        self.lock().reset()
    }

    fn describe(&self) -> String {
        self.lock().describe()
    }
}

impl NativeOdometer {
    fn lock(&self) -> std::sync::MutexGuard<'_, Tracker> {
        // A panic while locked poisons the mutex; the tracker itself stays usable.
        self.tracker.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The frames of a recording: a ROS 2 bag (`io::bag`) or a video (`io::video`), read by
/// the same code as `deepavo run`.
enum Source {
    Bag(Box<engine::io::bag::BagFrames>),
    Video(Box<engine::io::video::VideoFrames>),
}

/// One frame of a recording: (time, packed RGB bytes, width, height).
type TimedFrame<'py> = (f64, Bound<'py, PyBytes>, usize, usize);

/// A recording's frames with their times (see deepavo.frames). Unsendable: the bag
/// reader's decompressors stay on the thread that made them.
#[pyclass(module = "deepavo._native", unsendable)]
struct NativeFrames {
    source: Source,
}

#[pymethods]
impl NativeFrames {
    #[new]
    #[pyo3(signature = (path, topic=None))]
    fn new(py: Python<'_>, path: PathBuf, topic: Option<String>) -> PyResult<Self> {
        let source = py
            .detach(|| -> engine::Result<Source> {
                if engine::io::bag::is_bag(&path) {
                    return Ok(Source::Bag(Box::new(engine::io::bag::BagFrames::open(&path, topic.as_deref())?)));
                }
                if let Some(t) = &topic {
                    return Err(Error::Invalid(format!("topic {t} is for a ROS 2 bag; {} is not one", path.display())));
                }
                Ok(Source::Video(Box::new(engine::io::video::VideoFrames::open(&path)?)))
            })
            .map_err(to_py)?;
        Ok(NativeFrames { source })
    }

    /// Calibrates `odometer` with the recording's camera (a bag's CameraInfo), as `run`
    /// does; false when the recording carries none.
    fn calibrate(&self, odometer: &NativeOdometer) -> PyResult<bool> {
        let calibration = match &self.source {
            Source::Bag(b) => match &b.info().camera {
                Some(info) => info.calibration().map_err(to_py)?,
                None => None,
            },
            Source::Video(_) => None,
        };
        match calibration {
            Some(c) => odometer.lock().set_calibration(c).map(|_| true).map_err(to_py),
            None => Ok(false),
        }
    }

    /// The next frame: (time, packed RGB bytes, width, height), or None after the last.
    fn next<'py>(&mut self, py: Python<'py>) -> PyResult<Option<TimedFrame<'py>>> {
        let next = match &mut self.source {
            Source::Bag(b) => b.next_frame(),
            Source::Video(v) => v.next_frame(),
        };
        match next.transpose().map_err(to_py)? {
            Some((frame, time)) => Ok(Some((time, PyBytes::new(py, &frame.data), frame.width, frame.height))),
            None => Ok(None),
        }
    }
}

/// The engine `flow` runs on for `backend` (None: the CPU backend), created on first use and
/// kept, so repeated calls do not compile the shaders again.
fn shared_engine(backend: Backend) -> engine::Result<Option<Arc<Engine>>> {
    static ENGINES: Mutex<Vec<(Backend, Option<Arc<Engine>>)>> = Mutex::new(Vec::new());
    let mut engines = ENGINES.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((_, e)) = engines.iter().find(|(b, _)| *b == backend) {
        return Ok(e.clone());
    }
    let e = choose_engine(backend)?.0.map(Arc::new);
    engines.push((backend, e.clone()));
    Ok(e)
}

/// The weight-free flow from `first` to `second` (packed uint8 frames of (width, height,
/// channels)) with the setting `preset` names (dis, odometry or accurate) changed by
/// `settings` (`KEY=VALUE` each, as `deepavo flow --set`): float32 bytes, 2 x H x W.
#[pyfunction]
fn flow<'py>(
    py: Python<'py>,
    first: &Bound<'py, PyBytes>,
    second: &Bound<'py, PyBytes>,
    shape: (usize, usize, usize),
    backend: &str,
    preset: &str,
    settings: Vec<String>,
) -> PyResult<Bound<'py, PyBytes>> {
    let (width, height, channels) = shape;
    let format = pixel_format(channels)?;
    let backend = Backend::parse(backend).map_err(to_py)?;
    let config = FlowSetting::parse(preset).map_err(to_py)?.config().with_settings(&settings).map_err(to_py)?;
    let (a, b) = (first.as_bytes(), second.as_bytes());
    for (name, data) in [("img1", a), ("img2", b)] {
        Frame { pixels: data, width, height, stride: width * channels, format }
            .validate()
            .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))?;
    }
    // The flow runs on its own thread while this one waits without the GIL and checks for
    // signals every 50 ms, so Ctrl-C interrupts a long flow (the accurate preset takes
    // seconds); an interrupted flow finishes in the background and its result is dropped.
    let (a, b) = (a.to_vec(), b.to_vec());
    let (done, mut result) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let field = (|| -> engine::Result<Vec<f32>> {
            let engine = shared_engine(backend)?;
            Ok(flow_pair(engine.as_deref(), &config, &a, &b, (width, height), channels)?.data)
        })();
        let _ = done.send(field);
    });
    loop {
        // The receiver moves into the GIL-free closure and back (it is Send, not Sync).
        let (received, back) = py.detach(move || (result.recv_timeout(std::time::Duration::from_millis(50)), result));
        result = back;
        match received {
            Ok(field) => return Ok(PyBytes::new(py, bytemuck::cast_slice(&field.map_err(to_py)?))),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => py.check_signals()?,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                return Err(PyRuntimeError::new_err("the flow thread ended without a result (a panic in the engine)"))
            }
        }
    }
}

fn poses(name: &str, rows: Vec<Vec<f64>>) -> PyResult<Vec<Pose>> {
    rows.into_iter()
        .enumerate()
        .map(|(i, row)| {
            let values: [f64; 12] = row.try_into().map_err(|r: Vec<f64>| {
                PyValueError::new_err(format!("{name}[{i}] has {} numbers, expected 12", r.len()))
            })?;
            engine::io::kitti::check_rotation(&values)
                .map_err(|m| PyValueError::new_err(format!("{name}[{i}]: {m}")))?;
            Ok(Pose(values))
        })
        .collect()
}

/// The KITTI metric, ATE and RPE of `est` against `gt` (lists of 12 numbers per pose) as the
/// JSON text `deepavo eval --json` prints.
#[pyfunction]
fn evaluate_json(py: Python<'_>, gt: Vec<Vec<f64>>, est: Vec<Vec<f64>>, align: &str, name: &str) -> PyResult<String> {
    let align = match align {
        "none" => Align::None,
        "se3" => Align::Se3,
        "sim3" => Align::Sim3,
        other => return Err(PyValueError::new_err(format!("align '{other}': expected none, se3 or sim3"))),
    };
    let (gt, est) = (poses("gt_poses", gt)?, poses("est_poses", est)?);
    if gt.len() != est.len() {
        return Err(PyValueError::new_err(format!(
            "est_poses has {} poses, gt_poses {}: an estimate needs one pose per frame",
            est.len(),
            gt.len()
        )));
    }
    py.detach(|| engine::eval::report_json(name, &gt, &est, align)).map_err(to_py)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("MAX_FRAME_SIDE", engine::layers::MAX_FRAME_SIDE)?;
    m.add("MAX_FRAME_PIXELS", engine::layers::MAX_FRAME_PIXELS)?;
    m.add_class::<NativeOdometer>()?;
    m.add_class::<NativeFrames>()?;
    m.add_function(wrap_pyfunction!(flow, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate_json, m)?)?;
    Ok(())
}
