//! The route and the vehicle's motion along it: straight stretches, gentle curves and
//! 90-degree turns at intersections; a speed profile with accelerations, stops and stretches
//! up to 25 m/s, sampled at 10 Hz; yaw from the road heading, pitch and roll from the road
//! slope plus a small vibration, height from the terrain. The camera is 1.65 m above the
//! road in the vehicle's rightmost lane.

use std::f64::consts::FRAC_PI_2;

use glam::{DMat3, DVec2, DVec3};

use super::params::WorldParams;
use super::rng::Rng;
use super::road::{left, tangent, Curve};
use super::terrain::Terrain;
use super::texture::value2;

pub(crate) const CAMERA_HEIGHT: f64 = 1.65;
pub(crate) const FRAME_DT: f64 = 0.1;
pub(crate) const MAX_SPEED: f64 = 25.0;
/// Substeps of the speed simulation per frame.
const SUBSTEPS: usize = 20;
/// The heading stays within this of the initial one, so the route never turns back on itself.
const HEADING_LIMIT: f64 = FRAC_PI_2 + 0.6;
/// Side roads reach this far beyond an intersection (m).
const STUB: f64 = 90.0;

const STREAM_ROUTE: u64 = 0x2007E;
const STREAM_MOTION: u64 = 0x30710;

/// One piece of the vehicle's path (its lane centre): straight when `sweep` is 0, else an
/// arc of `radius` turning by `sweep` (+ = left).
#[derive(Debug, Clone)]
pub(crate) struct Piece {
    pub start: DVec2,
    pub h0: f64,
    pub s0: f64,
    pub len: f64,
    pub radius: f64,
    pub sweep: f64,
}

impl Piece {
    /// Position and heading at arc length `s` from the piece start.
    pub fn at(&self, s: f64) -> (DVec2, f64) {
        if self.sweep == 0.0 {
            (self.start + tangent(self.h0) * s, self.h0)
        } else {
            let sg = self.sweep.signum();
            let c = self.start + left(self.h0) * (sg * self.radius);
            let h = self.h0 + sg * s / self.radius;
            (c - left(h) * (sg * self.radius), h)
        }
    }

    /// The road's centre line, `lane_off` to the left of the vehicle's lane.
    pub fn centre_line(&self, lane_off: f64) -> Curve {
        if self.sweep == 0.0 {
            Curve::Line { a: self.start + left(self.h0) * lane_off, dir: tangent(self.h0), len: self.len }
        } else {
            let sg = self.sweep.signum();
            let c = self.start + left(self.h0) * (sg * self.radius);
            Curve::Arc { c, r: self.radius - sg * lane_off, h0: self.h0, sweep: self.sweep }
        }
    }

    fn end(&self) -> (DVec2, f64) {
        self.at(self.len)
    }
}

#[derive(Debug, Clone, Copy)]
pub(crate) struct Stop {
    pub s: f64,
    pub dwell: f64,
}

/// A speed limit over [s0, s1] (curves and turns).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Limit {
    pub s0: f64,
    pub s1: f64,
    pub v: f64,
}

#[derive(Debug, Clone, Default)]
pub(crate) struct Route {
    pub pieces: Vec<Piece>,
    /// Centre lines of the crossing and continuing streets at intersections.
    pub side_roads: Vec<Curve>,
    pub stops: Vec<Stop>,
    pub limits: Vec<Limit>,
    /// (start arc length, cruise speed) per straight, in order.
    pub cruise: Vec<(f64, f64)>,
    pub turns: usize,
    pub crossings: usize,
}

impl Route {
    /// Position and heading at route arc length s (clamped to the route).
    pub fn at(&self, s: f64) -> (DVec2, f64) {
        let i = self.pieces.partition_point(|p| p.s0 <= s).saturating_sub(1);
        let p = &self.pieces[i];
        p.at((s - p.s0).clamp(0.0, p.len))
    }

