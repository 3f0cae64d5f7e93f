//! Reads a TUM RGB-D benchmark sequence folder (Sturm et al., IROS 2012): `rgb.txt` and
//! `depth.txt` list `timestamp filename` lines; depth PNGs are 16-bit, 5000 units per metre,
//! 0 = no data, already registered to the RGB camera; `groundtruth.txt` holds
//! `timestamp tx ty tz qx qy qz qw` poses of the RGB camera's optical centre in the world.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::calib::camera::{Distortion, PinholeCamera};
use crate::calib::KinectCalibration;
use crate::frame::events::{ACCELEROMETER_COUNTS_PER_G, STANDARD_GRAVITY};
use crate::frame::{
    Capture, DepthFormat, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, Resolution, SourceId,
    VideoFormat, VideoMode,
};
use crate::source::{FrameSource, SourceError};

/// TUM depth PNG units per metre.
pub const TUM_DEPTH_SCALE: u32 = 5000;
/// TUM's associate.py default: RGB and depth further apart than this are not a pair.
pub const MAX_PAIR_GAP_S: f64 = 0.02;

/// One `timestamp filename` line.
#[derive(Clone, Debug, PartialEq)]
pub struct ListEntry {
    pub time: f64,
    pub file: String,
}

/// A ground-truth pose: the RGB camera's optical centre in the world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruthPose {
    pub time: f64,
    pub world_from_camera: Isometry3<f64>,
}

fn content(path: &Path, line: usize, problem: impl Into<String>) -> SourceError {
    SourceError::Dataset(format!(
        "{}: line {line}: {}",
        path.display(),
        problem.into()
    ))
}

/// TUM's longest list (fr3/long_office, 2 585 frames) is 90 KB; its ground truth a few MB.
const TEXT_FILE_LIMIT: u64 = 256 << 20;

fn read_text(path: &Path) -> Result<String, SourceError> {
    crate::input_file::read_text(path, TEXT_FILE_LIMIT)
        .map_err(|e| SourceError::Dataset(format!("{}: {e}", path.display())))
}

/// The non-empty, non-comment (`#`) lines of a TUM text file, with 0-based line indexes.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .map(str::trim)
        .enumerate()
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

/// Parses `rgb.txt` / `depth.txt`.
pub fn parse_list(path: &Path) -> Result<Vec<ListEntry>, SourceError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in data_lines(&text) {
        let mut parts = line.split_whitespace();
        let (Some(t), Some(file)) = (parts.next(), parts.next()) else {
            return Err(content(path, i + 1, "expected `timestamp filename`"));
        };
        let time: f64 = t
            .parse()
            .ok()
            .filter(|t: &f64| (0.0..crate::fakenect::MAX_WALL_TIME_S).contains(t))
            .ok_or_else(|| content(path, i + 1, format!("`{t}` is not a timestamp")))?;
        if file.contains("..") || file.starts_with('/') {
            return Err(content(
                path,
                i + 1,
                format!("`{file}` leaves the dataset folder"),
            ));
        }
        out.push(ListEntry {
            time,
            file: file.to_string(),
        });
    }
    Ok(out)
}

/// The data lines of a text file of numbers, each with `count` finite numbers (`what` names
/// the layout in errors), with their 1-based line numbers.
fn number_rows(
    path: &Path,
    count: usize,
    what: &str,
) -> Result<Vec<(usize, Vec<f64>)>, SourceError> {
    let text = read_text(path)?;
    let mut rows = Vec::new();
    for (i, line) in data_lines(&text) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|w| w.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| content(path, i + 1, format!("expected `{what}`")))?;
        if v.len() != count || v.iter().any(|x| !x.is_finite()) {
            return Err(content(path, i + 1, format!("expected `{what}`")));
        }
        rows.push((i + 1, v));
    }
    Ok(rows)
}

