//! ROS 2 messages, for files that ROS 2 tools read: the CDR encoding ROS 2's middleware
//! writes (little-endian, XCDR1: each value aligned to its size from the end of the 4-byte
//! encapsulation header, strings with their terminating NUL counted, sequences after a
//! `uint32` count) of `sensor_msgs/msg/Image`, `CameraInfo`, `PointCloud2` and
//! `tf2_msgs/msg/TFMessage`, and their `ros2msg` schemas as rosbag2 stores them (the type's
//! definition, then each type it uses after a line of `=` and `MSG: package/Type`).

use nalgebra::Isometry3;

use crate::calib::camera::PinholeCamera;
use crate::process::image::{DepthImage, RgbImage};
use crate::process::pointcloud::WireCloud;
use crate::record::codec;

/// MCAP message encoding of CDR-encoded ROS 2 messages.
pub const MESSAGE_ENCODING: &str = "cdr";
/// MCAP schema encoding of ROS 2 `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";

pub const IMAGE: &str = "sensor_msgs/msg/Image";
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
    const POINT_STEP: usize = 16;
    let n = points.len();
    let mut w = Cdr::begin(out);
    w.header(nanos, frame_id);
    w.u32(1);
    w.u32(n as u32);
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
    w.u32((POINT_STEP * n) as u32);
    w.bytes(POINT_STEP * n, |o| {
        for p in points.points() {
            o.extend_from_slice(&p.x.to_le_bytes());
            o.extend_from_slice(&p.y.to_le_bytes());
            o.extend_from_slice(&p.z.to_le_bytes());
            let [r, g, b, a] = p.rgba;
            o.extend_from_slice(&[b, g, r, a]);
        }
    });
    w.bool(true);
}

/// `tf2_msgs/TFMessage` of `transforms` (parent, child, the pose of child in parent), all
/// stamped `nanos`.
pub fn tf_message(out: &mut Vec<u8>, transforms: &[(&str, &str, Isometry3<f64>)], nanos: u64) {
    let mut w = Cdr::begin(out);
    w.count(transforms.len());
    for (parent, child, parent_from_child) in transforms {
        w.header(nanos, parent);
        w.string(child);
        let v = parent_from_child.translation.vector;
        let q = parent_from_child.rotation.quaternion();
        w.f64_array(&[v.x, v.y, v.z, q.i, q.j, q.k, q.w]);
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
    }
}
