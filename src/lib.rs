//! deepavo: the DeepAVO monocular visual odometry network on any GPU through hand-written
//! WGSL compute shaders (wgpu), with a plain-Rust CPU reference of every op.

pub mod camera;
pub mod cpu;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod flow;
pub mod gpu;
pub mod io;
pub mod layers;
pub mod model;
pub mod odometry;
pub mod pipeline;
pub mod synth;

pub use error::{Error, Result};
