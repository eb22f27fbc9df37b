//! KITTI odometry pose files: one pose per line, 12 numbers, the row-major 3x4 matrix
//! [R | t] of the left camera of frame i in the frame of camera 0.

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};

/// A rigid pose as the row-major 3x4 matrix [R | t], f64.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose(pub [f64; 12]);

impl Pose {
    pub const IDENTITY: Pose = Pose([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]);

    /// Element (row, col) of the 3x4 matrix.
    pub fn at(&self, row: usize, col: usize) -> f64 {
        self.0[row * 4 + col]
    }
    /// The translation column t.
    pub fn translation(&self) -> [f64; 3] {
        [self.0[3], self.0[7], self.0[11]]
    }
    /// The 4x4 homogeneous matrix, row-major.
    pub fn to_4x4(&self) -> [[f64; 4]; 4] {
        let m = &self.0;
        [[m[0], m[1], m[2], m[3]], [m[4], m[5], m[6], m[7]], [m[8], m[9], m[10], m[11]], [0.0, 0.0, 0.0, 1.0]]
    }
    pub fn from_4x4(m: &[[f64; 4]; 4]) -> Pose {
        Pose([
            m[0][0], m[0][1], m[0][2], m[0][3], m[1][0], m[1][1], m[1][2], m[1][3], m[2][0], m[2][1], m[2][2], m[2][3],
        ])
    }
}

/// Parses KITTI pose text; errors name `source` (a file name) and the 1-based line.
pub fn parse_poses(text: &str, source: &Path) -> Result<Vec<Pose>> {
    // Some editors start a text file with a UTF-8 byte-order mark.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let trimmed = line.trim();
        if trimmed.is_empty() {
            continue;
        }
        let mut values = [0.0f64; 12];
        let mut count = 0;
        for token in trimmed.split_whitespace() {
            if count == 12 {
                return Err(Error::file(source, format!("line {line_no}: more than 12 numbers")));
            }
            let v: f64 =
                token.parse().map_err(|_| Error::file(source, format!("line {line_no}: '{token}' is not a number")))?;
            if !v.is_finite() {
                return Err(Error::file(source, format!("line {line_no}: non-finite value '{token}'")));
            }
            values[count] = v;
            count += 1;
        }
        if count != 12 {
            return Err(Error::file(source, format!("line {line_no}: {count} numbers, a KITTI pose has 12")));
        }
        check_rotation(&values).map_err(|m| Error::file(source, format!("line {line_no}: {m}")))?;
        poses.push(Pose(values));
    }
    Ok(poses)
}

/// How far a pose's 3x3 part may be from a rotation: |RᵀR - I| per element and |det R - 1|
/// (KITTI's files hold 7 significant digits; a float32 accumulation drifts far less).
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// The row-major 3x4 pose's rotation part must be orthonormal with determinant +1.
pub fn check_rotation(v: &[f64; 12]) -> std::result::Result<(), String> {
    let r = |i: usize, j: usize| v[4 * i + j];
    let mut worst = 0.0f64;
    for a in 0..3 {
        for b in 0..3 {
            let dot: f64 = (0..3).map(|k| r(k, a) * r(k, b)).sum();
            worst = worst.max((dot - if a == b { 1.0 } else { 0.0 }).abs());
        }
    }
    let det = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1)) - r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0))
        + r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0));
    if worst > ROTATION_TOLERANCE || (det - 1.0).abs() > ROTATION_TOLERANCE {
        return Err(format!(
            "the 3x3 part is not a rotation (largest |RᵀR - I| element {worst:.2e}, det {det:.6}; \
             tolerance {ROTATION_TOLERANCE:e})"
        ));
    }
    Ok(())
}

/// Reads a KITTI pose file.
pub fn read_poses(path: &Path) -> Result<Vec<Pose>> {
    let text = crate::io::read_text_input(path, "a KITTI pose file", MAX_POSE_FILE_BYTES)?;
    let poses = parse_poses(&text, path)?;
    if poses.is_empty() {
        return Err(Error::file(path, "no poses in file"));
    }
    Ok(poses)
}

/// The largest pose file read (a KITTI line is about 200 bytes: over a million poses).
pub const MAX_POSE_FILE_BYTES: u64 = 256 << 20;

/// Formats one pose line with full (round-trip) precision.
pub fn format_pose(p: &Pose) -> String {
    let parts: Vec<String> = p.0.iter().map(|v| format!("{v:e}")).collect();
    parts.join(" ")
}

/// Writes a whole pose file (via a temporary file and a rename).
pub fn write_poses(path: &Path, poses: &[Pose]) -> Result<()> {
    let mut text = String::new();
    for p in poses {
        text.push_str(&format_pose(p));
        text.push('\n');
    }
    crate::io::write_atomically(path, text.as_bytes())
}

