//! The channels of a kinectd recording: topic names, frame ids, and kinectd's own protobuf
//! messages with their descriptors. Foxglove's well-known messages come from the `foxglove`
//! crate; the layout is documented in docs/recording.md.

use crate::calib::device::{
    CalibrationReadError, DeviceCalibration, PadInfo, RegistrationInfo, ZeroPlaneInfo,
};
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// Raw depth payloads exactly as the device delivered them (`kinectd.RawFrame`).
pub const TOPIC_DEPTH_RAW: &str = "/kinect/depth/raw";
/// Raw video payloads (Bayer, IR, UYVY, or RGB for recordings that only had RGB).
pub const TOPIC_VIDEO_RAW: &str = "/kinect/video/raw";
/// What the device reported about itself at open (`kinectd.DeviceCalibration`).
pub const TOPIC_DEVICE_CALIBRATION: &str = "/kinect/calibration/device";
/// The calibration the pipeline applied, as kinectd TOML (`kinectd.AppliedCalibration`).
pub const TOPIC_APPLIED_CALIBRATION: &str = "/kinect/calibration/applied";
/// Metric depth on the depth camera's grid (`foxglove.RawImage`, `32FC1` metres, NaN = none).
pub const TOPIC_DEPTH_IMAGE: &str = "/kinect/depth/image";
/// Unpacked 11-bit disparity (`foxglove.RawImage`, `mono16`), viewable where the raw frame is not.
pub const TOPIC_DISPARITY_IMAGE: &str = "/kinect/depth/disparity";
/// The Bayer mosaic as delivered (`foxglove.RawImage`, `bayer_grbg8`).
pub const TOPIC_BAYER_IMAGE: &str = "/kinect/video/bayer";
/// Metric depth in millimetres (`foxglove.RawImage`, `16UC1`, 0 = none).
pub const TOPIC_DEPTH_IMAGE_MM: &str = "/kinect/depth/image_mm";
/// Colour as JPEG (`foxglove.CompressedImage`).
pub const TOPIC_RGB_COMPRESSED: &str = "/kinect/rgb/compressed";
/// The coloured cloud, every fourth row and column (`foxglove.PointCloud`).
pub const TOPIC_POINTS_DECIMATED: &str = "/kinect/points/decimated";
/// The organized coloured cloud: one point per depth pixel in row-major order, NaN where there
/// is no depth (PCL's and ROS's organized clouds), for clients that index points by pixel.
pub const TOPIC_POINTS_ORGANIZED: &str = "/kinect/points/organized";
/// Metric depth on the RGB camera's grid (`foxglove.RawImage`, `32FC1`).
pub const TOPIC_REGISTERED_DEPTH_IMAGE: &str = "/kinect/depth_registered/image";
/// Colour (`foxglove.RawImage`, `rgb8`).
pub const TOPIC_RGB_IMAGE: &str = "/kinect/rgb/image";
/// `foxglove.CameraCalibration` of the depth (IR) camera.
pub const TOPIC_DEPTH_CAMERA_INFO: &str = "/kinect/depth/camera_info";
/// `foxglove.CameraCalibration` of the RGB camera.
pub const TOPIC_RGB_CAMERA_INFO: &str = "/kinect/rgb/camera_info";
/// `foxglove.FrameTransform`s: depth → RGB, and world/base → camera when known.
pub const TOPIC_TF: &str = "/tf";
/// Coloured points in the depth camera frame (`foxglove.PointCloud`: x y z f32, rgba u8).
pub const TOPIC_POINTS: &str = "/kinect/points";
/// Tilt motor and accelerometer readings (JSON, `kinectd.MotorState`).
pub const TOPIC_MOTOR: &str = "/kinect/motor";
/// Device and pipeline status once a second (JSON: rates, drops, accelerometer, tilt).
pub const TOPIC_STATUS: &str = "/kinect/status";
/// Measurements made live: regions of the run's options on every frame, and clients'
/// requests (JSON, `kinectd.Measurement`).
pub const TOPIC_MEASUREMENTS: &str = "/kinect/measurements";
/// The measured shapes as markers (`foxglove.SceneUpdate`, in the depth optical frame).
pub const TOPIC_MEASUREMENT_MARKERS: &str = "/kinect/measurements/markers";
/// True depth of synthetic recordings (`foxglove.RawImage`, `32FC1` metres).
pub const TOPIC_GROUND_TRUTH_DEPTH: &str = "/groundtruth/depth";

