//! MCAP trajectories for Foxglove and the ROS 2 tools: one `geometry_msgs/msg/PoseStamped`
//! per frame on `/deepavo/pose` (logged at the frame's time) and the whole trajectory as one
//! `nav_msgs/msg/Path` on `/deepavo/path` (at the last frame's time). Messages are CDR
//! (ROS 2's encoding, little-endian), schemas `ros2msg` text. Poses are in the frame of the
//! first camera, KITTI axes (x right, y down, z forward): `frame_id` "camera0".

use std::collections::BTreeMap;

use crate::error::{Error, Result};
use crate::io::tum::{quaternion, TimedPose};

/// The frame every pose is expressed in.
pub const FRAME_ID: &str = "camera0";
pub const POSE_TOPIC: &str = "/deepavo/pose";
pub const PATH_TOPIC: &str = "/deepavo/path";

const SEPARATOR: &str = "================================================================================";

/// The message definitions a PoseStamped depends on, as rosbag2 writes them.
fn dependencies() -> String {
    [
        ("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n"),
        ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
        ("geometry_msgs/Pose", "Point position\nQuaternion orientation\n"),
        ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
        ("geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
    ]
    .iter()
    .map(|(name, body)| format!("{SEPARATOR}\nMSG: {name}\n{body}"))
    .collect()
}

fn pose_stamped_schema() -> String {
    format!("std_msgs/Header header\ngeometry_msgs/Pose pose\n{}", dependencies())
}

fn path_schema() -> String {
    format!(
        "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n{SEPARATOR}\nMSG: geometry_msgs/PoseStamped\n\
         std_msgs/Header header\ngeometry_msgs/Pose pose\n{}",
        dependencies()
    )
}

/// A CDR (little-endian) message: the 4-byte encapsulation header, then fields aligned to
/// their size from the end of that header.
struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Self {
        Cdr(vec![0x00, 0x01, 0x00, 0x00])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
    }
    fn header(&mut self, time: f64) {
        let (sec, nanosec) = stamp(time);
        self.i32(sec);
        self.u32(nanosec);
        self.string(FRAME_ID);
    }
    fn pose_stamped(&mut self, &(time, pose): &TimedPose) {
        self.header(time);
        for v in pose.translation() {
            self.f64(v);
        }
        for v in quaternion(&pose) {
            self.f64(v);
        }
    }
}

/// ROS time (seconds, nanoseconds) of `time` seconds.
fn stamp(time: f64) -> (i32, u32) {
    let sec = time.floor();
    let nanosec = ((time - sec) * 1e9).round().min(999_999_999.0);
    (sec as i32, nanosec as u32)
}

fn nanos(time: f64) -> u64 {
    (time.max(0.0) * 1e9).round() as u64
}

/// The MCAP file of a timed trajectory (at least one pose), in memory.
pub fn encode_mcap(poses: &[TimedPose]) -> Result<Vec<u8>> {
    let fail = |e: mcap::McapError| Error::Invalid(format!("writing the MCAP trajectory failed: {e}"));
    let last = poses.last().ok_or_else(|| Error::Invalid("an MCAP trajectory needs at least one pose".into()))?.0;
    if poses.iter().any(|(t, _)| !(0.0..2.0e9).contains(t)) {
        return Err(Error::Invalid("MCAP times must lie in 0..2e9 s (ROS time, int32 seconds)".into()));
    }
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new().compression(None).profile("ros2").create(&mut out).map_err(fail)?;
        let pose_schema = w.add_schema("geometry_msgs/msg/PoseStamped", "ros2msg", pose_stamped_schema().as_bytes());
        let path_schema = w.add_schema("nav_msgs/msg/Path", "ros2msg", path_schema().as_bytes());
        let (pose_schema, path_schema) = (pose_schema.map_err(fail)?, path_schema.map_err(fail)?);
        let pose_channel = w.add_channel(pose_schema, POSE_TOPIC, "cdr", &BTreeMap::new()).map_err(fail)?;
        let path_channel = w.add_channel(path_schema, PATH_TOPIC, "cdr", &BTreeMap::new()).map_err(fail)?;
        for (i, p) in poses.iter().enumerate() {
            let mut m = Cdr::new();
            m.pose_stamped(p);
            let header = mcap::records::MessageHeader {
                channel_id: pose_channel,
                sequence: i as u32,
                log_time: nanos(p.0),
                publish_time: nanos(p.0),
            };
            w.write_to_known_channel(&header, &m.0).map_err(fail)?;
        }
        let mut m = Cdr::new();
        m.header(last);
        m.u32(poses.len() as u32);
        for p in poses {
            // Each element is a struct: aligned as its first field, no header of its own.
            m.pose_stamped(p);
        }
        let header = mcap::records::MessageHeader {
            channel_id: path_channel,
            sequence: 0,
            log_time: nanos(last),
            publish_time: nanos(last),
        };
        w.write_to_known_channel(&header, &m.0).map_err(fail)?;
        w.finish().map_err(fail)?;
    }
    Ok(out.into_inner())
}
