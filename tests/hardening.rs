//! What a hostile or careless user does: outputs that are the same file as another output or
//! as an input, frame folders with gaps and junk, inputs that are not files or are far too
//! big. Each case is refused before any work, with a message naming the file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{deepavo, os};

fn fails_with(out: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected a failure, got success:\n{stderr}");
    for n in needles {
        assert!(stderr.contains(n), "no '{n}' in:\n{stderr}");
    }
}

/// A KITTI-layout dataset: sequences/00 with `n` 96x64 frames and poses/00.txt.
fn dataset(root: &Path, n: usize) -> PathBuf {
    let out = deepavo(&[
        os("synth"),
        os("--out"),
        root.as_os_str(),
        os("--frames"),
        os(&n.to_string()),
        os("--width"),
        os("96"),
        os("--height"),
        os("64"),
        os("--seed"),
        os("11"),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    root.join("sequences/00")
}

fn run(seq: &Path, extra: &[&std::ffi::OsStr]) -> Output {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pose_golden_cbam.safetensors");
    let mut args = vec![os("run"), seq.as_os_str(), os("--weights"), weights.as_os_str(), os("--backend"), os("cpu")];
    args.push(os("--quiet"));
    args.extend_from_slice(extra);
    deepavo(&args)
}

#[test]
fn outputs_that_are_the_same_file_as_another_output_or_an_input_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dataset(&dir.path().join("kitti"), 4);
    let gt = dir.path().join("kitti/poses/00.txt");
    let gt_before = std::fs::read(&gt).unwrap();
    let x = dir.path().join("x.txt");
    // --out and --plot the same file.
    fails_with(
        &run(&seq, &[os("--out"), x.as_os_str(), os("--plot"), x.as_os_str()]),
        &["--plot is the same file as --out"],
    );
    assert!(!x.exists());
    // --out the ground truth it is about to score against, through a detour.
    let detour = seq.join("../../poses/00.txt");
    fails_with(&run(&seq, &[os("--out"), detour.as_os_str()]), &["is the ground truth", "an input of this command"]);
    assert_eq!(std::fs::read(&gt).unwrap(), gt_before);
    // --out one of the frames (through a symbolic link to it).
    let link = dir.path().join("link.png");
    std::os::unix::fs::symlink(seq.join("image_2/000001.png"), &link).unwrap();
    let frame_before = std::fs::read(seq.join("image_2/000001.png")).unwrap();
    fails_with(&run(&seq, &[os("--out"), link.as_os_str()]), &["is a frame"]);
    assert_eq!(std::fs::read(seq.join("image_2/000001.png")).unwrap(), frame_before);

    // flow: --out and --png the same file; --out an input frame.
    let (a, b) = (common::sliding_frame(dir.path(), 0), common::sliding_frame(dir.path(), 1));
    let a_before = std::fs::read(&a).unwrap();
    let flow = |extra: &[&std::ffi::OsStr]| {
        let mut args = vec![os("flow"), a.as_os_str(), b.as_os_str(), os("--backend"), os("cpu")];
        args.extend_from_slice(extra);
        deepavo(&args)
    };
    let f = dir.path().join("f.out");
    fails_with(&flow(&[os("--out"), f.as_os_str(), os("--png"), f.as_os_str()]), &["--png is the same file as --out"]);
    fails_with(&flow(&[os("--out"), a.as_os_str()]), &["--out is IMG1", "an input of this command"]);
    assert_eq!(std::fs::read(&a).unwrap(), a_before);
    assert!(!f.exists());
}

#[test]
fn frame_folders_with_gaps_junk_or_non_files_are_refused_before_the_work() {
    use deepavo::io::sequence::open_sequence;
    let dir = tempfile::tempdir().unwrap();
    let seq = dataset(&dir.path().join("kitti"), 6);
    let images = seq.join("image_2");
    let out = dir.path().join("out.txt");
    let err = |seq: &Path| open_sequence(seq).unwrap_err().to_string();
    // A deleted frame: a gap in the numbering.
    let f3 = images.join("000003.png");
    let kept = dir.path().join("kept.png");
    std::fs::rename(&f3, &kept).unwrap();
    let e = err(&seq);
    assert!(e.contains("frame 3 is missing between 000002.png and 000004.png"), "{e}");
    fails_with(&run(&seq, &[os("--out"), out.as_os_str()]), &["frame 3 is missing"]);
    assert!(!out.exists());
    // The same name as a folder, a fifo, a dangling link, a link to a device.
    type Make = Box<dyn Fn(&Path)>;
    let cases: [(&str, Make); 4] = [
        ("is a folder", Box::new(|p: &Path| std::fs::create_dir(p).unwrap())),
        (
            "not a regular file",
            Box::new(|p: &Path| {
                assert!(Command::new("mkfifo").arg(p).status().unwrap().success());
            }),
        ),
        (
            "cannot be read as a frame",
            Box::new(|p: &Path| std::os::unix::fs::symlink("/no/such/frame.png", p).unwrap()),
        ),
        ("not a regular file", Box::new(|p: &Path| std::os::unix::fs::symlink("/dev/zero", p).unwrap())),
    ];
    for (needle, make) in &cases {
        make(&f3);
        let e = err(&seq);
        assert!(e.contains("000003.png") && e.contains(needle), "{needle}: {e}");
        if f3.is_dir() {
            std::fs::remove_dir(&f3).unwrap();
        } else {
            std::fs::remove_file(&f3).unwrap();
        }
    }
    std::fs::rename(&kept, &f3).unwrap();
    assert_eq!(open_sequence(&seq).unwrap().frames.len(), 6);
    // Junk beside the frames: refused up front, naming it.
    std::fs::write(images.join("._000001.png"), b"\0\x05\x16\x07").unwrap();
    let e = err(&seq);
    assert!(e.contains("._000001.png") && e.contains("hidden file"), "{e}");
    std::fs::remove_file(images.join("._000001.png")).unwrap();
    std::fs::copy(&f3, images.join("frame_7.png")).unwrap();
    let e = err(&seq);
    assert!(e.contains("frame_7.png") && e.contains("named differently"), "{e}");
    std::fs::remove_file(images.join("frame_7.png")).unwrap();
    // A frame that is no image: named before any pose is written.
    std::fs::write(&f3, b"not an image at all").unwrap();
    fails_with(&run(&seq, &[os("--out"), out.as_os_str()]), &["000003.png"]);
    assert!(!out.exists() && !dir.path().join("out.txt.partial").exists());
}

#[test]
fn frame_layouts_are_bounded_in_pixels_and_in_bytes() {
    use deepavo::pipeline::{Frame, PixelFormat};
    // A stride of 2^63 with two rows would be a slice longer than isize::MAX (the C ABI's
    // deepavo_odometer_push builds its slice from this length).
    let e = Frame::required_len(2, 2, 1 << 63, PixelFormat::Grey8).unwrap_err().to_string();
    assert!(e.contains("isize::MAX"), "{e}");
    let e = Frame::required_len(8192, 8192, 8192, PixelFormat::Grey8).unwrap_err().to_string();
    assert!(e.contains("33554432 pixels in all"), "{e}");
    assert_eq!(Frame::required_len(7680, 4320, 7680 * 3, PixelFormat::Rgb8).unwrap(), 7680 * 4320 * 3);

    // A tiny PNG whose header says 8192x8192 (a 2^26-pixel frame) is refused from its
    // header, before 200 MB of pixels are allocated.
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.png");
    image::GrayImage::new(8192, 8192).save(&big).unwrap();
    assert!(std::fs::metadata(&big).unwrap().len() < 1 << 20);
    let start = std::time::Instant::now();
    let e = deepavo::io::image::load_rgb8(&big).unwrap_err().to_string();
    assert!(e.contains("8192x8192") && e.contains("pixels in all"), "{e}");
    assert!(start.elapsed().as_secs_f64() < 2.0, "the bound was applied after decoding");
}

/// Runs `deepavo ARGS`, killing it after `seconds` (a hang is a failure, not a stuck test).
fn deepavo_within(args: &[&std::ffi::OsStr], seconds: u64) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed().as_secs() >= seconds {
            child.kill().unwrap();
            panic!("deepavo {args:?} still running after {seconds} s");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn inputs_that_are_not_files_or_too_big_are_refused_without_reading_them() {
    let dir = tempfile::tempdir().unwrap();
    let poses = dir.path().join("poses.txt");
    std::fs::write(&poses, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n").unwrap();
    // Endless devices as pose files.
    for (flag, other) in [("--est", "--gt"), ("--gt", "--est")] {
        let out = deepavo_within(&[os("eval"), os(flag), os("/dev/zero"), os(other), poses.as_os_str()], 10);
        fails_with(&out, &["/dev/zero", "not a regular file", "pose file"]);
    }
    // A pose file above the bound (sparse: its size is checked, not its bytes).
    let huge = dir.path().join("huge.txt");
    std::fs::File::create(&huge).unwrap().set_len(300 << 20).unwrap();
    fails_with(
        &deepavo_within(&[os("eval"), os("--est"), huge.as_os_str(), os("--gt"), poses.as_os_str()], 10),
        &["at most"],
    );
    // Weights from a fifo with no writer: refused instead of waiting for ever.
    let fifo = dir.path().join("weights.fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    fails_with(
        &deepavo_within(&[os("weights"), os("info"), fifo.as_os_str()], 10),
        &["weights.fifo", "not a regular file"],
    );
    let seq = dataset(&dir.path().join("kitti"), 3);
    fails_with(
        &deepavo_within(
            &[os("run"), seq.as_os_str(), os("--weights"), fifo.as_os_str(), os("--backend"), os("cpu")],
            10,
        ),
        &["weights.fifo", "not a regular file"],
    );
    fails_with(&deepavo_within(&[os("weights"), os("info"), dir.path().as_os_str()], 10), &["is a folder"]);
    // An empty path (the C ABI and Python can pass one; clap refuses it on the command line).
    let e = deepavo::pipeline::load_weights(Some(Path::new(""))).unwrap_err().to_string();
    assert!(e.contains("an empty weights path"), "{e}");
    // A .flo whose header promises 8192x8192: refused from its 12 header bytes.
    let flo = dir.path().join("big.flo");
    let mut header = 202021.25f32.to_le_bytes().to_vec();
    header.extend_from_slice(&8192i32.to_le_bytes());
    header.extend_from_slice(&8192i32.to_le_bytes());
    std::fs::write(&flo, &header).unwrap();
    fails_with(
        &deepavo_within(&[os("pose"), os("--flow"), flo.as_os_str()], 10),
        &["big.flo", "invalid .flo size 8192x8192"],
    );
    fails_with(&deepavo_within(&[os("pose"), os("--flow"), os("/dev/zero")], 10), &["not a regular file"]);
}

#[test]
fn only_the_tested_gpu_backends_run_without_a_warning() {
    use deepavo::gpu::is_tested_backend;
    assert!(is_tested_backend("Vulkan") && is_tested_backend("Gl"));
    for other in ["Metal", "Dx12", "BrowserWebGpu", "Noop"] {
        assert!(!is_tested_backend(other), "{other}");
    }
    // The adapter the tests run on (lavapipe, or llvmpipe GL) is a tested one: no warning.
    let e = common::engine();
    assert!(e.ctx.untested_backend().is_none(), "{}", e.ctx.describe());
    assert!(!e.ctx.describe().contains("warning"), "{}", e.ctx.describe());
}

#[test]
fn misleading_messages_say_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (common::sliding_frame(dir.path(), 0), common::sliding_frame(dir.path(), 1));
    let flo = dir.path().join("f.flo");
    // finest_level out of range is named itself, not through max_levels' range.
    let out = deepavo(&[
        os("flow"),
        a.as_os_str(),
        b.as_os_str(),
        os("--out"),
        flo.as_os_str(),
        os("--method"),
        os("tvl1"),
        os("--finest-level"),
        os("99"),
    ]);
    fails_with(&out, &["'finest_level' = 99"]);
    // eval folders that are missing or files.
    let poses = dir.path().join("p.txt");
    std::fs::write(&poses, "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let missing = dir.path().join("nope");
    let eval_dirs = |gt: &Path| {
        deepavo(&[
            os("eval"),
            os("--gt-dir"),
            gt.as_os_str(),
            os("--est-dir"),
            dir.path().as_os_str(),
            os("--sequences"),
            os("00"),
        ])
    };
    fails_with(&eval_dirs(&missing), &["--gt-dir: folder not found"]);
    fails_with(&eval_dirs(&poses), &["--gt-dir: is a file, not a folder"]);
    // A pose with a huge translation names the pose instead of a non-finite ATE.
    let bad = dir.path().join("bad.txt");
    std::fs::write(&bad, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1e308 0 1 0 0 0 0 1 1e308\n").unwrap();
    let good = dir.path().join("good.txt");
    std::fs::write(&good, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n").unwrap();
    fails_with(
        &deepavo(&[os("eval"), os("--gt"), good.as_os_str(), os("--est"), bad.as_os_str()]),
        &["estimate pose 1 (line 2)"],
    );
    // features --out onto a device; demo --frames 1 before rendering; a huge jitter printed short.
    let seq = dataset(&dir.path().join("kitti"), 3);
    fails_with(&deepavo(&[os("features"), seq.as_os_str(), os("--out"), os("/dev/full")]), &["--out is not a folder"]);
    let demo = dir.path().join("demo");
    fails_with(
        &deepavo(&[os("demo"), os("--frames"), os("1"), os("--out"), demo.as_os_str()]),
        &["--frames 1: expected 2 to"],
    );
    assert!(!demo.exists(), "the demo rendered before failing");
    let synth_out = dir.path().join("s");
    let out = deepavo(&[os("synth"), os("--out"), synth_out.as_os_str(), os("--exposure-jitter"), os("1e308")]);
    fails_with(&out, &["got 1e308"]);
    assert!(String::from_utf8_lossy(&out.stderr).len() < 200, "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn a_weights_file_with_a_bad_flow_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = deepavo::model::pose::PoseWeights::shipped().unwrap();
    w.metadata.insert("flow".into(), "dis patch_size=7777".into());
    let path = dir.path().join("badflow.safetensors");
    w.save(&path, deepavo::model::StoredDtype::F32).unwrap();
    let e = deepavo::pipeline::load_weights(Some(&path)).unwrap_err().to_string();
    assert!(e.contains("badflow.safetensors") && e.contains("__metadata__ 'flow'"), "{e}");
}