/// The camera's name unless `--camera-name` gives another: its frames are `camera_link`,
/// `camera_depth_optical_frame` and `camera_rgb_optical_frame`, as ROS camera drivers name
/// them.
pub const DEFAULT_CAMERA_NAME: &str = "camera";

/// One camera's frame ids, named after the camera as ROS drivers do: the body frame
/// `<name>_link` (REP 103: x forward, y left, z up; `--camera-pose` places it on the robot)
/// and under it the optical frames `<name>_depth_optical_frame` and
/// `<name>_rgb_optical_frame` (x right, y down, z forward).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraFrames {
    pub name: String,
    pub link: String,
    pub depth: String,
    pub rgb: String,
}

impl CameraFrames {
    /// The frames of the camera `name`: a ROS name (a letter, then letters, digits and
    /// underscores).
    pub fn named(name: &str) -> Result<CameraFrames, String> {
        let mut chars = name.chars();
        let valid = chars.next().is_some_and(|c| c.is_ascii_alphabetic())
            && chars.all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !valid {
            return Err(format!(
                "`{name}` is not a camera name: a letter, then letters, digits and underscores"
            ));
        }
        Ok(CameraFrames {
            name: name.to_string(),
            link: format!("{name}_link"),
            depth: format!("{name}_depth_optical_frame"),
            rgb: format!("{name}_rgb_optical_frame"),
        })
    }

    /// Whether `parent` → `child` is one of the transforms a header holds for some camera
    /// (link → depth optical, depth optical → RGB optical, base_link → link).
    pub fn is_header_pair(parent: &str, child: &str) -> bool {
        let camera = |frame: &str, suffix: &str| {
            frame
                .strip_suffix(suffix)
                .map(str::to_string)
                .filter(|n| CameraFrames::named(n).is_ok())
        };
        let same = |a: Option<String>, b: Option<String>| a.is_some() && a == b;
        same(
            camera(parent, "_link"),
            camera(child, "_depth_optical_frame"),
        ) || same(
            camera(parent, "_depth_optical_frame"),
            camera(child, "_rgb_optical_frame"),
        ) || (parent == FRAME_BASE && camera(child, "_link").is_some())
    }
}

impl Default for CameraFrames {
    fn default() -> CameraFrames {
        CameraFrames::named(DEFAULT_CAMERA_NAME).expect("the default name is valid")
    }
}
/// The robot's base frame (ROS REP 105), when the camera's pose on the robot is configured.
pub const FRAME_BASE: &str = "base_link";
/// The frame dataset ground-truth poses are given in (TUM's motion-capture origin).
pub const FRAME_WORLD: &str = "world";

/// The MCAP profile field: none of the ROS profiles apply (messages are protobuf and JSON).
pub const PROFILE: &str = "";
/// Name of the metadata record describing the recording.
pub const METADATA_NAME: &str = "kinectd";
/// The key of the `kinectd` metadata record that names the camera (its frame ids' prefix).
/// A metadata record marking where a looped replay started its recording again: its
/// `log_time_ns` (the new pass's first log time) and `pass` (2 for the second). Frames on
/// either side of it are not a timing gap.
pub const METADATA_LOOP_RESTART: &str = "kinectd.loop_restart";
pub const METADATA_CAMERA_NAME: &str = "camera_name";

pub const SCHEMA_RAW_FRAME: &str = "kinectd.RawFrame";
pub const SCHEMA_DEVICE_CALIBRATION: &str = "kinectd.DeviceCalibration";
pub const SCHEMA_APPLIED_CALIBRATION: &str = "kinectd.AppliedCalibration";
pub const SCHEMA_STATUS: &str = "kinectd.Status";
pub const SCHEMA_MOTOR: &str = "kinectd.MotorState";
pub const SCHEMA_MEASUREMENT: &str = "kinectd.Measurement";

