//! ROS 2 messages, for files that ROS 2 tools read: the CDR encoding ROS 2's middleware
//! writes (little-endian, XCDR1: each value aligned to its size from the end of the 4-byte
//! encapsulation header, strings with their terminating NUL counted, sequences after a
//! `uint32` count) of `sensor_msgs/msg/Image`, `CompressedImage`, `CameraInfo`,
//! `PointCloud2` and `tf2_msgs/msg/TFMessage`, and their `ros2msg` schemas as rosbag2 stores
//! them (the type's definition, then each type it uses after a line of `=` and
//! `MSG: package/Type`). The bags and the live stream's ROS 2 format both write them.

use nalgebra::Isometry3;

use crate::calib::camera::PinholeCamera;
use crate::channels::codec;
use crate::frame::image::{DepthImage, RgbImage};
use crate::frame::pointcloud::{PointCloud, PointXyzRgba, WireCloud};

/// MCAP message encoding of CDR-encoded ROS 2 messages.
pub const MESSAGE_ENCODING: &str = "cdr";
/// MCAP schema encoding of ROS 2 `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";

pub const IMAGE: &str = "sensor_msgs/msg/Image";
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
pub const CAMERA_INFO: &str = "sensor_msgs/msg/CameraInfo";
pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";

/// The encapsulation header: representation CDR_LE, no options.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `sensor_msgs/PointField` datatypes.
const FLOAT32: u8 = 7;
const UINT32: u8 = 6;

const SEPARATOR: &str =
    "================================================================================\n";

const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";
const IMAGE_MSG: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
uint8 is_bigendian\nuint32 step\nuint8[] data\n";
const COMPRESSED_IMAGE_MSG: &str = "std_msgs/Header header\nstring format\nuint8[] data\n";
const CAMERA_INFO_MSG: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
string distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n\
uint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n";
const ROI_MSG: &str =
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n";
const POINT_CLOUD2_MSG: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
sensor_msgs/PointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\n\
uint8[] data\nbool is_dense\n";
const POINT_FIELD_MSG: &str = "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n\
uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\n\
uint8 datatype\nuint32 count\n";
const TF_MESSAGE_MSG: &str = "geometry_msgs/TransformStamped[] transforms\n";
const TRANSFORM_STAMPED_MSG: &str =
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n";
const TRANSFORM_MSG: &str =
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n";
const VECTOR3_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n";

/// The `ros2msg` schema of `type_name` (one of this module's types), `None` for others.
pub fn schema(type_name: &str) -> Option<String> {
    let (definition, uses): (&str, &[(&str, &str)]) = match type_name {
        IMAGE => (
            IMAGE_MSG,
            &[
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
            ],
        ),
        COMPRESSED_IMAGE => (
            COMPRESSED_IMAGE_MSG,
            &[
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
            ],
        ),
        CAMERA_INFO => (
            CAMERA_INFO_MSG,
            &[
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
                ("sensor_msgs/RegionOfInterest", ROI_MSG),
            ],
        ),
        POINT_CLOUD2 => (
            POINT_CLOUD2_MSG,
            &[
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
                ("sensor_msgs/PointField", POINT_FIELD_MSG),
            ],
        ),
        TF_MESSAGE => (
            TF_MESSAGE_MSG,
            &[
                ("geometry_msgs/TransformStamped", TRANSFORM_STAMPED_MSG),
                ("std_msgs/Header", HEADER_MSG),
                ("builtin_interfaces/Time", TIME_MSG),
                ("geometry_msgs/Transform", TRANSFORM_MSG),
                ("geometry_msgs/Vector3", VECTOR3_MSG),
                ("geometry_msgs/Quaternion", QUATERNION_MSG),
            ],
        ),
        _ => return None,
    };
    let mut text = definition.to_string();
    for (name, body) in uses {
        text.push_str(SEPARATOR);
        text.push_str(&format!("MSG: {name}\n"));
        text.push_str(body);
    }
    Some(text)
}

