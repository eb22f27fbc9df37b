//! The synthetic data generator: output layout and formats, ground truth that is consistent
//! with the images (warp-back) and with itself (flow from poses and depth), rigid poses,
//! realistic motion, determinism, and clear errors for bad arguments.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use deepavo::io::flo::read_flo;
use deepavo::io::kitti::{read_poses, Pose};
use deepavo::synth::{generate, Intrinsics, Sequence, SynthConfig, MAX_SPEED};

/// Small frames so the tests run fast in a debug build.
fn small(frames: usize, seed: u64) -> SynthConfig {
    SynthConfig { frames, seed, width: 320, height: 96, ..Default::default() }
}

/// Every file under `dir`, by relative path, with its bytes.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                out.insert(path.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn to4(p: &Pose) -> [[f64; 4]; 4] {
    p.to_4x4()
}

/// Inverse of a rigid 4x4 transform.
fn rigid_inverse(m: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut r = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = m[j][i];
        }
    }
    for i in 0..3 {
        r[i][3] = -(0..3).map(|k| m[k][i] * m[k][3]).sum::<f64>();
    }
    r[3][3] = 1.0;
    r
}

fn mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut c = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            c[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

#[test]
fn writes_the_kitti_layout() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("synth");
    let config = SynthConfig { sequences: 2, gt_flow: true, ..small(4, 3) };
    let summary = generate(&config, &out).unwrap();
    assert_eq!((summary.frames, summary.flow_files, summary.sequences.len()), (8, 6, 2));
    let k = Intrinsics::kitti(320, 96);
    for id in ["00", "01"] {
        let seq = out.join("sequences").join(id);
        for i in 0..4 {
            let rgb = image::open(seq.join(format!("image_2/{i:06}.png"))).unwrap();
            assert_eq!((rgb.width(), rgb.height(), rgb.color()), (320, 96, image::ColorType::Rgb8));
            let grey = image::open(seq.join(format!("image_0/{i:06}.png"))).unwrap();
            assert_eq!((grey.width(), grey.height(), grey.color()), (320, 96, image::ColorType::L8));
        }
        let calib = std::fs::read_to_string(seq.join("calib.txt")).unwrap();
        let lines: Vec<&str> = calib.lines().collect();
        assert_eq!(lines.len(), 5, "calib.txt: {calib}");
        for (line, name) in lines.iter().zip(["P0:", "P1:", "P2:", "P3:", "Tr:"]) {
            let parts: Vec<&str> = line.split_whitespace().collect();
            assert_eq!((parts[0], parts.len()), (name, 13), "calib line {line}");
        }
        let p0: Vec<f64> = lines[0].split_whitespace().skip(1).map(|v| v.parse().unwrap()).collect();
        for (got, want) in [p0[0], p0[2], p0[5], p0[6]].into_iter().zip([k.fx, k.cx, k.fy, k.cy]) {
            assert!((got - want).abs() < 1e-9 * want, "calib P0 {got} vs intrinsics {want}");
        }
        let times: Vec<f64> =
            std::fs::read_to_string(seq.join("times.txt")).unwrap().lines().map(|l| l.parse().unwrap()).collect();
        assert_eq!(times.len(), 4);
        assert!(times.iter().enumerate().all(|(i, &t)| (t - 0.1 * i as f64).abs() < 1e-9), "times {times:?}");
        assert_eq!(read_poses(&out.join(format!("poses/{id}.txt"))).unwrap().len(), 4);
        for i in 0..3 {
            let f = read_flo(&out.join(format!("flow/{id}/{i:06}.flo"))).unwrap();
            assert_eq!((f.width(), f.height()), (320, 96));
            assert!(f.valid.iter().filter(|&&v| v).count() > 320 * 96 / 2, "flow {id}/{i} mostly unknown");
        }
        assert!(!out.join(format!("flow/{id}/000003.flo")).exists(), "no flow after the last frame");
    }
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["seed"], 3);
    assert_eq!(meta["version"], deepavo::synth::GENERATOR_VERSION);
    assert_eq!(meta["sequence"].as_array().unwrap().len(), 2);
    assert!(meta["sequence"][0]["world"]["lanes_per_direction"].as_u64().is_some());
    assert!(meta["sequence"][1]["speed_max_mps"].as_f64().unwrap() <= MAX_SPEED);
}

