//! TUM RGB-D trajectories: one pose per line, `timestamp tx ty tz qx qy qz qw` (seconds,
//! metres, the unit quaternion of the rotation), `#` comments allowed; the format evo's
//! `evo_traj tum` reads. The pose is the camera's in the world frame, as a KITTI line's.

use std::path::Path;

use crate::error::{Error, Result};
use crate::io::kitti::{check_rotation, Pose};

/// A pose with its time (seconds).
pub type TimedPose = (f64, Pose);

/// The unit quaternion (x, y, z, w) of the rotation in `p`, w >= 0 (Shepperd's method: the
/// largest of the four candidates keeps the division well conditioned).
pub fn quaternion(p: &Pose) -> [f64; 4] {
    let r = |i: usize, j: usize| p.at(i, j);
    let trace = r(0, 0) + r(1, 1) + r(2, 2);
    let q = if trace > 0.0 {
        let s = 2.0 * (trace + 1.0).sqrt();
        [(r(2, 1) - r(1, 2)) / s, (r(0, 2) - r(2, 0)) / s, (r(1, 0) - r(0, 1)) / s, 0.25 * s]
    } else if r(0, 0) > r(1, 1) && r(0, 0) > r(2, 2) {
        let s = 2.0 * (1.0 + r(0, 0) - r(1, 1) - r(2, 2)).sqrt();
        [0.25 * s, (r(0, 1) + r(1, 0)) / s, (r(0, 2) + r(2, 0)) / s, (r(2, 1) - r(1, 2)) / s]
    } else if r(1, 1) > r(2, 2) {
        let s = 2.0 * (1.0 + r(1, 1) - r(0, 0) - r(2, 2)).sqrt();
        [(r(0, 1) + r(1, 0)) / s, 0.25 * s, (r(1, 2) + r(2, 1)) / s, (r(0, 2) - r(2, 0)) / s]
    } else {
        let s = 2.0 * (1.0 + r(2, 2) - r(0, 0) - r(1, 1)).sqrt();
        [(r(0, 2) + r(2, 0)) / s, (r(1, 2) + r(2, 1)) / s, 0.25 * s, (r(1, 0) - r(0, 1)) / s]
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sign = if q[3] < 0.0 { -1.0 } else { 1.0 };
    q.map(|v| sign * v / n)
}

/// The pose of translation `t` and unit quaternion `q` = (x, y, z, w).
pub fn pose_from(t: [f64; 3], q: [f64; 4]) -> Pose {
    let [x, y, z, w] = q;
    Pose([
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        t[0],
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        t[1],
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
        t[2],
    ])
}

/// One TUM line with full (round-trip) precision.
pub fn format_tum(time: f64, p: &Pose) -> String {
    let [x, y, z, w] = quaternion(p);
    let t = p.translation();
    format!("{time:.6} {:e} {:e} {:e} {x:e} {y:e} {z:e} {w:e}", t[0], t[1], t[2])
}

/// How far a TUM quaternion's norm may be from 1 before the line is refused (files hold a
/// few significant digits; the quaternion is normalised after this check).
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Parses TUM text; errors name `source` and the 1-based line. Times must increase.
pub fn parse_tum(text: &str, source: &Path) -> Result<Vec<TimedPose>> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut poses: Vec<TimedPose> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let trimmed = line.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let bad = |m: String| Error::file(source, format!("line {line_no}: {m}"));
        let mut v = [0.0f64; 8];
        let mut count = 0;
        for token in trimmed.split_whitespace() {
            if count == 8 {
                return Err(bad("more than 8 numbers (a TUM line is: time tx ty tz qx qy qz qw)".into()));
            }
            let x: f64 = token.parse().map_err(|_| bad(format!("'{token}' is not a number")))?;
            if !x.is_finite() {
                return Err(bad(format!("non-finite value '{token}'")));
            }
            v[count] = x;
            count += 1;
        }
        if count != 8 {
            return Err(bad(format!("{count} numbers, a TUM line has 8 (time tx ty tz qx qy qz qw)")));
        }
        let q = [v[4], v[5], v[6], v[7]];
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(bad(format!(
                "the quaternion's norm is {norm:.6}, not 1 (tolerance {QUATERNION_NORM_TOLERANCE:e})"
            )));
        }
        let pose = pose_from([v[1], v[2], v[3]], q.map(|x| x / norm));
        check_rotation(&pose.0).map_err(bad)?;
        if let Some(&(previous, _)) = poses.last() {
            if v[0] <= previous {
                return Err(bad(format!("time {} does not follow {previous}: times must increase", v[0])));
            }
        }
        poses.push((v[0], pose));
    }
    Ok(poses)
}

