//! Helpers shared by the integration tests: one GPU engine per test binary, a small
//! deterministic RNG, and tolerance checks that report the worst element.
#![allow(dead_code)]

use std::sync::OnceLock;

use deepavo::cpu::{ConvTransposeWeights, ConvWeights, LinearWeights, Tensor};
use deepavo::gpu::{Dispatch, Engine, GpuTensor, Schedule};
use deepavo::layers::Shape3;

/// The engine shared by all tests of one binary. A missing adapter is a test failure,
/// never a skip: CI must run the GPU tests.
pub fn engine() -> &'static Engine {
    static ENGINE: OnceLock<Engine> = OnceLock::new();
    ENGINE.get_or_init(|| match Engine::new() {
        Ok(e) => e,
        Err(e) => panic!("GPU tests need an adapter (CI installs lavapipe): {e}"),
    })
}

/// A CPU tensor uploaded to the shared engine.
pub fn upload(t: &Tensor) -> GpuTensor {
    GpuTensor::from_slice(&engine().ctx, &t.data, &[t.shape.c, t.shape.h, t.shape.w], "t").unwrap()
}

/// Runs one dispatch on the shared engine and waits for it.
pub fn run(d: Dispatch) {
    let mut s = Schedule::new();
    s.push(d);
    s.run(&engine().ctx).unwrap();
}

/// Frame `k` of a grey 80x48 pattern that moves 2 px to the right per frame, written as
/// `f{k}.png` in `dir`.
pub fn sliding_frame(dir: &std::path::Path, k: u32) -> std::path::PathBuf {
    let path = dir.join(format!("f{k}.png"));
    image::GrayImage::from_fn(80, 48, |x, y| image::Luma([(((x + 2 * k) * 9) ^ (y * 7)) as u8])).save(&path).unwrap();
    path
}

/// splitmix64: deterministic, version-independent random numbers for test inputs.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * ((self.next_u64() >> 40) as f32 / (1u64 << 24) as f32)
    }
    pub fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
    pub fn tensor(&mut self, shape: Shape3, lo: f32, hi: f32) -> Tensor {
        Tensor::from_vec(shape, self.vec(shape.len(), lo, hi))
    }
    pub fn usize(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    /// Weights ~ U(-a, a) with a = gain * sqrt(3 / fan_in): activations keep their scale.
    pub fn conv(&mut self, out_c: usize, in_c: usize, k: usize, gain: f32) -> ConvWeights {
        let a = gain * (3.0 / (in_c * k * k) as f32).sqrt();
        ConvWeights {
            out_channels: out_c,
            in_channels: in_c,
            kernel: k,
            weight: self.vec(out_c * in_c * k * k, -a, a),
            bias: self.vec(out_c, -0.1, 0.1),
        }
    }
    pub fn conv_transpose(&mut self, in_c: usize, out_c: usize, k: usize, gain: f32) -> ConvTransposeWeights {
        let a = gain * (3.0 / (in_c * k * k / 4).max(1) as f32).sqrt();
        ConvTransposeWeights {
            in_channels: in_c,
            out_channels: out_c,
            kernel: k,
            weight: self.vec(in_c * out_c * k * k, -a, a),
            bias: self.vec(out_c, -0.1, 0.1),
        }
    }
    pub fn linear(&mut self, out_f: usize, in_f: usize, gain: f32) -> LinearWeights {
        let a = gain * (3.0 / in_f as f32).sqrt();
        LinearWeights {
            out_features: out_f,
            in_features: in_f,
            weight: self.vec(out_f * in_f, -a, a),
            bias: self.vec(out_f, -0.1, 0.1),
        }
    }
}

/// Asserts |gpu - cpu| <= atol + rtol |cpu| element-wise; the message names the case, the
/// worst element and the tolerance.
#[track_caller]
pub fn assert_close(what: &str, gpu: &[f32], cpu: &[f32], atol: f32, rtol: f32) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: GPU returned {} values, CPU {}", gpu.len(), cpu.len());
    let mut worst = (0usize, 0.0f32, 0.0f32);
    let mut failures = 0usize;
    for (i, (&g, &c)) in gpu.iter().zip(cpu).enumerate() {
        let err = (g - c).abs();
        let allowed = atol + rtol * c.abs();
        // NaN counts as a failure and as the worst element.
        if err.is_nan() || err > allowed {
            failures += 1;
        }
        let excess = if allowed > 0.0 { err / allowed } else { err };
        if excess.is_nan() || excess > worst.1 {
            worst = (i, excess, err);
        }
    }
    assert!(
        failures == 0,
        "{what}: {failures} of {} values outside |gpu - cpu| <= {atol:e} + {rtol:e} |cpu|; worst at {}: gpu {} cpu {} (err {:e})",
        gpu.len(),
        worst.0,
        gpu[worst.0],
        cpu[worst.0],
        worst.2
    );
}

/// Named f32 tensors as a weights file holds them: (name, shape, values).
pub type Named = Vec<(String, Vec<usize>, Vec<f32>)>;

/// Serializes `tensors` + `meta` as "bad.safetensors" and returns the loader's error
/// message; panics if the loader accepts the file.
pub fn loader_error<T>(
    tensors: &Named,
    meta: &std::collections::HashMap<String, String>,
    load: impl Fn(&[u8], &std::path::Path) -> deepavo::Result<T>,
) -> String {
    let bytes = deepavo::model::serialize(tensors, meta.clone(), deepavo::model::StoredDtype::F32).unwrap();
    match load(&bytes, std::path::Path::new("bad.safetensors")) {
        Ok(_) => panic!("the loader accepted an invalid file"),
        Err(e) => e.to_string(),
    }
}

/// Asserts a loader error mentions every part and names the file.
#[track_caller]
pub fn assert_mentions(err: &str, parts: &[&str]) {
    for p in parts {
        assert!(err.contains(p), "error does not mention '{p}': {err}");
    }
    assert!(err.contains("bad.safetensors"), "error does not name the file: {err}");
}

/// `deepavo ARGS`: the binary under test, run to completion.
pub fn deepavo(args: &[&std::ffi::OsStr]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_deepavo")).args(args).output().unwrap()
}

/// An argument for `deepavo`.
pub fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

/// The stdout of a command that must succeed (its stderr in the panic otherwise).
pub fn ok(out: &std::process::Output) -> String {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout.clone()).unwrap()
}

/// `deepavo eval --gt GT --est EST --json`, parsed.
pub fn eval_json(gt: &std::path::Path, est: &std::path::Path) -> serde_json::Value {
    let out = deepavo(&[os("eval"), os("--gt"), gt.as_os_str(), os("--est"), est.as_os_str(), os("--json")]);
    serde_json::from_str(&ok(&out)).unwrap()
}
