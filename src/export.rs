//! Exports from recordings: a libfreenect fakenect folder (raw disparity, RGB and
//! accelerometer, so libfreenect's fakenect can play a kinectd recording), PLY point clouds,
//! and PNG images (16-bit millimetre depth, 8-bit RGB).

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::fakenect::{FakenectError, FakenectWriter};
use crate::frame::{Capture, DepthFormat, VideoFormat};
use crate::process::chain::{Chain, ProcessError};
use crate::process::demosaic::{demosaic_grbg, DemosaicMethod};
use crate::process::raw;
use crate::record::codec;
use crate::record::reader::{Item, ReadError, RecordingReader};
use crate::record::schema;
use crate::source::replay::{ReplayOptions, ReplaySource};
use crate::source::{FrameSource, SourceError};

#[derive(Debug, Error)]
pub enum ExportError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error(transparent)]
    Fakenect(#[from] FakenectError),
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Process(#[from] ProcessError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {problem}", path.display())]
    Content { path: PathBuf, problem: String },
}

/// What an export wrote and what it could not.
#[derive(Debug, Default)]
pub struct ExportReport {
    pub depth_frames: u64,
    pub video_frames: u64,
    pub motor_readings: u64,
    /// Messages that could not be exported, with the reason.
    pub skipped: Vec<String>,
}

/// A message waiting in the reorder window: fakenect's INDEX lists files in time order, while
/// a recording interleaves a capture's side events and frames by arrival.
struct Pending {
    log_time: u64,
    arrival: u64,
    topic: String,
    data: Vec<u8>,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time, self.arrival) == (other.log_time, other.arrival)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.log_time, self.arrival).cmp(&(other.log_time, other.arrival))
    }
}

/// Messages held back to restore time order; a capture's side events are never further apart.
const REORDER_WINDOW: usize = 16;

fn wall_seconds(nanos: u64) -> f64 {
    // Whole microseconds, as fakenect names files, so names survive import → export exactly.
    ((nanos + 500) / 1000) as f64 / 1e6
}

/// Writes the raw depth, video and motor channels of `input` as a fakenect folder.
pub fn export_fakenect(
    input: &Path,
    out: &Path,
    mut progress: impl FnMut(u64),
) -> Result<ExportReport, ExportError> {
    let mut reader = RecordingReader::open(input)?;
    let mut writer = FakenectWriter::create(out)?;
    let mut report = ExportReport::default();
    let mut window = BinaryHeap::new();
    let mut arrival = 0u64;
    let mut rgb = Vec::new();
    let stop = loop {
        let item = match reader.next_item() {
            Ok(Some(item)) => Some(item),
            Ok(None) => None,
            Err(e) => break Some(e),
        };
        let end = item.is_none();
        if let Some(Item::Message(m)) = item {
            if matches!(
                m.channel.topic.as_str(),
                schema::TOPIC_DEPTH_RAW | schema::TOPIC_VIDEO_RAW | schema::TOPIC_MOTOR
            ) {
                window.push(Reverse(Pending {
                    log_time: m.log_time,
                    arrival,
                    topic: m.channel.topic.clone(),
                    data: m.data,
                }));
                arrival += 1;
            }
        }
        while window.len() > REORDER_WINDOW || (end && !window.is_empty()) {
            let Reverse(p) = window.pop().expect("not empty");
            write_fakenect_entry(&mut writer, &p, &mut rgb, &mut report)?;
            progress(report.depth_frames);
        }
        if end {
            break None;
        }
    };
    writer.finish()?;
    if let Some(e) = stop {
        report.skipped.push(format!("export stopped early: {e}"));
    }
    Ok(report)
}

