//! The GPU context: the adapter is found (CI must have one), and a missing adapter is a
//! clear error that says how to get one, never a panic.

mod common;

use std::process::Command;

#[test]
fn the_context_records_the_adapter() {
    let e = common::engine();
    assert!(!e.ctx.info.name.is_empty());
    assert!(e.ctx.info.max_storage_buffer_binding_size >= 128 << 20);
    assert!(e.ctx.describe().contains(&e.ctx.info.name));
}

#[test]
fn no_adapter_is_a_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .arg("gpu")
        .env("WGPU_ADAPTER_NAME", "no-such-adapter")
        .output()
        .expect("run deepavo");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "expected exit code 1, stderr: {stderr}");
    assert!(stderr.contains("no GPU adapter found"), "stderr: {stderr}");
    assert!(stderr.contains("no-such-adapter"), "stderr does not name the requested adapter: {stderr}");
    assert!(stderr.contains("apt-get install mesa-vulkan-drivers"), "stderr does not say how to get one: {stderr}");
    assert!(!stderr.contains("panicked"), "stderr: {stderr}");
}

#[test]
fn without_an_adapter_the_cli_falls_back_to_the_cpu_reference() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(["pose", "--json", "--weights"])
        .arg(data.join("pose_golden_cbam.safetensors"))
        .arg("--flow")
        .arg(data.join("pose_golden_flow.flo"))
        .env("WGPU_ADAPTER_NAME", "no-such-adapter")
        .output()
        .expect("run deepavo");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stderr: {stderr}");
    assert!(stderr.contains("running on the CPU backend"), "no notice of the fallback: {stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON output");
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("pose_golden_expected.json")).unwrap()).unwrap();
    let (got, want) = (v["delta_p_m"].as_f64().unwrap(), expected["delta_p_m"].as_f64().unwrap());
    assert!((got - want).abs() <= 1e-4 * want.abs(), "CPU fallback gave {got}, numpy {want}");
}

fn bench(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_deepavo")).arg("bench").args(args).output().unwrap()
}

