//! Video files as frame sources, through the system `ffmpeg` (Debian package `ffmpeg`):
//! `ffprobe` reads the stream's size and packet count, then one `ffmpeg` child process
//! decodes the first video stream to raw RGB8 on a pipe, frame by frame, while its
//! `showinfo` filter reports each frame's presentation time on stderr. Any container and
//! codec ffmpeg reads works; nothing is decoded twice and nothing is held beyond one frame.

use std::io::{BufRead, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::Duration;

use crate::error::{Error, Result};
use crate::io::image::{check_frame_size, Rgb8};

/// A video's first stream as `ffprobe` reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoInfo {
    pub width: usize,
    pub height: usize,
    /// Packets of the stream: the frame count of every common codec (no decoding needed).
    pub frames: usize,
}

fn missing_tool(tool: &str, e: std::io::Error) -> Error {
    if e.kind() == std::io::ErrorKind::NotFound {
        Error::Invalid(format!("reading a video needs {tool}, which is not installed: apt-get install ffmpeg"))
    } else {
        Error::Invalid(format!("could not start {tool}: {e}"))
    }
}

/// The size and packet count of the first video stream of `path`.
pub fn probe(path: &Path) -> Result<VideoInfo> {
    crate::io::require_regular_file(path, "a video file")?;
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-count_packets"])
        .args(["-show_entries", "stream=width,height,nb_read_packets", "-of", "csv=p=0:s=x"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .map_err(|e| missing_tool("ffprobe", e))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let first = text.lines().next().unwrap_or("").trim();
    let numbers: Vec<usize> = first.split('x').filter_map(|v| v.trim().parse().ok()).collect();
    if !out.status.success() || numbers.len() != 3 {
        let why = String::from_utf8_lossy(&out.stderr).trim().to_string();
        let why = if why.is_empty() { "no video stream".to_string() } else { why };
        return Err(Error::file(path, format!("is not a video ffmpeg can read: {why}")));
    }
    check_frame_size(path, numbers[0] as u32, numbers[1] as u32)?;
    Ok(VideoInfo { width: numbers[0], height: numbers[1], frames: numbers[2] })
}

/// The decoded frames of a video, in order, with their presentation times (seconds).
pub struct VideoFrames {
    path: PathBuf,
    info: VideoInfo,
    child: Child,
    pixels: ChildStdout,
    times: Receiver<f64>,
    /// ffmpeg's error lines, for the message when decoding stops early.
    errors: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    decoded: usize,
}

impl VideoFrames {
    pub fn open(path: &Path) -> Result<Self> {
        let info = probe(path)?;
        let mut child = Command::new("ffmpeg")
            .args(["-nostdin", "-hide_banner", "-loglevel", "info", "-i"])
            .arg(path)
            .args(["-map", "0:v:0", "-vf", "showinfo", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| missing_tool("ffmpeg", e))?;
        let pixels = child.stdout.take().expect("piped stdout");
        let stderr = child.stderr.take().expect("piped stderr");
        let (send, times) = std::sync::mpsc::channel();
        let errors = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let kept = errors.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines().map_while(|l| l.ok()) {
                if let Some(t) = showinfo_time(&line) {
                    if send.send(t).is_err() {
                        break;
                    }
                } else if !line.contains("Parsed_showinfo") {
                    let mut e = kept.lock().unwrap_or_else(|p| p.into_inner());
                    if e.len() < 20 {
                        e.push(line);
                    }
                }
            }
        });
        Ok(VideoFrames { path: path.to_path_buf(), info, child, pixels, times, errors, decoded: 0 })
    }

    pub fn info(&self) -> VideoInfo {
        self.info
    }

    /// The next frame and its time; None at the end of the stream. A stream that ends inside
    /// a frame, or an ffmpeg that fails, is an error naming the video and the last whole
    /// frame.
    pub fn next_frame(&mut self) -> Option<Result<(Rgb8, f64)>> {
        let (w, h) = (self.info.width, self.info.height);
        let mut data = vec![0u8; w * h * 3];
        let mut filled = 0;
        while filled < data.len() {
            match self.pixels.read(&mut data[filled..]) {
                Ok(0) => break,
                Ok(n) => filled += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Some(Err(Error::io(&self.path, e))),
            }
        }
        if filled == 0 {
            return match self.child.wait() {
                Ok(status) if status.success() => None,
                Ok(_) => Some(Err(self.stopped("ffmpeg failed"))),
                Err(e) => Some(Err(Error::io(&self.path, e))),
            };
        }
        if filled < data.len() {
            return Some(Err(self.stopped("the stream ends inside a frame")));
        }
        // The time arrives on stderr as the frame leaves the filter, before its pixels.
        let time = match self.times.recv_timeout(Duration::from_secs(10)) {
            Ok(t) => t,
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => {
                return Some(Err(self.stopped("ffmpeg gave no time for a frame")))
            }
        };
        self.decoded += 1;
        Some(Ok((Rgb8 { width: w, height: h, data }, time)))
    }

    fn stopped(&mut self, what: &str) -> Error {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let errors = self.errors.lock().unwrap_or_else(|p| p.into_inner()).join("; ");
        Error::file(
            &self.path,
            format!(
                "{what} after {} whole frame(s) of {} (a corrupt or truncated video){}",
                self.decoded,
                self.info.frames,
                if errors.is_empty() { String::new() } else { format!(": {errors}") }
            ),
        )
    }
}

impl Drop for VideoFrames {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The `pts_time` of an ffmpeg `showinfo` line ("[Parsed_showinfo_0 @ 0x..] n:   3 pts:
/// 3 pts_time:0.1 ...").
fn showinfo_time(line: &str) -> Option<f64> {
    if !line.contains("Parsed_showinfo") {
        return None;
    }
    let rest = &line[line.find("pts_time:")? + "pts_time:".len()..];
    rest.split_whitespace().next()?.parse().ok()
}

#[cfg(test)]
mod tests {
    #[test]
    fn showinfo_times_are_read() {
        let line = "[Parsed_showinfo_0 @ 0x55d] n:   3 pts:  12288 pts_time:0.3     duration:512 fmt:rgb24";
        assert_eq!(super::showinfo_time(line), Some(0.3));
        assert_eq!(super::showinfo_time("frame=  10 fps=0.0 q=-0.0 size=N/A time=00:00:00.33"), None);
    }
}