fn write_fakenect_entry(
    writer: &mut FakenectWriter,
    p: &Pending,
    rgb: &mut Vec<u8>,
    report: &mut ExportReport,
) -> Result<(), ExportError> {
    let wall = wall_seconds(p.log_time);
    match p.topic.as_str() {
        schema::TOPIC_DEPTH_RAW => {
            let frame = match codec::depth_from_message(&p.data) {
                Ok((f, _)) => f,
                Err(e) => {
                    report
                        .skipped
                        .push(format!("depth at {} ns: {e}", p.log_time));
                    return Ok(());
                }
            };
            let (w, h) = (
                frame.mode.resolution.width as usize,
                frame.mode.resolution.height as usize,
            );
            let mut values = vec![0u16; w * h];
            let unpacked = match frame.mode.format {
                DepthFormat::Packed11 => raw::unpack_11bit(&frame.payload, &mut values),
                DepthFormat::Packed10 => raw::unpack_10bit(&frame.payload, &mut values),
                DepthFormat::Unpacked11 => raw::read_unpacked_le(&frame.payload, &mut values),
                DepthFormat::MetricU16 { .. } | DepthFormat::MetricF32 => {
                    report.skipped.push(format!(
                        "depth frame {}: fakenect holds raw disparity, this frame is metric depth",
                        frame.info.sequence
                    ));
                    return Ok(());
                }
            };
            if let Err(e) = unpacked {
                report
                    .skipped
                    .push(format!("depth frame {}: {e}", frame.info.sequence));
                return Ok(());
            }
            writer.write_depth(wall, frame.info.device_timestamp, w, h, &values)?;
            report.depth_frames += 1;
        }
        schema::TOPIC_VIDEO_RAW => {
            let frame = match codec::video_from_message(&p.data) {
                Ok(f) => f,
                Err(e) => {
                    report
                        .skipped
                        .push(format!("video at {} ns: {e}", p.log_time));
                    return Ok(());
                }
            };
            let (w, h) = (
                frame.mode.resolution.width as usize,
                frame.mode.resolution.height as usize,
            );
            rgb.resize(w * h * 3, 0);
            match frame.mode.format {
                VideoFormat::Rgb8 => rgb.copy_from_slice(&frame.payload),
                // libfreenect's FREENECT_VIDEO_RGB is a bilinear demosaic of the same mosaic.
                VideoFormat::BayerGrbg => {
                    if let Err(e) =
                        demosaic_grbg(&frame.payload, w, h, DemosaicMethod::Bilinear, rgb)
                    {
                        report
                            .skipped
                            .push(format!("video frame {}: {e}", frame.info.sequence));
                        return Ok(());
                    }
                }
                VideoFormat::Uyvy => raw::uyvy_to_rgb(&frame.payload, rgb),
                VideoFormat::Ir8 | VideoFormat::Ir10Packed => {
                    report.skipped.push(format!(
                        "video frame {}: fakenect records RGB, this is infrared",
                        frame.info.sequence
                    ));
                    return Ok(());
                }
            }
            writer.write_rgb(wall, frame.info.device_timestamp, w, h, rgb)?;
            report.video_frames += 1;
        }
        _ => {
            let reading = serde_json::from_slice::<serde_json::Value>(&p.data)
                .ok()
                .and_then(|v| schema::motor_from_json(&v));
            match reading {
                Some((ts, state)) => {
                    writer.write_tilt(wall, ts, &state)?;
                    report.motor_readings += 1;
                }
                None => report
                    .skipped
                    .push(format!("motor reading at {} ns is malformed", p.log_time)),
            }
        }
    }
    Ok(())
}

/// Replays `input` through the pipeline and hands each processed capture (with its index) to
/// `each` until it returns `false`.
pub fn for_each_processed(
    input: &Path,
    options: ReplayOptions,
    mut each: impl FnMut(u64, &Capture) -> Result<bool, ExportError>,
) -> Result<u64, ExportError> {
    let mut source = ReplaySource::open(input, options)?;
    let mut chain = Chain::new(source.calibration(), DemosaicMethod::MalvarHeCutler)?;
    let mut index = 0;
    while let Some(capture) = source.next_capture()? {
        chain.attach(&capture)?;
        let more = each(index, &capture)?;
        index += 1;
        if !more {
            break;
        }
    }
    Ok(index)
}

fn create(path: &Path) -> Result<BufWriter<File>, ExportError> {
    File::create(path)
        .map(BufWriter::new)
        .map_err(|source| ExportError::Io {
            path: path.to_path_buf(),
            source,
        })
}