    fn cruise_at(&self, s: f64) -> f64 {
        let i = self.cruise.partition_point(|c| c.0 <= s).saturating_sub(1);
        self.cruise[i].1
    }

    /// Plans a route of at least `needed` metres. Each step draws from its own stream, so a
    /// longer route starts with the same pieces as a shorter one of the same seed.
    pub fn plan(seed: u64, needed: f64, params: &WorldParams) -> Route {
        let lane_off = params.lane_offset();
        let corridor = params.corridor_half();
        let mut route = Route::default();
        let (mut pos, mut h, mut s) = (DVec2::ZERO, 0.0f64, 0.0f64);
        let push = |route: &mut Route, pos: &mut DVec2, h: &mut f64, s: &mut f64, len: f64, radius: f64, sweep| {
            let p = Piece { start: *pos, h0: *h, s0: *s, len, radius, sweep };
            let (e, he) = p.end();
            route.pieces.push(p);
            *pos = e;
            *h = he;
            *s += len;
        };
        let mut r0 = Rng::derive(seed, STREAM_ROUTE, 0);
        let (cruise, first) = cruise_and_length(&mut r0);
        route.cruise.push((0.0, cruise));
        push(&mut route, &mut pos, &mut h, &mut s, first.max(150.0), 0.0, 0.0);
        let mut k = 1;
        while s < needed {
            let mut r = Rng::derive(seed, STREAM_ROUTE, k);
            k += 1;
            let event = r.uniform();
            if event < 0.4 {
                // A 90-degree turn at an intersection.
                let (can_left, can_right) = (h + FRAC_PI_2 <= HEADING_LIMIT, h - FRAC_PI_2 >= -HEADING_LIMIT);
                let dir = match (can_left, can_right) {
                    (true, true) => r.sign(),
                    (true, false) => 1.0,
                    _ => -1.0,
                };
                let radius = if dir > 0.0 { lane_off + r.range(10.0, 15.0) } else { r.range(8.5, 12.0) };
                let rc = radius - dir * lane_off;
                let p0c = pos + left(h) * lane_off;
                let x = p0c + tangent(h) * rc;
                let h1 = h + dir * FRAC_PI_2;
                route.side_roads.push(Curve::Line { a: p0c, dir: tangent(h), len: rc + STUB });
                route.side_roads.push(Curve::Line { a: x - tangent(h1) * STUB, dir: tangent(h1), len: STUB + rc });
                if r.chance(0.5) {
                    route.stops.push(Stop { s: s - 2.0, dwell: r.range(1.0, 6.0) });
                }
                let len = radius * FRAC_PI_2;
                let v = (r.range(1.8, 3.0) * radius).sqrt();
                route.limits.push(Limit { s0: s, s1: s + len, v });
                push(&mut route, &mut pos, &mut h, &mut s, len, radius, dir * FRAC_PI_2);
                route.turns += 1;
            } else if event < 0.75 {
                // A gentle curve.
                let radius = r.range(150.0, 600.0);
                let mut sweep = r.range(10.0f64, 40.0).to_radians() * r.sign();
                if (h + sweep).abs() > HEADING_LIMIT {
                    sweep = -sweep;
                }
                let len = radius * sweep.abs();
                let v = (r.range(2.0, 3.0) * radius).sqrt().min(MAX_SPEED);
                route.limits.push(Limit { s0: s, s1: s + len, v });
                push(&mut route, &mut pos, &mut h, &mut s, len, radius, sweep);
            }
            // The straight that follows, maybe with a crossing street and a stop.
            let (cruise, len) = cruise_and_length(&mut r);
            let start = s;
            route.cruise.push((start, cruise));
            if event >= 0.75 || r.chance(0.3) {
                let at = r.range(25.0, (len - 25.0).max(26.0)).min(len - 1.0);
                let x = pos + tangent(h) * at + left(h) * lane_off;
                route.side_roads.push(Curve::Line { a: x - left(h) * STUB, dir: left(h), len: 2.0 * STUB });
                if r.chance(0.4) {
                    route.stops.push(Stop { s: start + at - corridor - 2.0, dwell: r.range(1.0, 6.0) });
                }
                route.crossings += 1;
            } else if len > 150.0 && r.chance(0.15) {
                // Traffic ahead.
                route.stops.push(Stop { s: start + r.range(40.0, len - 20.0), dwell: r.range(2.0, 8.0) });
            }
            push(&mut route, &mut pos, &mut h, &mut s, len, 0.0, 0.0);
        }
        route.stops.sort_by(|a, b| a.s.total_cmp(&b.s));
        route.stops.retain(|st| st.s > 5.0);
        route
    }
}

