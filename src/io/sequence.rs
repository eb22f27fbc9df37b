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
    let image_dir =
        ["image_2", "image_0"].iter().map(|d| dir.join(d)).find(|d| d.is_dir()).unwrap_or(dir.to_path_buf());
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&image_dir)
        .map_err(|e| Error::io(&image_dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_frame(p))
        .collect();
    if frames.is_empty() {
        return Err(Error::file(
            &image_dir,
            "no frames (PNG or JPEG) found; expected a KITTI sequence folder with image_2/ or image_0/",
        ));
    }
    frames.sort();
    let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or("seq").to_string();
    let ground_truth = dir
        .parent()
        .and_then(|p| p.parent())
        .map(|root| root.join("poses").join(format!("{name}.txt")))
        .filter(|p| p.is_file());
    Ok(Sequence { dir: dir.to_path_buf(), image_dir, frames, name, ground_truth })
}