/// Parses `groundtruth.txt`.
pub fn parse_ground_truth(path: &Path) -> Result<Vec<GroundTruthPose>, SourceError> {
    let mut out = Vec::new();
    for (line, v) in number_rows(path, 8, "t tx ty tz qx qy qz qw")? {
        let q = Quaternion::new(v[7], v[4], v[5], v[6]);
        if q.norm() < 1e-6 {
            return Err(content(path, line, "the quaternion is zero"));
        }
        out.push(GroundTruthPose {
            time: v[0],
            world_from_camera: Isometry3::from_parts(
                Translation3::new(v[1], v[2], v[3]),
                UnitQuaternion::from_quaternion(q),
            ),
        });
    }
    Ok(out)
}

/// Puts a list in time order and drops entries whose timestamp repeats an earlier one;
/// returns what it did, for the report: (notes, entries skipped).
pub fn order_list(name: &str, list: &mut Vec<ListEntry>) -> (Vec<String>, Vec<String>) {
    let mut notes = Vec::new();
    let mut skipped = Vec::new();
    let backwards = list.windows(2).filter(|w| w[1].time < w[0].time).count();
    if backwards > 0 {
        notes.push(format!(
            "{name}: {backwards} entries are earlier than the one before them; imported in time order"
        ));
        list.sort_by(|a, b| a.time.total_cmp(&b.time));
    }
    let before = list.len();
    let mut repeated = Vec::new();
    list.dedup_by(|later, earlier| {
        let same = later.time == earlier.time;
        if same {
            repeated.push(later.file.clone());
        }
        same
    });
    if list.len() < before {
        skipped.push(format!(
            "{name}: {} entries repeat an earlier timestamp and were skipped ({})",
            before - list.len(),
            repeated.join(", ")
        ));
    }
    (notes, skipped)
}

/// One `timestamp ax ay az` line of `accelerometer.txt` (m/s², the Kinect's accelerometer).
#[derive(Clone, Debug, PartialEq)]
pub struct Acceleration {
    pub time: f64,
    pub metres_per_s2: [f64; 3],
}

/// Parses `accelerometer.txt`.
pub fn parse_accelerometer(path: &Path) -> Result<Vec<Acceleration>, SourceError> {
    let mut out = Vec::new();
    for (line, v) in number_rows(path, 4, "timestamp ax ay az")? {
        if !(0.0..crate::fakenect::MAX_WALL_TIME_S).contains(&v[0]) {
            return Err(content(
                path,
                line,
                format!("`{}` is not a timestamp", v[0]),
            ));
        }
        out.push(Acceleration {
            time: v[0],
            metres_per_s2: [v[1], v[2], v[3]],
        });
    }
    out.sort_by(|a, b| a.time.total_cmp(&b.time));
    Ok(out)
}

/// Pairs depth and RGB images as TUM's `associate.py` does: every depth–RGB pair less than
/// [`MAX_PAIR_GAP_S`] apart is a candidate, candidates are taken smallest gap first, and an
/// image already taken is never taken again, so each RGB image goes with at most one depth
/// image. Returns, for each depth entry, the index of its RGB entry. Both lists must be in
/// time order ([`order_list`]).
pub fn associate(depth: &[ListEntry], rgb: &[ListEntry]) -> Vec<Option<usize>> {
    let mut candidates = Vec::new();
    for (d, entry) in depth.iter().enumerate() {
        let first = rgb.partition_point(|r| r.time <= entry.time - MAX_PAIR_GAP_S);
        for (r, colour) in rgb.iter().enumerate().skip(first) {
            if colour.time >= entry.time + MAX_PAIR_GAP_S {
                break;
            }
            let gap = (colour.time - entry.time).abs();
            if gap < MAX_PAIR_GAP_S {
                candidates.push((gap, d, r));
            }
        }
    }
    candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    let mut pairs = vec![None; depth.len()];
    let mut rgb_taken = vec![false; rgb.len()];
    for (_, d, r) in candidates {
        if pairs[d].is_none() && !rgb_taken[r] {
            pairs[d] = Some(r);
            rgb_taken[r] = true;
        }
    }
    pairs
}

