//! KITTI flow ground truth: 16-bit RGB PNG with u = (R - 2^15) / 64, v = (G - 2^15) / 64
//! and B = 1 where the flow is valid (KITTI 2012/2015 devkit).

use std::path::Path;

use super::flo::FlowField;
use crate::cpu::Tensor;
use crate::error::{Error, Result};
use crate::layers::Shape3;

pub fn read_kitti_flow_png(path: &Path) -> Result<FlowField> {
    let img = crate::io::image::decode_image(path)?;
    let image::DynamicImage::ImageRgb16(rgb) = img else {
        return Err(Error::file(path, "a KITTI flow PNG is 16-bit RGB"));
    };
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let mut flow = Tensor::zeros(Shape3::new(2, h, w));
    let mut valid = vec![false; w * h];
    for (i, px) in rgb.pixels().enumerate() {
        let [r, g, b] = px.0;
        if b > 0 {
            valid[i] = true;
            flow.data[i] = (r as f32 - 32768.0) / 64.0;
            flow.data[w * h + i] = (g as f32 - 32768.0) / 64.0;
        }
    }
    Ok(FlowField { flow, valid })
}
