//! Property tests of every input parser on random and mutated bytes: none may panic, none
//! may allocate more than its input justifies (the largest single allocation is measured
//! by a counting allocator), and what they accept must be what the input says (a `.flo`
//! only at its exact size, poses only as whole 12-number lines). Thousands of cases in a few seconds. (calib.txt and
//! times.txt are written by the generator, never read by the engine: no parser to test.)

use std::path::Path;

use deepavo::flow::classical::ClassicalConfig;
use deepavo::flow::dis::DisConfig;
use deepavo::flow::FlowConfig;
use deepavo::io::flo::{decode_flo, encode_flo, FlowField};
use deepavo::io::kitti::parse_poses;
use deepavo::io::tum::parse_tum;
use deepavo::layers::{parse_size, MAX_FRAME_PIXELS, MAX_FRAME_SIDE};
use deepavo::model::pose::PoseWeights;
use proptest::prelude::*;

/// Records each thread's largest single allocation (no allocation of its own: a const
/// thread-local `Cell`).
struct LargestAllocation;

thread_local! {
    static LARGEST: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
}

// SAFETY: every call is passed on to the system allocator unchanged.
unsafe impl std::alloc::GlobalAlloc for LargestAllocation {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        note(layout.size());
        std::alloc::System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        note(layout.size());
        std::alloc::System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        std::alloc::System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        std::alloc::System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: LargestAllocation = LargestAllocation;

/// Runs `parse` and fails when one of its allocations exceeds what `input_len` bytes of
/// input justify: 16 bytes per input byte (a `.flo` pixel's 8 bytes become 9, a pose
/// line's 24 or more become 96 with a vector's doubling) plus 64 KiB of fixed tables.
fn within_input_budget<T>(input_len: usize, parse: impl FnOnce() -> T) -> Result<T, TestCaseError> {
    LARGEST.with(|c| c.set(0));
    let out = parse();
    let largest = LARGEST.with(|c| c.get());
    let budget = 16 * input_len + (64 << 10);
    prop_assert!(largest <= budget, "{} bytes of input made a {largest}-byte allocation", input_len);
    Ok(out)
}

/// A valid input and mutations of it: bytes overwritten, a cut, bytes appended.
fn mutated(valid: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let n = valid.len();
    (
        proptest::collection::vec((0..n.max(1), any::<u8>()), 0..8),
        prop_oneof![Just(None), (0..=n).prop_map(Some)],
        proptest::collection::vec(any::<u8>(), 0..16),
    )
        .prop_map(move |(edits, cut, tail)| {
            let mut b = valid.clone();
            for (i, v) in edits {
                if i < b.len() {
                    b[i] = v;
                }
            }
            if let Some(c) = cut {
                b.truncate(c);
            }
            b.extend(tail);
            b
        })
}

fn small_flo() -> Vec<u8> {
    let flow = deepavo::cpu::Tensor::from_vec(
        deepavo::layers::Shape3::new(2, 3, 5),
        (0..30).map(|i| i as f32 * 0.5 - 3.0).collect(),
    );
    encode_flo(&FlowField::from_tensor(flow))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn flo_never_panics_and_accepts_only_its_exact_size(bytes in prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..200),
        mutated(small_flo()),
    ]) {
        if let Ok(field) = within_input_budget(bytes.len(), || decode_flo(&bytes))? {
            prop_assert_eq!(bytes.len(), 12 + 8 * field.width() * field.height());
        }
    }

    #[test]
    fn poses_never_panic_and_accept_only_whole_lines(text in prop_oneof![
        ".{0,200}",
        "([0-9eE+. -]{0,40}\n){0,5}",
        mutated(b"1 0 0 0.5 0 1 0 -2 0 0 1 3e1\n0 0 1 1 0 1 0 2 -1 0 0 3\n".to_vec())
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
    ]) {
        if let Ok(poses) = within_input_budget(text.len(), || parse_poses(&text, Path::new("fuzz.txt")))? {
            let lines = text.trim_start_matches('\u{feff}').lines().filter(|l| !l.trim().is_empty()).count();
            prop_assert_eq!(poses.len(), lines);
        }
    }

    #[test]
    fn tum_never_panics_and_accepts_only_whole_lines_in_time_order(text in prop_oneof![
        ".{0,200}",
        "([0-9eE+.# -]{0,40}\n){0,5}",
        mutated(b"# t x y z qx qy qz qw\n0.0 1 2 3 0 0 0 1\n0.1 1 2 3.5 0 0.7071068 0 0.7071068\n".to_vec())
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
    ]) {
        if let Ok(poses) = within_input_budget(text.len(), || parse_tum(&text, Path::new("fuzz.tum")))? {
            let lines = text
                .trim_start_matches('\u{feff}')
                .lines()
                .filter(|l| !l.trim().is_empty() && !l.trim().starts_with('#'))
                .count();
            prop_assert_eq!(poses.len(), lines);
            prop_assert!(poses.windows(2).all(|w| w[0].0 < w[1].0));
        }
    }

    #[test]
    fn sizes_never_panic_and_accept_only_bounded_sides(text in prop_oneof![
        ".{0,30}",
        "[0-9]{0,25}x[0-9]{0,25}",
        (any::<u64>(), any::<u64>()).prop_map(|(a, b)| format!("{}x{}", a % 20000, b)),
        (1usize..=9000, 1usize..=9000).prop_map(|(a, b)| format!("{a}x{b}")),
        "[+-]?[0-9]{1,5}x[+-]?[0-9]{1,5}",
    ]) {
        if let Ok((a, b)) = within_input_budget(text.len(), || parse_size(&text))? {
            prop_assert!((1..=MAX_FRAME_SIDE).contains(&a) && (1..=MAX_FRAME_SIDE).contains(&b));
            prop_assert!(a * b <= MAX_FRAME_PIXELS);
            let (left, right) = text.split_once('x').unwrap();
            prop_assert!(left.bytes().chain(right.bytes()).all(|c| c.is_ascii_digit()), "accepted {}", text);
            prop_assert_eq!((left.parse::<usize>().unwrap(), right.parse::<usize>().unwrap()), (a, b));
        }
    }

    #[test]
    fn flow_specs_never_panic_and_accept_only_valid_settings(spec in prop_oneof![
        ".{0,60}",
        mutated(ClassicalConfig::odometry().to_spec().into_bytes())
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
        ("(lambda|theta|tau|warps|iterations|median_radius|min_size|max_levels|finest_level|search_radius|search_patch|search_min_level)",
            "-?[0-9]{0,12}(\\.[0-9]{0,3})?(e[0-9]{1,3})?|inf|NaN")
            .prop_map(|(k, v)| format!("{} {k}={v}", ClassicalConfig::odometry().to_spec())),
    ]) {
        if let Ok(config) = within_input_budget(spec.len(), || ClassicalConfig::from_spec(&spec))? {
            prop_assert!(config.validate().is_ok());
            prop_assert_eq!(ClassicalConfig::from_spec(&config.to_spec()).unwrap(), config);
        }
    }

    #[test]
    fn dis_specs_never_panic_and_accept_only_valid_settings(spec in prop_oneof![
        ".{0,60}",
        mutated(DisConfig::default().to_spec().into_bytes())
            .prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
        ("(patch_size|patch_stride|coarse_patch_stride|iterations|finest_level|min_size|max_levels|search_radius|fine_search_radius|fine_search_stride|search_patch|search_min_level|search_coarsest|median_radius|refine_iterations|coarse_refine_iterations|refine_sweeps|full_refine_iterations|propagation_levels|propagation_margin|lk_steps|lk_radius|lk_damping|lk_gamma|delta|gamma|alpha)",
            "-?[0-9]{0,12}(\\.[0-9]{0,3})?(e[0-9]{1,3})?|inf|NaN")
            .prop_map(|(k, v)| format!("{} {k}={v}", DisConfig::default().to_spec())),
    ]) {
        if let Ok(config) = within_input_budget(spec.len(), || FlowConfig::from_spec(&spec))? {
            prop_assert!(config.validate().is_ok());
            prop_assert_eq!(FlowConfig::from_spec(&config.to_spec()).unwrap(), config);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn weights_files_never_panic(bytes in mutated(
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pose_golden_cbam.safetensors")).unwrap()
    )) {
        let _ = within_input_budget(bytes.len(), || PoseWeights::from_bytes(&bytes, Path::new("fuzz.safetensors")))?;
    }

    #[test]
    fn frames_never_panic_and_decode_to_their_size(bytes in mutated(frame_png())) {
        let (_dir, path) = in_a_file("frame.png", &bytes);
        if let Ok(frame) = within_input_budget(bytes.len(), || deepavo::io::image::load_rgb8(&path))? {
            prop_assert_eq!(frame.data.len(), 3 * frame.width * frame.height);
            prop_assert!(frame.width <= deepavo::layers::MAX_FRAME_SIDE && frame.height <= deepavo::layers::MAX_FRAME_SIDE);
        }
    }

    #[test]
    fn kitti_flow_pngs_never_panic(bytes in mutated(kitti_png())) {
        let (_dir, path) = in_a_file("flow.png", &bytes);
        if let Ok(field) = within_input_budget(bytes.len(), || deepavo::io::kitti_flow::read_kitti_flow_png(&path))? {
            prop_assert_eq!(field.valid.len(), field.width() * field.height());
        }
    }
}

/// A little-endian CDR message: the encapsulation header, then fields aligned to their size.
struct CdrWriter(Vec<u8>);

impl CdrWriter {
    fn new() -> Self {
        CdrWriter(vec![0, 1, 0, 0])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.0.extend(s.as_bytes());
        self.0.push(0);
        self
    }
    fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.u32(b.len() as u32);
        self.0.extend(b);
        self
    }
    fn header(&mut self) -> &mut Self {
        self.u32(1_700_000_000).u32(5).string("camera")
    }
}

