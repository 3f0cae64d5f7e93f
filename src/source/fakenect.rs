//! Replays a libfreenect fakenect folder: each depth file becomes a capture, paired with the
//! most recent RGB frame recorded before it.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use crate::calib::KinectCalibration;
use crate::fakenect::{self, EntryKind, FakenectError, IndexEntry, TiltState};
use crate::frame::{
    Capture, DepthFormat, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, Resolution, SourceId,
    VideoFormat, VideoMode,
};
use crate::source::{FrameSource, MotorReading, SideEvent, SourceError, VideoPairing};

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
}

impl FakenectSource {
    pub fn open(
        dir: &Path,
        calibration: KinectCalibration,
    ) -> Result<FakenectSource, FakenectError> {
        let entries = fakenect::read_index(dir)?;
        if entries.is_empty() {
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
            dropped: Vec::new(),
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
                EntryKind::Accelerometer => match std::fs::read(&path)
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
                },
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
                EntryKind::Depth => match fakenect::read_depth(&path) {
                    Ok((w, h, raw)) => {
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
}
