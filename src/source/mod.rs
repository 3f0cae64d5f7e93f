//! Frame sources: everything that delivers raw captures to the pipeline. Each backend yields
//! [`Capture`]s (a raw depth frame, optionally the video frame paired with it) in order.

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
pub mod device;
pub mod fakenect;
pub mod nyu;
pub mod replay;
pub mod sim;
pub mod tum;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;

use thiserror::Error;

use crate::calib::KinectCalibration;
use crate::frame::events::{FramesDropped, SideEvent};
use crate::frame::Capture;

#[derive(Debug, Error)]
pub enum SourceError {
    #[error(transparent)]
    Fakenect(#[from] crate::fakenect::FakenectError),
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
    #[error("{}: {}", path.display(), unknown_source_hint(path))]
    Unknown { path: PathBuf },
    #[error("camera: {0}")]
    Camera(#[from] crate::usb::camera::CameraError),
    #[error("device: {0}")]
    Device(String),
    #[error(transparent)]
    Recording(#[from] crate::record::reader::ReadError),
    #[error("{0}")]
    Replay(String),
    #[error("{0}")]
    Dataset(String),
}

/// The error for a SOURCE that names nothing usable.
pub fn unknown_source(path: &Path) -> SourceError {
    SourceError::Unknown {
        path: path.to_path_buf(),
    }
}

/// What a SOURCE that is none of the kinds is, and what to do about it.
fn unknown_source_hint(path: &Path) -> String {
    const KINDS: &str =
        "SOURCE is a kinectd recording (.mcap), a fakenect folder (with INDEX.txt), \
                         a scene (.toml), emulated[:SCENE.toml] or live[:SERIAL|INDEX]; \
                         datasets (TUM, NYU) become recordings with `kinectd import`";
    if !path.exists() {
        return format!("no such file or folder; {KINDS}");
    }
    if path.join("depth.txt").is_file() && path.join("rgb.txt").is_file() {
        return format!(
            "a TUM RGB-D sequence; turn it into a recording first: kinectd import tum {} -o OUT.mcap, then kinectd run --source OUT.mcap",
            path.display()
        );
    }
    let has_pnm = path.is_dir()
        && std::fs::read_dir(path).is_ok_and(|d| {
            d.filter_map(Result::ok)
                .any(|e| e.file_name().to_string_lossy().ends_with(".pgm"))
        });
    if has_pnm {
        return format!(
            "a folder of PGM frames without INDEX.txt (an NYU Depth V2 dump?); turn it into a recording first: kinectd import nyu {} -o OUT.mcap",
            path.display()
        );
    }
    format!("not a source kinectd knows; {KINDS}")
}

/// What a client may ask of a source's device (`/kinectd/tilt`, `/kinectd/led`): served on the
/// capture thread, which owns the device, between two captures.
#[derive(Clone, Debug, PartialEq)]
pub enum DeviceRequest {
    SetTilt { degrees: f64 },
    SetLed { mode: crate::usb::motor::LedMode },
}

/// A stream of captures.
pub trait FrameSource: Send {
    /// A short name for logs and frame provenance.
    fn name(&self) -> &str;
    /// The calibration frames from this source should be processed with.
    fn calibration(&self) -> &KinectCalibration;
    /// The next capture, or `None` at the end.
    fn next_capture(&mut self) -> Result<Option<Arc<Capture>>, SourceError>;
    /// Frames the source had to skip, with the reason, so nothing is lost silently.
    fn dropped(&self) -> &[String];
    /// Counters worth reporting at the end of a run (transport statistics and the like).
    fn statistics(&self) -> Vec<String> {
        Vec::new()
    }
    /// What a user must hear before trusting the results: the calibration a recording or
    /// folder had, replaced (by `--calib`) or not kept.
    fn warnings(&self) -> Vec<String> {
        Vec::new()
    }
    /// What the device reported about itself (model, serial, firmware, stored calibration),
    /// for sources that have a device behind them.
    fn device_record(&self) -> Option<crate::channels::schema::DeviceCalibrationMessage> {
        None
    }
    /// The camera's frame ids a recording was made with, for a replay to keep them.
    fn camera_frames(&self) -> Option<crate::channels::schema::CameraFrames> {
        None
    }
    /// Serves a client's request of the device (tilt, LED); a source without a motor (a
    /// recording, a folder, a scene) refuses it.
    fn control(&mut self, request: &DeviceRequest) -> Result<serde_json::Value, String> {
        let _ = request;
        Err(format!(
            "{} has no motor or LED (a Kinect has, live or emulated)",
            self.name()
        ))
    }
    /// Whether frames come from a device in real time (a recorder must then never make the
    /// source wait; offline sources can wait for the disk instead).
    fn is_live(&self) -> bool {
        false
    }
    /// What the source read besides captures since the last call, in source order: video
    /// frames no depth frame was paired with, and motor/accelerometer readings. Recorders
    /// write these so that nothing the source delivered is lost.
    fn side_events(&mut self) -> Vec<SideEvent> {
        Vec::new()
    }
    /// Makes every wait of the source (pacing, a device that went away) end when `stop` is
    /// raised: `next_capture` then returns `None` within a fraction of a second. Sources that
    /// never wait ignore it.
    fn stop_on(&mut self, stop: crate::stop::StopSignal) {
        let _ = stop;
    }
    /// Frames lost so far, per stream (the transport's drops, by stream), so a recording
    /// books each loss with the stream that lost it. By default everything the source
    /// dropped counts as depth.
    fn frames_dropped(&self) -> FramesDropped {
        FramesDropped {
            depth: self.dropped().len() as u64,
            video: 0,
        }
    }
    /// Whether the source delivers captures (depth frames); a device streaming video alone
    /// delivers its frames as side events only.
    fn streams_depth(&self) -> bool {
        true
    }
    /// Whether the source passes on ground truth (`/groundtruth/depth`) as side events, so
    /// a recorder declares that channel.
    fn has_ground_truth(&self) -> bool {
        false
    }
    /// Where a source that can lose its device says so (the device source marks it
    /// unplugged while the Kinect is gone); the pipeline reads it for the status channel
    /// while `next_capture` waits. Sources without a device ignore it.
    fn report_state_to(&mut self, state: SourceStateCell) {
        let _ = state;
    }
}

/// What a source is doing, as the status channel's `device` field says it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SourceState {
    /// Started, no capture yet.
    Waiting,
    /// Captures arrive.
    Streaming,
    /// The device went away; the source waits for it to come back.
    Unplugged,
    /// The source ended (a recording played to its end, the frames asked for were taken).
    Ended,
}

impl SourceState {
    pub fn name(self) -> &'static str {
        match self {
            SourceState::Waiting => "waiting",
            SourceState::Streaming => "streaming",
            SourceState::Unplugged => "unplugged",
            SourceState::Ended => "ended",
        }
    }
}

/// A [`SourceState`] the capture thread and the source set and the chain thread reads.
#[derive(Clone, Debug, Default)]
pub struct SourceStateCell(Arc<AtomicU8>);

impl SourceStateCell {
    pub fn set(&self, state: SourceState) {
        self.0.store(state as u8, Ordering::Relaxed);
    }

