//! A ROS 2 bag being written: an MCAP file with profile `ros2` that `ros2 bag play` and the
//! other ROS 2 tools read, holding CDR-encoded ROS 2 messages only (rosbag2 refuses a file
//! whose topics mix serializations, ros2/rosbag2#1847). Per capture: metric and registered
//! depth and colour as `sensor_msgs/Image`, both cameras' `sensor_msgs/CameraInfo` (as ROS
//! drivers publish them), the coloured cloud as `sensor_msgs/PointCloud2`; the camera's frames
//! once on `/tf_static`, offered as transient-local so a player latches them as ROS does.
//! `kinectd export ros2` and `kinectd run --record-ros2` both write through it.

use std::collections::BTreeMap;

use crate::calib::KinectCalibration;
use crate::channels::codec::{camera_frame_poses, unix_nanos};
use crate::channels::ros2;
use crate::channels::schema::{self, CameraFrames};
use crate::frame::pointcloud::WireCloud;
use crate::frame::Capture;

/// The MCAP profile of ROS 2 bags.
pub const PROFILE: &str = "ros2";
/// Where ROS 2 keeps transforms that do not change.
pub const TOPIC_TF_STATIC: &str = "/tf_static";
/// The channel metadata key rosbag2 reads a topic's QoS from.
const QOS_KEY: &str = "offered_qos_profiles";
/// `/tf_static`'s QoS as rosbag2 writes it (its YAML form): reliable, transient local, keep
/// last 1, so `ros2 bag play` offers it as `tf2_ros`'s static broadcaster does.
const TF_STATIC_QOS: &str = "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false";

/// The bag's channels, by topic.
struct Channels {
    depth: u16,
    registered: u16,
    rgb: u16,
    depth_info: u16,
    rgb_info: u16,
    points: u16,
    tf_static: u16,
}

/// A bag being written to `W`, one capture at a time.
pub struct Ros2Bag<W: std::io::Write + std::io::Seek> {
    writer: mcap::Writer<W>,
    channels: Channels,
    messages: u64,
    captures: u64,
    buffer: Vec<u8>,
    from_cloud: WireCloud,
    wrote_transforms: bool,
}

impl<W: std::io::Write + std::io::Seek> Ros2Bag<W> {
    /// Starts a bag on `out` with its schemas and channels.
    pub fn create(
        out: W,
        compression: Option<mcap::Compression>,
    ) -> Result<Ros2Bag<W>, mcap::McapError> {
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("kinectd {}", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .create(out)?;
        let channels = declare(&mut writer)?;
        Ok(Ros2Bag {
            writer,
            channels,
            messages: 0,
            captures: 0,
            buffer: Vec::new(),
            from_cloud: WireCloud::default(),
            wrote_transforms: false,
        })
    }

    pub fn messages(&self) -> u64 {
        self.messages
    }

    pub fn captures(&self) -> u64 {
        self.captures
    }

    fn write(&mut self, channel: u16, nanos: u64) -> Result<(), mcap::McapError> {
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.messages as u32,
            log_time: nanos,
            publish_time: nanos,
        };
        self.messages += 1;
        self.writer.write_to_known_channel(&header, &self.buffer)
    }

    /// Writes a processed capture: what its products hold, with the camera infos (and the
    /// transforms, before the first).
    pub fn capture(
        &mut self,
        capture: &Capture,
        calib: &KinectCalibration,
        frames: &CameraFrames,
    ) -> Result<(), mcap::McapError> {
        let nanos = unix_nanos(capture.depth.info.host_wall);
        if !self.wrote_transforms {
            self.buffer.clear();
            ros2::tf_message(&mut self.buffer, &camera_frame_poses(calib, frames), nanos);
            self.write(self.channels.tf_static, nanos)?;
            self.wrote_transforms = true;
        }
        for (channel, camera, frame_id) in [
            (self.channels.depth_info, &calib.depth_camera, &frames.depth),
            (self.channels.rgb_info, &calib.rgb_camera, &frames.rgb),
        ] {
            self.buffer.clear();
            ros2::camera_info(&mut self.buffer, camera, frame_id, nanos);
            self.write(channel, nanos)?;
        }
        let p = &capture.products;
        if let Some(depth) = p.metric_depth.get() {
            self.buffer.clear();
            ros2::depth_image(&mut self.buffer, depth, &frames.depth, nanos);
            self.write(self.channels.depth, nanos)?;
        }
        if let Some(registered) = p.registered_depth.get() {
            self.buffer.clear();
            ros2::depth_image(&mut self.buffer, registered, &frames.rgb, nanos);
            self.write(self.channels.registered, nanos)?;
        }
        if let Some(rgb) = p.rgb.get() {
            self.buffer.clear();
            ros2::rgb_image(&mut self.buffer, rgb, &frames.rgb, nanos);
            self.write(self.channels.rgb, nanos)?;
        }
        // The table pass made the points; the pinhole one leaves them in the organized cloud.
        let points = match (p.points.get(), p.cloud.get()) {
            (Some(points), _) => Some(&**points),
            (None, Some(cloud)) => {
                self.from_cloud.fill_from(cloud);
                Some(&self.from_cloud)
            }
            (None, None) => None,
        };
        if let Some(points) = points {
            self.buffer.clear();
            ros2::point_cloud2(&mut self.buffer, points, &frames.depth, nanos);
            self.write(self.channels.points, nanos)?;
        }
        self.captures += 1;
        Ok(())
    }

    /// Writes the summary and the footer; the bag is complete. Returns the output.
    pub fn finish(mut self) -> Result<W, mcap::McapError> {
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

fn declare<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
) -> Result<Channels, mcap::McapError> {
    let mut schema_of = |type_name: &str| -> Result<u16, mcap::McapError> {
        let text = ros2::schema(type_name).expect("a type this module writes");
        writer.add_schema(type_name, ros2::SCHEMA_ENCODING, text.as_bytes())
    };
    let image = schema_of(ros2::IMAGE)?;
    let info = schema_of(ros2::CAMERA_INFO)?;
    let cloud = schema_of(ros2::POINT_CLOUD2)?;
    let tf = schema_of(ros2::TF_MESSAGE)?;
    let mut channel = |topic: &str, schema: u16, metadata: &BTreeMap<String, String>| {
        writer.add_channel(schema, topic, ros2::MESSAGE_ENCODING, metadata)
    };
    let none = BTreeMap::new();
    let latched = BTreeMap::from([(QOS_KEY.to_string(), TF_STATIC_QOS.to_string())]);
    Ok(Channels {
        depth: channel(schema::TOPIC_DEPTH_IMAGE, image, &none)?,
        registered: channel(schema::TOPIC_REGISTERED_DEPTH_IMAGE, image, &none)?,
        rgb: channel(schema::TOPIC_RGB_IMAGE, image, &none)?,
        depth_info: channel(schema::TOPIC_DEPTH_CAMERA_INFO, info, &none)?,
        rgb_info: channel(schema::TOPIC_RGB_CAMERA_INFO, info, &none)?,
        points: channel(schema::TOPIC_POINTS, cloud, &none)?,
        tf_static: channel(TOPIC_TF_STATIC, tf, &latched)?,
    })
}
