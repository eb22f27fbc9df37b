//! The CPU reference: one plain function per op, written for obvious correctness and
//! independently of the shaders. It is the oracle every GPU test compares against, and the
//! fallback backend when no GPU adapter exists.
//!
//! All feature maps are batch-1 CHW `Tensor`s; weights use PyTorch layouts.

mod camera_ops;
mod dis_ops;
mod flow_ops;
mod ops;
pub use camera_ops::*;
pub use dis_ops::*;
pub use flow_ops::*;
pub use ops::*;

/// Runs `work` on one of rayon's worker threads (directly when already on one). A group of
/// ops (a frame's flow, the pose network) goes through this once, so that each op's
/// parallel loop starts on a worker: called from any other thread, every loop would be
/// handed to the pool and waited for, a thread wake-up per op (`perf stat` of `deepavo run`
/// at 614x186: 21,681 context switches for 150 frames, 3,560 with this).
pub fn on_worker<T: Send>(work: impl FnOnce() -> T + Send) -> T {
    rayon::scope(|_| work())
}

/// `lerp2` of vectors of samples in AVX2: (1 - ay) ((1 - ax) a + ax b) + ay ((1 - ax) c +
/// ax d), the weights given as `[1 - ax, ax]` and `[1 - ay, ay]` (one per lane or the same
/// in all), the scalar expression's operations in its order (no fused multiply-add), so
/// each lane equals the scalar `lerp2` of its samples.
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn lerp2_avx2(
    [a, b, c, d]: [std::arch::x86_64::__m256; 4],
    [bx, ax]: [std::arch::x86_64::__m256; 2],
    [by, ay]: [std::arch::x86_64::__m256; 2],
) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let upper = _mm256_add_ps(_mm256_mul_ps(bx, a), _mm256_mul_ps(ax, b));
    let lower = _mm256_add_ps(_mm256_mul_ps(bx, c), _mm256_mul_ps(ax, d));
    _mm256_add_ps(_mm256_mul_ps(by, upper), _mm256_mul_ps(ay, lower))
}

/// Lets the process keep the memory it frees for its next allocations (glibc on Linux;
/// elsewhere nothing). By default glibc maps every block over 128 KiB afresh and hands
/// freed memory at the top of a heap back to the system, so every frame of the CPU
/// backend, whose ops allocate their outputs, page-faults its large buffers in again:
/// about 320 faults per 614x186 flow pair (`perf stat -e page-faults deepavo flow A B
/// --repeat N`), about 10 with this. Process-wide, so the `deepavo` command and the benchmarks
/// call it, and a program that embeds the library may call it once at start; the cost is
/// that the process keeps its peak memory (up to 256 MiB freed) instead of returning it.
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes two of the allocator's thresholds (blocks up to 32 MiB
    // come from the heaps, up to 256 MiB freed at a heap's top stay mapped).
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

use crate::layers::Shape3;

/// A CHW float tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Shape3,
    pub data: Vec<f32>,
}

impl Tensor {
    pub fn zeros(shape: Shape3) -> Self {
        Tensor { shape, data: vec![0.0; shape.len()] }
    }
    pub fn from_vec(shape: Shape3, data: Vec<f32>) -> Self {
        assert_eq!(shape.len(), data.len(), "tensor data does not match shape {shape}");
        Tensor { shape, data }
    }
    #[inline]
    pub fn at(&self, c: usize, y: usize, x: usize) -> f32 {
        self.data[(c * self.shape.h + y) * self.shape.w + x]
    }
    #[inline]
    pub fn at_mut(&mut self, c: usize, y: usize, x: usize) -> &mut f32 {
        let i = (c * self.shape.h + y) * self.shape.w + x;
        &mut self.data[i]
    }
    /// Channels `start..start + count` as a new tensor.
    pub fn channels(&self, start: usize, count: usize) -> Tensor {
        let p = self.shape.plane();
        Tensor::from_vec(
            Shape3::new(count, self.shape.h, self.shape.w),
            self.data[start * p..(start + count) * p].to_vec(),
        )
    }
    /// Concatenates along channels (all inputs share H and W).
    pub fn concat(parts: &[&Tensor]) -> Tensor {
        let (h, w) = (parts[0].shape.h, parts[0].shape.w);
        let mut data = Vec::new();
        let mut c = 0;
        for t in parts {
            assert_eq!((t.shape.h, t.shape.w), (h, w), "concat of tensors with different sizes");
            data.extend_from_slice(&t.data);
            c += t.shape.c;
        }
        Tensor::from_vec(Shape3::new(c, h, w), data)
    }
}

/// Convolution weights in PyTorch layout [out, in, k, k] plus bias [out].
#[derive(Debug, Clone, PartialEq)]
pub struct ConvWeights {
    pub out_channels: usize,
    pub in_channels: usize,
    pub kernel: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl ConvWeights {
    #[inline]
    pub fn at(&self, o: usize, i: usize, ky: usize, kx: usize) -> f32 {
        self.weight[((o * self.in_channels + i) * self.kernel + ky) * self.kernel + kx]
    }
}

/// Transposed-convolution weights in PyTorch layout [in, out, k, k] plus bias [out].
#[derive(Debug, Clone, PartialEq)]
pub struct ConvTransposeWeights {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl ConvTransposeWeights {
    #[inline]
    pub fn at(&self, i: usize, o: usize, ky: usize, kx: usize) -> f32 {
        self.weight[((i * self.out_channels + o) * self.kernel + ky) * self.kernel + kx]
    }
}

/// Fully connected weights [out, in] plus bias [out].
#[derive(Debug, Clone, PartialEq)]
pub struct LinearWeights {
    pub out_features: usize,
    pub in_features: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// CBAM channel-gate MLP: Linear(C, hidden) + ReLU + Linear(hidden, C).
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelGateWeights {
    pub fc1: LinearWeights,
    pub fc2: LinearWeights,
}

/// CBAM spatial-gate conv: 2 -> 1 channel, k x k, with bias. Input order [mean, max].
#[derive(Debug, Clone, PartialEq)]
pub struct SpatialGateWeights {
    pub conv: ConvWeights,
}

/// A small deterministic generator for the unit tests' inputs (xorshift64*).
#[cfg(test)]
pub(crate) mod test_rng {
    pub struct Rng(u64);

    impl Rng {
        pub fn new(seed: u64) -> Self {
            Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
        }

        /// Uniform in [lo, hi).
        pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            let unit = (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64;
            lo + (hi - lo) * unit
        }
    }
}