#[test]
fn bench_reports_both_backends_with_per_layer_gflops() {
    for backend in ["cpu", "gpu"] {
        let out = bench(&["--backend", backend, "--size", "96x48", "--frames", "1", "--only", "pose", "--json"]);
        assert!(out.status.success(), "{backend}: {}", String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let t = &report["timings"][0];
        assert!(t["name"].as_str().unwrap().starts_with("pose network"), "{t}");
        assert!(t["wall_ms_p50"].as_f64().unwrap() > 0.0);
        let layers = t["layers"].as_array().unwrap();
        assert!(layers.iter().any(|l| l["gflop_per_s"].as_f64().is_some_and(|g| g > 0.0)), "{backend}: {t}");
        assert_eq!(t["dispatches"].is_null(), backend == "cpu", "{t}");
    }
    let out = bench(&["--backend", "cpu", "--conv", "3,20,30,8,3,1,1,2", "--frames", "1", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // Dilation 2, pad 1: 8 x 18 x 28 outputs, 3 x 3 x 3 taps each, 2 flops per tap.
    assert_eq!(report["timings"][0]["flops"].as_u64(), Some(2 * 8 * 18 * 28 * 27));
}

#[test]
fn bench_rejects_bad_arguments_by_name() {
    for (args, needle) in [
        (vec!["--backend", "cpu", "--only", "posse"], "unknown entry 'posse'"),
        (vec!["--backend", "cpu", "--conv", "3,20,30"], "--conv '3,20,30'"),
        (vec!["--backend", "cpu", "--frames", "0"], "--frames 0"),
        (vec!["--backend", "cpu", "--frames", "1000001"], "--frames 1000001"),
        (vec!["--backend", "cpu", "--size", "100000x100000"], "at most 8192"),
        (vec!["--backend", "cpu", "--size", "18446744073709551615x2"], "at most 8192"),
        (vec!["--backend", "cpu", "--size", "8192x8192"], "33554432 pixels"),
        (
            vec!["--backend", "cpu", "--weights", "weights/deepavo-synth.safetensors", "--size", "100x100"],
            "--size 100x100",
        ),
    ] {
        let out = bench(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(needle), "{args:?}: {stderr}");
    }
}

#[test]
fn auto_prefers_the_cpu_backend_over_a_software_adapter() {
    // CI runs on lavapipe, a software adapter: `auto` says it takes the CPU backend, and
    // `--backend gpu` still takes the adapter (no notice), with the same result.
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let pose = |backend: &str| {
        Command::new(env!("CARGO_BIN_EXE_deepavo"))
            .args(["pose", "--json", "--backend", backend, "--weights"])
            .arg(data.join("pose_golden_cbam.safetensors"))
            .arg("--flow")
            .arg(data.join("pose_golden_flow.flo"))
            .output()
            .expect("run deepavo")
    };
    let (auto, gpu) = (pose("auto"), pose("gpu"));
    let (auto_err, gpu_err) = (String::from_utf8_lossy(&auto.stderr), String::from_utf8_lossy(&gpu.stderr));
    assert!(auto.status.success() && gpu.status.success(), "{auto_err}\n{gpu_err}");
    assert!(auto_err.contains("software one") && auto_err.contains("--backend gpu forces"), "{auto_err}");
    assert!(!gpu_err.contains("software one"), "{gpu_err}");
    let value = |o: &std::process::Output| -> f64 {
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()["delta_p_m"].as_f64().unwrap()
    };
    assert!((value(&auto) - value(&gpu)).abs() <= 1e-4 * value(&gpu).abs().max(1e-6));
}

#[test]
fn a_closed_or_full_stdout_is_no_panic() {
    let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/deepavo-synth.safetensors");
    // `| head -c0`: the reader is gone before anything is written.
    let mut child = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(["weights", "info"])
        .arg(&weights)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && !stderr.contains("panicked"), "closed pipe: {stderr}");
    // A full device: an error naming stdout, not a panic.
    if let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") {
        let flow = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pose_golden_flow.flo");
        let pose = vec!["pose", "--backend", "cpu", "--flow", flow.to_str().unwrap()];
        for args in [vec!["gpu"], vec!["weights", "info", weights.to_str().unwrap()], pose] {
            let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
                .args(&args)
                .stdout(full.try_clone().unwrap())
                .output()
                .unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert!(
                !out.status.success() && stderr.contains("<stdout>") && !stderr.contains("panicked"),
                "{args:?}: {stderr}"
            );
        }
    }
}

#[test]
fn a_headless_machine_gets_no_window_system_errors() {
    let out = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .arg("gpu")
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("run deepavo");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("XDG_RUNTIME_DIR"), "window-system noise on stderr: {stderr}");
}

#[test]
fn pose_refuses_an_unknown_flow_and_warns_on_a_mostly_unknown_one() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let dir = tempfile::tempdir().unwrap();
    let write_flo = |name: &str, w: i32, h: i32, value: &dyn Fn(usize) -> f32| {
        let mut bytes = b"PIEH".to_vec();
        bytes.extend_from_slice(&w.to_le_bytes());
        bytes.extend_from_slice(&h.to_le_bytes());
        for i in 0..(2 * w * h) as usize {
            bytes.extend_from_slice(&value(i).to_le_bytes());
        }
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    };
    let pose = |flo: &std::path::Path| {
        Command::new(env!("CARGO_BIN_EXE_deepavo"))
            .args(["pose", "--backend", "cpu", "--weights"])
            .arg(data.join("pose_golden_cbam.safetensors"))
            .arg("--flow")
            .arg(flo)
            .output()
            .unwrap()
    };
    let nan = write_flo("nan.flo", 40, 30, &|_| f32::NAN);
    let out = pose(&nan);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("nan.flo") && stderr.contains("every pixel"), "{stderr}");
    let unknown = write_flo("unknown.flo", 40, 30, &|_| 1e10);
    assert!(!pose(&unknown).status.success());
    // 3 of 4 pixels unknown: a result, with a warning.
    let mostly = write_flo("mostly.flo", 40, 30, &|i| if (i / 2) % 4 == 0 { 1.5 } else { 1e10 });
    let out = pose(&mostly);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && stderr.contains("% of the flow's pixels"), "{stderr}");
}

