//! Replays an MCAP recording through the pipeline as a live device would deliver it: the raw
//! depth and video channels become captures again, paired as they were recorded, paced at the
//! recorded rate (or a multiple of it, or as fast as possible), optionally looped and cut to a
//! time window. Recordings that hold only metric depth images (imported datasets) replay too.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use prost::Message;

use crate::calib::KinectCalibration;
use crate::channels::codec;
use crate::channels::schema::{self, AppliedCalibrationMessage, DeviceCalibrationMessage};
use crate::frame::{Capture, FrameInfo, SourceId};
use crate::record::reader::{Item, ReadError, RecordingReader};
use crate::source::{FrameSource, SourceError, VideoPairing};

/// How fast a replay runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReplayRate {
    /// A multiple of the recorded rate (1.0 = as recorded).
    Factor(f64),
    /// As fast as the pipeline takes frames.
    Max,
}

#[derive(Clone, Debug)]
pub struct ReplayOptions {
    pub rate: ReplayRate,
    /// Start over at the end.
    pub looped: bool,
    /// Skip what was recorded before this offset from the recording's first message.
    pub start: Option<Duration>,
    /// Stop at this offset from the recording's first message.
    pub end: Option<Duration>,
    /// Calibration to use instead of the recorded one.
    pub calibration: Option<KinectCalibration>,
}

impl Default for ReplayOptions {
    fn default() -> ReplayOptions {
        ReplayOptions {
            rate: ReplayRate::Max,
            looped: false,
            start: None,
            end: None,
            calibration: None,
        }
    }
}

/// Which channel carries depth in this recording.
#[derive(Clone, Copy, Debug, PartialEq)]
enum DepthChannel {
    Raw,
    MetricImage,
}

pub struct ReplaySource {
    path: PathBuf,
    name: String,
    source: SourceId,
    options: ReplayOptions,
    reader: RecordingReader,
    calibration: KinectCalibration,
    device: Option<DeviceCalibrationMessage>,
    metadata: std::collections::BTreeMap<String, String>,
    depth_channel: DepthChannel,
    first_log_time: u64,
    video: VideoPairing,
    /// Wall instant and log time the pacing is anchored to.
    pace_anchor: Option<(Instant, u64)>,
    image_sequence: u64,
    passes: u64,
    dropped: Vec<String>,
    /// The first pass's drops, so a loop does not list them once per pass.
    first_pass_drops: std::collections::HashSet<String>,
    /// Drops of later passes that repeated one of the first pass.
    repeated_drops: u64,
    captures: u64,
    stop: crate::stop::StopSignal,
    /// Added to every time of a loop's later passes, so a recording of a looped replay
    /// stays in time order: each pass starts one frame period after the last one ended.
    time_shift: Duration,
    /// The latest log time of this pass.
    last_log_time: u64,
    /// Whether the recording has a ground-truth channel (passed on as side events, so a
    /// re-recording declares and keeps it).
    has_ground_truth: bool,
    /// The recorded calibration replaced by the one given, said so.
    warnings: Vec<String>,
}

/// What the first pass over a recording learns before any frame is delivered.
struct Preamble {
    calibration: Option<Result<KinectCalibration, crate::calib::files::CalibError>>,
    /// The applied calibration registered with the device's tables (recorded beside it).
    calibration_uses_tables: bool,
    device: Option<DeviceCalibrationMessage>,
    metadata: std::collections::BTreeMap<String, String>,
    first_log_time: Option<u64>,
    depth_channel: Option<DepthChannel>,
    has_ground_truth: bool,
}

