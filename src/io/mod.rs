//! File formats: Middlebury `.flo` flow, KITTI flow PNGs, KITTI pose files, frames
//! (PNG/JPEG), and the flow colour image.

pub mod bag;
pub mod flo;
pub mod flow_color;
pub mod image;
pub mod kitti;
pub mod kitti_flow;
pub mod mcap_out;
pub mod npy;
pub mod sequence;
pub mod tum;
pub mod video;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// Where a write to a user's output path lands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Destination {
    /// A regular file, or a new one: the path it resolves to through symbolic links.
    /// It is replaced whole (a temporary file renamed over it).
    File(PathBuf),
    /// A device, a pipe or an open file descriptor (`/dev/stdout`, `/dev/fd/N`,
    /// `/proc/self/fd/N`): written in place, as a shell redirection would, never replaced.
    Stream,
}

/// Classifies `path` for writing: symbolic links of its last component are followed (at
/// most 40, as Linux), except into a process's descriptor table, whose entries are streams
/// whatever they point at; a folder is an error naming `path`.
pub fn destination(path: &Path) -> Result<Destination> {
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        if is_descriptor(&p) {
            return Ok(Destination::Stream);
        }
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let link = std::fs::read_link(&p).map_err(|e| Error::io(path, e))?;
                p = match p.parent() {
                    Some(parent) if link.is_relative() => parent.join(link),
                    _ => link,
                };
            }
            Ok(m) if m.is_dir() => return Err(Error::file(path, "is a folder, not a file")),
            Ok(m) if m.is_file() => return Ok(Destination::File(p)),
            Ok(_) => return Ok(Destination::Stream),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Destination::File(p)),
            Err(e) => return Err(Error::io(path, e)),
        }
    }
    Err(Error::file(path, "too many levels of symbolic links"))
}

/// An entry of a process's descriptor table (`/proc/PID/fd/N`, which `/dev/stdout` and
/// `/dev/fd/N` lead to): its link names what the descriptor holds (`pipe:[…]` for a pipe),
/// not a path to replace.
fn is_descriptor(p: &Path) -> bool {
    let Some(folder) = p.parent().and_then(|f| std::fs::canonicalize(f).ok()) else { return false };
    let parts: Vec<_> = folder.components().map(|c| c.as_os_str().to_owned()).collect();
    parts.len() == 4 && parts[1] == "proc" && parts[3] == "fd"
}

/// Opens a `Destination::Stream` for writing, appending (for a descriptor that holds a
/// regular file, the end of what was written through it).
pub fn open_stream(path: &Path) -> Result<std::fs::File> {
    std::fs::OpenOptions::new().append(true).open(path).map_err(|e| Error::io(path, e))
}

/// Whether writing to `path` reaches this process's standard output (`--out /dev/stdout`,
/// or the file stdout is redirected to), so that the commands print their text to stderr.
pub fn is_stdout(path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::fd::AsFd;
        use std::os::unix::fs::MetadataExt;
        let stdout = std::io::stdout();
        let Ok(fd) = stdout.as_fd().try_clone_to_owned() else { return false };
        let (Ok(out), Ok(target)) = (std::fs::File::from(fd).metadata(), std::fs::metadata(path)) else {
            return false;
        };
        out.dev() == target.dev() && out.ino() == target.ino()
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        false
    }
}

/// What identifies a file for `refuse_collisions`: its device and inode when it exists,
/// else the absolute path it would be created at.
#[derive(Debug, Clone, PartialEq, Eq)]
enum FileId {
    Inode(u64, u64),
    Path(PathBuf),
}

fn file_id(path: &Path) -> Option<FileId> {
    #[cfg(unix)]
    if let Ok(m) = std::fs::metadata(path) {
        use std::os::unix::fs::MetadataExt;
        return Some(FileId::Inode(m.dev(), m.ino()));
    }
    #[cfg(not(unix))]
    if let Ok(p) = std::fs::canonicalize(path) {
        return Some(FileId::Path(p));
    }
    // Not there yet: where it would be created, through its folder's links.
    let name = path.file_name()?;
    let folder = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    Some(FileId::Path(std::fs::canonicalize(folder).ok()?.join(name)))
}

