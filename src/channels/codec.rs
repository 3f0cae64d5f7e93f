//! Conversions between kinectd's frame types and the recorded messages: raw frames both ways
//! (replay must rebuild exactly what was captured), products and calibration one way into
//! Foxglove's well-known messages.

use std::time::{Duration, SystemTime};

use foxglove::messages::{
    packed_element_field::NumericType, CameraCalibration, FrameTransform, PackedElementField,
    PointCloud as FoxglovePointCloud, Pose, Quaternion, RawImage, Timestamp, Vector3,
};
use nalgebra::Isometry3;
use prost::Message;
use thiserror::Error;

use crate::calib::camera::PinholeCamera;
use crate::calib::KinectCalibration;
use crate::channels::schema::{self, CameraFrames, RawFrameMessage};
use crate::frame::image::{DepthImage, RgbImage};
use crate::frame::pointcloud::{PointCloud, WireCloud};
use crate::frame::{
    DepthFormat, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, Resolution, SourceId,
    VideoFormat, VideoMode,
};

#[derive(Debug, Error, PartialEq)]
pub enum DecodeError {
    #[error("unknown {stream} format `{format}`")]
    UnknownFormat {
        stream: &'static str,
        format: String,
    },
    #[error(
        "{stream} frame {width}x{height} `{format}` needs {expected} payload bytes, has {got}"
    )]
    PayloadLength {
        stream: &'static str,
        format: String,
        width: u32,
        height: u32,
        expected: usize,
        got: usize,
    },
    #[error("{stream} frame has an implausible size {width}x{height}")]
    Size {
        stream: &'static str,
        width: u32,
        height: u32,
    },
    #[error("metric_u16 depth without units_per_metre")]
    NoUnits,
    #[error("not a {schema} message: {message}")]
    Protobuf {
        schema: &'static str,
        message: String,
    },
}

/// Nanoseconds since the Unix epoch (0 before it).
pub fn unix_nanos(t: SystemTime) -> u64 {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_nanos().min(u128::from(u64::MAX)) as u64)
        .unwrap_or(0)
}

pub fn timestamp(nanos: u64) -> Timestamp {
    let sec = (nanos / 1_000_000_000).min(u64::from(u32::MAX)) as u32;
    Timestamp::new(sec, (nanos % 1_000_000_000) as u32)
}

/// A timestamp's nanoseconds since the Unix epoch.
pub fn nanos_of(t: &Timestamp) -> u64 {
    u64::from(t.sec()) * 1_000_000_000 + u64::from(t.nsec())
}

pub fn depth_format_name(format: DepthFormat) -> &'static str {
    match format {
        DepthFormat::Packed11 => "packed11",
        DepthFormat::Packed10 => "packed10",
        DepthFormat::Unpacked11 => "unpacked11",
        DepthFormat::Unpacked10 => "unpacked10",
        DepthFormat::MetricU16 { .. } => "metric_u16",
        DepthFormat::MetricF32 => "metric_f32",
    }
}

pub fn video_format_name(format: VideoFormat) -> &'static str {
    match format {
        VideoFormat::BayerGrbg => "bayer_grbg",
        VideoFormat::Ir10Packed => "ir10_packed",
        VideoFormat::Ir8 => "ir8",
        VideoFormat::Uyvy => "uyvy",
        VideoFormat::Rgb8 => "rgb8",
    }
}

fn info_fields(info: &FrameInfo, frame_id: &str, m: &mut RawFrameMessage) {
    m.frame_id = frame_id.to_string();
    m.device_timestamp = info.device_timestamp;
    m.sequence = info.sequence;
    m.host_monotonic_ns = info.host_monotonic.as_nanos().min(u128::from(u64::MAX)) as u64;
    m.host_wall_ns = unix_nanos(info.host_wall);
    m.has_host_estimate = info.host_estimate.is_some();
    m.host_estimate_ns = info
        .host_estimate
        .map(|d| d.as_nanos().min(u128::from(u64::MAX)) as u64)
        .unwrap_or(0);
    m.source = info.source.to_string();
}