fn scan_preamble(path: &Path) -> Result<Preamble, ReadError> {
    // Channels and the header messages come first in a kinectd recording; other writers may
    // put them anywhere, so the scan stops at the first raw frame it sees or at the end.
    let mut reader = RecordingReader::open(path)?;
    let mut p = Preamble {
        calibration: None,
        calibration_uses_tables: false,
        device: None,
        metadata: Default::default(),
        first_log_time: None,
        depth_channel: None,
        has_ground_truth: false,
    };
    let mut has_image = false;
    loop {
        let item = match reader.next_item() {
            Ok(Some(item)) => item,
            Ok(None) => break,
            // A cut-off file replays up to the cut; the replay reports it when it gets there.
            Err(e) if e.is_truncation() => break,
            Err(e) => {
                if p.first_log_time.is_some() {
                    break;
                }
                return Err(e);
            }
        };
        match item {
            Item::Channel(c) if c.topic == schema::TOPIC_DEPTH_RAW => {}
            Item::Channel(c) if c.topic == schema::TOPIC_DEPTH_IMAGE => has_image = true,
            Item::Channel(c) if c.topic == schema::TOPIC_GROUND_TRUTH_DEPTH => {
                p.has_ground_truth = true
            }
            Item::Metadata(m) if m.name == schema::METADATA_NAME => p.metadata = m.metadata,
            Item::Message(m) => {
                p.first_log_time = Some(p.first_log_time.map_or(m.log_time, |t| t.min(m.log_time)));
                match m.channel.topic.as_str() {
                    schema::TOPIC_APPLIED_CALIBRATION if p.calibration.is_none() => {
                        p.calibration = Some(
                            AppliedCalibrationMessage::decode(m.data.as_slice())
                                .map_err(|e| crate::calib::files::CalibError::Toml {
                                    path: path.join(schema::TOPIC_APPLIED_CALIBRATION),
                                    message: format!("undecodable message: {e}"),
                                })
                                .and_then(|c| {
                                    p.calibration_uses_tables =
                                        crate::calib::files::toml_uses_device_tables(&c.toml);
                                    crate::calib::files::parse_toml(
                                        &path.join(schema::TOPIC_APPLIED_CALIBRATION),
                                        &c.toml,
                                    )
                                }),
                        );
                    }
                    schema::TOPIC_DEVICE_CALIBRATION => {
                        p.device = DeviceCalibrationMessage::decode(m.data.as_slice()).ok();
                    }
                    schema::TOPIC_DEPTH_RAW => {
                        p.depth_channel = Some(DepthChannel::Raw);
                        break;
                    }
                    schema::TOPIC_DEPTH_IMAGE => has_image = true,
                    _ => {}
                }
            }
            _ => {}
        }
    }
    if p.depth_channel.is_none() && has_image {
        p.depth_channel = Some(DepthChannel::MetricImage);
    }
    Ok(p)
}

/// A loop's next pass starts this long after the previous one's last message (a frame
/// period at 30 fps).
const LOOP_GAP_NS: u64 = 33_333_333;

/// Whether a `/tf` message is one of those every recording starts with (link → depth, depth →
/// RGB from the calibration, base → link from the camera pose), whatever the camera's name,
/// which a re-recording writes anew. Recordings made before the frames had ROS names placed
/// `kinect_depth_optical_frame` straight under base_link; that counts too.
fn is_header_transform(data: &[u8]) -> bool {
    match foxglove::messages::FrameTransform::decode(data) {
        Ok(t) => {
            schema::CameraFrames::is_header_pair(&t.parent_frame_id, &t.child_frame_id)
                || (t.parent_frame_id == schema::FRAME_BASE
                    && t.child_frame_id == "kinect_depth_optical_frame")
        }
        Err(_) => false,
    }
}

/// The calibration a recording carries, as a replay applies it, and the device record
/// beside it.
pub struct RecordedCalibration {
    /// `None` when the recording carries none (a replay then applies the Kinect v1 default).
    pub calibration: Option<KinectCalibration>,
    pub device: Option<DeviceCalibrationMessage>,
}

/// Reads the calibration `path` was recorded with, as [`ReplaySource::open`] would apply it
/// without `--calib`, from the messages at its start.
pub fn recorded_calibration(path: &Path) -> Result<RecordedCalibration, SourceError> {
    let mut preamble = scan_preamble(path)?;
    let calibration = own_calibration(
        path,
        preamble.calibration.take(),
        preamble.calibration_uses_tables,
        preamble.device.as_ref(),
    )?;
    Ok(RecordedCalibration {
        calibration,
        device: preamble.device,
    })
}

