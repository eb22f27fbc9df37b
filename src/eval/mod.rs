//! KITTI odometry evaluation: the official segment metric of the devkit (t_rel, r_rel, by
//! length and by speed), ATE with optional Umeyama alignment, consecutive-frame RPE, and
//! the devkit's plots as PNG.
//!
//! The errors are computed in f64 with a general matrix inverse, and the segments are
//! chosen with the devkit's own f32 path distances, so the figures agree with the f32
//! devkit to well within 1e-5 relative on t_rel and 1e-4 on r_rel, per length too.
//!
//! ```no_run
//! use std::path::Path;
//! use deepavo::eval::{evaluate_sequence, load_pair, Align};
//! let (gt, est) = load_pair(Path::new("poses/00.txt"), Path::new("results/00.txt"))?;
//! let report = evaluate_sequence("00", &gt, &est, Align::None)?;
//! println!("t_rel {:.4} %  r_rel {:.4} deg/100m", report.kitti.t_rel_percent, report.kitti.r_rel_deg_per_100m);
//! # Ok::<(), deepavo::Error>(())
//! ```

pub mod align;
pub mod linalg;
pub mod metric;
pub mod plot;

use std::path::{Path, PathBuf};

use serde::Serialize;

pub use align::{align_poses, alignment, ate, rpe, umeyama, Align, AteReport, ErrorStats, RpeReport, Similarity};
pub use metric::{segment_errors, summarize, trajectory_distances, LengthBin, SegmentError, SegmentSummary, SpeedBin};
pub use plot::{write_error_plots, write_plots, ERROR_PLOT_SIZE, PATH_PLOT_SIZE};

use crate::error::{Error, Result};
use crate::io::kitti::Pose;

/// All figures for one sequence (one ground-truth file against one estimate).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SequenceReport {
    pub name: String,
    pub frames: usize,
    /// The devkit metric; flattened so the sequence object carries `t_rel_percent`,
    /// `r_rel_deg_per_100m`, `segments` directly.
    #[serde(flatten)]
    pub kitti: SegmentSummary,
    pub ate: AteReport,
    pub rpe: RpeReport,
    /// The individual segments (not written to JSON: thousands per sequence).
    #[serde(skip)]
    pub segment_errors: Vec<SegmentError>,
}

/// The result of an evaluation run: the pooled metric over all segments of all sequences
/// (the devkit's summary, not a mean of per-sequence means), pooled ATE/RPE over all
/// frames, and the per-sequence reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    #[serde(flatten)]
    pub pooled: SegmentSummary,
    pub ate: AteReport,
    pub rpe: RpeReport,
    pub sequences: Vec<SequenceReport>,
}

/// Evaluates one estimate against its ground truth: the devkit metric on the raw
/// estimate (the benchmark does not align), ATE after `align`, and RPE with the
/// estimated translations scaled by the alignment's scale.
pub fn evaluate_sequence(name: &str, gt: &[Pose], est: &[Pose], align: Align) -> Result<SequenceReport> {
    // A translation this large overflows the squared errors to infinity: name the pose
    // instead of reporting a non-finite figure.
    for (which, poses) in [("ground truth", gt), ("estimate", est)] {
        if let Some(i) = poses.iter().position(|p| p.0.iter().any(|v| !v.is_finite() || v.abs() > 1e100)) {
            return Err(Error::Invalid(format!(
                "{name}: {which} pose {i} (line {}) has a value that is not finite or above 1e100 m: {:?}",
                i + 1,
                poses[i].0
            )));
        }
    }
    let segment_errors = segment_errors(gt, est)?;
    let ate = ate(gt, est, align)?;
    let rpe = rpe(gt, est, ate.transform.scale)?;
    Ok(SequenceReport {
        name: name.to_string(),
        frames: gt.len(),
        kitti: summarize(&segment_errors),
        ate,
        rpe,
        segment_errors,
    })
}

