//! The C ABI of deepavo: a streaming odometer behind an opaque handle, a thin layer over
//! `deepavo::pipeline::Tracker` (the same code `deepavo run` runs). The header
//! `include/deepavo.h` is generated from this file by cbindgen; a test keeps it current.
//!
//! The conventions (status codes and the last error, threads, memory) are written once, at
//! the top of the header (`header` in `capi/cbindgen.toml`).

use std::cell::RefCell;
use std::ffi::{c_char, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

use engine::flow::FlowSetting;
use engine::pipeline::{Backend, FlowPreset, Frame, PixelFormat, Tracker};
use engine::Error;

/// What a call did. Zero is success.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeepavoStatus {
    /// The call succeeded.
    Ok = 0,
    /// A required pointer argument was null.
    NullPointer = 1,
    /// An argument is out of range: an unknown enum value, a frame size or stride that does
    /// not fit, a frame whose size differs from the sequence's first frame.
    InvalidArgument = 2,
    /// A file could not be read (missing, unreadable).
    File = 3,
    /// A weights file is not a valid pose model.
    Weights = 4,
    /// The GPU backend failed (no adapter for DEEPAVO_BACKEND_GPU, a device error).
    Gpu = 5,
    /// `deepavo_odometer_last_step` before the second frame of a sequence.
    NoStep = 6,
    /// An internal error (a caught panic); the message says where. Please report it.
    Panic = 7,
    /// Another call on the same odometer is running on another thread. Calls on one
    /// odometer must not overlap; this call did nothing.
    Busy = 8,
}

/// A hardware GPU if there is one, else the CPU backend (also when the only adapter is a
/// software rasteriser such as llvmpipe: the CPU backend is faster there).
pub const DEEPAVO_BACKEND_AUTO: u32 = 0;
/// The GPU adapter; none is an error.
pub const DEEPAVO_BACKEND_GPU: u32 = 1;
/// The CPU backend.
pub const DEEPAVO_BACKEND_CPU: u32 = 2;

/// The weight-free flow the pose model was trained with (recommended; dense inverse search
/// for the shipped model).
pub const DEEPAVO_FLOW_MODEL: u32 = 0;
/// TV-L1, the odometry preset (quarter-resolution solve with the coarse search).
pub const DEEPAVO_FLOW_ODOMETRY: u32 = 1;
/// TV-L1, the full-resolution preset of `deepavo flow --method tvl1 --preset accurate`.
pub const DEEPAVO_FLOW_ACCURATE: u32 = 2;
/// Dense inverse search with its default parameters (`deepavo flow`'s default).
pub const DEEPAVO_FLOW_DIS: u32 = 3;

/// Interleaved 8-bit R, G, B.
pub const DEEPAVO_PIXELS_RGB8: u32 = 0;
/// One 8-bit grey sample per pixel.
pub const DEEPAVO_PIXELS_GREY8: u32 = 1;

/// One frame-to-frame step of the odometer.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default)]
pub struct DeepavoStep {
    /// Distance travelled between the two frames, metres.
    pub delta_p_m: f64,
    /// Yaw change between the two frames, radians (positive turns from +z towards -x).
    pub delta_phi_rad: f64,
}

/// An opaque streaming odometer (create, push frames, read poses, destroy).
pub struct DeepavoOdometer {
    /// Locked by every call (try_lock: an overlapping call gets DEEPAVO_STATUS_BUSY instead
    /// of racing on the tracker's buffers).
    tracker: std::sync::Mutex<Tracker>,
    description: CString,
}

impl DeepavoOdometer {
    fn tracker(&self) -> Result<std::sync::MutexGuard<'_, Tracker>, Failure> {
        match self.tracker.try_lock() {
            Ok(guard) => Ok(guard),
            // A panic inside an earlier call was caught and reported; the tracker's state
            // is whole between frames, so it stays usable.
            Err(std::sync::TryLockError::Poisoned(p)) => Ok(p.into_inner()),
            Err(std::sync::TryLockError::WouldBlock) => Err(Failure(
                DeepavoStatus::Busy,
                "another call on this odometer is running; calls on one odometer must not overlap (serialise them)"
                    .into(),
            )),
        }
    }
}

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_last_error(message: &str) {
    let text = CString::new(message.replace('\0', "\\0")).unwrap_or_default();
    LAST_ERROR.with(|e| *e.borrow_mut() = text);
}

/// A failure on its way out of an entry point: the status and the message.
struct Failure(DeepavoStatus, String);

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        let status = match &e {
            Error::File { .. } | Error::Io { .. } => DeepavoStatus::File,
            Error::Weights { .. } => DeepavoStatus::Weights,
            Error::NoAdapter { .. } | Error::DeviceRequest { .. } | Error::Gpu(_) | Error::Shader { .. } => {
                DeepavoStatus::Gpu
            }
            Error::Shape(_) | Error::Invalid(_) => DeepavoStatus::InvalidArgument,
        };
        Failure(status, e.to_string())
    }
}