/// The calibration a recording's frames are processed with when none is given: the applied
/// calibration it carries (registered with the device's tables when it says so, which needs
/// the device record), else the device record's own, else `None`.
fn own_calibration(
    path: &Path,
    applied: Option<Result<KinectCalibration, crate::calib::files::CalibError>>,
    uses_tables: bool,
    device: Option<&DeviceCalibrationMessage>,
) -> Result<Option<KinectCalibration>, SourceError> {
    let from_device = |record: &DeviceCalibrationMessage| {
        let stored = record.device_calibration().map_err(|e| {
            SourceError::Replay(format!(
                "{}: the device calibration recorded in the file is unusable ({e})",
                path.display()
            ))
        })?;
        KinectCalibration::from_device(
            &stored,
            &format!("{} ({})", path.display(), schema::TOPIC_DEVICE_CALIBRATION),
        )
        .map_err(|e| {
            SourceError::Replay(format!(
                "{}: the device calibration recorded in the file is unusable ({e}); pass --calib to replay it with another",
                path.display()
            ))
        })
    };
    match (applied, device) {
        (Some(Ok(_)), Some(record)) if uses_tables => from_device(record).map(Some),
        (Some(Ok(_)), None) if uses_tables => Err(SourceError::Replay(format!(
            "{}: the calibration registered with the device's tables, but the file has no {} message; pass --calib to replay it with another",
            path.display(),
            schema::TOPIC_DEVICE_CALIBRATION
        ))),
        (Some(Ok(c)), _) => Ok(Some(c)),
        (Some(Err(e)), _) => Err(SourceError::Replay(format!(
            "the calibration recorded in the file is unusable ({e}); pass --calib to replay it with another"
        ))),
        (None, Some(record)) => from_device(record).map(Some),
        (None, None) => Ok(None),
    }
}

impl ReplaySource {
    pub fn open(path: &Path, options: ReplayOptions) -> Result<ReplaySource, SourceError> {
        let preamble = scan_preamble(path)?;
        let Some(depth_channel) = preamble.depth_channel else {
            return Err(SourceError::Replay(format!(
                "{}: holds no depth frames (neither {} nor {} messages; a recording made with --depth-mode off holds video alone: kinectd export png writes it)",
                path.display(),
                schema::TOPIC_DEPTH_RAW,
                schema::TOPIC_DEPTH_IMAGE
            )));
        };
        let mut preamble = preamble;
        let own = own_calibration(
            path,
            preamble.calibration.take(),
            preamble.calibration_uses_tables,
            preamble.device.as_ref(),
        );
        let mut warnings = Vec::new();
        let calibration = match (&options.calibration, own) {
            (Some(given), own) => {
                if !matches!(own, Ok(None)) {
                    warnings.push(format!(
                        "the calibration {} was recorded with{} is replaced by --calib ({})",
                        path.display(),
                        own.map(|c| c.map(|c| format!(" ({})", c.origin)).unwrap_or_default())
                            .unwrap_or_default(),
                        given.origin
                    ));
                }
                given.clone()
            }
            (None, own) => own?.unwrap_or_else(|| {
                let mut c = KinectCalibration::kinect_v1_default();
                c.origin = format!(
                    "Kinect v1 default ({} carries no applied calibration)",
                    path.display()
                );
                c
            }),
        };
        let name = format!("replay:{}", path.display());
        Ok(ReplaySource {
            path: path.to_path_buf(),
            source: SourceId::new(&name),
            name,
            reader: RecordingReader::open(path)?,
            calibration,
            device: preamble.device,
            metadata: preamble.metadata,
            depth_channel,
            first_log_time: preamble.first_log_time.unwrap_or(0),
            video: VideoPairing::default(),
            pace_anchor: None,
            image_sequence: 0,
            passes: 0,
            dropped: Vec::new(),
            first_pass_drops: Default::default(),
            repeated_drops: 0,
            captures: 0,
            stop: crate::stop::StopSignal::new(),
            time_shift: Duration::ZERO,
            last_log_time: 0,
            has_ground_truth: preamble.has_ground_truth,
            options,
            warnings,
        })
    }

