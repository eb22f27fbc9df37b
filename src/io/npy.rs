//! Minimal NumPy `.npy` (format 1.0) writer for the training exports: little-endian f32 or
//! f64 arrays in C order.

use std::path::Path;

use crate::error::Result;

fn header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_str = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_str}, }}");
    // Magic (6) + version (2) + length (2) + dict + '\n', padded to a multiple of 64.
    let total = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat(total.div_ceil(64) * 64 - total));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    assert_eq!(shape.iter().product::<usize>(), data.len(), "npy shape does not match the data");
    let mut bytes = header("<f4", shape);
    bytes.extend(data.iter().flat_map(|v| v.to_le_bytes()));
    crate::io::write_atomically(path, &bytes)
}

pub fn write_npy_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<()> {
    assert_eq!(shape.iter().product::<usize>(), data.len(), "npy shape does not match the data");
    let mut bytes = header("<f8", shape);
    bytes.extend(data.iter().flat_map(|v| v.to_le_bytes()));
    crate::io::write_atomically(path, &bytes)
}