fn null(name: &str) -> Failure {
    Failure(DeepavoStatus::NullPointer, format!("argument '{name}' is null"))
}

fn invalid(message: String) -> Failure {
    Failure(DeepavoStatus::InvalidArgument, message)
}

thread_local! {
    /// Whether this thread is inside a deepavo call, whose panics are caught and reported
    /// through the status: the panic hook stays silent for them.
    static IN_CALL: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Installs (once) a panic hook that prints nothing for panics inside a deepavo call (the
/// library prints nothing; the message goes to deepavo_last_error) and defers to the
/// previous hook for every other panic of the process.
fn install_quiet_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CALL.with(|c| c.get()) {
                previous(info);
            }
        }));
    });
}

/// Runs one entry point: clears the last error, catches panics, records failures.
fn entry(name: &str, body: impl FnOnce() -> Result<(), Failure>) -> DeepavoStatus {
    set_last_error("");
    install_quiet_panic_hook();
    let outer = IN_CALL.with(|c| c.replace(true));
    let result = catch_unwind(AssertUnwindSafe(body));
    IN_CALL.with(|c| c.set(outer));
    match result {
        Ok(Ok(())) => DeepavoStatus::Ok,
        Ok(Err(Failure(status, message))) => {
            set_last_error(&format!("{name}: {message}"));
            status
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_string());
            set_last_error(&format!("{name}: internal error: {what}"));
            DeepavoStatus::Panic
        }
    }
}

/// The odometer behind a caller's pointer, shared, never `&mut`: overlapping calls from two
/// threads meet at the tracker's lock.
///
/// # Safety
/// `odometer` is null or a pointer `deepavo_odometer_create` returned and not yet destroyed.
unsafe fn odometer_ref<'a>(odometer: *const DeepavoOdometer) -> Result<&'a DeepavoOdometer, Failure> {
    odometer.as_ref().ok_or_else(|| null("odometer"))
}

/// The library's version, "MAJOR.MINOR.PATCH" (the same as the engine's and the Python
/// package's). The string is static: never free it.
#[no_mangle]
pub extern "C" fn deepavo_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}

/// The message of the last failed deepavo call on this thread ("" after a success). The
/// string is the library's and stays valid until the next deepavo call on this thread.
#[no_mangle]
pub extern "C" fn deepavo_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// Creates an odometer.
///
/// - `weights_path`: a pose model (safetensors, weights_format/README.md), or NULL for the
///   shipped model built into the library.
/// - `backend`: DEEPAVO_BACKEND_AUTO, _GPU or _CPU.
/// - `flow_preset`: DEEPAVO_FLOW_MODEL (recommended), _DIS, _ODOMETRY or _ACCURATE.
/// - `out`: receives the odometer (NULL on failure); destroy it with deepavo_odometer_destroy.
///
/// # Safety
/// `weights_path` is NULL or a NUL-terminated string; `out` is NULL or points at writable
/// storage for one pointer.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_create(
    weights_path: *const c_char,
    backend: u32,
    flow_preset: u32,
    out: *mut *mut DeepavoOdometer,
) -> DeepavoStatus {
    entry("deepavo_odometer_create", || {
        let out = out.as_mut().ok_or_else(|| null("out"))?;
        *out = std::ptr::null_mut();
        let backend = match backend {
            DEEPAVO_BACKEND_AUTO => Backend::Auto,
            DEEPAVO_BACKEND_GPU => Backend::Gpu,
            DEEPAVO_BACKEND_CPU => Backend::Cpu,
            other => {
                return Err(invalid(format!("backend {other}: expected DEEPAVO_BACKEND_AUTO, _GPU or _CPU (0-2)")))
            }
        };
        let preset = match flow_preset {
            DEEPAVO_FLOW_MODEL => FlowPreset::Model,
            DEEPAVO_FLOW_ODOMETRY => FlowPreset::Named(FlowSetting::Odometry),
            DEEPAVO_FLOW_ACCURATE => FlowPreset::Named(FlowSetting::Accurate),
            DEEPAVO_FLOW_DIS => FlowPreset::Named(FlowSetting::Dis),
            other => {
                return Err(invalid(format!(
                    "flow_preset {other}: expected DEEPAVO_FLOW_MODEL, _ODOMETRY, _ACCURATE or _DIS (0-3)"
                )))
            }
        };
        let path = if weights_path.is_null() { None } else { Some(path_from_c(CStr::from_ptr(weights_path))) };
        let tracker = Tracker::weight_free(path.as_deref(), backend, preset)?;
        let description = CString::new(tracker.describe().replace('\0', " ")).unwrap_or_default();
        *out = Box::into_raw(Box::new(DeepavoOdometer { tracker: std::sync::Mutex::new(tracker), description }));
        Ok(())
    })
}

