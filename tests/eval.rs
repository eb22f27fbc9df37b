//! KITTI odometry evaluation: the devkit's figures on sequence 00, synthetic trajectories
//! with known answers, ATE/RPE and alignment, malformed inputs, the CLI and the plots.

use std::path::{Path, PathBuf};
use std::process::Command;

use deepavo::eval::{
    ate, evaluate, evaluate_sequence, find_sequences, load_pair, pool, rpe, segment_errors, umeyama, write_error_plots,
    write_plots, Align, ERROR_PLOT_SIZE, PATH_PLOT_SIZE,
};
use deepavo::io::kitti::{write_poses, Pose};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti_odometry").join(name)
}

fn seq00() -> (Vec<Pose>, Vec<Pose>) {
    load_pair(&data("00_gt.txt"), &data("00_orb_slam2.txt")).expect("sequence 00 files load")
}

fn assert_rel(what: &str, got: f64, want: f64, tol: f64) {
    let rel = ((got - want) / want).abs();
    assert!(rel <= tol, "{what}: got {got}, devkit {want}, relative difference {rel:e} > {tol:e}");
}

/// Rotation about the camera's y axis (down in KITTI), i.e. a yaw of the vehicle.
fn yaw(angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn pose(r: &[[f64; 3]; 3], t: [f64; 3]) -> Pose {
    Pose([r[0][0], r[0][1], r[0][2], t[0], r[1][0], r[1][1], r[1][2], t[1], r[2][0], r[2][1], r[2][2], t[2]])
}

/// A straight drive along +z at 1 m per frame (10 m/s at 10 Hz), identity orientation:
/// every path distance is an exact integer, so segment ends are known exactly.
fn straight(frames: usize) -> Vec<Pose> {
    (0..frames).map(|i| pose(&yaw(0.0), [0.0, 0.0, i as f64])).collect()
}

/// A winding 3-D drive (turning, climbing), so alignments are fully determined.
fn winding(frames: usize) -> Vec<Pose> {
    let mut heading = 0.0f64;
    let mut pos = [0.0f64; 3];
    (0..frames)
        .map(|i| {
            let p = pose(&yaw(heading), pos);
            heading += 0.02 * (i as f64 * 0.01).sin();
            pos = [pos[0] + heading.sin(), pos[1] + 0.05 * (i as f64 * 0.03).cos(), pos[2] + heading.cos()];
            p
        })
        .collect()
}

// ---------------------------------------------------------------- devkit reference figures

#[test]
fn sequence_00_orb_slam2_matches_the_devkit() {
    let (gt, est) = seq00();
    let report = evaluate_sequence("00", &gt, &est, Align::None).unwrap();
    let k = &report.kitti;
    println!(
        "00_orb_slam2 vs 00_gt: t_rel {:.6} %, r_rel {:.6} deg/100m, {} segments",
        k.t_rel_percent, k.r_rel_deg_per_100m, k.segments
    );
    for b in &k.by_length {
        println!(
            "  {:>3} m: {:>3} segments, t {:.6} %, r {:.6} deg/100m",
            b.length_m, b.segments, b.t_rel_percent, b.r_rel_deg_per_100m
        );
    }
    assert_eq!(k.segments, 3283);
    assert_rel("t_rel %", k.t_rel_percent, 0.699734, 1e-5);
    assert_rel("r_rel deg/100m", k.r_rel_deg_per_100m, 0.253352, 1e-4);
    // The devkit's raw stats (m/m and rad/m), printed to 10 digits in kitti.md.
    assert_rel("t_err m/m", k.t_err_m_per_m, 6.997337099e-03, 1e-5);
    assert_rel("r_err rad/m", k.r_err_rad_per_m, 4.421828999e-05, 1e-4);

    let table = [
        (100.0, 445, 1.009080, 0.614279),
        (200.0, 431, 0.874378, 0.352647),
        (300.0, 424, 0.780862, 0.252834),
        (400.0, 416, 0.718873, 0.207223),
        (500.0, 408, 0.655320, 0.171179),
        (600.0, 399, 0.571993, 0.148582),
        (700.0, 385, 0.492590, 0.120451),
        (800.0, 375, 0.415861, 0.100014),
    ];
    assert_eq!(k.by_length.len(), table.len());
    for (bin, (length, count, t, r)) in k.by_length.iter().zip(table) {
        assert_eq!(bin.length_m, length);
        assert_eq!(bin.segments, count, "segments of length {length}");
        assert_rel(&format!("t_rel at {length} m"), bin.t_rel_percent, t, 1e-5);
        assert_rel(&format!("r_rel at {length} m"), bin.r_rel_deg_per_100m, r, 1e-4);
    }
    // Speed bins overlap, so their counts add up to more than the segments, never fewer
    // than those within the bins' total range.
    let in_bins: usize = k.by_speed.iter().map(|b| b.segments).sum();
    assert!(in_bins >= k.segments, "{in_bins}");
    assert!(k.by_speed.iter().all(|b| b.segments >= 3 && (b.speed_km_h - 3.6 * b.speed_m_s).abs() < 1e-12));
}

#[test]
fn ground_truth_against_itself_is_zero() {
    let (gt, _) = seq00();
    let report = evaluate_sequence("00", &gt, &gt, Align::Sim3).unwrap();
    let k = &report.kitti;
    assert_eq!(k.segments, 3283);
    assert!(k.t_rel_percent.abs() < 1e-9, "{}", k.t_rel_percent);
    assert!(k.r_rel_deg_per_100m.abs() < 1e-5, "{}", k.r_rel_deg_per_100m);
    for b in &k.by_length {
        assert!(b.t_rel_percent < 1e-9 && b.r_rel_deg_per_100m < 1e-5, "{b:?}");
    }
    assert!(report.ate.error_m.max < 1e-6, "{:?}", report.ate.error_m);
    assert!((report.ate.scale.unwrap() - 1.0).abs() < 1e-9);
    assert!(report.rpe.translation_m.max < 1e-9 && report.rpe.rotation_deg.max < 1e-4, "{:?}", report.rpe);
}

// ---------------------------------------------------------------- synthetic known answers

/// The estimate with every position multiplied by `factor` (orientations kept): a constant
/// scale error of `factor - 1` on every frame-to-frame motion.
fn scaled(gt: &[Pose], factor: f64) -> Vec<Pose> {
    gt.iter()
        .map(|p| {
            let mut q = *p;
            for k in [3, 7, 11] {
                q.0[k] *= factor;
            }
            q
        })
        .collect()
}

#[test]
fn constant_scale_error_of_one_percent_gives_one_percent() {
    // Each segment's translation error is 1 % of its displacement, which on a straight
    // drive is the nominal length plus less than one frame step (the segment ends at the
    // first frame past it). At 0.05 m per frame that is at most 0.05 % over 1 %.
    let heading = 0.3f64;
    let fine: Vec<Pose> = (0..17_500)
        .map(|i| pose(&yaw(heading), [0.05 * i as f64 * heading.sin(), 0.0, 0.05 * i as f64 * heading.cos()]))
        .collect();
    let k = evaluate_sequence("scale", &fine, &scaled(&fine, 1.01), Align::None).unwrap().kitti;
    assert!(k.segments > 5_000, "{}", k.segments);
    assert!((k.t_rel_percent - 1.0).abs() < 1e-3, "t_rel {}", k.t_rel_percent);
    assert!(k.r_rel_deg_per_100m.abs() < 1e-6, "r_rel {}", k.r_rel_deg_per_100m);
    for b in &k.by_length {
        assert!((b.t_rel_percent - 1.0).abs() < 1e-3, "{b:?}");
    }

    // At 1 m per frame the displacement is exactly length + 1 m: check every segment.
    let gt = straight(2000);
    for e in segment_errors(&gt, &scaled(&gt, 1.01)).unwrap() {
        assert_eq!(e.last_frame, e.first_frame + e.length_m as usize + 1);
        let want = 0.01 * (e.length_m + 1.0) / e.length_m;
        assert!((e.t_err - want).abs() < 1e-12 && e.r_err.abs() < 1e-12, "{e:?}");
    }

    // On a winding drive chords are shorter than the path, so the error is below 1 %,
    // and the rotation is still exact.
    let gt = winding(3000);
    let k = evaluate_sequence("scale", &gt, &scaled(&gt, 1.01), Align::None).unwrap().kitti;
    assert!(k.t_rel_percent > 0.0 && k.t_rel_percent <= 1.0 * 1.0101, "{}", k.t_rel_percent);
    assert!(k.r_rel_deg_per_100m.abs() < 1e-6, "{}", k.r_rel_deg_per_100m);
}

#[test]
fn constant_yaw_bias_gives_the_expected_rotation_error() {
    // Ground truth drives straight; the estimate turns by `bias` rad more on every frame
    // (a gyro bias). A segment spanning n frame steps then has a rotation error of
    // n * bias, divided by its nominal length.
    let frames = 1500;
    let bias = 2e-4;
    let gt = straight(frames);
    let est: Vec<Pose> = gt.iter().enumerate().map(|(i, p)| pose(&yaw(bias * i as f64), p.translation())).collect();
    // Independent count: starts every 10 frames, last = first + L + 1 must be a frame.
    let (mut sum, mut n) = (0.0, 0usize);
    for first in (0..frames).step_by(10) {
        for length in (1..=8).map(|k| 100 * k) {
            if first + length + 1 < frames {
                sum += (length + 1) as f64 * bias / length as f64;
                n += 1;
            }
        }
    }
    let expected = sum / n as f64 * 180.0 / std::f64::consts::PI * 100.0;
    let report = evaluate_sequence("yaw", &gt, &est, Align::None).unwrap();
    assert_eq!(report.kitti.segments, n);
    assert_rel("r_rel under yaw bias", report.kitti.r_rel_deg_per_100m, expected, 1e-9);
    // 1 m per frame at 10 Hz: speeds 10 L / (L + 2) m/s lie in (9.8, 10), inside exactly
    // the 8 and 10 m/s bins.
    let speeds: Vec<(f64, usize)> = report.kitti.by_speed.iter().map(|b| (b.speed_m_s, b.segments)).collect();
    assert_eq!(speeds, vec![(8.0, n), (10.0, n)]);
    // RPE sees the bias on every frame pair.
    let rpe = &report.rpe;
    assert_eq!(rpe.rotation_deg.count, frames - 1);
    assert!((rpe.rotation_deg.mean - bias.to_degrees()).abs() < 1e-9, "{:?}", rpe.rotation_deg);
}

#[test]
fn short_sequences_have_no_segments_but_still_ate_and_rpe() {
    let gt = straight(50);
    let report = evaluate_sequence("short", &gt, &gt, Align::Se3).unwrap();
    assert_eq!(report.kitti.segments, 0);
    assert!(report.kitti.t_rel_percent.is_nan() && report.kitti.by_length.is_empty());
    assert_eq!(report.ate.error_m.count, 50);
    let json = serde_json::to_value(&report).unwrap();
    assert!(json["t_rel_percent"].is_null(), "undefined mean is null, not a number");
}

// ---------------------------------------------------------------- ATE, alignment, RPE

fn transformed(gt: &[Pose], scale: f64, r: &[[f64; 3]; 3], t: [f64; 3]) -> Vec<Pose> {
    // est = the ground truth seen through a similarity: positions x -> s R x + t.
    gt.iter()
        .map(|p| {
            let x = p.translation();
            let y: Vec<f64> = (0..3).map(|i| scale * (0..3).map(|j| r[i][j] * x[j]).sum::<f64>() + t[i]).collect();
            let rot: Vec<Vec<f64>> =
                (0..3).map(|i| (0..3).map(|j| (0..3).map(|k| r[i][k] * p.at(k, j)).sum()).collect()).collect();
            let rot = [
                [rot[0][0], rot[0][1], rot[0][2]],
                [rot[1][0], rot[1][1], rot[1][2]],
                [rot[2][0], rot[2][1], rot[2][2]],
            ];
            pose(&rot, [y[0], y[1], y[2]])
        })
        .collect()
}

fn tilted() -> [[f64; 3]; 3] {
    // yaw(0.7) * roll(0.3): a rotation with no special axis.
    let a = yaw(0.7);
    let (s, c) = 0.3f64.sin_cos();
    let b = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

#[test]
fn umeyama_alignment_recovers_rigid_and_similarity_transforms() {
    let gt = winding(800);
    let rigid = transformed(&gt, 1.0, &tilted(), [5.0, -2.0, 30.0]);
    let similar = transformed(&gt, 0.5, &tilted(), [5.0, -2.0, 30.0]);

    let none = ate(&gt, &rigid, Align::None).unwrap();
    assert!(none.error_m.rmse > 10.0, "{:?}", none.error_m);
    let se3 = ate(&gt, &rigid, Align::Se3).unwrap();
    assert!(se3.error_m.max < 1e-8, "{:?}", se3.error_m);
    assert_eq!(se3.scale, Some(1.0));

    let se3_scaled = ate(&gt, &similar, Align::Se3).unwrap();
    assert!(se3_scaled.error_m.rmse > 1.0, "a rigid motion cannot undo a scale: {:?}", se3_scaled.error_m);
    let sim3 = ate(&gt, &similar, Align::Sim3).unwrap();
    assert!(sim3.error_m.max < 1e-8, "{:?}", sim3.error_m);
    assert!((sim3.scale.unwrap() - 2.0).abs() < 1e-10, "est is half size, scale {:?}", sim3.scale);

    // A flat path (rank-2 covariance, like most of KITTI) still aligns exactly.
    let flat: Vec<Pose> = winding(600)
        .iter()
        .map(|p| {
            let mut q = *p;
            q.0[7] = 0.0;
            q
        })
        .collect();
    let moved = transformed(&flat, 1.3, &tilted(), [1.0, 2.0, 3.0]);
    assert!(ate(&flat, &moved, Align::Sim3).unwrap().error_m.max < 1e-8);
    // And points that are a reflection of each other get the best proper rotation.
    let src = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let dst = src.map(|p| [p[0], p[1], -p[2]]);
    let sim = umeyama(&src, &dst, false).unwrap();
    let r = sim.rotation;
    let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
    assert!((det - 1.0).abs() < 1e-12, "det {det}");
}

#[test]
fn rpe_of_a_scaled_estimate_and_its_sim3_correction() {
    let gt = winding(500);
    let est = scaled(&gt, 1.01);
    let raw = rpe(&gt, &est, 1.0).unwrap();
    // Consecutive frames are 1 m apart horizontally plus a little climb.
    assert_eq!(raw.translation_m.count, 499);
    assert!(raw.translation_m.mean > 0.0099 && raw.translation_m.mean < 0.0101, "{:?}", raw.translation_m);
    assert!(raw.rotation_deg.max < 1e-5);
    let report = evaluate_sequence("s", &gt, &est, Align::Sim3).unwrap();
    assert!((report.rpe.scale.unwrap() - 1.0 / 1.01).abs() < 1e-10);
    assert!(report.rpe.translation_m.max < 1e-9, "{:?}", report.rpe.translation_m);
}

// ---------------------------------------------------------------- pooling and folders

#[test]
fn pooled_average_is_over_all_segments_of_all_sequences() {
    let (gt0, est0) = seq00();
    let gt1 = winding(2500);
    let est1 = scaled(&gt1, 1.02);
    let report = evaluate(
        &[("00", gt0.as_slice(), est0.as_slice()), ("synthetic", gt1.as_slice(), est1.as_slice())],
        Align::None,
    )
    .unwrap();
    let (a, b) = (&report.sequences[0].kitti, &report.sequences[1].kitti);
    assert_eq!(report.pooled.segments, a.segments + b.segments);
    let weighted =
        (a.t_rel_percent * a.segments as f64 + b.t_rel_percent * b.segments as f64) / (a.segments + b.segments) as f64;
    assert!((report.pooled.t_rel_percent - weighted).abs() < 1e-12);
    assert_eq!(report.ate.error_m.count, gt0.len() + gt1.len());
    assert_eq!(report.ate.scale, None);
    assert!(pool(Vec::new()).is_err());
}

#[test]
fn folder_evaluation_pairs_files_by_sequence_name() {
    let dir = tempfile::tempdir().unwrap();
    let (gt_dir, est_dir) = (dir.path().join("poses"), dir.path().join("results"));
    std::fs::create_dir_all(&gt_dir).unwrap();
    std::fs::create_dir_all(&est_dir).unwrap();
    let (gt, est) = seq00();
    write_poses(&gt_dir.join("00.txt"), &gt).unwrap();
    write_poses(&est_dir.join("00.txt"), &est).unwrap();
    write_poses(&gt_dir.join("04.txt"), &straight(300)).unwrap();
    write_poses(&est_dir.join("04.txt"), &straight(300)).unwrap();
    write_poses(&est_dir.join("99.txt"), &straight(10)).unwrap(); // no ground truth: skipped

    let all = find_sequences(&gt_dir, &est_dir, None).unwrap();
    assert_eq!(all.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["00", "04"]);
    let picked = find_sequences(&gt_dir, &est_dir, Some(&["4".to_string()])).unwrap();
    assert_eq!(picked[0].name, "04");
    let missing = find_sequences(&gt_dir, &est_dir, Some(&["05".to_string()])).unwrap_err().to_string();
    assert!(missing.contains("05.txt") && missing.contains("sequence 05"), "{missing}");

    let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(["eval", "--json", "--gt-dir"])
        .arg(&gt_dir)
        .arg("--est-dir")
        .arg(&est_dir)
        .args(["--sequences", "00,04"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["sequences"].as_array().unwrap().len(), 2);
    // Sequence 04 here is 299 m long: 100 and 200 m segments, all exact.
    assert_eq!(json["sequences"][1]["t_rel_percent"].as_f64(), Some(0.0));
    let seg0 = json["sequences"][0]["segments"].as_u64().unwrap();
    let seg4 = json["sequences"][1]["segments"].as_u64().unwrap();
    assert_eq!(json["segments"].as_u64(), Some(seg0 + seg4));
}

// ---------------------------------------------------------------- CLI and JSON

#[test]
fn cli_json_has_the_pooled_keys_and_the_devkit_figures() {
    let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(["eval", "--json", "--align", "se3", "--gt"])
        .arg(data("00_gt.txt"))
        .arg("--est")
        .arg(data("00_orb_slam2.txt"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    assert_rel("json t_rel_percent", json["t_rel_percent"].as_f64().unwrap(), 0.699734, 1e-5);
    assert_rel("json r_rel_deg_per_100m", json["r_rel_deg_per_100m"].as_f64().unwrap(), 0.253352, 1e-4);
    assert_eq!(json["segments"].as_u64(), Some(3283));
    assert_eq!(json["by_length"].as_array().unwrap().len(), 8);
    assert!(!json["by_speed"].as_array().unwrap().is_empty());
    assert_eq!(json["ate"]["align"], "se3");
    assert!(json["ate"]["error_m"]["rmse"].as_f64().unwrap() > 0.0);
    assert!(json["rpe"]["translation_m"]["rmse"].as_f64().unwrap() > 0.0);
    assert!(json["rpe"]["rotation_deg"]["rmse"].as_f64().unwrap() > 0.0);
    assert_eq!(json["sequences"][0]["segments"].as_u64(), Some(3283));

    let table = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(["eval", "--gt"])
        .arg(data("00_gt.txt"))
        .arg("--est")
        .arg(data("00_orb_slam2.txt"))
        .output()
        .unwrap();
    let text = String::from_utf8(table.stdout).unwrap();
    assert!(text.contains("3283") && text.contains("by segment length") && text.contains("ATE"), "{text}");
}

// ---------------------------------------------------------------- malformed input

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

const GOOD: &str = "1 0 0 0 0 1 0 0 0 0 1 0\n";

#[test]
fn malformed_pose_files_fail_with_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let gt = write(dir.path(), "gt.txt", &GOOD.repeat(3));
    let cases = [
        ("short.txt", format!("{GOOD}1 0 0 0 0 1 0 0 0 0 1\n{GOOD}"), "line 2", "11 numbers"),
        ("long.txt", format!("{GOOD}{GOOD}1 0 0 0 0 1 0 0 0 0 1 0 7\n"), "line 3", "more than 12"),
        ("word.txt", format!("1 0 0 x 0 1 0 0 0 0 1 0\n{GOOD}{GOOD}"), "line 1", "'x' is not a number"),
        ("nan.txt", format!("{GOOD}1 0 0 NaN 0 1 0 0 0 0 1 0\n{GOOD}"), "line 2", "non-finite"),
        ("inf.txt", format!("{GOOD}{GOOD}1 0 0 0 0 1 0 inf 0 0 1 0\n"), "line 3", "non-finite"),
        ("neginf.txt", format!("1 0 0 0 0 1 0 0 0 0 1 -inf\n{GOOD}{GOOD}"), "line 1", "non-finite"),
        ("comma.txt", format!("{GOOD}1,0,0,0,0,1,0,0,0,0,1,0\n{GOOD}"), "line 2", "not a number"),
    ];
    for (name, text, line, what) in cases {
        let est = write(dir.path(), name, &text);
        let msg = load_pair(&gt, &est).unwrap_err().to_string();
        assert!(msg.contains(name) && msg.contains(line) && msg.contains(what), "{name}: {msg}");
        // The same file as ground truth is reported just as clearly.
        let msg = load_pair(&est, &gt).unwrap_err().to_string();
        assert!(msg.contains(name) && msg.contains(line), "{name} as gt: {msg}");
    }
    let empty = write(dir.path(), "empty.txt", "\n\n");
    let msg = load_pair(&gt, &empty).unwrap_err().to_string();
    assert!(msg.contains("empty.txt") && msg.contains("no poses"), "{msg}");
    let msg = load_pair(&gt, &dir.path().join("absent.txt")).unwrap_err().to_string();
    assert!(msg.contains("absent.txt"), "{msg}");
}

#[test]
fn pose_count_mismatch_names_both_files_and_counts() {
    let dir = tempfile::tempdir().unwrap();
    let gt = write(dir.path(), "truth.txt", &GOOD.repeat(5));
    let est = write(dir.path(), "guess.txt", &GOOD.repeat(4));
    let msg = load_pair(&gt, &est).unwrap_err().to_string();
    assert!(msg.contains("truth.txt") && msg.contains("guess.txt"), "{msg}");
    assert!(msg.contains('5') && msg.contains('4'), "{msg}");
    // The library entry points refuse mismatched slices too, without panicking.
    let a = straight(5);
    let b = straight(4);
    assert!(evaluate_sequence("x", &a, &b, Align::None).is_err());
    assert!(segment_errors(&a, &[]).is_err());
    assert!(ate(&a, &b, Align::Sim3).is_err());
    assert!(rpe(&a, &b, 1.0).is_err());
}

#[test]
fn degenerate_poses_are_errors_not_panics() {
    let gt = straight(300);
    let mut est = gt.clone();
    est[100] = Pose([0.0; 12]);
    let msg = evaluate_sequence("x", &gt, &est, Align::None).unwrap_err().to_string();
    assert!(msg.contains("frame 100") && msg.contains("singular"), "{msg}");
    // Sim(3) cannot scale an estimate that never moves.
    let still = vec![Pose::IDENTITY; 300];
    assert!(ate(&gt, &still, Align::Sim3).is_err());
    assert!(ate(&gt, &still, Align::Se3).is_ok());
}

/// `deepavo eval --gt GT --est EST`.
fn eval_cli(gt: &std::path::Path, est: &std::path::Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_deepavo")).args(["eval", "--gt"]).arg(gt).arg("--est").arg(est).output().unwrap()
}

#[test]
fn cli_reports_bad_input_as_an_error_exit() {
    let dir = tempfile::tempdir().unwrap();
    let gt = write(dir.path(), "gt.txt", &GOOD.repeat(3));
    let est = write(dir.path(), "est.txt", &format!("{GOOD}{GOOD}1 0 0 0 0 1 0 0 0 0 1 nan\n"));
    let out = eval_cli(&gt, &est);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("error: ") && err.contains("est.txt") && err.contains("line 3"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

// ---------------------------------------------------------------- plots

/// Checks a PNG has the expected size, is mostly white background, and has real content:
/// many non-white pixels, several colours, and pixels of each colour asked for.
fn check_png(path: &Path, size: (u32, u32), colours: &[[u8; 3]]) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8();
    assert_eq!(img.dimensions(), size, "{}", path.display());
    let total = (size.0 * size.1) as usize;
    let white = img.pixels().filter(|p| p.0 == [255, 255, 255]).count();
    assert!(white > total / 2, "{}: background should dominate", path.display());
    assert!(total - white > total / 100, "{}: only {} drawn pixels", path.display(), total - white);
    let mut distinct: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    distinct.sort_unstable();
    distinct.dedup();
    assert!(distinct.len() > 10, "{}: {} colours", path.display(), distinct.len());
    for c in colours {
        let n = img.pixels().filter(|p| p.0 == *c).count();
        assert!(n > 50, "{}: colour {c:?} drawn on {n} pixels", path.display());
    }
}

const BLACK: [u8; 3] = [0, 0, 0];
const FIRST: [u8; 3] = [220, 30, 30];
const SECOND: [u8; 3] = [30, 80, 220];

#[test]
fn plots_are_rendered_as_non_trivial_pngs() {
    let (gt, est) = seq00();
    let report = evaluate_sequence("00", &gt, &est, Align::None).unwrap();
    let other = deepavo::eval::align_poses(&gt, &transformed(&gt, 0.9, &yaw(0.2), [3.0, 0.0, 1.0]), Align::Sim3)
        .unwrap()
        .iter()
        .map(|p| {
            let mut q = *p;
            q.0[3] += 15.0; // shifted so both estimates show
            q
        })
        .collect::<Vec<_>>();
    let dir = tempfile::tempdir().unwrap();
    let plot_dir = dir.path().join("plots");
    let files =
        write_plots(&plot_dir, &gt, &[("orb_slam2", est.as_slice()), ("other", other.as_slice())], &report).unwrap();
    let names: Vec<String> = files.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["00_path.png", "00_tl.png", "00_rl.png", "00_ts.png", "00_rs.png"]);
    check_png(&files[0], PATH_PLOT_SIZE, &[BLACK, FIRST, SECOND]);
    for f in &files[1..] {
        check_png(f, ERROR_PLOT_SIZE, &[FIRST]);
    }
    let avg = write_error_plots(&plot_dir, "avg", "orb_slam2", &report.kitti).unwrap();
    assert_eq!(avg.len(), 4);
    for f in &avg {
        check_png(f, ERROR_PLOT_SIZE, &[FIRST]);
    }
    // A sequence too short for any segment still gets its figures (axes and a note).
    let short = straight(40);
    let short_report = evaluate_sequence("short", &short, &short, Align::None).unwrap();
    let files = write_plots(&plot_dir, &short, &[("same", short.as_slice())], &short_report).unwrap();
    assert_eq!(files.len(), 5);
    let img = image::open(&files[1]).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), ERROR_PLOT_SIZE);
}

#[test]
fn cli_writes_plots_with_overlays() {
    let dir = tempfile::tempdir().unwrap();
    let plot_dir = dir.path().join("figs");
    let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(["eval", "--align", "sim3", "--gt"])
        .arg(data("00_gt.txt"))
        .arg("--est")
        .arg(data("00_orb_slam2.txt"))
        .arg("--plot")
        .arg(&plot_dir)
        .arg("--overlay")
        .arg(data("00_gt.txt"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let mut names: Vec<String> =
        std::fs::read_dir(&plot_dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names, ["00_gt_path.png", "00_gt_rl.png", "00_gt_rs.png", "00_gt_tl.png", "00_gt_ts.png"]);
    check_png(&plot_dir.join("00_gt_path.png"), PATH_PLOT_SIZE, &[BLACK, FIRST, SECOND]);
}

#[test]
fn a_pose_that_is_not_a_rotation_is_refused_with_its_line() {
    let good = "1 0 0 0 0 1 0 0 0 0 1 0\n";
    assert!(deepavo::io::kitti::parse_poses(good, std::path::Path::new("p.txt")).is_ok());
    for (text, needle) in [
        ("1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 2 0 0 0 0 2 0\n", "line 2"),
        ("1 0 0 0 0 1 0 0 0 0 -1 0\n", "det -1"),
        ("1 0.1 0 0 0 1 0 0 0 0 1 0\n", "not a rotation"),
    ] {
        let err = deepavo::io::kitti::parse_poses(text, std::path::Path::new("p.txt")).unwrap_err().to_string();
        assert!(err.contains("p.txt") && err.contains(needle) && err.contains("not a rotation"), "{err}");
    }
}

#[test]
fn eval_without_any_segment_says_n_a_and_still_gives_the_ate() {
    let dir = tempfile::tempdir().unwrap();
    let (gt, est) = (dir.path().join("gt.txt"), dir.path().join("est.txt"));
    write_poses(&gt, &straight(50)).unwrap();
    write_poses(&est, &scaled(&straight(50), 1.1)).unwrap();
    let out = eval_cli(&gt, &est);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("n/a") && stdout.contains("shorter than 100 m"), "{stdout}");
    assert!(!stdout.contains("NaN"), "{stdout}");
}

#[test]
fn a_byte_order_mark_is_ignored_and_sequence_names_stay_inside_their_folders() {
    let with_bom = "\u{feff}1.000000e+00 0 0 0 0 1 0 0 0 0 1 0\n";
    assert_eq!(deepavo::io::kitti::parse_poses(with_bom, std::path::Path::new("b.txt")).unwrap().len(), 1);
    let dir = tempfile::tempdir().unwrap();
    let (gt_dir, est_dir) = (dir.path().join("poses"), dir.path().join("results"));
    std::fs::create_dir_all(&gt_dir).unwrap();
    std::fs::create_dir_all(&est_dir).unwrap();
    write_poses(&gt_dir.join("04.txt"), &straight(300)).unwrap();
    write_poses(&est_dir.join("04.txt"), &straight(300)).unwrap();
    for (names, needle) in [(vec!["../x"], "not a sequence name"), (vec!["04", "4"], "given twice")] {
        let names: Vec<String> = names.into_iter().map(String::from).collect();
        let err = find_sequences(&gt_dir, &est_dir, Some(&names)).unwrap_err().to_string();
        assert!(err.contains(needle), "{err}");
    }
}

#[test]
fn eval_plot_on_a_file_says_it_wants_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (gt, est) = (dir.path().join("gt.txt"), dir.path().join("est.txt"));
    write_poses(&gt, &straight(300)).unwrap();
    write_poses(&est, &straight(300)).unwrap();
    let file = dir.path().join("plots");
    std::fs::write(&file, b"a file").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(["eval", "--gt"])
        .arg(&gt)
        .arg("--est")
        .arg(&est)
        .arg("--plot")
        .arg(&file)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("takes a folder"), "{stderr}");
}
