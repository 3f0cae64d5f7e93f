//! Exports from recordings: a libfreenect fakenect folder (raw disparity, RGB and
//! accelerometer, so libfreenect's fakenect can play a kinectd recording), PLY point clouds,
//! PNG images (16-bit millimetre depth, 8-bit RGB, and depth in colour for looking at:
//! [`colormap`]), and ROS 2 bags ([`ros2`]).

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
pub mod colormap;
pub mod ros2;

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::channels::codec;
use crate::channels::schema;
use crate::fakenect::{FakenectError, FakenectWriter};
use crate::frame::{Capture, DepthFormat, VideoFormat};
use crate::output::{holds_only, OutputError, OutputKind, PendingOutput};
use crate::process::chain::{Chain, ProcessError};
use crate::process::demosaic::{demosaic_grbg, DemosaicMethod};
use crate::process::raw;
use crate::record::reader::{Item, ReadError, RecordingReader};
use crate::source::replay::{ReplayOptions, ReplaySource};
use crate::source::{FrameSource, SourceError};
use crate::stop::Progress;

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
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error("interrupted: nothing was written (the output would have been incomplete)")]
    Interrupted,
}

/// What an export wrote and what it could not.
#[derive(Debug, Default)]
pub struct ExportReport {
    pub depth_frames: u64,
    pub video_frames: u64,
    pub motor_readings: u64,
    /// Messages that could not be exported, with the reason.
    pub skipped: Vec<String>,
    /// The calibration files written beside the frames, each with what it holds.
    pub calibration_files: Vec<String>,
    /// What the output does not keep of the recording (its calibration).
    pub warnings: Vec<String>,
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

/// Whether a folder holds only what a fakenect export writes (so `--force` may replace it).
pub fn is_fakenect_folder(dir: &Path) -> Result<(), String> {
    crate::fakenect::holds_only_a_recording(dir, None)
}

/// Whether a folder holds only what a PNG export writes (so `--force` may replace it).
pub fn is_png_export_folder(dir: &Path) -> Result<(), String> {
    holds_only(dir, |name, kind| {
        let stem = name
            .strip_prefix("depth-")
            .or_else(|| name.strip_prefix("registered-"))
            .or_else(|| name.strip_prefix("rgb-"))
            .or_else(|| name.strip_prefix("ir-"));
        let number = |n: &str| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit());
        kind.is_file()
            && stem.and_then(|s| s.strip_suffix(".png")).is_some_and(|n| {
                // NNNNNN, or NNNNNN-turbo-NEAR-FARm for a colour-mapped view.
                match n.split_once("-turbo-") {
                    Some((n, range)) => number(n) && range.ends_with('m'),
                    None => number(n),
                }
            })
    })
}

/// Writes the raw depth, video and motor channels of `input` as a fakenect folder `out`
/// (a new one, or with `force` one an earlier export wrote).
pub fn export_fakenect(
    input: &Path,
    out: &Path,
    force: bool,
    mut progress: impl FnMut(u64) -> Progress,
) -> Result<ExportReport, ExportError> {
    let mut reader = RecordingReader::open(input)?;
    let pending = PendingOutput::plan(
        out,
        OutputKind::Folder,
        &[input.to_path_buf()],
        force,
        Some(is_fakenect_folder),
    )?;
    let mut writer = FakenectWriter::create(pending.path())?;
    let mut report = ExportReport::default();
    write_fakenect_calibration(input, pending.path(), &mut report)?;
    let mut window = BinaryHeap::new();
    let mut arrival = 0u64;
    let mut rgb = Vec::new();
    let mut stop = None;
    loop {
        // At the end, or where the file is cut off or damaged, the window is emptied: every
        // message read before it is exported.
        let read = reader.next_item();
        report
            .skipped
            .extend(reader.take_skipped().iter().map(|e| e.to_string()));
        let item = match read {
            Ok(Some(item)) => Some(item),
            Ok(None) => None,
            Err(e) => {
                stop = Some(e);
                None
            }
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
            if progress(report.depth_frames) == Progress::Stop {
                return Err(ExportError::Interrupted);
            }
        }
        if end {
            break;
        }
    }
    writer.finish()?;
    pending.commit()?;
    if let Some(e) = stop {
        report.skipped.push(format!("export stopped early: {e}"));
    }
    Ok(report)
}

