//! `include/deepavo.h` is what cbindgen makes of `capi/src/lib.rs` today. Regenerate it with
//! `DEEPAVO_BLESS=1 cargo test --release -p deepavo-capi --test header`.

use std::path::Path;

#[test]
fn header_is_current() {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")).expect("capi/cbindgen.toml parses");
    let mut generated = Vec::new();
    cbindgen::Builder::new()
        .with_config(config)
        .with_src(crate_dir.join("src/lib.rs"))
        .generate()
        .expect("cbindgen generates the header")
        .write(&mut generated);
    let generated = String::from_utf8(generated).expect("the header is UTF-8");
    let header = crate_dir.join("../include/deepavo.h");
    if std::env::var_os("DEEPAVO_BLESS").is_some() {
        std::fs::write(&header, &generated).expect("write include/deepavo.h");
        return;
    }
    let committed = std::fs::read_to_string(&header).unwrap_or_default();
    assert!(
        committed == generated,
        "include/deepavo.h is not what capi/src/lib.rs generates; regenerate it with \
         DEEPAVO_BLESS=1 cargo test --release -p deepavo-capi --test header"
    );
}
