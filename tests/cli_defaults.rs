//! What a user gets with no flags: `deepavo bench` with no arguments (the shipped model's
//! size, the default entries, `auto`, a table that explains itself), one size order (WxH)
//! in `features`, flow images that carry their colour key, and PWC-Net on the CPU backend.

use std::path::Path;
use std::process::{Command, Output};

mod common;

fn deepavo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deepavo")).args(args).output().unwrap()
}

fn ok(out: &Output) -> String {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout.clone()).unwrap()
}

#[test]
fn bench_with_no_arguments_times_the_shipped_model_on_the_default_entries() {
    let report: serde_json::Value = serde_json::from_str(&ok(&deepavo(&["bench", "--frames", "1", "--json"]))).unwrap();
    assert_eq!((report["width"].as_u64(), report["height"].as_u64()), (Some(614), Some(186)), "{report}");
    let names: Vec<&str> = report["timings"].as_array().unwrap().iter().map(|t| t["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["pose network (cbam)", "dis flow (default)", "full pipeline (default flow + pose)"]);
    // CI's only adapter is llvmpipe, a software one: auto takes the CPU backend, as `run` does.
    assert_eq!(report["backend"], "cpu", "{report}");

    // The table: one row per entry, then what the columns, the target and the entries mean.
    let table = ok(&deepavo(&["bench", "--frames", "1", "--only", "pose,tvl1"]));
    for needle in [
        "pose network (cbam)",
        "tvl1 flow (odometry)",
        "target: 12 ms per frame",
        "tvl1           the TV-L1 flow, odometry preset",
        "Not run (name them with --only): flow, pipeline, tvl1-accurate, pwc.",
    ] {
        assert!(table.contains(needle), "no '{needle}' in:\n{table}");
    }
    assert!(!table.contains("dis flow (default)"), "{table}");
}

#[test]
fn features_take_the_size_as_width_x_height() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_str().unwrap();
    ok(&deepavo(&["synth", "--out", root, "--frames", "3", "--width", "96", "--height", "48", "--seed", "5"]));
    let seq = dir.path().join("sequences/00");
    let out = dir.path().join("features");
    ok(&deepavo(&["features", seq.to_str().unwrap(), "--out", out.to_str().unwrap(), "--size", "96x48"]));
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("00.json")).unwrap()).unwrap();
    assert_eq!((meta["input_width"].as_u64(), meta["input_height"].as_u64()), (Some(96), Some(48)), "{meta}");
    // A portrait size is taken (a rig may be one) but named, since it is usually a swap.
    let swapped = deepavo(&["features", seq.to_str().unwrap(), "--out", out.to_str().unwrap(), "--size", "48x96"]);
    assert!(String::from_utf8_lossy(&swapped.stderr).contains("48 px wide and 96 px high"), "{swapped:?}");
    let bad = deepavo(&["features", seq.to_str().unwrap(), "--out", out.to_str().unwrap(), "--size", "96-48"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("expected WIDTHxHEIGHT"), "{bad:?}");
}

#[test]
fn flow_images_carry_their_colour_key() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (common::sliding_frame(dir.path(), 0), common::sliding_frame(dir.path(), 1));
    let png = dir.path().join("f.png");
    let text = ok(&deepavo(&[
        "flow",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--out",
        dir.path().join("f.flo").to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
        "--backend",
        "cpu",
    ]));
    assert!(text.contains("with its key: full saturation at"), "{text}");
    let image = image::open(&png).unwrap().to_rgb8();
    // The 80x48 flow, and the key to its right (taller than the flow, so the image is too).
    assert!(image.width() > 80 + 150 && image.height() > 48, "{}x{}", image.width(), image.height());
    // Beside the wheel's centre (whose cross-hair is grey): almost no motion, almost white.
    let near_centre = image.get_pixel(80 + 95 + 3, 12 + 56 + 3);
    assert!(near_centre.0.iter().all(|&c| c > 225), "the wheel's centre (no motion) is white: {near_centre:?}");
    let rim = image.get_pixel(80 + 95 + 50, 12 + 56 + 4);
    assert!(rim.0[0] > 200 && rim.0[1] < 120, "the wheel's right side (+u) is saturated red: {rim:?}");
}

fn random_pwc(path: &Path) {
    deepavo::model::pwc::PwcWeights::random(1, 1.4).save(path, deepavo::model::StoredDtype::F32).unwrap();
}

#[test]
fn pwc_runs_on_the_cpu_backend_as_on_the_gpu() {
    let dir = tempfile::tempdir().unwrap();
    let pwc = dir.path().join("pwc.safetensors");
    random_pwc(&pwc);
    let (a, b) = (common::sliding_frame(dir.path(), 0), common::sliding_frame(dir.path(), 1));
    let mut flows = Vec::new();
    for backend in ["cpu", "gpu"] {
        let out = dir.path().join(format!("{backend}.flo"));
        ok(&deepavo(&[
            "flow",
            a.to_str().unwrap(),
            b.to_str().unwrap(),
            "--method",
            "pwc",
            "--weights",
            pwc.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--backend",
            backend,
        ]));
        flows.push(deepavo::io::flo::read_flo(&out).unwrap());
    }
    let (c, g) = (&flows[0].flow.data, &flows[1].flow.data);
    let scale = c.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-3);
    let worst = c.iter().zip(g).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-3 * scale + 1e-4, "PWC-Net CPU vs GPU: {worst} (scale {scale})");

    // `run --flow pwc` on the CPU backend (it was GPU only).
    let root = dir.path().join("seq");
    ok(&deepavo(&["synth", "--out", root.to_str().unwrap(), "--frames", "3", "--seed", "6"]));
    let poses = dir.path().join("pwc.txt");
    let seq = root.join("sequences/00");
    let out = deepavo(&[
        "run",
        seq.to_str().unwrap(),
        "--flow",
        "pwc",
        "--flow-weights",
        pwc.to_str().unwrap(),
        "--backend",
        "cpu",
        "--quiet",
        "--out",
        poses.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("CPU backend (pwc flow)"), "{out:?}");
    assert_eq!(std::fs::read_to_string(&poses).unwrap().lines().count(), 3);
}
