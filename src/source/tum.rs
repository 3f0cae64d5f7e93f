//! Reads a TUM RGB-D benchmark sequence folder (Sturm et al., IROS 2012): `rgb.txt` and
//! `depth.txt` list `timestamp filename` lines; depth PNGs are 16-bit, 5000 units per metre,
//! 0 = no data, already registered to the RGB camera; `groundtruth.txt` holds
//! `timestamp tx ty tz qx qy qz qw` poses of the RGB camera's optical centre in the world.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::calib::camera::{Distortion, PinholeCamera};
use crate::calib::KinectCalibration;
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

fn read_text(path: &Path) -> Result<String, SourceError> {
    fs::read_to_string(path).map_err(|e| SourceError::Dataset(format!("{}: {e}", path.display())))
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
            .filter(|t: &f64| t.is_finite() && *t >= 0.0)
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

/// Parses `groundtruth.txt`.
pub fn parse_ground_truth(path: &Path) -> Result<Vec<GroundTruthPose>, SourceError> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in data_lines(&text) {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|w| w.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| content(path, i + 1, "expected 8 numbers"))?;
        if v.len() != 8 || v.iter().any(|x| !x.is_finite()) {
            return Err(content(path, i + 1, "expected `t tx ty tz qx qy qz qw`"));
        }
        let q = Quaternion::new(v[7], v[4], v[5], v[6]);
        if q.norm() < 1e-6 {
            return Err(content(path, i + 1, "the quaternion is zero"));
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

/// For each depth entry, the RGB entry nearest in time within `MAX_PAIR_GAP_S`.
pub fn associate(depth: &[ListEntry], rgb: &[ListEntry]) -> Vec<Option<usize>> {
    depth
        .iter()
        .map(|d| {
            rgb.iter()
                .enumerate()
                .map(|(i, r)| (i, (r.time - d.time).abs()))
                .filter(|(_, gap)| *gap <= MAX_PAIR_GAP_S)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i)
        })
        .collect()
}

/// The published calibration of a sequence family, chosen by the folder name.
pub fn published_calibration(dir: &Path) -> KinectCalibration {
    let name = dir
        .canonicalize()
        .unwrap_or_else(|_| dir.to_path_buf())
        .display()
        .to_string()
        .to_lowercase();
    let (family, fx, fy, cx, cy, d) = if name.contains("freiburg1") || name.contains("fr1") {
        (
            "freiburg1",
            517.3,
            516.5,
            318.6,
            255.3,
            [0.2624, -0.9531, -0.0054, 0.0026, 1.1633],
        )
    } else if name.contains("freiburg2") || name.contains("fr2") {
        (
            "freiburg2",
            520.9,
            521.0,
            325.1,
            249.7,
            [0.2312, -0.7849, -0.0033, -0.0001, 0.9172],
        )
    } else if name.contains("freiburg3") || name.contains("fr3") {
        ("freiburg3", 535.4, 539.2, 320.1, 247.6, [0.0; 5])
    } else {
        ("ROS OpenNI default", 525.0, 525.0, 319.5, 239.5, [0.0; 5])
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
    // TUM depth is registered to RGB by OpenNI: one camera, no offset between the grids.
    c.depth_to_rgb = Isometry3::identity();
    c.origin = format!(
        "TUM RGB-D published {family} intrinsics (depth pre-registered to RGB; same camera)"
    );
    c
}

fn decode_png(path: &Path) -> Result<(png::OutputInfo, Vec<u8>), SourceError> {
    let bad = |e: String| SourceError::Dataset(format!("{}: {e}", path.display()));
    let file = fs::File::open(path).map_err(|e| bad(e.to_string()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::IDENTITY);
    // A PNG header can claim any size; Kinect frames are small.
    decoder.set_limits(png::Limits { bytes: 64 << 20 });
    let mut reader = decoder.read_info().map_err(|e| bad(e.to_string()))?;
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
    last_rgb: Option<(usize, Arc<RawVideoFrame>)>,
    dropped: Vec<String>,
}

impl TumSource {
    pub fn open(
        dir: &Path,
        calibration: Option<KinectCalibration>,
    ) -> Result<TumSource, SourceError> {
        let depth = parse_list(&dir.join("depth.txt"))?;
        let rgb = parse_list(&dir.join("rgb.txt"))?;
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
        let mut dropped = Vec::new();
        let paired: std::collections::BTreeSet<usize> = pairs.iter().flatten().copied().collect();
        if paired.len() < rgb.len() {
            dropped.push(format!(
                "{} of {} RGB images have no depth image within {} ms and are not used",
                rgb.len() - paired.len(),
                rgb.len(),
                MAX_PAIR_GAP_S * 1e3
            ));
        }
        let name = format!("tum:{}", dir.display());
        Ok(TumSource {
            dir: dir.to_path_buf(),
            source: SourceId::new(&name),
            name,
            calibration: calibration.unwrap_or_else(|| published_calibration(dir)),
            depth,
            rgb,
            pairs,
            ground_truth,
            next: 0,
            last_rgb: None,
            dropped,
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

    fn rgb_frame(&mut self, index: usize) -> Option<Arc<RawVideoFrame>> {
        if let Some((i, frame)) = &self.last_rgb {
            if *i == index {
                return Some(Arc::clone(frame));
            }
        }
        let entry = &self.rgb[index];
        match read_rgb_png(&self.dir.join(&entry.file)) {
            Ok((resolution, payload)) => {
                let frame = Arc::new(RawVideoFrame {
                    mode: VideoMode {
                        resolution,
                        format: VideoFormat::Rgb8,
                        fps: 30,
                    },
                    payload,
                    info: self.info(entry.time, index as u64),
                });
                self.last_rgb = Some((index, Arc::clone(&frame)));
                Some(frame)
            }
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
        Ok(None)
    }

    fn dropped(&self) -> &[String] {
        &self.dropped
    }
}