/// The camera a TUM sequence was recorded with: the benchmark's three Kinects, or ROS's
/// default intrinsics for data from none of them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TumCamera {
    /// TUM's freiburg1 Kinect.
    #[value(name = "fr1")]
    Freiburg1,
    /// TUM's freiburg2 Kinect.
    #[value(name = "fr2")]
    Freiburg2,
    /// TUM's freiburg3 Kinect (factory-calibrated by the device).
    #[value(name = "fr3")]
    Freiburg3,
    /// ROS's default OpenNI intrinsics (525, 525, 319.5, 239.5).
    #[value(name = "ros")]
    RosDefault,
}

impl TumCamera {
    /// The camera a sequence folder's own name (not its parents') names:
    /// `rgbd_dataset_freiburg2_desk`, or a `fr1`/`freiburg1` word of a shorter name.
    pub fn from_folder_name(dir: &Path) -> Option<TumCamera> {
        let name = dir
            .canonicalize()
            .unwrap_or_else(|_| dir.to_path_buf())
            .file_name()?
            .to_string_lossy()
            .to_lowercase();
        name.split(|c: char| !c.is_ascii_alphanumeric())
            .find_map(|word| match word {
                "freiburg1" | "fr1" => Some(TumCamera::Freiburg1),
                "freiburg2" | "fr2" => Some(TumCamera::Freiburg2),
                "freiburg3" | "fr3" => Some(TumCamera::Freiburg3),
                _ => None,
            })
    }

    pub fn name(self) -> &'static str {
        match self {
            TumCamera::Freiburg1 => "freiburg1",
            TumCamera::Freiburg2 => "freiburg2",
            TumCamera::Freiburg3 => "freiburg3",
            TumCamera::RosDefault => "ROS OpenNI default",
        }
    }

    /// The published intrinsics (TUM's "intrinsic_calibration" page), as a calibration with
    /// one camera: TUM depth is registered to RGB by OpenNI.
    pub fn calibration(self, how: &str) -> KinectCalibration {
        let (fx, fy, cx, cy, d) = match self {
            TumCamera::Freiburg1 => (
                517.3,
                516.5,
                318.6,
                255.3,
                [0.2624, -0.9531, -0.0054, 0.0026, 1.1633],
            ),
            TumCamera::Freiburg2 => (
                520.9,
                521.0,
                325.1,
                249.7,
                [0.2312, -0.7849, -0.0033, -0.0001, 0.9172],
            ),
            TumCamera::Freiburg3 => (535.4, 539.2, 320.1, 247.6, [0.0; 5]),
            TumCamera::RosDefault => (525.0, 525.0, 319.5, 239.5, [0.0; 5]),
        };
        let camera = PinholeCamera {
            width: 640,
            height: 480,
            fx,
            fy,
            cx,
            cy,
            distortion: Distortion::from_opencv(&d),
        };
        let mut c = KinectCalibration::kinect_v1_default();
        c.depth_camera = camera;
        c.rgb_camera = camera;
        c.depth_to_rgb = Isometry3::identity();
        c.origin = match self {
            TumCamera::RosDefault => format!(
                "ROS OpenNI default intrinsics ({how}; not a TUM camera's; depth pre-registered to RGB)"
            ),
            family => format!(
                "TUM RGB-D published {} intrinsics ({how}; depth pre-registered to RGB; same camera)",
                family.name()
            ),
        };
        c
    }
}

/// The calibration of a sequence: the camera asked for, else the one its folder's name
/// names, else ROS's default, saying which and why.
pub fn published_calibration(dir: &Path, camera: Option<TumCamera>) -> KinectCalibration {
    match (camera, TumCamera::from_folder_name(dir)) {
        (Some(c), _) => c.calibration("chosen with --camera"),
        (None, Some(c)) => c.calibration("named by the folder"),
        (None, None) => TumCamera::RosDefault.calibration(
            "the folder's name names no TUM camera; --camera fr1|fr2|fr3|ros chooses one",
        ),
    }
}

