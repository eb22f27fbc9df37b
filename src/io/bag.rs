//! ROS 2 bags in MCAP (rosbag2's default storage): the frames of one
//! `sensor_msgs/msg/Image` or `sensor_msgs/msg/CompressedImage` topic with their header
//! stamps, and the camera's `sensor_msgs/msg/CameraInfo` when the bag has it.
//!
//! A bag is a `.mcap` file, or a rosbag2 folder whose `metadata.yaml` lists its `.mcap`
//! files. It is read twice: once before any work, which finds the topics, counts the frames
//! and reads every record (so a corrupt chunk or a message that does not parse is an error
//! before anything is written), then frame by frame while the run goes. Both passes stream:
//! memory holds one chunk, not the bag.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::camera::{Calibration, Distortion};
use crate::error::{Error, Result};
use crate::io::image::{check_frame_size, Rgb8};

/// The longest record (a chunk, or a message in one) a bag may have: a record claiming more
/// is corrupt, refused before anything is allocated for it. Room for a chunk of several of
/// the largest frames (`io::image::MAX_FRAME_PIXELS` RGBA pixels, 128 MiB each).
pub const MAX_RECORD_BYTES: usize = 1 << 30;

pub const IMAGE: &str = "sensor_msgs/msg/Image";
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";

/// The raw encodings `sensor_msgs/msg/Image` frames may have.
pub const IMAGE_ENCODINGS: &[&str] = &["mono8", "mono16", "rgb8", "bgr8", "rgba8", "bgra8"];

/// A camera's calibration as `sensor_msgs/msg/CameraInfo` gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    pub topic: String,
    pub width: u32,
    pub height: u32,
    pub distortion_model: String,
    /// Distortion coefficients, as many as the model has.
    pub d: Vec<f64>,
    /// The intrinsic matrix, row-major: fx 0 cx / 0 fy cy / 0 0 1.
    pub k: [f64; 9],
}

impl CameraInfo {
    pub fn describe(&self) -> String {
        format!(
            "fx {:.1}, fy {:.1}, cx {:.1}, cy {:.1} at {}x{} ({} distortion, {} coefficients) from {}",
            self.k[0],
            self.k[4],
            self.k[2],
            self.k[5],
            self.width,
            self.height,
            if self.distortion_model.is_empty() { "no" } else { &self.distortion_model },
            self.d.len(),
            self.topic
        )
    }

    /// The calibration it carries: None for an uncalibrated camera (K all zero, the ROS
    /// convention); an error for a distortion model other than plumb_bob (or
    /// rational_polynomial with k4 = k5 = k6 = 0).
    pub fn calibration(&self) -> Result<Option<Calibration>> {
        if self.k.iter().all(|&v| v == 0.0) {
            return Ok(None);
        }
        let source = format!("the bag's CameraInfo on {}", self.topic);
        let d = |i: usize| self.d.get(i).copied().unwrap_or(0.0);
        let distortion = match self.distortion_model.as_str() {
            _ if self.d.iter().all(|&v| v == 0.0) => Distortion::default(),
            "plumb_bob" | "rational_polynomial" if (5..8).all(|i| d(i) == 0.0) => {
                Distortion { k1: d(0), k2: d(1), p1: d(2), p2: d(3), k3: d(4) }
            }
            other => {
                return Err(Error::Invalid(format!(
                    "{source}: distortion model '{other}' with coefficients {:?} is not supported (plumb_bob, \
                     or rational_polynomial without k4-k6); rectify the images or give --camera",
                    self.d
                )))
            }
        };
        // Some drivers leave the size 0: the calibration is then for the frames' size.
        let size = (self.width > 0 && self.height > 0).then_some((self.width as usize, self.height as usize));
        Calibration::new([self.k[0], self.k[4], self.k[2], self.k[5]], distortion, size, source).map(Some)
    }
}

/// What the first pass found: the chosen image topic, its frame count and its camera.
#[derive(Debug, Clone)]
pub struct BagInfo {
    pub files: Vec<PathBuf>,
    pub topic: String,
    pub frames: usize,
    pub camera: Option<CameraInfo>,
}

