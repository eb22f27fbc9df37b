//! `deepavo run` on video files decoded by the system ffmpeg: H.264 and MJPEG encodings of
//! a rendered drive give the trajectory of its PNG frames; a truncated AVI gives the whole
//! frames it holds; a truncated MP4 (no index), what is not a video, or a machine without
//! ffmpeg, is a clear error; ffmpeg failing part-way stops the run with the poses so far.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{deepavo, ok, os};

fn run(input: &Path, out: &Path, extra: &[&std::ffi::OsStr]) -> Output {
    let mut args =
        vec![os("run"), input.as_os_str(), os("--backend"), os("cpu"), os("--quiet"), os("--out"), out.as_os_str()];
    args.extend_from_slice(extra);
    deepavo(&args)
}

/// Encodes the PNG frames of `seq` at 10 Hz with ffmpeg's `codec` into `out`.
fn encode(seq: &Path, codec: &[&str], out: &Path) {
    let status = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-framerate", "10", "-i"])
        .arg(seq.join("image_2/%06d.png"))
        .args(codec)
        .arg(out)
        .status()
        .expect("ffmpeg (Debian package ffmpeg; .ci/run installs it)");
    assert!(status.success(), "ffmpeg {codec:?} failed");
}

/// The t_rel (%) of `est` against `gt` by `deepavo eval --json`.
fn t_rel(gt: &Path, est: &Path) -> f64 {
    let report = common::eval_json(gt, est);
    report["t_rel_percent"].as_f64().unwrap_or_else(|| panic!("{report}"))
}

fn drive(dir: &Path) -> PathBuf {
    // Seed 4106 (the demo's drive): 130 frames are about 140 m, enough for the metric's
    // 100 m segments.
    let root = dir.join("kitti");
    ok(&deepavo(&[os("synth"), os("--out"), root.as_os_str(), os("--frames"), os("130"), os("--seed"), os("4106")]));
    root.join("sequences/00")
}

#[test]
fn h264_and_mjpeg_videos_give_the_trajectory_of_their_frames() {
    let dir = tempfile::tempdir().unwrap();
    let seq = drive(dir.path());
    let png = dir.path().join("png.txt");
    ok(&run(&seq, &png, &[]));
    for (name, codec) in [
        ("h264.mp4", &["-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18"][..]),
        ("mjpeg.avi", &["-c:v", "mjpeg", "-q:v", "2"][..]),
    ] {
        let video = dir.path().join(name);
        encode(&seq, codec, &video);
        let est = dir.path().join(format!("{name}.tum"));
        let text = run(&video, &est, &[]);
        assert!(String::from_utf8_lossy(&text.stderr).contains("video"), "{}", String::from_utf8_lossy(&text.stderr));
        ok(&text);
        // The frame times are the stream's: 10 Hz from 0.
        let lines = std::fs::read_to_string(&est).unwrap();
        let times: Vec<f64> = lines.lines().map(|l| l.split_whitespace().next().unwrap().parse().unwrap()).collect();
        assert_eq!(times.len(), 130, "{name}");
        for (i, t) in times.iter().enumerate() {
            assert!((t - i as f64 / 10.0).abs() < 1e-6, "{name}: frame {i} at {t} s");
        }
        // Against the PNG frames' trajectory: within 5 % t_rel.
        let drift = t_rel(&png, &est);
        assert!(drift < 5.0, "{name}: t_rel {drift} % against the PNG frames' trajectory");
    }
}

#[test]
fn a_truncated_or_foreign_video_gives_its_whole_frames_or_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let seq = drive(dir.path());
    // The first two thirds of an encoding of the drive.
    let cut_short = |codec: &[&str], name: &str| {
        let video = dir.path().join(format!("whole_{name}"));
        encode(&seq, codec, &video);
        let bytes = std::fs::read(&video).unwrap();
        let cut = dir.path().join(name);
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
        cut
    };
    // An AVI cut short: ffprobe counts the packets that are there, so the run gives the
    // whole frames before the cut, and no more.
    let cut = cut_short(&["-c:v", "mjpeg", "-q:v", "2"], "cut.avi");
    let out = dir.path().join("cut.txt");
    let o = run(&cut, &out, &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let n = std::fs::read_to_string(&out).unwrap().lines().count();
    assert!((2..130).contains(&n), "{n} poses from a cut video:\n{stderr}");
    assert!(!dir.path().join("cut.txt.partial").exists());
    // An MP4 cut short loses its index (the moov atom at the end): named, nothing written.
    let cut = cut_short(&["-c:v", "libx264", "-pix_fmt", "yuv420p"], "cut.mp4");
    let out = dir.path().join("cut_mp4.txt");
    let o = run(&cut, &out, &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("cut.mp4") && stderr.contains("not a video"), "{stderr}");
    assert!(!out.exists() && !dir.path().join("cut_mp4.txt.partial").exists());
    // Not a video at all.
    let text = dir.path().join("notes.txt");
    std::fs::write(&text, "not a video\n").unwrap();
    let o = run(&text, &dir.path().join("x.txt"), &[]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("notes.txt") && stderr.contains("not a video"), "{stderr}");
    // No ffmpeg on PATH: one line naming the package.
    let o = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args([
            os("run"),
            dir.path().join("whole_cut.avi").as_os_str(),
            os("--backend"),
            os("cpu"),
            os("--out"),
            dir.path().join("y.txt").as_os_str(),
        ])
        .env("PATH", dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("apt-get install ffmpeg"), "{stderr}");
}

#[test]
fn ffmpeg_failing_part_way_stops_the_run_with_the_poses_so_far() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let seq = drive(dir.path());
    let video = dir.path().join("drive.avi");
    encode(&seq, &["-c:v", "mjpeg", "-q:v", "2"], &video);
    // An ffmpeg that hands over five whole frames (1226x370 RGB) and then fails, as a decoder
    // dying part-way through a file does.
    let real = String::from_utf8(Command::new("sh").args(["-c", "command -v ffmpeg"]).output().unwrap().stdout)
        .unwrap()
        .trim()
        .to_string();
    let bin = dir.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    let wrapper = bin.join("ffmpeg");
    let frame = 1226 * 370 * 3;
    std::fs::write(&wrapper, format!("#!/bin/sh\n\"{real}\" \"$@\" | head -c {}\nexit 1\n", 5 * frame)).unwrap();
    std::fs::set_permissions(&wrapper, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = dir.path().join("drive.txt");
    std::fs::write(&out, "an earlier trajectory\n").unwrap();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let o = Command::new(env!("CARGO_BIN_EXE_deepavo"))
        .args([os("run"), video.as_os_str(), os("--backend"), os("cpu"), os("--quiet"), os("--out"), out.as_os_str()])
        .env("PATH", path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("drive.avi") && stderr.contains("ffmpeg failed"), "{stderr}");
    assert!(stderr.contains("the run stopped after 5 of 130 frames"), "{stderr}");
    // The earlier file is untouched; the five poses are in OUT.partial.
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier trajectory\n");
    let partial = std::fs::read_to_string(dir.path().join("drive.txt.partial")).unwrap();
    assert_eq!(partial.lines().count(), 5, "{partial}");
}