/// One raw frame of either stream. Field numbers are part of the recording format.
#[derive(Clone, PartialEq, prost::Message)]
pub struct RawFrameMessage {
    #[prost(string, tag = "1")]
    pub frame_id: String,
    /// `packed11`, `packed10`, `unpacked11`, `metric_u16`, `metric_f32` for depth;
    /// `bayer_grbg`, `ir10_packed`, `ir8`, `uyvy`, `rgb8` for video.
    #[prost(string, tag = "2")]
    pub format: String,
    #[prost(uint32, tag = "3")]
    pub width: u32,
    #[prost(uint32, tag = "4")]
    pub height: u32,
    #[prost(uint32, tag = "5")]
    pub fps: u32,
    /// The sensor's 60 MHz clock at end of frame.
    #[prost(uint32, tag = "6")]
    pub device_timestamp: u32,
    #[prost(uint64, tag = "7")]
    pub sequence: u64,
    /// Host monotonic clock at arrival, nanoseconds since the source started.
    #[prost(uint64, tag = "8")]
    pub host_monotonic_ns: u64,
    /// Host wall clock at arrival, nanoseconds since the Unix epoch.
    #[prost(uint64, tag = "9")]
    pub host_wall_ns: u64,
    /// The device timestamp on the host monotonic clock, when tracked.
    #[prost(bool, tag = "10")]
    pub has_host_estimate: bool,
    #[prost(uint64, tag = "11")]
    pub host_estimate_ns: u64,
    /// Frames of this stream the transport lost since the previous recorded one.
    #[prost(uint64, tag = "12")]
    pub dropped_before: u64,
    /// For `metric_u16`: units per metre (1000 = mm, 5000 = TUM).
    #[prost(uint32, tag = "13")]
    pub units_per_metre: u32,
    /// For depth: the sequence number of the video frame it was paired with.
    #[prost(bool, tag = "14")]
    pub has_paired_video: bool,
    #[prost(uint64, tag = "15")]
    pub paired_video_sequence: u64,
    /// The payload, byte for byte as delivered.
    #[prost(bytes = "vec", tag = "16")]
    pub payload: Vec<u8>,
    /// Where the frame came from (`live:SERIAL`, `fakenect:DIR`, …).
    #[prost(string, tag = "17")]
    pub source: String,
}

/// The calibration a device reports at open, as the firmware encodes it.
#[derive(Clone, PartialEq, prost::Message)]
pub struct DeviceCalibrationMessage {
    #[prost(string, tag = "1")]
    pub model: String,
    #[prost(string, tag = "2")]
    pub serial: String,
    /// GET_VERSION reply words.
    #[prost(uint32, repeated, tag = "3")]
    pub firmware_words: Vec<u32>,
    /// The registration block (`reg_info`, 29 little-endian i32) as the firmware lays it out.
    #[prost(bytes = "vec", tag = "4")]
    pub registration_info: Vec<u8>,
    #[prost(uint32, tag = "5")]
    pub pad_start_lines: u32,
    #[prost(uint32, tag = "6")]
    pub pad_end_lines: u32,
    #[prost(uint32, tag = "7")]
    pub pad_cropping_lines: u32,
    #[prost(uint32, tag = "8")]
    pub const_shift: u32,
    #[prost(float, tag = "9")]
    pub emitter_distance_cm: f32,
    #[prost(float, tag = "10")]
    pub rgb_distance_cm: f32,
    #[prost(float, tag = "11")]
    pub reference_distance_mm: f32,
    #[prost(float, tag = "12")]
    pub reference_pixel_size_mm: f32,
}

