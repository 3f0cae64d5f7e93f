//! Replays a libfreenect fakenect folder: each depth file becomes a capture, paired with the
//! most recent RGB frame recorded before it.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use crate::calib::KinectCalibration;
use crate::fakenect::{self, EntryKind, FakenectError, IndexEntry};
use crate::frame::events::TiltState;
use crate::frame::events::{MotorReading, SideEvent};
use crate::frame::{
    Capture, DepthFormat, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, Resolution, SourceId,
    VideoFormat, VideoMode,
};
use crate::source::{FrameSource, SourceError, VideoPairing};

/// A file name's wall time (whole microseconds) as a clock reading; rounding to the
/// microsecond keeps names exact through import and export.
fn wall_clock(seconds: f64) -> SystemTime {
    let micros = (seconds.max(0.0) * 1e6).round() as u64;
    SystemTime::UNIX_EPOCH + Duration::from_micros(micros)
}

pub struct FakenectSource {
    dir: PathBuf,
    name: String,
    source: SourceId,
    entries: std::vec::IntoIter<IndexEntry>,
    calibration: KinectCalibration,
    video: VideoPairing,
    first_wall: Option<f64>,
    depth_count: u64,
    video_count: u64,
    dropped: Vec<String>,
    /// Depth files in the PGM standard's byte order (big-endian), read as such.
    big_endian_depth: u64,
    /// What INDEX.txt's order says about the recording, for the report.
    index_notes: Vec<String>,
    /// The device record of `device.json`, when the folder has one.
    device: Option<crate::channels::schema::DeviceCalibrationMessage>,
    /// The folder's own calibration replaced by the one given, said so.
    warnings: Vec<String>,
}

/// The file whose calibration the folder's frames would be processed with by default, when
/// it has one (`calibration.toml` before `device.json`).
fn own_calibration_file(dir: &Path, has_toml: bool, has_device: bool) -> Option<PathBuf> {
    if has_toml {
        Some(dir.join(fakenect::CALIBRATION_TOML))
    } else if has_device {
        Some(dir.join(fakenect::DEVICE_JSON))
    } else {
        None
    }
}

/// The device's own calibration from the record of its `device.json` at `json`.
fn device_calibration(
    json: &Path,
    record: &crate::channels::schema::DeviceCalibrationMessage,
) -> Result<KinectCalibration, FakenectError> {
    let content = |problem: String| FakenectError::Content {
        path: json.to_path_buf(),
        problem,
    };
    let stored = record
        .device_calibration()
        .map_err(|e| content(e.to_string()))?;
    KinectCalibration::from_device(&stored, &json.display().to_string())
        .map_err(|e| content(e.to_string()))
}

impl FakenectSource {
    /// Opens a fakenect folder. Its frames are processed with `calibration`; without one,
    /// with the folder's own: its `calibration.toml` (what `kinectd export fakenect` writes
    /// when a recording's calibration is not a device's), else the recorded device's
    /// calibration when the folder keeps its `device.json`, else the Kinect v1 default.
    pub fn open(
        dir: &Path,
        calibration: Option<KinectCalibration>,
    ) -> Result<FakenectSource, FakenectError> {
        let listed = fakenect::read_index(dir)?;
        let device = fakenect::read_device_json(dir)?;
        let kept = fakenect::read_calibration_toml(dir)?;
        let mut warnings = Vec::new();
        let calibration = match (calibration, kept, &device) {
            (Some(given), kept, device) => {
                if let Some(own) = own_calibration_file(dir, kept.is_some(), device.is_some()) {
                    warnings.push(format!(
                        "the calibration of {} is replaced by --calib ({})",
                        own.display(),
                        given.origin
                    ));
                }
                given
            }
            (None, Some(kept), _) => kept,
            (None, None, Some(record)) => {
                device_calibration(&dir.join(fakenect::DEVICE_JSON), record)?
            }
            (None, None, None) => KinectCalibration::kinect_v1_default(),
        };
        let (entries, dropped, index_notes) = check_order(listed);
        if entries.is_empty() && dropped.is_empty() {
            let data_files = std::fs::read_dir(dir)
                .map(|d| {
                    d.filter_map(Result::ok)
                        .filter(|e| {
                            fakenect::parse_file_name(&e.file_name().to_string_lossy()).is_some()
                        })
                        .count()
                })
                .unwrap_or(0);
            return Err(FakenectError::Content {
                path: dir.join("INDEX.txt"),
                problem: format!(
                    "lists no frames, yet the folder holds {data_files} recorded files: the recording \
                     was probably cut off before its index was written"
                ),
            });
        }
        let name = format!("fakenect:{}", dir.display());
        Ok(FakenectSource {
            dir: dir.to_path_buf(),
            source: SourceId::new(&name),
            name,
            entries: entries.into_iter(),
            calibration,
            video: VideoPairing::default(),
            first_wall: None,
            depth_count: 0,
            video_count: 0,
            dropped,
            big_endian_depth: 0,
            index_notes,
            device,
            warnings,
        })
    }

