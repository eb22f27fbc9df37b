//! What a hostile or careless user does: outputs that are the same file as another output or
//! as an input, frame folders with gaps and junk, inputs that are not files or are far too
//! big. Each case is refused before any work, with a message naming the file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;

fn deepavo(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deepavo")).args(args).output().unwrap()
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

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