#[test]
fn poses_are_rigid_and_start_at_the_identity() {
    let seq = Sequence::new(&SynthConfig { frames: 600, ..small(600, 11) }, 0).unwrap();
    let poses = seq.poses();
    assert_eq!(poses[0], Pose::IDENTITY);
    for (i, p) in poses.iter().enumerate() {
        let m = to4(p);
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..3).map(|k| m[a][k] * m[b][k]).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-9, "pose {i}: R R^T [{a}][{b}] = {dot}");
            }
        }
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        assert!((det - 1.0).abs() < 1e-9, "pose {i}: det {det}");
    }
    for (i, w) in poses.windows(2).enumerate() {
        let (a, b) = (w[0].translation(), w[1].translation());
        let step = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
        assert!(step <= MAX_SPEED * 0.1 + 0.05, "frame {i}: {step} m in 0.1 s");
    }
    assert!(seq.speeds().iter().all(|&v| (0.0..=MAX_SPEED).contains(&v)));
}

#[test]
fn motion_has_stops_fast_stretches_and_real_turns() {
    let (mut stopped, mut fast, mut max_yaw, mut bumpy) = (0, 0, 0.0f64, 0.0f64);
    for seed in 0..3 {
        let seq = Sequence::new(&small(3000, seed), 0).unwrap();
        let s = seq.summary();
        stopped += seq.speeds().iter().filter(|&&v| v == 0.0).count();
        fast += seq.speeds().iter().filter(|&&v| v > 20.0).count();
        max_yaw = max_yaw.max(s.max_yaw_rate_rad_s);
        // Pitch and roll are not exactly zero: the planar model is not exactly true.
        for p in seq.poses() {
            bumpy = bumpy.max(p.at(1, 2).abs()).max(p.at(1, 0).abs());
        }
        let v = seq.speeds();
        for (i, w) in v.windows(2).enumerate() {
            let a = (w[1] - w[0]) / 0.1;
            assert!((-4.5..=3.0).contains(&a), "seed {seed} frame {i}: acceleration {a} m/s^2");
        }
    }
    assert!(stopped > 20, "no stops: {stopped} stopped frames");
    assert!(fast > 100, "hardly any fast driving: {fast} frames above 20 m/s");
    assert!((0.3..1.0).contains(&max_yaw), "max yaw rate {max_yaw} rad/s is not that of real turns");
    assert!(bumpy > 1e-4 && bumpy < 0.1, "pitch/roll terms {bumpy}");
}

/// Bilinear sample of channel c of an interleaved image at (x, y), inside [0, w-1] x [0, h-1].
fn bilinear(img: &[u8], w: usize, h: usize, channels: usize, c: usize, x: f32, y: f32) -> f32 {
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (ax, ay) = (x - x0 as f32, y - y0 as f32);
    let p = |xx: usize, yy: usize| img[(yy * w + xx) * channels + c] as f32;
    (1.0 - ay) * ((1.0 - ax) * p(x0, y0) + ax * p(x1, y0)) + ay * ((1.0 - ax) * p(x0, y1) + ax * p(x1, y1))
}

#[test]
fn warping_the_next_frame_back_with_the_flow_reproduces_the_frame() {
    // Exposure and noise off: what is left is resampling. One ray per pixel leaves silhouettes
    // and sharp texture edges (window frames, lane lines) hard, and bilinear interpolation
    // across them is where the error is; at 1226x370 the mean is about 0.95 grey levels, at
    // this small size edges are a larger share of the pixels.
    let config = SynthConfig { noise: 0.0, exposure_jitter: 0.0, ..small(40, 5) };
    let seq = Sequence::new(&config, 0).unwrap();
    let (w, h) = (320, 96);
    let mut errors = Vec::new();
    for t in [0, 17, 38] {
        let (f0, f1) = (seq.render_frame(t).unwrap(), seq.render_frame(t + 1).unwrap());
        let flow = seq.ground_truth_flow(t).unwrap();
        let known = flow.valid.iter().filter(|&&v| v).count();
        assert!(known > w * h * 6 / 10, "frame {t}: only {known} of {} pixels have known flow", w * h);
        for i in 0..w * h {
            if !flow.valid[i] {
                continue;
            }
            let (x, y) = ((i % w) as f32 + flow.flow.data[i], (i / w) as f32 + flow.flow.data[w * h + i]);
            assert!(x >= 0.0 && x <= (w - 1) as f32 && y >= 0.0 && y <= (h - 1) as f32, "known flow leaves the image");
            let e: f32 =
                (0..3).map(|c| (bilinear(&f1.rgb, w, h, 3, c, x, y) - f0.rgb[3 * i + c] as f32).abs()).sum::<f32>()
                    / 3.0;
            errors.push(e);
        }
    }
    let mean = errors.iter().sum::<f32>() / errors.len() as f32;
    errors.sort_by(|a, b| a.total_cmp(b));
    let median = errors[errors.len() / 2];
    let p90 = errors[errors.len() * 9 / 10];
    println!("warp-back |error| over {} known pixels: mean {mean:.3}, median {median:.3}, p90 {p90:.3}", errors.len());
    assert!(
        mean < 3.5 && median < 1.0 && p90 < 8.0,
        "warp-back photometric error (grey levels, tolerance mean < 3.5, median < 1, p90 < 8): \
         mean {mean:.3}, median {median:.3}, p90 {p90:.3}"
    );
}

