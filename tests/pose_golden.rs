//! Cross-implementation golden test: a committed CBAM model with batch-norm tensors (f16
//! storage), a flow and the output of the independent numpy reference
//! (`training/make_pose_golden.py`, float64), matched by the Rust CPU reference and the GPU
//! path within 1e-4 relative.

mod common;

use std::path::Path;

use deepavo::io::flo::read_flo;
use deepavo::model::pose::{forward_cpu, FlowSource, PoseGpu, PoseWeights};

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

#[test]
fn rust_cpu_and_gpu_match_the_numpy_reference() {
    let weights = PoseWeights::load(&data("pose_golden_cbam.safetensors")).unwrap();
    let flow = read_flo(&data("pose_golden_flow.flo")).unwrap().flow;
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("pose_golden_expected.json")).unwrap()).unwrap();
    let want = [expected["delta_p_m"].as_f64().unwrap(), expected["delta_phi_rad"].as_f64().unwrap()];

    let cpu = forward_cpu(&weights, &flow).unwrap();
    let e = common::engine();
    let net = PoseGpu::new(e, &weights, FlowSource::Host).unwrap();
    let gpu = net.run_host(&e.ctx, &flow.data).unwrap();
    for (path, got) in [("cpu", cpu), ("gpu", gpu)] {
        for (name, g, w) in [("delta_p", got.delta_p_m, want[0]), ("delta_phi", got.delta_phi_rad, want[1])] {
            let rel = (g as f64 - w).abs() / w.abs();
            assert!(rel <= 1e-4, "{path} {name}: {g} vs numpy {w} (relative error {rel:e} > 1e-4)");
        }
    }
}
