//! The procedural world: a terrain height field, a road network and the objects along it
//! (buildings, parked cars, poles, signs, trees), all analytic primitives so that a ray
//! hit, and with it depth and ground-truth flow, is exact.
//!
//! World axes: x and z horizontal, y up (metres). A heading h points along (sin h, cos h)
//! in (x, z) and grows when turning left.

use std::collections::HashMap;
use std::f64::consts::{PI, TAU};

use glam::{DVec2, DVec3, Vec3};
use serde::Serialize;

use super::motion::{left, tangent, Route};
use super::rng::{hash2, unit64, Rng};
use super::texture::{floor, value2};

/// Knot spacing of the terrain spline (m).
pub(crate) const TERRAIN_SPACING: f64 = 80.0;
const INV_SPACING: f64 = 1.0 / TERRAIN_SPACING;
/// Cell size of the coarse index of object groups (m).
pub(crate) const BUCKET: f64 = 64.0;
/// Cell size of the index used while placing objects (m).
const PLACE_CELL: f64 = 32.0;
/// The placement index answers distances up to this (m).
const PLACE_REACH: f64 = 24.0;

/// Purposes for [`Rng::derive`] streams.
const STREAM_OBJECTS: u64 = 0x000B_1EC7;
const STREAM_STYLE: u64 = 0x0005_711E;

/// The world parameters of one sequence, as written to `meta.json`.
#[derive(Debug, Clone, Serialize)]
pub struct WorldParams {
    pub lanes_per_direction: u32,
    pub lane_width_m: f64,
    pub parking_width_m: f64,
    pub curb_width_m: f64,
    pub sidewalk_width_m: f64,
    /// The terrain height stays within +-this (m) of the start; slopes stay under about 4 %.
    pub terrain_amplitude_m: f64,
    pub terrain_spacing_m: f64,
    pub building_height_m: [f64; 2],
    pub building_gap_probability: f64,
    pub parked_car_density: f64,
    pub street_tree_density: f64,
    pub sun_azimuth_deg: f64,
    pub sun_elevation_deg: f64,
    pub road_elements: usize,
    pub buildings: usize,
    pub parked_cars: usize,
    pub poles: usize,
    pub trees: usize,
}

impl WorldParams {
    /// Half width of the driving lanes (m from the centre line).
    pub(crate) fn lanes_half(&self) -> f64 {
        self.lanes_per_direction as f64 * self.lane_width_m
    }
    /// Half width of the asphalt: lanes plus parking strip.
    pub(crate) fn asphalt_half(&self) -> f64 {
        self.lanes_half() + self.parking_width_m
    }
    /// Half width of the whole street corridor: asphalt, curb and sidewalk.
    pub(crate) fn corridor_half(&self) -> f64 {
        self.asphalt_half() + self.curb_width_m + self.sidewalk_width_m
    }
    /// Lateral offset of the vehicle's lane centre (rightmost lane) from the road centre line.
    pub(crate) fn lane_offset(&self) -> f64 {
        self.lanes_half() - 0.5 * self.lane_width_m
    }

