//! The pose network per frame at 1226x370: GPU path (one encoder, one submit, 8 bytes
//! read back; the flow already on the GPU as it is after the flow stage) vs the CPU
//! reference. Run: `cargo bench --bench pose`.

use criterion::{criterion_group, criterion_main, Criterion};
use deepavo::cpu::Tensor;
use deepavo::gpu::Engine;
use deepavo::layers::Shape3;
use deepavo::model::pose::{forward_cpu, Attention, FlowSource, PoseConfig, PoseGpu, PoseWeights};

fn pose(c: &mut Criterion) {
    let engine = Engine::new().expect("the pose bench needs a GPU adapter");
    let (h, w) = (370, 1226);
    let mut flow = Tensor::zeros(Shape3::new(2, h, w));
    for y in 0..h {
        for x in 0..w {
            *flow.at_mut(0, y, x) = (x as f32 - 600.0) * 0.03;
            *flow.at_mut(1, y, x) = (y as f32 - 180.0) * 0.03;
        }
    }
    let mut group = c.benchmark_group("pose_1226x370");
    group.sample_size(20);
    for attention in [Attention::Cbam, Attention::None] {
        let config = PoseConfig { input_height: h, input_width: w, attention };
        let weights = PoseWeights::random(config, &[128, 32], 1).unwrap();
        let net = PoseGpu::new(&engine, &weights, FlowSource::Host).unwrap();
        net.run_host(&engine.ctx, &flow.data).unwrap();
        group.bench_function(format!("gpu {} [{}]", attention.name(), engine.ctx.info.name), |b| {
            b.iter(|| net.run(&engine.ctx).unwrap())
        });
        group.bench_function(format!("cpu reference {}", attention.name()), |b| {
            b.iter(|| forward_cpu(&weights, &flow).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, pose);
criterion_main!(benches);
