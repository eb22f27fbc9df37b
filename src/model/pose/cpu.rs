//! The pose network on the CPU reference ops: the oracle for the GPU path and the
//! fallback backend without an adapter.

use super::geometry::{PoseGeometry, CONV1, CONV2, GAP, POOL1, POOL2};
use super::{PoseOutput, PoseWeights};
use crate::cpu::{self, Tensor};
use crate::error::{Error, Result};
use crate::layers::Activation;
use rayon::prelude::*;

/// Runs the network on one 2 x H x W flow field (H, W = the model's input size).
pub fn forward_cpu(w: &PoseWeights, flow: &Tensor) -> Result<PoseOutput> {
    crate::cpu::on_worker(|| head_cpu(w, features_cpu(w, flow)?))
}

/// The four GAP-pooled quadrants, concatenated in the layout of
/// `layers::quadrant_pool_layout`: everything of the flow the rest of the network sees.
/// (The training set stores these instead of full flow fields.)
pub fn quadrant_features_cpu(w: &PoseWeights, flow: &Tensor) -> Result<Vec<f32>> {
    let (h, wd) = (w.config.input_height, w.config.input_width);
    if flow.shape.c != 2 || flow.shape.h != h || flow.shape.w != wd {
        return Err(Error::shape(format!("pose network takes a 2x{h}x{wd} flow, got {}", flow.shape)));
    }
    Ok(cpu::quadrant_pool(flow, &GAP)?.iter().flat_map(|q| q.data.iter().copied()).collect())
}

/// Runs the network from the GAP-pooled quadrants (`quadrant_features_cpu`).
pub fn forward_from_quadrants_cpu(w: &PoseWeights, pooled: &[f32]) -> Result<PoseOutput> {
    let geometry = PoseGeometry::new(w.config.input_height, w.config.input_width)?;
    if pooled.len() != geometry.gap_len {
        return Err(Error::shape(format!("{} pooled values, the network takes {}", pooled.len(), geometry.gap_len)));
    }
    let quadrants: Vec<Tensor> = geometry
        .branches
        .iter()
        .map(|b| Tensor::from_vec(b.gap, pooled[b.gap_offset..b.gap_offset + b.gap.len()].to_vec()))
        .collect();
    head_cpu(w, branch_features(w, &quadrants)?)
}

fn head_cpu(w: &PoseWeights, features: Vec<f32>) -> Result<PoseOutput> {
    let mut x = features;
    for (i, layer) in w.head.iter().enumerate() {
        let act = if i + 1 == w.head.len() { Activation::None } else { Activation::Relu };
        x = cpu::linear(&x, layer, act)?;
    }
    Ok(PoseOutput { delta_p_m: x[0], delta_phi_rad: x[1] })
}

/// The concatenated branch features [X^TL, X^TR, X^BL, X^BR], X^i = Vec(FE1) ⊕ Vec(FE2).
pub fn features_cpu(w: &PoseWeights, flow: &Tensor) -> Result<Vec<f32>> {
    let (h, wd) = (w.config.input_height, w.config.input_width);
    if flow.shape.c != 2 || flow.shape.h != h || flow.shape.w != wd {
        return Err(Error::shape(format!("pose network takes a 2x{h}x{wd} flow, got {}", flow.shape)));
    }
    let geometry = PoseGeometry::new(h, wd)?;
    let features = branch_features(w, &cpu::quadrant_pool(flow, &GAP)?)?;
    debug_assert_eq!(features.len(), geometry.feature_len);
    Ok(features)
}

fn branch_features(w: &PoseWeights, quadrants: &[Tensor]) -> Result<Vec<f32>> {
    // The four branches are independent: one rayon task each.
    let per_branch: Vec<Result<Vec<f32>>> = w
        .branches
        .par_iter()
        .zip(quadrants.par_iter())
        .map(|(branch, quadrant)| {
            let x = cpu::conv2d(quadrant, &branch.conv1, &CONV1)?;
            let x = attend(&x, branch.gate1.as_ref(), branch.spatial1.as_ref())?;
            let fe1 = cpu::avg_pool2d(&x, &POOL1)?;
            let y = cpu::conv2d(&fe1, &branch.conv2, &CONV2)?;
            let y = attend(&y, branch.gate2.as_ref(), branch.spatial2.as_ref())?;
            let fe2 = cpu::avg_pool2d(&y, &POOL2)?;
            Ok([fe1.data, fe2.data].concat())
        })
        .collect();
    let mut features = Vec::new();
    for f in per_branch {
        features.extend_from_slice(&f?);
    }
    Ok(features)
}

/// CBAM: channel gate then spatial gate; either may be absent (SE: no spatial; none: neither).
fn attend(
    x: &Tensor,
    gate: Option<&cpu::ChannelGateWeights>,
    spatial: Option<&cpu::SpatialGateWeights>,
) -> Result<Tensor> {
    let x = match gate {
        Some(g) => cpu::cbam_channel_gate(x, g)?,
        None => x.clone(),
    };
    match spatial {
        Some(s) => cpu::cbam_spatial_gate(&x, s),
        None => Ok(x),
    }
}