/// Refuses, before any work, an output that is the same file as another output or as an
/// input (the same device and inode, or the same path once links are resolved): the later
/// write would replace the earlier one, or the input it is about to read. Each entry is
/// (what it is, e.g. "--out", its path). Streams (devices, pipes, /dev/stdout) are not
/// files and are not compared.
pub fn refuse_collisions(outputs: &[(&str, &Path)], inputs: &[(&str, &Path)]) -> Result<()> {
    let mut seen: Vec<(&str, &Path, FileId)> = Vec::new();
    for &(what, path) in outputs {
        if let Destination::Stream = destination(path)? {
            continue;
        }
        let Some(id) = file_id(path) else { continue };
        if let Some((other, other_path, _)) = seen.iter().find(|(_, _, s)| *s == id) {
            return Err(Error::file(
                path,
                format!(
                    "{what} is the same file as {other} ({}): one would replace the other; give each its own path",
                    other_path.display()
                ),
            ));
        }
        seen.push((what, path, id));
    }
    for &(what, path) in inputs {
        let Some(id) = file_id(path) else { continue };
        if let Some((output, output_path, _)) = seen.iter().find(|(_, _, s)| *s == id) {
            return Err(Error::file(
                output_path,
                format!(
                    "{output} is {what} ({}), an input of this command: writing it would destroy it; pick another path",
                    path.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Checks, before `path` is opened, that it is a regular file (through links): a folder, a
/// fifo (whose open would wait for a writer for ever) or a device (`/dev/zero` never ends)
/// is refused with an error naming `path` and `what` was expected there.
pub fn require_regular_file(path: &Path, what: &str) -> Result<std::fs::Metadata> {
    if path.as_os_str().is_empty() {
        return Err(Error::Invalid(format!("an empty path where {what} was expected")));
    }
    let m = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if m.is_dir() {
        return Err(Error::file(path, format!("is a folder; expected {what}")));
    }
    if !m.is_file() {
        return Err(Error::file(
            path,
            format!("is not a regular file (a device, a fifo or a socket); expected {what}"),
        ));
    }
    Ok(m)
}

/// Reads a whole input file of at most `max_bytes` (`require_regular_file` first, so the
/// bound is the file's size, checked before anything is read).
pub fn read_input(path: &Path, what: &str, max_bytes: u64) -> Result<Vec<u8>> {
    let m = require_regular_file(path, what)?;
    if m.len() > max_bytes {
        return Err(Error::file(path, format!("is {} bytes; {what} is at most {max_bytes}", m.len())));
    }
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// `read_input` of a text file (UTF-8), naming the first invalid byte otherwise.
pub fn read_text_input(path: &Path, what: &str, max_bytes: u64) -> Result<String> {
    String::from_utf8(read_input(path, what, max_bytes)?).map_err(|e| {
        Error::file(
            path,
            format!("is not text (invalid UTF-8 at byte {}); expected {what}", e.utf8_error().valid_up_to()),
        )
    })
}

/// Creates a new file for writing: fails if anything exists at `path` (a file, a link, even
/// a dangling one), and never follows a symbolic link.
pub fn create_exclusive(path: &Path) -> std::io::Result<std::fs::File> {
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(libc::O_NOFOLLOW);
    }
    options.open(path)
}

/// How many names the file of `m` has (1 on systems without hard links).
pub fn hard_links(m: &std::fs::Metadata) -> u64 {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        m.nlink()
    }
    #[cfg(not(unix))]
    {
        let _ = m;
        1
    }
}

/// Writes `bytes` to the file at `path` so that a failure never leaves it truncated or
/// half-written, and never replaces what is not a regular file (`destination`):
/// - a regular file (or a new one) is written through a uniquely named temporary file in
///   the same folder, synced and renamed over it (keeping an existing file's permissions);
///   the temporary file is removed on every error path;
/// - a symbolic link is followed: its target is replaced that way and the link stays;
/// - a device, pipe or descriptor (/dev/stdout, /dev/full) is written in place, as a shell
///   redirection would; a folder is an error.
///
/// Errors name `path`, never the temporary name.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let target = match destination(path)? {
        Destination::Stream => {
            let mut f = open_stream(path)?;
            return f.write_all(bytes).and_then(|()| f.flush()).map_err(|e| Error::io(path, e));
        }
        Destination::File(target) => target,
    };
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
        let mut f = create_exclusive(&tmp)?;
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
