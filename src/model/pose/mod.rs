//! The DeepAVO pose network: four quadrant branches (GAP, Conv1 9x9 + CBAM + Avgpool1,
//! Conv2 3x3 + CBAM + Avgpool2), concatenated features, fully connected head -> (Δp, Δφ).
//! `weights_format/README.md` is the normative description of the file and conventions.

mod cpu;
mod geometry;
mod gpu;
mod weights;

pub use cpu::{features_cpu as forward_features_cpu, forward_cpu, forward_from_quadrants_cpu, quadrant_features_cpu};
pub use geometry::{BranchGeometry, PoseGeometry, CONV1, CONV2, GAP, POOL1, POOL2};
pub use gpu::{FlowSource, PoseGpu};
pub use weights::{Attention, BranchWeights, PoseConfig, PoseWeights, MANIFEST, SHIPPED_WEIGHTS, SHIPPED_WEIGHTS_NAME};

/// The network's output for one frame pair.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PoseOutput {
    /// Distance travelled between the two frames (m).
    pub delta_p_m: f32,
    /// Yaw change between the two frames (rad).
    pub delta_phi_rad: f32,
}
