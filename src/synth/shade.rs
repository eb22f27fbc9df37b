//! Surface colours: procedural albedo per material, Lambertian sun and sky light, distance
//! haze. Only view-independent terms (no specular, no view-dependent reflections) so a
//! surface point has the same colour from every frame and brightness constancy holds up to
//! the exposure change; the haze, the one distance-dependent term, changes by well under
//! one grey level between frames.

use glam::{DVec2, DVec3, Vec3};

use super::scene::{Facade, FacadeKind, Material, Object, Shape, FACE_TOP, FAR};
use super::texture::{band, cell_jitter, fbm2, fbm3, floor, lod, mix3, pulse, smoothstep, value2};
use super::trace::{Hit, Scene, Surface};
use super::world::World;

const AMBIENT: f64 = 0.55;
const SUN: f64 = 0.6;
const HORIZON: Vec3 = Vec3::new(0.80, 0.84, 0.88);
const ZENITH: Vec3 = Vec3::new(0.40, 0.56, 0.84);
/// e-folding distance of the haze (m).
const HAZE_DIST: f64 = 1100.0;

/// The colour (display space, about 0..1 before exposure) seen along ray o + t d.
pub(crate) fn shade(scene: &Scene, o: DVec3, d: DVec3, hit: &Hit, pixel_angle: f64) -> Vec3 {
    let world = scene.world;
    let len = d.length();
    let dn = d / len;
    match hit.surface {
        Surface::Sky => sky(world, dn, pixel_angle),
        Surface::Ground => {
            let p = o + d * hit.t;
            let dist = hit.t * len;
            // Lit as level ground: slopes stay under 4 % (a tilt under 2.3 degrees), and the
            // gradient would cost two spline evaluations per pixel for no visible change.
            let n = DVec3::Y;
            let vh = DVec2::new(dn.x, dn.z).normalize_or_zero();
            let albedo = ground(scene, p, dist * pixel_angle, n.dot(dn).abs(), vh);
            lit(world, albedo, n, dist)
        }
        Surface::Object { id, face } => {
            let obj = &world.objects[id as usize];
            let p = o + d * hit.t;
            let dist = hit.t * len;
            let n = obj.shape.normal(p, face);
            let albedo = object(obj, p, face, dist * pixel_angle, n.dot(dn).abs(), dn);
            lit(world, albedo, n, dist)
        }
    }
}

fn lit(world: &World, albedo: Vec3, n: DVec3, dist: f64) -> Vec3 {
    let light = AMBIENT * (0.8 + 0.2 * n.y) + SUN * n.dot(world.sun).max(0.0);
    // 1 - exp(-x) for x = dist / HAZE_DIST <= FAR / HAZE_DIST = 0.41, by its Taylor series:
    // the next term, x^5 / 120, stays under 1e-4.
    let x = dist * (1.0 / HAZE_DIST);
    let haze = (x * (1.0 - x * (0.5 - x * (1.0 / 6.0 - x * (1.0 / 24.0))))).max(smoothstep(0.8 * FAR, FAR, dist));
    mix3(albedo * light as f32, HORIZON, haze)
}

/// Sky at infinity: a gradient and clouds on directions, so sky pixels move by the camera
/// rotation alone. Below the horizon it is the haze colour that far ground fades into.
fn sky(world: &World, dn: DVec3, pixel_angle: f64) -> Vec3 {
    let e = dn.y;
    if e <= 0.0 {
        return HORIZON;
    }
    let base = mix3(HORIZON, ZENITH, smoothstep(0.0, 0.5, e));
    let k = 1.0 / (e + 0.1);
    let fp = pixel_angle * k * (1.0 + k);
    let seed = world.seed ^ 0xC10D;
    let cloud = fbm2(dn.x * k, dn.z * k, seed, 2.0, 5, 0.55, fp);
    let cover = smoothstep(-0.1, 0.35, cloud) * smoothstep(0.0, 0.15, e);
    // Thicker cloud is greyer.
    let shade = 1.0 - 0.2 * smoothstep(0.2, 0.7, cloud);
    mix3(base, Vec3::splat(0.95 * shade as f32), 0.9 * cover)
}

/// Box-filtered step from 0 below `edge` to 1 above, for footprint 1 / `inv_fp`.
#[inline]
fn step(x: f64, edge: f64, inv_fp: f64) -> f64 {
    ((x - edge) * inv_fp + 0.5).clamp(0.0, 1.0)
}

