//! The procedural world of one sequence: the terrain, the road network along the route and
//! the objects beside it (`place`), all analytic primitives (`scene`) so that a ray hit, and
//! with it depth and ground-truth flow, is exact.
//!
//! World axes: x and z horizontal, y up (metres). A heading h points along (sin h, cos h)
//! in (x, z) and grows when turning left.

use std::collections::HashMap;

use glam::{DVec2, DVec3};

use super::motion::Route;
use super::params::WorldParams;
use super::place::place_objects;
use super::road::{Curve, Road};
use super::scene::{Group, Object, FAR};
use super::terrain::Terrain;

/// Cell size of the coarse index of object groups (m).
pub(crate) const BUCKET: f64 = 64.0;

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
        let margin = DVec2::splat(FAR + 500.0);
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
        let placed = place_objects(seed, &params, &terrain, &roads);
        params.road_elements = roads.len();
        params.buildings = placed.buildings;
        params.parked_cars = placed.parked_cars;
        params.poles = placed.poles;
        params.trees = placed.trees;
        let b = placed.builder;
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