/// Whether `path` is a bag: a `.mcap` file, or a folder with a `metadata.yaml`.
pub fn is_bag(path: &Path) -> bool {
    if path.is_dir() {
        return path.join("metadata.yaml").is_file();
    }
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// The `.mcap` files of a bag, in order.
fn bag_files(path: &Path) -> Result<Vec<PathBuf>> {
    if !path.is_dir() {
        crate::io::require_regular_file(path, "an MCAP bag")?;
        return Ok(vec![path.to_path_buf()]);
    }
    let meta = path.join("metadata.yaml");
    let text = crate::io::read_text_input(&meta, "a rosbag2 metadata.yaml", 16 << 20)?;
    if let Some(storage) = yaml_value(&text, "storage_identifier") {
        if storage != "mcap" {
            return Err(Error::file(
                &meta,
                format!(
                    "the bag's storage is '{storage}'; deepavo reads MCAP bags (convert with `ros2 bag convert`, storage mcap)"
                ),
            ));
        }
    }
    // relative_file_paths:
    //   - name_0.mcap
    let mut files = Vec::new();
    let mut in_list = false;
    for line in text.lines() {
        let trimmed = line.trim();
        if trimmed.starts_with("relative_file_paths:") {
            in_list = true;
            continue;
        }
        if in_list {
            match trimmed.strip_prefix("- ") {
                Some(name) => files.push(path.join(name.trim().trim_matches(|c| c == '"' || c == '\''))),
                None if trimmed.is_empty() => {}
                None => break,
            }
        }
    }
    if files.is_empty() {
        return Err(Error::file(&meta, "lists no relative_file_paths (the bag's .mcap files)"));
    }
    for f in &files {
        if f.extension().is_none_or(|e| !e.eq_ignore_ascii_case("mcap")) {
            return Err(Error::file(&meta, format!("lists {}, which is not an .mcap file", f.display())));
        }
        crate::io::require_regular_file(f, "an MCAP file of the bag")?;
    }
    Ok(files)
}

/// The value of the first `key: value` line (any indentation), unquoted.
fn yaml_value<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.lines().find_map(|l| {
        let rest = l.trim().strip_prefix(key)?.strip_prefix(':')?;
        Some(rest.trim().trim_matches(|c| c == '"' || c == '\''))
    })
}

/// One message of a channel: its topic and message type, and its bytes.
struct RawMessage {
    channel: u16,
    data: Vec<u8>,
}

#[derive(Debug, Clone)]
struct Channel {
    topic: String,
    schema: String,
    encoding: String,
}

/// Streams the messages of a bag's files in file order.
struct MessageStream {
    files: Vec<PathBuf>,
    next_file: usize,
    file: Option<(std::fs::File, LinearReader)>,
    schemas: BTreeMap<u16, String>,
    channels: BTreeMap<u16, Channel>,
}

impl MessageStream {
    fn new(files: Vec<PathBuf>) -> Self {
        MessageStream { files, next_file: 0, file: None, schemas: BTreeMap::new(), channels: BTreeMap::new() }
    }

    fn current_path(&self) -> &Path {
        &self.files[self.next_file.saturating_sub(1).min(self.files.len() - 1)]
    }