impl DeviceCalibrationMessage {
    /// The calibration a recording or a fakenect `device.json` keeps for its device, checked
    /// as the device's own replies are (a registration block of 29 values, a usable zero
    /// plane), so a damaged record is refused rather than registering with garbage.
    pub fn device_calibration(&self) -> Result<DeviceCalibration, CalibrationReadError> {
        let record = self;
        let small = |item: &'static str, value: u32| {
            u16::try_from(value).map_err(|_| CalibrationReadError::OutOfRange { item, value })
        };
        let zero_plane = ZeroPlaneInfo {
            emitter_distance_cm: record.emitter_distance_cm,
            rgb_distance_cm: record.rgb_distance_cm,
            reference_distance_mm: record.reference_distance_mm,
            reference_pixel_size_mm: record.reference_pixel_size_mm,
        };
        zero_plane.check()?;
        Ok(DeviceCalibration {
            registration: RegistrationInfo::parse(&record.registration_info)?,
            pad: PadInfo {
                start_lines: small("pad start lines", record.pad_start_lines)?,
                end_lines: small("pad end lines", record.pad_end_lines)?,
                cropping_lines: small("pad cropping lines", record.pad_cropping_lines)?,
            },
            const_shift: small("const shift", record.const_shift)?,
            zero_plane,
        })
    }
}

impl DeviceCalibrationMessage {
    /// The firmware words as hex, the way `kinectd info` shows them.
    pub fn firmware_text(&self) -> String {
        self.firmware_words
            .iter()
            .map(|w| format!("{w:04x}"))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// The calibration the pipeline used, in kinectd's TOML format (config/calibration.toml).
#[derive(Clone, PartialEq, prost::Message)]
pub struct AppliedCalibrationMessage {
    #[prost(string, tag = "1")]
    pub format: String,
    #[prost(string, tag = "2")]
    pub toml: String,
    #[prost(string, tag = "3")]
    pub origin: String,
}

fn field(name: &str, number: i32, ty: Type, repeated: bool) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_string()),
        number: Some(number),
        label: Some(if repeated {
            Label::Repeated
        } else {
            Label::Optional
        } as i32),
        r#type: Some(ty as i32),
        json_name: Some(name.to_string()),
        ..Default::default()
    }
}

/// A serialized `FileDescriptorSet` holding one proto3 message in package `kinectd`, what MCAP
/// expects as the schema data of a protobuf channel.
fn descriptor_set(file: &str, message: &str, fields: Vec<FieldDescriptorProto>) -> Vec<u8> {
    let set = FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some(file.to_string()),
            package: Some("kinectd".to_string()),
            message_type: vec![DescriptorProto {
                name: Some(message.to_string()),
                field: fields,
                ..Default::default()
            }],
            syntax: Some("proto3".to_string()),
            ..Default::default()
        }],
    };
    prost::Message::encode_to_vec(&set)
}

pub fn raw_frame_descriptor() -> Vec<u8> {
    use Type::*;
    descriptor_set(
        "kinectd/RawFrame.proto",
        "RawFrame",
        vec![
            field("frame_id", 1, String, false),
            field("format", 2, String, false),
            field("width", 3, Uint32, false),
            field("height", 4, Uint32, false),
            field("fps", 5, Uint32, false),
            field("device_timestamp", 6, Uint32, false),
            field("sequence", 7, Uint64, false),
            field("host_monotonic_ns", 8, Uint64, false),
            field("host_wall_ns", 9, Uint64, false),
            field("has_host_estimate", 10, Bool, false),
            field("host_estimate_ns", 11, Uint64, false),
            field("dropped_before", 12, Uint64, false),
            field("units_per_metre", 13, Uint32, false),
            field("has_paired_video", 14, Bool, false),
            field("paired_video_sequence", 15, Uint64, false),
            field("payload", 16, Bytes, false),
            field("source", 17, String, false),
        ],
    )
}

pub fn device_calibration_descriptor() -> Vec<u8> {
    use Type::*;
    descriptor_set(
        "kinectd/DeviceCalibration.proto",
        "DeviceCalibration",
        vec![
            field("model", 1, String, false),
            field("serial", 2, String, false),
            field("firmware_words", 3, Uint32, true),
            field("registration_info", 4, Bytes, false),
            field("pad_start_lines", 5, Uint32, false),
            field("pad_end_lines", 6, Uint32, false),
            field("pad_cropping_lines", 7, Uint32, false),
            field("const_shift", 8, Uint32, false),
            field("emitter_distance_cm", 9, Float, false),
            field("rgb_distance_cm", 10, Float, false),
            field("reference_distance_mm", 11, Float, false),
            field("reference_pixel_size_mm", 12, Float, false),
        ],
    )
}

