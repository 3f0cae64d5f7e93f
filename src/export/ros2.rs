//! `kinectd export ros2`: a recording as a ROS 2 bag, an MCAP file that `ros2 bag play` and
//! the other ROS 2 tools read. It holds CDR-encoded ROS 2 messages only (rosbag2 refuses a
//! file whose topics mix serializations), made by replaying the recording through the chain:
//! metric and registered depth and colour as `sensor_msgs/Image`, both cameras'
//! `sensor_msgs/CameraInfo` with every capture (as ROS drivers publish them), the coloured
//! cloud as `sensor_msgs/PointCloud2`, and the camera's frames on `/tf_static`.

use std::io::BufWriter;
use std::path::Path;

use crate::export::{for_each_processed, ExportError};
use crate::output::{OutputKind, PendingOutput};
use crate::process::pointcloud::WireCloud;
use crate::record::codec::{camera_frame_poses, unix_nanos};
use crate::record::ros2;
use crate::record::schema;
use crate::source::replay::ReplayOptions;
use crate::source::FrameSource;
use crate::stop::Progress;

/// The MCAP profile of ROS 2 bags.
const PROFILE: &str = "ros2";
/// Where ROS 2 keeps transforms that do not change.
const TOPIC_TF_STATIC: &str = "/tf_static";

/// What a ROS 2 export wrote and what it could not.
#[derive(Debug, Default)]
pub struct Ros2Report {
    pub captures: u64,
    pub messages: u64,
    pub skipped: Vec<String>,
}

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

impl Channels {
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
        let mut channel = |topic: &str, schema: u16| {
            writer.add_channel(schema, topic, ros2::MESSAGE_ENCODING, &Default::default())
        };
        Ok(Channels {
            depth: channel(schema::TOPIC_DEPTH_IMAGE, image)?,
            registered: channel(schema::TOPIC_REGISTERED_DEPTH_IMAGE, image)?,
            rgb: channel(schema::TOPIC_RGB_IMAGE, image)?,
            depth_info: channel(schema::TOPIC_DEPTH_CAMERA_INFO, info)?,
            rgb_info: channel(schema::TOPIC_RGB_CAMERA_INFO, info)?,
            points: channel(schema::TOPIC_POINTS, cloud)?,
            tf_static: channel(TOPIC_TF_STATIC, tf)?,
        })
    }
}

/// Writes `input` as the ROS 2 bag `out` (replaced only with `force`; never one of the
/// inputs), calling `progress` with the captures written so far.
pub fn export_ros2(
    input: &Path,
    out: &Path,
    force: bool,
    mut progress: impl FnMut(u64) -> Progress,
) -> Result<Ros2Report, ExportError> {
    let pending = PendingOutput::plan(out, OutputKind::File, &[input.to_path_buf()], force, None)?;
    let path = pending.path().to_path_buf();
    let io = |source| ExportError::Io {
        path: path.clone(),
        source,
    };
    let mcap_error = |e: mcap::McapError| ExportError::Content {
        path: path.clone(),
        problem: format!("writing the bag: {e}"),
    };
    let file = std::fs::File::create(&path).map_err(&io)?;
    let mut writer = mcap::WriteOptions::new()
        .profile(PROFILE)
        .library(format!("kinectd {}", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))
        .map_err(mcap_error)?;
    let channels = Channels::declare(&mut writer).map_err(mcap_error)?;
    let mut report = Ros2Report::default();
    let mut buffer = Vec::new();
    let mut from_cloud = WireCloud::default();
    let mut wrote_transforms = false;
    let seen = for_each_processed(input, ReplayOptions::default(), |_, capture, source| {
        let frames = source.camera_frames().unwrap_or_default();
        let calib = source.calibration();
        let nanos = unix_nanos(capture.depth.info.host_wall);
        let mut write = |channel: u16, data: &[u8]| {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: report.messages as u32,
                log_time: nanos,
                publish_time: nanos,
            };
            report.messages += 1;
            writer
                .write_to_known_channel(&header, data)
                .map_err(mcap_error)
        };
        if !wrote_transforms {
            buffer.clear();
            ros2::tf_message(&mut buffer, &camera_frame_poses(calib, &frames), nanos);
            write(channels.tf_static, &buffer)?;
            wrote_transforms = true;
        }
        let p = &capture.products;
        for (channel, camera, frame_id) in [
            (channels.depth_info, &calib.depth_camera, &frames.depth),
            (channels.rgb_info, &calib.rgb_camera, &frames.rgb),
        ] {
            buffer.clear();
            ros2::camera_info(&mut buffer, camera, frame_id, nanos);
            write(channel, &buffer)?;
        }
        if let Some(depth) = p.metric_depth.get() {
            buffer.clear();
            ros2::depth_image(&mut buffer, depth, &frames.depth, nanos);
            write(channels.depth, &buffer)?;
        }
        if let Some(registered) = p.registered_depth.get() {
            buffer.clear();
            ros2::depth_image(&mut buffer, registered, &frames.rgb, nanos);
            write(channels.registered, &buffer)?;
        }
        if let Some(rgb) = p.rgb.get() {
            buffer.clear();
            ros2::rgb_image(&mut buffer, rgb, &frames.rgb, nanos);
            write(channels.rgb, &buffer)?;
        }
        // The table pass made the points; the pinhole one leaves them in the organized cloud.
        let made = p.points.get().map(|points| &**points);
        let points = match (made, p.cloud.get()) {
            (Some(points), _) => Some(points),
            (None, Some(cloud)) => {
                from_cloud.fill_from(cloud);
                Some(&from_cloud)
            }
            (None, None) => None,
        };
        if let Some(points) = points {
            buffer.clear();
            ros2::point_cloud2(&mut buffer, points, &frames.depth, nanos);
            write(channels.points, &buffer)?;
        }
        report.captures += 1;
        match progress(report.captures) {
            Progress::Continue => Ok(true),
            Progress::Stop => Err(ExportError::Interrupted),
        }
    })?;
    if report.captures == 0 {
        return Err(ExportError::Content {
            path: input.to_path_buf(),
            problem: "has no capture to export".into(),
        });
    }
    writer.finish().map_err(mcap_error)?;
    let file = writer
        .into_inner()
        .into_inner()
        .map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(&io)?;
    pending.commit()?;
    report.skipped = seen.skipped;
    Ok(report)
}
