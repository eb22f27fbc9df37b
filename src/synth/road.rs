//! Road centre lines (straight segments and circular arcs), point queries against them, and
//! the road elements of the network. A heading h points along (sin h, cos h) in world
//! (x, z) and grows when turning left.

use std::f64::consts::{PI, TAU};

use glam::DVec2;

use super::texture::floor;

/// Unit direction of heading h in world (x, z).
#[inline]
pub(crate) fn tangent(h: f64) -> DVec2 {
    DVec2::new(h.sin(), h.cos())
}

/// Unit vector to the left of heading h.
#[inline]
pub(crate) fn left(h: f64) -> DVec2 {
    DVec2::new(h.cos(), -h.sin())
}

/// A road centre line: a straight segment or a circular arc.
#[derive(Debug, Clone)]
pub(crate) enum Curve {
    Line {
        a: DVec2,
        dir: DVec2,
        len: f64,
    },
    /// Centre `c`, radius `r`, heading `h0` at the start and signed turn `sweep` (+ = left).
    Arc {
        c: DVec2,
        r: f64,
        h0: f64,
        sweep: f64,
    },
}

/// Where a point lies relative to a road centre line.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RoadQuery {
    /// Distance to the centre line (to its nearer end beyond the ends).
    pub dist: f64,
    /// Signed lateral offset, positive to the right of the direction of travel.
    pub lat: f64,
    /// Arc length along the centre line.
    pub along: f64,
    pub tangent: DVec2,
}

impl Curve {
    pub fn length(&self) -> f64 {
        match *self {
            Curve::Line { len, .. } => len,
            Curve::Arc { r, sweep, .. } => r * sweep.abs(),
        }
    }

    /// Point and unit tangent at arc length `s`.
    pub fn point(&self, s: f64) -> (DVec2, DVec2) {
        match *self {
            Curve::Line { a, dir, .. } => (a + dir * s, dir),
            Curve::Arc { c, r, h0, sweep } => {
                let sg = sweep.signum();
                let h = h0 + sg * s / r;
                (c - left(h) * (sg * r), tangent(h))
            }
        }
    }

    pub fn query(&self, p: DVec2) -> RoadQuery {
        match *self {
            Curve::Line { a, dir, len } => {
                let q = p - a;
                let along = q.dot(dir);
                let lat = q.dot(DVec2::new(-dir.y, dir.x));
                let dist = if along < 0.0 {
                    q.length()
                } else if along > len {
                    (p - (a + dir * len)).length()
                } else {
                    lat.abs()
                };
                RoadQuery { dist, lat, along: along.clamp(0.0, len), tangent: dir }
            }
            Curve::Arc { c, r, h0, sweep } => {
                let sg = sweep.signum();
                let v = p - c;
                let rv = v.length();
                let h = (sg * v.y).atan2(-sg * v.x);
                let mut delta = (h - h0) * sg;
                delta -= TAU * floor((delta + PI) / TAU);
                let lat = sg * (rv - r);
                if (0.0..=sweep.abs()).contains(&delta) {
                    RoadQuery { dist: lat.abs(), lat, along: r * delta, tangent: tangent(h) }
                } else {
                    let (p0, t0) = self.point(0.0);
                    let (p1, t1) = self.point(self.length());
                    let (d0, d1) = ((p - p0).length(), (p - p1).length());
                    if d0 <= d1 {
                        RoadQuery { dist: d0, lat, along: 0.0, tangent: t0 }
                    } else {
                        RoadQuery { dist: d1, lat, along: self.length(), tangent: t1 }
                    }
                }
            }
        }
    }

    /// Axis-aligned bounds of the centre line.
    pub fn bounds(&self) -> (DVec2, DVec2) {
        let n = match self {
            Curve::Line { .. } => 1,
            Curve::Arc { .. } => 32,
        };
        let len = self.length();
        let mut lo = DVec2::splat(f64::INFINITY);
        let mut hi = DVec2::splat(f64::NEG_INFINITY);
        for k in 0..=n {
            let p = self.point(len * k as f64 / n as f64).0;
            lo = lo.min(p);
            hi = hi.max(p);
        }
        if let Curve::Arc { r, sweep, .. } = self {
            // The chords of 32 samples bulge at most r (1 - cos(sweep / 64)) from the arc.
            let sag = r * (1.0 - (sweep.abs() / 64.0).cos()) + 1e-6;
            lo -= DVec2::splat(sag);
            hi += DVec2::splat(sag);
        }
        (lo, hi)
    }
}

/// A road element of the network.
#[derive(Debug, Clone)]
pub(crate) struct Road {
    pub curve: Curve,
    /// Phase of the lane dashes at the start (the route's arc length), so dashes continue
    /// across the pieces of the route.
    pub s0: f64,
    pub lo: DVec2,
    pub hi: DVec2,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_query_inverts_point() {
        for sweep in [1.2f64, -0.8] {
            let c = Curve::Arc { c: DVec2::new(3.0, 4.0), r: 20.0, h0: 0.4, sweep };
            for k in 0..10 {
                let s = c.length() * k as f64 / 9.0;
                let (p, t) = c.point(s);
                let right = DVec2::new(-t.y, t.x);
                let q = c.query(p + right * 1.5);
                assert!((q.along - s).abs() < 1e-9 && (q.lat - 1.5).abs() < 1e-9, "{sweep} {k}: {q:?}");
            }
        }
    }
}
