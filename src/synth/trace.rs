//! Ray casting against one frame's neighbourhood of the world: the terrain and the objects
//! near the camera, found through a fan of bins around the camera and a uniform grid built
//! per frame. Which objects a ray hits does not depend on these structures, only how fast it
//! is found.

use glam::{DVec2, DVec3};

use super::motion::Cam;
use super::road::RoadQuery;
use super::scene::FAR;
use super::texture::floor;
use super::world::World;
use super::Intrinsics;

/// The per-frame grid covers the square of this half size around the camera (m).
const GRID_HALF: f64 = FAR + 10.0;
const GRID_CELL: f64 = 12.0;

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Surface {
    Sky,
    Ground,
    Object { id: u32, face: u8 },
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct Hit {
    /// Ray parameter; with the ray directions used here (camera z = 1) it is the z-depth.
    pub t: f64,
    pub surface: Surface,
}

/// Road elements near a ground point: the nearest one and the distance of the second.
pub(crate) struct RoadInfo {
    pub best: Option<(RoadQuery, f64)>,
    pub second: f64,
}

/// The objects and road elements near one camera position, binned into square cells in a
/// CSR layout. Which objects a ray hits does not depend on the grid, only how fast it is
/// found, so the grids of consecutive frames agree exactly.
pub(crate) struct Scene<'w> {
    pub world: &'w World,
    x0: f64,
    z0: f64,
    n: usize,
    /// Per cell: its range of `obj_items` and the highest object top in it.
    cells: Vec<Cell>,
    obj_items: Vec<Item>,
    road_start: Vec<u32>,
    road_ids: Vec<u32>,
    top: f64,
    fan: Fan,
}

/// The object groups in front of the camera by the horizontal direction they subtend from
/// it: bins over u = tan(azimuth) in the camera's yaw frame, each bin's groups sorted by
/// horizontal distance. Every ray cast here (primary rays, and the flow's visibility rays
/// from the next camera) starts at the camera, so a ray needs only its bin's groups up to
/// its current best hit, and a rising ray stops once it is above all that remain. This is
/// several times cheaper than walking the grid; the grid remains for rays outside the fan.
struct Fan {
    origin: DVec3,
    /// Horizontal unit vectors: the camera's forward direction and a perpendicular.
    fwd: DVec2,
    side: DVec2,
    u0: f64,
    inv_bin: f64,
    bins: usize,
    start: Vec<u32>,
    items: Vec<FanItem>,
}

#[derive(Debug, Clone, Copy, Default)]
struct FanItem {
    /// Horizontal distance from the camera to the group's bounding circle.
    near: f64,
    top: f64,
    /// Highest top of this and all farther groups of the bin.
    rest_top: f64,
    cx: f64,
    cz: f64,
    r2: f64,
    first: u32,
    count: u32,
}