    fn next(&mut self) -> Option<Result<RawMessage>> {
        loop {
            if self.file.is_none() {
                let path = self.files.get(self.next_file)?.clone();
                self.next_file += 1;
                match std::fs::File::open(&path) {
                    Ok(f) => {
                        let options = LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES);
                        self.file = Some((f, LinearReader::new_with_options(options)));
                    }
                    Err(e) => return Some(Err(Error::io(path, e))),
                }
            }
            let path = self.current_path().to_path_buf();
            let fail = |what: String| Some(Err(Error::file(&path, what)));
            let (file, reader) = self.file.as_mut().expect("opened above");
            let event = match reader.next_event() {
                None => {
                    self.file = None;
                    continue;
                }
                Some(Err(e)) => return fail(format!("not a readable MCAP file: {e}")),
                Some(Ok(event)) => event,
            };
            match event {
                LinearReadEvent::ReadRequest(need) => match file.read(reader.insert(need)) {
                    Ok(n) => reader.notify_read(n),
                    Err(e) => return Some(Err(Error::io(path, e))),
                },
                LinearReadEvent::Record { opcode, data } => match mcap::parse_record(opcode, data) {
                    Err(e) => return fail(format!("a record that does not parse: {e}")),
                    Ok(Record::Schema { header, .. }) => {
                        self.schemas.insert(header.id, header.name);
                    }
                    Ok(Record::Channel(c)) => {
                        let schema = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                        self.channels.insert(c.id, Channel { topic: c.topic, schema, encoding: c.message_encoding });
                    }
                    Ok(Record::Message { header, data }) => {
                        return Some(Ok(RawMessage { channel: header.channel_id, data: data.into_owned() }));
                    }
                    Ok(_) => {}
                },
            }
        }
    }
}

/// The frames of one image topic of a bag, with their header stamps (seconds).
pub struct BagFrames {
    info: BagInfo,
    stream: MessageStream,
    /// Frames of the topic read so far.
    index: usize,
}

impl BagFrames {
    /// Reads the whole bag once (topics, frame count, the camera) and opens the frames of
    /// `topic`, or of the one image topic when it is None.
    pub fn open(path: &Path, topic: Option<&str>) -> Result<Self> {
        let files = bag_files(path)?;
        let mut stream = MessageStream::new(files.clone());
        let mut counts: BTreeMap<u16, usize> = BTreeMap::new();
        let mut cameras: Vec<(u16, Vec<u8>)> = Vec::new();
        // Per image channel: the last stamp, and the first message that is wrong.
        let mut last_stamp: BTreeMap<u16, f64> = BTreeMap::new();
        let mut first_error: BTreeMap<u16, (PathBuf, String)> = BTreeMap::new();
        while let Some(message) = stream.next() {
            let message = message?;
            let Some(channel) = stream.channels.get(&message.channel) else {
                return Err(Error::file(
                    stream.current_path(),
                    format!("a message on channel {} that was never declared", message.channel),
                ));
            };
            let index = counts.get(&message.channel).copied().unwrap_or(0);
            *counts.entry(message.channel).or_default() += 1;
            let is_image = channel.schema == IMAGE || channel.schema == COMPRESSED_IMAGE;
            if is_image && !first_error.contains_key(&message.channel) {
                let checked = probe_image(&channel.schema, &message.data).and_then(|time| {
                    match last_stamp.insert(message.channel, time) {
                        Some(before) if time <= before => {
                            Err(format!("header stamp {time:.9} s is not after the previous frame's {before:.9} s"))
                        }
                        _ => Ok(()),
                    }
                });
                if let Err(e) = checked {
                    let what = format!("{} message {index} ({}): {e}", channel.topic, channel.schema);
                    first_error.insert(message.channel, (stream.current_path().to_path_buf(), what));
                }
            }
            if channel.schema == CAMERA_INFO && !cameras.iter().any(|(c, _)| *c == message.channel) {
                cameras.push((message.channel, message.data));
            }
        }
        let channels = stream.channels.clone();
        let mut image_topics: Vec<(String, String, usize)> = channels
            .iter()
            .filter(|(_, c)| c.schema == IMAGE || c.schema == COMPRESSED_IMAGE)
            .map(|(id, c)| (c.topic.clone(), c.schema.clone(), counts.get(id).copied().unwrap_or(0)))
            .collect();
        image_topics.sort();
        let listed =
            || image_topics.iter().map(|(t, s, n)| format!("{t} ({s}, {n} messages)")).collect::<Vec<_>>().join(", ");
        let chosen = match topic {
            Some(t) => {
                if !image_topics.iter().any(|(name, _, _)| name == t) {
                    return Err(Error::file(
                        path,
                        if image_topics.is_empty() {
                            format!("has no image topic, so no topic '{t}' to read")
                        } else {
                            format!("has no image topic '{t}'; its image topics: {}", listed())
                        },
                    ));
                }
                t.to_string()
            }
            None => match image_topics.as_slice() {
                [] => {
                    let all: Vec<String> = channels.values().map(|c| format!("{} ({})", c.topic, c.schema)).collect();
                    return Err(Error::file(
                        path,
                        format!(
                            "has no {IMAGE} or {COMPRESSED_IMAGE} topic (its topics: {})",
                            if all.is_empty() { "none".to_string() } else { all.join(", ") }
                        ),
                    ));
                }
                [(only, _, _)] => only.clone(),
                _ => {
                    return Err(Error::file(
                        path,
                        format!("has several image topics; pick one with --topic: {}", listed()),
                    ))
                }
            },
        };
        let (id, channel) = channels.iter().find(|(_, c)| c.topic == chosen).expect("chosen among the channels");
        if let Some((file, what)) = first_error.get(id) {
            return Err(Error::file(file, what.clone()));
        }
        if channel.encoding != "cdr" {
            return Err(Error::file(
                path,
                format!("topic {chosen} is encoded as '{}'; ROS 2 messages are 'cdr'", channel.encoding),
            ));
        }
        // The camera: the CameraInfo beside the image topic (same namespace), else the only one.
        let namespace = |t: &str| t.rsplit_once('/').map_or(String::new(), |(ns, _)| ns.to_string());
        let beside = cameras.iter().find(|(c, _)| namespace(&channels[c].topic) == namespace(&chosen));
        let camera_message = beside.or(if cameras.len() == 1 { cameras.first() } else { None });
        let camera = match camera_message {
            Some((c, data)) => Some(parse_camera_info(&channels[c].topic, data).map_err(|e| Error::file(path, e))?),
            None => None,
        };
        let frames = counts.get(id).copied().unwrap_or(0);
        let info = BagInfo { files: files.clone(), topic: chosen, frames, camera };
        Ok(BagFrames { info, stream: MessageStream::new(files), index: 0 })
    }