    /// The device calibration recorded with the frames, if the recording has one.
    pub fn device_calibration(&self) -> Option<&DeviceCalibrationMessage> {
        self.device.as_ref()
    }

    /// The recording's `kinectd` metadata record.
    pub fn metadata(&self) -> &std::collections::BTreeMap<String, String> {
        &self.metadata
    }

    fn window(&self, log_time: u64) -> (bool, bool) {
        let offset = Duration::from_nanos(log_time.saturating_sub(self.first_log_time));
        let before = self.options.start.is_some_and(|s| offset < s);
        let after = self.options.end.is_some_and(|e| offset > e);
        (before, after)
    }

    /// Timing of a frame rebuilt from an image message (images carry no device clock).
    fn image_info(&self, log_time: u64) -> FrameInfo {
        let mut info = FrameInfo {
            device_timestamp: 0,
            sequence: self.image_sequence,
            host_monotonic: Duration::from_nanos(log_time.saturating_sub(self.first_log_time)),
            host_wall: std::time::SystemTime::UNIX_EPOCH + Duration::from_nanos(log_time),
            host_estimate: None,
            source: self.source.clone(),
        };
        self.shift(&mut info);
        info
    }

    /// Moves a frame of a later loop pass after the pass before.
    fn shift(&self, info: &mut FrameInfo) {
        info.host_wall += self.time_shift;
        info.host_monotonic += self.time_shift;
    }

    /// A log time of this pass on the replay's own time line.
    fn shifted_nanos(&self, log_time: u64) -> u64 {
        log_time.saturating_add(self.time_shift.as_nanos() as u64)
    }

    /// Waits until the frame at `log_time` (on the replay's own time line, later passes of a
    /// loop shifted) is due; `false` when a stop request ended the wait.
    fn pace(&mut self, log_time: u64) -> bool {
        let ReplayRate::Factor(factor) = self.options.rate else {
            return !self.stop.is_raised();
        };
        let (anchor, anchor_time) = *self.pace_anchor.get_or_insert((Instant::now(), log_time));
        let recorded = log_time.saturating_sub(anchor_time) as f64 * 1e-9 / factor.max(1e-6);
        let due = anchor + Duration::from_secs_f64(recorded.min(1e6));
        self.stop
            .sleep(due.saturating_duration_since(Instant::now()))
    }

    fn restart(&mut self) -> Result<(), SourceError> {
        self.time_shift += Duration::from_nanos(
            self.last_log_time.saturating_sub(self.first_log_time) + LOOP_GAP_NS,
        );
        self.reader = RecordingReader::open(&self.path)?;
        self.video.reset();
        // The pace runs on: the next pass's first frame is due a frame period after this
        // pass's last, as its shifted time says.
        self.passes += 1;
        self.video
            .push_side_event(crate::frame::events::SideEvent::LoopRestart {
                nanos: self.shifted_nanos(self.first_log_time),
                pass: self.passes + 1,
            });
        Ok(())
    }

    /// Records a drop; a loop's later passes over the same file repeat the first pass's drops,
    /// which are then counted, not listed again.
    fn note_drop(&mut self, text: String) {
        if self.passes == 0 {
            self.first_pass_drops.insert(text.clone());
            self.dropped.push(text);
        } else if self.first_pass_drops.contains(&text) {
            self.repeated_drops += 1;
        } else {
            self.dropped.push(text);
        }
    }

    /// Drops what the reader skipped since the last look (damaged chunks and the like).
    fn note_skipped(&mut self) {
        for skipped in self.reader.take_skipped() {
            self.note_drop(skipped.to_string());
        }
    }

