//! `io::write_atomically`, which every output file goes through (`flow --out`, `--png`,
//! `--plot`, weights, poses, exports): links are written through, devices in place, a
//! failure leaves neither a truncated target nor a temporary file, errors name the user's path.

use std::os::unix::fs::{symlink, FileTypeExt, PermissionsExt};

use deepavo::io::{destination, write_atomically, Destination};

fn leftovers(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

#[test]
fn a_regular_file_is_replaced_whole_and_keeps_its_permissions() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.txt");
    write_atomically(&path, b"first version, longer").unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o640)).unwrap();
    write_atomically(&path, b"second").unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), b"second");
    assert_eq!(std::fs::metadata(&path).unwrap().permissions().mode() & 0o777, 0o640);
    assert!(leftovers(dir.path()).is_empty());
}

#[test]
fn a_symbolic_link_is_written_through_and_stays_a_link() {
    let dir = tempfile::tempdir().unwrap();
    let real = dir.path().join("real.flo");
    std::fs::write(&real, b"old").unwrap();
    let link = dir.path().join("link.flo");
    symlink("real.flo", &link).unwrap();
    let chain = dir.path().join("chain.flo");
    symlink(&link, &chain).unwrap();
    write_atomically(&chain, b"new contents").unwrap();
    assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert!(std::fs::symlink_metadata(&chain).unwrap().file_type().is_symlink());
    assert_eq!(std::fs::read(&real).unwrap(), b"new contents");
    // A dangling link creates its target.
    let dangling = dir.path().join("dangling.png");
    symlink("made.png", &dangling).unwrap();
    write_atomically(&dangling, b"png").unwrap();
    assert_eq!(std::fs::read(dir.path().join("made.png")).unwrap(), b"png");
    assert!(leftovers(dir.path()).is_empty());
}

#[test]
fn a_device_is_written_in_place_and_never_replaced() {
    write_atomically(std::path::Path::new("/dev/null"), b"discarded").unwrap();
    assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    if std::path::Path::new("/dev/full").exists() {
        let err = write_atomically(std::path::Path::new("/dev/full"), &[0u8; 4096]).unwrap_err().to_string();
        assert!(err.contains("/dev/full") && !err.contains(".tmp"), "{err}");
        assert!(std::fs::metadata("/dev/full").unwrap().file_type().is_char_device(), "/dev/full was replaced");
    }
}

#[test]
fn a_failure_names_the_users_path_and_leaves_nothing_behind() {
    let dir = tempfile::tempdir().unwrap();
    // A folder where the file should go.
    let folder = dir.path().join("plot.png");
    std::fs::create_dir(&folder).unwrap();
    let err = write_atomically(&folder, b"x").unwrap_err().to_string();
    assert!(err.contains("plot.png") && err.contains("folder"), "{err}");
    // A missing parent folder.
    let missing = dir.path().join("no/such/dir/out.flo");
    let err = write_atomically(&missing, b"x").unwrap_err().to_string();
    assert!(err.contains("no/such/dir/out.flo") && !err.contains(".out.flo."), "{err}");
    assert!(leftovers(dir.path()).is_empty());
}

#[test]
fn destinations_are_classified_through_links_and_descriptors() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a.flo");
    assert_eq!(destination(&file).unwrap(), Destination::File(file.clone()));
    std::fs::write(&file, b"x").unwrap();
    let link = dir.path().join("l.flo");
    symlink("a.flo", &link).unwrap();
    assert_eq!(destination(&link).unwrap(), Destination::File(dir.path().join("a.flo")));
    assert_eq!(destination(std::path::Path::new("/dev/null")).unwrap(), Destination::Stream);
    // A descriptor is a stream whatever it holds: here a regular file, which a rename
    // would have replaced behind the descriptor's back.
    let held = std::fs::File::open(&file).unwrap();
    use std::os::fd::AsRawFd;
    let fd_path = std::path::PathBuf::from(format!("/proc/self/fd/{}", held.as_raw_fd()));
    if fd_path.exists() {
        assert_eq!(destination(&fd_path).unwrap(), Destination::Stream);
        assert_eq!(destination(std::path::Path::new("/dev/stdout")).unwrap(), Destination::Stream);
    }
    let err = destination(dir.path()).unwrap_err().to_string();
    assert!(err.contains("folder"), "{err}");
}