/// Appends the `kinectd.RawFrame` encoding of `header` with `payload` and `source` to `out`:
/// the same bytes prost gives for the whole message (fields in tag order, empty ones left
/// out), with the payload copied once, straight from the frame.
fn encode_raw_frame(mut header: RawFrameMessage, payload: &Vec<u8>, out: &mut Vec<u8>) {
    let source = std::mem::take(&mut header.source);
    header.payload.clear();
    out.reserve(header.encoded_len() + payload.len() + source.len() + 16);
    header.encode(out).expect("a Vec grows to fit any message");
    if !payload.is_empty() {
        prost::encoding::bytes::encode(16, payload, out);
    }
    if !source.is_empty() {
        prost::encoding::string::encode(17, &source, out);
    }
}

/// Appends a depth frame's `kinectd.RawFrame` message to `out`.
pub fn encode_depth(
    frame: &RawDepthFrame,
    frame_id: &str,
    paired_video: Option<u64>,
    dropped_before: u64,
    out: &mut Vec<u8>,
) {
    let mut m = RawFrameMessage {
        format: depth_format_name(frame.mode.format).to_string(),
        width: frame.mode.resolution.width,
        height: frame.mode.resolution.height,
        fps: frame.mode.fps,
        units_per_metre: match frame.mode.format {
            DepthFormat::MetricU16 { units_per_metre } => units_per_metre,
            _ => 0,
        },
        has_paired_video: paired_video.is_some(),
        paired_video_sequence: paired_video.unwrap_or(0),
        dropped_before,
        ..Default::default()
    };
    info_fields(&frame.info, frame_id, &mut m);
    encode_raw_frame(m, &frame.payload, out);
}

/// Appends a video frame's `kinectd.RawFrame` message to `out`.
pub fn encode_video(frame: &RawVideoFrame, frame_id: &str, dropped_before: u64, out: &mut Vec<u8>) {
    let mut m = RawFrameMessage {
        format: video_format_name(frame.mode.format).to_string(),
        width: frame.mode.resolution.width,
        height: frame.mode.resolution.height,
        fps: frame.mode.fps,
        dropped_before,
        ..Default::default()
    };
    info_fields(&frame.info, frame_id, &mut m);
    encode_raw_frame(m, &frame.payload, out);
}

fn check_size(stream: &'static str, width: u32, height: u32) -> Result<Resolution, DecodeError> {
    // Kinect v1 modes top out at 1280x1024; anything far beyond is a damaged record.
    if width == 0 || height == 0 || width > 4096 || height > 4096 {
        return Err(DecodeError::Size {
            stream,
            width,
            height,
        });
    }
    Ok(Resolution { width, height })
}

fn info_from(m: &RawFrameMessage) -> FrameInfo {
    FrameInfo {
        device_timestamp: m.device_timestamp,
        sequence: m.sequence,
        host_monotonic: Duration::from_nanos(m.host_monotonic_ns),
        host_wall: SystemTime::UNIX_EPOCH + Duration::from_nanos(m.host_wall_ns),
        host_estimate: m
            .has_host_estimate
            .then(|| Duration::from_nanos(m.host_estimate_ns)),
        source: SourceId::new(&m.source),
    }
}

fn check_payload(
    stream: &'static str,
    m: &RawFrameMessage,
    expected: usize,
) -> Result<(), DecodeError> {
    if m.payload.len() != expected {
        return Err(DecodeError::PayloadLength {
            stream,
            format: m.format.clone(),
            width: m.width,
            height: m.height,
            expected,
            got: m.payload.len(),
        });
    }
    Ok(())
}

pub fn decode_depth(m: RawFrameMessage) -> Result<RawDepthFrame, DecodeError> {
    let resolution = check_size("depth", m.width, m.height)?;
    let format = match m.format.as_str() {
        "packed11" => DepthFormat::Packed11,
        "packed10" => DepthFormat::Packed10,
        "unpacked11" => DepthFormat::Unpacked11,
        "unpacked10" => DepthFormat::Unpacked10,
        "metric_u16" if m.units_per_metre == 0 => return Err(DecodeError::NoUnits),
        "metric_u16" => DepthFormat::MetricU16 {
            units_per_metre: m.units_per_metre,
        },
        "metric_f32" => DepthFormat::MetricF32,
        other => {
            return Err(DecodeError::UnknownFormat {
                stream: "depth",
                format: other.to_string(),
            })
        }
    };
    check_payload("depth", &m, format.frame_bytes(resolution))?;
    let info = info_from(&m);
    Ok(RawDepthFrame {
        mode: DepthMode {
            resolution,
            format,
            fps: m.fps,
        },
        payload: m.payload,
        info,
    })
}