/// Pools per-sequence reports the way the devkit forms its average: the metric is the mean
/// over every segment of every sequence, ATE and RPE statistics are over every frame.
pub fn pool(sequences: Vec<SequenceReport>) -> Result<Report> {
    let Some(first) = sequences.first() else {
        return Err(Error::Invalid("no sequences to evaluate".into()));
    };
    let align = first.ate.align;
    let all_segments: Vec<SegmentError> = sequences.iter().flat_map(|s| s.segment_errors.iter().copied()).collect();
    let ate_errors: Vec<f64> = sequences.iter().flat_map(|s| s.ate.errors.iter().copied()).collect();
    let rpe_t: Vec<f64> = sequences.iter().flat_map(|s| s.rpe.translation_errors.iter().copied()).collect();
    let rpe_r: Vec<f64> = sequences.iter().flat_map(|s| s.rpe.rotation_errors.iter().copied()).collect();
    let single_scale = if sequences.len() == 1 { first.ate.scale } else { None };
    Ok(Report {
        pooled: summarize(&all_segments),
        ate: AteReport {
            align,
            scale: single_scale,
            error_m: ErrorStats::from_values(&ate_errors),
            transform: if sequences.len() == 1 { first.ate.transform } else { Similarity::IDENTITY },
            errors: ate_errors,
        },
        rpe: RpeReport {
            scale: if sequences.len() == 1 { first.rpe.scale } else { None },
            translation_m: ErrorStats::from_values(&rpe_t),
            rotation_deg: ErrorStats::from_values(&rpe_r),
            translation_errors: rpe_t,
            rotation_errors: rpe_r,
        },
        sequences,
    })
}

/// Evaluates several `(name, ground truth, estimate)` sequences and pools them.
pub fn evaluate(sequences: &[(&str, &[Pose], &[Pose])], align: Align) -> Result<Report> {
    let reports =
        sequences.iter().map(|(name, gt, est)| evaluate_sequence(name, gt, est, align)).collect::<Result<Vec<_>>>()?;
    pool(reports)
}

/// A metric that came out NaN or infinite is an error, never a figure. The one undefined
/// case that is not an error: with no KITTI segment (every path under 100 m) t_rel and
/// r_rel are "n/a" (the tables say why; JSON has null), and the ATE and RPE still stand.
pub fn check_finite(report: &Report) -> Result<()> {
    let mut figures = vec![("ATE", report.ate.error_m.rmse)];
    if report.pooled.segments > 0 {
        figures.push(("t_rel", report.pooled.t_rel_percent));
        figures.push(("r_rel", report.pooled.r_rel_deg_per_100m));
    }
    for (name, v) in figures {
        if !v.is_finite() {
            return Err(Error::Invalid(format!("the evaluation gave a non-finite {name} ({v}): check the pose files")));
        }
    }
    Ok(())
}

/// The report as the JSON `deepavo eval --json` prints.
pub fn to_json(report: &Report) -> Result<String> {
    serde_json::to_string_pretty(report).map_err(|e| Error::Invalid(format!("JSON encoding failed: {e}")))
}

/// One sequence evaluated as `deepavo eval --gt GT --est EST --json` does it: the report,
/// checked for non-finite figures, as JSON (for the bindings).
pub fn report_json(name: &str, gt: &[Pose], est: &[Pose], align: Align) -> Result<String> {
    let report = pool(vec![evaluate_sequence(name, gt, est, align)?])?;
    check_finite(&report)?;
    to_json(&report)
}