    fn info(&mut self, entry: &IndexEntry, sequence: u64) -> FrameInfo {
        let first = *self.first_wall.get_or_insert(entry.wall_time);
        FrameInfo {
            device_timestamp: entry.timestamp,
            sequence,
            host_monotonic: Duration::from_secs_f64((entry.wall_time - first).max(0.0)),
            host_wall: wall_clock(entry.wall_time),
            host_estimate: None,
            source: self.source.clone(),
        }
    }
}

impl FrameSource for FakenectSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn calibration(&self) -> &KinectCalibration {
        &self.calibration
    }

    fn next_capture(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        while let Some(entry) = self.entries.next() {
            let path = self.dir.join(&entry.file_name);
            match entry.kind {
                EntryKind::Accelerometer => {
                    match crate::input_file::read_bounded(&path, TiltState::DUMP_BYTES as u64)
                        .map_err(|e| e.to_string())
                        .and_then(|b| {
                            TiltState::from_bytes(&b).ok_or_else(|| {
                                format!("{} bytes, not {}", b.len(), TiltState::DUMP_BYTES)
                            })
                        }) {
                        Ok(state) => self.video.push_side_event(SideEvent::Motor(MotorReading {
                            host_wall: wall_clock(entry.wall_time),
                            device_timestamp: entry.timestamp,
                            state,
                        })),
                        Err(e) => self.dropped.push(format!("{}: {e}", path.display())),
                    }
                }
                EntryKind::Rgb => match fakenect::read_rgb(&path) {
                    Ok((w, h, rgb)) => {
                        let info = self.info(&entry, self.video_count);
                        self.video_count += 1;
                        self.video.replace(Arc::new(RawVideoFrame {
                            mode: VideoMode {
                                resolution: Resolution {
                                    width: w as u32,
                                    height: h as u32,
                                },
                                format: VideoFormat::Rgb8,
                                fps: 30,
                            },
                            payload: rgb,
                            info,
                        }));
                    }
                    Err(e) => self.dropped.push(e.to_string()),
                },
                EntryKind::Depth => match fakenect::read_depth_file(&path) {
                    Ok(file) => {
                        self.big_endian_depth += u64::from(file.big_endian);
                        let (w, h, raw) = (file.width, file.height, file.raw);
                        let info = self.info(&entry, self.depth_count);
                        self.depth_count += 1;
                        let depth = RawDepthFrame {
                            mode: DepthMode {
                                resolution: Resolution {
                                    width: w as u32,
                                    height: h as u32,
                                },
                                format: DepthFormat::Unpacked11,
                                fps: 30,
                            },
                            payload: raw.iter().flat_map(|v| v.to_le_bytes()).collect(),
                            info,
                        };
                        return Ok(Some(Capture::new(Arc::new(depth), self.video.take())));
                    }
                    Err(e) => self.dropped.push(e.to_string()),
                },
            }
        }
        self.video.flush();
        Ok(None)
    }

    fn dropped(&self) -> &[String] {
        &self.dropped
    }

    fn side_events(&mut self) -> Vec<SideEvent> {
        self.video.take_side_events()
    }

    fn device_record(&self) -> Option<crate::channels::schema::DeviceCalibrationMessage> {
        self.device.clone()
    }

    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    fn statistics(&self) -> Vec<String> {
        let mut lines = self.index_notes.clone();
        if self.device.is_some() {
            lines.push(format!(
                "fakenect: the device record of {} is kept (registration block, zero plane, const shift)",
                self.dir.join("device.json").display()
            ));
        }
        if self.big_endian_depth > 0 {
            lines.push(format!(
                "fakenect: {} depth files were big-endian (standard PGM, not fakenect's order) and were read as such",
                self.big_endian_depth
            ));
        }
        lines
    }
}

/// Entries a recording lists twice are dropped (the second one, said so); entries whose
/// times go backwards are kept in the index's order (fakenect plays them so) and counted.
fn check_order(listed: Vec<IndexEntry>) -> (Vec<IndexEntry>, Vec<String>, Vec<String>) {
    let mut seen = std::collections::HashSet::new();
    let mut last_wall = std::collections::HashMap::new();
    let (mut entries, mut dropped) = (Vec::new(), Vec::new());
    let mut backwards = 0u64;
    for entry in listed {
        if !seen.insert((entry.kind as u8, entry.wall_time.to_bits(), entry.timestamp)) {
            dropped.push(format!(
                "INDEX.txt lists {} a second time (same kind and times); the repeat is skipped",
                entry.file_name
            ));
            continue;
        }
        if let Some(&previous) = last_wall.get(&(entry.kind as u8)) {
            if entry.wall_time < previous {
                backwards += 1;
            }
        }
        last_wall.insert(entry.kind as u8, entry.wall_time);
        entries.push(entry);
    }
    let mut notes = Vec::new();
    if backwards > 0 {
        notes.push(format!(
            "fakenect: {backwards} INDEX.txt entries are earlier than the one of their kind before them; played in the index's order, as fakenect does"
        ));
    }
    (entries, dropped, notes)
}
