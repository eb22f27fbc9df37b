//! The parameters of one sequence's world: the street cross-section, the terrain, the
//! building, car and tree densities, the sun; drawn per seed and written to `meta.json`.

use serde::Serialize;

use super::rng::Rng;
use super::terrain::TERRAIN_SPACING;

/// Purpose of the [`Rng::derive`] stream of the parameters.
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