fn cdr_image(encoding: &str, channels: usize) -> Vec<u8> {
    let (w, h) = (5, 3);
    let mut m = CdrWriter::new();
    m.header().u32(h).u32(w).string(encoding);
    m.0.push(0);
    m.u32(w * channels as u32).bytes(&vec![7; (w * h) as usize * channels]);
    m.0
}

fn cdr_compressed(format: &str) -> Vec<u8> {
    let mut m = CdrWriter::new();
    m.header().string(format).bytes(&frame_png());
    m.0
}

fn cdr_camera_info() -> Vec<u8> {
    let mut m = CdrWriter::new();
    m.header().u32(64).u32(96).string("plumb_bob").u32(5);
    for d in [0.01, -0.002, 0.0, 0.0, 0.0] {
        m.f64(d);
    }
    for k in [80.0, 0.0, 48.0, 0.0, 80.0, 32.0, 0.0, 0.0, 1.0] {
        m.f64(k);
    }
    m.0
}

#[test]
fn the_bag_messages_parse_when_valid() {
    use deepavo::io::bag::{parse_camera_info, parse_compressed_image, parse_image};
    for (encoding, channels) in [("mono8", 1), ("mono16", 2), ("rgb8", 3), ("bgr8", 3), ("rgba8", 4), ("bgra8", 4)] {
        let (frame, time) = parse_image(&cdr_image(encoding, channels)).unwrap();
        assert_eq!((frame.width, frame.height, frame.data.len()), (5, 3, 45), "{encoding}");
        assert!((time - 1_700_000_000.000000005).abs() < 1e-6);
    }
    let err = parse_image(&cdr_image("yuv422", 2)).unwrap_err();
    assert!(err.contains("yuv422") && err.contains("mono8"), "{err}");
    let (frame, _) = parse_compressed_image(&cdr_compressed("png")).unwrap();
    assert_eq!((frame.width, frame.height), (9, 5));
    assert!(parse_compressed_image(&cdr_compressed("compressedDepth")).unwrap_err().contains("JPEG and PNG"));
    let camera = parse_camera_info("/cam/camera_info", &cdr_camera_info()).unwrap();
    assert_eq!((camera.width, camera.height, camera.k[0], camera.k[5], camera.d.len()), (96, 64, 80.0, 32.0, 5));
    let cut = cdr_camera_info()[..60].to_vec();
    assert!(parse_camera_info("/c", &cut).unwrap_err().contains("ends inside"));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1500, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn bag_images_never_panic_and_decode_to_their_size(bytes in prop_oneof![
        mutated(cdr_image("rgb8", 3)), mutated(cdr_image("mono16", 2)), mutated(cdr_image("bgra8", 4)),
        mutated(cdr_compressed("png")),
    ]) {
        use deepavo::io::bag::{parse_compressed_image, parse_image};
        for parse in [parse_image, parse_compressed_image] {
            if let Ok((frame, time)) = within_input_budget(bytes.len(), || parse(&bytes))? {
                prop_assert_eq!(frame.data.len(), 3 * frame.width * frame.height);
                prop_assert!(time.is_finite());
            }
        }
    }

    #[test]
    fn camera_infos_never_panic(bytes in mutated(cdr_camera_info())) {
        let _ = within_input_budget(bytes.len(), || deepavo::io::bag::parse_camera_info("/c", &bytes))?;
    }
}

