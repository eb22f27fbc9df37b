//! KITTI-layout sequences: `sequences/XX/image_2` (colour) or else `image_0` (grey),
//! frames named in order, ground truth at `poses/XX.txt` beside `sequences/` if present.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

#[derive(Debug, Clone)]
pub struct Sequence {
    /// The sequence folder (`.../sequences/XX`).
    pub dir: PathBuf,
    /// The image folder used (`image_2` or `image_0`).
    pub image_dir: PathBuf,
    /// Frame files in order.
    pub frames: Vec<PathBuf>,
    /// `XX`, from the folder name.
    pub name: String,
    /// `poses/XX.txt` beside `sequences/`, if it exists.
    pub ground_truth: Option<PathBuf>,
}

impl Sequence {
    /// The frames' camera from the folder's `calib.txt` (KITTI's: P2 for image_2/, P0 for
    /// image_0/), if it has one.
    pub fn calibration(&self) -> Result<Option<crate::camera::Calibration>> {
        let calib = self.dir.join("calib.txt");
        let matrix = match self.image_dir.file_name().and_then(|n| n.to_str()) {
            Some("image_2") => "P2",
            Some("image_0") => "P0",
            _ => return Ok(None),
        };
        if !calib.is_file() {
            return Ok(None);
        }
        crate::camera::Calibration::from_kitti_calib(&calib, matrix).map(Some)
    }
}

fn is_frame(p: &Path) -> bool {
    matches!(
        p.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref(),
        Some("png") | Some("jpg") | Some("jpeg")
    )
}

/// Opens a sequence folder, or an image folder directly.
pub fn open_sequence(dir: &Path) -> Result<Sequence> {
    if !dir.is_dir() {
        return Err(Error::file(dir, "sequence folder not found"));
    }
    // image_2 (colour), else image_0 (grey), else the folder itself: the first with frames.
    let candidates: Vec<PathBuf> =
        ["image_2", "image_0"].iter().map(|d| dir.join(d)).filter(|d| d.is_dir()).chain([dir.to_path_buf()]).collect();
    let mut chosen = None;
    for image_dir in candidates {
        let frames = list_frames(&image_dir)?;
        if !frames.is_empty() {
            chosen = Some((image_dir, frames));
            break;
        }
    }
    let Some((image_dir, frames)) = chosen else {
        return Err(Error::file(
            dir,
            "no frames (PNG or JPEG) found in image_2/, image_0/ or the folder itself; expected a KITTI sequence folder",
        ));
    };
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("seq").to_string();
    let ground_truth = dir
        .parent()
        .and_then(|p| p.parent())
        .map(|root| root.join("poses").join(format!("{name}.txt")))
        .filter(|p| p.is_file());
    Ok(Sequence { dir: dir.to_path_buf(), image_dir, frames, name, ground_truth })
}

/// The frames of one folder in frame order. Every entry named like an image (`.png`,
/// `.jpg`, `.jpeg`) must be a frame: a readable regular file (a folder, a device, a fifo or
/// a dangling link of that name is an error naming it), named by its frame number after
/// one prefix shared by all (`000042.png`, `frame_42.png`), the numbers consecutive (a gap
/// would pair the wrong frames and score them against the wrong poses). Hidden files
/// (`._000001.png` from macOS) are refused. Two files for one frame (`1.png` and `1.jpg`)
/// are an error naming both.
fn list_frames(image_dir: &Path) -> Result<Vec<PathBuf>> {
    let entry_error = |name: &str, what: String| Error::file(image_dir.join(name), what);
    let mut frames: Vec<(u64, String, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(image_dir).map_err(|e| Error::io(image_dir, e))? {
        let path = entry.map_err(|e| Error::io(image_dir, e))?.path();
        if !is_frame(&path) {
            continue;
        }
        let name = path.file_name().unwrap_or_default().to_string_lossy().into_owned();
        match std::fs::metadata(&path) {
            Err(e) => return Err(entry_error(&name, format!("cannot be read as a frame: {e}"))),
            Ok(m) if m.is_dir() => return Err(entry_error(&name, "is a folder, not a frame".into())),
            Ok(m) if !m.is_file() => {
                return Err(entry_error(&name, "is not a regular file (a device or a fifo), not a frame".into()))
            }
            Ok(_) => {}
        }
        if name.starts_with('.') {
            return Err(entry_error(
                &name,
                "is a hidden file (such as macOS's ._ files), not a frame: remove it".into(),
            ));
        }
        let stem = path.file_stem().unwrap_or_default().to_string_lossy().into_owned();
        let digits = stem.len() - stem.bytes().rev().take_while(u8::is_ascii_digit).count();
        let number = stem[digits..].parse::<u64>().map_err(|_| {
            entry_error(
                &name,
                "has no frame number at the end of its name (frames are named 000000.png, 000001.png, ...)".into(),
            )
        })?;
        frames.push((number, stem[..digits].to_string(), path));
    }
    frames.sort_by(|a, b| a.0.cmp(&b.0).then_with(|| a.2.cmp(&b.2)));
    let file = |p: &PathBuf| p.file_name().unwrap_or_default().to_string_lossy().into_owned();
    for pair in frames.windows(2) {
        let ((na, pa, a), (nb, pb, b)) = (&pair[0], &pair[1]);
        if pa != pb {
            return Err(Error::file(
                image_dir,
                format!(
                    "{} and {} are named differently: one sequence's frames share one name pattern",
                    file(a),
                    file(b)
                ),
            ));
        }
        if na == nb {
            return Err(Error::file(
                image_dir,
                format!("two files for one frame: {} and {} (keep one)", file(a), file(b)),
            ));
        }
        if nb - na > 1 {
            let missing =
                if nb - na == 2 { format!("frame {} is", na + 1) } else { format!("frames {}-{} are", na + 1, nb - 1) };
            return Err(Error::file(
                image_dir,
                format!(
                    "{missing} missing between {} and {}: frames must be consecutive, or the steps would pair the wrong frames",
                    file(a),
                    file(b)
                ),
            ));
        }
    }
    Ok(frames.into_iter().map(|(_, _, p)| p).collect())
}

/// Reads every frame's header (not its pixels): each must be an image the decoder knows,
/// within the frame bounds (`image::check_frame_size`), and all of one size, so a bad
/// frame is an error naming it before any work rather than after the frames before it.
pub fn check_frame_headers(frames: &[PathBuf]) -> Result<()> {
    let mut size = None;
    for path in frames {
        let dims = crate::io::image::header_size(path)?;
        match size {
            None => size = Some(dims),
            Some(first) if first != dims => {
                return Err(Error::file(
                    path,
                    format!("is {}x{}, the first frame is {}x{}", dims.0, dims.1, first.0, first.1),
                ))
            }
            Some(_) => {}
        }
    }
    Ok(())
}