/// An image file of a Kinect dataset (at most 1280×1024, 16-bit RGBA uncompressed) is far
/// below this.
const IMAGE_FILE_LIMIT: u64 = 64 << 20;

/// Refuses image sizes no Kinect v1 mode has, before anything is allocated for them.
fn check_image_size(width: u32, height: u32) -> Result<(), String> {
    let (max_w, max_h) = crate::fakenect::MAX_IMAGE;
    if width == 0 || height == 0 || width as usize > max_w || height as usize > max_h {
        return Err(format!(
            "{width}x{height} is not a Kinect v1 image size (at most {max_w}x{max_h})"
        ));
    }
    Ok(())
}

fn decode_png(path: &Path) -> Result<(png::OutputInfo, Vec<u8>), SourceError> {
    let bad = |e: String| SourceError::Dataset(format!("{}: {e}", path.display()));
    let (file, _) =
        crate::input_file::open_regular(path, IMAGE_FILE_LIMIT).map_err(|e| bad(e.to_string()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::IDENTITY);
    // A PNG header can claim any size; Kinect frames are small.
    decoder.set_limits(png::Limits { bytes: 64 << 20 });
    let mut reader = decoder.read_info().map_err(|e| bad(e.to_string()))?;
    let (width, height) = (reader.info().width, reader.info().height);
    check_image_size(width, height).map_err(bad)?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(e.to_string()))?;
    buf.truncate(info.buffer_size());
    Ok((info, buf))
}

/// A 16-bit grey depth PNG as little-endian u16 samples.
pub fn read_depth_png(path: &Path) -> Result<(Resolution, Vec<u8>), SourceError> {
    let (info, data) = decode_png(path)?;
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Sixteen {
        return Err(SourceError::Dataset(format!(
            "{}: a TUM depth image is 16-bit grey, this is {:?} {:?}",
            path.display(),
            info.color_type,
            info.bit_depth
        )));
    }
    // PNG stores 16-bit samples big-endian.
    let payload = data
        .chunks_exact(2)
        .flat_map(|b| u16::from_be_bytes([b[0], b[1]]).to_le_bytes())
        .collect();
    Ok((
        Resolution {
            width: info.width,
            height: info.height,
        },
        payload,
    ))
}

/// An RGB image, PNG or JPEG (datasets derived from TUM often re-encode colour as JPEG),
/// told apart by its content.
pub fn read_rgb_image(path: &Path) -> Result<(Resolution, Vec<u8>), SourceError> {
    let bad = |e: String| SourceError::Dataset(format!("{}: {e}", path.display()));
    let (file, _) =
        crate::input_file::open_regular(path, IMAGE_FILE_LIMIT).map_err(|e| bad(e.to_string()))?;
    let mut magic = [0u8; 3];
    let is_jpeg =
        std::io::Read::read_exact(&mut &file, &mut magic).is_ok() && magic == [0xFF, 0xD8, 0xFF];
    if !is_jpeg {
        return read_rgb_png(path);
    }
    let mut reader = image::ImageReader::with_format(
        std::io::BufReader::new(std::fs::File::open(path).map_err(|e| bad(e.to_string()))?),
        image::ImageFormat::Jpeg,
    );
    let (max_w, max_h) = crate::fakenect::MAX_IMAGE;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(max_w as u32);
    limits.max_image_height = Some(max_h as u32);
    limits.max_alloc = Some(64 << 20);
    reader.limits(limits);
    let decoded = reader.decode().map_err(|e| bad(format!("JPEG: {e}")))?;
    let rgb = decoded.to_rgb8();
    Ok((
        Resolution {
            width: rgb.width(),
            height: rgb.height(),
        },
        rgb.into_raw(),
    ))
}

