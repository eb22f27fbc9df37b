//! The scene primitives: boxes turning about the vertical, vertical cylinders and
//! ellipsoids, with exact ray intersections, and the materials the shader reads; objects and
//! the groups they are tested through.

use glam::{DVec2, DVec3, Vec3};

/// Nothing is seen beyond this distance (m): the haze is complete there.
pub(crate) const FAR: f64 = 450.0;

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
    pub fn circle(&self) -> (DVec2, f64) {
        match *self {
            Shape::Box { c, hu, hw, .. } => (c, hu * hu + hw * hw),
            Shape::Cylinder { c, r, .. } => (c, r * r),
            Shape::Ellipsoid { c, rh, .. } => (DVec2::new(c.x, c.z), rh * rh),
        }
    }

    pub fn bounds(&self) -> (DVec2, DVec2, f64) {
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