    pub fn info(&self) -> &BagInfo {
        &self.info
    }

    /// The next frame of the topic and its header stamp; None after the last.
    pub fn next_frame(&mut self) -> Option<Result<(Rgb8, f64)>> {
        loop {
            let message = match self.stream.next()? {
                Ok(m) => m,
                Err(e) => return Some(Err(e)),
            };
            let Some(channel) = self.stream.channels.get(&message.channel) else { continue };
            if channel.topic != self.info.topic {
                continue;
            }
            let index = self.index;
            self.index += 1;
            let parsed = if channel.schema == IMAGE {
                parse_image(&message.data)
            } else {
                parse_compressed_image(&message.data)
            };
            let name = self.stream.current_path().to_path_buf();
            return Some(parsed.map_err(|e| {
                Error::file(name, format!("{} message {index} ({}): {e}", self.info.topic, channel.schema))
            }));
        }
    }
}

/// A CDR (XCDR1) reader: a 4-byte encapsulation header, then fields aligned to their
/// size relative to the end of that header.
struct Cdr<'a> {
    data: &'a [u8],
    pos: usize,
    little: bool,
}

type Parse<T> = std::result::Result<T, String>;

impl<'a> Cdr<'a> {
    fn new(data: &'a [u8]) -> Parse<Self> {
        let little = match data.get(..4) {
            Some([0, 1, _, _]) => true,
            Some([0, 0, _, _]) => false,
            Some(h) => return Err(format!("encapsulation {h:02x?} is not plain CDR (00 00 or 00 01)")),
            None => return Err(format!("{} bytes, shorter than a CDR header", data.len())),
        };
        Ok(Cdr { data, pos: 4, little })
    }