    pub fn get(&self) -> SourceState {
        match self.0.load(Ordering::Relaxed) {
            1 => SourceState::Streaming,
            2 => SourceState::Unplugged,
            3 => SourceState::Ended,
            _ => SourceState::Waiting,
        }
    }
}

/// The latest video frame of a source that pairs each depth frame with the video frame
/// before it, and the side events the source has not handed over yet. A video frame
/// replaced before any depth frame took it becomes a side event, so none is lost.
#[derive(Debug, Default)]
pub struct VideoPairing {
    last: Option<Arc<crate::frame::RawVideoFrame>>,
    /// Whether `last` has gone out with a capture (or as a side event).
    taken: bool,
    side: Vec<SideEvent>,
}

impl VideoPairing {
    /// A new video frame; the previous one goes out on its own if no depth frame took it.
    pub fn replace(&mut self, frame: Arc<crate::frame::RawVideoFrame>) {
        self.flush();
        self.last = Some(frame);
        self.taken = false;
    }

    /// The latest video frame, without taking it.
    pub fn latest(&self) -> Option<&Arc<crate::frame::RawVideoFrame>> {
        self.last.as_ref()
    }

    /// The latest video frame, if any, for a depth frame being delivered now.
    pub fn take(&mut self) -> Option<Arc<crate::frame::RawVideoFrame>> {
        self.taken = true;
        self.last.clone()
    }

    /// The latest video frame, if it is the one with this sequence number.
    pub fn take_sequence(&mut self, sequence: u64) -> Option<Arc<crate::frame::RawVideoFrame>> {
        match &self.last {
            Some(v) if v.info.sequence == sequence => self.take(),
            _ => None,
        }
    }

