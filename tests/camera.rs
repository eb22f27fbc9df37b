//! Calibrated cameras: the resampling map, its CPU twin against independent computations,
//! the shader against the CPU twin, the flow stage taking another camera's frames on the
//! GPU, and the calibration sources' errors.

mod common;

use deepavo::camera::{Calibration, Camera, CameraMap, Distortion};
use deepavo::cpu::camera_remap;
use deepavo::flow::dis::{DisConfig, DisFlowGpu};
use deepavo::flow::{grey_from_pixels, FlowStage};
use deepavo::gpu::GpuPixels;

fn pinhole(size: (usize, usize), k: [f64; 4]) -> Camera {
    Camera::new(size, k, Distortion::default(), "test").unwrap()
}

fn random_pixels(n: usize, seed: u64) -> Vec<u8> {
    let mut rng = common::Rng::new(seed);
    (0..n).map(|_| rng.usize(256) as u8).collect()
}

#[test]
fn the_same_camera_maps_every_pixel_onto_itself() {
    let cam = pinhole((37, 23), [30.0, 31.0, 18.2, 11.7]);
    assert!(cam.same_as(&cam));
    let map = CameraMap::new(&cam, &cam).unwrap();
    assert_eq!(map.side, 1);
    assert!((map.coverage() - 1.0).abs() < 1e-12);
    for channels in [1, 3] {
        let src = random_pixels(37 * 23 * channels, 1);
        assert_eq!(camera_remap(&src, channels, &map).unwrap(), src, "{channels} channels");
    }
}

#[test]
fn a_camera_twice_as_fine_is_averaged_over_each_2x2_block() {
    // The same view at twice the resolution (the pixel-area rule of Intrinsics::kitti):
    // each target pixel's 2 x 2 samples are the centres of the four source pixels under it.
    let target = pinhole((21, 13), [20.0, 20.0, 10.3, 6.1]);
    let source = pinhole((42, 26), [40.0, 40.0, 2.0 * 10.3 + 0.5, 2.0 * 6.1 + 0.5]);
    let map = CameraMap::new(&source, &target).unwrap();
    assert_eq!(map.side, 2);
    let src = random_pixels(42 * 26 * 3, 2);
    let got = camera_remap(&src, 3, &map).unwrap();
    for y in 0..13 {
        for x in 0..21 {
            for c in 0..3 {
                let at = |dx: usize, dy: usize| src[((2 * y + dy) * 42 + 2 * x + dx) * 3 + c] as u32;
                let sum = at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1);
                // Rounded half up: (sum + 2) / 4.
                let want = ((sum + 2) / 4) as u8;
                let g = got[(y * 21 + x) * 3 + c];
                assert_eq!(g, want, "({x}, {y}, {c})");
            }
        }
    }
}

/// Undistorts (xd, yd) by fixed-point iteration (OpenCV's undistortPoints), an inverse of
/// `Distortion::apply` computed independently of it.
fn undistort(d: &Distortion, xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..50 {
        let r2 = x * x + y * y;
        let radial = 1.0 + d.k1 * r2 + d.k2 * r2 * r2 + d.k3 * r2 * r2 * r2;
        let dx = 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
        let dy = d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
        x = (xd - dx) / radial;
        y = (yd - dy) / radial;
    }
    (x, y)
}

#[test]
fn a_distorted_frame_comes_out_as_the_pinhole_view() {
    // A smooth scene seen through a lens with barrel distortion: source pixel (u, v) shows
    // the scene at its undistorted ray. Resampled into a pinhole camera, each pixel must
    // show the scene at its own ray.
    let d = Distortion { k1: -0.28, k2: 0.07, p1: 1e-3, p2: -5e-4, k3: 0.0 };
    let source = Camera::new((160, 120), [150.0, 148.0, 81.0, 58.5], d, "test").unwrap();
    let target = pinhole((96, 64), [95.0, 95.0, 47.5, 31.5]);
    let scene = |x: f64, y: f64| 127.5 + 100.0 * (6.0 * x).sin() * (5.0 * y).cos();
    let mut src = vec![0u8; 160 * 120];
    for v in 0..120 {
        for u in 0..160 {
            let (x, y) = undistort(&d, (u as f64 - 81.0) / 150.0, (v as f64 - 58.5) / 148.0);
            src[v * 160 + u] = scene(x, y).round() as u8;
        }
    }
    let map = CameraMap::new(&source, &target).unwrap();
    assert!(map.coverage() > 0.99, "{}", map.coverage());
    let got = camera_remap(&src, 1, &map).unwrap();
    let mut worst = 0.0f64;
    for v in 1..63 {
        for u in 1..95 {
            let want = scene((u as f64 - 47.5) / 95.0, (v as f64 - 31.5) / 95.0);
            worst = worst.max((got[v * 96 + u] as f64 - want).abs());
        }
    }
    // Rounding of the source and the bilinear samples of a scene of this frequency.
    assert!(worst < 4.0, "worst difference {worst} grey levels");
}

