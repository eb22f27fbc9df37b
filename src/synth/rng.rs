//! Random numbers of our own: splitmix64 streams for world and motion generation and
//! stateless integer hashes for textures and sensor noise. Owning the algorithm means the
//! generated data never changes with a crate's RNG version, and stateless per-pixel hashes
//! make a frame independent of how rayon splits the work.

/// A splitmix64 stream.
#[derive(Debug, Clone)]
pub(crate) struct Rng(u64);

impl Rng {
    /// An independent stream for one purpose and index, so that e.g. the objects along route
    /// piece 7 do not depend on how many numbers piece 6 consumed.
    pub fn derive(seed: u64, purpose: u64, index: u64) -> Self {
        Rng(mix(mix(seed, purpose), index))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        fmix64(self.0)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        unit64(self.next_u64())
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }

    /// +1 or -1 with equal probability.
    pub fn sign(&mut self) -> f64 {
        if self.next_u64() & 1 == 0 {
            1.0
        } else {
            -1.0
        }
    }

    /// Approximately standard normal (Irwin-Hall sum of 12 uniforms): no libm involved.
    pub fn normal(&mut self) -> f64 {
        (0..12).map(|_| self.uniform()).sum::<f64>() - 6.0
    }
}

/// The splitmix64 / murmur3 finaliser: a bijective 64-bit mixer.
#[inline]
pub(crate) fn fmix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Combines two 64-bit values into a well-mixed one.
pub(crate) fn mix(a: u64, b: u64) -> u64 {
    fmix64(a ^ fmix64(b.wrapping_add(0x632B_E59B_D9B4_E019)))
}

/// Hash of a 2-D lattice point and a seed.
#[inline]
pub(crate) fn hash2(x: i64, y: i64, seed: u64) -> u64 {
    fmix64((x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ seed)
}

/// A hash mapped to [0, 1).
#[inline]
pub(crate) fn unit64(h: u64) -> f64 {
    ((h >> 11) as i64) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::derive(1, 2, 3).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::derive(1, 2, 3).next_u64(), Rng::derive(1, 2, 4).next_u64());
        let mut r = Rng::derive(9, 0, 0);
        let mean: f64 = (0..10_000).map(|_| r.uniform()).sum::<f64>() / 10_000.0;
        assert!((mean - 0.5).abs() < 0.01, "uniform mean {mean}");
    }
}
