//! The generator's output is pinned: a tiny sequence (2 sequences of 40 frames at 128x40,
//! with ground-truth flow) must reproduce `tests/data/synth_golden.json` exactly: every pose
//! line, and a hash of every image's pixels, every flow file and the text files. The golden
//! belongs to one `GENERATOR_VERSION`; a change that moves the output bumps the version and
//! regenerates it with `DEEPAVO_BLESS=1 cargo test --release --test synth_golden`.

use std::collections::BTreeMap;
use std::path::Path;

use deepavo::synth::{generate, SynthConfig, GENERATOR_VERSION};

/// FNV-1a, 64 bits: enough to pin bytes, no dependency.
fn fnv1a(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Relative path -> content: pose and text files verbatim, images as a hash of their
/// decoded pixels (independent of the PNG encoder), flow files as a hash of their bytes.
fn fingerprint(dir: &Path) -> BTreeMap<String, String> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, String>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
                continue;
            }
            let name = path.strip_prefix(root).unwrap().to_string_lossy().replace('\\', "/");
            let value = match path.extension().and_then(|e| e.to_str()) {
                Some("png") => {
                    let img = deepavo::io::image::load_rgb8(&path).unwrap();
                    format!("{}x{} rgb {}", img.width, img.height, fnv1a(&img.data))
                }
                Some("txt") if name.starts_with("poses/") => std::fs::read_to_string(&path).unwrap(),
                _ => format!("bytes {}", fnv1a(&std::fs::read(&path).unwrap())),
            };
            out.insert(name, value);
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

#[test]
fn the_generator_reproduces_its_golden_output() {
    let config = SynthConfig {
        sequences: 2,
        frames: 40,
        seed: 20261215,
        width: 128,
        height: 40,
        gt_flow: true,
        ..Default::default()
    };
    let dir = tempfile::tempdir().unwrap();
    generate(&config, dir.path()).unwrap();
    let got = fingerprint(dir.path());
    let golden_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/synth_golden.json");
    if std::env::var_os("DEEPAVO_BLESS").is_some() {
        let doc = serde_json::json!({ "generator_version": GENERATOR_VERSION, "files": got });
        std::fs::write(&golden_path, serde_json::to_string_pretty(&doc).unwrap() + "\n").unwrap();
        return;
    }
    let golden: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&golden_path).unwrap()).unwrap();
    assert_eq!(
        golden["generator_version"], GENERATOR_VERSION,
        "tests/data/synth_golden.json belongs to another GENERATOR_VERSION; regenerate it with DEEPAVO_BLESS=1"
    );
    let want: BTreeMap<String, String> = serde_json::from_value(golden["files"].clone()).unwrap();
    assert_eq!(got.keys().collect::<Vec<_>>(), want.keys().collect::<Vec<_>>(), "the set of files moved");
    for (name, value) in &want {
        assert!(
            &got[name] == value,
            "{name} moved (generator version {GENERATOR_VERSION}):\n got {}\nwant {value}\n\
             if the change is intended, bump GENERATOR_VERSION and regenerate with DEEPAVO_BLESS=1",
            got[name]
        );
    }
}