#[test]
fn flow_checks_its_ground_truth_and_outputs_first_and_reads_kitti_pngs() {
    let dir = tempfile::tempdir().unwrap();
    let frame = |k: u32| {
        let path = dir.path().join(format!("f{k}.png"));
        image::RgbImage::from_fn(64, 48, |x, y| {
            let v = (128.0 + 60.0 * ((x + 2 * k) as f32 * 0.4).sin() * (y as f32 * 0.3).cos()) as u8;
            image::Rgb([v, v, v])
        })
        .save(&path)
        .unwrap();
        path
    };
    let (a, b) = (frame(0), frame(1));
    // KITTI flow PNG: u = (R - 2^15) / 64, v = (G - 2^15) / 64, B = valid.
    let kitti = |name: &str, w: u32, h: u32| {
        let path = dir.path().join(name);
        image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(w, h, |_, _| image::Rgb([32768 + 128, 32768, 1]))
            .save(&path)
            .unwrap();
        path
    };
    let flow = |extra: &[&std::ffi::OsStr]| {
        Command::new(env!("CARGO_BIN_EXE_deepavo"))
            .arg("flow")
            .arg(&a)
            .arg(&b)
            .arg("--out")
            .arg(dir.path().join("out.flo"))
            .args(["--method", "tvl1", "--iterations", "2", "--warps", "1"])
            .args(extra)
            .output()
            .unwrap()
    };
    let ok = flow(&["--gt".as_ref(), kitti("gt.png", 64, 48).as_os_str()]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    assert!(stdout.contains("EPE") && stdout.contains("3072 known pixels"), "{stdout}");
    for (extra, needle) in [
        (vec!["--gt".into(), kitti("small.png", 32, 48).into_os_string()], "small.png: is 32x48, the frames are 64x48"),
        (vec!["--png".into(), dir.path().join("no/such/c.png").into_os_string()], "does not exist"),
    ] {
        let extra: Vec<&std::ffi::OsStr> = extra.iter().map(|s| s.as_os_str()).collect();
        let _ = std::fs::remove_file(dir.path().join("out.flo"));
        let out = flow(&extra);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && stderr.contains(needle), "{stderr}");
        assert!(!dir.path().join("out.flo").exists(), "the error came after the work: {stderr}");
    }
}

#[test]
fn pose_without_weights_uses_the_built_in_model_from_any_folder() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let flow = root.join("tests/data/pose_golden_flow.flo");
    let pose = |weights: Option<&std::path::Path>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_deepavo"));
        cmd.args(["pose", "--json", "--backend", "cpu", "--flow"]).arg(&flow).current_dir("/");
        if let Some(w) = weights {
            cmd.arg("--weights").arg(w);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).expect("JSON output")
    };
    assert_eq!(pose(None), pose(Some(&root.join("weights/deepavo-synth.safetensors"))));
}

#[test]
fn flow_to_stdout_keeps_the_flo_whole_and_prints_its_text_on_stderr() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (common::sliding_frame(dir.path(), 0), common::sliding_frame(dir.path(), 1));
    let flow = |out: &std::path::Path| {
        let o = Command::new(env!("CARGO_BIN_EXE_deepavo"))
            .arg("flow")
            .arg(&a)
            .arg(&b)
            .arg("--out")
            .arg(out)
            .args(["--backend", "cpu", "--method", "tvl1", "--iterations", "2", "--warps", "1"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o
    };
    let file = dir.path().join("f.flo");
    flow(&file);
    let o = flow(std::path::Path::new("/dev/stdout"));
    assert_eq!(o.stdout, std::fs::read(&file).unwrap(), "stdout is not exactly the .flo");
    assert!(String::from_utf8_lossy(&o.stderr).contains("written to /dev/stdout"));
}