fn asphalt(x: f64, z: f64, seed: u64, fp: f64, tone: f64) -> Vec3 {
    // Freshly paved patches: darker and almost without texture, as on real roads.
    let fresh = smoothstep(0.62, 0.72, value2(x * (1.0 / 35.0), z * (1.0 / 35.0), seed + 9));
    let stain = fbm2(x, z, seed + 1, 16.0, 3, 0.5, fp);
    let grain = fbm2(x, z, seed + 2, 1.0, 6, 0.72, fp);
    let v = (tone - 0.06 * fresh) * (1.0 + 0.14 * stain + 0.38 * (1.0 - 0.85 * fresh) * grain);
    Vec3::new(v as f32, v as f32, (v * 1.03) as f32)
}

fn pavers(u: f64, v: f64, fu: f64, fv: f64, seed: u64, base: Vec3) -> Vec3 {
    const TILE: f64 = 0.3;
    let joints = 1.0 - (1.0 - pulse(u, TILE, 0.05, fu)) * (1.0 - pulse(v, TILE, 0.05, fv));
    let jit = cell_jitter(floor(u * (1.0 / TILE)), floor(v * (1.0 / TILE)), seed, TILE, fu.max(fv));
    let grain = fbm2(u, v, seed + 3, 2.0, 6, 0.6, (fu * fv).sqrt());
    let tile = base * (1.0 + 0.3 * jit + 0.18 * grain) as f32;
    mix3(tile, base * 0.55, joints)
}

fn offroad(x: f64, z: f64, seed: u64, fp: f64) -> Vec3 {
    let dirt = smoothstep(0.4, 0.7, value2(x * (1.0 / 17.0), z * (1.0 / 17.0), seed + 11));
    let n = fbm2(x, z, seed + 12, 4.0, 7, 0.62, fp);
    let c = mix3(Vec3::new(0.2, 0.28, 0.11), Vec3::new(0.36, 0.31, 0.22), dirt);
    c * (1.0 + 0.45 * n) as f32
}

/// Ground albedo: road zones by distance from the nearest centre line (lanes with markings,
/// parking strip, curb, paved sidewalk, verge), blended across zone edges by the footprint.
/// `fp` is the pixel footprint across the view direction, `cos` the incidence cosine and
/// `vh` the horizontal view direction: the footprint is `fp / cos` along `vh`.
fn ground(scene: &Scene, p: DVec3, fp: f64, cos: f64, vh: DVec2) -> Vec3 {
    let world = scene.world;
    let prm = &world.params;
    let seed = world.seed;
    let fp_long = fp / cos.max(0.02);
    let fp_iso = (fp * fp_long).sqrt();
    let xz = DVec2::new(p.x, p.z);
    let info = scene.road_info(xz);
    let Some((q, s0)) = info.best else { return offroad(p.x, p.z, seed, fp_iso) };
    let along_fp = |e: DVec2| ((fp_long * e.dot(vh)).powi(2) + (fp * e.perp_dot(vh)).powi(2)).sqrt().max(fp);
    let e_lat = DVec2::new(-q.tangent.y, q.tangent.x);
    let (fl, fs) = (along_fp(e_lat), along_fp(q.tangent));
    let (lanes, asphalt_half) = (prm.lanes_half(), prm.asphalt_half());
    let kerb = asphalt_half + prm.curb_width_m;
    let corridor = prm.corridor_half();
    let a = q.dist;
    let along = q.along + s0;
    let inv_fl = 1.0 / fl.max(1e-6);
    let w_park = step(a, lanes, inv_fl);
    let w_curb = step(a, asphalt_half, inv_fl);
    let w_side = step(a, kerb, inv_fl);
    let w_off = step(a, corridor, inv_fl);
    let tone = 0.27 + 0.08 * (world.seed % 7) as f64 / 6.0;
    let mut c = Vec3::ZERO;
    if w_park < 1.0 {
        let mut road = asphalt(p.x, p.z, seed, fp_iso, tone);
        // Markings, faded out where the point also lies on another road's asphalt.
        let keep = 1.0 - step(-info.second, -(asphalt_half + 1.0), inv_fl);
        if keep > 0.0 {
            let lat = q.lat;
            let lw = prm.lane_width_m;
            let dash = |centre: f64| band(lat, centre - 0.06, centre + 0.06, fl) * pulse(along, 9.0, 1.0 / 3.0, fs);
            let solid = |centre: f64, half: f64| band(lat, centre - half, centre + half, fl);
            let mut m = if prm.lanes_per_direction == 1 { dash(0.0) } else { solid(0.12, 0.06) + solid(-0.12, 0.06) };
            for k in 1..prm.lanes_per_direction {
                m += dash(k as f64 * lw) + dash(-(k as f64) * lw);
            }
            m += solid(lanes - 0.25, 0.07) + solid(-(lanes - 0.25), 0.07);
            if m > 0.0 {
                let wear = 0.8 + 0.2 * fbm2(p.x, p.z, seed + 4, 2.0, 4, 0.5, fp_iso);
                road = mix3(road, Vec3::splat(0.82), (m.min(1.0) * keep * wear).clamp(0.0, 1.0));
            }
        }
        c += road * (1.0 - w_park) as f32;
    }
    if w_park > w_curb {
        c += asphalt(p.x, p.z, seed + 20, fp_iso, tone + 0.04) * (w_park - w_curb) as f32;
    }
    if w_curb > w_side {
        let joint = pulse(along, 1.2, 0.02, fs);
        let concrete = 0.56 * (1.0 + 0.15 * fbm2(p.x, p.z, seed + 5, 1.0, 6, 0.6, fp_iso)) * (1.0 - 0.4 * joint);
        c += Vec3::splat(concrete as f32) * (w_curb - w_side) as f32;
    }
    if w_side > w_off {
        let base = if seed.is_multiple_of(3) { Vec3::new(0.52, 0.36, 0.3) } else { Vec3::new(0.5, 0.49, 0.47) };
        c += pavers(along, q.lat, fs, fl, seed + 6, base) * (w_side - w_off) as f32;
    }
    if w_off > 0.0 {
        c += offroad(p.x, p.z, seed, fp_iso) * w_off as f32;
    }
    c
}