#[test]
#[allow(clippy::needless_range_loop)] // pixel index i addresses four arrays and the image position
fn flow_agrees_with_poses_and_depth() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d");
    let config = SynthConfig { gt_flow: true, ..small(6, 8) };
    generate(&config, &out).unwrap();
    let poses = read_poses(&out.join("poses/00.txt")).unwrap();
    let seq = Sequence::new(&config, 0).unwrap();
    let k = seq.intrinsics();
    let (w, h) = (k.width, k.height);
    let (mut checked, mut worst) = (0, 0.0f64);
    let (mut occluded, mut suspicious) = (0, 0);
    for t in 0..5 {
        let depth0 = seq.render_frame(t).unwrap().depth;
        let depth1 = seq.render_frame(t + 1).unwrap().depth;
        let flow = read_flo(&out.join(format!("flow/00/{t:06}.flo"))).unwrap();
        // Camera t to camera t+1: inv(T_{t+1}) T_t.
        let m = mul(&rigid_inverse(&to4(&poses[t + 1])), &to4(&poses[t]));
        for i in 0..w * h {
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let z = depth0[i] as f64;
            let ray = [(x - k.cx) / k.fx, (y - k.cy) / k.fy, 1.0];
            // A point at depth z, or a direction for the sky (depth infinite).
            let (p, wgt) = if z.is_finite() { ([ray[0] * z, ray[1] * z, z], 1.0) } else { (ray, 0.0) };
            let q: Vec<f64> = (0..3).map(|r| (0..3).map(|c| m[r][c] * p[c]).sum::<f64>() + wgt * m[r][3]).collect();
            if q[2] <= 0.0 {
                assert!(!flow.valid[i], "pixel {i}: known flow to a point behind the camera");
                continue;
            }
            let (x1, y1) = (k.fx * q[0] / q[2] + k.cx, k.fy * q[1] / q[2] + k.cy);
            // The generator counts projections within 1e-6 px of the border as on it.
            let (xm, ym) = ((w - 1) as f64, (h - 1) as f64);
            let inside = x1 >= -1e-6 && x1 <= xm + 1e-6 && y1 >= -1e-6 && y1 <= ym + 1e-6;
            let (x1, y1) = (x1.clamp(0.0, xm), y1.clamp(0.0, ym));
            if flow.valid[i] {
                let e = ((x1 - x - flow.flow.data[i] as f64).powi(2)
                    + (y1 - y - flow.flow.data[w * h + i] as f64).powi(2))
                .sqrt();
                worst = worst.max(e);
                checked += 1;
                assert!(inside, "pixel {i}: known flow to ({x1}, {y1}) outside the image");
            } else if inside && z.is_finite() {
                // Marked occluded: the next frame must see something nearer around there.
                occluded += 1;
                let (rx, ry) = (x1.round() as usize, y1.round() as usize);
                let seen = depth1[ry * w + rx] as f64;
                if seen > q[2] * 1.01 {
                    suspicious += 1;
                }
            }
        }
    }
    println!("flow vs poses+depth: {checked} vectors, worst {worst:.2e} px; {suspicious} of {occluded} occluded look visible");
    assert!(checked > 5 * w * h / 2, "only {checked} known flow vectors");
    assert!(worst < 2e-3, "flow differs from poses + depth by up to {worst} px (tolerance 2e-3)");
    assert!(
        suspicious * 10 <= occluded.max(10),
        "{suspicious} of {occluded} pixels marked occluded look visible in the next depth map"
    );
}

