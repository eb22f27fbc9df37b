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