/// `bytes` in a file `name` of a fresh folder (removed when the guard drops).
fn in_a_file(name: &str, bytes: &[u8]) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    (dir, path)
}

fn frame_png() -> Vec<u8> {
    let img = image::RgbImage::from_fn(9, 5, |x, y| image::Rgb([(x * 20) as u8, (y * 40) as u8, 7]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

fn kitti_png() -> Vec<u8> {
    let img = image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(7, 4, |x, y| {
        image::Rgb([32768 + 64 * x as u16, 32768 - 64 * y as u16, (x % 2) as u16])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

#[test]
fn a_header_that_claims_a_huge_size_allocates_nothing_for_it() {
    // Within the frame bounds: the size check against the byte count refuses it.
    let mut flo = b"PIEH".to_vec();
    flo.extend_from_slice(&4096i32.to_le_bytes());
    flo.extend_from_slice(&4096i32.to_le_bytes());
    flo.extend_from_slice(&[0u8; 64]);
    let result = within_input_budget(flo.len(), || decode_flo(&flo)).unwrap();
    assert!(result.unwrap_err().contains("needs 134217740 bytes"));
    // Beyond them: refused from the header alone.
    let mut flo = b"PIEH".to_vec();
    flo.extend_from_slice(&100_000i32.to_le_bytes());
    flo.extend_from_slice(&100_000i32.to_le_bytes());
    let result = within_input_budget(flo.len(), || decode_flo(&flo)).unwrap();
    assert!(result.unwrap_err().contains("invalid .flo size 100000x100000"));
}