#[test]
fn the_shader_matches_the_cpu_twin() {
    let e = common::engine();
    let cases = [
        // (source, target, channels): narrower, wider and distorted, awkward sizes.
        (pinhole((131, 77), [120.0, 118.0, 66.0, 39.0]), pinhole((61, 35), [40.0, 41.0, 30.2, 17.9]), 3),
        (pinhole((50, 30), [30.0, 30.0, 24.0, 15.5]), pinhole((71, 41), [60.0, 61.0, 35.0, 20.0]), 3),
        (
            Camera::new((97, 59), [90.0, 90.0, 48.0, 29.0], Distortion { k1: -0.2, ..Default::default() }, "t")
                .unwrap(),
            pinhole((33, 21), [20.0, 20.0, 16.0, 10.0]),
            1,
        ),
    ];
    for (i, (source, target, channels)) in cases.into_iter().enumerate() {
        let map = CameraMap::new(&source, &target).unwrap();
        let src = random_pixels(source.width * source.height * channels, 10 + i as u64);
        let want = camera_remap(&src, channels, &map).unwrap();
        let ctx = &e.ctx;
        let gpu_src = GpuPixels::new(ctx, source.width, source.height, channels, "src").unwrap();
        gpu_src.upload(ctx, &src).unwrap();
        let gpu_dst = GpuPixels::new(ctx, target.width, target.height, channels, "dst").unwrap();
        let points = deepavo::gpu::GpuTensor::from_slice(ctx, &map.coords, &[map.coords.len()], "map").unwrap();
        let d = e.ops().camera_remap("remap", &gpu_src, points.view(), map.side * map.side, &gpu_dst).unwrap();
        common::run(d);
        let got = gpu_dst.download(ctx).unwrap();
        assert_eq!(got.len(), want.len());
        // The same f32 sums; a fused multiply-add may move a value across a rounding edge.
        let off = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        let worst = got.iter().zip(&want).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
        assert!(worst <= 1 && off * 1000 <= want.len(), "case {i}: {off} bytes differ, worst {worst}");
    }
}

#[test]
fn the_gpu_flow_stage_resamples_another_cameras_frames() {
    // The stage's level 0 after a calibrated frame is the grey of the CPU twin's resampling.
    let e = common::engine();
    let model = Camera::synthetic(124, 38);
    let source = pinhole((200, 90), [160.0, 160.0, 99.5, 44.5]);
    let map = CameraMap::new(&source, &model).unwrap();
    let mut stage = DisFlowGpu::new(e, &DisConfig::default(), 124, 38, 3).unwrap();
    assert!(stage.set_camera(e, &map).unwrap());
    let frames = [random_pixels(200 * 90 * 3, 20), random_pixels(200 * 90 * 3, 21)];
    stage.compute_pair(&e.ctx, &frames[0], &frames[1]).unwrap();
    let want = grey_from_pixels(&camera_remap(&frames[1], 3, &map).unwrap(), 124, 38, 3).unwrap();
    let got = stage.latest_level(0).unwrap().download(&e.ctx).unwrap();
    let worst = got.iter().zip(&want.data).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    // One level of a byte, through the luma weights.
    assert!(worst <= 1.0 + 1e-3, "worst grey difference {worst}");
    // A frame of the model's size is now the wrong size.
    let err = stage.compute_pair(&e.ctx, &frames[0][..124 * 38 * 3], &frames[1][..124 * 38 * 3]).unwrap_err();
    assert!(err.to_string().contains("calibrated camera's size"), "{err}");
}