pub fn decode_video(m: RawFrameMessage) -> Result<RawVideoFrame, DecodeError> {
    let resolution = check_size("video", m.width, m.height)?;
    let format = match m.format.as_str() {
        "bayer_grbg" => VideoFormat::BayerGrbg,
        "ir10_packed" => VideoFormat::Ir10Packed,
        "ir8" => VideoFormat::Ir8,
        "uyvy" => VideoFormat::Uyvy,
        "rgb8" => VideoFormat::Rgb8,
        other => {
            return Err(DecodeError::UnknownFormat {
                stream: "video",
                format: other.to_string(),
            })
        }
    };
    check_payload("video", &m, format.frame_bytes(resolution))?;
    let info = info_from(&m);
    Ok(RawVideoFrame {
        mode: VideoMode {
            resolution,
            format,
            fps: m.fps,
        },
        payload: m.payload,
        info,
    })
}

/// Metric depth as a `32FC1` image (metres, NaN where there is none).
pub fn depth_image(image: &DepthImage, frame_id: &str, nanos: u64) -> RawImage {
    let mut data = Vec::with_capacity(image.metres.len() * 4);
    for z in &image.metres {
        data.extend_from_slice(&z.to_le_bytes());
    }
    RawImage {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        width: image.width as u32,
        height: image.height as u32,
        encoding: "32FC1".to_string(),
        step: image.width as u32 * 4,
        data: data.into(),
    }
}

pub fn rgb_image(image: &RgbImage, frame_id: &str, nanos: u64) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        width: image.width as u32,
        height: image.height as u32,
        encoding: "rgb8".to_string(),
        step: image.width as u32 * 3,
        data: image.data.clone().into(),
    }
}

fn protobuf(schema: &'static str) -> impl FnOnce(prost::DecodeError) -> DecodeError {
    move |e| DecodeError::Protobuf {
        schema,
        message: e.to_string(),
    }
}

/// A recorded `/kinect/depth/raw` message: the frame and the sequence number of the video
/// frame it was captured with.
pub fn depth_from_message(data: &[u8]) -> Result<(RawDepthFrame, Option<u64>), DecodeError> {
    let m = RawFrameMessage::decode(data).map_err(protobuf(schema::SCHEMA_RAW_FRAME))?;
    let paired = m.has_paired_video.then_some(m.paired_video_sequence);
    Ok((decode_depth(m)?, paired))
}

/// A recorded `/kinect/video/raw` message.
pub fn video_from_message(data: &[u8]) -> Result<RawVideoFrame, DecodeError> {
    decode_video(RawFrameMessage::decode(data).map_err(protobuf(schema::SCHEMA_RAW_FRAME))?)
}

/// An image's rows without their padding, checked against its size and step.
fn image_rows(
    stream: &'static str,
    image: &RawImage,
    bytes_per_pixel: usize,
) -> Result<(Resolution, Vec<u8>), DecodeError> {
    let resolution = check_size(stream, image.width, image.height)?;
    let row = image.width as usize * bytes_per_pixel;
    let step = image.step as usize;
    let h = image.height as usize;
    if step < row || image.data.len() < step * (h - 1) + row {
        return Err(DecodeError::PayloadLength {
            stream,
            format: image.encoding.clone(),
            width: image.width,
            height: image.height,
            expected: step.max(row) * h,
            got: image.data.len(),
        });
    }
    let mut rows = Vec::with_capacity(row * h);
    for y in 0..h {
        rows.extend_from_slice(&image.data[y * step..y * step + row]);
    }
    Ok((resolution, rows))
}

/// Rebuilds a depth frame from a `32FC1` or `16UC1` (millimetre) image, for recordings that
/// hold only metric depth.
pub fn depth_from_image(image: &RawImage, info: FrameInfo) -> Result<RawDepthFrame, DecodeError> {
    let (format, bytes_per_pixel) = match image.encoding.as_str() {
        "32FC1" => (DepthFormat::MetricF32, 4),
        "16UC1" | "mono16" => (
            DepthFormat::MetricU16 {
                units_per_metre: 1000,
            },
            2,
        ),
        other => {
            return Err(DecodeError::UnknownFormat {
                stream: "depth image",
                format: other.to_string(),
            })
        }
    };
    let (resolution, payload) = image_rows("depth image", image, bytes_per_pixel)?;
    Ok(RawDepthFrame {
        mode: DepthMode {
            resolution,
            format,
            fps: 30,
        },
        payload,
        info,
    })
}