    /// Draws the parameters of one sequence.
    pub(crate) fn random(seed: u64) -> Self {
        let mut r = Rng::derive(seed, STREAM_STYLE, 0);
        let lanes = if r.chance(0.65) { 1 } else { 2 };
        let tall = r.range(12.0, 30.0);
        WorldParams {
            lanes_per_direction: lanes,
            lane_width_m: r.range(3.2, 3.7),
            parking_width_m: if r.chance(0.8) { r.range(2.0, 2.5) } else { 0.0 },
            curb_width_m: 0.25,
            sidewalk_width_m: r.range(2.2, 4.0),
            terrain_amplitude_m: r.range(1.0, 3.0),
            terrain_spacing_m: TERRAIN_SPACING,
            building_height_m: [r.range(5.0, 8.0), tall],
            building_gap_probability: r.range(0.08, 0.3),
            parked_car_density: r.range(0.2, 0.75),
            street_tree_density: r.range(0.05, 0.5),
            sun_azimuth_deg: r.range(0.0, 360.0),
            sun_elevation_deg: r.range(30.0, 62.0),
            road_elements: 0,
            buildings: 0,
            parked_cars: 0,
            poles: 0,
            trees: 0,
        }
    }
}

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
    fn bounds(&self) -> (DVec2, DVec2) {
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

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum FacadeKind {
    Brick,
    Plaster,
    Panels,
    Glass,
}

#[derive(Debug, Clone)]
pub(crate) struct Facade {
    pub kind: FacadeKind,
    pub wall: Vec3,
    pub trim: Vec3,
    pub glass: Vec3,
    pub roof: Vec3,
    pub floor_h: f64,
    pub sill: f64,
    pub win_w: f64,
    pub win_h: f64,
    pub win_sp: f64,
    pub shop: bool,
}

#[derive(Debug, Clone)]
pub(crate) enum Material {
    Facade(Box<Facade>),
    CarBody(Vec3),
    CarCabin(Vec3),
    CarUnder,
    Metal(Vec3),
    Sign(u8),
    Bark,
    Foliage(Vec3),
}

/// A primitive. Boxes turn about the vertical only: axis `u` (unit, horizontal) with half
/// size `hu`, the horizontal normal of u with half size `hw`, and heights y0..y1.
#[derive(Debug, Clone)]
pub(crate) enum Shape {
    Box { c: DVec2, u: DVec2, hu: f64, hw: f64, y0: f64, y1: f64 },
    Cylinder { c: DVec2, r: f64, y0: f64, y1: f64 },
    Ellipsoid { c: DVec3, rh: f64, rv: f64 },
}

/// Box faces: 0/1 = -u/+u, 2/3 = bottom/top, 4/5 = -w/+w. Cylinders use 0 (side) and 3 (top).
pub(crate) const FACE_TOP: u8 = 3;

impl Shape {
    /// Nearest intersection with t in (0, t_max): (t, face).
    #[inline]
    pub fn intersect(&self, o: DVec3, d: DVec3, t_max: f64) -> Option<(f64, u8)> {
        const EPS: f64 = 1e-9;
        match *self {
            Shape::Box { c, u, hu, hw, y0, y1 } => {
                let q = DVec2::new(o.x - c.x, o.z - c.y);
                let dh = DVec2::new(d.x, d.z);
                let w = DVec2::new(-u.y, u.x);
                let axes = [(q.dot(u), dh.dot(u), -hu, hu), (o.y, d.y, y0, y1), (q.dot(w), dh.dot(w), -hw, hw)];
                let (mut t0, mut t1, mut face) = (f64::NEG_INFINITY, t_max, 0u8);
                for (k, &(oo, dd, lo, hi)) in axes.iter().enumerate() {
                    if dd == 0.0 {
                        if oo < lo || oo > hi {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / dd;
                    let (ta, tb) = ((lo - oo) * inv, (hi - oo) * inv);
                    let (near, far, f) = if ta < tb { (ta, tb, 2 * k as u8) } else { (tb, ta, 2 * k as u8 + 1) };
                    if near > t0 {
                        t0 = near;
                        face = f;
                    }
                    t1 = t1.min(far);
                    if t0 > t1 {
                        return None;
                    }
                }
                (t0 > EPS && t0 < t_max).then_some((t0, face))
            }
            Shape::Cylinder { c, r, y0, y1 } => {
                let q = DVec2::new(o.x - c.x, o.z - c.y);
                let dh = DVec2::new(d.x, d.z);
                let a = dh.length_squared();
                let cc = q.length_squared() - r * r;
                if cc <= 0.0 || a == 0.0 {
                    return None;
                }
                let b = q.dot(dh);
                let disc = b * b - a * cc;
                if disc < 0.0 || b >= 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                let y = o.y + t * d.y;
                if (y0..=y1).contains(&y) {
                    return (t > EPS && t < t_max).then_some((t, 0));
                }
                if y > y1 && d.y < 0.0 {
                    let tc = (y1 - o.y) / d.y;
                    let p = q + dh * tc;
                    if p.length_squared() <= r * r && tc > EPS && tc < t_max {
                        return Some((tc, FACE_TOP));
                    }
                }
                None
            }
            Shape::Ellipsoid { c, rh, rv } => {
                let k = rh / rv;
                let q = DVec3::new(o.x - c.x, (o.y - c.y) * k, o.z - c.z);
                let dd = DVec3::new(d.x, d.y * k, d.z);
                let a = dd.length_squared();
                let b = q.dot(dd);
                let cc = q.length_squared() - rh * rh;
                if cc <= 0.0 || b >= 0.0 {
                    return None;
                }
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                (t > EPS && t < t_max).then_some((t, 0))
            }
        }
    }

    pub fn normal(&self, p: DVec3, face: u8) -> DVec3 {
        match *self {
            Shape::Box { u, .. } => {
                let w = DVec2::new(-u.y, u.x);
                let s = if face & 1 == 1 { 1.0 } else { -1.0 };
                match face / 2 {
                    0 => DVec3::new(u.x * s, 0.0, u.y * s),
                    1 => DVec3::new(0.0, s, 0.0),
                    _ => DVec3::new(w.x * s, 0.0, w.y * s),
                }
            }
            Shape::Cylinder { c, .. } => {
                if face == FACE_TOP {
                    DVec3::Y
                } else {
                    DVec3::new(p.x - c.x, 0.0, p.z - c.y).normalize()
                }
            }
            Shape::Ellipsoid { c, rh, rv } => {
                DVec3::new((p.x - c.x) / (rh * rh), (p.y - c.y) / (rv * rv), (p.z - c.z) / (rh * rh)).normalize()
            }
        }
    }

    /// Coordinates on a box face: (horizontal position along the face from its corner,
    /// face width). Top and bottom faces give the position along u and the size along u.
    pub fn box_face_coords(&self, p: DVec3, face: u8) -> (f64, f64, f64) {
        if let Shape::Box { c, u, hu, hw, .. } = *self {
            let q = DVec2::new(p.x - c.x, p.z - c.y);
            let (a, b) = (q.dot(u) + hu, q.dot(DVec2::new(-u.y, u.x)) + hw);
            match face / 2 {
                0 => (b, 2.0 * hw, a),
                _ => (a, 2.0 * hu, b),
            }
        } else {
            (0.0, 1.0, 0.0)
        }
    }

    /// Bounding circle of the footprint: (centre, radius^2).
    fn circle(&self) -> (DVec2, f64) {
        match *self {
            Shape::Box { c, hu, hw, .. } => (c, hu * hu + hw * hw),
            Shape::Cylinder { c, r, .. } => (c, r * r),
            Shape::Ellipsoid { c, rh, .. } => (DVec2::new(c.x, c.z), rh * rh),
        }
    }

    fn bounds(&self) -> (DVec2, DVec2, f64) {
        match *self {
            Shape::Box { c, u, hu, hw, y1, .. } => {
                let e = DVec2::new(u.x.abs() * hu + u.y.abs() * hw, u.y.abs() * hu + u.x.abs() * hw);
                (c - e, c + e, y1)
            }
            Shape::Cylinder { c, r, y1, .. } => (c - DVec2::splat(r), c + DVec2::splat(r), y1),
            Shape::Ellipsoid { c, rh, rv } => {
                let h = DVec2::new(c.x, c.z);
                (h - DVec2::splat(rh), h + DVec2::splat(rh), c.y + rv)
            }
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct Object {
    pub shape: Shape,
    pub material: Material,
    /// Terrain height under the object, the origin of its texture's height coordinate.
    pub base: f64,
    pub seed: u64,
    pub lo: DVec2,
    pub hi: DVec2,
    pub top: f64,
}

/// A run of consecutive objects with the union of their bounds.
#[derive(Debug, Clone)]
pub(crate) struct Group {
    pub first: u32,
    pub count: u32,
    pub lo: DVec2,
    pub hi: DVec2,
    pub top: f64,
    /// Bounding circle (centre, radius^2) of the union.
    pub circle: (DVec2, f64),
}

#[derive(Default)]
struct Builder {
    objects: Vec<Object>,
    groups: Vec<Group>,
    open: usize,
}

impl Builder {
    fn add(&mut self, shape: Shape, material: Material, base: f64, seed: u64) {
        let (lo, hi, top) = shape.bounds();
        self.objects.push(Object { shape, material, base, seed, lo, hi, top });
    }

    /// Closes the group of the objects added since the last call.
    fn close(&mut self) {
        let parts = &self.objects[self.open..];
        if parts.is_empty() {
            return;
        }
        let lo = parts.iter().fold(DVec2::splat(f64::INFINITY), |a, o| a.min(o.lo));
        let hi = parts.iter().fold(DVec2::splat(f64::NEG_INFINITY), |a, o| a.max(o.hi));
        let top = parts.iter().fold(f64::NEG_INFINITY, |a, o| a.max(o.top));
        let centre = 0.5 * (lo + hi);
        // The tightest of the box-corner circle and the parts' own circles around the centre.
        let r_box = (0.5 * (hi - lo)).length_squared();
        let r_parts = parts
            .iter()
            .map(|o| {
                let (c, r2) = o.shape.circle();
                ((c - centre).length() + r2.sqrt()).powi(2)
            })
            .fold(0.0, f64::max);
        self.groups.push(Group {
            first: self.open as u32,
            count: parts.len() as u32,
            lo,
            hi,
            top,
            circle: (centre, r_box.min(r_parts) * (1.0 + 1e-9) + 1e-9),
        });
        self.open = self.objects.len();
    }
}

/// The world of one sequence.
pub(crate) struct World {
    pub params: WorldParams,
    pub seed: u64,
    pub terrain: Terrain,
    pub roads: Vec<Road>,
    pub objects: Vec<Object>,
    /// Objects that belong together (a car's boxes, a lamp's pole, arm and head, a tree's
    /// trunk and crown), consecutive in `objects`, tested through one bounding circle.
    pub groups: Vec<Group>,
    /// Group ids by coarse square cell of size [`BUCKET`], so a frame gathers the groups near
    /// its camera without scanning the whole world.
    buckets: HashMap<(i64, i64), Vec<u32>>,
    /// Unit vector towards the sun.
    pub sun: DVec3,
}

/// Road elements by coarse cell, for the clearance tests of object placement.
struct PlaceIndex {
    cells: HashMap<(i64, i64), Vec<u32>>,
}

impl PlaceIndex {
    fn new(roads: &[Road]) -> Self {
        let mut cells: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (i, r) in roads.iter().enumerate() {
            let lo = ((r.lo - DVec2::splat(PLACE_REACH)) / PLACE_CELL).floor();
            let hi = ((r.hi + DVec2::splat(PLACE_REACH)) / PLACE_CELL).floor();
            for cx in lo.x as i64..=hi.x as i64 {
                for cz in lo.y as i64..=hi.y as i64 {
                    let centre = DVec2::new((cx as f64 + 0.5) * PLACE_CELL, (cz as f64 + 0.5) * PLACE_CELL);
                    if r.curve.query(centre).dist <= PLACE_REACH + PLACE_CELL {
                        cells.entry((cx, cz)).or_default().push(i as u32);
                    }
                }
            }
        }
        PlaceIndex { cells }
    }

    /// True when every point is at least `min_dist` (< PLACE_REACH) from every road centre line.
    fn clear(&self, roads: &[Road], points: &[DVec2], min_dist: f64) -> bool {
        points.iter().all(|p| {
            let key = ((p.x / PLACE_CELL).floor() as i64, (p.y / PLACE_CELL).floor() as i64);
            self.cells
                .get(&key)
                .is_none_or(|ids| ids.iter().all(|&i| roads[i as usize].curve.query(*p).dist >= min_dist))
        })
    }

    /// True when every point is at least `min_dist` from every road except `own`, and within
    /// [own_lo, own_hi] of `own`.
    fn fits(&self, roads: &[Road], points: &[DVec2], own: usize, own_lo: f64, own_hi: f64, min_dist: f64) -> bool {
        points.iter().all(|p| {
            let key = ((p.x / PLACE_CELL).floor() as i64, (p.y / PLACE_CELL).floor() as i64);
            let own_d = roads[own].curve.query(*p).dist;
            (own_lo..=own_hi).contains(&own_d)
                && self.cells.get(&key).is_none_or(|ids| {
                    ids.iter().all(|&i| i as usize == own || roads[i as usize].curve.query(*p).dist >= min_dist)
                })
        })
    }
}

/// Sample points on the outline and inside of a box footprint, at most `step` apart.
fn box_points(c: DVec2, u: DVec2, hu: f64, hw: f64, step: f64) -> Vec<DVec2> {
    let w = DVec2::new(-u.y, u.x);
    let nu = (2.0 * hu / step).ceil().max(1.0) as usize;
    let nw = (2.0 * hw / step).ceil().max(1.0) as usize;
    let mut pts = Vec::new();
    for i in 0..=nu {
        for j in 0..=nw {
            let a = -hu + 2.0 * hu * i as f64 / nu as f64;
            let b = -hw + 2.0 * hw * j as f64 / nw as f64;
            pts.push(c + u * a + w * b);
        }
    }
    pts
}

fn disc_points(c: DVec2, r: f64) -> Vec<DVec2> {
    let mut pts = vec![c];
    for k in 0..8 {
        let a = k as f64 * TAU / 8.0;
        pts.push(c + DVec2::new(a.cos(), a.sin()) * r);
    }
    pts
}

fn rgb(r: f64, g: f64, b: f64) -> Vec3 {
    Vec3::new(r as f32, g as f32, b as f32)
}

fn car_colour(r: &mut Rng) -> Vec3 {
    let palette = [
        (0.75, 0.75, 0.76),
        (0.08, 0.08, 0.09),
        (0.45, 0.46, 0.48),
        (0.62, 0.62, 0.64),
        (0.55, 0.08, 0.07),
        (0.08, 0.16, 0.42),
        (0.80, 0.80, 0.78),
        (0.20, 0.28, 0.22),
        (0.50, 0.40, 0.25),
    ];
    let (a, b, c) = palette[(r.next_u64() % palette.len() as u64) as usize];
    let k = r.range(0.85, 1.1);
    rgb(a * k, b * k, c * k)
}

fn facade_style(r: &mut Rng) -> Facade {
    let kind = match r.uniform() {
        x if x < 0.3 => FacadeKind::Brick,
        x if x < 0.68 => FacadeKind::Plaster,
        x if x < 0.88 => FacadeKind::Panels,
        _ => FacadeKind::Glass,
    };
    let wall = match kind {
        FacadeKind::Brick => {
            let k = r.range(0.75, 1.1);
            rgb(0.45 * k, r.range(0.18, 0.28) * k, r.range(0.12, 0.18) * k)
        }
        FacadeKind::Plaster => {
            let base = r.range(0.5, 0.78);
            rgb(base * r.range(0.9, 1.08), base * r.range(0.88, 1.0), base * r.range(0.72, 0.95))
        }
        FacadeKind::Panels => {
            let g = r.range(0.42, 0.62);
            rgb(g, g * 0.99, g * r.range(0.92, 1.02))
        }
        FacadeKind::Glass => rgb(r.range(0.12, 0.2), r.range(0.16, 0.24), r.range(0.2, 0.3)),
    };
    let floor_h = r.range(2.9, 3.6);
    let win_sp = r.range(2.3, 3.8);
    Facade {
        kind,
        wall,
        trim: rgb(r.range(0.6, 0.85), r.range(0.6, 0.82), r.range(0.55, 0.8)),
        glass: rgb(r.range(0.08, 0.14), r.range(0.1, 0.16), r.range(0.12, 0.2)),
        roof: rgb(0.2, 0.19, 0.19) * r.range(0.8, 1.3) as f32,
        floor_h,
        sill: r.range(0.8, 1.0),
        win_w: (win_sp * r.range(0.4, 0.62)).min(win_sp - 0.5),
        win_h: (floor_h * r.range(0.38, 0.52)).min(floor_h - 0.8),
        win_sp,
        shop: r.chance(0.35),
    }
}

impl World {
    /// Builds the world along `route`: the road elements (the route's pieces and its side
    /// roads), then buildings, parked cars, poles, signs and trees beside every element,
    /// each placed only where it keeps clear of every road's lanes (and buildings of every
    /// corridor), so the camera never drives through an object.
    pub fn build(seed: u64, mut params: WorldParams, route: &Route) -> World {
        let (mut lo, mut hi) = (DVec2::splat(f64::INFINITY), DVec2::splat(f64::NEG_INFINITY));
        for p in &route.pieces {
            lo = lo.min(p.start);
            hi = hi.max(p.start);
        }
        let margin = DVec2::splat(super::render::FAR + 500.0);
        let terrain = Terrain::new(mix_seed(seed, 1), params.terrain_amplitude_m, lo - margin, hi + margin);
        let lane_off = params.lane_offset();
        let mut roads: Vec<Road> = Vec::new();
        let mut push = |curve: Curve, s0: f64| {
            let (lo, hi) = curve.bounds();
            roads.push(Road { curve, s0, lo, hi });
        };
        for p in &route.pieces {
            push(p.centre_line(lane_off), p.s0);
        }
        for c in &route.side_roads {
            push(c.clone(), 0.0);
        }
        let index = PlaceIndex::new(&roads);
        let mut b = Builder::default();
        let (lanes, asphalt, corridor) = (params.lanes_half(), params.asphalt_half(), params.corridor_half());
        let kerb = asphalt + params.curb_width_m;
        let (mut n_build, mut n_cars, mut n_poles, mut n_trees) = (0, 0, 0, 0);
        let h = |p: DVec2| terrain.height(p.x, p.y);
        for (ri, road) in roads.iter().enumerate() {
            let len = road.curve.length();
            for side in [1.0f64, -1.0] {
                let mut r = Rng::derive(seed, STREAM_OBJECTS, (ri as u64) * 2 + (side > 0.0) as u64);
                // Buildings, with trees in some of the gaps.
                let mut s = r.range(0.0, 8.0);
                while s < len {
                    if r.chance(params.building_gap_probability) {
                        let gap = r.range(4.0, 22.0);
                        let mut g = s + r.range(2.0, 5.0);
                        while g < s + gap - 2.0 && g < len {
                            let (p, t) = road.curve.point(g);
                            let right = DVec2::new(-t.y, t.x);
                            let rh = r.range(2.0, 4.0);
                            let c = p + right * (side * (corridor + r.range(1.5, 7.0)));
                            if r.chance(0.7) && index.clear(&roads, &disc_points(c, rh), asphalt + 0.5) {
                                let base = h(c);
                                let trunk = r.range(1.8, 3.2);
                                b.add(
                                    Shape::Cylinder { c, r: r.range(0.15, 0.3), y0: base - 1.0, y1: base + trunk },
                                    Material::Bark,
                                    base,
                                    r.next_u64(),
                                );
                                let rv = r.range(2.0, 4.0);
                                b.add(
                                    Shape::Ellipsoid { c: DVec3::new(c.x, base + trunk + 0.55 * rv, c.y), rh, rv },
                                    Material::Foliage(rgb(r.range(0.7, 1.1), r.range(0.85, 1.15), r.range(0.6, 1.0))),
                                    base,
                                    r.next_u64(),
                                );
                                n_trees += 1;
                                b.close();
                            }
                            g += r.range(3.0, 7.0);
                        }
                        s += gap;
                        continue;
                    }
                    let width = r.range(8.0, 24.0);
                    let depth = r.range(9.0, 18.0);
                    let setback = if r.chance(0.55) { 0.0 } else { r.range(0.5, 5.0) };
                    let district = value2(s / 700.0 + ri as f64 * 0.37, 0.5, seed);
                    let [hlo, hhi] = params.building_height_m;
                    let height = hlo + (hhi - hlo) * (district * 0.6 + 0.4 * r.uniform()).powf(1.5);
                    let style = facade_style(&mut r);
                    let bseed = r.next_u64();
                    let mid = s + 0.5 * width;
                    if mid > len {
                        break;
                    }
                    let (p, t) = road.curve.point(mid);
                    let right = DVec2::new(-t.y, t.x);
                    let c = p + right * (side * (corridor + setback + 0.5 * depth));
                    let pts = box_points(c, t, 0.5 * width, 0.5 * depth, 2.0);
                    if index.clear(&roads, &pts, corridor + 0.2) {
                        let ground = pts.iter().map(|&q| h(q)).fold(f64::INFINITY, f64::min);
                        let base = h(c);
                        b.add(
                            Shape::Box {
                                c,
                                u: t,
                                hu: 0.5 * width,
                                hw: 0.5 * depth,
                                y0: ground - 1.5,
                                y1: base + height,
                            },
                            Material::Facade(Box::new(style)),
                            base,
                            bseed,
                        );
                        n_build += 1;
                        b.close();
                    }
                    s += width + if r.chance(0.3) { r.range(0.5, 4.0) } else { 0.0 };
                }

                // Parked cars: body, cabin and a dark underbody (wheels and shadow).
                if params.parking_width_m > 0.0 {
                    let mut s = r.range(0.0, 6.0);
                    while s < len {
                        let car_len = r.range(3.9, 4.9);
                        let car_w = r.range(1.7, 1.9);
                        let park = r.chance(params.parked_car_density);
                        let colour = car_colour(&mut r);
                        let yaw = r.range(-0.03, 0.03);
                        let cab_h = r.range(0.38, 0.55);
                        let mid = s + 0.5 * car_len;
                        s += car_len + r.range(0.8, 3.0);
                        if !park || mid > len {
                            continue;
                        }
                        let (p, t) = road.curve.point(mid);
                        let right = DVec2::new(-t.y, t.x);
                        let c = p + right * (side * (lanes + 0.5 * params.parking_width_m));
                        // Parked with the traffic of their side: the left side faces us.
                        let t = t * side;
                        let u = DVec2::new(t.x * yaw.cos() - t.y * yaw.sin(), t.x * yaw.sin() + t.y * yaw.cos());
                        let pts = box_points(c, u, 0.5 * car_len, 0.5 * car_w, 1.0);
                        if !index.fits(&roads, &pts, ri, lanes + 0.1, asphalt + 0.3, lanes + 0.15) {
                            continue;
                        }
                        let base = pts.iter().map(|&q| h(q)).fold(f64::INFINITY, f64::min);
                        let cseed = r.next_u64();
                        b.add(
                            Shape::Box {
                                c,
                                u,
                                hu: 0.5 * car_len - 0.25,
                                hw: 0.5 * car_w - 0.06,
                                y0: base - 0.3,
                                y1: base + 0.36,
                            },
                            Material::CarUnder,
                            base,
                            cseed,
                        );
                        b.add(
                            Shape::Box { c, u, hu: 0.5 * car_len, hw: 0.5 * car_w, y0: base + 0.32, y1: base + 0.95 },
                            Material::CarBody(colour),
                            base,
                            cseed,
                        );
                        b.add(
                            Shape::Box {
                                c: c - u * (0.06 * car_len),
                                u,
                                hu: 0.27 * car_len,
                                hw: 0.5 * car_w - 0.08,
                                y0: base + 0.95,
                                y1: base + 0.95 + cab_h,
                            },
                            Material::CarCabin(colour),
                            base,
                            cseed,
                        );
                        n_cars += 1;
                        b.close();
                    }
                }

                // Street lamps and signs near the curb, street trees at the back of the sidewalk.
                let mut s = r.range(2.0, 30.0);
                while s < len {
                    let (p, t) = road.curve.point(s);
                    let right = DVec2::new(-t.y, t.x);
                    let lamp = r.chance(0.7);
                    let c = p + right * (side * (kerb + 0.45));
                    let pheight = if lamp { r.range(6.0, 8.5) } else { r.range(2.4, 2.9) };
                    let prad = if lamp { r.range(0.08, 0.12) } else { 0.04 };
                    let sign_style = (r.next_u64() % 3) as u8;
                    let pseed = r.next_u64();
                    s += r.range(22.0, 45.0);
                    if !index.fits(&roads, &disc_points(c, prad + 0.05), ri, asphalt, corridor, asphalt + 0.2) {
                        continue;
                    }
                    let base = h(c);
                    b.add(
                        Shape::Cylinder { c, r: prad, y0: base - 0.5, y1: base + pheight },
                        Material::Metal(rgb(0.42, 0.43, 0.45)),
                        base,
                        pseed,
                    );
                    if lamp {
                        // The arm reaches over the parking strip, above anything that drives there.
                        let toward = -right * side;
                        b.add(
                            Shape::Box {
                                c: c + toward * 0.9,
                                u: t,
                                hu: 0.06,
                                hw: 0.9,
                                y0: base + pheight - 0.15,
                                y1: base + pheight,
                            },
                            Material::Metal(rgb(0.35, 0.36, 0.38)),
                            base,
                            pseed,
                        );
                        b.add(
                            Shape::Box {
                                c: c + toward * 1.7,
                                u: t,
                                hu: 0.2,
                                hw: 0.35,
                                y0: base + pheight - 0.3,
                                y1: base + pheight - 0.05,
                            },
                            Material::Metal(rgb(0.25, 0.25, 0.27)),
                            base,
                            pseed,
                        );
                    } else {
                        b.add(
                            Shape::Box { c, u: t, hu: 0.03, hw: 0.32, y0: base + pheight - 0.64, y1: base + pheight },
                            Material::Sign(sign_style),
                            base,
                            pseed,
                        );
                    }
                    n_poles += 1;
                    b.close();
                }
                let mut s = r.range(0.0, 12.0);
                while s < len {
                    let plant = r.chance(params.street_tree_density);
                    let (p, t) = road.curve.point(s);
                    let right = DVec2::new(-t.y, t.x);
                    s += r.range(9.0, 16.0);
                    let trunk = r.range(2.3, 3.3);
                    let rv = r.range(1.6, 2.8);
                    let rh = r.range(1.3, 2.4).min(params.sidewalk_width_m + params.parking_width_m);
                    let tseed = r.next_u64();
                    if !plant {
                        continue;
                    }
                    let c = p + right * (side * (corridor - 0.7));
                    // Trunk on the sidewalk, crown clear of the lanes of every road.
                    if !index.fits(&roads, &disc_points(c, 0.3), ri, kerb + 0.3, corridor, kerb + 0.3)
                        || !index.clear(&roads, &disc_points(c, rh), lanes + 0.3)
                    {
                        continue;
                    }
                    let base = h(c);
                    b.add(
                        Shape::Cylinder { c, r: 0.18, y0: base - 0.5, y1: base + trunk + 0.3 },
                        Material::Bark,
                        base,
                        tseed,
                    );
                    b.add(
                        Shape::Ellipsoid { c: DVec3::new(c.x, base + trunk + 0.6 * rv, c.y), rh, rv },
                        Material::Foliage(rgb(0.9, 1.0, 0.8)),
                        base,
                        tseed ^ 1,
                    );
                    n_trees += 1;
                    b.close();
                }
            }
        }
        params.road_elements = roads.len();
        params.buildings = n_build;
        params.parked_cars = n_cars;
        params.poles = n_poles;
        params.trees = n_trees;
        let (az, el) = (params.sun_azimuth_deg.to_radians(), params.sun_elevation_deg.to_radians());
        let sun = DVec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
        let mut buckets: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (i, g) in b.groups.iter().enumerate() {
            let (lo, hi) = ((g.lo / BUCKET).floor(), (g.hi / BUCKET).floor());
            for bx in lo.x as i64..=hi.x as i64 {
                for bz in lo.y as i64..=hi.y as i64 {
                    buckets.entry((bx, bz)).or_default().push(i as u32);
                }
            }
        }
        World { params, seed, terrain, roads, objects: b.objects, groups: b.groups, buckets, sun }
    }
}

impl World {
    /// Ids of the groups whose bounds may overlap the rectangle lo..hi, ascending.
    pub fn groups_near(&self, lo: DVec2, hi: DVec2) -> Vec<u32> {
        let (a, b) = ((lo / BUCKET).floor(), (hi / BUCKET).floor());
        let mut ids = Vec::new();
        for bx in a.x as i64..=b.x as i64 {
            for bz in a.y as i64..=b.y as i64 {
                if let Some(v) = self.buckets.get(&(bx, bz)) {
                    ids.extend_from_slice(v);
                }
            }
        }
        ids.sort_unstable();
        ids.dedup();
        ids
    }
}

fn mix_seed(seed: u64, k: u64) -> u64 {
    super::rng::mix(seed, k)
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
