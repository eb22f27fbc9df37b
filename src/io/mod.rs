//! File formats: Middlebury `.flo` flow, KITTI flow PNGs, KITTI pose files, frames
//! (PNG/JPEG), and the flow colour image.

pub mod flo;
pub mod flow_color;
pub mod image;
pub mod kitti;
pub mod kitti_flow;
pub mod npy;
pub mod sequence;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// Writes `bytes` to the file at `path` so that a failure never leaves it truncated or
/// half-written, and never replaces what is not a regular file:
/// - a regular file (or a new one) is written through a uniquely named temporary file in
///   the same folder, synced and renamed over it (keeping an existing file's permissions);
///   the temporary file is removed on every error path;
/// - a symbolic link is followed: its target is replaced that way and the link stays;
/// - anything else that exists (a device such as /dev/stdout or /dev/full, a pipe) is
///   written in place, as a shell redirection would; a folder is an error.
///
/// Errors name `path`, never the temporary name.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let target = resolve_links(path)?;
    match std::fs::metadata(&target) {
        Ok(m) if m.is_dir() => return Err(Error::file(path, "is a folder, not a file")),
        Ok(m) if !m.is_file() => {
            // A device or pipe: write through it.
            let mut f = std::fs::OpenOptions::new().write(true).open(&target).map_err(|e| Error::io(path, e))?;
            return f.write_all(bytes).and_then(|()| f.flush()).map_err(|e| Error::io(path, e));
        }
        _ => {}
    }
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = target.file_name().ok_or_else(|| Error::file(path, "has no file name"))?;
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let tmp = dir.join(format!(
        ".{}.{}-{}.tmp",
        name.to_string_lossy(),
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        f.write_all(bytes)?;
        if let Ok(old) = std::fs::metadata(&target) {
            f.set_permissions(old.permissions())?;
        }
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, &target)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// `path` with every symbolic link of its last component followed (at most 40, as Linux).
fn resolve_links(path: &Path) -> Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let link = std::fs::read_link(&p).map_err(|e| Error::io(path, e))?;
                p = match p.parent() {
                    Some(parent) if link.is_relative() => parent.join(link),
                    _ => link,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(Error::file(path, "too many levels of symbolic links"))
}
