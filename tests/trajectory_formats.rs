//! TUM trajectories (`timestamp tx ty tz qx qy qz qw`, what evo reads): `run --out X.tum`
//! with the sequence's frame times, `eval` reading TUM beside KITTI (two TUM files matched
//! by time), and the quaternion conversion both ways.

use std::path::Path;

mod common;
use common::{deepavo, ok, os};

use deepavo::io::kitti::Pose;
use deepavo::io::tum::{associate, format_tum, parse_tum, pose_from, quaternion};

/// A rotation of `angle` about the unit `axis` (Rodrigues), with a translation.
fn pose(axis: [f64; 3], angle: f64, t: [f64; 3]) -> Pose {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let k = 1.0 - c;
    Pose([
        c + x * x * k,
        x * y * k - z * s,
        x * z * k + y * s,
        t[0],
        y * x * k + z * s,
        c + y * y * k,
        y * z * k - x * s,
        t[1],
        z * x * k - y * s,
        z * y * k + x * s,
        c + z * z * k,
        t[2],
    ])
}

#[test]
fn quaternions_round_trip_and_match_the_textbook_cases() {
    // 90 degrees about +y: q = (0, sin 45, 0, cos 45).
    let q = quaternion(&pose([0.0, 1.0, 0.0], std::f64::consts::FRAC_PI_2, [0.0; 3]));
    let h = std::f64::consts::FRAC_1_SQRT_2;
    for (a, b) in q.iter().zip([0.0, h, 0.0, h]) {
        assert!((a - b).abs() < 1e-12, "{q:?}");
    }
    // Every branch of the conversion (angles near 0 and near 180 degrees about each axis).
    let mut state = 7u64;
    let mut next = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for i in 0..400 {
        let axis = [next() - 0.5, next() - 0.5, next() - 0.5];
        let n = axis.iter().map(|v| v * v).sum::<f64>().sqrt();
        let axis = axis.map(|v| v / n);
        let angle = if i % 4 == 0 { std::f64::consts::PI - 1e-3 * next() } else { 6.0 * next() - 3.0 };
        let p = pose(axis, angle, [next(), next(), next()]);
        let back = pose_from(p.translation(), quaternion(&p));
        for (a, b) in p.0.iter().zip(back.0) {
            assert!((a - b).abs() < 1e-12, "case {i}: {:?} vs {:?}", p.0, back.0);
        }
        // And through the text of a TUM line.
        let parsed = parse_tum(&format_tum(1.5, &p), Path::new("x.tum")).unwrap();
        assert_eq!(parsed[0].0, 1.5);
        for (a, b) in p.0.iter().zip(parsed[0].1 .0) {
            assert!((a - b).abs() < 1e-12, "case {i}");
        }
    }
}

#[test]
fn bad_tum_lines_are_named() {
    for (text, needle) in [
        ("0 0 0 0 0 0 0 1\n0 0 0 0 0 0 0.5 0.5\n", "line 2: the quaternion's norm"),
        ("1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n", "line 2: time 0.5 does not follow 1"),
        ("# a comment\n1 0 0 0 0 0 1\n", "line 2: 7 numbers"),
        ("1 0 0 0 0 0 0 x\n", "'x' is not a number"),
    ] {
        let e = parse_tum(text, Path::new("t.tum")).unwrap_err().to_string();
        assert!(e.contains("t.tum") && e.contains(needle), "{text:?}: {e}");
    }
}

#[test]
fn times_are_matched_within_the_tolerance_once_each() {
    let p = |x: f64| pose([0.0, 1.0, 0.0], 0.0, [x, 0.0, 0.0]);
    let gt: Vec<(f64, Pose)> = (0..5).map(|i| (i as f64 * 0.1, p(i as f64))).collect();
    // One estimate missing (t = 0.2), one 5 ms late, one far off the grid.
    let est = vec![(0.0, p(10.0)), (0.105, p(11.0)), (0.25, p(99.0)), (0.3, p(13.0)), (0.4, p(14.0))];
    let pairs = associate(&gt, &est, 0.01);
    let got: Vec<(f64, f64)> = pairs.iter().map(|(g, e)| (g.0[3], e.0[3])).collect();
    assert_eq!(got, [(0.0, 10.0), (1.0, 11.0), (3.0, 13.0), (4.0, 14.0)]);
}

#[test]
fn run_writes_tum_with_the_sequence_times_and_eval_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("kitti");
    ok(&deepavo(&[
        os("synth"),
        os("--out"),
        root.as_os_str(),
        os("--frames"),
        os("8"),
        os("--width"),
        os("96"),
        os("--height"),
        os("64"),
        os("--seed"),
        os("21"),
    ]));
    let seq = root.join("sequences/00");
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pose_golden_cbam.safetensors");
    let run = |out: &Path, extra: &[&std::ffi::OsStr]| {
        let mut args = vec![
            os("run"),
            seq.as_os_str(),
            os("--weights"),
            weights.as_os_str(),
            os("--backend"),
            os("cpu"),
            os("--quiet"),
            os("--out"),
            out.as_os_str(),
        ];
        args.extend_from_slice(extra);
        ok(&deepavo(&args))
    };
    let kitti = dir.path().join("est.txt");
    let tum = dir.path().join("est.tum");
    run(&kitti, &[]);
    run(&tum, &[]);
    let times: Vec<f64> =
        std::fs::read_to_string(seq.join("times.txt")).unwrap().lines().map(|l| l.trim().parse().unwrap()).collect();
    let tum_poses = parse_tum(&std::fs::read_to_string(&tum).unwrap(), &tum).unwrap();
    let kitti_poses = deepavo::io::kitti::read_poses(&kitti).unwrap();
    assert_eq!(tum_poses.len(), 8);
    for (i, ((t, p), k)) in tum_poses.iter().zip(&kitti_poses).enumerate() {
        assert!((t - times[i]).abs() < 1e-6, "frame {i}: time {t} vs times.txt {}", times[i]);
        for (a, b) in p.0.iter().zip(k.0) {
            assert!((a - b).abs() < 1e-9, "frame {i}");
        }
    }
    // --format overrides the extension.
    let forced = dir.path().join("forced.txt");
    run(&forced, &[os("--format"), os("tum")]);
    assert_eq!(std::fs::read_to_string(&forced).unwrap(), std::fs::read_to_string(&tum).unwrap());

    // eval: KITTI ground truth against the TUM estimate (by order) and TUM against TUM (by
    // time) give the KITTI estimate's figures.
    let gt = root.join("poses/00.txt");
    let gt_tum = dir.path().join("gt.tum");
    let gt_lines: String = deepavo::io::kitti::read_poses(&gt)
        .unwrap()
        .iter()
        .zip(&times)
        .map(|(p, t)| format!("{}\n", format_tum(*t, p)))
        .collect();
    std::fs::write(&gt_tum, format!("# timestamp tx ty tz qx qy qz qw\n{gt_lines}")).unwrap();
    let eval = common::eval_json;
    let reference = eval(&gt, &kitti);
    for (g, e) in [(&gt, &tum), (&gt_tum, &tum), (&gt_tum, &kitti)] {
        let r = eval(g, e);
        let (a, b) =
            (r["ate"]["error_m"]["rmse"].as_f64().unwrap(), reference["ate"]["error_m"]["rmse"].as_f64().unwrap());
        assert!((a - b).abs() < 1e-6, "{g:?} vs {e:?}: ATE {a} against {b}");
    }
}
