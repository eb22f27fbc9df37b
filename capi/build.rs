//! Gives libdeepavo.so an SONAME (libdeepavo.so.MAJOR, with MAJOR 0 while the version is
//! 0.x), so programs linked against it record the ABI they were built for.
//! `capi/install.sh` installs the file under that name with the usual symbolic links.

fn main() {
    let os = std::env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    if os == "linux" || os == "freebsd" {
        let major = std::env::var("CARGO_PKG_VERSION_MAJOR").expect("cargo sets CARGO_PKG_VERSION_MAJOR");
        println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libdeepavo.so.{major}");
    }
}