/// Appends poses line by line to `OUT.partial` and flushes each, so an interrupted or
/// failed run keeps every completed frame on disk, in a file that does not look complete;
/// `finish` puts the whole trajectory at `OUT`, which is not touched before. When `OUT` is
/// a device, pipe or descriptor (`--out /dev/stdout`), the lines go straight to it: there
/// is nothing there to lose.
pub struct PoseWriter {
    file: std::fs::File,
    format: crate::io::tum::TrajectoryFormat,
    /// Where the lines go until `finish`: the `.partial` file, or `path` for a stream.
    lines: std::path::PathBuf,
    path: std::path::PathBuf,
}

impl PoseWriter {
    /// Where the poses of `path` go until `finish`: `path` with `.partial` appended.
    pub fn partial_path(path: &Path) -> std::path::PathBuf {
        let mut name = path.file_name().map(|n| n.to_os_string()).unwrap_or_default();
        name.push(".partial");
        path.with_file_name(name)
    }

    /// Starts `path.partial`, or opens `path` itself when it is a stream; a file at `path`
    /// is not touched before `finish`. A leftover `.partial` of an earlier run (a regular
    /// file with no other link) is replaced; anything else there (a symbolic link, a file
    /// with other hard links, a device) is refused, so the lines never go through it into
    /// another file. The new file is created exclusively, as `write_atomically` creates its
    /// temporary: a link planted after the check makes the creation fail.
    pub fn create(path: &Path, format: crate::io::tum::TrajectoryFormat) -> Result<Self> {
        let lines = match crate::io::destination(path)? {
            crate::io::Destination::Stream if format == crate::io::tum::TrajectoryFormat::Mcap => {
                return Err(Error::file(
                    path,
                    "is a stream, and an MCAP file is written whole at the end of the run: give a file, \
                     or --format tum or kitti for a stream",
                ));
            }
            crate::io::Destination::Stream => {
                let file = crate::io::open_stream(path)?;
                return Ok(PoseWriter { file, format, lines: path.to_path_buf(), path: path.to_path_buf() });
            }
            crate::io::Destination::File(_) => Self::partial_path(path),
        };
        if let Ok(m) = std::fs::symlink_metadata(&lines) {
            let refuse = |why: &str| {
                Err(Error::file(
                    &lines,
                    format!("exists and {why}; it is not a leftover of deepavo run, so it is not written through (remove it)"),
                ))
            };
            if m.file_type().is_symlink() {
                return refuse("is a symbolic link");
            }
            if !m.is_file() {
                return refuse("is not a regular file");
            }
            if crate::io::hard_links(&m) > 1 {
                return refuse("has other hard links");
            }
            std::fs::remove_file(&lines).map_err(|e| Error::io(&lines, e))?;
        }
        let file = crate::io::create_exclusive(&lines).map_err(|e| Error::io(&lines, e))?;
        Ok(PoseWriter { file, format, lines, path: path.to_path_buf() })
    }

    /// Appends one pose line (a TUM line carries `time`, seconds) in a single write and
    /// flushes it, so an interrupted run keeps whole lines.
    pub fn push(&mut self, time: f64, p: &Pose) -> Result<()> {
        // MCAP is written whole by `finish`; until then its poses are TUM lines in
        // OUT.partial, readable if the run stops.
        let line = match self.format {
            crate::io::tum::TrajectoryFormat::Kitti => format!("{}\n", format_pose(p)),
            crate::io::tum::TrajectoryFormat::Tum | crate::io::tum::TrajectoryFormat::Mcap => {
                format!("{}\n", crate::io::tum::format_tum(time, p))
            }
        };
        self.file.write_all(line.as_bytes()).and_then(|()| self.file.flush()).map_err(|e| Error::io(&self.lines, e))
    }

    /// Whether the lines go straight to `OUT` (a stream) rather than to `OUT.partial`.
    pub fn is_stream(&self) -> bool {
        self.lines == self.path
    }

    /// Puts the complete trajectory at `path` (atomically, through links) and removes the
    /// `.partial` file; a stream has had every line already.
    pub fn finish(self) -> Result<std::path::PathBuf> {
        if self.is_stream() {
            return Ok(self.path);
        }
        self.file.sync_all().map_err(|e| Error::io(&self.lines, e))?;
        let mut bytes = std::fs::read(&self.lines).map_err(|e| Error::io(&self.lines, e))?;
        if self.format == crate::io::tum::TrajectoryFormat::Mcap {
            let poses = crate::io::tum::parse_tum(&String::from_utf8_lossy(&bytes), &self.lines)?;
            bytes = crate::io::mcap_out::encode_mcap(&poses)?;
        }
        super::write_atomically(&self.path, &bytes)
            .map_err(|e| Error::file(&self.path, format!("{e}; every pose is kept in {}", self.lines.display())))?;
        std::fs::remove_file(&self.lines).map_err(|e| Error::io(&self.lines, e))?;
        Ok(self.path)
    }

    /// The file the lines go to until `finish`: `OUT.partial`, or `OUT` for a stream.
    pub fn lines_path(&self) -> &Path {
        &self.lines
    }
}