fn object(obj: &Object, p: DVec3, face: u8, fp: f64, cos: f64, dn: DVec3) -> Vec3 {
    let seed = obj.seed;
    // On vertical faces the footprint stretches horizontally by 1/cos.
    let fu = fp / cos.max(0.03);
    let fv = fp / (1.0 - dn.y * dn.y).sqrt().max(0.2);
    let v = p.y - obj.base;
    match &obj.material {
        Material::Facade(f) => {
            if face == FACE_TOP {
                return f.roof * (1.0 + 0.2 * fbm2(p.x, p.z, seed, 4.0, 6, 0.6, fp / cos.max(0.03))) as f32;
            }
            let (u, width, _) = obj.shape.box_face_coords(p, face);
            let height = match obj.shape {
                Shape::Box { y1, .. } => y1 - obj.base,
                _ => 10.0,
            };
            facade(f, seed, u, v, width, height, fu, fv)
        }
        Material::CarBody(colour) => {
            let (a, width, _) = obj.shape.box_face_coords(p, face);
            let paint = *colour * (0.92 + 0.08 * fbm2(a, v, seed, 0.5, 4, 0.5, fu.max(fv))) as f32;
            if face == FACE_TOP {
                return paint * 0.95;
            }
            let bumper = band(v, 0.32, 0.46, fv);
            let mut c = mix3(paint, Vec3::splat(0.08), bumper * 0.8);
            if face / 2 == 0 {
                let lamps =
                    (band(a, 0.12, 0.42, fu) + band(a, width - 0.42, width - 0.12, fu)) * band(v, 0.62, 0.78, fv);
                let lamp = if face == 1 { Vec3::new(0.85, 0.85, 0.8) } else { Vec3::new(0.6, 0.08, 0.06) };
                c = mix3(c, lamp, lamps);
            }
            c
        }
        Material::CarCabin(colour) => {
            if face == FACE_TOP {
                return *colour * 0.9;
            }
            let (a, width, _) = obj.shape.box_face_coords(p, face);
            let (y0, y1) = match obj.shape {
                Shape::Box { y0, y1, .. } => (y0 - obj.base, y1 - obj.base),
                _ => (0.0, 1.0),
            };
            let glass = band(a, 0.08, width - 0.08, fu) * band(v, y0 + 0.04, y1 - 0.04, fv);
            let pane = Vec3::new(0.07, 0.08, 0.1) * (1.0 + 0.8 * ((v - y0) / (y1 - y0)).clamp(0.0, 1.0)) as f32;
            mix3(*colour, pane, glass)
        }
        Material::CarUnder => {
            let mut c = Vec3::splat(0.035);
            if face / 2 == 2 {
                let (a, width, _) = obj.shape.box_face_coords(p, face);
                for centre in [0.45, width - 0.45] {
                    let r = ((a - centre).powi(2) + (v - 0.32).powi(2)).sqrt();
                    let tyre = band(r, -1.0, 0.32, fu.max(fv));
                    let rim = band(r, -1.0, 0.19, fu.max(fv));
                    c = mix3(c, Vec3::splat(0.06), tyre);
                    c = mix3(c, Vec3::splat(0.38), rim);
                }
            }
            c
        }
        Material::Metal(colour) => {
            let u = cylinder_u(&obj.shape, p);
            *colour * (0.9 + 0.1 * fbm2(u, v, seed, 1.0, 6, 0.6, fu.max(fv))) as f32
        }
        Material::Sign(style) => {
            let (a, width, _) = obj.shape.box_face_coords(p, face);
            let (y0, y1) = match obj.shape {
                Shape::Box { y0, y1, .. } => (y0 - obj.base, y1 - obj.base),
                _ => (0.0, 1.0),
            };
            if face / 2 != 0 {
                return Vec3::splat(0.4);
            }
            let inner = band(a, 0.06, width - 0.06, fu) * band(v, y0 + 0.06, y1 - 0.06, fv);
            let (field, border) = match style {
                0 => (Vec3::new(0.08, 0.22, 0.6), Vec3::splat(0.9)),
                1 => (Vec3::splat(0.9), Vec3::new(0.7, 0.06, 0.05)),
                _ => (Vec3::new(0.9, 0.7, 0.05), Vec3::splat(0.05)),
            };
            let symbol = band(a, 0.22, width - 0.22, fu) * band(v, y0 + 0.25, y1 - 0.25, fv);
            mix3(mix3(border, field, inner), border, 0.7 * symbol)
        }
        Material::Bark => {
            let u = cylinder_u(&obj.shape, p);
            let n = fbm2(u * 4.0, v * 0.5, seed, 1.0, 6, 0.6, 4.0 * fu.max(fv));
            Vec3::new(0.3, 0.22, 0.15) * (0.75 + 0.5 * n) as f32
        }
        Material::Foliage(tint) => {
            let n = fbm3([p.x, p.y, p.z], seed, 1.2, 6, 0.65, fp / cos.max(0.1));
            let holes = smoothstep(-0.5, -0.2, n);
            *tint * Vec3::new(0.13, 0.24, 0.07) * (0.35 + 0.65 * holes as f32) * (1.0 + 0.9 * n) as f32
        }
    }
}

