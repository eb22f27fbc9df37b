//! Object placement along the road network: buildings (with trees in their gaps), parked
//! cars, street lamps and signs, street trees, each kind by its own function, each object
//! kept clear of every road's lanes. The random draws of one road side come from one
//! stream in a fixed order (buildings, cars, poles, trees), so the world of a seed is
//! reproducible.

use std::collections::HashMap;
use std::f64::consts::TAU;

use glam::{DVec2, DVec3, Vec3};

use super::params::WorldParams;
use super::rng::Rng;
use super::road::Road;
use super::scene::{Facade, FacadeKind, Group, Material, Object, Shape};
use super::terrain::Terrain;
use super::texture::value2;

/// Cell size of the index used while placing objects (m).
const PLACE_CELL: f64 = 32.0;
/// The placement index answers distances up to this (m).
const PLACE_REACH: f64 = 24.0;

/// Purpose of the [`Rng::derive`] streams of the objects.
const STREAM_OBJECTS: u64 = 0x000B_1EC7;

/// Objects as they are placed, closed into groups.
#[derive(Default)]
pub(crate) struct Builder {
    pub objects: Vec<Object>,
    pub groups: Vec<Group>,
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

/// What every placement function reads: the roads and their index, the terrain and the
/// street cross-section.
struct Site<'a> {
    roads: &'a [Road],
    index: PlaceIndex,
    terrain: &'a Terrain,
    params: &'a WorldParams,
    seed: u64,
    lanes: f64,
    asphalt: f64,
    corridor: f64,
    kerb: f64,
}

/// The placed objects and how many of each kind.
#[derive(Default)]
pub(crate) struct Placed {
    pub builder: Builder,
    pub buildings: usize,
    pub parked_cars: usize,
    pub poles: usize,
    pub trees: usize,
}

/// Places the objects beside both sides of every road element, each only where it keeps
/// clear of every road's lanes (and buildings of every corridor), so the camera never
/// drives through an object.
pub(crate) fn place_objects(seed: u64, params: &WorldParams, terrain: &Terrain, roads: &[Road]) -> Placed {
    let lanes = params.lanes_half();
    let asphalt = params.asphalt_half();
    let corridor = params.corridor_half();
    let kerb = asphalt + params.curb_width_m;
    let site = Site { roads, index: PlaceIndex::new(roads), terrain, params, seed, lanes, asphalt, corridor, kerb };
    let mut out = Placed::default();
    for ri in 0..roads.len() {
        for side in [1.0f64, -1.0] {
            let mut r = Rng::derive(seed, STREAM_OBJECTS, (ri as u64) * 2 + (side > 0.0) as u64);
            buildings(&site, ri, side, &mut r, &mut out);
            parked_cars(&site, ri, side, &mut r, &mut out);
            poles(&site, ri, side, &mut r, &mut out);
            street_trees(&site, ri, side, &mut r, &mut out);
        }
    }
    out
}

/// Buildings along one side of road `ri`, with trees in some of the gaps.
fn buildings(site: &Site<'_>, ri: usize, side: f64, r: &mut Rng, out: &mut Placed) {
    let (roads, index, params, seed) = (site.roads, &site.index, site.params, site.seed);
    let (asphalt, corridor) = (site.asphalt, site.corridor);
    let h = |p: DVec2| site.terrain.height(p.x, p.y);
    let road = &roads[ri];
    let len = road.curve.length();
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
                if r.chance(0.7) && index.clear(roads, &disc_points(c, rh), asphalt + 0.5) {
                    let base = h(c);
                    let trunk = r.range(1.8, 3.2);
                    out.builder.add(
                        Shape::Cylinder { c, r: r.range(0.15, 0.3), y0: base - 1.0, y1: base + trunk },
                        Material::Bark,
                        base,
                        r.next_u64(),
                    );
                    let rv = r.range(2.0, 4.0);
                    out.builder.add(
                        Shape::Ellipsoid { c: DVec3::new(c.x, base + trunk + 0.55 * rv, c.y), rh, rv },
                        Material::Foliage(rgb(r.range(0.7, 1.1), r.range(0.85, 1.15), r.range(0.6, 1.0))),
                        base,
                        r.next_u64(),
                    );
                    out.trees += 1;
                    out.builder.close();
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
        let style = facade_style(r);
        let bseed = r.next_u64();
        let mid = s + 0.5 * width;
        if mid > len {
            break;
        }
        let (p, t) = road.curve.point(mid);
        let right = DVec2::new(-t.y, t.x);
        let c = p + right * (side * (corridor + setback + 0.5 * depth));
        let pts = box_points(c, t, 0.5 * width, 0.5 * depth, 2.0);
        if index.clear(roads, &pts, corridor + 0.2) {
            let ground = pts.iter().map(|&q| h(q)).fold(f64::INFINITY, f64::min);
            let base = h(c);
            out.builder.add(
                Shape::Box { c, u: t, hu: 0.5 * width, hw: 0.5 * depth, y0: ground - 1.5, y1: base + height },
                Material::Facade(Box::new(style)),
                base,
                bseed,
            );
            out.buildings += 1;
            out.builder.close();
        }
        s += width + if r.chance(0.3) { r.range(0.5, 4.0) } else { 0.0 };
    }
}