/// Writes one CDR-encoded message into a buffer.
struct Cdr<'a> {
    out: &'a mut Vec<u8>,
    /// Where the body starts (after the encapsulation header): alignment counts from here.
    start: usize,
}

impl<'a> Cdr<'a> {
    fn begin(out: &'a mut Vec<u8>) -> Cdr<'a> {
        out.extend_from_slice(&CDR_LE);
        let start = out.len();
        Cdr { out, start }
    }

    fn align(&mut self, size: usize) {
        let offset = (self.out.len() - self.start) % size;
        if offset != 0 {
            self.out.resize(self.out.len() + size - offset, 0);
        }
    }

    fn u8(&mut self, v: u8) {
        self.out.push(v);
    }

    fn bool(&mut self, v: bool) {
        self.out.push(u8::from(v));
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    fn i32(&mut self, v: i32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    fn f64(&mut self, v: f64) {
        self.align(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence's or a string's element count. Lengths past `u32` cannot be encoded;
    /// nothing kinectd writes comes near (a frame is a few megabytes).
    fn count(&mut self, n: usize) {
        self.u32(u32::try_from(n).expect("a CDR sequence holds fewer than 2^32 elements"));
    }

    fn string(&mut self, s: &str) {
        self.count(s.len() + 1);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }

    /// `uint8[]` of the `len` bytes `fill` appends.
    fn bytes(&mut self, len: usize, fill: impl FnOnce(&mut Vec<u8>)) {
        self.count(len);
        let before = self.out.len();
        fill(self.out);
        debug_assert_eq!(self.out.len() - before, len);
    }

    fn f64_array(&mut self, values: &[f64]) {
        for &v in values {
            self.f64(v);
        }
    }

    fn header(&mut self, nanos: u64, frame_id: &str) {
        // builtin_interfaces/Time: whole seconds and the nanoseconds past them.
        let sec = i32::try_from(nanos / 1_000_000_000).unwrap_or(i32::MAX);
        self.i32(sec);
        self.u32((nanos % 1_000_000_000) as u32);
        self.string(frame_id);
    }
}

/// A `sensor_msgs/Image` of `width`×`height` pixels of `bytes_per_pixel` bytes, its data
/// appended by `fill` in rows.
fn image(
    out: &mut Vec<u8>,
    nanos: u64,
    frame_id: &str,
    (width, height): (usize, usize),
    encoding: &str,
    bytes_per_pixel: usize,
    fill: impl FnOnce(&mut Vec<u8>),
) {
    let mut w = Cdr::begin(out);
    w.header(nanos, frame_id);
    w.u32(height as u32);
    w.u32(width as u32);
    w.string(encoding);
    w.u8(0);
    w.u32((width * bytes_per_pixel) as u32);
    w.bytes(width * height * bytes_per_pixel, fill);
}

/// Metric depth as `sensor_msgs/Image` `32FC1` (metres, NaN where there is none), as ROS
/// depth drivers publish `depth/image`.
pub fn depth_image(out: &mut Vec<u8>, depth: &DepthImage, frame_id: &str, nanos: u64) {
    let size = (depth.width, depth.height);
    image(out, nanos, frame_id, size, "32FC1", 4, |o| {
        for z in &depth.metres {
            o.extend_from_slice(&z.to_le_bytes());
        }
    });
}

/// Metric depth as `sensor_msgs/Image` `16UC1` millimetres (0 where there is none), as ROS
/// drivers publish `depth/image_raw`.
pub fn depth_image_mm(out: &mut Vec<u8>, depth: &DepthImage, frame_id: &str, nanos: u64) {
    let size = (depth.width, depth.height);
    image(out, nanos, frame_id, size, "16UC1", 2, |o| {
        for z in &depth.metres {
            o.extend_from_slice(&codec::millimetres(*z).to_le_bytes());
        }
    });
}

/// A `foxglove.RawImage` (the disparity and Bayer images) as the same `sensor_msgs/Image`.
pub fn image_of(out: &mut Vec<u8>, m: &foxglove::messages::RawImage) {
    let nanos = m.timestamp.as_ref().map_or(0, codec::nanos_of);
    let mut w = Cdr::begin(out);
    w.header(nanos, &m.frame_id);
    w.u32(m.height);
    w.u32(m.width);
    w.string(&m.encoding);
    w.u8(0);
    w.u32(m.step);
    w.bytes(m.data.len(), |o| o.extend_from_slice(&m.data));
}

/// A `foxglove.CompressedImage` (the JPEG colour) as `sensor_msgs/CompressedImage`.
pub fn compressed_image_of(out: &mut Vec<u8>, m: &foxglove::messages::CompressedImage) {
    let nanos = m.timestamp.as_ref().map_or(0, codec::nanos_of);
    let mut w = Cdr::begin(out);
    w.header(nanos, &m.frame_id);
    w.string(&m.format);
    w.bytes(m.data.len(), |o| o.extend_from_slice(&m.data));
}

/// Colour as `sensor_msgs/Image` `rgb8`.
pub fn rgb_image(out: &mut Vec<u8>, rgb: &RgbImage, frame_id: &str, nanos: u64) {
    let size = (rgb.width, rgb.height);
    image(out, nanos, frame_id, size, "rgb8", 3, |o| {
        o.extend_from_slice(&rgb.data)
    });
}

/// A camera's `sensor_msgs/CameraInfo`: the same K, D, R and P as its
/// `foxglove.CameraCalibration` (plumb_bob, OpenCV's five coefficients).
pub fn camera_info(out: &mut Vec<u8>, camera: &PinholeCamera, frame_id: &str, nanos: u64) {
    let mut w = Cdr::begin(out);
    w.header(nanos, frame_id);
    w.u32(camera.height);
    w.u32(camera.width);
    w.string(codec::DISTORTION_MODEL);
    let d = camera.distortion.to_opencv();
    w.count(d.len());
    w.f64_array(&d);
    let m = codec::CameraMatrices::of(camera);
    w.f64_array(&m.k);
    w.f64_array(&m.r);
    w.f64_array(&m.p);
    // binning_x, binning_y, then the whole image as the region of interest.
    for v in [0, 0, 0, 0, 0, 0] {
        w.u32(v);
    }
    w.bool(false);
}

/// The coloured cloud's valid points as `sensor_msgs/PointCloud2` (one row, dense): x y z
/// `float32`, then `rgba` as PCL's `PointXYZRGBA` packs it (a `uint32` whose bytes are blue,
/// green, red, alpha), which RViz colours points by.
pub fn point_cloud2(out: &mut Vec<u8>, points: &WireCloud, frame_id: &str, nanos: u64) {
    cloud2(out, (points.len(), 1), true, frame_id, nanos, |dst| {
        // The wire points' bytes are x y z (little-endian) then red, green, blue, alpha.
        for (d, s) in dst
            .chunks_exact_mut(16)
            .zip(points.as_bytes().chunks_exact(16))
        {
            d[..12].copy_from_slice(&s[..12]);
            d[12..].copy_from_slice(&[s[14], s[13], s[12], s[15]]);
        }
    });
}

/// Every point of an organized cloud as an organized `sensor_msgs/PointCloud2` (its width
/// and height, not dense: NaN where there is no depth), fields as [`point_cloud2`]'s.
pub fn organized_point_cloud2(out: &mut Vec<u8>, cloud: &PointCloud, frame_id: &str, nanos: u64) {
    let size = (cloud.width, cloud.height);
    cloud2(out, size, false, frame_id, nanos, |dst| {
        write_points(dst, cloud.points.iter().copied())
    });
}

/// The valid points of every `decimation`-th row and column of an organized cloud as
/// [`point_cloud2`] writes them.
pub fn decimated_point_cloud2(
    out: &mut Vec<u8>,
    cloud: &PointCloud,
    decimation: usize,
    frame_id: &str,
    nanos: u64,
) {
    let step = decimation.max(1);
    let width = cloud.width.max(1);
    let kept = || {
        cloud
            .points
            .chunks(width)
            .step_by(step)
            .flat_map(move |row| row.iter().step_by(step))
            .filter(|p| p.is_valid())
            .copied()
    };
    let n = kept().count();
    cloud2(out, (n, 1), true, frame_id, nanos, |dst| {
        write_points(dst, kept())
    });
}

/// Writes points in `PointCloud2`'s layout, 16 bytes each.
fn write_points(dst: &mut [u8], points: impl Iterator<Item = PointXyzRgba>) {
    for (d, p) in dst.chunks_exact_mut(16).zip(points) {
        d[0..4].copy_from_slice(&p.x.to_le_bytes());
        d[4..8].copy_from_slice(&p.y.to_le_bytes());
        d[8..12].copy_from_slice(&p.z.to_le_bytes());
        let [r, g, b, a] = p.rgba;
        d[12..16].copy_from_slice(&[b, g, r, a]);
    }
}

/// A `sensor_msgs/PointCloud2` of `width`×`height` points, 16 bytes each, which `fill`
/// writes into the data it is given.
fn cloud2(
    out: &mut Vec<u8>,
    (width, height): (usize, usize),
    dense: bool,
    frame_id: &str,
    nanos: u64,
    fill: impl FnOnce(&mut [u8]),
) {
    const POINT_STEP: usize = 16;
    let data_len = POINT_STEP * width * height;
    out.reserve(data_len + 256);
    let mut w = Cdr::begin(out);
    w.header(nanos, frame_id);
    w.u32(height as u32);
    w.u32(width as u32);
    let fields = [
        ("x", 0, FLOAT32),
        ("y", 4, FLOAT32),
        ("z", 8, FLOAT32),
        ("rgba", 12, UINT32),
    ];
    w.count(fields.len());
    for (name, offset, datatype) in fields {
        w.string(name);
        w.u32(offset);
        w.u8(datatype);
        w.u32(1);
    }
    w.bool(false);
    w.u32(POINT_STEP as u32);
    w.u32((POINT_STEP * width) as u32);
    w.count(data_len);
    let start = w.out.len();
    w.out.resize(start + data_len, 0);
    fill(&mut w.out[start..]);
    w.bool(dense);
}

/// `tf2_msgs/TFMessage` of `transforms` (parent, child, the pose of child in parent), all
/// stamped `nanos`.
pub fn tf_message(out: &mut Vec<u8>, transforms: &[(&str, &str, Isometry3<f64>)], nanos: u64) {
    let mut w = Cdr::begin(out);
    w.count(transforms.len());
    for (parent, child, parent_from_child) in transforms {
        w.header(nanos, parent);
        w.string(child);
        let ([x, y, z], [qx, qy, qz, qw]) = crate::channels::codec::pose_parts(parent_from_child);
        w.f64_array(&[x, y, z, qx, qy, qz, qw]);
    }
}

/// Reads the CDR messages this module writes, for summaries (`kinectd subscribe`): every
/// length is checked against what is left, so a damaged message reads as `None`.
struct CdrReader<'a> {
    body: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    fn new(payload: &'a [u8]) -> Option<CdrReader<'a>> {
        let body = payload.strip_prefix(&CDR_LE)?;
        Some(CdrReader { body, at: 0 })
    }

    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.body.len())?;
        let bytes = &self.body[self.at..end];
        self.at = end;
        Some(bytes)
    }

    fn aligned(&mut self, size: usize) -> Option<&'a [u8]> {
        let padding = (size - self.at % size) % size;
        self.take(padding)?;
        self.take(size)
    }

    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.aligned(4)?.try_into().ok()?))
    }

    fn i32(&mut self) -> Option<i32> {
        Some(i32::from_le_bytes(self.aligned(4)?.try_into().ok()?))
    }

    fn f64(&mut self) -> Option<f64> {
        Some(f64::from_le_bytes(self.aligned(8)?.try_into().ok()?))
    }

    /// A sequence's element count, at most what the bytes left could hold.
    fn count(&mut self) -> Option<usize> {
        let n = self.u32()? as usize;
        (n <= self.body.len() - self.at).then_some(n)
    }

    fn string(&mut self) -> Option<String> {
        let n = self.count()?;
        let bytes = self.take(n)?;
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        Some(String::from_utf8_lossy(text).into_owned())
    }

    /// A `uint8[]`'s length, its bytes skipped.
    fn byte_sequence(&mut self) -> Option<usize> {
        let n = self.count()?;
        self.take(n)?;
        Some(n)
    }

    /// A `std_msgs/Header`: its stamp in nanoseconds and its frame id.
    fn header(&mut self) -> Option<(i64, String)> {
        let sec = self.i32()?;
        let nanosec = self.u32()?;
        let frame_id = self.string()?;
        Some((
            i64::from(sec) * 1_000_000_000 + i64::from(nanosec),
            frame_id,
        ))
    }
}

