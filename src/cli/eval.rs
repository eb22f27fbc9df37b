//! `deepavo eval`: the KITTI odometry evaluation of pose files, one pair or whole folders,
//! as a readable table or one JSON object, with the devkit's plots on request.

use super::write_stdout;
use std::path::{Path, PathBuf};

use deepavo::eval::{
    align_poses, evaluate_sequence, find_sequences, load_pair, pool, write_error_plots, write_plots, Align, Report,
    SegmentSummary, SequenceFiles,
};
use deepavo::io::kitti::Pose;
use deepavo::{Error, Result};

#[derive(clap::Args)]
pub struct EvalArgs {
    /// Ground-truth pose file: KITTI (12 numbers a line, one line per frame) or TUM
    /// (`timestamp tx ty tz qx qy qz qw`; two TUM files are matched by time, within 0.01 s).
    #[arg(long, value_name = "FILE", requires = "est", required_unless_present = "gt_dir")]
    gt: Option<PathBuf>,
    /// Estimated pose file (KITTI or TUM), one pose per ground-truth frame.
    #[arg(long, value_name = "FILE", requires = "gt", conflicts_with_all = ["gt_dir", "est_dir"])]
    est: Option<PathBuf>,
    /// Folder of ground-truth files NN.txt (the devkit's `poses/`).
    #[arg(long, value_name = "DIR", requires = "est_dir", conflicts_with = "gt")]
    gt_dir: Option<PathBuf>,
    /// Folder of estimates NN.txt (the devkit's `results/`).
    #[arg(long, value_name = "DIR", requires = "gt_dir")]
    est_dir: Option<PathBuf>,
    /// Sequences to evaluate from the folders, e.g. `03,04,05` (default: every estimate
    /// that has a ground-truth file).
    #[arg(long, value_delimiter = ',', requires = "gt_dir")]
    sequences: Vec<String>,
    /// Alignment before the ATE (and the scale used for the RPE); the KITTI metric itself
    /// is always computed on the raw estimate, as the benchmark does.
    #[arg(long, value_enum, default_value_t = Align::None)]
    align: Align,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    json: bool,
    /// Write the devkit's plots as PNG into this folder.
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
    /// Further estimates drawn on the trajectory plot only (not evaluated): files with
    /// --est, folders of NN.txt with --est-dir. Repeatable.
    #[arg(long, value_name = "PATH", requires = "plot")]
    overlay: Vec<PathBuf>,
}

/// A display label for a file or folder: its stem, or the whole path if it has none.
fn label_of(path: &Path) -> String {
    path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().into_owned())
}

pub fn run(args: EvalArgs) -> Result<()> {
    let files = match (&args.gt, &args.est, &args.gt_dir, &args.est_dir) {
        (Some(gt), Some(est), None, None) => {
            vec![SequenceFiles { name: label_of(gt), gt: gt.clone(), est: est.clone() }]
        }
        (None, None, Some(gt_dir), Some(est_dir)) => {
            for (flag, dir) in [("--gt-dir", gt_dir), ("--est-dir", est_dir)] {
                if !dir.exists() {
                    return Err(Error::file(dir, format!("{flag}: folder not found")));
                }
                if !dir.is_dir() {
                    return Err(Error::file(dir, format!("{flag}: is a file, not a folder of pose files")));
                }
            }
            let names = (!args.sequences.is_empty()).then_some(args.sequences.as_slice());
            find_sequences(gt_dir, est_dir, names)?
        }
        _ => return Err(Error::Invalid("give either --gt FILE --est FILE or --gt-dir DIR --est-dir DIR".into())),
    };
    let folder_mode = args.gt_dir.is_some();
    let est_label = match (&args.est, &args.est_dir) {
        (Some(p), _) | (None, Some(p)) => label_of(p),
        _ => "estimate".to_string(),
    };

    let mut reports = Vec::with_capacity(files.len());
    for seq in &files {
        let (gt, est) = load_pair(&seq.gt, &seq.est)?;
        let report = evaluate_sequence(&seq.name, &gt, &est, args.align)?;
        if let Some(dir) = &args.plot {
            let mut curves: Vec<(String, Vec<Pose>)> = vec![(est_label.clone(), aligned(&gt, &est, args.align)?)];
            for overlay in &args.overlay {
                let path = if folder_mode { overlay.join(format!("{}.txt", seq.name)) } else { overlay.clone() };
                let (_, other) = load_pair(&seq.gt, &path)?;
                curves.push((label_of(overlay), aligned(&gt, &other, args.align)?));
            }
            let curves: Vec<(&str, &[Pose])> = curves.iter().map(|(l, p)| (l.as_str(), p.as_slice())).collect();
            for path in write_plots(dir, &gt, &curves, &report)? {
                eprintln!("wrote {}", path.display());
            }
        }
        reports.push(report);
    }
    let report = pool(reports)?;
    deepavo::eval::check_finite(&report)?;
    if folder_mode {
        if let Some(dir) = &args.plot {
            for path in write_error_plots(dir, "avg", &est_label, &report.pooled)? {
                eprintln!("wrote {}", path.display());
            }
        }
    }

    if args.json {
        write_stdout(&format!("{}\n", deepavo::eval::to_json(&report)?))?;
    } else {
        write_stdout(&format_tables(&report, args.align))?;
    }
    Ok(())
}