/// Which trajectory format a pose file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TrajectoryFormat {
    /// 12 numbers a line, the 3x4 matrix [R | t] (KITTI odometry).
    Kitti,
    /// `timestamp tx ty tz qx qy qz qw` (TUM RGB-D, evo).
    Tum,
    /// MCAP with ROS 2 PoseStamped and Path messages (Foxglove), `io::mcap_out`.
    Mcap,
}

impl TrajectoryFormat {
    /// The format of an output path: `.tum` is TUM, `.mcap` MCAP, anything else KITTI.
    pub fn for_output(path: &Path) -> Self {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("tum") => TrajectoryFormat::Tum,
            Some("mcap") => TrajectoryFormat::Mcap,
            _ => TrajectoryFormat::Kitti,
        }
    }

    /// The format of pose text, from its first line that is not blank or a comment: 8
    /// numbers are TUM, anything else is read as KITTI (whose parser names what is wrong).
    /// (MCAP is binary and written only.)
    pub fn sniff(text: &str) -> Self {
        let first = text.lines().map(str::trim).find(|l| !l.is_empty() && !l.starts_with('#'));
        match first.map(|l| l.split_whitespace().count()) {
            Some(8) => TrajectoryFormat::Tum,
            _ => TrajectoryFormat::Kitti,
        }
    }
}

/// Matches two timed trajectories: for each time of `gt`, the pose of `est` nearest in
/// time, kept when within `max_difference` seconds (evo's default is 0.01 s); each `est`
/// pose is used once. Returns the matched pairs in `gt`'s order.
pub fn associate(gt: &[TimedPose], est: &[TimedPose], max_difference: f64) -> Vec<(Pose, Pose)> {
    let mut pairs = Vec::new();
    let mut j = 0;
    for &(t, g) in gt {
        while j + 1 < est.len() && (est[j + 1].0 - t).abs() <= (est[j].0 - t).abs() {
            j += 1;
        }
        if let Some(&(te, e)) = est.get(j) {
            if (te - t).abs() <= max_difference {
                pairs.push((g, e));
                j += 1;
            }
        }
    }
    pairs
}

/// A trajectory file of either format.
#[derive(Debug, Clone, PartialEq)]
pub enum Trajectory {
    Kitti(Vec<Pose>),
    Tum(Vec<TimedPose>),
}

/// Reads a KITTI or TUM pose file (`TrajectoryFormat::sniff`), bounded as `read_poses`.
pub fn read_trajectory(path: &Path) -> Result<Trajectory> {
    let text = crate::io::read_text_input(path, "a KITTI or TUM pose file", crate::io::kitti::MAX_POSE_FILE_BYTES)?;
    let trajectory = if TrajectoryFormat::sniff(&text) == TrajectoryFormat::Tum {
        Trajectory::Tum(parse_tum(&text, path)?)
    } else {
        Trajectory::Kitti(crate::io::kitti::parse_poses(&text, path)?)
    };
    let empty = match &trajectory {
        Trajectory::Kitti(p) => p.is_empty(),
        Trajectory::Tum(p) => p.is_empty(),
    };
    if empty {
        return Err(Error::file(path, "no poses in file"));
    }
    Ok(trajectory)
}

/// Times of a KITTI sequence's frames from its `times.txt` (one number of seconds a line),
/// at least `frames` of them.
pub fn read_times(path: &Path, frames: usize) -> Result<Vec<f64>> {
    let text = crate::io::read_text_input(path, "a times.txt of frame times", crate::io::kitti::MAX_POSE_FILE_BYTES)?;
    let mut times = Vec::new();
    for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let t: f64 = line
            .trim()
            .parse()
            .map_err(|_| Error::file(path, format!("line {}: '{}' is not a time in seconds", i + 1, line.trim())))?;
        if !t.is_finite() || times.last().is_some_and(|&p| t <= p) {
            return Err(Error::file(path, format!("line {}: time {t} is not finite or does not increase", i + 1)));
        }
        times.push(t);
    }
    if times.len() < frames {
        return Err(Error::file(path, format!("{} times for {frames} frames", times.len())));
    }
    Ok(times)
}
