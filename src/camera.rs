//! Cameras and the resampling of a frame into the camera a pose model was trained for.
//!
//! The pose network learned the flow of one virtual pinhole camera (the generator's
//! intrinsics at the model's input size). A frame from another calibrated camera is mapped
//! into that camera before the flow: every output pixel's ray through the virtual camera is
//! projected into the real one (its radial-tangential distortion applied, as OpenCV's
//! `initUndistortRectifyMap` does) and the frame is sampled there (`CameraMap`, then
//! `cpu::camera_remap` or the `camera_remap` shader). Rays that leave the real image take
//! its nearest edge pixel (padding); parts of the real image outside the virtual one are
//! cropped. What this cannot change is where the camera sits: its height above the road and
//! its pitch set the metric scale of the flow the network reads.

use std::path::Path;

use crate::error::{Error, Result};
use crate::synth::Intrinsics;

/// Radial-tangential (OpenCV "plumb_bob") distortion: k1, k2, p1, p2, k3.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    pub fn is_none(&self) -> bool {
        *self == Distortion::default()
    }

    /// The distorted normalised coordinates of the undistorted (x, y).
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        (
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }
}

/// A calibrated camera: its pinhole intrinsics with the image size (the generator's type,
/// read through `Deref`: `camera.fx`) and its lens distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
}

impl std::ops::Deref for Camera {
    type Target = Intrinsics;
    fn deref(&self) -> &Intrinsics {
        &self.intrinsics
    }
}

impl Camera {
    /// A camera whose values are checked: focal lengths positive, everything finite, the
    /// size non-zero. `source` names where the values came from, for the error.
    pub fn new(
        (width, height): (usize, usize),
        [fx, fy, cx, cy]: [f64; 4],
        distortion: Distortion,
        source: &str,
    ) -> Result<Camera> {
        let d = distortion;
        let named = [("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)];
        let coefficients = [("k1", d.k1), ("k2", d.k2), ("p1", d.p1), ("p2", d.p2), ("k3", d.k3)];
        for (name, v) in named.iter().chain(&coefficients) {
            if !v.is_finite() {
                return Err(Error::Invalid(format!("{source}: camera {name} = {v} is not a finite number")));
            }
        }
        for (name, v) in [("fx", fx), ("fy", fy)] {
            if v <= 0.0 {
                return Err(Error::Invalid(format!("{source}: camera {name} = {v}, expected a focal length > 0 px")));
            }
        }
        if width == 0 || height == 0 {
            return Err(Error::Invalid(format!("{source}: camera image size {width}x{height}")));
        }
        Ok(Camera { intrinsics: Intrinsics { width, height, fx, fy, cx, cy }, distortion })
    }

    /// The generator's camera (KITTI 04-10 intrinsics) at `width` x `height`: the camera of
    /// a model trained on `deepavo synth` frames of that size.
    pub fn synthetic(width: usize, height: usize) -> Camera {
        Camera { intrinsics: Intrinsics::kitti(width, height), distortion: Distortion::default() }
    }

    pub fn describe(&self) -> String {
        let d = if self.distortion.is_none() { String::new() } else { ", with distortion".to_string() };
        format!(
            "fx {:.1}, fy {:.1}, cx {:.1}, cy {:.1} at {}x{} ({:.0} deg wide{d})",
            self.fx,
            self.fy,
            self.cx,
            self.cy,
            self.width,
            self.height,
            self.fov_deg().0
        )
    }

    /// The same view at `width` x `height` (`Intrinsics::scaled_to`), the lens unchanged.
    pub fn scaled_to(&self, width: usize, height: usize) -> Camera {
        Camera { intrinsics: self.intrinsics.scaled_to(width, height), distortion: self.distortion }
    }

    /// Whether frames of `self` are already frames of `other` (same size and intrinsics to
    /// 1e-6 px, no distortion): resampling would be the identity.
    pub fn same_as(&self, other: &Camera) -> bool {
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-6;
        self.width == other.width
            && self.height == other.height
            && close(self.fx, other.fx)
            && close(self.fy, other.fy)
            && close(self.cx, other.cx)
            && close(self.cy, other.cy)
            && self.distortion.is_none()
            && other.distortion.is_none()
    }
}

/// A camera calibration as it is given, before the frames' size is known: intrinsics in
/// pixels of the frames, the distortion, the size it is for when it says (a bag's
/// CameraInfo), and where it came from (for messages).
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub intrinsics: [f64; 4],
    pub distortion: Distortion,
    pub size: Option<(usize, usize)>,
    pub source: String,
}

impl Calibration {
    /// Checked values (as `Camera::new` checks them).
    pub fn new(
        intrinsics: [f64; 4],
        distortion: Distortion,
        size: Option<(usize, usize)>,
        source: String,
    ) -> Result<Calibration> {
        Camera::new(size.unwrap_or((1, 1)), intrinsics, distortion, &source)?;
        Ok(Calibration { intrinsics, distortion, size, source })
    }

    /// `fx,fy,cx,cy` or `fx,fy,cx,cy,k1,k2,p1,p2[,k3]` (pixels of the frames), the
    /// `--camera` flag; `source` names it in errors.
    pub fn parse(text: &str, source: &str) -> Result<Calibration> {
        let values: Vec<f64> = text
            .split(',')
            .map(|v| {
                v.trim().parse::<f64>().map_err(|_| {
                    Error::Invalid(format!(
                        "{source} '{text}': '{}' is not a number (expected fx,fy,cx,cy[,k1,k2,p1,p2[,k3]])",
                        v.trim()
                    ))
                })
            })
            .collect::<Result<_>>()?;
        let distortion = match values.len() {
            4 => Distortion::default(),
            8 | 9 => Distortion {
                k1: values[4],
                k2: values[5],
                p1: values[6],
                p2: values[7],
                k3: values.get(8).copied().unwrap_or(0.0),
            },
            n => {
                return Err(Error::Invalid(format!(
                    "{source} '{text}': {n} numbers, expected 4 (fx,fy,cx,cy) or 8 to 9 (and k1,k2,p1,p2[,k3])"
                )))
            }
        };
        Calibration::new([values[0], values[1], values[2], values[3]], distortion, None, format!("{source} {text}"))
    }

