//! The channel catalogue: every stream kinectd publishes, with its topic, schema, message
//! encoding, weight and what the chain must compute for it. The recorder declares its channels
//! from here and the live server advertises from here, so a live session and its recording
//! have the same topics and schemas (docs/stream.md lists them).

use foxglove::Encode;

use crate::channels::schema::{self, *};
use crate::process::demand::Demand;

/// How a channel's messages are queued for a client that falls behind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Weight {
    /// Images and clouds: a client gets the latest message; older ones it has not taken yet
    /// are dropped and counted.
    Heavy,
    /// Calibration, transforms, status, motor: never dropped behind heavy messages.
    Small,
}

/// One stream kinectd publishes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// Depth payloads as delivered (`kinectd.RawFrame`), for bit-exact replay.
    RawDepth,
    /// Video payloads as delivered (`kinectd.RawFrame`).
    RawVideo,
    /// 11-bit disparity unpacked, `foxglove.RawImage` `mono16`.
    Disparity,
    /// The Bayer mosaic, `foxglove.RawImage` `bayer_grbg8`.
    Bayer,
    /// Metric depth, `32FC1` metres (NaN = none).
    DepthImage,
    /// Metric depth, `16UC1` millimetres (0 = none), as ROS drivers publish it.
    DepthImageMm,
    /// Depth on the RGB camera's grid, `32FC1`.
    RegisteredDepth,
    /// Colour, `rgb8`.
    Rgb,
    /// Colour as JPEG, `foxglove.CompressedImage`.
    RgbJpeg,
    /// The coloured cloud, every valid point.
    Points,
    /// The coloured cloud, every n-th row and column (4 unless a client sets the
    /// `/kinectd/points_decimation` parameter).
    PointsDecimated,
    /// The coloured cloud with every pixel's point, NaN where there is no depth, in the depth
    /// image's row-major order (640 × 480 points).
    PointsOrganized,
    DepthCameraInfo,
    RgbCameraInfo,
    Transforms,
    DeviceCalibration,
    AppliedCalibration,
    Status,
    Motor,
    /// Measurements made live (JSON).
    Measurements,
    /// The measured shapes, `foxglove.SceneUpdate`.
    MeasurementMarkers,
    /// True depth of synthetic sources.
    GroundTruthDepth,
}

/// How the live stream (WebSocket and Zenoh) encodes the channels that have a ROS 2 message:
/// as Foxglove's protobuf schemas (what recordings hold), or as ROS 2 messages, CDR with
/// `ros2msg` schemas, for ROS 2 tools and Foxglove's ROS panels. Raw frames, calibration,
/// status, motor, measurements and markers have no ROS 2 message here and stay as they are.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum MessageFormat {
    #[default]
    Foxglove,
    Ros2,
}

impl MessageFormat {
    pub fn name(self) -> &'static str {
        match self {
            MessageFormat::Foxglove => "foxglove",
            MessageFormat::Ros2 => "ros2",
        }
    }
}

/// The decimation of [`Stream::PointsDecimated`] until a client changes it.
pub const POINTS_DECIMATION: usize = 4;

/// A channel's schema as MCAP and the Foxglove protocol carry it.
#[derive(Clone, Debug)]
pub struct ChannelSchema {
    pub name: String,
    /// `protobuf` (a serialized FileDescriptorSet), `jsonschema` or `ros2msg`.
    pub encoding: &'static str,
    pub data: Vec<u8>,
}

impl ChannelSchema {
    /// The schema as the Foxglove protocol's advertisement (and kinectd's Zenoh catalogue)
    /// carries it: base64 of a protobuf FileDescriptorSet, a JSON Schema or a ROS 2
    /// definition as its text.
    pub fn text(&self) -> String {
        match self.encoding {
            "protobuf" => crate::channels::base64::encode(&self.data),
            _ => String::from_utf8_lossy(&self.data).into_owned(),
        }
    }
}

/// What the chain must compute for subscribers of `streams`, the decimated cloud at
/// `points_decimation` (the one the subscribers set).
pub fn demand_of(streams: impl IntoIterator<Item = Stream>, points_decimation: usize) -> Demand {
    streams.into_iter().fold(Demand::NOTHING, |d, s| {
        d.union(match s {
            Stream::PointsDecimated => Demand::decimated_cloud(points_decimation),
            s => s.demand(),
        })
    })
}

fn foxglove_schema<T: Encode>() -> ChannelSchema {
    let schema = T::get_schema().expect("foxglove messages carry schemas");
    ChannelSchema {
        name: schema.name,
        encoding: "protobuf",
        data: schema.data.into_owned(),
    }
}