/// Reads a ground-truth file and an estimate file, and checks they have the same number of
/// poses (the metric pairs them by frame index), naming both files and counts if not.
/// Reads a ground truth and an estimate, KITTI or TUM each (`io::tum::read_trajectory`),
/// as pose lists of one length: two KITTI files pose by pose (the same count is required);
/// two TUM files by timestamp (each ground-truth time takes the estimate within
/// `MAX_TIME_DIFFERENCE` s, evo's default; unmatched times are dropped); a KITTI and a TUM
/// file by order (a KITTI file has no times), with the same count required.
pub fn load_pair(gt_path: &Path, est_path: &Path) -> Result<(Vec<Pose>, Vec<Pose>)> {
    use crate::io::tum::{associate, read_trajectory, Trajectory};
    let (gt, est) = match (read_trajectory(gt_path)?, read_trajectory(est_path)?) {
        (Trajectory::Tum(gt), Trajectory::Tum(est)) => {
            let pairs = associate(&gt, &est, MAX_TIME_DIFFERENCE);
            if pairs.len() < 2 {
                return Err(Error::file(
                    est_path,
                    format!(
                        "{} of its {} times are within {MAX_TIME_DIFFERENCE} s of the ground truth's ({} poses): \
                         a trajectory needs at least 2",
                        pairs.len(),
                        est.len(),
                        gt.len()
                    ),
                ));
            }
            return Ok(pairs.into_iter().unzip());
        }
        (gt, est) => (untimed(gt), untimed(est)),
    };
    if gt.len() != est.len() {
        return Err(Error::file(
            est_path,
            format!(
                "{} poses, but the ground truth {} has {}; an estimate needs one pose per frame",
                est.len(),
                gt_path.display(),
                gt.len()
            ),
        ));
    }
    Ok((gt, est))
}

/// The largest time difference (s) at which two TUM poses are the same frame's.
pub const MAX_TIME_DIFFERENCE: f64 = 0.01;

fn untimed(t: crate::io::tum::Trajectory) -> Vec<Pose> {
    match t {
        crate::io::tum::Trajectory::Kitti(p) => p,
        crate::io::tum::Trajectory::Tum(p) => p.into_iter().map(|(_, pose)| pose).collect(),
    }
}

/// One sequence of a folder evaluation: its name and the two files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SequenceFiles {
    pub name: String,
    pub gt: PathBuf,
    pub est: PathBuf,
}

/// Pairs `gt_dir/NAME.txt` with `est_dir/NAME.txt`, the devkit's layout (`poses/00.txt`,
/// `results/00.txt`). With `names`, exactly those sequences (numbers are zero-padded to two
/// digits, so `3` means `03`) and a missing file is an error; without, every `.txt` in
/// `est_dir` that has a ground-truth file, in name order.
pub fn find_sequences(gt_dir: &Path, est_dir: &Path, names: Option<&[String]>) -> Result<Vec<SequenceFiles>> {
    let pair = |name: &str| SequenceFiles {
        name: name.to_string(),
        gt: gt_dir.join(format!("{name}.txt")),
        est: est_dir.join(format!("{name}.txt")),
    };
    let mut found = Vec::new();
    match names {
        Some(names) => {
            for raw in names {
                let raw = raw.trim();
                if raw.is_empty() {
                    continue;
                }
                let name = match raw.parse::<u32>() {
                    Ok(n) => format!("{n:02}"),
                    Err(_) => raw.to_string(),
                };
                // A name is a file stem inside the two folders, never a path out of them.
                if !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
                    return Err(Error::Invalid(format!(
                        "--sequences: '{raw}' is not a sequence name (letters, digits, '_' and '-' only)"
                    )));
                }
                if found.iter().any(|f: &SequenceFiles| f.name == name) {
                    return Err(Error::Invalid(format!("--sequences: '{name}' is given twice")));
                }
                let files = pair(&name);
                for path in [&files.gt, &files.est] {
                    if !path.is_file() {
                        return Err(Error::file(path, format!("no pose file for sequence {name}")));
                    }
                }
                found.push(files);
            }
        }
        None => {
            let entries = std::fs::read_dir(est_dir).map_err(|e| Error::io(est_dir, e))?;
            let mut stems = Vec::new();
            for entry in entries {
                let path = entry.map_err(|e| Error::io(est_dir, e))?.path();
                if path.is_file() && path.extension().is_some_and(|x| x == "txt") {
                    if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
                        stems.push(stem.to_string());
                    }
                }
            }
            stems.sort();
            found.extend(stems.iter().map(|s| pair(s)).filter(|f| f.gt.is_file()));
        }
    }
    if found.is_empty() {
        return Err(Error::file(
            est_dir,
            format!("no sequence has both an estimate here and a ground-truth file in {}", gt_dir.display()),
        ));
    }
    Ok(found)
}
