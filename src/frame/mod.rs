//! Frame types: what a source delivers (raw depth and raw video payloads with their timing
//! and provenance) and the processed products the pipeline attaches to them.
//!
//! Frames travel between stages as `Arc`; products are attached once, with `OnceLock`, so a
//! stage that computes metric depth or a point cloud hands it to every later stage without a
//! copy and without locking.

pub mod clock;
pub mod events;
pub mod image;
pub mod pointcloud;

use std::fmt;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, SystemTime};

use crate::frame::image::{DepthImage, RgbImage};
use crate::frame::pointcloud::{DecimatedPoints, PointCloud, WireCloud};

/// Width and height of an image in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct Resolution {
    pub width: u32,
    pub height: u32,
}

impl Resolution {
    pub const VGA: Resolution = Resolution {
        width: 640,
        height: 480,
    };
    pub const IR_VGA: Resolution = Resolution {
        width: 640,
        height: 488,
    };
    pub const SXGA: Resolution = Resolution {
        width: 1280,
        height: 1024,
    };

    pub fn pixels(self) -> usize {
        self.width as usize * self.height as usize
    }
}

impl fmt::Display for Resolution {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

/// How depth samples are laid out in a raw depth payload.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthFormat {
    /// 11-bit disparity, MSB-first bit stream, 8 pixels per 11 bytes (what the sensor sends).
    Packed11,
    /// 10-bit disparity, MSB-first bit stream, 4 pixels per 5 bytes.
    Packed10,
    /// 11-bit disparity as little-endian u16 per pixel (libfreenect `FREENECT_DEPTH_11BIT`).
    Unpacked11,
    /// 10-bit disparity as little-endian u16 per pixel (libfreenect `FREENECT_DEPTH_10BIT`).
    Unpacked10,
    /// Metric depth as little-endian u16 per pixel, `units_per_metre` units to the metre
    /// (1000 for millimetres, 5000 for the TUM RGB-D benchmark); 0 means no depth. What
    /// imported datasets hold instead of raw disparity.
    MetricU16 { units_per_metre: u32 },
    /// Metric depth as little-endian f32 metres per pixel; NaN or 0 means no depth.
    MetricF32,
}

impl DepthFormat {
    /// Bits of information per sample.
    pub fn bits(self) -> u32 {
        match self {
            DepthFormat::Packed11 | DepthFormat::Unpacked11 => 11,
            DepthFormat::Packed10 | DepthFormat::Unpacked10 => 10,
            DepthFormat::MetricU16 { .. } => 16,
            DepthFormat::MetricF32 => 32,
        }
    }

    /// Whether samples are already distances (no disparity model applies).
    pub fn is_metric(self) -> bool {
        matches!(self, DepthFormat::MetricU16 { .. } | DepthFormat::MetricF32)
    }

    /// Payload size in bytes of one frame at `resolution`.
    pub fn frame_bytes(self, resolution: Resolution) -> usize {
        let pixels = resolution.pixels();
        match self {
            DepthFormat::Packed11 => pixels * 11 / 8,
            DepthFormat::Packed10 => pixels * 10 / 8,
            DepthFormat::Unpacked11 | DepthFormat::Unpacked10 | DepthFormat::MetricU16 { .. } => {
                pixels * 2
            }
            DepthFormat::MetricF32 => pixels * 4,
        }
    }
}

/// How samples are laid out in a raw video payload.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VideoFormat {
    /// 8-bit Bayer mosaic in the Kinect's GRBG order.
    BayerGrbg,
    /// 10-bit infrared, MSB-first packed, 4 pixels per 5 bytes.
    Ir10Packed,
    /// 8-bit infrared, one byte per pixel.
    Ir8,
    /// UYVY 4:2:2 (U0 Y0 V0 Y1 per pixel pair).
    Uyvy,
    /// 8-bit RGB, already demosaiced (what fakenect recordings store).
    Rgb8,
}

impl VideoFormat {
    /// Whether frames are colour (they colour a point cloud); IR is not.
    pub fn is_colour(self) -> bool {
        !matches!(self, VideoFormat::Ir8 | VideoFormat::Ir10Packed)
    }

    pub fn frame_bytes(self, resolution: Resolution) -> usize {
        let pixels = resolution.pixels();
        match self {
            VideoFormat::BayerGrbg | VideoFormat::Ir8 => pixels,
            VideoFormat::Ir10Packed => pixels * 10 / 8,
            VideoFormat::Uyvy => pixels * 2,
            VideoFormat::Rgb8 => pixels * 3,
        }
    }
}

/// A depth stream mode: what the sensor was asked to deliver.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct DepthMode {
    pub resolution: Resolution,
    pub format: DepthFormat,
    pub fps: u32,
}

impl DepthMode {
    /// The mode every Kinect v1 offers: 640×480 11-bit at 30 fps.
    pub const DEFAULT: DepthMode = DepthMode {
        resolution: Resolution::VGA,
        format: DepthFormat::Packed11,
        fps: 30,
    };