impl Stream {
    /// The topic in `format` under a device's namespace (`/kinect/<id>` when a session has
    /// several Kinects): `/kinect/depth/image` becomes `/kinect/<id>/depth/image`, other
    /// topics (`/tf`, the ground truth) go under it whole. No namespace: the topic itself.
    pub fn topic_under(self, namespace: Option<&str>, format: MessageFormat) -> String {
        let topic = self.topic_in(format);
        match namespace {
            None => topic.to_string(),
            Some(ns) => match topic.strip_prefix("/kinect/") {
                Some(rest) => format!("{ns}/{rest}"),
                None => format!("{ns}{topic}"),
            },
        }
    }

    /// Every stream, in the order channels are advertised.
    pub const ALL: [Stream; 22] = [
        Stream::RawDepth,
        Stream::RawVideo,
        Stream::Disparity,
        Stream::Bayer,
        Stream::DepthImage,
        Stream::DepthImageMm,
        Stream::RegisteredDepth,
        Stream::Rgb,
        Stream::RgbJpeg,
        Stream::Points,
        Stream::PointsDecimated,
        Stream::PointsOrganized,
        Stream::DepthCameraInfo,
        Stream::RgbCameraInfo,
        Stream::Transforms,
        Stream::DeviceCalibration,
        Stream::AppliedCalibration,
        Stream::Status,
        Stream::Motor,
        Stream::Measurements,
        Stream::MeasurementMarkers,
        Stream::GroundTruthDepth,
    ];