/// The estimate as plotted: moved into the ground-truth frame when an alignment is asked
/// for, so the figure shows what the ATE measured.
fn aligned(gt: &[Pose], est: &[Pose], align: Align) -> Result<Vec<Pose>> {
    if align == Align::None {
        Ok(est.to_vec())
    } else {
        align_poses(gt, est, align)
    }
}

/// Appends one formatted line to a `String` (writing to a `String` cannot fail).
macro_rules! push_line {
    ($out:expr, $($arg:tt)*) => {{
        $out.push_str(&format!($($arg)*));
        $out.push('\n');
    }};
}

/// A figure or "n/a" when it is undefined (no segments).
fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.6}")
    } else {
        "n/a".to_string()
    }
}

fn format_bins(out: &mut String, summary: &SegmentSummary) {
    push_line!(out, "  by segment length:");
    push_line!(out, "    {:>8}  {:>8}  {:>12}  {:>16}", "length m", "segments", "t_rel %", "r_rel deg/100m");
    for b in &summary.by_length {
        push_line!(
            out,
            "    {:>8.0}  {:>8}  {:>12}  {:>16}",
            b.length_m,
            b.segments,
            num(b.t_rel_percent),
            num(b.r_rel_deg_per_100m)
        );
    }
    push_line!(out, "  by speed (bins of +-2 m/s, at least 3 segments):");
    push_line!(out, "    {:>8}  {:>8}  {:>8}  {:>12}  {:>16}", "m/s", "km/h", "segments", "t_rel %", "r_rel deg/100m");
    for b in &summary.by_speed {
        push_line!(
            out,
            "    {:>8.0}  {:>8.1}  {:>8}  {:>12}  {:>16}",
            b.speed_m_s,
            b.speed_km_h,
            b.segments,
            num(b.t_rel_percent),
            num(b.r_rel_deg_per_100m)
        );
    }
}

fn format_tables(report: &Report, align: Align) -> String {
    let mut out = String::new();
    push_line!(out, "KITTI odometry evaluation (devkit segment metric, 100..800 m)");
    push_line!(
        out,
        "  {:<16} {:>7} {:>9} {:>11} {:>15} {:>12} {:>12} {:>13}",
        "sequence",
        "frames",
        "segments",
        "t_rel %",
        "r_rel deg/100m",
        "ATE rmse m",
        "RPE t rmse m",
        "RPE r rmse deg"
    );
    for s in &report.sequences {
        push_line!(
            out,
            "  {:<16} {:>7} {:>9} {:>11} {:>15} {:>12.4} {:>12.4} {:>13.4}",
            s.name,
            s.frames,
            s.kitti.segments,
            num(s.kitti.t_rel_percent),
            num(s.kitti.r_rel_deg_per_100m),
            s.ate.error_m.rmse,
            s.rpe.translation_m.rmse,
            s.rpe.rotation_deg.rmse
        );
    }
    let p = &report.pooled;
    push_line!(
        out,
        "pooled over {} sequence(s): t_rel {} %, r_rel {} deg/100m, {} segments",
        report.sequences.len(),
        num(p.t_rel_percent),
        num(p.r_rel_deg_per_100m),
        p.segments
    );
    if p.segments == 0 {
        push_line!(out, "  (no segment fits: the ground-truth path is shorter than 100 m)");
    }
    format_bins(&mut out, p);
    let a = &report.ate;
    let scale = a.scale.map_or(String::new(), |s| format!(", scale {s:.6}"));
    push_line!(out, "ATE (align {align}{scale}), {} poses:", a.error_m.count);
    push_line!(
        out,
        "  rmse {:.6} m, mean {:.6} m, median {:.6} m, max {:.6} m",
        a.error_m.rmse,
        a.error_m.mean,
        a.error_m.median,
        a.error_m.max
    );
    let r = &report.rpe;
    push_line!(out, "RPE between consecutive frames, {} pairs:", r.translation_m.count);
    push_line!(
        out,
        "  translation rmse {:.6} m, mean {:.6} m, median {:.6} m, max {:.6} m",
        r.translation_m.rmse,
        r.translation_m.mean,
        r.translation_m.median,
        r.translation_m.max
    );
    push_line!(
        out,
        "  rotation rmse {:.6} deg, mean {:.6} deg, median {:.6} deg, max {:.6} deg",
        r.rotation_deg.rmse,
        r.rotation_deg.mean,
        r.rotation_deg.median,
        r.rotation_deg.max
    );
    out
}
