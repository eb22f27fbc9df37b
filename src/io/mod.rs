//! File formats: Middlebury `.flo` flow fields, and (in `kitti`) KITTI pose files.

pub mod flo;
pub mod kitti;
