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

/// The frames of one folder in frame order: names compared by their number where they are
/// numbers (`2.png` before `10.png`), else as text. Two files for one frame (`1.png` and
/// `1.jpg`) are an error naming both.
fn list_frames(image_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut frames: Vec<PathBuf> = std::fs::read_dir(image_dir)
        .map_err(|e| Error::io(image_dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_frame(p))
        .collect();
    let key = |p: &PathBuf| {
        let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("").to_string();
        (stem.parse::<u64>().ok(), stem)
    };
    frames.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        match (ka.0, kb.0) {
            (Some(x), Some(y)) => x.cmp(&y).then_with(|| ka.1.cmp(&kb.1)),
            (Some(_), None) => std::cmp::Ordering::Less,
            (None, Some(_)) => std::cmp::Ordering::Greater,
            (None, None) => ka.1.cmp(&kb.1),
        }
        .then_with(|| a.cmp(b))
    });
    for pair in frames.windows(2) {
        let (ka, kb) = (key(&pair[0]), key(&pair[1]));
        if ka == kb || (ka.0.is_some() && ka.0 == kb.0) {
            return Err(Error::file(
                image_dir,
                format!(
                    "two files for one frame: {} and {} (keep one)",
                    pair[0].file_name().unwrap_or_default().to_string_lossy(),
                    pair[1].file_name().unwrap_or_default().to_string_lossy()
                ),
            ));
        }
    }
    Ok(frames)
}