    /// The projection matrix `name` (P0..P3) of a KITTI `calib.txt`: a rectified pinhole
    /// camera.
    pub fn from_kitti_calib(path: &Path, name: &str) -> Result<Calibration> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let prefix = format!("{name}:");
        let line = text.lines().find(|l| l.trim_start().starts_with(&prefix)).ok_or_else(|| {
            Error::file(path, format!("no {name}: line (the projection matrix of the frames' camera)"))
        })?;
        let values: Vec<f64> = line.trim_start()[prefix.len()..]
            .split_whitespace()
            .map(|v| v.parse::<f64>().map_err(|_| Error::file(path, format!("{name}: '{v}' is not a number"))))
            .collect::<Result<_>>()?;
        if values.len() != 12 {
            return Err(Error::file(
                path,
                format!("{name}: {} numbers, expected the 12 of a 3x4 matrix", values.len()),
            ));
        }
        // P = K [R | t], K = [fx 0 cx; 0 fy cy; 0 0 1] for a rectified camera.
        if values[1] != 0.0 || values[4] != 0.0 || values[8] != 0.0 || values[9] != 0.0 || values[10] != 1.0 {
            return Err(Error::file(
                path,
                format!("{name}: not a rectified pinhole projection [fx 0 cx; 0 fy cy; 0 0 1]"),
            ));
        }
        let source = format!("{} ({name})", path.display());
        Calibration::new([values[0], values[5], values[2], values[6]], Distortion::default(), None, source)
    }

    /// The camera of frames of `size`: an error when the calibration is for another size.
    pub fn camera(&self, size: (usize, usize)) -> Result<Camera> {
        if let Some(own) = self.size.filter(|&own| own != size) {
            return Err(Error::Invalid(format!(
                "{}: the calibration is for {}x{} frames, the frames are {}x{}",
                self.source, own.0, own.1, size.0, size.1
            )));
        }
        Camera::new(size, self.intrinsics, self.distortion, &self.source)
    }
}

/// Where each pixel of the target camera samples the source frame: `samples` points per
/// pixel (a `side` x `side` grid over the pixel, so a larger source is averaged, not
/// aliased), as (x, y) source pixel coordinates clamped into the source image.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraMap {
    pub source: Camera,
    pub target: Camera,
    /// Samples per pixel along each axis.
    pub side: usize,
    /// 2 * side^2 coordinates per target pixel, pixel-major (x0, y0, x1, y1, ...).
    pub coords: Vec<f32>,
}

impl CameraMap {
    /// The most samples per axis (so 36 per pixel).
    pub const MAX_SIDE: usize = 6;

    /// The map from `source` frames into `target` (undistorted) frames.
    pub fn new(source: &Camera, target: &Camera) -> Result<CameraMap> {
        if !target.distortion.is_none() {
            return Err(Error::Invalid("the target camera of a resampling must have no distortion".into()));
        }
        // Source pixels per target pixel at the centre, the larger axis: that many samples
        // per axis average the source's pixels under each target pixel.
        let scale = (source.fx / target.fx).max(source.fy / target.fy);
        let side = (scale.ceil() as usize).clamp(1, Self::MAX_SIDE);
        let mut coords = Vec::with_capacity(target.width * target.height * side * side * 2);
        let (w, h) = (source.width as f64, source.height as f64);
        for v in 0..target.height {
            for u in 0..target.width {
                for sy in 0..side {
                    for sx in 0..side {
                        let tu = u as f64 + (sx as f64 + 0.5) / side as f64 - 0.5;
                        let tv = v as f64 + (sy as f64 + 0.5) / side as f64 - 0.5;
                        let (su, sv) = source_point(source, target, tu, tv);
                        coords.push(su.clamp(0.0, w - 1.0) as f32);
                        coords.push(sv.clamp(0.0, h - 1.0) as f32);
                    }
                }
            }
        }
        Ok(CameraMap { source: *source, target: *target, side, coords })
    }

    /// Share of the target's pixels whose centre ray falls inside the source image (the
    /// rest is padding).
    pub fn coverage(&self) -> f64 {
        let (w, h) = (self.source.width as f64, self.source.height as f64);
        let mut inside = 0usize;
        for v in 0..self.target.height {
            for u in 0..self.target.width {
                let (su, sv) = source_point(&self.source, &self.target, u as f64, v as f64);
                if (-0.5..w - 0.5).contains(&su) && (-0.5..h - 0.5).contains(&sv) {
                    inside += 1;
                }
            }
        }
        inside as f64 / (self.target.width * self.target.height) as f64
    }
}

/// Where point (u, v) of the (pinhole) target camera's image lies in the source camera's:
/// its ray through the target, distorted by the source's lens, projected by the source.
fn source_point(source: &Camera, target: &Camera, u: f64, v: f64) -> (f64, f64) {
    let (x, y) = ((u - target.cx) / target.fx, (v - target.cy) / target.fy);
    let (xd, yd) = source.distortion.apply(x, y);
    (source.fx * xd + source.cx, source.fy * yd + source.cy)
}