/// Cruise speed and length of a straight: town street, arterial road or fast road (long
/// enough to reach its speed).
fn cruise_and_length(r: &mut Rng) -> (f64, f64) {
    match r.uniform() {
        x if x < 0.45 => (r.range(8.0, 14.0), r.range(60.0, 300.0)),
        x if x < 0.8 => (r.range(14.0, 20.0), r.range(120.0, 450.0)),
        _ => (r.range(21.0, MAX_SPEED + 1.0), r.range(350.0, 1000.0)),
    }
}

/// The vehicle's arc length and speed at each frame.
#[derive(Debug, Clone)]
pub(crate) struct Motion {
    pub s: Vec<f64>,
    pub v: Vec<f64>,
    pub stops: usize,
}

/// Simulates the speed along the route: a speed controller with acceleration, braking and
/// jerk limits that follows the cruise speed, slows for curves (braking curve ahead of each
/// limit) and halts at stop points for their dwell time.
pub(crate) fn simulate(seed: u64, route: &Route, frames: usize) -> Motion {
    const DT: f64 = FRAME_DT / SUBSTEPS as f64;
    const BRAKE_COMFORT: f64 = 1.6;
    const BRAKE_MAX: f64 = 4.0;
    const JERK: f64 = 3.0;
    let mut r = Rng::derive(seed, STREAM_MOTION, 0);
    let mut v = if r.chance(0.4) { 0.0 } else { r.range(5.0, 15.0).min(route.cruise[0].1) };
    let mut dwell = if v == 0.0 { r.range(0.5, 2.0) } else { 0.0 };
    let (mut s, mut a) = (0.0f64, 0.0f64);
    let mut next_stop = 0;
    let mut next_limit = 0;
    let mut stops = 0;
    let wobble_seed = r.next_u64();
    let mut out = Motion { s: Vec::with_capacity(frames), v: Vec::with_capacity(frames), stops: 0 };
    for _frame in 0..frames {
        out.s.push(s);
        out.v.push(v);
        for _ in 0..SUBSTEPS {
            if dwell > 0.0 {
                dwell -= DT;
                v = 0.0;
                a = 0.0;
                continue;
            }
            // Cruise speed with a slow wander of +-1.5 m/s, so straights have accelerations too.
            let wander = 3.0 * (value2(s / 120.0, 0.5, wobble_seed) - 0.5);
            let mut target = (route.cruise_at(s) + wander).clamp(3.0, MAX_SPEED);
            while next_limit < route.limits.len() && route.limits[next_limit].s1 < s {
                next_limit += 1;
            }
            for lim in route.limits[next_limit..].iter().take_while(|l| l.s0 < s + 400.0) {
                let allowed =
                    if s >= lim.s0 { lim.v } else { (lim.v * lim.v + 2.0 * BRAKE_COMFORT * (lim.s0 - s)).sqrt() };
                target = target.min(allowed);
            }
            if let Some(stop) = route.stops.get(next_stop) {
                let ds = stop.s - s;
                target = target.min((2.0 * BRAKE_COMFORT * ds.max(0.0)).sqrt());
                if ds < 1.0 && v < 0.1 {
                    v = 0.0;
                    a = 0.0;
                    dwell = stop.dwell;
                    next_stop += 1;
                    stops += 1;
                    continue;
                }
            }
            let a_max = 2.2 * (1.0 - 0.5 * v / MAX_SPEED);
            let desired = (2.0 * (target - v)).clamp(-BRAKE_MAX, a_max);
            // Braking may build up four times faster than acceleration (a driver reacts).
            a += (desired - a).clamp(-4.0 * JERK * DT, JERK * DT);
            v = (v + a * DT).clamp(0.0, MAX_SPEED);
            if v == 0.0 && a < 0.0 {
                a = 0.0;
            }
            s += v * DT;
        }
    }
    out.stops = stops;
    out
}

