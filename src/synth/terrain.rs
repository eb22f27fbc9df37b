//! The terrain: a height field of two quadratic B-splines, with an exact ray intersection.

use glam::{DVec2, DVec3};

use super::rng::{hash2, unit64};
use super::texture::floor;

/// Knot spacing of the terrain spline (m).
pub(crate) const TERRAIN_SPACING: f64 = 80.0;
const INV_SPACING: f64 = 1.0 / TERRAIN_SPACING;

/// Terrain height y = hx(x) + hz(z), two uniform quadratic B-splines. Piecewise quadratic
/// means a ray meets it where a quadratic in t vanishes, so the intersection is exact and
/// cheap; C1 continuity means no kinks in the road.
#[derive(Debug, Clone)]
pub(crate) struct Terrain {
    seed: u64,
    /// Control values of each axis lie in [-amp, amp], the height in [-2 amp, 2 amp].
    amp: f64,
    /// Height of the start point, subtracted so the route starts at y = 0.
    offset: f64,
    /// Tabulated cell coefficients per axis from cell `base[axis]` on: a lookup instead of
    /// three hashes in the innermost loop of every ray. Cells outside fall back to hashing.
    base: [i64; 2],
    cells: [Vec<(f64, f64, f64)>; 2],
}

impl Terrain {
    /// The terrain of `seed`, tabulated over the (x, z) rectangle lo..hi.
    pub fn new(seed: u64, amplitude: f64, lo: DVec2, hi: DVec2) -> Self {
        let mut t = Terrain { seed, amp: 0.5 * amplitude, offset: 0.0, base: [0, 0], cells: [Vec::new(), Vec::new()] };
        for (axis, (a, b)) in [(lo.x, hi.x), (lo.y, hi.y)].into_iter().enumerate() {
            let (i0, i1) = (floor(a / TERRAIN_SPACING) as i64 - 1, floor(b / TERRAIN_SPACING) as i64 + 1);
            t.base[axis] = i0;
            t.cells[axis] = (i0..=i1).map(|i| t.cell_hashed(axis as i64, i)).collect();
        }
        t.offset = t.height(0.0, 0.0);
        t
    }

    fn control(&self, axis: i64, i: i64) -> f64 {
        (unit64(hash2(i, axis, self.seed)) * 2.0 - 1.0) * self.amp
    }

    /// Out of line and cold: inlined, the compiler computes it speculatively on every lookup.
    #[cold]
    #[inline(never)]
    fn cell_hashed(&self, axis: i64, i: i64) -> (f64, f64, f64) {
        let (c0, c1, c2) = (self.control(axis, i - 1), self.control(axis, i), self.control(axis, i + 1));
        (0.5 * (c0 + c1), c1 - c0, 0.5 * (c0 - 2.0 * c1 + c2))
    }

    /// Coefficients (a0, a1, a2) of the spline on knot cell `i`, in the cell coordinate u in [0, 1).
    #[inline]
    fn cell(&self, axis: i64, i: i64) -> (f64, f64, f64) {
        let table = &self.cells[axis as usize];
        match usize::try_from(i - self.base[axis as usize]).ok().and_then(|k| table.get(k)) {
            Some(&c) => c,
            None => self.cell_hashed(axis, i),
        }
    }

    /// Height and slope of one axis' spline at v.
    #[inline]
    fn axis(&self, axis: i64, v: f64) -> (f64, f64) {
        let u = v * INV_SPACING;
        let i = floor(u);
        let t = u - i;
        let (a0, a1, a2) = self.cell(axis, i as i64);
        (a0 + a1 * t + a2 * t * t, (a1 + 2.0 * a2 * t) * INV_SPACING)
    }

    pub fn height(&self, x: f64, z: f64) -> f64 {
        self.axis(0, x).0 + self.axis(1, z).0 - self.offset
    }

    pub fn gradient(&self, x: f64, z: f64) -> DVec2 {
        DVec2::new(self.axis(0, x).1, self.axis(1, z).1)
    }

    fn max_height(&self) -> f64 {
        4.0 * self.amp - self.offset
    }

    /// Bound on |dh/dx| and |dh/dz|: the spline's derivative is a convex combination of
    /// control differences, each at most 2 amp per knot spacing.
    fn max_slope(&self) -> f64 {
        2.0 * self.amp * INV_SPACING
    }

    /// Whether o + t d meets the terrain for some t in (0, t_max] (o above it). A ray falling
    /// faster than any slope crosses the terrain once at most (its height above it strictly
    /// decreases), so one evaluation at t_max decides; others take the cell walk.
    pub fn meets_before(&self, o: DVec3, d: DVec3, t_max: f64) -> bool {
        if d.y < -self.max_slope() * (d.x.abs() + d.z.abs()) {
            let p = o + d * t_max;
            return p.y <= self.height(p.x, p.z);
        }
        // Above the highest the terrain can be all the way: no meeting.
        if o.y.min(o.y + d.y * t_max) > self.max_height() {
            return false;
        }
        self.intersect(o, d, t_max).is_some()
    }