pub fn applied_calibration_descriptor() -> Vec<u8> {
    use Type::*;
    descriptor_set(
        "kinectd/AppliedCalibration.proto",
        "AppliedCalibration",
        vec![
            field("format", 1, String, false),
            field("toml", 2, String, false),
            field("origin", 3, String, false),
        ],
    )
}

/// JSON Schema of the status channel.
pub const STATUS_JSON_SCHEMA: &str = r#"{
  "title": "kinectd.Status",
  "type": "object",
  "properties": {
    "elapsed_s": {"type": "number", "description": "log time since the first capture"},
    "captures": {"type": "integer"},
    "depth_fps": {"type": "number"},
    "video_fps": {"type": "number"},
    "device": {"type": "string", "enum": ["waiting", "streaming", "stalled", "unplugged", "ended"], "description": "what the source is doing: waiting for its first capture, streaming, stalled (it streamed and sent nothing for a second), unplugged (the Kinect is gone; waiting for it to come back), ended"},
    "dropped_by_source": {"type": "integer", "description": "frames the source skipped so far"},
    "dropped_by_chain": {"type": "integer", "description": "captures recorded but not processed or published: the chain was behind a live source"},
    "dropped_by_pipeline": {"type": "integer", "description": "captures neither processed nor recorded: the queue to the chain was full"},
    "dropped_by_recorder": {"type": "integer", "description": "captures not written because the disk was behind"},
    "not_recorded_below_reserve": {"type": "integer", "description": "captures not written because the disk was down to --record-min-free"},
    "recording": {"type": "object", "description": "the recording: state recording, failed (with the reason; nothing more is written) or off; its path and size on the disk", "properties": {"state": {"type": "string", "enum": ["recording", "failed", "off"]}, "path": {"type": "string"}, "file_bytes": {"type": "integer"}, "reason": {"type": "string"}}, "required": ["state"]},
    "free_disk_bytes": {"type": ["integer", "null"], "description": "free space on the disk recordings go to (null: not known)"},
    "chain_ms": {"type": "number", "description": "the chain's time for the latest capture"},
    "latency_ms": {"type": "number", "description": "the latest capture's time from the source handing it over to the recorder and the live publisher having it"},
    "subscribers": {"type": "integer", "description": "clients of the live stream"},
    "live_heavy_dropped": {"type": "integer", "description": "images and clouds slow clients missed (replaced by newer ones)"},
    "live_captures_skipped": {"type": "integer", "description": "captures the live publisher skipped (newer ones came first)"},
    "live_small_dropped": {"type": "integer", "description": "status and motor messages the live publisher could not queue"},
    "zenoh_keys_subscribed": {"type": "integer", "description": "this Kinect's Zenoh keys some subscriber matches"},
    "zenoh_captures_skipped": {"type": "integer", "description": "captures the Zenoh publisher skipped (newer ones came first)"},
    "zenoh_small_dropped": {"type": "integer", "description": "status and motor messages the Zenoh publisher could not queue"},
    "ros2_bag_dropped": {"type": "integer", "description": "captures not written to the --record-ros2 bag"}
  },
  "required": ["elapsed_s", "captures", "depth_fps", "video_fps", "device", "dropped_by_source", "dropped_by_chain", "dropped_by_pipeline", "dropped_by_recorder", "recording"]
}"#;

/// JSON Schema of the measurements channel: one message per task and measured capture, the
/// task's results as `kinectd measure --json` gives them (docs/measure.md).
pub const MEASUREMENT_JSON_SCHEMA: &str = r#"{
  "title": "kinectd.Measurement",
  "type": "object",
  "properties": {
    "sequence": {"type": "integer", "description": "the measured capture's depth frame number"},
    "log_time_ns": {"type": "integer"},
    "frame_id": {"type": "string", "description": "the frame of every point and plane (the depth optical frame)"},
    "origin": {"type": "string", "enum": ["config", "request"], "description": "a region of the run's options, or a client's /kinectd/measure request"},
    "task": {"type": "string", "enum": ["polygons", "planes", "boxes"]},
    "index": {"type": "integer", "description": "which of the run's tasks (origin config)"},
    "polygons": {"type": "array", "items": {"type": "object"}},
    "angles_deg": {"type": "array", "items": {"type": "object"}},
    "distances_m": {"type": "array", "items": {"type": "object"}},
    "planes": {"type": "array", "items": {"type": "object"}},
    "support_plane": {"type": "object"},
    "boxes": {"type": "array", "items": {"type": "object"}}
  },
  "required": ["sequence", "log_time_ns", "frame_id", "origin", "task"]
}"#;