#[cfg(unix)]
fn path_from_c(s: &CStr) -> PathBuf {
    use std::os::unix::ffi::OsStrExt;
    PathBuf::from(std::ffi::OsStr::from_bytes(s.to_bytes()))
}

#[cfg(not(unix))]
fn path_from_c(s: &CStr) -> PathBuf {
    PathBuf::from(s.to_string_lossy().into_owned())
}

/// Pushes the next frame of the sequence and, from the second frame on, computes the step
/// from the previous frame (read it with deepavo_odometer_last_step) and advances the pose.
///
/// - `pixels`: `height` rows of `width` pixels, row r starting at byte r * `row_stride`.
/// - `format`: DEEPAVO_PIXELS_RGB8 (3 bytes per pixel) or DEEPAVO_PIXELS_GREY8 (1 byte).
/// - Every frame of a sequence has the first frame's size; frames are resized to the model's
///   input size (bilinear) when they differ from it.
/// - `has_step`: NULL, or receives 1 when a step was computed, 0 for a sequence's first frame.
///
/// # Safety
/// `odometer` comes from deepavo_odometer_create; `pixels` is NULL or points at
/// `row_stride * (height - 1) + width * bytes_per_pixel` readable bytes; `has_step` is NULL
/// or writable.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_push(
    odometer: *mut DeepavoOdometer,
    pixels: *const u8,
    width: u32,
    height: u32,
    row_stride: usize,
    format: u32,
    has_step: *mut i32,
) -> DeepavoStatus {
    entry("deepavo_odometer_push", || push(odometer, pixels, width, height, row_stride, format, None, has_step))
}

/// deepavo_odometer_push of a frame taken at `time_s` seconds (finite, and increasing
/// within a sequence: a smaller or equal time is DEEPAVO_STATUS_INVALID_ARGUMENT and changes
/// nothing). The time is what deepavo_odometer_tum_line writes.
///
/// # Safety
/// As deepavo_odometer_push.
#[no_mangle]
#[allow(clippy::too_many_arguments)]
pub unsafe extern "C" fn deepavo_odometer_push_timed(
    odometer: *mut DeepavoOdometer,
    pixels: *const u8,
    width: u32,
    height: u32,
    row_stride: usize,
    format: u32,
    time_s: f64,
    has_step: *mut i32,
) -> DeepavoStatus {
    entry("deepavo_odometer_push_timed", || {
        push(odometer, pixels, width, height, row_stride, format, Some(time_s), has_step)
    })
}

/// The body of both push calls.
///
/// # Safety
/// As deepavo_odometer_push.
#[allow(clippy::too_many_arguments)]
unsafe fn push(
    odometer: *mut DeepavoOdometer,
    pixels: *const u8,
    width: u32,
    height: u32,
    row_stride: usize,
    format: u32,
    time: Option<f64>,
    has_step: *mut i32,
) -> Result<(), Failure> {
    let odometer = odometer_ref(odometer)?;
    if pixels.is_null() {
        return Err(null("pixels"));
    }
    let format = match format {
        DEEPAVO_PIXELS_RGB8 => PixelFormat::Rgb8,
        DEEPAVO_PIXELS_GREY8 => PixelFormat::Grey8,
        other => return Err(invalid(format!("format {other}: expected DEEPAVO_PIXELS_RGB8 or _GREY8 (0-1)"))),
    };
    let (width, height) = (width as usize, height as usize);
    // The layout is checked before a slice is formed from it.
    let len = Frame::required_len(width, height, row_stride, format)?;
    let frame = Frame { pixels: std::slice::from_raw_parts(pixels, len), width, height, stride: row_stride, format };
    let mut tracker = odometer.tracker()?;
    let step = match time {
        Some(t) => tracker.push_timed(&frame, t)?,
        None => tracker.push(&frame)?,
    };
    if let Some(flag) = has_step.as_mut() {
        *flag = i32::from(step.is_some());
    }
    Ok(())
}

