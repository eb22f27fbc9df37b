//! The streaming pipeline on the GPU: every buffer is created when the odometer is built,
//! so the engine's buffer accounting stays constant over a sequence's frames.

use std::sync::Arc;

use deepavo::gpu::Engine;
use deepavo::io::image::Rgb8;
use deepavo::model::pose::PoseWeights;
use deepavo::pipeline::{flow_config_for, GpuOdometer, Tracker};

#[test]
fn a_gpu_tracker_creates_no_buffer_per_frame() {
    let weights = PoseWeights::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pose_golden_cbam.safetensors"),
    )
    .unwrap();
    let (h, w) = (weights.config.input_height, weights.config.input_width);
    let engine = Arc::new(Engine::new().expect("GPU tests need an adapter (CI installs lavapipe)"));
    let config = flow_config_for(&weights).unwrap();
    let odometer = GpuOdometer::weight_free(engine.clone(), &config, &weights).unwrap();
    let mut tracker = Tracker::new(Box::new(odometer), &weights);
    // A texture sliding 2 px per frame.
    let frame = |t: usize| Rgb8 {
        width: w,
        height: h,
        data: (0..h * w * 3).map(|i| ((((i / 3) % w + 2 * t) * 7) ^ (((i / 3) / w) * 13)) as u8).collect(),
    };
    let mut after = Vec::new();
    for t in 0..24 {
        tracker.push_rgb(&frame(t)).unwrap();
        after.push(engine.ctx.allocated_bytes());
    }
    assert!(after[0] > 0);
    assert!(after.iter().all(|&b| b == after[1]), "GPU buffer bytes after each frame: {after:?}");
    assert!(tracker.pose().translation()[2].abs() > 0.0, "the frames gave no motion");
}
