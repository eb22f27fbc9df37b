//! The C ABI (`capi/`, `include/deepavo.h`) from C: `examples/c/odometry.c` and the README's
//! "Use from C/C++" example are compiled with the system `cc` against the header and
//! `libdeepavo.so`, and run. The library comes from a nested `cargo build --tests` over the
//! same packages as the test command (`.ci/test`), so it is never stale; with the test
//! targets selected its features resolve as the test build's do, so under that command the
//! nested build only links the library.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Builds `deepavo-capi` and returns the folder holding `libdeepavo.so`.
fn library_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // A plain `cargo build -p deepavo-capi` would resolve features without the
        // workspace's dev-dependencies and rebuild most crates a second time.
        let mut cargo = Command::new(env!("CARGO"));
        cargo
            .args(["build", "--workspace", "--exclude", "deepavo-python", "--lib", "--bins", "--tests"])
            .current_dir(root());
        if !cfg!(debug_assertions) {
            cargo.arg("--release");
        }
        let status = cargo.status().expect("run cargo build --workspace --tests");
        assert!(status.success(), "building the workspace (deepavo-capi) failed");
        // This test runs from target/<profile>/deps/.
        let exe = std::env::current_exe().expect("test executable path");
        let dir = exe.parent().and_then(Path::parent).expect("target/<profile>").to_path_buf();
        assert!(dir.join("libdeepavo.so").is_file(), "no libdeepavo.so in {}", dir.display());
        dir
    })
}

/// Installs the library with `capi/install.sh` into `target/<profile>/capi-install` and
/// returns that prefix: the tests build against the installed layout (SONAME links,
/// pkg-config file), as a user does.
fn installed_prefix() -> &'static Path {
    static PREFIX: OnceLock<PathBuf> = OnceLock::new();
    PREFIX.get_or_init(|| {
        let lib = library_dir();
        let prefix = lib.join("capi-install");
        let out = Command::new(root().join("capi/install.sh"))
            .arg(&prefix)
            .env("DEEPAVO_LIB_DIR", lib)
            .output()
            .expect("run capi/install.sh");
        assert!(out.status.success(), "capi/install.sh failed:\n{}", String::from_utf8_lossy(&out.stderr));
        prefix
    })
}