/// Keeps the calibration `input` was recorded with in the fakenect folder `dir`: the device's
/// record as libfreenect's `device.json`, and a calibration that is not the device's own (a
/// `--calib` one, an imported dataset's) as kinectd's `calibration.toml`, which the import
/// reads and libfreenect ignores. A calibration that cannot be read is said, not fatal.
fn write_fakenect_calibration(
    input: &Path,
    dir: &Path,
    report: &mut ExportReport,
) -> Result<(), ExportError> {
    let recorded = match crate::source::replay::recorded_calibration(input) {
        Ok(r) => r,
        Err(e) => {
            report.warnings.push(format!(
                "the recording's calibration is not exported: {e}; an import of the folder applies the Kinect v1 default unless given --calib"
            ));
            return Ok(());
        }
    };
    if let Some(device) = &recorded.device {
        crate::fakenect::write_device_json(dir, device)?;
        report.calibration_files.push(format!(
            "{}: the device's factory calibration (registration block, zero plane, const shift), read by libfreenect and kinectd",
            crate::fakenect::DEVICE_JSON
        ));
    }
    let Some(calibration) = recorded.calibration else {
        return Ok(());
    };
    if calibration.registers_with_device_tables() && recorded.device.is_some() {
        return Ok(());
    }
    let path = dir.join(crate::fakenect::CALIBRATION_TOML);
    std::fs::write(&path, crate::calib::files::to_toml(&calibration))
        .map_err(|source| ExportError::Io { path, source })?;
    report.calibration_files.push(format!(
        "{}: the calibration the recording was processed with ({}), read by kinectd's import",
        crate::fakenect::CALIBRATION_TOML,
        calibration.origin
    ));
    report.warnings.push(format!(
        "libfreenect's fakenect does not read {}: programs using libfreenect process the folder with {}",
        crate::fakenect::CALIBRATION_TOML,
        if recorded.device.is_some() {
            "the device's calibration (device.json) instead"
        } else {
            "their own default calibration"
        }
    ));
    Ok(())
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
                DepthFormat::Unpacked11 => raw::read_unpacked_le(&frame.payload, &mut values),
                DepthFormat::Packed10 | DepthFormat::Unpacked10 => {
                    report.skipped.push(format!(
                        "depth frame {}: fakenect holds 11-bit disparity, this frame is 10-bit",
                        frame.info.sequence
                    ));
                    return Ok(());
                }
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

/// What a replay-driven export went through: the captures it read and what the replay had to
/// skip (damaged messages, a cut-off or damaged file), so nothing is lost silently.
#[derive(Debug, Default)]
pub struct ProcessedReport {
    pub captures: u64,
    pub skipped: Vec<String>,
}

/// Replays `input` through the pipeline and hands each processed capture (with its index and
/// the replay, which knows the calibration it was processed with and the camera's frames) to
/// `each` until it returns `false`.
pub fn for_each_processed(
    input: &Path,
    options: ReplayOptions,
    mut each: impl FnMut(u64, &Capture, &ReplaySource) -> Result<bool, ExportError>,
) -> Result<ProcessedReport, ExportError> {
    let mut source = ReplaySource::open(input, options)?;
    let mut chain = Chain::new(source.calibration(), DemosaicMethod::MalvarHeCutler)?;
    let mut index = 0;
    let mut unprocessed = Vec::new();
    while let Some(capture) = source.next_capture()? {
        // A frame the chain cannot process (an unexpected mode) is counted, not fatal.
        if let Err(e) = chain.attach(&capture) {
            unprocessed.push(format!(
                "depth frame {}: {e}; not exported",
                capture.depth.info.sequence
            ));
            continue;
        }
        let more = each(index, &capture, &source)?;
        index += 1;
        if !more {
            break;
        }
    }
    let mut skipped = source.dropped().to_vec();
    skipped.extend(unprocessed);
    Ok(ProcessedReport {
        captures: index,
        skipped,
    })
}

fn create(path: &Path) -> Result<BufWriter<File>, ExportError> {
    File::create(path)
        .map(BufWriter::new)
        .map_err(|source| ExportError::Io {
            path: path.to_path_buf(),
            source,
        })
}

/// Which points a PLY export holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyLayout {
    /// The valid points only, in pixel order.
    ValidPoints,
    /// Every depth pixel in row order, each with its column and row; invalid ones NaN.
    Organized,
}