/// Rebuilds a video frame from an `rgb8` image, for recordings without raw video.
pub fn video_from_image(image: &RawImage, info: FrameInfo) -> Result<RawVideoFrame, DecodeError> {
    if image.encoding != "rgb8" {
        return Err(DecodeError::UnknownFormat {
            stream: "RGB image",
            format: image.encoding.clone(),
        });
    }
    let (resolution, payload) = image_rows("RGB image", image, 3)?;
    Ok(RawVideoFrame {
        mode: VideoMode {
            resolution,
            format: VideoFormat::Rgb8,
            fps: 30,
        },
        payload,
        info,
    })
}

/// A camera's `camera_info` matrices, row-major as ROS gives them: K (its intrinsics), R
/// (identity: the images are not rectified) and P = [K 0].
pub struct CameraMatrices {
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
}

impl CameraMatrices {
    pub fn of(camera: &PinholeCamera) -> CameraMatrices {
        let (fx, fy, cx, cy) = (camera.fx, camera.fy, camera.cx, camera.cy);
        CameraMatrices {
            k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        }
    }
}

/// The distortion model `camera_info` names; its coefficients are OpenCV's five.
pub const DISTORTION_MODEL: &str = "plumb_bob";

pub fn camera_calibration(camera: &PinholeCamera, frame_id: &str, nanos: u64) -> CameraCalibration {
    let m = CameraMatrices::of(camera);
    CameraCalibration {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        width: camera.width,
        height: camera.height,
        distortion_model: DISTORTION_MODEL.to_string(),
        d: camera.distortion.to_opencv().to_vec(),
        k: m.k.to_vec(),
        r: m.r.to_vec(),
        p: m.p.to_vec(),
    }
}

