//! The official KITTI odometry metric, a line-by-line port of the devkit's
//! `evaluate_odometry.cpp`: relative errors over segments of 100..800 m of ground-truth
//! path, starting every 10 frames, averaged overall, by length and by speed.
//!
//! Pose algebra (general 4x4 inverse, products), the errors, `acos` and the sums are f64;
//! only the path distances that pick each segment's end frame follow the devkit's f32, so
//! the same frame pairs are evaluated (see [`trajectory_distances`]).

use serde::Serialize;

use super::linalg::{inverse4, mul4, rotation_angle, translation_norm};
use crate::error::{Error, Result};
use crate::io::kitti::Pose;

/// Segment lengths of the benchmark, in metres of ground-truth path.
pub const SEGMENT_LENGTHS: [f64; 8] = [100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0];
/// A segment starts every this many frames (one second at 10 Hz).
pub const SEGMENT_STEP: usize = 10;
/// Frame period the devkit assumes when it turns frame counts into speeds.
pub const FRAME_PERIOD_S: f64 = 0.1;
/// Speed-bin centres (m/s); a segment belongs to every bin within `SPEED_BIN_HALF_WIDTH`.
pub const SPEED_BIN_CENTRES: [f64; 12] = [2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 24.0];
pub const SPEED_BIN_HALF_WIDTH: f64 = 2.0;
/// The devkit writes a length or speed bin only when it holds at least this many segments.
pub const MIN_BIN_SEGMENTS: usize = 3;

const PERCENT: f64 = 100.0;
const DEG_PER_100M: f64 = 180.0 / std::f64::consts::PI * 100.0;

/// The error of one segment, in the devkit's raw units (per metre of nominal length).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SegmentError {
    pub first_frame: usize,
    pub last_frame: usize,
    /// Nominal segment length (m), the divisor of both errors.
    pub length_m: f64,
    /// Translation error per metre (m/m).
    pub t_err: f64,
    /// Rotation error per metre (rad/m).
    pub r_err: f64,
    /// Average speed over the segment (m/s), `length / (0.1 * frames)`.
    pub speed_m_s: f64,
}

/// Mean errors of the segments in one length bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LengthBin {
    pub length_m: f64,
    pub segments: usize,
    pub t_rel_percent: f64,
    pub r_rel_deg_per_100m: f64,
}

/// Mean errors of the segments in one (overlapping) speed bin.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpeedBin {
    pub speed_m_s: f64,
    pub speed_km_h: f64,
    pub segments: usize,
    pub t_rel_percent: f64,
    pub r_rel_deg_per_100m: f64,
}

/// The KITTI metric over a set of segments (one sequence or several pooled). With no
/// segments (a ground-truth path under 100 m) the means are NaN, written as `null` in JSON,
/// because the devkit's average is undefined there, not zero.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentSummary {
    /// Mean translation error, percent of segment length.
    pub t_rel_percent: f64,
    /// Mean rotation error, degrees per 100 m (the unit of the DeepAVO paper's tables).
    pub r_rel_deg_per_100m: f64,
    pub segments: usize,
    /// The same means in the devkit's raw units (m/m and rad/m, as in its `stats.txt`).
    pub t_err_m_per_m: f64,
    pub r_err_rad_per_m: f64,
    pub by_length: Vec<LengthBin>,
    pub by_speed: Vec<SpeedBin>,
}

/// Cumulative ground-truth path length at every frame: `dist[0] = 0`,
/// `dist[i] = dist[i-1] + |t_i - t_{i-1}|`.
///
/// Accumulated in f32 exactly as the devkit does, on purpose: these distances only decide
/// which frame ends each segment (the first one strictly past `dist[first] + len`), and
/// the f32 running sum drifts by centimetres over kilometres, enough to move some segment
/// ends by one frame. Summing in f64 would evaluate slightly different frame pairs than the
/// benchmark (about 4e-5 relative on the 100 m t_rel of sequence 00, 3e-4 on its r_rel);
/// with the devkit's distances the segments are the same and only the error arithmetic,
/// done in f64 below, differs.
pub fn trajectory_distances(gt: &[Pose]) -> Vec<f32> {
    let mut dist = Vec::with_capacity(gt.len());
    let mut acc = 0.0f32;
    for (i, p) in gt.iter().enumerate() {
        if i > 0 {
            let a = gt[i - 1].translation();
            let b = p.translation();
            let (dx, dy, dz) = ((a[0] - b[0]) as f32, (a[1] - b[1]) as f32, (a[2] - b[2]) as f32);
            acc += (dx * dx + dy * dy + dz * dz).sqrt();
        }
        dist.push(acc);
    }
    dist
}

