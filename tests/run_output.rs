//! `deepavo run`'s output file: poses go to OUT.partial frame by frame and become OUT only
//! when the run succeeds; an existing OUT is never touched before that, and a failed run
//! says where its completed poses are.

use std::path::{Path, PathBuf};
use std::process::Command;

/// A KITTI-layout sequence of `n` textured 96x64 frames moving right (frame `bad`, when
/// given, is a PNG cut short: its header reads, its pixels do not).
fn sequence(root: &Path, n: usize, bad: Option<usize>) -> PathBuf {
    let dir = root.join("seq");
    std::fs::create_dir_all(dir.join("image_2")).unwrap();
    for k in 0..n {
        let path = dir.join("image_2").join(format!("{k:06}.png"));
        let img = image::RgbImage::from_fn(96, 64, |x, y| {
            let v = (128.0 + 60.0 * ((x as f32 + 2.0 * k as f32) * 0.3).sin() * (y as f32 * 0.2).cos()) as u8;
            image::Rgb([v, v / 2, 255 - v])
        });
        img.save(&path).unwrap();
        if Some(k) == bad {
            let bytes = std::fs::read(&path).unwrap();
            std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        }
    }
    dir
}

/// `deepavo run SEQ --out OUT` with a small model on the CPU backend.
fn run_command(seq: &Path, out: &Path, extra: &[&str]) -> Command {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pose_golden_cbam.safetensors");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_deepavo"));
    cmd.arg("run").arg(seq).arg("--weights").arg(weights).arg("--out").arg(out);
    cmd.args(["--backend", "cpu", "--quiet"]).args(extra);
    cmd
}

fn run(seq: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    run_command(seq, out, extra).output().unwrap()
}

#[test]
fn a_successful_run_writes_out_and_no_partial_file() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(dir.path(), 5, None);
    let out = dir.path().join("res/seq.txt");
    let o = run(&seq, &out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 5);
    assert!(!dir.path().join("res/seq.txt.partial").exists());
}

#[test]
fn a_failed_run_keeps_the_old_trajectory_and_says_where_its_poses_are() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(dir.path(), 6, Some(3));
    let out = dir.path().join("seq.txt");
    std::fs::write(&out, "an earlier trajectory\n").unwrap();
    let o = run(&seq, &out, &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(stderr.contains("000003.png"), "{stderr}");
    assert!(stderr.contains("seq.txt.partial") && stderr.contains("3 of 6 frames"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier trajectory\n");
    let partial = std::fs::read_to_string(dir.path().join("seq.txt.partial")).unwrap();
    assert_eq!(partial.lines().count(), 3);
    assert!(partial.lines().all(|l| l.split_whitespace().count() == 12), "{partial}");
    // A bad first frame: the old trajectory survives too.
    let seq0 = sequence(&dir.path().join("b"), 4, Some(0));
    let o = run(&seq0, &out, &[]);
    assert!(!o.status.success());
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier trajectory\n");
}

#[test]
fn fewer_than_two_frames_is_an_error_before_any_file_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(dir.path(), 4, None);
    let out = dir.path().join("seq.txt");
    for extra in [vec!["--max-frames", "0"], vec!["--max-frames", "1"]] {
        let o = run(&seq, &out, &extra);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && stderr.contains("at least 2"), "{extra:?}: {stderr}");
        assert!(!out.exists() && !dir.path().join("seq.txt.partial").exists());
    }
}

#[test]
fn frames_are_ordered_by_number_and_duplicates_or_empty_folders_are_handled() {
    use deepavo::io::sequence::open_sequence;
    let dir = tempfile::tempdir().unwrap();
    let seq = dir.path().join("s");
    std::fs::create_dir_all(seq.join("image_2")).unwrap();
    std::fs::create_dir_all(seq.join("image_0")).unwrap();
    let img = image::RgbImage::from_pixel(8, 8, image::Rgb([1, 2, 3]));
    // An empty image_2/ falls back to image_0/.
    for k in [10, 9, 8] {
        img.save(seq.join("image_0").join(format!("{k}.png"))).unwrap();
    }
    let s = open_sequence(&seq).unwrap();
    assert!(s.image_dir.ends_with("image_0"));
    let names: Vec<_> = s.frames.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, ["8.png", "9.png", "10.png"]);
    // 8.png and 8.jpg are one frame twice.
    img.save(seq.join("image_0").join("8.jpg")).unwrap();
    let err = open_sequence(&seq).unwrap_err().to_string();
    assert!(err.contains("8.jpg") && err.contains("8.png") && err.contains("two files"), "{err}");
}

