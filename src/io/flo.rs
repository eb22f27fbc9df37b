//! Middlebury `.flo` optical flow files: little-endian f32 tag 202021.25 ("PIEH"), i32
//! width, i32 height, then H*W interleaved (u, v) f32 pairs, row-major. Ground-truth files
//! mark unknown flow with |value| > 1e9.

use std::path::Path;

use crate::cpu::Tensor;
use crate::error::{Error, Result};
use crate::layers::Shape3;

const TAG: f32 = 202021.25;
/// Values above this (in magnitude) mean "unknown flow".
pub const UNKNOWN_THRESHOLD: f32 = 1e9;
/// What this crate writes for unknown flow.
pub const UNKNOWN_VALUE: f32 = 1e10;

/// A dense flow field: planar 2 x H x W tensor (u right, v down, pixels) and a validity
/// mask (false where the file marks the flow unknown or non-finite).
#[derive(Debug, Clone, PartialEq)]
pub struct FlowField {
    pub flow: Tensor,
    pub valid: Vec<bool>,
}

impl FlowField {
    pub fn width(&self) -> usize {
        self.flow.shape.w
    }
    pub fn height(&self) -> usize {
        self.flow.shape.h
    }
    /// A fully valid field.
    pub fn from_tensor(flow: Tensor) -> Self {
        let n = flow.shape.plane();
        FlowField { flow, valid: vec![true; n] }
    }
}

/// Reads a `.flo` file.
pub fn read_flo(path: &Path) -> Result<FlowField> {
    use std::io::Read;
    let meta = crate::io::require_regular_file(path, "a .flo flow file")?;
    // The header first: a foreign or oversized file is refused without reading its body.
    let mut header = [0u8; 12];
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    if meta.len() < 12 || f.read_exact(&mut header).is_err() {
        return Err(Error::file(path, format!("not a .flo file: {} bytes, the header alone is 12", meta.len())));
    }
    let (w, h) = decode_header(&header).map_err(|m| Error::file(path, m))?;
    let expected = 12 + 8 * (w * h) as u64;
    if meta.len() != expected {
        return Err(Error::file(path, format!("{w}x{h} .flo needs {expected} bytes, file has {}", meta.len())));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_flo(&bytes).map_err(|m| Error::file(path, m))
}

/// The size in a `.flo` header (tag and dimensions), within the frame bounds.
fn decode_header(bytes: &[u8; 12]) -> std::result::Result<(usize, usize), String> {
    let f32_at = |i: usize| f32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let i32_at = |i: usize| i32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    if f32_at(0) != TAG {
        return Err(format!("not a .flo file: tag {:?} (expected \"PIEH\")", &bytes[0..4]));
    }
    let (w, h) = (i32_at(4), i32_at(8));
    let side = crate::layers::MAX_FRAME_SIDE as i32;
    if w <= 0 || h <= 0 || w > side || h > side || (w as usize) * (h as usize) > crate::layers::MAX_FRAME_PIXELS {
        return Err(format!(
            "invalid .flo size {w}x{h}: expected 1 to {side} per side and at most {} pixels",
            crate::layers::MAX_FRAME_PIXELS
        ));
    }
    Ok((w as usize, h as usize))
}

/// Decodes `.flo` bytes (the inverse of `encode_flo`); the error says what is wrong. The
/// size in the header must match the byte count before anything is allocated.
pub fn decode_flo(bytes: &[u8]) -> std::result::Result<FlowField, String> {
    if bytes.len() < 12 {
        return Err(format!("not a .flo file: {} bytes, the header alone is 12", bytes.len()));
    }
    let f32_at = |i: usize| f32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let (w, h) = decode_header(bytes[..12].try_into().expect("12 bytes"))?;
    let expected = 12 + w * h * 8;
    if bytes.len() != expected {
        return Err(format!("{w}x{h} .flo needs {expected} bytes, file has {}", bytes.len()));
    }
    let mut flow = Tensor::zeros(Shape3::new(2, h, w));
    let mut valid = vec![true; w * h];
    for (i, known_at) in valid.iter_mut().enumerate() {
        let (u, v) = (f32_at(12 + 8 * i), f32_at(16 + 8 * i));
        let known = u.is_finite() && v.is_finite() && u.abs() <= UNKNOWN_THRESHOLD && v.abs() <= UNKNOWN_THRESHOLD;
        *known_at = known;
        flow.data[i] = if known { u } else { 0.0 };
        flow.data[w * h + i] = if known { v } else { 0.0 };
    }
    Ok(FlowField { flow, valid })
}

/// Encodes a flow field as `.flo` bytes; invalid pixels are written as 1e10.
pub fn encode_flo(field: &FlowField) -> Vec<u8> {
    let (w, h) = (field.width(), field.height());
    let mut out = Vec::with_capacity(12 + w * h * 8);
    out.extend_from_slice(&TAG.to_le_bytes());
    out.extend_from_slice(&(w as i32).to_le_bytes());
    out.extend_from_slice(&(h as i32).to_le_bytes());
    for i in 0..w * h {
        let (u, v) = if field.valid[i] {
            (field.flow.data[i], field.flow.data[w * h + i])
        } else {
            (UNKNOWN_VALUE, UNKNOWN_VALUE)
        };
        out.extend_from_slice(&u.to_le_bytes());
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Writes a `.flo` file (to a temporary name first, so a failure never leaves a truncated file).
pub fn write_flo(path: &Path, field: &FlowField) -> Result<()> {
    super::write_atomically(path, &encode_flo(field))
}