    /// A stop ended the wait for a capture's time: the capture is not delivered, and nor is
    /// its ground truth, which a recording holds just before it (a recording of the replay
    /// would otherwise hold one more true depth image than captures).
    fn stopped_before_capture(&mut self) -> Option<Arc<Capture>> {
        self.video.discard_ground_truth();
        None
    }

    fn next_from_file(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        loop {
            let read = self.reader.next_item();
            self.note_skipped();
            let item = match read {
                Ok(Some(item)) => item,
                Ok(None) => {
                    self.video.flush();
                    return Ok(None);
                }
                Err(e) => {
                    // Everything before a cut or damage has been delivered; say what stopped it.
                    self.video.flush();
                    self.note_drop(format!("replay stopped early: {e}"));
                    return Ok(None);
                }
            };
            let Item::Message(m) = item else { continue };
            self.last_log_time = self.last_log_time.max(m.log_time);
            let (before, after) = self.window(m.log_time);
            if after {
                self.video.flush();
                return Ok(None);
            }
            match (m.channel.topic.as_str(), self.depth_channel) {
                (schema::TOPIC_VIDEO_RAW, _) => match codec::video_from_message(&m.data) {
                    Ok(mut v) => {
                        if before {
                            continue;
                        }
                        self.shift(&mut v.info);
                        self.video.replace(Arc::new(v));
                    }
                    Err(e) => self.note_drop(format!(
                        "{}: video message {} at {} ns: {e}",
                        self.path.display(),
                        m.sequence,
                        m.log_time
                    )),
                },
                (schema::TOPIC_DEPTH_RAW, DepthChannel::Raw) => {
                    let (mut depth, pairing) = match codec::depth_from_message(&m.data) {
                        Ok(d) => d,
                        Err(e) => {
                            self.note_drop(format!(
                                "{}: depth message {} at {} ns: {e}",
                                self.path.display(),
                                m.sequence,
                                m.log_time
                            ));
                            continue;
                        }
                    };
                    if before {
                        continue;
                    }
                    self.shift(&mut depth.info);
                    let video = match pairing {
                        Some(seq) => {
                            let video = self.video.take_sequence(seq);
                            if video.is_none() {
                                self.note_drop(format!(
                                    "depth frame {} was paired with video frame {seq}, which the recording does not hold; replayed without colour",
                                    depth.info.sequence
                                ));
                            }
                            video
                        }
                        None => None,
                    };
                    if !self.pace(self.shifted_nanos(m.log_time)) {
                        return Ok(self.stopped_before_capture());
                    }
                    return Ok(Some(Capture::new(Arc::new(depth), video)));
                }
                (schema::TOPIC_MOTOR, _) if !before => {
                    let reading = serde_json::from_slice::<serde_json::Value>(&m.data)
                        .ok()
                        .and_then(|v| schema::motor_from_json(&v));
                    match reading {
                        Some((device_timestamp, state)) => {
                            self.video
                                .push_side_event(crate::frame::events::SideEvent::Motor(
                                    crate::frame::events::MotorReading {
                                        host_wall: std::time::SystemTime::UNIX_EPOCH
                                            + Duration::from_nanos(self.shifted_nanos(m.log_time)),
                                        device_timestamp,
                                        state,
                                    },
                                ))
                        }
                        None => self
                            .note_drop(format!("motor message at {} ns is malformed", m.log_time)),
                    }
                }
                (schema::TOPIC_GROUND_TRUTH_DEPTH, _) | (schema::TOPIC_TF, _) if !before => {
                    if m.channel.topic == schema::TOPIC_TF && is_header_transform(&m.data) {
                        // The recorder writes these from the calibration it applies.
                        continue;
                    }
                    let topic = if m.channel.topic == schema::TOPIC_TF {
                        schema::TOPIC_TF
                    } else {
                        schema::TOPIC_GROUND_TRUTH_DEPTH
                    };
                    let nanos = self.shifted_nanos(m.log_time);
                    self.video
                        .push_side_event(crate::frame::events::SideEvent::Message(
                            crate::frame::events::PassedMessage {
                                topic,
                                nanos,
                                data: m.data,
                            },
                        ));
                }
                (schema::TOPIC_RGB_IMAGE, DepthChannel::MetricImage) => {
                    let info = self.image_info(m.log_time);
                    let frame = foxglove::messages::RawImage::decode(m.data.as_slice())
                        .map_err(|e| e.to_string())
                        .and_then(|image| {
                            codec::video_from_image(&image, info).map_err(|e| e.to_string())
                        });
                    match frame {
                        Ok(v) => self.video.replace(Arc::new(v)),
                        Err(e) => self.note_drop(format!("RGB image at {} ns: {e}", m.log_time)),
                    }
                }
                (schema::TOPIC_DEPTH_IMAGE, DepthChannel::MetricImage) => {
                    let image = match foxglove::messages::RawImage::decode(m.data.as_slice()) {
                        Ok(i) => i,
                        Err(e) => {
                            self.note_drop(format!("depth image at {} ns: {e}", m.log_time));
                            continue;
                        }
                    };
                    if before {
                        continue;
                    }
                    let info = self.image_info(m.log_time);
                    self.image_sequence += 1;
                    match codec::depth_from_image(&image, info) {
                        Ok(depth) => {
                            if !self.pace(self.shifted_nanos(m.log_time)) {
                                return Ok(self.stopped_before_capture());
                            }
                            return Ok(Some(Capture::new(Arc::new(depth), self.video.take())));
                        }
                        Err(e) => self.note_drop(format!("depth image at {} ns: {e}", m.log_time)),
                    }
                }
                _ => {}
            }
        }
    }
}