    pub fn frame_bytes(&self) -> usize {
        self.format.frame_bytes(self.resolution)
    }
}

/// A video stream mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct VideoMode {
    pub resolution: Resolution,
    pub format: VideoFormat,
    pub fps: u32,
}

impl VideoMode {
    /// 640×480 Bayer at 30 fps.
    pub const DEFAULT: VideoMode = VideoMode {
        resolution: Resolution::VGA,
        format: VideoFormat::BayerGrbg,
        fps: 30,
    };

    pub fn frame_bytes(&self) -> usize {
        self.format.frame_bytes(self.resolution)
    }
}

/// Which source produced a frame: `"sim:box.toml"`, `"live:A00366A20113045A"`, ….
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct SourceId(Arc<str>);

impl SourceId {
    pub fn new(name: &str) -> SourceId {
        SourceId(Arc::from(name))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for SourceId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// When and where a frame was captured.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameInfo {
    /// The sensor's own 60 MHz clock at the frame's end-of-frame packet (wraps every ≈71.6 s).
    pub device_timestamp: u32,
    /// Per-stream frame counter assigned by the source, starting at 0.
    pub sequence: u64,
    /// Host monotonic clock at arrival, as time since the source started.
    pub host_monotonic: Duration,
    /// Host wall clock at arrival.
    pub host_wall: SystemTime,
    /// The device timestamp mapped onto the host monotonic clock (see `clock`), when the
    /// source tracks the device clock.
    pub host_estimate: Option<Duration>,
    pub source: SourceId,
}

impl FrameInfo {
    /// A frame made with no clock at all (benchmarks, tests): every time zero, sequence 0.
    pub fn untimed(source: SourceId) -> FrameInfo {
        FrameInfo {
            device_timestamp: 0,
            sequence: 0,
            host_monotonic: Duration::ZERO,
            host_wall: SystemTime::UNIX_EPOCH,
            host_estimate: None,
            source,
        }
    }
}

/// The ticks per second of the sensor clock.
pub const DEVICE_CLOCK_HZ: u32 = 60_000_000;

/// A depth frame exactly as the device (or a recording of it) delivered it.
#[derive(Clone, Debug)]
pub struct RawDepthFrame {
    pub mode: DepthMode,
    pub payload: Vec<u8>,
    pub info: FrameInfo,
}

/// A video frame (Bayer, IR, UYVY or RGB) exactly as delivered.
#[derive(Clone, Debug)]
pub struct RawVideoFrame {
    pub mode: VideoMode,
    pub payload: Vec<u8>,
    pub info: FrameInfo,
}

/// The products the pipeline computes from a capture. Each is set at most once.
#[derive(Debug, Default)]
pub struct Products {
    /// Depth in metres on the depth camera's pixel grid.
    pub metric_depth: OnceLock<Arc<DepthImage>>,
    /// Depth in metres on the RGB camera's pixel grid (z-buffered).
    pub registered_depth: OnceLock<Arc<DepthImage>>,
    /// Demosaiced colour.
    pub rgb: OnceLock<Arc<RgbImage>>,
    /// Coloured point cloud in the depth camera frame, organized (one point per depth
    /// pixel).
    pub cloud: OnceLock<Arc<PointCloud>>,
    /// The same cloud's valid points in their wire layout, for the points channel.
    pub points: OnceLock<Arc<WireCloud>>,
    /// Every n-th row and column of them, for the decimated channel.
    pub decimated_points: OnceLock<Arc<DecimatedPoints>>,
}

/// A depth frame and the video frame paired with it, plus everything derived from them.
#[derive(Debug)]
pub struct Capture {
    pub depth: Arc<RawDepthFrame>,
    pub video: Option<Arc<RawVideoFrame>>,
    pub products: Products,
}

impl Capture {
    /// Video time minus depth time in milliseconds, if both frames are present: from the
    /// device clock when both carry one, else from the host times (datasets such as TUM
    /// keep only those).
    pub fn skew_ms(&self) -> Option<f64> {
        let video = self.video.as_ref()?;
        if self.has_device_clock() {
            return Some(crate::frame::clock::skew_ms(
                self.depth.info.device_timestamp,
                video.info.device_timestamp,
            ));
        }
        let ms = |t: std::time::SystemTime| {
            t.duration_since(std::time::SystemTime::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64() * 1e3)
        };
        Some(ms(video.info.host_wall) - ms(self.depth.info.host_wall))
    }

    /// Whether both frames carry device timestamps (a device clock reads 0 only by chance,
    /// while datasets without one leave it 0).
    pub fn has_device_clock(&self) -> bool {
        let video = self.video.as_ref().map_or(0, |v| v.info.device_timestamp);
        self.depth.info.device_timestamp != 0 && video != 0
    }

    pub fn new(depth: Arc<RawDepthFrame>, video: Option<Arc<RawVideoFrame>>) -> Arc<Capture> {
        Arc::new(Capture {
            depth,
            video,
            products: Products::default(),
        })
    }
}