/// JSON Schema of the motor channel: the raw reading as libfreenect's
/// `freenect_raw_tilt_state` holds it, and the same in SI units.
pub const MOTOR_JSON_SCHEMA: &str = r#"{
  "title": "kinectd.MotorState",
  "type": "object",
  "properties": {
    "device_timestamp": {"type": "integer", "description": "device clock of the frame being delivered when read"},
    "accelerometer_raw": {"type": "array", "items": {"type": "integer"}, "description": "x y z counts, 819 per g"},
    "accelerometer_m_s2": {"type": "array", "items": {"type": "number"}},
    "tilt_raw": {"type": "integer", "description": "motor angle in half degrees"},
    "tilt_deg": {"type": "number"},
    "tilt_status": {"type": "integer", "description": "0 stopped, 1 at limit, 4 moving"},
    "pitch_deg": {"type": "number", "description": "camera pitch from gravity, positive looking up"},
    "roll_deg": {"type": "number", "description": "camera roll from gravity, positive with the right side down"}
  },
  "required": ["device_timestamp", "accelerometer_raw", "tilt_raw", "tilt_status"]
}"#;

/// The motor message for a reading.
pub fn motor_json(
    device_timestamp: u32,
    state: &crate::frame::events::TiltState,
) -> serde_json::Value {
    use crate::frame::events::{ACCELEROMETER_COUNTS_PER_G, STANDARD_GRAVITY};
    let a = state.accelerometer;
    serde_json::json!({
        "device_timestamp": device_timestamp,
        "accelerometer_raw": [a[0], a[1], a[2]],
        "accelerometer_m_s2": a.map(|c| f64::from(c) / ACCELEROMETER_COUNTS_PER_G * STANDARD_GRAVITY),
        "tilt_raw": state.tilt_angle,
        "tilt_deg": f64::from(state.tilt_angle) / 2.0,
        "tilt_status": state.tilt_status,
        "pitch_deg": crate::frame::events::pitch_from_gravity_deg(a),
        "roll_deg": crate::frame::events::roll_from_gravity_deg(a),
    })
}

/// The reading of a motor message.
pub fn motor_from_json(v: &serde_json::Value) -> Option<(u32, crate::frame::events::TiltState)> {
    let a = v.get("accelerometer_raw")?.as_array()?;
    let axis = |k: usize| -> Option<i16> { a.get(k)?.as_i64()?.try_into().ok() };
    Some((
        v.get("device_timestamp")?.as_u64()?.try_into().ok()?,
        crate::frame::events::TiltState {
            accelerometer: [axis(0)?, axis(1)?, axis(2)?],
            tilt_angle: v.get("tilt_raw")?.as_i64()?.try_into().ok()?,
            tilt_status: v.get("tilt_status")?.as_i64()?.try_into().ok()?,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn descriptor_names_every_field_of_the_raw_frame_message() {
        let set = FileDescriptorSet::decode(raw_frame_descriptor().as_slice()).unwrap();
        let fields = &set.file[0].message_type[0].field;
        assert_eq!(fields.len(), 17);
        let sample = RawFrameMessage {
            payload: vec![1, 2, 3],
            sequence: 7,
            ..Default::default()
        };
        // Every tag the message encodes is declared in the descriptor.
        let bytes = sample.encode_to_vec();
        let decoded = RawFrameMessage::decode(bytes.as_slice()).unwrap();
        assert_eq!(decoded, sample);
        let numbers: Vec<i32> = fields.iter().map(|f| f.number.unwrap()).collect();
        assert_eq!(numbers, (1..=17).collect::<Vec<_>>());
    }
}