/// An 8-bit RGB or RGBA PNG as RGB.
pub fn read_rgb_png(path: &Path) -> Result<(Resolution, Vec<u8>), SourceError> {
    let (info, data) = decode_png(path)?;
    let rgb = match (info.color_type, info.bit_depth) {
        (png::ColorType::Rgb, png::BitDepth::Eight) => data,
        (png::ColorType::Rgba, png::BitDepth::Eight) => data
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        (c, b) => {
            return Err(SourceError::Dataset(format!(
                "{}: expected 8-bit RGB, found {c:?} {b:?}",
                path.display()
            )))
        }
    };
    Ok((
        Resolution {
            width: info.width,
            height: info.height,
        },
        rgb,
    ))
}

pub struct TumSource {
    dir: PathBuf,
    name: String,
    source: SourceId,
    calibration: KinectCalibration,
    depth: Vec<ListEntry>,
    rgb: Vec<ListEntry>,
    pairs: Vec<Option<usize>>,
    ground_truth: Vec<GroundTruthPose>,
    next: usize,
    dropped: Vec<String>,
    accelerations: std::vec::IntoIter<Acceleration>,
    /// Motor readings due before the capture being delivered.
    side: Vec<crate::frame::events::SideEvent>,
    notes: Vec<String>,
}

impl TumSource {
    /// Opens a sequence folder with `calibration`, else the published intrinsics of
    /// `camera`, else of the camera the folder's name names.
    pub fn open(
        dir: &Path,
        calibration: Option<KinectCalibration>,
        camera: Option<TumCamera>,
    ) -> Result<TumSource, SourceError> {
        let mut depth = parse_list(&dir.join("depth.txt"))?;
        let mut rgb = parse_list(&dir.join("rgb.txt"))?;
        let (mut notes, mut dropped) = order_list("depth.txt", &mut depth);
        let (rgb_notes, rgb_dropped) = order_list("rgb.txt", &mut rgb);
        notes.extend(rgb_notes);
        dropped.extend(rgb_dropped);
        let accel_path = dir.join("accelerometer.txt");
        let accelerations = if accel_path.is_file() {
            parse_accelerometer(&accel_path)?
        } else {
            Vec::new()
        };
        if !accelerations.is_empty() {
            notes.push(format!(
                "tum: {} accelerometer readings of accelerometer.txt go on the motor channel",
                accelerations.len()
            ));
        }
        if depth.is_empty() {
            return Err(SourceError::Dataset(format!(
                "{}: depth.txt lists no frames",
                dir.display()
            )));
        }
        let gt_path = dir.join("groundtruth.txt");
        let ground_truth = if gt_path.is_file() {
            parse_ground_truth(&gt_path)?
        } else {
            Vec::new()
        };
        let pairs = associate(&depth, &rgb);
        let paired = pairs.iter().flatten().count();
        notes.push(format!(
            "tum: {paired} depth and RGB images paired one to one (as TUM's associate.py, closest first, under {} ms apart)",
            MAX_PAIR_GAP_S * 1e3
        ));
        if paired < depth.len() {
            notes.push(format!(
                "tum: {} of {} depth images have no RGB image of their own under {} ms away and are imported without colour",
                depth.len() - paired,
                depth.len(),
                MAX_PAIR_GAP_S * 1e3
            ));
        }
        if paired < rgb.len() {
            dropped.push(format!(
                "{} of {} RGB images have no depth image of their own under {} ms away and are not used",
                rgb.len() - paired,
                rgb.len(),
                MAX_PAIR_GAP_S * 1e3
            ));
        }
        let name = format!("tum:{}", dir.display());
        Ok(TumSource {
            dir: dir.to_path_buf(),
            source: SourceId::new(&name),
            name,
            calibration: calibration.unwrap_or_else(|| published_calibration(dir, camera)),
            depth,
            rgb,
            pairs,
            ground_truth,
            next: 0,
            dropped,
            accelerations: accelerations.into_iter(),
            side: Vec::new(),
            notes,
        })
    }