    /// The first t in (0, t_max] where o + t d meets the terrain (o above it). Walks the
    /// spline cells the ray crosses (a 2-D DDA) and solves one quadratic per cell.
    pub fn intersect(&self, o: DVec3, d: DVec3, t_max: f64) -> Option<f64> {
        let s = TERRAIN_SPACING;
        let setup = |o: f64, d: f64| -> (i64, i64, f64, f64) {
            let i = floor(o * INV_SPACING) as i64;
            let inv = 1.0 / d;
            if d > 0.0 {
                (i, 1, ((i + 1) as f64 * s - o) * inv, s * inv)
            } else if d < 0.0 {
                (i, -1, (i as f64 * s - o) * inv, -s * inv)
            } else {
                (i, 0, f64::INFINITY, f64::INFINITY)
            }
        };
        let (mut ix, step_x, mut next_x, dt_x) = setup(o.x, d.x);
        let (mut iz, step_z, mut next_z, dt_z) = setup(o.z, d.z);
        let top = self.max_height();
        // A ray rising faster than any terrain slope never meets it (the origin is above it).
        if d.y >= self.max_slope() * (d.x.abs() + d.z.abs()) {
            return None;
        }
        let mut ta = 0.0;
        loop {
            if d.y >= 0.0 && o.y + ta * d.y > top {
                return None;
            }
            let tb = next_x.min(next_z).min(t_max);
            // f(t) = o.y + t d.y - hx(x(t)) - hz(z(t)) - offset, a quadratic in t on this cell.
            let poly = |axis: i64, i: i64, o: f64, d: f64| {
                let (a0, a1, a2) = self.cell(axis, i);
                let u0 = o * INV_SPACING - i as f64;
                let du = d * INV_SPACING;
                (a0 + a1 * u0 + a2 * u0 * u0, (a1 + 2.0 * a2 * u0) * du, a2 * du * du)
            };
            let (xc, xb, xa) = poly(0, ix, o.x, d.x);
            let (zc, zb, za) = poly(1, iz, o.z, d.z);
            let (qa, qb, qc) = (-(xa + za), d.y - (xb + zb), o.y - (xc + zc) + self.offset);
            if let Some(t) = first_entry(qa, qb, qc, ta, tb) {
                return Some(t);
            }
            if tb >= t_max {
                return None;
            }
            if next_x <= next_z {
                ix += step_x;
                next_x += dt_x;
            } else {
                iz += step_z;
                next_z += dt_z;
            }
            ta = tb;
        }
    }
}

/// The smallest root of a t^2 + b t + c in [lo, hi] where the quadratic goes from positive to
/// non-positive (the ray enters the ground), by the cancellation-free formula.
#[inline]
fn first_entry(a: f64, b: f64, c: f64, lo: f64, hi: f64) -> Option<f64> {
    // Most cells hold no root: positive at the far end and no dip below zero inside (the
    // vertex -b/2a outside [lo, hi], or the minimum above zero), decided without a division.
    let f_hi = (a * hi + b) * hi + c;
    if f_hi > 0.0 && !(a > 0.0 && -b > 2.0 * a * lo && -b < 2.0 * a * hi && b * b > 4.0 * a * c) {
        return None;
    }
    let mut roots = [f64::NAN; 2];
    if a == 0.0 {
        if b != 0.0 {
            roots[0] = -c / b;
        }
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return None;
        }
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        roots[0] = q / a;
        if q != 0.0 {
            roots[1] = c / q;
        }
    }
    let mut best: Option<f64> = None;
    for r in roots {
        if r.is_finite() && r >= lo && r <= hi && 2.0 * a * r + b <= 0.0 && best.is_none_or(|b| r < b) {
            best = Some(r);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terrain_intersection_matches_height() {
        let t = Terrain::new(5, 3.0, DVec2::splat(-100.0), DVec2::splat(100.0));
        for k in 0..200 {
            let a = k as f64 * 0.1;
            let o = DVec3::new(10.0 * a, t.height(10.0 * a, -3.0 * a) + 1.65, -3.0 * a);
            let d = DVec3::new(a.sin(), -0.02 - 0.01 * (k % 7) as f64, a.cos());
            if let Some(hit) = t.intersect(o, d, 1e4) {
                let p = o + d * hit;
                assert!((p.y - t.height(p.x, p.z)).abs() < 1e-9, "ray {k}: {} vs {}", p.y, t.height(p.x, p.z));
                // Nothing earlier: the ray is above ground before the hit.
                for j in 1..100 {
                    let q = o + d * (hit * j as f64 / 100.0);
                    assert!(q.y > t.height(q.x, q.z) - 1e-9, "ray {k} below ground before its hit");
                }
            }
        }
        assert!(t.height(0.0, 0.0).abs() < 1e-12);
    }
}
