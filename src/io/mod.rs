//! File formats: Middlebury `.flo` flow, KITTI flow PNGs, KITTI pose files, frames
//! (PNG/JPEG), and the flow colour image.

pub mod flo;
pub mod flow_color;
pub mod image;
pub mod kitti;
pub mod kitti_flow;
pub mod npy;
pub mod sequence;