/// Writes the valid points of capture `frame` as a binary little-endian PLY (x y z float
/// metres in the depth camera frame, red green blue uchar). Returns the number of points.
pub fn export_ply(input: &Path, frame: u64, out: &Path) -> Result<usize, ExportError> {
    let mut written = None;
    let seen = for_each_processed(input, ReplayOptions::default(), |i, capture| {
        if i < frame {
            return Ok(true);
        }
        let cloud = capture.products.cloud.get().expect("attached by the chain");
        let points: Vec<_> = cloud.points.iter().filter(|p| p.is_valid()).collect();
        let mut f = create(out)?;
        let io = |source| ExportError::Io {
            path: out.to_path_buf(),
            source,
        };
        write!(
            f,
            "ply\nformat binary_little_endian 1.0\ncomment kinectd {} capture {frame} of {}\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
            env!("CARGO_PKG_VERSION"),
            input.display(),
            points.len()
        )
        .map_err(io)?;
        for p in &points {
            let mut rec = [0u8; 15];
            rec[0..4].copy_from_slice(&p.x.to_le_bytes());
            rec[4..8].copy_from_slice(&p.y.to_le_bytes());
            rec[8..12].copy_from_slice(&p.z.to_le_bytes());
            rec[12..15].copy_from_slice(&p.rgba[..3]);
            f.write_all(&rec).map_err(io)?;
        }
        f.flush().map_err(io)?;
        written = Some(points.len());
        Ok(false)
    })?;
    written.ok_or_else(|| ExportError::Content {
        path: input.to_path_buf(),
        problem: format!("has {seen} captures; there is no capture {frame} (they count from 0)"),
    })
}

fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    colour: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), ExportError> {
    let io = |e: png::EncodingError| ExportError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    };
    let mut encoder = png::Encoder::new(create(path)?, width as u32, height as u32);
    encoder.set_color(colour);
    encoder.set_depth(depth);
    let mut w = encoder.write_header().map_err(io)?;
    w.write_image_data(data).map_err(io)?;
    w.finish().map_err(io)
}

/// Millimetres as 16-bit PNG samples (big-endian, as PNG stores them); 0 = no depth.
fn millimetre_png_samples(metres: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(metres.len() * 2);
    for &z in metres {
        let mm = if z.is_finite() && z > 0.0 {
            (z * 1000.0).round().min(65535.0) as u16
        } else {
            0
        };
        out.extend_from_slice(&mm.to_be_bytes());
    }
    out
}

/// Writes `depth-NNNNNN.png` (16-bit mm, depth camera grid), `registered-NNNNNN.png` (16-bit
/// mm, RGB grid) and `rgb-NNNNNN.png` for every capture, or only capture `frame`. Returns the
/// number of captures written.
pub fn export_png(input: &Path, frame: Option<u64>, out: &Path) -> Result<u64, ExportError> {
    std::fs::create_dir_all(out).map_err(|source| ExportError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let mut written = 0;
    let seen = for_each_processed(input, ReplayOptions::default(), |i, capture| {
        if frame.is_some_and(|f| i < f) {
            return Ok(true);
        }
        let p = &capture.products;
        let depth = p.metric_depth.get().expect("attached by the chain");
        write_png(
            &out.join(format!("depth-{i:06}.png")),
            depth.width,
            depth.height,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &millimetre_png_samples(&depth.metres),
        )?;
        let registered = p.registered_depth.get().expect("attached by the chain");
        write_png(
            &out.join(format!("registered-{i:06}.png")),
            registered.width,
            registered.height,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &millimetre_png_samples(&registered.metres),
        )?;
        if let Some(rgb) = p.rgb.get() {
            write_png(
                &out.join(format!("rgb-{i:06}.png")),
                rgb.width,
                rgb.height,
                png::ColorType::Rgb,
                png::BitDepth::Eight,
                &rgb.data,
            )?;
        }
        written += 1;
        Ok(frame.is_none())
    })?;
    if written == 0 {
        return Err(ExportError::Content {
            path: input.to_path_buf(),
            problem: format!("has {seen} captures; nothing to export"),
        });
    }
    Ok(written)
}