/// Writes the last frame's pose as a TUM line (`timestamp tx ty tz qx qy qz qw`, no newline,
/// NUL-terminated) into `buffer` of `length` bytes. The frames must have been pushed with
/// deepavo_odometer_push_timed; a buffer too short is DEEPAVO_STATUS_INVALID_ARGUMENT and
/// the message says how many bytes it needs (256 always suffice).
///
/// # Safety
/// `odometer` comes from deepavo_odometer_create; `buffer` is NULL or points at `length`
/// writable bytes.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_tum_line(
    odometer: *const DeepavoOdometer,
    buffer: *mut c_char,
    length: usize,
) -> DeepavoStatus {
    entry("deepavo_odometer_tum_line", || {
        let odometer = odometer_ref(odometer)?;
        if buffer.is_null() {
            return Err(null("buffer"));
        }
        let line = odometer.tracker()?.tum_line()?;
        if line.len() + 1 > length {
            return Err(invalid(format!("buffer of {length} bytes; the line needs {}", line.len() + 1)));
        }
        let out = std::slice::from_raw_parts_mut(buffer.cast::<u8>(), line.len() + 1);
        out[..line.len()].copy_from_slice(line.as_bytes());
        out[line.len()] = 0;
        Ok(())
    })
}

/// The step of the last frame pair; DEEPAVO_STATUS_NO_STEP before a sequence's second frame.
///
/// # Safety
/// `odometer` comes from deepavo_odometer_create; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_last_step(
    odometer: *const DeepavoOdometer,
    out: *mut DeepavoStep,
) -> DeepavoStatus {
    entry("deepavo_odometer_last_step", || {
        let odometer = odometer_ref(odometer)?;
        let out = out.as_mut().ok_or_else(|| null("out"))?;
        let tracker = odometer.tracker()?;
        match tracker.last_step() {
            Some(step) => {
                *out = DeepavoStep { delta_p_m: step.delta_p, delta_phi_rad: step.delta_phi };
                Ok(())
            }
            None => Err(Failure(
                DeepavoStatus::NoStep,
                format!("no step yet: {} frame(s) pushed since the start of the sequence", tracker.frames()),
            )),
        }
    })
}

/// The pose of the last frame relative to the sequence's first frame: a 3x4 row-major
/// [R | t] in KITTI camera axes (x right, y down, z forward), as one line of a KITTI pose
/// file. The identity before any step.
///
/// # Safety
/// `odometer` comes from deepavo_odometer_create; `pose_3x4` is NULL or points at 12
/// writable doubles.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_pose(odometer: *const DeepavoOdometer, pose_3x4: *mut f64) -> DeepavoStatus {
    entry("deepavo_odometer_pose", || {
        let odometer = odometer_ref(odometer)?;
        if pose_3x4.is_null() {
            return Err(null("pose_3x4"));
        }
        let pose = odometer.tracker()?.pose();
        std::slice::from_raw_parts_mut(pose_3x4, 12).copy_from_slice(&pose.0);
        Ok(())
    })
}

/// Frames pushed since the start of the sequence.
///
/// # Safety
/// `odometer` comes from deepavo_odometer_create; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_frames(odometer: *const DeepavoOdometer, out: *mut usize) -> DeepavoStatus {
    entry("deepavo_odometer_frames", || {
        let odometer = odometer_ref(odometer)?;
        *out.as_mut().ok_or_else(|| null("out"))? = odometer.tracker()?.frames();
        Ok(())
    })
}

/// Starts a new sequence: the next frame is frame 0, at the identity, and may have any size.
///
/// # Safety
/// `odometer` comes from deepavo_odometer_create.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_reset(odometer: *mut DeepavoOdometer) -> DeepavoStatus {
    entry("deepavo_odometer_reset", || {
        odometer_ref(odometer)?.tracker()?.reset();
        Ok(())
    })
}

/// Which backend and adapter run the odometer, e.g. "CPU backend (dis flow)", and
/// why DEEPAVO_BACKEND_AUTO took the CPU backend when it did (the library prints nothing).
/// The string is the odometer's: valid until deepavo_odometer_destroy, never freed by the
/// caller.
///
/// # Safety
/// `odometer` comes from deepavo_odometer_create; `out` is NULL or writable.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_describe(
    odometer: *const DeepavoOdometer,
    out: *mut *const c_char,
) -> DeepavoStatus {
    entry("deepavo_odometer_describe", || {
        let odometer = odometer_ref(odometer)?;
        *out.as_mut().ok_or_else(|| null("out"))? = odometer.description.as_ptr();
        Ok(())
    })
}

/// Destroys an odometer and frees everything it holds. NULL is accepted and does nothing.
///
/// # Safety
/// `odometer` is NULL or comes from deepavo_odometer_create and is not used afterwards.
#[no_mangle]
pub unsafe extern "C" fn deepavo_odometer_destroy(odometer: *mut DeepavoOdometer) -> DeepavoStatus {
    entry("deepavo_odometer_destroy", || {
        if !odometer.is_null() {
            // Refused while another call holds it (freeing it under that call would be a
            // use after free there).
            drop((*odometer).tracker()?);
            drop(Box::from_raw(odometer));
        }
        Ok(())
    })
}