    fn take(&mut self, n: usize, align: usize, what: &str) -> Parse<&'a [u8]> {
        let start = 4 + (self.pos - 4).div_ceil(align) * align;
        let end = start
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or_else(|| format!("ends inside {what} (needs {n} bytes at offset {start} of {})", self.data.len()))?;
        self.pos = end;
        Ok(&self.data[start..end])
    }

    fn u32(&mut self, what: &str) -> Parse<u32> {
        let b: [u8; 4] = self.take(4, 4, what)?.try_into().expect("4 bytes");
        Ok(if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }

    fn i32(&mut self, what: &str) -> Parse<i32> {
        Ok(self.u32(what)? as i32)
    }

    fn u8(&mut self, what: &str) -> Parse<u8> {
        Ok(self.take(1, 1, what)?[0])
    }

    fn f64(&mut self, what: &str) -> Parse<f64> {
        let b: [u8; 8] = self.take(8, 8, what)?.try_into().expect("8 bytes");
        Ok(if self.little { f64::from_le_bytes(b) } else { f64::from_be_bytes(b) })
    }

    fn string(&mut self, what: &str) -> Parse<String> {
        let n = self.u32(what)? as usize;
        let bytes = self.take(n, 1, what)?;
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        String::from_utf8(text.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }

    fn bytes(&mut self, what: &str) -> Parse<&'a [u8]> {
        let n = self.u32(what)? as usize;
        self.take(n, 1, what)
    }

    /// std_msgs/Header: the stamp in seconds (the frame id is skipped).
    fn header(&mut self) -> Parse<f64> {
        let sec = self.i32("header.stamp.sec")?;
        let nanosec = self.u32("header.stamp.nanosec")?;
        if nanosec >= 1_000_000_000 {
            return Err(format!("header.stamp.nanosec is {nanosec}, not below 10^9"));
        }
        self.string("header.frame_id")?;
        Ok(sec as f64 + nanosec as f64 * 1e-9)
    }
}

/// A `sensor_msgs/msg/Image` whose fields are checked, before its pixels are converted.
struct ImageMessage<'a> {
    time: f64,
    width: usize,
    height: usize,
    encoding: String,
    /// Bytes per pixel of the encoding.
    channels: usize,
    big_endian: bool,
    step: usize,
    pixels: &'a [u8],
}

fn read_image(data: &[u8]) -> Parse<ImageMessage<'_>> {
    let mut r = Cdr::new(data)?;
    let time = r.header()?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let encoding = r.string("encoding")?;
    let big_endian = r.u8("is_bigendian")? != 0;
    let step = r.u32("step")? as usize;
    let pixels = r.bytes("data")?;
    let channels = bytes_per_pixel(&encoding)?;
    check_frame_size(Path::new("the image"), width, height).map_err(|e| e.to_string())?;
    let (w, h) = (width as usize, height as usize);
    if step < w * channels {
        return Err(format!("step {step} is below width {w} x {channels} bytes of {encoding}"));
    }
    let need = step * (h - 1) + w * channels;
    if pixels.len() < need {
        return Err(format!("{} bytes of data for {w}x{h} {encoding} with step {step} (needs {need})", pixels.len()));
    }
    Ok(ImageMessage { time, width: w, height: h, encoding, channels, big_endian, step, pixels })
}

fn bytes_per_pixel(encoding: &str) -> Parse<usize> {
    match encoding {
        "mono8" => Ok(1),
        "mono16" => Ok(2),
        "rgb8" | "bgr8" => Ok(3),
        "rgba8" | "bgra8" => Ok(4),
        other => Err(format!("encoding '{other}'; deepavo reads {}", IMAGE_ENCODINGS.join(", "))),
    }
}