/// Writes capture `frame`'s cloud as a binary little-endian PLY: x y z float metres in the
/// depth camera frame, red green blue alpha uchar (alpha 0: the RGB camera did not see the
/// point, so its colour means nothing), and for an organized cloud the pixel's column and
/// row. The header's comments name the capture, the depth camera's intrinsics and the image
/// size. Returns the number of points written and what the replay skipped on its way to the
/// capture (the file is read only that far).
pub fn export_ply(
    input: &Path,
    frame: u64,
    out: &Path,
    layout: PlyLayout,
    force: bool,
) -> Result<(usize, Vec<String>), ExportError> {
    let mut pending =
        PendingOutput::plan(out, OutputKind::File, &[input.to_path_buf()], force, None)?;
    let mut written = None;
    let seen = for_each_processed(input, ReplayOptions::default(), |i, capture, source| {
        let calib = source.calibration();
        if i < frame {
            return Ok(true);
        }
        let cloud = capture.products.cloud.get().expect("attached by the chain");
        let file = pending.take_file();
        let path = pending.path();
        let io = |source| ExportError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = file.ok_or_else(|| {
            io(std::io::Error::other(
                "its temporary file was already taken",
            ))
        })?;
        let mut f = BufWriter::new(file);
        let count = match layout {
            PlyLayout::ValidPoints => cloud.valid_count(),
            PlyLayout::Organized => cloud.points.len(),
        };
        let camera = &calib.depth_camera;
        let mut header = format!(
            "ply\nformat binary_little_endian 1.0\ncomment kinectd {} capture {frame} of {}\n\
             comment frame_id {}\ncomment depth camera {}x{} fx {} fy {} cx {} cy {}\n\
             comment alpha 0: not seen by the RGB camera\n",
            env!("CARGO_PKG_VERSION"),
            input.display(),
            schema::CameraFrames::default().depth,
            camera.width,
            camera.height,
            camera.fx,
            camera.fy,
            camera.cx,
            camera.cy,
        );
        if layout == PlyLayout::Organized {
            header.push_str(&format!(
                "comment organized {} columns by {} rows, invalid points NaN\n",
                cloud.width, cloud.height
            ));
        }
        header.push_str(&format!(
            "element vertex {count}\nproperty float x\nproperty float y\nproperty float z\n\
             property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
        ));
        if layout == PlyLayout::Organized {
            header.push_str("property ushort u\nproperty ushort v\n");
        }
        header.push_str("end_header\n");
        f.write_all(header.as_bytes()).map_err(io)?;
        for (k, p) in cloud.points.iter().enumerate() {
            if layout == PlyLayout::ValidPoints && !p.is_valid() {
                continue;
            }
            let mut rec = [0u8; 20];
            rec[0..4].copy_from_slice(&p.x.to_le_bytes());
            rec[4..8].copy_from_slice(&p.y.to_le_bytes());
            rec[8..12].copy_from_slice(&p.z.to_le_bytes());
            rec[12..16].copy_from_slice(&p.rgba);
            let len = if layout == PlyLayout::Organized {
                let (u, v) = (k % cloud.width.max(1), k / cloud.width.max(1));
                rec[16..18].copy_from_slice(&(u as u16).to_le_bytes());
                rec[18..20].copy_from_slice(&(v as u16).to_le_bytes());
                20
            } else {
                16
            };
            f.write_all(&rec[..len]).map_err(io)?;
        }
        f.flush().map_err(io)?;
        written = Some(count);
        Ok(false)
    })?;
    match written {
        Some(n) => {
            pending.commit()?;
            Ok((n, seen.skipped))
        }
        None => Err(ExportError::Content {
            path: input.to_path_buf(),
            problem: format!(
                "has {} captures; there is no capture {frame} (they count from 0){}",
                seen.captures,
                seen.skipped
                    .first()
                    .map(|s| format!("; {s}"))
                    .unwrap_or_default()
            ),
        }),
    }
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

/// Whether a recording holds depth frames (raw or images); one made with depth off holds
/// video alone. Stops at the first depth message.
fn has_depth(input: &Path) -> Result<bool, ExportError> {
    let mut reader = RecordingReader::open(input)?;
    // Channels are declared up front whatever was recorded: look for a depth message.
    while let Some(item) = reader.next_item()? {
        if let Item::Message(m) = item {
            let topic = m.channel.topic.as_str();
            if topic == schema::TOPIC_DEPTH_RAW || topic == schema::TOPIC_DEPTH_IMAGE {
                return Ok(true);
            }
        }
    }
    Ok(false)
}

/// The PNG export of a recording without depth (`run --depth-mode off`, e.g. 1280×1024 IR):
/// every video frame, IR as `ir-NNNNNN.png`, colour as `rgb-NNNNNN.png`.
fn export_video_alone(
    input: &Path,
    frame: Option<u64>,
    dir: &Path,
    progress: &mut impl FnMut(u64) -> Progress,
) -> Result<PngReport, ExportError> {
    let mut reader = RecordingReader::open(input)?;
    let (mut index, mut written, mut skipped) = (0u64, 0u64, Vec::new());
    while let Some(item) = reader.next_item()? {
        let Item::Message(m) = item else { continue };
        if m.channel.topic != schema::TOPIC_VIDEO_RAW {
            continue;
        }
        let video = match codec::video_from_message(&m.data) {
            Ok(v) => v,
            Err(e) => {
                skipped.push(format!("video at {} ns: {e}", m.log_time));
                continue;
            }
        };
        let i = index;
        index += 1;
        if frame.is_some_and(|f| i != f) {
            continue;
        }
        let wrote = write_ir_png(&dir.join(format!("ir-{i:06}.png")), &video)?
            || write_colour_png(&dir.join(format!("rgb-{i:06}.png")), &video)?;
        if wrote {
            written += 1;
            if progress(written) == Progress::Stop {
                return Err(ExportError::Interrupted);
            }
        }
    }
    skipped.extend(reader.take_skipped().iter().map(ToString::to_string));
    if written == 0 {
        return Err(ExportError::Content {
            path: input.to_path_buf(),
            problem: "holds no depth and no video frames; nothing to export".into(),
        });
    }
    Ok(PngReport {
        captures: written,
        skipped,
    })
}

/// Writes a colour frame (Bayer, demosaiced bilinearly; UYVY; RGB) as an RGB PNG; other
/// frames write nothing.
fn write_colour_png(path: &Path, frame: &crate::frame::RawVideoFrame) -> Result<bool, ExportError> {
    let (w, h) = (
        frame.mode.resolution.width as usize,
        frame.mode.resolution.height as usize,
    );
    let bad = |problem: String| ExportError::Content {
        path: path.to_path_buf(),
        problem: format!("video frame {}: {problem}", frame.info.sequence),
    };
    if frame.payload.len() != frame.mode.format.frame_bytes(frame.mode.resolution) {
        return Err(bad(format!("{} bytes for its mode", frame.payload.len())));
    }
    let mut rgb = vec![0u8; w * h * 3];
    match frame.mode.format {
        VideoFormat::BayerGrbg => {
            demosaic_grbg(&frame.payload, w, h, DemosaicMethod::Bilinear, &mut rgb)
                .map_err(|e| bad(e.to_string()))?
        }
        VideoFormat::Uyvy => raw::uyvy_to_rgb(&frame.payload, &mut rgb),
        VideoFormat::Rgb8 => rgb.copy_from_slice(&frame.payload),
        VideoFormat::Ir8 | VideoFormat::Ir10Packed => return Ok(false),
    }
    write_png(path, w, h, png::ColorType::Rgb, png::BitDepth::Eight, &rgb)?;
    Ok(true)
}

/// Writes an IR frame as a grey PNG: 10-bit IR as 16-bit samples holding the sensor's values
/// (0–1023), 8-bit IR as 8-bit. Colour frames are not IR: nothing is written.
fn write_ir_png(path: &Path, frame: &crate::frame::RawVideoFrame) -> Result<bool, ExportError> {
    let (w, h) = (
        frame.mode.resolution.width as usize,
        frame.mode.resolution.height as usize,
    );
    let (depth, samples) = match frame.mode.format {
        VideoFormat::Ir10Packed => {
            let mut values = vec![0u16; w * h];
            raw::unpack_10bit(&frame.payload, &mut values).map_err(|e| ExportError::Content {
                path: path.to_path_buf(),
                problem: format!("IR frame {}: {e}", frame.info.sequence),
            })?;
            let bytes = values.iter().flat_map(|v| v.to_be_bytes()).collect();
            (png::BitDepth::Sixteen, bytes)
        }
        VideoFormat::Ir8 => (png::BitDepth::Eight, frame.payload.clone()),
        _ => return Ok(false),
    };
    write_png(path, w, h, png::ColorType::Grayscale, depth, &samples)?;
    Ok(true)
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

/// What a PNG export wrote, and what the replay skipped.
#[derive(Debug)]
pub struct PngReport {
    pub captures: u64,
    pub skipped: Vec<String>,
}

/// Writes `depth-NNNNNN.png` (16-bit mm, depth camera grid), `registered-NNNNNN.png` (16-bit
/// mm, RGB grid) and `rgb-NNNNNN.png` for every capture, or only capture `frame`, into the
/// folder `out` (a new one, or with `force` one an earlier PNG export wrote). With
/// `colouring`, each depth image also as an 8-bit RGB view, `depth-NNNNNN-turbo-NEAR-FARm.png`
/// (and `registered-…`), the range in metres in its name.
pub fn export_png(
    input: &Path,
    frame: Option<u64>,
    out: &Path,
    force: bool,
    colouring: Option<colormap::DepthColouring>,
    mut progress: impl FnMut(u64) -> Progress,
) -> Result<PngReport, ExportError> {
    let pending = PendingOutput::plan(
        out,
        OutputKind::Folder,
        &[input.to_path_buf()],
        force,
        Some(is_png_export_folder),
    )?;
    let dir = pending.path().to_path_buf();
    if !has_depth(input)? {
        let report = export_video_alone(input, frame, &dir, &mut progress)?;
        pending.commit()?;
        return Ok(report);
    }
    let mut written = 0;
    let seen = for_each_processed(input, ReplayOptions::default(), |i, capture, _| {
        if frame.is_some_and(|f| i < f) {
            return Ok(true);
        }
        let p = &capture.products;
        let depth = p.metric_depth.get().expect("attached by the chain");
        write_png(
            &dir.join(format!("depth-{i:06}.png")),
            depth.width,
            depth.height,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &millimetre_png_samples(&depth.metres),
        )?;
        let registered = p.registered_depth.get().expect("attached by the chain");
        write_png(
            &dir.join(format!("registered-{i:06}.png")),
            registered.width,
            registered.height,
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &millimetre_png_samples(&registered.metres),
        )?;
        if let Some(c) = colouring {
            for (name, image) in [("depth", depth), ("registered", registered)] {
                write_png(
                    &dir.join(format!("{name}-{i:06}-{}.png", c.file_tag())),
                    image.width,
                    image.height,
                    png::ColorType::Rgb,
                    png::BitDepth::Eight,
                    &c.colour(&image.metres),
                )?;
            }
        }
        if let Some(rgb) = p.rgb.get() {
            write_png(
                &dir.join(format!("rgb-{i:06}.png")),
                rgb.width,
                rgb.height,
                png::ColorType::Rgb,
                png::BitDepth::Eight,
                &rgb.data,
            )?;
        }
        if let Some(video) = capture.video.as_deref() {
            write_ir_png(&dir.join(format!("ir-{i:06}.png")), video)?;
        }
        written += 1;
        if progress(written) == Progress::Stop {
            return Err(ExportError::Interrupted);
        }
        Ok(frame.is_none())
    })?;
    if written == 0 {
        return Err(ExportError::Content {
            path: input.to_path_buf(),
            problem: format!(
                "has {} captures; nothing to export{}",
                seen.captures,
                seen.skipped
                    .first()
                    .map(|s| format!("; {s}"))
                    .unwrap_or_default()
            ),
        });
    }
    pending.commit()?;
    Ok(PngReport {
        captures: written,
        skipped: seen.skipped,
    })
}