impl FrameSource for ReplaySource {
    fn camera_frames(&self) -> Option<schema::CameraFrames> {
        let name = self.metadata.get(schema::METADATA_CAMERA_NAME)?;
        schema::CameraFrames::named(name).ok()
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn calibration(&self) -> &KinectCalibration {
        &self.calibration
    }

    fn next_capture(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        loop {
            if let Some(capture) = self.next_from_file()? {
                self.captures += 1;
                return Ok(Some(capture));
            }
            if self.captures == 0 && !self.stop.is_raised() {
                if let Some(start) = self.options.start {
                    let span = Duration::from_nanos(
                        self.last_log_time.saturating_sub(self.first_log_time),
                    );
                    if start > span {
                        return Err(SourceError::Replay(format!(
                            "{}: --start {:.3} s is past the recording's end ({:.3} s after its first message)",
                            self.path.display(),
                            start.as_secs_f64(),
                            span.as_secs_f64()
                        )));
                    }
                }
            }
            // A loop over a recording without a single frame in the window would spin forever.
            if !self.options.looped || self.captures == 0 || self.stop.is_raised() {
                return Ok(None);
            }
            self.restart()?;
        }
    }

    fn dropped(&self) -> &[String] {
        &self.dropped
    }

    fn stop_on(&mut self, stop: crate::stop::StopSignal) {
        self.stop = stop;
    }

    fn has_ground_truth(&self) -> bool {
        self.has_ground_truth
    }

    fn side_events(&mut self) -> Vec<crate::frame::events::SideEvent> {
        self.video.take_side_events()
    }

    fn device_record(&self) -> Option<DeviceCalibrationMessage> {
        self.device.clone()
    }

    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    fn statistics(&self) -> Vec<String> {
        let mut lines = vec![format!(
            "replay: {} captures, {} over {}",
            self.captures,
            match self.passes + 1 {
                1 => "1 pass".to_string(),
                n => format!("{n} passes"),
            },
            self.path.display()
        )];
        if self.repeated_drops > 0 {
            lines.push(format!(
                "replay: the first pass's drops came again on later passes ({} times, not listed again)",
                self.repeated_drops
            ));
        }
        lines
    }
}