#[test]
fn bad_calibrations_are_refused_with_what_was_expected() {
    for (text, needle) in [
        ("0,300,320,240", "fx = 0, expected a focal length > 0"),
        ("NaN,300,320,240", "fx = NaN is not a finite number"),
        ("300,300,320", "3 numbers, expected 4"),
        ("300,-2,320,240", "fy = -2"),
        ("300,300,320,abc", "'abc' is not a number"),
        ("300,300,320,240,0.1,inf,0,0", "k2 = inf"),
    ] {
        let err = Calibration::parse(text, "--camera").unwrap_err().to_string();
        assert!(err.contains("--camera") && err.contains(needle), "{text}: {err}");
    }
    let dir = tempfile::tempdir().unwrap();
    let calib = dir.path().join("calib.txt");
    std::fs::write(&calib, "P0: 1 0 2 0 0 1 2 0 0 0 1 0\n").unwrap();
    let err = Calibration::from_kitti_calib(&calib, "P2").unwrap_err().to_string();
    assert!(err.contains("calib.txt") && err.contains("no P2: line"), "{err}");
    std::fs::write(&calib, "P2: 0 0 2 0 0 1 2 0 0 0 1 0\n").unwrap();
    let err = Calibration::from_kitti_calib(&calib, "P2").unwrap_err().to_string();
    assert!(err.contains("fx = 0"), "{err}");
    std::fs::write(&calib, "P2: 700 0 600 0 0 700 180 0 0 0 1\n").unwrap();
    let err = Calibration::from_kitti_calib(&calib, "P2").unwrap_err().to_string();
    assert!(err.contains("11 numbers, expected the 12"), "{err}");
    // A calibration for one size does not calibrate another.
    let c =
        Calibration::new([300.0, 300.0, 320.0, 240.0], Distortion::default(), Some((640, 480)), "CameraInfo".into())
            .unwrap();
    let err = c.camera((1280, 720)).unwrap_err().to_string();
    assert!(err.contains("for 640x480 frames, the frames are 1280x720"), "{err}");
}

#[test]
fn run_resamples_a_calibrated_sequence_and_says_what_it_assumed() {
    use common::{deepavo, ok, os};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("k");
    // A wider camera than the model's (about 98 degrees across 160 px); calib.txt records it.
    ok(&deepavo(&[
        os("synth"),
        os("--out"),
        root.as_os_str(),
        os("--frames"),
        os("4"),
        os("--width"),
        os("160"),
        os("--height"),
        os("64"),
        os("--seed"),
        os("9"),
        os("--camera"),
        os("70,70,79.5,31.5"),
    ]));
    let seq = root.join("sequences/00");
    let calib = std::fs::read_to_string(seq.join("calib.txt")).unwrap();
    assert!(calib.starts_with("P0: 7.000000000000e+01 0.000000000000e+00 7.950000000000e+01"), "{calib}");
    let run = |out: &str, extra: &[&str]| {
        let mut args = vec![os("run"), seq.as_os_str(), os("--backend"), os("cpu"), os("--quiet"), os("--out")];
        let out = dir.path().join(out);
        args.push(out.as_os_str());
        args.extend(extra.iter().map(os));
        (deepavo(&args), out)
    };
    let (calibrated, a) = run("a.txt", &[]);
    ok(&calibrated);
    let note = String::from_utf8_lossy(&calibrated.stderr);
    assert!(note.contains("calib.txt (P2), resampled into the model's camera (fx 354.1"), "{note}");
    let (plain, b) = run("b.txt", &["--camera", "none"]);
    ok(&plain);
    let note = String::from_utf8_lossy(&plain.stderr);
    assert!(note.contains("no camera calibration") && note.contains("resized to 614x186"), "{note}");
    assert_ne!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // The same calibration by hand gives the same poses.
    let (by_hand, c) = run("c.txt", &["--camera", "70,70,79.5,31.5"]);
    ok(&by_hand);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&c).unwrap());
    // A bad calibration is refused before anything is written.
    let (bad, d) = run("d.txt", &["--camera", "0,70,79.5,31.5"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("--camera") && err.contains("fx = 0"), "{err}");
    assert!(!d.exists() && !dir.path().join("d.txt.partial").exists());
    let out = deepavo(&[os("synth"), os("--out"), dir.path().join("w").as_os_str(), os("--camera"), os("70,70,79.5")]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("3 numbers, expected 4"), "{err}");
}