/// A transform giving the pose of `child` in `parent` (`parent_from_child`).
pub fn frame_transform(
    parent: &str,
    child: &str,
    parent_from_child: &Isometry3<f64>,
    nanos: u64,
) -> FrameTransform {
    let ([x, y, z], [qx, qy, qz, qw]) = pose_parts(parent_from_child);
    FrameTransform {
        timestamp: Some(timestamp(nanos)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    }
}

/// A pose as published: its translation (x, y, z) and rotation quaternion (x, y, z, w), with
/// no negative zeros (the rotation matrices' arithmetic leaves some, which readers then show
/// as `-0.0`).
pub fn pose_parts(pose: &Isometry3<f64>) -> ([f64; 3], [f64; 4]) {
    let plain = |v: f64| if v == 0.0 { 0.0 } else { v };
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    (
        [plain(t.x), plain(t.y), plain(t.z)],
        [plain(q.i), plain(q.j), plain(q.k), plain(q.w)],
    )
}

/// The RGB camera's pose in the depth camera frame.
/// The depth optical frame (x right, y down, z forward) in the camera's body frame (x forward,
/// y left, z up): optical z is body x, optical x is body −y, optical y is body −z.
pub fn link_from_optical() -> Isometry3<f64> {
    let rotation = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    Isometry3::from_parts(
        nalgebra::Translation3::identity(),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The camera's own frames as (parent, child, pose of child in parent): the depth optical
/// frame under the camera's link, and the RGB optical frame in the depth one.
pub fn camera_frame_poses<'a>(
    calib: &KinectCalibration,
    frames: &'a CameraFrames,
) -> [(&'a str, &'a str, Isometry3<f64>); 2] {
    [
        (&frames.link, &frames.depth, link_from_optical()),
        // depth_to_rgb maps depth-frame points into the RGB frame, i.e. rgb_from_depth; the
        // pose of the RGB frame in the depth frame is its inverse.
        (&frames.depth, &frames.rgb, calib.depth_to_rgb.inverse()),
    ]
}

/// Valid points, every `decimation`-th column and row, as x y z f32 + rgba u8 (16 bytes).
pub fn point_cloud(
    cloud: &PointCloud,
    decimation: usize,
    frame_id: &str,
    nanos: u64,
) -> FoxglovePointCloud {
    let step = decimation.max(1);
    let mut data = Vec::with_capacity(cloud.points.len() / (step * step) * 16);
    let (w, h) = (cloud.width.max(1), cloud.height.max(1));
    for y in (0..h).step_by(step) {
        for x in (0..w).step_by(step) {
            let p = &cloud.points[y * w + x];
            if !p.is_valid() {
                continue;
            }
            data.extend_from_slice(&p.x.to_le_bytes());
            data.extend_from_slice(&p.y.to_le_bytes());
            data.extend_from_slice(&p.z.to_le_bytes());
            data.extend_from_slice(&p.rgba);
        }
    }
    FoxglovePointCloud {
        data: data.into(),
        ..point_cloud_header(frame_id, nanos)
    }
}

/// A `foxglove.PointCloud` of x y z f32 and rgba u8 points in the depth frame, without data.
fn point_cloud_header(frame_id: &str, nanos: u64) -> FoxglovePointCloud {
    let f = |name: &str, offset: u32, ty: NumericType| PackedElementField {
        name: name.to_string(),
        offset,
        r#type: ty as i32,
    };
    FoxglovePointCloud {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        pose: Some(Pose {
            position: Some(Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        point_stride: 16,
        fields: vec![
            f("x", 0, NumericType::Float32),
            f("y", 4, NumericType::Float32),
            f("z", 8, NumericType::Float32),
            f("red", 12, NumericType::Uint8),
            f("green", 13, NumericType::Uint8),
            f("blue", 14, NumericType::Uint8),
            f("alpha", 15, NumericType::Uint8),
        ],
        data: Default::default(),
    }
}

/// A Foxglove message's protobuf encoding.
pub fn foxglove_bytes<T: foxglove::Encode>(message: &T) -> Vec<u8> {
    let mut out = Vec::new();
    foxglove_encode(message, &mut out);
    out
}

/// Appends a Foxglove message's protobuf encoding to `out`.
pub fn foxglove_encode<T: foxglove::Encode>(message: &T, out: &mut Vec<u8>) {
    out.reserve(message.encoded_len().unwrap_or(256));
    message.encode(out).expect("a Vec grows to fit any message");
}

/// Metres to whole millimetres, 0 for no depth (NaN fails the comparison), saturating.
pub(crate) fn millimetres(z: f32) -> u16 {
    if z > 0.0 {
        (z * 1000.0).round().min(f32::from(u16::MAX)) as u16
    } else {
        0
    }
}

/// Metric depth as `16UC1` millimetres (0 = no depth), as ROS drivers publish it.
pub fn depth_image_mm(image: &DepthImage, frame_id: &str, nanos: u64) -> RawImage {
    let mut data = Vec::with_capacity(image.metres.len() * 2);
    for z in &image.metres {
        data.extend_from_slice(&millimetres(*z).to_le_bytes());
    }
    RawImage {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        width: image.width as u32,
        height: image.height as u32,
        encoding: "16UC1".to_string(),
        step: image.width as u32 * 2,
        data: data.into(),
    }
}

/// A depth frame's raw disparity as `mono16` (11-bit values, 2047 = no reading); `None` for
/// depth that is not disparity (10-bit modes, datasets' metric depth) or a damaged payload.
pub fn disparity_image(frame: &RawDepthFrame, frame_id: &str, nanos: u64) -> Option<RawImage> {
    let Resolution { width, height } = frame.mode.resolution;
    let mut values = vec![0u16; width as usize * height as usize];
    match frame.mode.format {
        DepthFormat::Packed11 => crate::process::raw::unpack_11bit(&frame.payload, &mut values),
        DepthFormat::Unpacked11 => {
            crate::process::raw::read_unpacked_le(&frame.payload, &mut values)
        }
        _ => return None,
    }
    .ok()?;
    let mut data = Vec::with_capacity(values.len() * 2);
    for v in &values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    Some(RawImage {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        width,
        height,
        encoding: "mono16".to_string(),
        step: width * 2,
        data: data.into(),
    })
}

/// A Bayer video frame as `bayer_grbg8`, the mosaic as the sensor delivered it; `None` for
/// other video formats.
pub fn bayer_image(frame: &RawVideoFrame, frame_id: &str) -> Option<RawImage> {
    if frame.mode.format != VideoFormat::BayerGrbg {
        return None;
    }
    let Resolution { width, height } = frame.mode.resolution;
    Some(RawImage {
        timestamp: Some(timestamp(unix_nanos(frame.info.host_wall))),
        frame_id: frame_id.to_string(),
        width,
        height,
        encoding: "bayer_grbg8".to_string(),
        step: width,
        data: frame.payload.clone().into(),
    })
}

/// Colour as a JPEG `CompressedImage` at `quality` (1–100).
pub fn rgb_jpeg(
    image: &RgbImage,
    quality: u8,
    frame_id: &str,
    nanos: u64,
) -> Result<foxglove::messages::CompressedImage, String> {
    let mut data = Vec::with_capacity(image.data.len() / 8);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut data, quality.clamp(1, 100))
        .encode(
            &image.data,
            image.width as u32,
            image.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| e.to_string())?;
    Ok(foxglove::messages::CompressedImage {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        data: data.into(),
        format: "jpeg".to_string(),
    })
}

/// Field number of `data` in `foxglove.RawImage` and `foxglove.PointCloud`.
const DATA_FIELD: u32 = 6;

/// Appends `header` (its `data` empty) and the key and length of a `data` field of `len`
/// bytes, which the caller then appends: the message decodes exactly as if prost had
/// encoded it with the data, which is copied once, straight into `out`.
fn begin_data_message(header: &impl Message, len: usize, out: &mut Vec<u8>) {
    out.reserve(header.encoded_len() + len + 16);
    data_message_head(header, len, out);
}

/// [`begin_data_message`] without room for the data, which is sent from elsewhere.
fn data_message_head(header: &impl Message, len: usize, out: &mut Vec<u8>) {
    header.encode(out).expect("a Vec grows to fit any message");
    prost::encoding::encode_key(DATA_FIELD, prost::encoding::WireType::LengthDelimited, out);
    prost::encoding::encode_varint(len as u64, out);
}

/// Appends `values`, `BYTES` each, as `to_bytes` gives them.
fn append_each<T: Copy, const BYTES: usize>(
    values: &[T],
    to_bytes: impl Fn(T) -> [u8; BYTES],
    out: &mut Vec<u8>,
) {
    let start = out.len();
    out.resize(start + values.len() * BYTES, 0);
    for (dst, v) in out[start..].chunks_exact_mut(BYTES).zip(values) {
        dst.copy_from_slice(&to_bytes(*v));
    }
}

fn image_header(
    frame_id: &str,
    width: usize,
    height: usize,
    encoding: &str,
    bytes_per_pixel: usize,
    nanos: u64,
) -> RawImage {
    RawImage {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        width: width as u32,
        height: height as u32,
        encoding: encoding.to_string(),
        step: (width * bytes_per_pixel) as u32,
        data: Default::default(),
    }
}

/// Appends metric depth as a `32FC1` `foxglove.RawImage` (what [`depth_image`] gives).
pub fn encode_depth_image(image: &DepthImage, frame_id: &str, nanos: u64, out: &mut Vec<u8>) {
    let header = image_header(frame_id, image.width, image.height, "32FC1", 4, nanos);
    begin_data_message(&header, image.metres.len() * 4, out);
    append_each(&image.metres, f32::to_le_bytes, out);
}

/// Appends metric depth as `16UC1` millimetres (what [`depth_image_mm`] gives).
pub fn encode_depth_image_mm(image: &DepthImage, frame_id: &str, nanos: u64, out: &mut Vec<u8>) {
    let header = image_header(frame_id, image.width, image.height, "16UC1", 2, nanos);
    begin_data_message(&header, image.metres.len() * 2, out);
    append_each(&image.metres, |z| millimetres(z).to_le_bytes(), out);
}

/// Appends colour as an `rgb8` `foxglove.RawImage` (what [`rgb_image`] gives).
pub fn encode_rgb_image(image: &RgbImage, frame_id: &str, nanos: u64, out: &mut Vec<u8>) {
    let header = image_header(frame_id, image.width, image.height, "rgb8", 3, nanos);
    begin_data_message(&header, image.data.len(), out);
    out.extend_from_slice(&image.data);
}

/// Appends every point of an organized cloud, invalid ones as NaN, in row-major order, as a
/// `foxglove.PointCloud`: one copy of the cloud's memory.
pub fn encode_organized_cloud(cloud: &PointCloud, frame_id: &str, nanos: u64, out: &mut Vec<u8>) {
    let mut header = point_cloud_header(frame_id, nanos);
    header.data = Default::default();
    begin_data_message(&header, cloud.points.len() * 16, out);
    crate::frame::pointcloud::append_wire_bytes(&cloud.points, out);
}

/// Appends the valid points of every `decimation`-th row and column as a
/// `foxglove.PointCloud` (what [`point_cloud`] gives).
/// A `foxglove.PointCloud` up to its `data_bytes` of point data: the header, then the data
/// field's key and length. The points' wire bytes follow it unchanged, whether appended
/// ([`encode_points`]) or sent beside it.
pub fn encode_points_head(data_bytes: usize, frame_id: &str, nanos: u64, out: &mut Vec<u8>) {
    let mut header = point_cloud_header(frame_id, nanos);
    header.data = Default::default();
    data_message_head(&header, data_bytes, out);
}

/// A `foxglove.PointCloud` of `points`, whole.
pub fn encode_points(points: &WireCloud, frame_id: &str, nanos: u64, out: &mut Vec<u8>) {
    out.reserve(points.as_bytes().len() + 256);
    encode_points_head(points.as_bytes().len(), frame_id, nanos, out);
    out.extend_from_slice(points.as_bytes());
}

pub fn encode_point_cloud(
    cloud: &PointCloud,
    decimation: usize,
    frame_id: &str,
    nanos: u64,
    out: &mut Vec<u8>,
) {
    let step = decimation.max(1);
    let (w, h) = (cloud.width.max(1), cloud.height.max(1));
    let row = |y: usize| &cloud.points[y * w..((y + 1) * w).min(cloud.points.len())];
    let count: usize = (0..h)
        .step_by(step)
        .map(|y| row(y).iter().step_by(step).filter(|p| p.is_valid()).count())
        .sum();
    let mut header = point_cloud_header(frame_id, nanos);
    header.data = Default::default();
    begin_data_message(&header, count * 16, out);
    for y in (0..h).step_by(step) {
        let points = row(y);
        if step == 1 {
            for run in crate::frame::pointcloud::valid_runs(points) {
                crate::frame::pointcloud::append_wire_bytes(run, out);
            }
        } else {
            for p in points.iter().step_by(step).filter(|p| p.is_valid()) {
                out.extend_from_slice(&p.wire_bytes());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info() -> FrameInfo {
        FrameInfo {
            device_timestamp: 123_456,
            sequence: 9,
            host_monotonic: Duration::from_millis(300),
            host_wall: SystemTime::UNIX_EPOCH + Duration::from_nanos(1_513_096_835_219_278_000),
            host_estimate: Some(Duration::from_micros(299_500)),
            source: SourceId::new("test"),
        }
    }

    #[test]
    fn depth_frame_survives_encoding_unchanged() {
        let frame = RawDepthFrame {
            mode: DepthMode::DEFAULT,
            payload: (0..DepthMode::DEFAULT.frame_bytes())
                .map(|i| (i * 7) as u8)
                .collect(),
            info: info(),
        };
        let mut bytes = Vec::new();
        encode_depth(&frame, "d", Some(4), 0, &mut bytes);
        let (back, paired) = depth_from_message(&bytes).unwrap();
        assert_eq!(paired, Some(4));
        assert_eq!(back.mode, frame.mode);
        assert_eq!(back.payload, frame.payload);
        assert_eq!(back.info, frame.info);
    }

    #[test]
    fn frames_encode_to_the_same_bytes_as_the_whole_message() {
        let frame = RawVideoFrame {
            mode: VideoMode::DEFAULT,
            payload: (0..VideoMode::DEFAULT.frame_bytes())
                .map(|i| i as u8)
                .collect(),
            info: info(),
        };
        let mut streamed = Vec::new();
        encode_video(&frame, "v", 2, &mut streamed);
        let mut whole = RawFrameMessage::decode(streamed.as_slice()).unwrap();
        assert_eq!(whole.payload, frame.payload);
        assert_eq!(whole.source, "test");
        assert_eq!(whole.encode_to_vec(), streamed);
        whole.source.clear();
        whole.payload.clear();
        assert!(
            whole.encode_to_vec().len() < 200,
            "the payload was not encoded twice"
        );
    }

    #[test]
    fn a_payload_of_the_wrong_length_is_refused() {
        let mut bytes = Vec::new();
        encode_video(
            &RawVideoFrame {
                mode: VideoMode::DEFAULT,
                payload: vec![0; VideoMode::DEFAULT.frame_bytes()],
                info: info(),
            },
            "v",
            0,
            &mut bytes,
        );
        let mut m = RawFrameMessage::decode(bytes.as_slice()).unwrap();
        m.payload.pop();
        assert!(matches!(
            decode_video(m),
            Err(DecodeError::PayloadLength { got: 307_199, .. })
        ));
    }

    #[test]
    fn metric_images_with_row_padding_become_depth_frames() {
        let image = RawImage {
            width: 2,
            height: 2,
            encoding: "16UC1".into(),
            step: 6,
            data: vec![1, 0, 2, 0, 9, 9, 3, 0, 4, 0, 9, 9].into(),
            ..Default::default()
        };
        let d = depth_from_image(&image, info()).unwrap();
        assert_eq!(d.payload, vec![1, 0, 2, 0, 3, 0, 4, 0]);
        assert_eq!(
            d.mode.format,
            DepthFormat::MetricU16 {
                units_per_metre: 1000
            }
        );
    }

    #[test]
    fn images_and_clouds_encoded_in_place_decode_to_the_messages() {
        use crate::frame::pointcloud::PointXyzRgba;
        let mut depth = DepthImage::new(4, 2);
        depth.metres = vec![0.5, f32::NAN, 1.25, 70.0, 0.0, 2.0, 3.0, 4.0];
        let mut buf = Vec::new();
        encode_depth_image(&depth, "cam_depth_optical_frame", 7, &mut buf);
        assert_eq!(
            RawImage::decode(buf.as_slice()).unwrap(),
            depth_image(&depth, "cam_depth_optical_frame", 7)
        );
        buf.clear();
        encode_depth_image_mm(&depth, "d", 7, &mut buf);
        let mm = RawImage::decode(buf.as_slice()).unwrap();
        assert_eq!(mm, depth_image_mm(&depth, "d", 7));
        assert_eq!(&mm.data[..4], &[0xf4, 0x01, 0, 0]);
        let mut cloud = PointCloud::organized(4, 2);
        for (i, p) in cloud.points.iter_mut().enumerate() {
            *p = PointXyzRgba {
                x: i as f32,
                y: 1.0,
                z: if i % 3 == 0 { f32::NAN } else { 2.0 },
                rgba: [i as u8, 0, 0, 255],
            };
        }
        for decimation in [1, 2] {
            buf.clear();
            encode_point_cloud(&cloud, decimation, "d", 9, &mut buf);
            assert_eq!(
                FoxglovePointCloud::decode(buf.as_slice()).unwrap(),
                point_cloud(&cloud, decimation, "d", 9)
            );
        }
    }

    #[test]
    fn an_organized_cloud_keeps_every_pixel_in_place_with_nan_where_no_depth() {
        use crate::frame::pointcloud::PointXyzRgba;
        let mut cloud = PointCloud::organized(4, 2);
        for (i, p) in cloud.points.iter_mut().enumerate() {
            if i % 3 != 0 {
                *p = PointXyzRgba {
                    x: i as f32,
                    y: 1.0,
                    z: 2.0,
                    rgba: [i as u8, 0, 0, 255],
                };
            }
        }
        let mut buf = Vec::new();
        encode_organized_cloud(&cloud, "d", 9, &mut buf);
        let decoded = FoxglovePointCloud::decode(buf.as_slice()).unwrap();
        assert_eq!(decoded.point_stride, 16);
        assert_eq!(decoded.data.len(), 8 * 16);
        for (i, bytes) in decoded.data.chunks_exact(16).enumerate() {
            let x = f32::from_le_bytes(bytes[0..4].try_into().unwrap());
            let z = f32::from_le_bytes(bytes[8..12].try_into().unwrap());
            match i % 3 {
                0 => assert!(x.is_nan() && z.is_nan(), "pixel {i} has no depth"),
                _ => assert_eq!((x, z, bytes[12]), (i as f32, 2.0, i as u8)),
            }
        }
        assert_eq!(
            FoxglovePointCloud {
                data: Default::default(),
                ..decoded
            },
            FoxglovePointCloud {
                data: Default::default(),
                ..point_cloud(&cloud, 1, "d", 9)
            },
            "the same fields as the dense cloud"
        );
    }

    #[test]
    fn the_optical_frame_looks_along_the_links_x_axis() {
        let t = link_from_optical();
        // Forward in the optical frame (z) is forward in the body frame (x); optical right
        // (x) is body −y (right), optical down (y) is body −z.
        let f = t * nalgebra::Point3::new(0.0, 0.0, 1.0);
        let r = t * nalgebra::Point3::new(1.0, 0.0, 0.0);
        let d = t * nalgebra::Point3::new(0.0, 1.0, 0.0);
        assert!((f - nalgebra::Point3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((r - nalgebra::Point3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((d - nalgebra::Point3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }
}