/// What a message of `type_name` (one of this module's) holds, in the fields the Foxglove
/// summaries of `kinectd subscribe` use; `None` when it does not decode.
pub fn summary(type_name: &str, payload: &[u8]) -> Option<serde_json::Value> {
    use serde_json::json;
    let mut r = CdrReader::new(payload)?;
    match type_name {
        IMAGE => {
            let (_, frame_id) = r.header()?;
            let height = r.u32()?;
            let width = r.u32()?;
            let encoding = r.string()?;
            Some(
                json!({ "width": width, "height": height, "encoding": encoding, "frame_id": frame_id }),
            )
        }
        COMPRESSED_IMAGE => {
            let (_, frame_id) = r.header()?;
            let format = r.string()?;
            let bytes = r.byte_sequence()?;
            Some(json!({ "format": format, "bytes": bytes, "frame_id": frame_id }))
        }
        CAMERA_INFO => {
            let (_, frame_id) = r.header()?;
            let height = r.u32()?;
            let width = r.u32()?;
            r.string()?;
            let d = r.count()?;
            for _ in 0..d {
                r.f64()?;
            }
            let k: Vec<f64> = (0..9).map(|_| r.f64()).collect::<Option<_>>()?;
            Some(json!({ "width": width, "height": height, "k": k, "frame_id": frame_id }))
        }
        POINT_CLOUD2 => {
            let (_, frame_id) = r.header()?;
            let height = r.u32()?;
            let width = r.u32()?;
            Some(json!({ "points": u64::from(height) * u64::from(width), "frame_id": frame_id }))
        }
        TF_MESSAGE => {
            let n = r.count()?;
            let mut transforms = Vec::new();
            for _ in 0..n {
                let (_, parent) = r.header()?;
                let child = r.string()?;
                let v: Vec<f64> = (0..7).map(|_| r.f64()).collect::<Option<_>>()?;
                transforms.push(json!({
                    "parent_frame_id": parent,
                    "child_frame_id": child,
                    "translation": [v[0], v[1], v[2]],
                    "rotation": [v[3], v[4], v[5], v[6]],
                }));
            }
            Some(json!({ "transforms": transforms }))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_aligned_to_their_size_from_the_end_of_the_encapsulation_header() {
        let mut out = Vec::new();
        let mut w = Cdr::begin(&mut out);
        w.u8(1);
        w.u32(2);
        w.u8(3);
        w.f64(4.0);
        assert_eq!(&out[..4], &CDR_LE);
        let body = &out[4..];
        // u8 at 0, padding, u32 at 4, u8 at 8, padding to 16, f64 at 16.
        assert_eq!(body.len(), 24);
        assert_eq!(&body[4..8], &2u32.to_le_bytes());
        assert_eq!(body[8], 3);
        assert_eq!(&body[16..24], &4.0f64.to_le_bytes());
    }

    #[test]
    fn strings_count_their_terminating_nul() {
        let mut out = Vec::new();
        Cdr::begin(&mut out).string("ab");
        assert_eq!(&out[4..], &[3, 0, 0, 0, b'a', b'b', 0]);
    }

    #[test]
    fn every_type_written_here_has_a_schema_naming_what_it_uses() {
        for t in [IMAGE, CAMERA_INFO, POINT_CLOUD2, TF_MESSAGE] {
            let text = schema(t).unwrap();
            assert!(
                text.contains("MSG: builtin_interfaces/Time\nint32 sec\n"),
                "{t}"
            );
        }
        assert!(schema("std_msgs/msg/String").is_none());
        assert!(schema(COMPRESSED_IMAGE)
            .unwrap()
            .contains("string format\nuint8[] data\n"));
    }

    #[test]
    fn summaries_read_back_what_the_encoders_wrote() {
        let mut out = Vec::new();
        let depth = DepthImage {
            width: 4,
            height: 2,
            metres: vec![1.0; 8],
        };
        depth_image_mm(
            &mut out,
            &depth,
            "camera_depth_optical_frame",
            1_500_000_000,
        );
        let image = summary(IMAGE, &out).unwrap();
        assert_eq!(image["width"], 4);
        assert_eq!(image["height"], 2);
        assert_eq!(image["encoding"], "16UC1");
        assert_eq!(image["frame_id"], "camera_depth_optical_frame");
        let pose = Isometry3::translation(0.025, 0.0, 0.0);
        out.clear();
        tf_message(&mut out, &[("a", "b", pose), ("b", "c", pose)], 7);
        let tf = summary(TF_MESSAGE, &out).unwrap();
        assert_eq!(tf["transforms"][1]["parent_frame_id"], "b");
        assert_eq!(tf["transforms"][0]["translation"][0], 0.025);
        assert_eq!(tf["transforms"][0]["rotation"][3], 1.0);
    }

    #[test]
    fn a_truncated_or_foreign_message_has_no_summary() {
        let mut out = Vec::new();
        let rgb = RgbImage {
            width: 2,
            height: 2,
            data: vec![0; 12],
        };
        rgb_image(&mut out, &rgb, "camera_rgb_optical_frame", 0);
        assert!(summary(COMPRESSED_IMAGE, &out[..10]).is_none());
        assert!(summary(IMAGE, &out[..8]).is_none());
        assert!(summary(IMAGE, b"not cdr at all").is_none());
        assert!(summary("std_msgs/msg/String", &out).is_none());
        // A count past the message's end reads as damage, not as an allocation.
        let mut hostile = CDR_LE.to_vec();
        hostile.extend_from_slice(&u32::MAX.to_le_bytes());
        assert!(summary(TF_MESSAGE, &hostile).is_none());
    }

    #[test]
    fn an_organized_cloud_keeps_its_grid_and_nan_points_and_is_not_dense() {
        let mut cloud = PointCloud::organized(3, 2);
        cloud.points[4] = PointXyzRgba {
            x: 0.1,
            y: 0.2,
            z: 1.5,
            rgba: [10, 20, 30, 255],
        };
        let mut out = Vec::new();
        organized_point_cloud2(&mut out, &cloud, "f", 0);
        let s = summary(POINT_CLOUD2, &out).unwrap();
        assert_eq!(s["points"], 6);
        // The last byte is is_dense; the 96 bytes of points end before it.
        assert_eq!(*out.last().unwrap(), 0);
        let data = &out[out.len() - 1 - 96..out.len() - 1];
        let point = &data[4 * 16..5 * 16];
        assert_eq!(f32::from_le_bytes(point[8..12].try_into().unwrap()), 1.5);
        assert_eq!(&point[12..16], &[30, 20, 10, 255]);
        assert!(f32::from_le_bytes(data[8..12].try_into().unwrap()).is_nan());
        out.clear();
        decimated_point_cloud2(&mut out, &cloud, 1, "f", 0);
        assert_eq!(summary(POINT_CLOUD2, &out).unwrap()["points"], 1);
    }
}