/// `pkg-config ARGS deepavo` against the installed prefix, split into arguments.
fn pkg_config(args: &[&str]) -> Vec<String> {
    let prefix = installed_prefix();
    let out = Command::new("pkg-config")
        .args(args)
        .arg("deepavo")
        .env("PKG_CONFIG_PATH", prefix.join("lib/pkgconfig"))
        .output()
        .expect("run pkg-config (Debian package pkg-config)");
    assert!(out.status.success(), "pkg-config {args:?} deepavo failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).unwrap().split_whitespace().map(str::to_string).collect()
}

/// Compiles one C file against the installed header and shared library, found by
/// pkg-config.
fn compile_c(source: &Path, exe: &Path) {
    let libdir = installed_prefix().join("lib");
    let out = Command::new("cc")
        .args(["-std=c99", "-O1", "-Wall", "-Wextra", "-Werror"])
        .args(pkg_config(&["--cflags"]))
        .arg(source)
        .args(pkg_config(&["--libs"]))
        .arg(format!("-Wl,-rpath,{}", libdir.display()))
        .arg("-o")
        .arg(exe)
        .output()
        .expect("run the system cc");
    assert!(out.status.success(), "cc {} failed:\n{}", source.display(), String::from_utf8_lossy(&out.stderr));
}

fn parse_poses(text: &str) -> Vec<[f64; 12]> {
    deepavo::io::kitti::parse_poses(text, Path::new("poses")).expect("KITTI pose lines").iter().map(|p| p.0).collect()
}

#[test]
fn the_c_example_gives_deepavo_runs_poses_and_reports_bad_calls() {
    let dir = tempfile::tempdir().unwrap();
    let bin = env!("CARGO_BIN_EXE_deepavo");
    let synth = Command::new(bin)
        .args(["synth", "--frames", "20", "--width", "320", "--height", "96", "--seed", "7", "--out"])
        .arg(dir.path().join("synth"))
        .output()
        .unwrap();
    assert!(synth.status.success(), "{}", String::from_utf8_lossy(&synth.stderr));
    let seq = dir.path().join("synth/sequences/00");
    let run_out = dir.path().join("run.txt");
    // No --weights, from a folder without weights/: the built-in shipped model.
    let run = Command::new(bin)
        .current_dir(dir.path())
        .arg("run")
        .arg(&seq)
        .args(["--backend", "cpu", "--quiet", "--out"])
        .arg(&run_out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let expected = parse_poses(&std::fs::read_to_string(&run_out).unwrap());
    assert_eq!(expected.len(), 20);

    // The same frames as binary PPM, with every row padded to exercise the stride.
    let mut frames = Vec::new();
    for k in 0..20 {
        let img = deepavo::io::image::load_rgb8(&seq.join(format!("image_2/{k:06}.png"))).unwrap();
        let mut ppm = format!("P6\n# frame {k}\n{} {}\n255\n", img.width, img.height).into_bytes();
        ppm.extend_from_slice(&img.data);
        let path = dir.path().join(format!("{k:06}.ppm"));
        std::fs::write(&path, ppm).unwrap();
        frames.push(path);
    }
    let exe = dir.path().join("odometry");
    compile_c(&root().join("examples/c/odometry.c"), &exe);
    let out = Command::new(&exe)
        .current_dir(dir.path())
        .args(["--backend", "cpu", "--pad", "5"])
        .args(&frames)
        .output()
        .unwrap();
    assert!(out.status.success(), "odometry failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let got = parse_poses(&String::from_utf8(out.stdout).unwrap());
    assert_eq!(got.len(), expected.len());
    for (k, (g, e)) in got.iter().zip(&expected).enumerate() {
        for i in 0..12 {
            assert!((g[i] - e[i]).abs() <= 1e-6, "frame {k} element {i}: C {} vs deepavo run {}", g[i], e[i]);
        }
    }
    // The last frame moved: the comparison is not between two identities.
    assert!(expected[19][11].abs() > 0.5, "the synthetic camera moved {} m", expected[19][11]);

    let checks = Command::new(&exe).arg("--check-errors").output().unwrap();
    let report = String::from_utf8_lossy(&checks.stdout);
    assert!(checks.status.success(), "{report}\n{}", String::from_utf8_lossy(&checks.stderr));
    for needle in ["argument 'out' is null", "no/such/weights.safetensors", "argument 'pixels' is null", "row stride"] {
        assert!(report.contains(needle), "no '{needle}' in:\n{report}");
    }
}

/// The first ```c block under `heading` in README.md.
fn readme_block(heading: &str, lang: &str) -> String {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let section = readme.split(heading).nth(1).unwrap_or_else(|| panic!("README has no '{heading}'"));
    let fence = format!("```{lang}\n");
    let start = section.find(&fence).unwrap_or_else(|| panic!("no ```{lang} block under '{heading}'")) + fence.len();
    section[start..][..section[start..].find("```").expect("closing fence")].to_string()
}

#[test]
fn the_readme_c_example_compiles_and_runs() {
    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("readme.c");
    std::fs::write(&source, readme_block("## Use from C/C++", "c")).unwrap();
    let exe = dir.path().join("readme");
    compile_c(&source, &exe);
    let out = Command::new(&exe).current_dir(dir.path()).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("pose"), "unexpected output:\n{stdout}");
    // A library prints nothing of its own: why `auto` took the CPU backend is in describe.
    assert!(out.stderr.is_empty(), "the library wrote to stderr:\n{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn the_installed_library_has_an_soname_a_version_and_links_statically() {
    let prefix = installed_prefix();
    let version = env!("CARGO_PKG_VERSION");
    let major = env!("CARGO_PKG_VERSION_MAJOR");
    let lib = prefix.join("lib");
    let real = lib.join(format!("libdeepavo.so.{version}"));
    assert!(real.is_file(), "{} not installed", real.display());
    assert_eq!(
        std::fs::read_link(lib.join(format!("libdeepavo.so.{major}"))).unwrap(),
        Path::new(&format!("libdeepavo.so.{version}"))
    );
    assert_eq!(std::fs::read_link(lib.join("libdeepavo.so")).unwrap(), Path::new(&format!("libdeepavo.so.{major}")));
    let dynamic = Command::new("readelf").arg("-d").arg(&real).output().expect("run readelf (binutils)");
    let dynamic = String::from_utf8_lossy(&dynamic.stdout);
    assert!(dynamic.contains(&format!("Library soname: [libdeepavo.so.{major}]")), "{dynamic}");
    assert_eq!(pkg_config(&["--modversion"]), [version]);

    // deepavo_version(), from a program linked statically (Libs.private from pkg-config).
    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("version.c");
    std::fs::write(
        &source,
        "#include <stdio.h>\n#include \"deepavo.h\"\nint main(void) { printf(\"%s\\n\", deepavo_version()); return 0; }\n",
    )
    .unwrap();
    let exe = dir.path().join("version");
    let mut cc = Command::new("cc");
    cc.args(["-std=c99", "-Wall", "-Werror"])
        .args(pkg_config(&["--cflags"]))
        .arg(&source)
        .arg(lib.join("libdeepavo.a"));
    let libs: Vec<String> =
        pkg_config(&["--static", "--libs"]).into_iter().filter(|a| !a.starts_with("-L") && a != "-ldeepavo").collect();
    let out = cc.args(libs).arg("-o").arg(&exe).output().expect("run the system cc");
    assert!(out.status.success(), "static link failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let run = Command::new(&exe).output().unwrap();
    assert!(run.status.success());
    assert_eq!(String::from_utf8(run.stdout).unwrap().trim(), version);
    let needed = Command::new("readelf").arg("-d").arg(&exe).output().unwrap();
    assert!(!String::from_utf8_lossy(&needed.stdout).contains("libdeepavo"), "the static program needs libdeepavo.so");
}

/// Two threads pushing into one odometer at once: every overlapping call is refused with
/// DEEPAVO_STATUS_BUSY (it used to corrupt the heap), the others succeed, and the frame
/// count is the number of pushes that succeeded.
#[test]
fn overlapping_calls_on_one_odometer_are_refused_as_busy() {
    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("busy.c");
    std::fs::write(
        &source,
        r#"
#include <pthread.h>
#include <stdio.h>
#include "deepavo.h"

static DeepavoOdometer *odo;
static unsigned char grey[96][320];
static int counts[2][9];

static void *pusher(void *arg) {
    int id = *(int *)arg;
    for (int i = 0; i < 40; i++) {
        DeepavoStatus s = deepavo_odometer_push(odo, &grey[0][0], 320, 96, 320, DEEPAVO_PIXELS_GREY8, NULL);
        counts[id][s < 9 ? s : 8]++;
    }
    return NULL;
}

int main(void) {
    if (deepavo_odometer_create(NULL, DEEPAVO_BACKEND_CPU, DEEPAVO_FLOW_MODEL, &odo) != DEEPAVO_STATUS_OK) return 1;
    for (int y = 0; y < 96; y++)
        for (int x = 0; x < 320; x++) grey[y][x] = (unsigned char)((x * 7) ^ (y * 13));
    pthread_t t[2];
    int ids[2] = {0, 1};
    for (int i = 0; i < 2; i++) pthread_create(&t[i], NULL, pusher, &ids[i]);
    for (int i = 0; i < 2; i++) pthread_join(t[i], NULL);
    size_t frames = 0;
    deepavo_odometer_frames(odo, &frames);
    int ok = counts[0][DEEPAVO_STATUS_OK] + counts[1][DEEPAVO_STATUS_OK];
    int busy = counts[0][DEEPAVO_STATUS_BUSY] + counts[1][DEEPAVO_STATUS_BUSY];
    printf("ok %d busy %d frames %zu\n", ok, busy, frames);
    return deepavo_odometer_destroy(odo) == DEEPAVO_STATUS_OK ? 0 : 1;
}
"#,
    )
    .unwrap();
    let exe = dir.path().join("busy");
    let libdir = installed_prefix().join("lib");
    let out = Command::new("cc")
        .args(["-std=c99", "-O1", "-Wall", "-Werror", "-pthread"])
        .args(pkg_config(&["--cflags"]))
        .arg(&source)
        .args(pkg_config(&["--libs"]))
        .arg(format!("-Wl,-rpath,{}", libdir.display()))
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let run = Command::new(&exe).output().unwrap();
    let text = String::from_utf8_lossy(&run.stdout).to_string();
    assert!(run.status.success(), "{text}\n{}", String::from_utf8_lossy(&run.stderr));
    let n: Vec<usize> = text.split_whitespace().filter_map(|w| w.parse().ok()).collect();
    let (ok, busy, frames) = (n[0], n[1], n[2]);
    assert_eq!(ok + busy, 80, "every call is OK or BUSY: {text}");
    assert_eq!(frames, ok, "{text}");
    assert!(busy > 0, "two threads pushing 40 frames each never overlapped? {text}");
    assert!(run.stderr.is_empty(), "the library wrote to stderr: {}", String::from_utf8_lossy(&run.stderr));
}

/// Timed frames: deepavo_odometer_tum_line writes the last pose with its time; a time that
/// does not increase, or a buffer too short, is refused and changes nothing.
#[test]
fn timed_frames_give_tum_lines() {
    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("tum.c");
    std::fs::write(
        &source,
        r#"
#include <stdio.h>
#include <string.h>
#include "deepavo.h"

int main(void) {
    DeepavoOdometer *odo = NULL;
    if (deepavo_odometer_create(NULL, DEEPAVO_BACKEND_CPU, DEEPAVO_FLOW_MODEL, &odo) != DEEPAVO_STATUS_OK) return 1;
    static unsigned char grey[96][320];
    char line[256];
    if (deepavo_odometer_tum_line(odo, line, sizeof line) != DEEPAVO_STATUS_INVALID_ARGUMENT) return 2;
    for (int t = 0; t < 3; t++) {
        for (int y = 0; y < 96; y++)
            for (int x = 0; x < 320; x++) grey[y][x] = (unsigned char)(((x + 2 * t) * 7) ^ (y * 13));
        if (deepavo_odometer_push_timed(odo, &grey[0][0], 320, 96, 320, DEEPAVO_PIXELS_GREY8, 5.0 + 0.1 * t, NULL)
            != DEEPAVO_STATUS_OK) return 3;
    }
    if (deepavo_odometer_push_timed(odo, &grey[0][0], 320, 96, 320, DEEPAVO_PIXELS_GREY8, 5.0, NULL)
        != DEEPAVO_STATUS_INVALID_ARGUMENT) return 4;
    printf("%s\n", deepavo_last_error());
    size_t frames = 0;
    deepavo_odometer_frames(odo, &frames);
    if (frames != 3) return 5;
    char tiny[8];
    if (deepavo_odometer_tum_line(odo, tiny, sizeof tiny) != DEEPAVO_STATUS_INVALID_ARGUMENT) return 6;
    if (deepavo_odometer_tum_line(odo, line, sizeof line) != DEEPAVO_STATUS_OK) return 7;
    printf("%s\n", line);
    return deepavo_odometer_destroy(odo);
}
"#,
    )
    .unwrap();
    let exe = dir.path().join("tum");
    compile_c(&source, &exe);
    let run = Command::new(&exe).output().unwrap();
    let text = String::from_utf8_lossy(&run.stdout).to_string();
    assert!(run.status.success(), "exit {:?}: {text}", run.status.code());
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].contains("does not follow"), "{text}");
    let poses = deepavo::io::tum::parse_tum(lines[1], Path::new("c")).unwrap();
    assert!((poses[0].0 - 5.2).abs() < 1e-9, "{text}");
}