/// Arc-length coordinate around a cylinder.
fn cylinder_u(shape: &Shape, p: DVec3) -> f64 {
    match *shape {
        Shape::Cylinder { c, r, .. } => r * (p.z - c.y).atan2(p.x - c.x),
        Shape::Box { .. } | Shape::Ellipsoid { .. } => p.x + p.z,
    }
}

/// A building face: brick, plaster, concrete panels or a glass curtain wall; windows with
/// frames on a floor grid, shop windows on some ground floors, a plinth and a cornice.
/// (u, v) = position along the face and height above the ground, `width` x `height` the
/// face size, (fu, fv) the footprint along u and v.
#[allow(clippy::too_many_arguments)]
fn facade(f: &Facade, seed: u64, u: f64, v: f64, width: f64, height: f64, fu: f64, fv: f64) -> Vec3 {
    let iso = (fu * fv).sqrt();
    let fmax = fu.max(fv);
    // Window masks first: where a pane covers the whole footprint the wall is not needed.
    let margin = 0.6;
    let windows = (f.kind != FacadeKind::Glass).then(|| {
        let sp = f.win_sp;
        let span = (width - 2.0 * margin).max(0.0);
        let u0 = margin + 0.5 * (span - floor(span / sp) * sp);
        let m = 0.5 * (sp - f.win_w);
        let uu = u - u0;
        let first = if f.shop { f.floor_h } else { 0.0 };
        let in_u = band(u, margin, width - margin, fu);
        let in_v = band(v, first, height - 0.8, fv);
        let glass =
            pulse(uu - m, sp, f.win_w / sp, fu) * pulse(v - f.sill, f.floor_h, f.win_h / f.floor_h, fv) * in_u * in_v;
        let frame = pulse(uu - m + 0.1, sp, (f.win_w + 0.2) / sp, fu)
            * pulse(v - f.sill + 0.1, f.floor_h, (f.win_h + 0.2) / f.floor_h, fv)
            * in_u
            * in_v;
        let wi = floor(uu / sp);
        let wj = floor((v - f.sill + 0.1) / f.floor_h);
        let lit = cell_jitter(wi, wj, seed ^ 0x77, sp.min(f.floor_h), fmax);
        let in_floor = v - f.sill - floor((v - f.sill) / f.floor_h) * f.floor_h;
        let rise = (in_floor / f.win_h).clamp(0.0, 1.0);
        let pane = f.glass * (1.0 + 1.2 * lit + 0.6 * rise) as f32;
        (glass, frame, pane, in_u)
    });
    let covered = windows.is_some_and(|w| w.0 >= 1.0);
    let mut wall = if covered {
        Vec3::ZERO
    } else {
        match f.kind {
            FacadeKind::Brick => {
                let row = floor(v * (1.0 / 0.075));
                let off = if (row as i64) & 1 == 1 { 0.12 } else { 0.0 };
                let rows = lod(0.075, fv);
                let mh = pulse(v, 0.075, 0.16, fv);
                let mv = 0.05 + rows * (pulse(u + off, 0.24, 0.05, fu) - 0.05);
                let mortar = 1.0 - (1.0 - mh) * (1.0 - mv);
                let jit = rows * cell_jitter(floor((u + off) * (1.0 / 0.24)), row, seed, 0.075, fmax);
                let grime = fbm2(u, v, seed, 3.0, 6, 0.5, iso);
                let brick = f.wall * (1.0 + 0.35 * jit + 0.12 * grime) as f32;
                mix3(brick, Vec3::splat(0.62), mortar)
            }
            FacadeKind::Plaster => {
                let streak = (value2(u * (1.0 / 0.9), v * (1.0 / 6.0), seed ^ 5) - 0.5) * lod(0.9, fu);
                f.wall * (1.0 + 0.08 * fbm2(u, v, seed, 2.0, 7, 0.62, iso) + 0.12 * streak) as f32
            }
            FacadeKind::Panels => {
                let (pw, ph) = (1.8, f.floor_h);
                let seam = 1.0 - (1.0 - pulse(u, pw, 0.03 / pw, fu)) * (1.0 - pulse(v, ph, 0.03 / ph, fv));
                let jit = cell_jitter(floor(u / pw), floor(v / ph), seed, pw.min(ph), fmax);
                let panel = f.wall * (1.0 + 0.16 * jit + 0.08 * fbm2(u, v, seed, 1.0, 7, 0.6, iso)) as f32;
                mix3(panel, f.wall * 0.5, seam)
            }
            FacadeKind::Glass => {
                let (pw, ph) = (1.5, 0.5 * f.floor_h);
                let mullion = 1.0 - (1.0 - pulse(u, pw, 0.07 / pw, fu)) * (1.0 - pulse(v, ph, 0.1 / ph, fv));
                let jit = cell_jitter(floor(u / pw), floor(v / ph), seed, pw.min(ph), fmax);
                let spandrel = pulse(v, f.floor_h, 0.6 / f.floor_h, fv);
                let pane = f.wall * (1.0 + 0.5 * jit + 0.5 * smoothstep(0.0, height, v)) as f32;
                let pane = mix3(pane, f.wall * 0.6 + Vec3::splat(0.05), spandrel);
                mix3(pane, Vec3::splat(0.28), mullion)
            }
        }
    };
    if let Some((glass, frame, pane, in_u)) = windows {
        wall = mix3(wall, f.trim, (frame - glass).max(0.0));
        wall = mix3(wall, pane, glass);
        if f.shop {
            let shop = pulse(u - margin, 4.5, 0.75, fu) * band(v, 0.35, f.floor_h - 0.55, fv) * in_u;
            let sign = band(v, f.floor_h - 0.5, f.floor_h - 0.12, fv) * in_u;
            let sign_c = Vec3::new(
                (0.3 + 0.6 * ((seed >> 8) & 0xFF) as f64 / 255.0) as f32,
                (0.3 + 0.6 * ((seed >> 16) & 0xFF) as f64 / 255.0) as f32,
                (0.3 + 0.6 * ((seed >> 24) & 0xFF) as f64 / 255.0) as f32,
            );
            wall = mix3(wall, sign_c, sign);
            wall = mix3(wall, f.glass * 1.4, shop);
        }
    }
    let plinth = band(v, -10.0, 0.45, fv);
    wall = mix3(wall, wall * 0.6, plinth);
    let cornice = band(v, height - 0.45, height + 1.0, fv);
    mix3(wall, f.trim * 0.8, cornice)
}
