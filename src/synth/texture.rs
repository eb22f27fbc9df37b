//! Band-limited procedural texture primitives.
//!
//! Every pattern is evaluated in the coordinates of the surface it lies on, so it moves
//! exactly with the geometry and the ground-truth flow is exact. Every pattern is also
//! filtered to the pixel footprint `fp` (the size of one pixel on the surface, in the
//! pattern's units): noise octaves fade out before they reach the Nyquist limit and
//! periodic stripes are box-filtered analytically. Without that, one ray per pixel would
//! alias, and frame t+1 warped back with the exact flow would not reproduce frame t.

use glam::Vec3;

use super::rng::{hash2, unit64};

/// Lattice hash of value noise: the per-axis parts are shared by a cell's corners and one
/// multiply-xorshift finishes each corner; ample for noise, and noise is the inner loop.
#[inline(always)]
fn lattice(hx: u64, hy: u64) -> f64 {
    let h = (hx ^ hy).wrapping_mul(0x2545_F491_4F6C_DD1D);
    // Through i64 (exact below 2^53): one instruction, where u64 -> f64 takes several.
    (((h ^ (h >> 29)) >> 11) as i64) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A lattice cell of x: (index, x - index) with the fraction in [0, 1]. Round-to-nearest of
/// x - 1/2 by the 1.5 * 2^52 trick: two additions, no saturating conversion. At exact
/// integers the index may be one lower (fraction 1), which leaves value noise continuous.
#[inline(always)]
fn cell_of(x: f64) -> (i64, f64) {
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    let r = (x - 0.5) + MAGIC;
    let i = (r.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
    (i, x - (r - MAGIC))
}

const LX: u64 = 0x9E37_79B9_7F4A_7C15;
const LY: u64 = 0xC2B2_AE3D_27D4_EB4F;
const LZ: u64 = 0x1656_67B1_9E37_79F9;

/// Octaves fade out between `FADE_HI` and `FADE_LO` footprints per wavelength: well above
/// the Nyquist limit of 2, because bilinear resampling (as in a flow warp) of content near
/// that limit is far from exact.
const FADE_HI: f64 = 8.0;
const FADE_LO: f64 = 4.0;

/// A floor for cell indices: an integer k with x - k in [0, 1] (k = floor(x) except that at
/// exact integers it may be x - 1). Round-to-nearest of x - 1/2 by adding and subtracting
/// 1.5 * 2^52: no libm call (the baseline x86-64 target has no SSE4.1 round) and no
/// saturating conversion. Every use here only needs a cell and a fraction in [0, 1], and
/// stays continuous at the cell boundaries either way. Valid for |x| < 2^51.
#[inline(always)]
pub(crate) fn floor(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    ((x - 0.5) + MAGIC) - MAGIC
}

#[inline]
pub(crate) fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[inline]
pub(crate) fn mix3(a: Vec3, b: Vec3, t: f64) -> Vec3 {
    a + (b - a) * t as f32
}

/// How much of a pattern of this wavelength survives at footprint `fp` (1 = all, 0 = none).
#[inline]
pub(crate) fn lod(wavelength: f64, fp: f64) -> f64 {
    lod_ratio(wavelength / fp.max(1e-9))
}

/// [`lod`] of the ratio wavelength / footprint.
#[inline]
fn lod_ratio(ratio: f64) -> f64 {
    ((ratio - FADE_LO) * (1.0 / (FADE_HI - FADE_LO))).clamp(0.0, 1.0)
}

/// Smooth value noise in [0, 1] on the unit lattice.
#[inline]
pub(crate) fn value2(x: f64, y: f64, seed: u64) -> f64 {
    let ((ix, tx), (iy, ty)) = (cell_of(x), cell_of(y));
    let hx0 = (ix as u64).wrapping_mul(LX);
    let hx1 = hx0.wrapping_add(LX);
    let ks = seed.wrapping_mul(LZ);
    let hy = (iy as u64).wrapping_mul(LY);
    let (hy0, hy1) = (hy ^ ks, hy.wrapping_add(LY) ^ ks);
    let (a, b) = (lattice(hx0, hy0), lattice(hx1, hy0));
    let (c, d) = (lattice(hx0, hy1), lattice(hx1, hy1));
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Smooth 3-D value noise in [0, 1] on the unit lattice.
#[inline]
pub(crate) fn value3(x: f64, y: f64, z: f64, seed: u64) -> f64 {
    let ((ix, tx), (iy, ty), (iz, tz)) = (cell_of(x), cell_of(y), cell_of(z));
    let (ix, iy, iz) = (ix as u64, iy as u64, iz as u64);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy, sz) = (s(tx), s(ty), s(tz));
    let ks = seed.wrapping_mul(0xD6E8_FEB8_6659_FD93);
    let v = |dx: u64, dy: u64, dz: u64| {
        lattice(
            ix.wrapping_add(dx).wrapping_mul(LX),
            iy.wrapping_add(dy).wrapping_mul(LY) ^ iz.wrapping_add(dz).wrapping_mul(LZ) ^ ks,
        )
    };
    let l = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let z0 = l(l(v(0, 0, 0), v(1, 0, 0), sx), l(v(0, 1, 0), v(1, 1, 0), sx), sy);
    let z1 = l(l(v(0, 0, 1), v(1, 0, 1), sx), l(v(0, 1, 1), v(1, 1, 1), sx), sy);
    l(z0, z1, sz)
}

/// Fractal sum of `octaves` value-noise octaves, wavelengths `wavelength`, /2, /4, ...,
/// amplitudes 1, `gain`, `gain`^2, ...; zero-mean, roughly in [-1, 1]. Octaves too fine for
/// the footprint `fp` fade out (their mean, zero, takes their place).
pub(crate) fn fbm2(x: f64, y: f64, seed: u64, wavelength: f64, octaves: u32, gain: f64, fp: f64) -> f64 {
    let (mut sum, mut norm, mut amp) = (0.0, 0.0, 1.0);
    // Halving the wavelength doubles these exactly: no division per octave.
    let (mut ratio, mut inv_wl) = (wavelength / fp.max(1e-9), 1.0 / wavelength);
    for o in 0..octaves {
        norm += amp;
        let w = lod_ratio(ratio);
        if w > 0.0 {
            let s = seed.wrapping_add(o as u64 * 0x9E37_79B9);
            sum += amp * w * (value2(x * inv_wl, y * inv_wl, s) * 2.0 - 1.0);
        }
        amp *= gain;
        ratio *= 0.5;
        inv_wl *= 2.0;
    }
    sum / norm
}

/// The 3-D version of [`fbm2`].
pub(crate) fn fbm3(p: [f64; 3], seed: u64, wavelength: f64, octaves: u32, gain: f64, fp: f64) -> f64 {
    let (mut sum, mut norm, mut amp) = (0.0, 0.0, 1.0);
    let (mut ratio, mut inv_wl) = (wavelength / fp.max(1e-9), 1.0 / wavelength);
    for o in 0..octaves {
        norm += amp;
        let w = lod_ratio(ratio);
        if w > 0.0 {
            let s = seed.wrapping_add(o as u64 * 0x9E37_79B9);
            sum += amp * w * (value3(p[0] * inv_wl, p[1] * inv_wl, p[2] * inv_wl, s) * 2.0 - 1.0);
        }
        amp *= gain;
        ratio *= 0.5;
        inv_wl *= 2.0;
    }
    sum / norm
}

/// The fraction of the window [x - fp/2, x + fp/2] that lies inside the periodic on-intervals
/// [k period, k period + duty period): the exact box filter of a square wave. Stripes,
/// joints and dashes drawn with it fade to their mean `duty` instead of aliasing.
#[inline]
pub(crate) fn pulse(x: f64, period: f64, duty: f64, fp: f64) -> f64 {
    let on = duty * period;
    let inv_p = 1.0 / period;
    let integral = |x: f64| {
        let n = floor(x * inv_p);
        n * on + (x - n * period).min(on)
    };
    let w = fp.max(1e-6);
    ((integral(x + 0.5 * w) - integral(x - 0.5 * w)) * (1.0 / w)).clamp(0.0, 1.0)
}

/// The box-filtered indicator of the interval [a, b].
#[inline]
pub(crate) fn band(x: f64, a: f64, b: f64, fp: f64) -> f64 {
    let w = fp.max(1e-6);
    (((x + 0.5 * w).min(b) - (x - 0.5 * w).max(a)) * (1.0 / w)).clamp(0.0, 1.0)
}

/// A per-cell random value in [-0.5, 0.5] that fades to 0 where cells of size `cell` are
/// below the footprint (so per-brick or per-tile colour jitter does not alias).
#[inline]
pub(crate) fn cell_jitter(ix: f64, iy: f64, seed: u64, cell: f64, fp: f64) -> f64 {
    let w = lod(cell, fp);
    if w == 0.0 {
        return 0.0;
    }
    w * (unit64(hash2(ix as i64, iy as i64, seed)) - 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulse_is_the_box_filtered_square_wave() {
        // Tiny footprint: point sampling.
        assert!((pulse(0.2, 1.0, 0.5, 1e-9) - 1.0).abs() < 1e-6);
        assert!(pulse(0.7, 1.0, 0.5, 1e-9).abs() < 1e-6);
        // Footprint of many periods: the mean.
        assert!((pulse(0.3, 1.0, 0.25, 100.0) - 0.25).abs() < 0.01);
        // Window [0.4, 0.6] straddles the edge at 0.5: half on.
        assert!((pulse(0.5, 1.0, 0.5, 0.2) - 0.5).abs() < 1e-12);
        assert!((band(1.0, 0.0, 1.0, 0.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn fine_octaves_fade_out() {
        let fine = fbm2(3.3, 4.4, 1, 0.01, 3, 0.5, 10.0);
        assert_eq!(fine, 0.0);
        let v = value2(0.5, 0.5, 3);
        assert!((0.0..=1.0).contains(&v));
    }
}
