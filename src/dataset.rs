//! Training exports: per frame pair of a KITTI-layout sequence, the four GAP-pooled flow
//! quadrants (all the pose network sees of the flow, 16x smaller than the flow itself;
//! `forward_from_quadrants_cpu` on them equals `forward_cpu` on the flow) and the targets
//! (Δp, Δφ) from the ground-truth poses (Eq. 16-17).
//!
//! The flow is the engine's own weight-free front end (`FlowConfig`: dense inverse search
//! by default), on the GPU or on its CPU backend (the same algorithm, matched in the tests;
//! on a machine without a real GPU the CPU backend is the faster of the two).

use rayon::prelude::*;

use crate::cpu;
use crate::error::{Error, Result};
use crate::flow::{grey_from_pixels, FlowConfig};
use crate::gpu::{Engine, GpuTensor, Schedule};
use crate::io::image::{load_rgb8, resize_rgb8};
use crate::io::kitti::read_poses;
use crate::io::sequence::Sequence;
use crate::model::pose::{PoseGeometry, GAP};
use crate::odometry::targets_from_poses;

/// What one sequence exports.
pub struct SequenceFeatures {
    /// [pairs, gap_len], row-major.
    pub quadrants: Vec<f32>,
    pub pairs: usize,
    pub gap_len: usize,
    /// [pairs, 2] = (Δp, Δφ), when the sequence has ground truth.
    pub targets: Option<Vec<f64>>,
}

fn load_frame(
    path: &std::path::Path,
    width: usize,
    height: usize,
    first: &mut Option<(usize, usize)>,
) -> Result<Vec<u8>> {
    let img = load_rgb8(path)?;
    if let Some(size) = *first {
        if size != (img.width, img.height) {
            return Err(Error::file(
                path,
                format!("is {}x{}, the first frame is {}x{}", img.width, img.height, size.0, size.1),
            ));
        }
    }
    *first = Some((img.width, img.height));
    Ok(resize_rgb8(&img, width, height).data)
}

/// Flow + quadrant pooling for every pair of `seq` at the model input size.
pub fn export_sequence(
    seq: &Sequence,
    height: usize,
    width: usize,
    flow: &FlowConfig,
    engine: Option<&Engine>,
    stride: usize,
    mut progress: impl FnMut(usize, usize),
) -> Result<SequenceFeatures> {
    if stride == 0 {
        return Err(Error::Invalid("frame stride must be at least 1".into()));
    }
    // Frame subsampling (the paper's HighSpeed+): every stride-th frame, as if driven
    // stride times faster.
    let mut seq = seq.clone();
    seq.frames = seq.frames.iter().step_by(stride).cloned().collect();
    let seq = &seq;
    let geometry = PoseGeometry::new(height, width)?;
    let n = seq.frames.len();
    if n < 2 {
        return Err(Error::file(&seq.image_dir, "a sequence needs at least 2 frames"));
    }
    let pairs = n - 1;
    let mut quadrants = vec![0.0f32; pairs * geometry.gap_len];
    match engine {
        Some(engine) => {
            let mut stage = flow.gpu_stage(engine, width, height, 3)?;
            let pooled = GpuTensor::zeros(&engine.ctx, &[geometry.gap_len], "dataset.quadrants")?;
            let mut pool = Schedule::new();
            pool.push(engine.ops().quadrant_pool(
                "dataset.quadrant_pool",
                &GAP,
                stage.flow(),
                height,
                width,
                pooled.view(),
            )?);
            let mut first = None;
            for (i, path) in seq.frames.iter().enumerate() {
                let rgb = load_frame(path, width, height, &mut first)?;
                let mut encoder = engine.ctx.device.create_command_encoder(&Default::default());
                let has_flow = stage.encode_frame(&engine.ctx, &mut encoder, &rgb)?;
                if has_flow {
                    pool.encode(&mut encoder);
                }
                engine.ctx.queue.submit([encoder.finish()]);
                if has_flow {
                    let row = pooled.download(&engine.ctx)?;
                    quadrants[(i - 1) * geometry.gap_len..i * geometry.gap_len].copy_from_slice(&row);
                }
                progress(i + 1, n);
            }
        }
        None => {
            // Frames in chunks: pyramids in parallel, then the chunk's pairs in parallel.
            let chunk = 32;
            let mut previous = None;
            let mut first = None;
            let mut start = 0;
            while start < n {
                let end = (start + chunk).min(n);
                let frames: Vec<Vec<u8>> = seq.frames[start..end]
                    .iter()
                    .map(|p| load_frame(p, width, height, &mut first))
                    .collect::<Result<_>>()?;
                let pyramids = frames
                    .par_iter()
                    .map(|rgb| flow.frame_pyramid_cpu(&grey_from_pixels(rgb, width, height, 3)?))
                    .collect::<Result<Vec<_>>>()?;
                let mut all = Vec::with_capacity(pyramids.len() + 1);
                if let Some(p) = previous.take() {
                    all.push(p);
                }
                let offset = start - (all.len());
                all.extend(pyramids);
                let rows = (1..all.len())
                    .into_par_iter()
                    .map(|k| {
                        let f = flow.flow_cpu(&all[k - 1], &all[k])?;
                        Ok(cpu::quadrant_pool(&f, &GAP)?.iter().flat_map(|q| q.data.clone()).collect::<Vec<f32>>())
                    })
                    .collect::<Result<Vec<_>>>()?;
                for (k, row) in rows.into_iter().enumerate() {
                    let pair = offset + k;
                    quadrants[pair * geometry.gap_len..(pair + 1) * geometry.gap_len].copy_from_slice(&row);
                }
                previous = all.pop();
                start = end;
                progress(end, n);
            }
        }
    }
    let targets = match &seq.ground_truth {
        None => None,
        Some(p) => {
            let poses: Vec<_> = read_poses(p)?.into_iter().step_by(stride).collect();
            if poses.len() < n {
                return Err(Error::file(p, format!("{} poses for {n} frames", poses.len())));
            }
            Some(targets_from_poses(&poses[..n]).iter().flat_map(|s| [s.delta_p, s.delta_phi]).collect())
        }
    };
    Ok(SequenceFeatures { quadrants, pairs, gap_len: geometry.gap_len, targets })
}