/// Parked cars in the parking strip: body, cabin and a dark underbody (wheels and shadow).
fn parked_cars(site: &Site<'_>, ri: usize, side: f64, r: &mut Rng, out: &mut Placed) {
    let (roads, index, params) = (site.roads, &site.index, site.params);
    let (lanes, asphalt) = (site.lanes, site.asphalt);
    let h = |p: DVec2| site.terrain.height(p.x, p.y);
    let road = &roads[ri];
    let len = road.curve.length();
    // Parked cars: body, cabin and a dark underbody (wheels and shadow).
    if params.parking_width_m > 0.0 {
        let mut s = r.range(0.0, 6.0);
        while s < len {
            let car_len = r.range(3.9, 4.9);
            let car_w = r.range(1.7, 1.9);
            let park = r.chance(params.parked_car_density);
            let colour = car_colour(r);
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
            if !index.fits(roads, &pts, ri, lanes + 0.1, asphalt + 0.3, lanes + 0.15) {
                continue;
            }
            let base = pts.iter().map(|&q| h(q)).fold(f64::INFINITY, f64::min);
            let cseed = r.next_u64();
            out.builder.add(
                Shape::Box { c, u, hu: 0.5 * car_len - 0.25, hw: 0.5 * car_w - 0.06, y0: base - 0.3, y1: base + 0.36 },
                Material::CarUnder,
                base,
                cseed,
            );
            out.builder.add(
                Shape::Box { c, u, hu: 0.5 * car_len, hw: 0.5 * car_w, y0: base + 0.32, y1: base + 0.95 },
                Material::CarBody(colour),
                base,
                cseed,
            );
            out.builder.add(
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
            out.parked_cars += 1;
            out.builder.close();
        }
    }
}

/// Street lamps and signs near the curb.
fn poles(site: &Site<'_>, ri: usize, side: f64, r: &mut Rng, out: &mut Placed) {
    let (roads, index) = (site.roads, &site.index);
    let (asphalt, corridor, kerb) = (site.asphalt, site.corridor, site.kerb);
    let h = |p: DVec2| site.terrain.height(p.x, p.y);
    let road = &roads[ri];
    let len = road.curve.length();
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
        if !index.fits(roads, &disc_points(c, prad + 0.05), ri, asphalt, corridor, asphalt + 0.2) {
            continue;
        }
        let base = h(c);
        out.builder.add(
            Shape::Cylinder { c, r: prad, y0: base - 0.5, y1: base + pheight },
            Material::Metal(rgb(0.42, 0.43, 0.45)),
            base,
            pseed,
        );
        if lamp {
            // The arm reaches over the parking strip, above anything that drives there.
            let toward = -right * side;
            out.builder.add(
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
            out.builder.add(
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
            out.builder.add(
                Shape::Box { c, u: t, hu: 0.03, hw: 0.32, y0: base + pheight - 0.64, y1: base + pheight },
                Material::Sign(sign_style),
                base,
                pseed,
            );
        }
        out.poles += 1;
        out.builder.close();
    }
}

/// Street trees at the back of the sidewalk.
fn street_trees(site: &Site<'_>, ri: usize, side: f64, r: &mut Rng, out: &mut Placed) {
    let (roads, index, params) = (site.roads, &site.index, site.params);
    let (lanes, corridor, kerb) = (site.lanes, site.corridor, site.kerb);
    let h = |p: DVec2| site.terrain.height(p.x, p.y);
    let road = &roads[ri];
    let len = road.curve.length();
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
        if !index.fits(roads, &disc_points(c, 0.3), ri, kerb + 0.3, corridor, kerb + 0.3)
            || !index.clear(roads, &disc_points(c, rh), lanes + 0.3)
        {
            continue;
        }
        let base = h(c);
        out.builder.add(
            Shape::Cylinder { c, r: 0.18, y0: base - 0.5, y1: base + trunk + 0.3 },
            Material::Bark,
            base,
            tseed,
        );
        out.builder.add(
            Shape::Ellipsoid { c: DVec3::new(c.x, base + trunk + 0.6 * rv, c.y), rh, rv },
            Material::Foliage(rgb(0.9, 1.0, 0.8)),
            base,
            tseed ^ 1,
        );
        out.trees += 1;
        out.builder.close();
    }
}