#[test]
fn the_same_seed_gives_identical_files() {
    let dir = tempfile::tempdir().unwrap();
    let config = SynthConfig { gt_flow: true, ..small(3, 21) };
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    generate(&config, &a).unwrap();
    // A different thread count must not matter either.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    pool.install(|| generate(&config, &b)).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (path, bytes) in &fa {
        assert!(bytes == &fb[path], "{} differs between two runs of the same arguments", path.display());
    }
    generate(&SynthConfig { seed: 22, ..config }, &c).unwrap();
    let fc = files(&c);
    let png = PathBuf::from("sequences/00/image_2/000000.png");
    assert_ne!(fa[&png], fc[&png], "another seed gave the same image");
}

#[test]
fn bad_arguments_give_clear_errors_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let cases: Vec<(SynthConfig, &str)> = vec![
        (small(0, 1), "--frames"),
        (SynthConfig { sequences: 0, ..small(2, 1) }, "--sequences"),
        (SynthConfig { sequences: 101, ..small(2, 1) }, "--sequences"),
        (SynthConfig { first_id: 99, sequences: 2, ..small(2, 1) }, "--first-id"),
        (SynthConfig { first_id: usize::MAX, ..small(2, 1) }, "--first-id"),
        (SynthConfig { width: 321, ..small(2, 1) }, "--width"),
        (SynthConfig { height: 97, ..small(2, 1) }, "--height"),
        (SynthConfig { width: 32, ..small(2, 1) }, "--width"),
        (SynthConfig { noise: -1.0, ..small(2, 1) }, "--noise"),
        (SynthConfig { exposure_jitter: f64::NAN, ..small(2, 1) }, "--exposure-jitter"),
    ];
    for (config, flag) in cases {
        let err = generate(&config, &out).unwrap_err().to_string();
        assert!(err.contains(flag), "error for a bad {flag} does not name it: {err}");
        assert!(Sequence::new(&config, 0).is_err());
    }
    assert!(!out.exists(), "a rejected configuration created the output directory");

    // A missing parent: nothing is created outside --out.
    let deep = dir.path().join("missing/parent/out");
    let err = generate(&small(2, 1), &deep).unwrap_err().to_string();
    assert!(err.contains("missing"), "{err}");
    assert!(!dir.path().join("missing").exists());

    // --out is a file.
    let file = dir.path().join("file");
    std::fs::write(&file, b"x").unwrap();
    let err = generate(&small(2, 1), &file).unwrap_err().to_string();
    assert!(err.contains("not a directory"), "{err}");

    // A non-empty directory needs --force; --force replaces our sequences, keeps other files.
    let full = dir.path().join("full");
    std::fs::create_dir(&full).unwrap();
    std::fs::write(full.join("notes.txt"), b"mine").unwrap();
    let err = generate(&small(2, 1), &full).unwrap_err().to_string();
    assert!(err.contains("--force"), "{err}");
    assert_eq!(files(&full).len(), 1, "a refused run wrote files");
    generate(&SynthConfig { force: true, ..small(4, 1) }, &full).unwrap();
    generate(&SynthConfig { force: true, ..small(2, 1) }, &full).unwrap();
    assert_eq!(std::fs::read_dir(full.join("sequences/00/image_2")).unwrap().count(), 2, "stale frames left");
    assert_eq!(std::fs::read(full.join("notes.txt")).unwrap(), b"mine");

    // Out-of-range frame indices are errors, not panics.
    let seq = Sequence::new(&small(2, 1), 0).unwrap();
    assert!(seq.render_frame(2).is_err());
    assert!(seq.ground_truth_flow(1).is_err());
    assert!(Sequence::new(&small(2, 1), 1).is_err());
}

#[test]
fn first_id_renames_the_sequences_and_keeps_their_worlds() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let config = SynthConfig { sequences: 2, ..small(2, 31) };
    generate(&config, &a).unwrap();
    generate(&SynthConfig { first_id: 12, ..config }, &b).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    let paths = |id: &str| [format!("sequences/{id}/image_2/000001.png"), format!("poses/{id}.txt")].map(PathBuf::from);
    for (from, to) in [("00", "12"), ("01", "13")] {
        for (pa, pb) in paths(from).iter().zip(paths(to).iter()) {
            assert!(fa[pa] == fb[pb], "{} differs from {}", pb.display(), pa.display());
        }
    }
    assert!(!b.join("sequences/00").exists(), "--first-id 12 still wrote sequence 00");
    let meta = String::from_utf8(fb[&PathBuf::from("meta.json")].clone()).unwrap();
    assert!(meta.contains("\"first_id\": 12") && meta.contains("\"id\": \"13\""), "{meta}");
}