    pub fn topic(self) -> &'static str {
        match self {
            Stream::RawDepth => TOPIC_DEPTH_RAW,
            Stream::RawVideo => TOPIC_VIDEO_RAW,
            Stream::Disparity => TOPIC_DISPARITY_IMAGE,
            Stream::Bayer => TOPIC_BAYER_IMAGE,
            Stream::DepthImage => TOPIC_DEPTH_IMAGE,
            Stream::DepthImageMm => TOPIC_DEPTH_IMAGE_MM,
            Stream::RegisteredDepth => TOPIC_REGISTERED_DEPTH_IMAGE,
            Stream::Rgb => TOPIC_RGB_IMAGE,
            Stream::RgbJpeg => TOPIC_RGB_COMPRESSED,
            Stream::Points => TOPIC_POINTS,
            Stream::PointsDecimated => TOPIC_POINTS_DECIMATED,
            Stream::PointsOrganized => TOPIC_POINTS_ORGANIZED,
            Stream::DepthCameraInfo => TOPIC_DEPTH_CAMERA_INFO,
            Stream::RgbCameraInfo => TOPIC_RGB_CAMERA_INFO,
            Stream::Transforms => TOPIC_TF,
            Stream::DeviceCalibration => TOPIC_DEVICE_CALIBRATION,
            Stream::AppliedCalibration => TOPIC_APPLIED_CALIBRATION,
            Stream::Status => TOPIC_STATUS,
            Stream::Motor => TOPIC_MOTOR,
            Stream::Measurements => TOPIC_MEASUREMENTS,
            Stream::MeasurementMarkers => TOPIC_MEASUREMENT_MARKERS,
            Stream::GroundTruthDepth => TOPIC_GROUND_TRUTH_DEPTH,
        }
    }

    /// The topic in `format`: ROS 2 keeps transforms that do not change on `/tf_static`, so
    /// that is where its format publishes them; every other topic is the same in both.
    pub fn topic_in(self, format: MessageFormat) -> &'static str {
        match (self, format) {
            (Stream::Transforms, MessageFormat::Ros2) => crate::channels::ros2_bag::TOPIC_TF_STATIC,
            _ => self.topic(),
        }
    }

    /// The ROS 2 message type this stream is published as in the ROS 2 format; `None`: it
    /// has none here (its messages are the same in both formats).
    pub fn ros2_type(self) -> Option<&'static str> {
        use crate::channels::ros2;
        match self {
            Stream::Disparity
            | Stream::Bayer
            | Stream::DepthImage
            | Stream::DepthImageMm
            | Stream::RegisteredDepth
            | Stream::Rgb => Some(ros2::IMAGE),
            Stream::RgbJpeg => Some(ros2::COMPRESSED_IMAGE),
            Stream::Points | Stream::PointsDecimated | Stream::PointsOrganized => {
                Some(ros2::POINT_CLOUD2)
            }
            Stream::DepthCameraInfo | Stream::RgbCameraInfo => Some(ros2::CAMERA_INFO),
            Stream::Transforms => Some(ros2::TF_MESSAGE),
            _ => None,
        }
    }

    /// Whether this stream's messages are ROS 2 messages in `format`.
    pub fn is_ros2_in(self, format: MessageFormat) -> bool {
        format == MessageFormat::Ros2 && self.ros2_type().is_some()
    }

    /// The message encoding in `format`: `cdr` for a ROS 2 message, else
    /// [`Stream::message_encoding`].
    pub fn message_encoding_in(self, format: MessageFormat) -> &'static str {
        match self.is_ros2_in(format) {
            true => crate::channels::ros2::MESSAGE_ENCODING,
            false => self.message_encoding(),
        }
    }

    /// The schema in `format`: a ROS 2 message's `ros2msg` definition, else
    /// [`Stream::schema`].
    pub fn schema_in(self, format: MessageFormat) -> ChannelSchema {
        use crate::channels::ros2;
        match self.ros2_type().filter(|_| format == MessageFormat::Ros2) {
            Some(type_name) => ChannelSchema {
                name: type_name.to_string(),
                encoding: ros2::SCHEMA_ENCODING,
                data: ros2::schema(type_name)
                    .expect("every ROS 2 type of the catalogue has its schema")
                    .into_bytes(),
            },
            None => self.schema(),
        }
    }

    pub fn from_topic(topic: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.topic() == topic)
    }

    /// `protobuf` or `json`.
    pub fn message_encoding(self) -> &'static str {
        match self {
            Stream::Status | Stream::Motor | Stream::Measurements => "json",
            _ => "protobuf",
        }
    }

    pub fn schema(self) -> ChannelSchema {
        use foxglove::messages::{
            CameraCalibration, CompressedImage, FrameTransform, PointCloud, RawImage, SceneUpdate,
        };
        let own = |name: &str, data: Vec<u8>| ChannelSchema {
            name: name.to_string(),
            encoding: "protobuf",
            data,
        };
        let json = |name: &str, text: &str| ChannelSchema {
            name: name.to_string(),
            encoding: "jsonschema",
            data: text.as_bytes().to_vec(),
        };
        match self {
            Stream::RawDepth | Stream::RawVideo => own(SCHEMA_RAW_FRAME, raw_frame_descriptor()),
            Stream::DeviceCalibration => {
                own(SCHEMA_DEVICE_CALIBRATION, device_calibration_descriptor())
            }
            Stream::AppliedCalibration => {
                own(SCHEMA_APPLIED_CALIBRATION, applied_calibration_descriptor())
            }
            Stream::Status => json(SCHEMA_STATUS, schema::STATUS_JSON_SCHEMA),
            Stream::Motor => json(SCHEMA_MOTOR, schema::MOTOR_JSON_SCHEMA),
            Stream::Measurements => json(SCHEMA_MEASUREMENT, schema::MEASUREMENT_JSON_SCHEMA),
            Stream::MeasurementMarkers => foxglove_schema::<SceneUpdate>(),
            Stream::DepthCameraInfo | Stream::RgbCameraInfo => {
                foxglove_schema::<CameraCalibration>()
            }
            Stream::Transforms => foxglove_schema::<FrameTransform>(),
            Stream::Points | Stream::PointsDecimated | Stream::PointsOrganized => {
                foxglove_schema::<PointCloud>()
            }
            Stream::RgbJpeg => foxglove_schema::<CompressedImage>(),
            Stream::Disparity
            | Stream::Bayer
            | Stream::DepthImage
            | Stream::DepthImageMm
            | Stream::RegisteredDepth
            | Stream::Rgb
            | Stream::GroundTruthDepth => foxglove_schema::<RawImage>(),
        }
    }

    pub fn weight(self) -> Weight {
        match self {
            Stream::DepthCameraInfo
            | Stream::RgbCameraInfo
            | Stream::Transforms
            | Stream::DeviceCalibration
            | Stream::AppliedCalibration
            | Stream::Status
            | Stream::Motor
            | Stream::Measurements
            | Stream::MeasurementMarkers => Weight::Small,
            _ => Weight::Heavy,
        }
    }

    /// Channels whose last messages a client that subscribes late receives at once
    /// (calibration and transforms are published once, at the start).
    pub fn latched(self) -> bool {
        matches!(
            self,
            Stream::DepthCameraInfo
                | Stream::RgbCameraInfo
                | Stream::Transforms
                | Stream::DeviceCalibration
                | Stream::AppliedCalibration
        )
    }

    /// What the chain must compute for this stream.
    pub fn demand(self) -> Demand {
        match self {
            Stream::Rgb | Stream::RgbJpeg => Demand {
                rgb: true,
                ..Demand::NOTHING
            },
            Stream::RegisteredDepth => Demand {
                registered_depth: true,
                ..Demand::NOTHING
            },
            Stream::Points => Demand {
                rgb: true,
                points: true,
                ..Demand::NOTHING
            },
            // At the default decimation; the live server asks for the one its clients set.
            Stream::PointsDecimated => Demand::decimated_cloud(POINTS_DECIMATION),
            Stream::PointsOrganized => Demand::ORGANIZED_CLOUD,
            _ => Demand::NOTHING,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_the_ros2_format_images_infos_clouds_and_transforms_are_cdr_the_rest_unchanged() {
        let ros2 = MessageFormat::Ros2;
        for s in Stream::ALL {
            let schema = s.schema_in(ros2);
            match s.ros2_type() {
                Some(t) => {
                    assert_eq!(s.message_encoding_in(ros2), "cdr", "{s:?}");
                    assert_eq!((schema.name.as_str(), schema.encoding), (t, "ros2msg"));
                    assert!(
                        schema.text().starts_with("std_msgs/Header header\n")
                            || t.starts_with("tf2")
                    );
                }
                None => {
                    assert_eq!(s.message_encoding_in(ros2), s.message_encoding(), "{s:?}");
                    assert_eq!(schema.name, s.schema().name);
                }
            }
            assert_eq!(s.schema_in(MessageFormat::Foxglove).name, s.schema().name);
        }
        assert_eq!(
            Stream::Points.schema_in(ros2).name,
            "sensor_msgs/msg/PointCloud2"
        );
        assert_eq!(
            Stream::RgbJpeg.schema_in(ros2).name,
            "sensor_msgs/msg/CompressedImage"
        );
        assert!(Stream::RawDepth.ros2_type().is_none() && Stream::Status.ros2_type().is_none());
    }

    #[test]
    fn the_ros2_format_puts_the_transforms_on_tf_static_under_a_namespace_too() {
        assert_eq!(
            Stream::Transforms.topic_in(MessageFormat::Ros2),
            "/tf_static"
        );
        assert_eq!(Stream::Transforms.topic_in(MessageFormat::Foxglove), "/tf");
        assert_eq!(
            Stream::Transforms.topic_under(Some("/kinect/A"), MessageFormat::Ros2),
            "/kinect/A/tf_static"
        );
        assert_eq!(
            Stream::Points.topic_under(Some("/kinect/A"), MessageFormat::Ros2),
            "/kinect/A/points"
        );
    }

    #[test]
    fn every_stream_has_its_own_topic() {
        let mut topics: Vec<_> = Stream::ALL.iter().map(|s| s.topic()).collect();
        topics.sort();
        topics.dedup();
        assert_eq!(topics.len(), Stream::ALL.len());
        for s in Stream::ALL {
            assert_eq!(Stream::from_topic(s.topic()), Some(s));
        }
    }

    #[test]
    fn clouds_need_colour_and_registration_and_depth_images_need_neither() {
        let points = Stream::Points.demand();
        assert!(points.rgb && points.registration() && points.points);
        assert_eq!(Stream::DepthImageMm.demand(), Demand::NOTHING);
        assert!(Stream::RgbJpeg.demand().rgb && !Stream::RgbJpeg.demand().registration());
    }

    #[test]
    fn the_points_channel_needs_neither_the_registered_image_nor_the_organized_cloud() {
        let points = Stream::Points.demand();
        assert!(!points.registered_depth && !points.organized_cloud);
        let decimated = Stream::PointsDecimated.demand();
        assert!(!decimated.organized_cloud && !decimated.registered_depth && !decimated.points);
        assert_eq!(decimated.decimated_points as usize, POINTS_DECIMATION);
        assert!(Stream::RegisteredDepth.demand().registered_depth);
    }

    #[test]
    fn two_decimations_are_both_taken_from_the_organized_cloud() {
        let same = Demand::decimated_cloud(4).union(Demand::decimated_cloud(4));
        assert_eq!((same.decimated_points, same.organized_cloud), (4, false));
        let two = Demand::decimated_cloud(4).union(Demand::decimated_cloud(2));
        assert_eq!((two.decimated_points, two.organized_cloud), (0, true));
        assert!(Demand::decimated_cloud(1).points);
    }

    #[test]
    fn calibration_and_transforms_are_small_and_latched_images_are_heavy() {
        assert!(Stream::Transforms.latched());
        assert_eq!(Stream::Transforms.weight(), Weight::Small);
        assert_eq!(Stream::Points.weight(), Weight::Heavy);
        assert!(!Stream::Status.latched());
    }
}