/// A camera pose: rotation camera-to-world (columns: camera x right, y down, z forward in
/// world axes) and the camera centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Cam {
    pub r: DMat3,
    pub c: DVec3,
}

/// Small smooth vibration: sums of three sinusoids per channel.
#[derive(Debug, Clone)]
pub(crate) struct Vibration {
    channels: [[(f64, f64, f64); 3]; 3],
}

impl Vibration {
    pub fn new(seed: u64) -> Self {
        let mut r = Rng::derive(seed, STREAM_MOTION, 1);
        // Amplitudes: pitch 0.15 deg, roll 0.1 deg, bounce 6 mm (per sinusoid).
        let amps = [0.15f64.to_radians(), 0.1f64.to_radians(), 0.006];
        let mut channels = [[(0.0, 0.0, 0.0); 3]; 3];
        for (ch, amp) in channels.iter_mut().zip(amps) {
            for sin in ch.iter_mut() {
                *sin = (amp * r.range(0.5, 1.0), r.range(0.7, 3.5), r.range(0.0, std::f64::consts::TAU));
            }
        }
        Vibration { channels }
    }

    /// (pitch, roll, bounce) at time t and speed v: none at standstill, full from 12 m/s.
    fn at(&self, t: f64, v: f64) -> [f64; 3] {
        let k = (v / 12.0).min(1.0);
        let mut out = [0.0; 3];
        for (o, ch) in out.iter_mut().zip(&self.channels) {
            *o = k * ch.iter().map(|&(a, f, p)| a * (std::f64::consts::TAU * f * t + p).sin()).sum::<f64>();
        }
        out
    }
}

/// Where the camera sits on the vehicle: its height above the road (m) and its downward
/// tilt (rad).
pub(crate) struct Mount {
    pub height: f64,
    pub pitch: f64,
}

/// The camera pose at route position s, time t and speed v.
pub(crate) fn camera_pose(
    route: &Route,
    terrain: &Terrain,
    vib: &Vibration,
    mount: &Mount,
    s: f64,
    t: f64,
    v: f64,
) -> Cam {
    let (p, h) = route.at(s);
    let g = terrain.gradient(p.x, p.y);
    let [vp, vr, vb] = vib.at(t, v);
    let fwd = tangent(h);
    let right = -left(h);
    // Positive pitch looks up (an uphill road); the mount's tilt looks down.
    let pitch = g.dot(fwd).atan() + vp - mount.pitch;
    let roll = -g.dot(right).atan() + vr;
    let base =
        DMat3::from_cols(DVec3::new(right.x, 0.0, right.y), DVec3::new(0.0, -1.0, 0.0), DVec3::new(fwd.x, 0.0, fwd.y));
    let r = base * DMat3::from_rotation_x(pitch) * DMat3::from_rotation_z(roll);
    let c = DVec3::new(p.x, terrain.height(p.x, p.y) + mount.height + vb, p.y);
    Cam { r, c }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_join_without_gaps() {
        let params = WorldParams::random(3);
        let route = Route::plan(3, 5000.0, &params);
        for w in route.pieces.windows(2) {
            let (e, he) = w[0].end();
            assert!((e - w[1].start).length() < 1e-9 && (he - w[1].h0).abs() < 1e-12);
        }
        let last = route.pieces.last().unwrap();
        assert!(last.s0 + last.len >= 5000.0);
    }
}