    /// Depth frames listed.
    pub fn len(&self) -> usize {
        self.depth.len()
    }

    pub fn is_empty(&self) -> bool {
        self.depth.is_empty()
    }

    pub fn ground_truth(&self) -> &[GroundTruthPose] {
        &self.ground_truth
    }

    fn info(&self, time: f64, sequence: u64) -> FrameInfo {
        let first = self.depth[0].time;
        FrameInfo {
            device_timestamp: 0,
            sequence,
            host_monotonic: Duration::from_secs_f64((time - first).max(0.0)),
            host_wall: SystemTime::UNIX_EPOCH + Duration::from_micros((time * 1e6).round() as u64),
            host_estimate: None,
            source: self.source.clone(),
        }
    }

    /// RGB entry `index` as a frame (each is paired with one depth image, so read once).
    fn rgb_frame(&mut self, index: usize) -> Option<Arc<RawVideoFrame>> {
        let entry = &self.rgb[index];
        match read_rgb_image(&self.dir.join(&entry.file)) {
            Ok((resolution, payload)) => Some(Arc::new(RawVideoFrame {
                mode: VideoMode {
                    resolution,
                    format: VideoFormat::Rgb8,
                    fps: 30,
                },
                payload,
                info: self.info(entry.time, index as u64),
            })),
            Err(e) => {
                self.dropped.push(e.to_string());
                None
            }
        }
    }
}

impl FrameSource for TumSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn calibration(&self) -> &KinectCalibration {
        &self.calibration
    }

    fn next_capture(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        while self.next < self.depth.len() {
            let index = self.next;
            self.next += 1;
            let entry = self.depth[index].clone();
            self.readings_until(Some(entry.time));
            let (resolution, payload) = match read_depth_png(&self.dir.join(&entry.file)) {
                Ok(d) => d,
                Err(e) => {
                    self.dropped.push(e.to_string());
                    continue;
                }
            };
            let video = match self.pairs[index] {
                Some(r) => self.rgb_frame(r),
                None => None,
            };
            let depth = RawDepthFrame {
                mode: DepthMode {
                    resolution,
                    format: DepthFormat::MetricU16 {
                        units_per_metre: TUM_DEPTH_SCALE,
                    },
                    fps: 30,
                },
                payload,
                info: self.info(entry.time, index as u64),
            };
            return Ok(Some(Capture::new(Arc::new(depth), video)));
        }
        self.readings_until(None);
        Ok(None)
    }

    fn dropped(&self) -> &[String] {
        &self.dropped
    }

    fn side_events(&mut self) -> Vec<crate::frame::events::SideEvent> {
        std::mem::take(&mut self.side)
    }

    fn statistics(&self) -> Vec<String> {
        self.notes.clone()
    }
}

impl TumSource {
    /// Queues the accelerometer readings up to `time` (all that are left with `None`) as
    /// motor readings in libfreenect's raw counts.
    fn readings_until(&mut self, time: Option<f64>) {
        while let Some(a) = self.accelerations.as_slice().first() {
            if time.is_some_and(|t| a.time > t) {
                break;
            }
            let a = self.accelerations.next().expect("peeked");
            let counts = a.metres_per_s2.map(|v| {
                (v / STANDARD_GRAVITY * ACCELEROMETER_COUNTS_PER_G)
                    .round()
                    .clamp(-32768.0, 32767.0) as i16
            });
            self.side.push(crate::frame::events::SideEvent::Motor(
                crate::frame::events::MotorReading {
                    host_wall: SystemTime::UNIX_EPOCH
                        + Duration::from_micros((a.time * 1e6).round() as u64),
                    device_timestamp: 0,
                    state: crate::frame::events::TiltState {
                        accelerometer: counts,
                        tilt_angle: 0,
                        tilt_status: 0,
                    },
                },
            ));
        }
    }
}
