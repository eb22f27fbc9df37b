//! The two hot convolutions at model shapes, GPU path vs CPU reference:
//! - 9x9 stride 2, 2 -> 64 channels on 47x154 (DeepAVO branch Conv1);
//! - 3x3, 565 -> 128 channels on 96x320 (PWC-Net level-2 decoder at KITTI size).
//!
//! GPU time is one submit of the recorded dispatch plus the wait; the CPU time is the
//! reference `cpu::conv2d` (rayon over output channels).
//! Run: `cargo bench --bench conv` (set DEEPAVO_BENCH_SKIP_CPU_LARGE=1 to skip the slow
//! CPU run of the large conv).

use criterion::{criterion_group, criterion_main, Criterion};
use deepavo::cpu::{self, ConvWeights, Tensor};
use deepavo::gpu::{Engine, GpuConv, GpuTensor, Schedule};
use deepavo::layers::{Activation, Conv2dSpec, Shape3};

fn pseudo_random(n: usize, seed: u32, scale: f32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(2654435761).max(1);
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            (s as f32 / u32::MAX as f32 * 2.0 - 1.0) * scale
        })
        .collect()
}

fn bench_conv(c: &mut Criterion, engine: &Engine, name: &str, in_shape: Shape3, out_c: usize, spec: Conv2dSpec) {
    let k = spec.kernel;
    let input = Tensor::from_vec(in_shape, pseudo_random(in_shape.len(), 1, 1.0));
    let weights = ConvWeights {
        out_channels: out_c,
        in_channels: in_shape.c,
        kernel: k,
        weight: pseudo_random(out_c * in_shape.c * k * k, 2, (3.0 / (in_shape.c * k * k) as f32).sqrt()),
        bias: pseudo_random(out_c, 3, 0.1),
    };
    let out_shape = Shape3::new(out_c, spec.out_size(in_shape.h).unwrap(), spec.out_size(in_shape.w).unwrap());
    let ctx = &engine.ctx;
    let gpu_in = GpuTensor::from_slice(ctx, &input.data, &[in_shape.c, in_shape.h, in_shape.w], "in").unwrap();
    let gpu_out = GpuTensor::from_shape3(ctx, out_shape, "out").unwrap();
    let gpu_w = GpuConv::upload(ctx, &weights, name).unwrap();
    let (dispatch, _) = engine.ops().conv2d(name, &spec, &gpu_w, gpu_in.view(), in_shape, gpu_out.view()).unwrap();
    let mut schedule = Schedule::new();
    schedule.push(dispatch);

    let mut group = c.benchmark_group(name);
    group.sample_size(10);
    group.bench_function(format!("gpu [{}]", ctx.info.name), |b| b.iter(|| schedule.run(ctx).unwrap()));
    let skip_cpu = out_c * in_shape.c > 10_000 && std::env::var_os("DEEPAVO_BENCH_SKIP_CPU_LARGE").is_some();
    if !skip_cpu {
        group.bench_function("cpu reference", |b| b.iter(|| cpu::conv2d(&input, &weights, &spec).unwrap()));
    }
    group.finish();
}

fn convs(c: &mut Criterion) {
    let engine = Engine::new().expect("the conv bench needs a GPU adapter");
    bench_conv(
        c,
        &engine,
        "conv9x9_s2_2to64_47x154",
        Shape3::new(2, 47, 154),
        64,
        Conv2dSpec::new(9, 2, 4, 1, Activation::Relu),
    );
    bench_conv(
        c,
        &engine,
        "conv3x3_565to128_96x320",
        Shape3::new(565, 96, 320),
        128,
        Conv2dSpec::new(3, 1, 1, 1, Activation::LeakyRelu(0.1)),
    );
}

criterion_group!(benches, convs);
criterion_main!(benches);