/// The first frame whose path distance exceeds `dist[first] + length` (strictly), as
/// `lastFrameFromSegmentLength` in the devkit (in its f32). The devkit scans linearly;
/// distances never decrease, so a binary search finds the same frame.
fn last_frame(dist: &[f32], first: usize, length: f64) -> Option<usize> {
    let target = dist[first] + length as f32;
    let last = first + dist[first..].partition_point(|&d| d <= target);
    (last < dist.len()).then_some(last)
}

/// Checks that two trajectories can be compared frame by frame.
pub(crate) fn check_lengths(gt: &[Pose], est: &[Pose]) -> Result<()> {
    if gt.len() != est.len() {
        return Err(Error::Invalid(format!(
            "ground truth has {} poses but the estimate has {}; KITTI evaluation pairs them frame by frame",
            gt.len(),
            est.len()
        )));
    }
    if gt.is_empty() {
        return Err(Error::Invalid("no poses to evaluate".into()));
    }
    Ok(())
}

fn invert(p: &Pose, what: &str, frame: usize) -> Result<[[f64; 4]; 4]> {
    inverse4(&p.to_4x4()).ok_or_else(|| Error::Invalid(format!("{what} pose of frame {frame} is singular")))
}

/// Every segment error of one sequence, in the devkit's order (by start frame, then by
/// length). Poses are paired by index; the path length comes from the ground truth only.
pub fn segment_errors(gt: &[Pose], est: &[Pose]) -> Result<Vec<SegmentError>> {
    check_lengths(gt, est)?;
    let dist = trajectory_distances(gt);
    let mut errors = Vec::new();
    for first in (0..gt.len()).step_by(SEGMENT_STEP) {
        let mut inverses = None;
        for &length in &SEGMENT_LENGTHS {
            let Some(last) = last_frame(&dist, first, length) else { continue };
            let (inv_g, inv_e) = match inverses {
                Some(pair) => pair,
                None => {
                    let pair = (invert(&gt[first], "ground-truth", first)?, invert(&est[first], "estimated", first)?);
                    inverses = Some(pair);
                    pair
                }
            };
            let delta_gt = mul4(&inv_g, &gt[last].to_4x4());
            let delta_est = mul4(&inv_e, &est[last].to_4x4());
            let inv_delta_est = inverse4(&delta_est)
                .ok_or_else(|| Error::Invalid(format!("estimated pose of frame {last} is singular")))?;
            let err = mul4(&inv_delta_est, &delta_gt);
            let frames = (last - first + 1) as f64;
            errors.push(SegmentError {
                first_frame: first,
                last_frame: last,
                length_m: length,
                t_err: translation_norm(&err) / length,
                r_err: rotation_angle(&err) / length,
                speed_m_s: length / (FRAME_PERIOD_S * frames),
            });
        }
    }
    Ok(errors)
}

/// Plain means of (t, r) over the segments `keep` selects, with their count.
fn mean_of(errors: &[SegmentError], keep: impl Fn(&SegmentError) -> bool) -> (f64, f64, usize) {
    let (mut t, mut r, mut n) = (0.0, 0.0, 0usize);
    for e in errors.iter().filter(|e| keep(e)) {
        t += e.t_err;
        r += e.r_err;
        n += 1;
    }
    (t / n as f64, r / n as f64, n)
}

/// Averages segment errors as the devkit does: overall, per length (|len - L| < 1) and
/// per speed bin (|speed - c| < 2, bins overlap); bins with fewer than three segments are
/// left out, as the devkit leaves them out of its plot data.
pub fn summarize(errors: &[SegmentError]) -> SegmentSummary {
    let (t, r, n) = mean_of(errors, |_| true);
    let by_length = SEGMENT_LENGTHS
        .iter()
        .filter_map(|&length| {
            let (t, r, n) = mean_of(errors, |e| (e.length_m - length).abs() < 1.0);
            (n >= MIN_BIN_SEGMENTS).then_some(LengthBin {
                length_m: length,
                segments: n,
                t_rel_percent: t * PERCENT,
                r_rel_deg_per_100m: r * DEG_PER_100M,
            })
        })
        .collect();
    let by_speed = SPEED_BIN_CENTRES
        .iter()
        .filter_map(|&speed| {
            let (t, r, n) = mean_of(errors, |e| (e.speed_m_s - speed).abs() < SPEED_BIN_HALF_WIDTH);
            (n >= MIN_BIN_SEGMENTS).then_some(SpeedBin {
                speed_m_s: speed,
                speed_km_h: speed * 3.6,
                segments: n,
                t_rel_percent: t * PERCENT,
                r_rel_deg_per_100m: r * DEG_PER_100M,
            })
        })
        .collect();
    SegmentSummary {
        t_rel_percent: t * PERCENT,
        r_rel_deg_per_100m: r * DEG_PER_100M,
        segments: n,
        t_err_m_per_m: t,
        r_err_rad_per_m: r,
        by_length,
        by_speed,
    }
}