/// A `sensor_msgs/msg/Image` (CDR) as 8-bit RGB and its stamp.
pub fn parse_image(data: &[u8]) -> Parse<(Rgb8, f64)> {
    let m = read_image(data)?;
    let (w, h, channels) = (m.width, m.height, m.channels);
    let rows = (0..h).map(|y| &m.pixels[y * m.step..][..w * channels]);
    let rgb = if m.encoding == "mono16" {
        // Through the image crate, as 16-bit PNG frames are (`io::image`).
        let mut samples = Vec::with_capacity(w * h);
        for row in rows {
            samples.extend(row.chunks_exact(2).map(|b| {
                if m.big_endian {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                }
            }));
        }
        let grey = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w as u32, h as u32, samples)
            .expect("w x h samples");
        image::DynamicImage::ImageLuma16(grey).to_rgb8().into_raw()
    } else {
        let mut rgb = Vec::with_capacity(w * h * 3);
        for row in rows {
            for px in row.chunks_exact(channels) {
                match m.encoding.as_str() {
                    "mono8" => rgb.extend_from_slice(&[px[0]; 3]),
                    "rgb8" | "rgba8" => rgb.extend_from_slice(&px[..3]),
                    _ => rgb.extend_from_slice(&[px[2], px[1], px[0]]),
                }
            }
        }
        rgb
    };
    Ok((Rgb8 { width: w, height: h, data: rgb }, m.time))
}

/// A `sensor_msgs/msg/CompressedImage` whose format is one deepavo decodes.
struct CompressedMessage<'a> {
    time: f64,
    format: String,
    kind: image::ImageFormat,
    bytes: &'a [u8],
}

fn read_compressed_image(data: &[u8]) -> Parse<CompressedMessage<'_>> {
    let mut r = Cdr::new(data)?;
    let time = r.header()?;
    let format = r.string("format")?;
    let bytes = r.bytes("data")?;
    let lower = format.to_ascii_lowercase();
    let kind = if lower.contains("png") {
        image::ImageFormat::Png
    } else if lower.contains("jpeg") || lower.contains("jpg") {
        image::ImageFormat::Jpeg
    } else {
        return Err(format!("format '{format}'; deepavo reads JPEG and PNG compressed images"));
    };
    Ok(CompressedMessage { time, format, kind, bytes })
}

/// A `sensor_msgs/msg/CompressedImage` (CDR; JPEG or PNG) as 8-bit RGB and its stamp.
pub fn parse_compressed_image(data: &[u8]) -> Parse<(Rgb8, f64)> {
    let m = read_compressed_image(data)?;
    let reader = || image::ImageReader::with_format(std::io::Cursor::new(m.bytes), m.kind);
    let undecodable = |e: image::ImageError| format!("the {} data does not decode: {e}", m.format);
    let (w, h) = reader().into_dimensions().map_err(undecodable)?;
    check_frame_size(Path::new("the image"), w, h).map_err(|e| e.to_string())?;
    let decoded = reader().decode().map_err(undecodable)?.to_rgb8();
    let (width, height) = (decoded.width() as usize, decoded.height() as usize);
    Ok((Rgb8 { width, height, data: decoded.into_raw() }, m.time))
}

/// The stamp of an image message of `schema`, its fields checked (not its pixels).
fn probe_image(schema: &str, data: &[u8]) -> Parse<f64> {
    if schema == IMAGE {
        read_image(data).map(|m| m.time)
    } else {
        read_compressed_image(data).map(|m| m.time)
    }
}

/// A `sensor_msgs/msg/CameraInfo` (CDR) message of `topic`.
pub fn parse_camera_info(topic: &str, data: &[u8]) -> std::result::Result<CameraInfo, String> {
    let parse = || -> Parse<CameraInfo> {
        let mut r = Cdr::new(data)?;
        r.header()?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let distortion_model = r.string("distortion_model")?;
        let n = r.u32("d")? as usize;
        if n > 64 {
            return Err(format!("{n} distortion coefficients"));
        }
        let d = (0..n).map(|_| r.f64("d")).collect::<Parse<Vec<f64>>>()?;
        let mut k = [0.0; 9];
        for v in &mut k {
            *v = r.f64("k")?;
        }
        Ok(CameraInfo { topic: topic.to_string(), width, height, distortion_model, d, k })
    };
    parse().map_err(|e| format!("{topic} ({CAMERA_INFO}): {e}"))
}