impl Fan {
    /// `groups`: the groups of the scene. The fan covers the directions of every pixel of
    /// the camera (with a margin of two bins); a bin is two pixels wide.
    fn new(world: &World, groups: &[u32], cam: &Cam, k: &Intrinsics) -> Fan {
        let f = cam.r.z_axis;
        let fwd = DVec2::new(f.x, f.z).normalize_or(DVec2::Y);
        let side = DVec2::new(fwd.y, -fwd.x);
        let u_of = |d: DVec3| {
            let h = DVec2::new(d.x, d.z);
            h.dot(side) / h.dot(fwd)
        };
        let (mut u_lo, mut u_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let (w, h) = ((k.width - 1) as f64, (k.height - 1) as f64);
        for i in 0..=16 {
            let s = i as f64 / 16.0;
            for (x, y) in [(s * w, 0.0), (s * w, h), (0.0, s * h), (w, s * h)] {
                let u = u_of(ray_dir(cam, k, x, y));
                u_lo = u_lo.min(u);
                u_hi = u_hi.max(u);
            }
        }
        let bin = 2.0 / k.fx;
        let (u0, u1) = (u_lo - 2.0 * bin, u_hi + 2.0 * bin);
        let bins = ((u1 - u0) / bin).ceil().max(1.0) as usize;
        let inv_bin = 1.0 / bin;
        let origin = cam.c;
        let oh = DVec2::new(origin.x, origin.z);
        // (near, group id, first bin, last bin), nearest first.
        let mut spans = Vec::new();
        const EDGE: f64 = std::f64::consts::FRAC_PI_2 - 1e-6;
        for &gid in groups {
            let g = &world.groups[gid as usize];
            let q = g.circle.0 - oh;
            let (dist, r) = (q.length(), g.circle.1.sqrt());
            let (lo, hi) = if dist <= r * (1.0 + 1e-9) + 1e-9 {
                (0, bins - 1)
            } else {
                let theta = q.dot(side).atan2(q.dot(fwd));
                let alpha = (r / dist).asin();
                let (t0, t1) = (theta - alpha, theta + alpha);
                if t1 <= -EDGE || t0 >= EDGE {
                    continue;
                }
                // Widened a little against rounding in tan and in the rays' u.
                let (a, b) = (t0.max(-EDGE).tan(), t1.min(EDGE).tan());
                let (a, b) = (a - 1e-9 * (1.0 + a.abs()), b + 1e-9 * (1.0 + b.abs()));
                let (lo, hi) = (floor((a - u0) * inv_bin), floor((b - u0) * inv_bin));
                if hi < 0.0 || lo >= bins as f64 {
                    continue;
                }
                (lo.max(0.0) as usize, (hi as usize).min(bins - 1))
            };
            spans.push(((dist - r).max(0.0), gid, lo, hi));
        }
        spans.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut pairs = Vec::new();
        for &(near, gid, lo, hi) in &spans {
            let g = &world.groups[gid as usize];
            let item = FanItem {
                near,
                top: g.top,
                rest_top: g.top,
                cx: g.circle.0.x,
                cz: g.circle.0.y,
                r2: g.circle.1,
                first: g.first,
                count: g.count,
            };
            for b in lo..=hi {
                pairs.push((b as u32, item));
            }
        }
        let (start, mut items) = csr(bins, &pairs);
        for b in 0..bins {
            let mut rest = f64::NEG_INFINITY;
            for it in items[start[b] as usize..start[b + 1] as usize].iter_mut().rev() {
                rest = rest.max(it.top);
                it.rest_top = rest;
            }
        }
        Fan { origin, fwd, side, u0, inv_bin, bins, start, items }
    }
}

/// A grid cell: items `start..end` and the highest top among them (a ray above that in the
/// cell skips the cell's objects). One struct, so the DDA's step touches one cache line.
#[derive(Debug, Clone, Copy)]
struct Cell {
    start: u32,
    end: u32,
    top: f64,
}

/// A group of objects (`count` from `first`) in a grid cell, with its bounding circle
/// inline so that most ray tests touch nothing but this list.
#[derive(Debug, Clone, Copy, Default)]
struct Item {
    cx: f64,
    cz: f64,
    r2: f64,
    first: u32,
    count: u32,
}

fn csr<T: Copy + Default>(n_cells: usize, pairs: &[(u32, T)]) -> (Vec<u32>, Vec<T>) {
    let mut start = vec![0u32; n_cells + 1];
    for &(cell, _) in pairs {
        start[cell as usize + 1] += 1;
    }
    for i in 0..n_cells {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut ids = vec![T::default(); pairs.len()];
    for &(cell, id) in pairs {
        ids[fill[cell as usize] as usize] = id;
        fill[cell as usize] += 1;
    }
    (start, ids)
}

impl<'w> Scene<'w> {
    /// The scene around camera `cam` (intrinsics `k` bound the fan of directions).
    pub fn new(world: &'w World, cam: &Cam, k: &Intrinsics) -> Self {
        let centre = DVec2::new(cam.c.x, cam.c.z);
        let n = (2.0 * GRID_HALF / GRID_CELL).ceil() as usize;
        let (x0, z0) = (centre.x - GRID_HALF, centre.y - GRID_HALF);
        let (lo_w, hi_w) = (DVec2::new(x0, z0), DVec2::new(x0, z0) + DVec2::splat(n as f64 * GRID_CELL));
        let cell_range = |lo: DVec2, hi: DVec2| {
            let a = ((lo - lo_w) / GRID_CELL).floor().max(DVec2::ZERO);
            let b = ((hi - lo_w) / GRID_CELL).floor().min(DVec2::splat(n as f64 - 1.0));
            (a.x as usize, a.y as usize, b.x as usize, b.y as usize)
        };
        let mut items = Vec::new();
        let mut top = f64::NEG_INFINITY;
        let mut cell_top = vec![f64::NEG_INFINITY; n * n];
        let mut groups = world.groups_near(lo_w, hi_w);
        groups.retain(|&gid| {
            let g = &world.groups[gid as usize];
            !(g.hi.x < lo_w.x || g.hi.y < lo_w.y || g.lo.x > hi_w.x || g.lo.y > hi_w.y)
        });
        for &gid in &groups {
            let g = &world.groups[gid as usize];
            top = top.max(g.top);
            let (ax, az, bx, bz) = cell_range(g.lo, g.hi);
            let item = Item { cx: g.circle.0.x, cz: g.circle.0.y, r2: g.circle.1, first: g.first, count: g.count };
            for cz in az..=bz {
                for cx in ax..=bx {
                    items.push(((cz * n + cx) as u32, item));
                    cell_top[cz * n + cx] = cell_top[cz * n + cx].max(g.top);
                }
            }
        }
        let (obj_start, obj_items) = csr(n * n, &items);
        let cells = (0..n * n).map(|i| Cell { start: obj_start[i], end: obj_start[i + 1], top: cell_top[i] }).collect();
        let mut pairs = Vec::new();
        // A road element matters to a cell only within the corridor (plus margin) of it.
        let reach = world.params.corridor_half() + 1.0;
        let half_diag = GRID_CELL * std::f64::consts::FRAC_1_SQRT_2;
        for (id, r) in world.roads.iter().enumerate() {
            let (lo, hi) = (r.lo - DVec2::splat(reach), r.hi + DVec2::splat(reach));
            if hi.x < lo_w.x || hi.y < lo_w.y || lo.x > hi_w.x || lo.y > hi_w.y {
                continue;
            }
            let (ax, az, bx, bz) = cell_range(lo, hi);
            for cz in az..=bz {
                for cx in ax..=bx {
                    let centre = lo_w + DVec2::new(cx as f64 + 0.5, cz as f64 + 0.5) * GRID_CELL;
                    if r.curve.query(centre).dist <= reach + half_diag {
                        pairs.push(((cz * n + cx) as u32, id as u32));
                    }
                }
            }
        }
        let (road_start, road_ids) = csr(n * n, &pairs);
        let fan = Fan::new(world, &groups, cam, k);
        Scene { world, x0, z0, n, cells, obj_items, road_start, road_ids, top, fan }
    }

    fn cell_of(&self, p: DVec2) -> Option<usize> {
        let cx = floor((p.x - self.x0) / GRID_CELL);
        let cz = floor((p.y - self.z0) / GRID_CELL);
        let n = self.n as f64;
        (cx >= 0.0 && cz >= 0.0 && cx < n && cz < n).then(|| cz as usize * self.n + cx as usize)
    }

    /// The nearest road element to a ground point, and the distance of the second nearest.
    pub fn road_info(&self, p: DVec2) -> RoadInfo {
        let mut info = RoadInfo { best: None, second: f64::INFINITY };
        let Some(cell) = self.cell_of(p) else { return info };
        let (a, b) = (self.road_start[cell] as usize, self.road_start[cell + 1] as usize);
        let mut best_d = f64::INFINITY;
        for &id in &self.road_ids[a..b] {
            let road = &self.world.roads[id as usize];
            let q = road.curve.query(p);
            if q.dist < best_d {
                info.second = best_d;
                best_d = q.dist;
                info.best = Some((q, road.s0));
            } else if q.dist < info.second {
                info.second = q.dist;
            }
        }
        info
    }

    /// Casts the ray o + t d (t > 0).
    pub fn cast(&self, o: DVec3, d: DVec3) -> Hit {
        let t_far = FAR / d.length();
        let ground = self.world.terrain.intersect(o, d, t_far);
        let mut best = ground.unwrap_or(t_far);
        let mut surface = if ground.is_some() { Surface::Ground } else { Surface::Sky };
        if let Some((t, id, face)) = self.cast_objects(o, d, best, false) {
            best = t;
            surface = Surface::Object { id, face };
        }
        Hit { t: if surface == Surface::Sky { f64::INFINITY } else { best }, surface }
    }

    /// True when anything lies on the ray o + t d for 0 < t < t_limit (a shadow-ray query:
    /// it stops at the first hit found, nearest or not).
    pub fn blocked(&self, o: DVec3, d: DVec3, t_limit: f64) -> bool {
        self.world.terrain.meets_before(o, d, t_limit) || self.cast_objects(o, d, t_limit, true).is_some()
    }

    /// The nearest object hit before `t_limit` (with `any`, the first one found): a 2-D DDA
    /// through the grid cells in ray order, stopping once a hit lies within the cell being left.
    fn cast_objects(&self, o: DVec3, d: DVec3, t_limit: f64, any: bool) -> Option<(f64, u32, u8)> {
        match self.cast_fan(o, d, t_limit, any) {
            Some(hit) => hit,
            None => self.cast_grid(o, d, t_limit, any),
        }
    }

    /// [`Self::cast_objects`] through the fan; None when the ray is not one of the fan's
    /// (another origin, or a direction outside it).
    #[allow(clippy::option_option)]
    fn cast_fan(&self, o: DVec3, d: DVec3, t_limit: f64, any: bool) -> Option<Option<(f64, u32, u8)>> {
        let fan = &self.fan;
        if o != fan.origin {
            return None;
        }
        let dh = DVec2::new(d.x, d.z);
        let ahead = dh.dot(fan.fwd);
        if ahead <= 0.0 {
            return None;
        }
        let bin = floor((dh.dot(fan.side) / ahead - fan.u0) * fan.inv_bin);
        if !(bin >= 0.0 && bin < fan.bins as f64) {
            return None;
        }
        let bin = bin as usize;
        let mut t_best = t_limit;
        if d.y > 0.0 {
            t_best = t_best.min((self.top - o.y) / d.y);
        }
        let dd = dh.length_squared();
        let inv_h = 1.0 / dd.sqrt();
        let mut best = None;
        for it in &fan.items[fan.start[bin] as usize..fan.start[bin + 1] as usize] {
            let t_near = it.near * inv_h;
            if t_near >= t_best {
                break;
            }
            if d.y > 0.0 {
                // Rising: above this group when reaching it, it misses; above all the
                // farther ones too, everything left misses.
                let y = o.y + d.y * t_near;
                if y > it.rest_top {
                    break;
                }
                if y > it.top {
                    continue;
                }
            }
            // The ray's horizontal line misses the group's bounding circle.
            let (qx, qz) = (o.x - it.cx, o.z - it.cz);
            let cross = qx * d.z - qz * d.x;
            if cross * cross > it.r2 * dd {
                continue;
            }
            for id in it.first..it.first + it.count {
                if let Some((t, face)) = self.world.objects[id as usize].shape.intersect(o, d, t_best) {
                    t_best = t;
                    best = Some((t, id, face));
                    if any {
                        return Some(best);
                    }
                }
            }
        }
        Some(best)
    }

    /// [`Self::cast_objects`] by walking the grid.
    fn cast_grid(&self, o: DVec3, d: DVec3, t_limit: f64, any: bool) -> Option<(f64, u32, u8)> {
        let mut t_end = t_limit;
        if d.y > 0.0 {
            t_end = t_end.min((self.top - o.y) / d.y);
        }
        if t_end <= 0.0 {
            return None;
        }
        let n = self.n as i64;
        let fx = (o.x - self.x0) / GRID_CELL;
        let fz = (o.z - self.z0) / GRID_CELL;
        let (mut cx, mut cz) = (floor(fx) as i64, floor(fz) as i64);
        let setup = |f: f64, c: i64, dd: f64| -> (i64, f64, f64) {
            if dd > 0.0 {
                (1, ((c + 1) as f64 - f) * GRID_CELL / dd, GRID_CELL / dd)
            } else if dd < 0.0 {
                (-1, (c as f64 - f) * GRID_CELL / dd, -GRID_CELL / dd)
            } else {
                (0, f64::INFINITY, f64::INFINITY)
            }
        };
        let (sx, mut next_x, dtx) = setup(fx, cx, d.x);
        let (sz, mut next_z, dtz) = setup(fz, cz, d.z);
        let mut best: Option<(f64, u32, u8)> = None;
        let mut t_best = t_end;
        let dd = d.x * d.x + d.z * d.z;
        let mut t_enter = 0.0;
        // Groups spanning several cells are tested once (a small mailbox of recent ones).
        let mut recent = [u32::MAX; 8];
        let mut slot = 0;
        // t_enter < t_best holds on every iteration: at the start (t_end > 0) and after each
        // step (the loop leaves once t_best <= t_exit).
        while (cx as u64) < n as u64 && (cz as u64) < n as u64 {
            let cell = (cz * n + cx) as usize;
            let t_exit = if next_x < next_z { next_x } else { next_z };
            let Cell { start, end, top } = self.cells[cell];
            let (a, b) = (start as usize, end as usize);
            // The ray's lowest point in this cell; above the cell's highest object it hits nothing.
            if a != b && o.y + d.y * if d.y > 0.0 { t_enter } else { t_exit } <= top {
                for it in &self.obj_items[a..b] {
                    // Division-free rejects against the bounding circle: the ray's horizontal
                    // line misses it, it lies behind the origin, or it begins beyond the best hit.
                    let (qx, qz) = (o.x - it.cx, o.z - it.cz);
                    let along = qx * d.x + qz * d.z;
                    let cross = qx * d.z - qz * d.x;
                    let slack = it.r2 * dd - cross * cross;
                    if slack < 0.0 || (along > 0.0 && qx * qx + qz * qz > it.r2) {
                        continue;
                    }
                    let beyond = -along - t_best * dd;
                    if beyond > 0.0 && beyond * beyond > slack {
                        continue;
                    }
                    if recent.contains(&it.first) {
                        continue;
                    }
                    recent[slot & 7] = it.first;
                    slot += 1;
                    for id in it.first..it.first + it.count {
                        if let Some((t, face)) = self.world.objects[id as usize].shape.intersect(o, d, t_best) {
                            t_best = t;
                            best = Some((t, id, face));
                            if any {
                                return best;
                            }
                        }
                    }
                }
            }
            if t_best <= t_exit {
                break;
            }
            t_enter = t_exit;
            if next_x <= next_z {
                cx += sx;
                next_x += dtx;
            } else {
                cz += sz;
                next_z += dtz;
            }
        }
        best
    }
}

/// Ray direction (camera z component 1) through image point (x, y) of a camera.
#[inline]
pub(crate) fn ray_dir(cam: &Cam, k: &Intrinsics, x: f64, y: f64) -> DVec3 {
    cam.r * DVec3::new((x - k.cx) * (1.0 / k.fx), (y - k.cy) * (1.0 / k.fy), 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{Sequence, SynthConfig};

    /// The fan is an acceleration structure only: it must find exactly the hits of the grid
    /// walk, for primary rays and for the visibility rays of the flow.
    #[test]
    fn fan_and_grid_find_the_same_hits() {
        let config = SynthConfig { frames: 30, seed: 4, width: 160, height: 48, ..Default::default() };
        let seq = Sequence::new(&config, 0).unwrap();
        let k = seq.intrinsics;
        let mut checked = 0;
        for i in [0, 12, 29] {
            let cam = &seq.cams[i];
            let scene = Scene::new(&seq.world, cam, &k);
            for y in 0..k.height {
                for x in 0..k.width {
                    let d = ray_dir(cam, &k, x as f64 + 0.25, y as f64 + 0.5);
                    let limit = FAR / d.length();
                    let fan = scene.cast_fan(cam.c, d, limit, false).expect("pixel ray outside the fan");
                    assert_eq!(fan, scene.cast_grid(cam.c, d, limit, false), "frame {i} pixel ({x}, {y})");
                    for frac in [0.3, 0.9] {
                        let any = scene.cast_fan(cam.c, d, limit * frac, true).unwrap().is_some();
                        assert_eq!(any, scene.cast_grid(cam.c, d, limit * frac, true).is_some());
                    }
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 3 * 160 * 48);
    }
}