    /// At the end of a stream: an untaken video frame goes out on its own.
    pub fn flush(&mut self) {
        if !self.taken {
            if let Some(v) = &self.last {
                self.side.push(SideEvent::Video(Arc::clone(v)));
            }
            self.taken = true;
        }
    }

    /// Forgets the latest frame (a replay starting over).
    pub fn reset(&mut self) {
        self.last = None;
        self.taken = true;
    }

    pub fn push_side_event(&mut self, event: SideEvent) {
        self.side.push(event);
    }

    /// Forgets the ground truth not handed over yet: it belongs to a capture that will not
    /// be delivered.
    pub fn discard_ground_truth(&mut self) {
        self.side.retain(|e| !is_ground_truth(e));
    }

    pub fn take_side_events(&mut self) -> Vec<SideEvent> {
        std::mem::take(&mut self.side)
    }
}

/// Whether `event` is a capture's true depth, which goes out only with its capture.
pub fn is_ground_truth(event: &SideEvent) -> bool {
    matches!(event, SideEvent::Message(m) if m.topic == crate::channels::schema::TOPIC_GROUND_TRUTH_DEPTH)
}

/// How many captures a Kinect (live or emulated) or a scene delivers when no count is given: a
/// daemon's source streams until the run is stopped (Ctrl-C, SIGTERM).
pub const UNTIL_STOPPED: u64 = u64::MAX;

/// Opens a source: `live` or `live:SERIAL` / `live:INDEX` (a Kinect on USB), `emulated` or
/// `emulated:SCENE.toml` (the same driver against an emulated Kinect), a fakenect folder, or a
/// scene file rendered by the simulator. `frames` bounds the captures of the Kinects and
/// scenes, which stream until stopped without it; recordings and folders end at their end.
/// `emulated` says what the emulated Kinect is; it must be the default for other sources.
pub fn open(
    path: &Path,
    calibration: Option<KinectCalibration>,
    frames: Option<u64>,
    emulated: device::EmulatedSetup,
    modes: device::SensorModes,
) -> Result<Box<dyn FrameSource>, SourceError> {
    let text = path.to_string_lossy();
    if let Some(rest) = text.strip_prefix("emulated") {
        let mut setup = emulated;
        match rest.strip_prefix(':') {
            Some(scene) => {
                if matches!(setup.frames, device::EmulatedFrames::Recorded(_)) {
                    return Err(SourceError::Device(format!(
                        "{}: a scene and recorded frames were both given; the emulated Kinect streams one of them",
                        path.display()
                    )));
                }
                setup.frames = device::EmulatedFrames::Scene(Some(scene.into()));
            }
            None if rest.is_empty() => {}
            None => {
                return Err(SourceError::Unknown {
                    path: path.to_path_buf(),
                })
            }
        }
        return Ok(Box::new(device::DeviceSource::open_emulated(
            setup,
            calibration,
            frames.unwrap_or(UNTIL_STOPPED),
            modes,
        )?));
    }
    #[cfg(feature = "libusb")]
    if let Some(rest) = text.strip_prefix("live") {
        let selector = match rest.strip_prefix(':') {
            Some(s) => s
                .parse()
                .unwrap_or(crate::usb::session::DeviceSelector::First),
            None if rest.is_empty() => crate::usb::session::DeviceSelector::First,
            None => {
                return Err(SourceError::Unknown {
                    path: path.to_path_buf(),
                })
            }
        };
        return Ok(Box::new(device::DeviceSource::open_live(
            &selector,
            calibration,
            frames.unwrap_or(UNTIL_STOPPED),
            modes,
        )?));
    }
    if modes != device::SensorModes::default() {
        return Err(SourceError::Device(format!(
            "{}: --depth-mode and --video-mode choose what a Kinect streams (live or emulated); a recorded source holds the modes it was recorded in",
            path.display()
        )));
    }
    if path.is_dir() && path.join("INDEX.txt").is_file() {
        Ok(Box::new(fakenect::FakenectSource::open(path, calibration)?))
    } else if path.extension().is_some_and(|e| e == "toml") && path.is_file() {
        Ok(Box::new(sim::SimSource::open(
            path,
            calibration,
            frames.unwrap_or(UNTIL_STOPPED),
        )?))
    } else {
        Err(SourceError::Unknown {
            path: path.to_path_buf(),
        })
    }
}