#[test]
fn poses_to_stdout_or_a_full_device_stream_and_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(dir.path(), 4, None);
    // --out /dev/stdout: the pose lines alone on stdout, the text on stderr, no .partial.
    let o = run(&seq, Path::new("/dev/stdout"), &[]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(stdout.lines().count(), 4, "{stdout}");
    assert!(stdout.lines().all(|l| l.split_whitespace().count() == 12), "{stdout}");
    assert!(String::from_utf8_lossy(&o.stderr).contains("poses: /dev/stdout"));
    // stdout on a full device: an error naming it, exit 1, not a panic.
    if let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") {
        let out = dir.path().join("seq.txt");
        let o = run_command(&seq, &out, &[]).stdout(full).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains("<stdout>") && !stderr.contains("panicked"), "{stderr}");
        // The poses themselves were complete before the summary failed to print.
        assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 4);
    }
}

#[test]
fn a_bad_ground_truth_or_plot_path_is_refused_before_the_work() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(dir.path(), 4, None);
    let out = dir.path().join("seq.txt");
    let gt = dir.path().join("gt.txt");
    std::fs::write(&gt, "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let o = run(&seq, &out, &["--gt", gt.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("gt.txt") && stderr.contains("1 poses for 4 frames"), "{stderr}");
    std::fs::create_dir(dir.path().join("plots")).unwrap();
    let o = run(&seq, &out, &["--plot", dir.path().join("plots").to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("is a folder"), "{stderr}");
    // Neither run started: no trajectory, no partial file.
    assert!(!out.exists() && !dir.path().join("seq.txt.partial").exists());
}

#[test]
fn an_interrupted_run_stops_between_frames_and_says_where_its_poses_are() {
    let dir = tempfile::tempdir().unwrap();
    // 3000 frames (hard links to two), about 6 s of work, so the run is still going when
    // the signal comes, however slow the machine.
    let seq = sequence(dir.path(), 2, None);
    for k in 2..3000 {
        let name = |k: usize| seq.join("image_2").join(format!("{k:06}.png"));
        std::fs::hard_link(name(k % 2), name(k)).unwrap();
    }
    let out = dir.path().join("seq.txt");
    std::fs::write(&out, "an earlier trajectory\n").unwrap();
    let partial = dir.path().join("seq.txt.partial");
    let child = run_command(&seq, &out, &[]).stderr(std::process::Stdio::piped()).spawn().unwrap();
    // Wait until a few frames are done, then Ctrl-C it.
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&partial).map_or(0, |t| t.lines().count()) < 3 {
        assert!(start.elapsed().as_secs() < 120, "the run wrote no poses");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let kill = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted") && stderr.contains("seq.txt.partial"), "{stderr}");
    let text = std::fs::read_to_string(&partial).unwrap();
    assert!(text.ends_with('\n') && text.lines().all(|l| l.split_whitespace().count() == 12), "{text}");
    assert!(stderr.contains(&format!("after {} of 3000 frames", text.lines().count())), "{stderr}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier trajectory\n");
}

#[test]
fn a_planted_partial_file_is_never_written_through() {
    let dir = tempfile::tempdir().unwrap();
    let seq = sequence(dir.path(), 4, None);
    let out = dir.path().join("victim.txt");
    let partial = dir.path().join("victim.txt.partial");
    let other = dir.path().join("other.txt");
    // A symbolic link, and a hard link, to another file: refused, that file untouched.
    for (kind, plant) in [("is a symbolic link", 0), ("has other hard links", 1)] {
        std::fs::write(&other, "someone else's data\n").unwrap();
        let _ = std::fs::remove_file(&partial);
        if plant == 0 {
            std::os::unix::fs::symlink(&other, &partial).unwrap();
        } else {
            std::fs::hard_link(&other, &partial).unwrap();
        }
        let o = run(&seq, &out, &[]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && stderr.contains(kind) && stderr.contains("victim.txt.partial"), "{stderr}");
        assert_eq!(std::fs::read_to_string(&other).unwrap(), "someone else's data\n");
        assert!(!out.exists());
    }
    // A leftover partial file of an earlier run is replaced.
    std::fs::remove_file(&partial).unwrap();
    std::fs::write(&partial, "a leftover line\n").unwrap();
    let o = run(&seq, &out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read_to_string(&out).unwrap().lines().count(), 4);
    assert!(!partial.exists());
}
