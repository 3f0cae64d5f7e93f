//! A source that streams from a Kinect through the driver (camera protocol, iso reassembly,
//! reconnection): a real one through libusb, or the emulated one, which renders a synthetic
//! scene and goes through exactly the same code, minus the wire.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use crate::calib::device::DeviceCalibration;
use crate::calib::KinectCalibration;
use crate::frame::clock::{skew_ms, DeviceClock};
use crate::frame::events::SideEvent;
use crate::frame::{
    Capture, DepthFormat, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, SourceId,
    VideoFormat, VideoMode,
};
use crate::pool::Pool;
use crate::process::raw::pack_11bit;
use crate::scene::render::{Renderer, SimFrame};
use crate::scene::{scene_calibration, Scene, SceneError};
use crate::source::{DeviceRequest, FrameSource, SourceError, VideoPairing};
use crate::usb::camera::AssembledFrame;
use crate::usb::emulated_bus::EmulatedBus;
use crate::usb::emulator::{EmulatedKinect, EmulatorOptions, FrameSupplier, Personality, Plug};
use crate::usb::iso::StreamKind;
use crate::usb::session::{DeviceSelector, KinectSession, SessionEvent, StreamConfig};

/// One stream's side of the device source: its clock, how many frames arrived, the pooled
/// frame buffers and the frames of the current poll.
struct StreamIntake<T> {
    clock: DeviceClock,
    count: u64,
    /// Refilled once every consumer let go: no allocation per frame.
    frames: Pool<T>,
    /// This poll's frames, in arrival order.
    batch: Vec<Arc<T>>,
}

/// A raw frame type the intake can refill.
trait RawFrame {
    fn refill(&mut self, payload: &[u8], info: FrameInfo);
}

impl RawFrame for RawDepthFrame {
    /// Copies the sensor's packed payload, or unpacks it to one little-endian u16 per pixel
    /// when the frame's mode is an unpacked one (a chunk at a time: no scratch frame).
    fn refill(&mut self, payload: &[u8], info: FrameInfo) {
        self.payload.clear();
        match self.mode.format {
            DepthFormat::Unpacked11 => unpack_le(payload, &mut self.payload, 11, |b, v| {
                crate::process::raw::unpack_11bit(b, v)
            }),
            DepthFormat::Unpacked10 => unpack_le(payload, &mut self.payload, 5, |b, v| {
                crate::process::raw::unpack_10bit(b, v)
            }),
            _ => self.payload.extend_from_slice(payload),
        }
        self.info = info;
    }
}

/// Unpacks `packed` (`chunk` bytes → 8 or 4 values) into little-endian u16 bytes in `out`.
fn unpack_le(
    packed: &[u8],
    out: &mut Vec<u8>,
    chunk: usize,
    unpack: impl Fn(&[u8], &mut [u16]) -> Result<(), crate::process::raw::RawFormatError>,
) {
    let values_per_chunk = chunk * 8 / if chunk == 11 { 11 } else { 10 };
    let mut values = [0u16; 8];
    for bytes in packed.chunks_exact(chunk) {
        let values = &mut values[..values_per_chunk];
        // A whole chunk always unpacks; the reassembler delivers whole frames.
        if unpack(bytes, values).is_ok() {
            for v in values.iter() {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
}

impl RawFrame for RawVideoFrame {
    fn refill(&mut self, payload: &[u8], info: FrameInfo) {
        self.payload.clear();
        self.payload.extend_from_slice(payload);
        self.info = info;
    }
}

impl<T: RawFrame> StreamIntake<T> {
    fn new(empty: impl Fn() -> T + Send + 'static) -> StreamIntake<T> {
        StreamIntake {
            clock: DeviceClock::new(),
            count: 0,
            frames: Pool::new(empty),
            batch: Vec::new(),
        }
    }

    /// Takes in a frame that arrived now: timed on the stream's clock, numbered, copied into a
    /// free pooled buffer (which grows once, then is reused).
    fn take(&mut self, frame: &AssembledFrame<'_>, started: Instant, source: &SourceId) {
        let arrival = started.elapsed();
        let info = FrameInfo {
            device_timestamp: frame.timestamp,
            sequence: self.count,
            host_monotonic: arrival,
            host_wall: SystemTime::now(),
            host_estimate: Some(self.clock.observe(frame.timestamp, arrival).host),
            source: source.clone(),
        };
        self.count += 1;
        let filled = self.frames.fill(|f| {
            f.refill(frame.data, info);
            Ok::<(), std::convert::Infallible>(())
        });
        match filled {
            Ok(f) => self.batch.push(f),
            Err(never) => match never {},
        }
    }
}

/// Renders a scene for the emulator, one render per frame index for both streams.
pub struct SceneSupplier {
    renderer: Renderer,
    cached: Option<(u64, SimFrame)>,
}

impl SceneSupplier {
    pub fn new(renderer: Renderer) -> SceneSupplier {
        SceneSupplier {
            renderer,
            cached: None,
        }
    }

    fn frame(&mut self, index: u64) -> &SimFrame {
        if self.cached.as_ref().is_none_or(|(i, _)| *i != index) {
            self.cached = Some((index, self.renderer.render(index)));
        }
        &self.cached.as_ref().expect("just rendered").1
    }
}

impl FrameSupplier for SceneSupplier {
    fn depth(&mut self, index: u64, mode: DepthMode) -> Vec<u8> {
        let raw = &self.frame(index).raw_depth;
        let mut packed = vec![0u8; mode.frame_bytes()];
        match mode.format {
            crate::frame::DepthFormat::Packed10 => {
                let ten: Vec<u16> = raw.iter().map(|&r| r.min(1023)).collect();
                crate::process::raw::pack_10bit(&ten, &mut packed).expect("10-bit values");
            }
            _ => pack_11bit(raw, &mut packed).expect("rendered disparity is 11-bit"),
        }
        packed
    }

    fn video(&mut self, index: u64, mode: VideoMode) -> Vec<u8> {
        match (mode.format, mode.resolution) {
            (VideoFormat::BayerGrbg, r) if r == crate::frame::Resolution::VGA => {
                self.frame(index).bayer.clone()
            }
            // Modes the scene renderer does not draw: a mid-grey frame of the right size.
            _ => vec![128; mode.frame_bytes()],
        }
    }
}

pub struct DeviceSource {
    name: String,
    source: SourceId,
    session: KinectSession,
    calibration: KinectCalibration,
    frames: u64,
    /// Captures received but not yet handed out: one poll can complete several frames when
    /// the host fell behind, and every one of them is delivered.
    ready: VecDeque<Arc<Capture>>,
    delivered: u64,
    pairing: VideoPairing,
    /// Per pairing candidate of the current poll: whether a depth frame took it.
    taken: Vec<bool>,
    depth: StreamIntake<RawDepthFrame>,
    video: StreamIntake<RawVideoFrame>,
    started: Instant,
    dropped: Vec<String>,
    dropped_seen: (u64, u64),
    events_seen: usize,
    stop: crate::stop::StopSignal,
    /// Marked unplugged while the device is gone, for the status channel.
    state: crate::source::SourceStateCell,
    /// An emulated device to plug back in after it unplugged itself.
    replug: Option<Replug>,
    /// Waits longer than a frame period between depth frames, as reported.
    stalls: Vec<String>,
    /// The motor stream: the head, when it could be opened, and its readings.
    motor: MotorStream,
    modes: SensorModes,
    /// An emulated Kinect not paced in real time makes a frame whenever it is polled, so
    /// waiting for the pipeline loses nothing: it counts as an offline source.
    paced_by_consumer: bool,
}

/// Tilt and accelerometer read from the device's head at a steady rate.
struct MotorStream {
    head: Option<crate::usb::head::Head>,
    /// Why there is no head (said once in the statistics).
    unavailable: Option<String>,
    /// The depth frame (sequence) at which the next reading is due.
    next_read: u64,
    readings: u64,
    failures: u64,
}

/// How often the motor and accelerometer are read, in depth frames: every third, 10 Hz at
/// 30 fps on the device's clock (so the rate stays steady however fast the pipeline pulls
/// frames), one control transfer per 100 ms.
pub const MOTOR_EVERY_FRAMES: u64 = 3;

/// The emulated device's plug, and when to push it back in.
struct Replug {
    plug: Plug,
    after: Duration,
    lost_at: Option<Instant>,
}

/// Longer than this between depth frames is a stall worth reporting: one frame period at
/// 30 fps plus the slack of a host's scheduling.
const STALL_REPORT_AFTER: Duration = Duration::from_millis(50);

/// What a Kinect is asked to stream, and how depth is handed on: `run --depth-mode` and
/// `--video-mode`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SensorModes {
    /// Depth as delivered: `Packed11`/`Packed10` as the sensor sends it, or
    /// `Unpacked11`/`Unpacked10` (one little-endian u16 per pixel, unpacked on the host);
    /// `None` streams no depth (required by 1280×1024 IR).
    pub depth: Option<DepthFormat>,
    pub video: Option<VideoMode>,
}

impl Default for SensorModes {
    fn default() -> SensorModes {
        SensorModes {
            depth: Some(DepthFormat::Packed11),
            video: Some(VideoMode::DEFAULT),
        }
    }
}

impl SensorModes {
    /// The mode the sensor is asked for: always packed (unpacking is the host's).
    pub fn wire_depth(self) -> Option<DepthMode> {
        self.depth.map(|format| DepthMode {
            format: match format {
                DepthFormat::Packed10 | DepthFormat::Unpacked10 => DepthFormat::Packed10,
                _ => DepthFormat::Packed11,
            },
            ..DepthMode::DEFAULT
        })
    }

    fn stream_config(self) -> StreamConfig {
        StreamConfig {
            depth: self.wire_depth(),
            video: self.video,
            ..StreamConfig::default()
        }
    }
}

/// What `--source emulated` emulates: whose Kinect, what it sees, and what goes wrong.
#[derive(Clone)]
pub struct EmulatedSetup {
    /// Whose calibration replies and model the emulated Kinect has.
    pub personality: Personality,
    pub frames: EmulatedFrames,
    /// Serial, pacing, packet faults, stalls, unplugging.
    pub options: EmulatorOptions,
    /// When the device unplugged itself (`options.disconnect_after_frames`), it is plugged
    /// back in this long after the driver noticed.
    pub replug_after: Option<Duration>,
}

impl Default for EmulatedSetup {
    fn default() -> EmulatedSetup {
        EmulatedSetup {
            personality: Personality::xbox_1414_2010(),
            frames: EmulatedFrames::Scene(None),
            options: EmulatorOptions::default(),
            replug_after: None,
        }
    }
}

/// What the emulated Kinect streams.
#[derive(Clone)]
pub enum EmulatedFrames {
    /// A scene rendered frame by frame (the bundled desk scene when `None`).
    Scene(Option<std::path::PathBuf>),
    /// Real recorded frames, in turn.
    Recorded(crate::usb::recorded_frames::RecordedFrames),
}

/// A bus holding one emulated Kinect of `personality` that renders `scene` with
/// `calibration`, its depth model replaced by the personality's stored one (the sensor
/// computes disparity with it).
pub fn scene_bus(
    scene: Scene,
    calibration: KinectCalibration,
    personality: Personality,
    options: EmulatorOptions,
) -> Result<(Arc<EmulatedBus>, Plug), SourceError> {
    let stored = personality
        .device_calibration()
        .map_err(|e| SourceError::Device(e.to_string()))?;
    let mut render_calib = calibration;
    render_calib.depth_model = stored.depth_model();
    // Checked once here, so the factory below cannot fail.
    let mount = Renderer::new(&scene, &render_calib)
        .map_err(SceneError::from)?
        .render(0)
        .accelerometer
        .map(f64::from);
    let bus = Arc::new(EmulatedBus::new());
    attach_head(&bus, &personality, &options.serial, mount);
    let plug = bus.attach(Box::new(move || {
        let renderer = Renderer::new(&scene, &render_calib).expect("checked before attaching");
        EmulatedKinect::new(
            personality.clone(),
            Box::new(SceneSupplier::new(renderer)),
            options.clone(),
        )
    }));
    Ok((bus, plug))
}

/// A bus holding one emulated Kinect of `personality` streaming recorded frames.
fn recorded_bus(
    frames: crate::usb::recorded_frames::RecordedFrames,
    personality: Personality,
    options: EmulatorOptions,
) -> (Arc<EmulatedBus>, Plug) {
    let bus = Arc::new(EmulatedBus::new());
    // Recorded frames say nothing of the camera's mount: a level one.
    attach_head(
        &bus,
        &personality,
        &options.serial,
        crate::usb::emulated_head::LEVEL,
    );
    let plug = bus.attach(Box::new(move || {
        EmulatedKinect::new(
            personality.clone(),
            Box::new(frames.clone()),
            options.clone(),
        )
    }));
    (bus, plug)
}

/// A bus with the emulated Kinect of `personality`'s head alone, level (for `kinectd tilt`
/// and `led --source emulated`).
pub fn emulated_head_bus(personality: &Personality) -> Arc<EmulatedBus> {
    let bus = Arc::new(EmulatedBus::new());
    attach_head(
        &bus,
        personality,
        &EmulatorOptions::default().serial,
        crate::usb::emulated_head::LEVEL,
    );
    bus
}

/// Plugs in the emulated Kinect's head beside its camera: the motor device of a 1414, the
/// audio device (running its firmware) of a 1473 or Kinect for Windows.
fn attach_head(bus: &EmulatedBus, personality: &Personality, serial: &str, mount: [f64; 3]) {
    use crate::usb::emulated_head::{EmulatedAudio, EmulatedMotor};
    let serial = serial.to_string();
    let is_1414 = personality.is_1414();
    bus.attach_other(Box::new(move || {
        if is_1414 {
            Box::new(EmulatedMotor::new(&serial).mounted(mount))
        } else {
            Box::new(EmulatedAudio::new(&serial, true).mounted(mount))
        }
    }));
}

impl DeviceSource {
    #[cfg(feature = "libusb")]
    /// A real Kinect through libusb, chosen by `selector`, with `calibration` (or the
    /// Kinect v1 default) and the depth model the device reports.
    pub fn open_live(
        selector: &DeviceSelector,
        calibration: Option<KinectCalibration>,
        frames: u64,
        modes: SensorModes,
    ) -> Result<DeviceSource, SourceError> {
        let bus = Arc::new(
            crate::usb::libusb::LibusbBus::new().map_err(|e| SourceError::Device(e.to_string()))?,
        );
        let session = KinectSession::open(bus, selector, modes.stream_config())
            .map_err(|e| SourceError::Device(e.to_string()))?;
        DeviceSource::from_session("live", session, calibration, frames, modes)
    }

    /// Emulates a Kinect as `setup` says, opens it with the real driver, reads its
    /// calibration and starts depth and Bayer video. A rendered scene is drawn with the
    /// scene's calibration if it names one, else with the device's own (the emulated sensor
    /// is that device); frames are processed with `calibration`, or the device's own.
    pub fn open_emulated(
        setup: EmulatedSetup,
        calibration: Option<KinectCalibration>,
        frames: u64,
        modes: SensorModes,
    ) -> Result<DeviceSource, SourceError> {
        let EmulatedSetup {
            personality,
            frames: supply,
            options,
            replug_after,
        } = setup;
        let paced_by_consumer = options.pacing == crate::usb::emulator::Pacing::AsFastAsPossible;
        let (bus, plug) = match supply {
            EmulatedFrames::Scene(path) => {
                let scene = match &path {
                    Some(p) => Scene::load(p)?,
                    None => Scene::parse(
                        Path::new("config/scenes/desk.toml"),
                        crate::scene::DESK_SCENE,
                    )?,
                };
                let render = match (&calibration, scene.sensor.calibration.is_some()) {
                    (_, true) => scene_calibration(&scene)?,
                    (Some(c), false) => c.clone(),
                    (None, false) => {
                        let stored = personality
                            .device_calibration()
                            .map_err(|e| SourceError::Device(e.to_string()))?;
                        KinectCalibration::from_device(&stored, &personality.name)
                            .map_err(|e| SourceError::Device(e.to_string()))?
                    }
                };
                scene_bus(scene, render, personality, options)?
            }
            EmulatedFrames::Recorded(recorded) => recorded_bus(recorded, personality, options),
        };
        let session = KinectSession::open(bus, &DeviceSelector::First, modes.stream_config())
            .map_err(|e| SourceError::Device(e.to_string()))?;
        let mut source =
            DeviceSource::from_session("emulated", session, calibration, frames, modes)?;
        source.paced_by_consumer = paced_by_consumer;
        source.replug = replug_after.map(|after| Replug {
            plug,
            after,
            lost_at: None,
        });
        Ok(source)
    }

    /// Captures `frames` frames from a session, named `KIND:SERIAL` (`live` or `emulated`),
    /// processed with the device's own calibration, or with `calibration` and the depth
    /// model the device reported.
    pub fn from_session(
        kind: &str,
        session: KinectSession,
        calibration: Option<KinectCalibration>,
        frames: u64,
        modes: SensorModes,
    ) -> Result<DeviceSource, SourceError> {
        let name = format!("{kind}:{}", session.serial());
        let calibration = match calibration {
            // A calibration without a depth model of its own takes the device's.
            Some(mut c) if !c.depth_model_given => {
                c.depth_model = session.calibration().depth_model();
                c.depth_model_given = true;
                c.origin = format!("{} (depth model from the device)", c.origin);
                c
            }
            Some(c) => c,
            None => KinectCalibration::from_device(session.calibration(), &name).map_err(|e| {
                SourceError::Device(format!(
                    "{name}: its stored calibration is unusable ({e}); pass --calib"
                ))
            })?,
        };
        let calibration = match modes.video {
            Some(v) if v.format.is_colour() => calibration.for_rgb_resolution(v.resolution),
            _ => calibration,
        };
        let depth_mode = DepthMode {
            format: modes.depth.unwrap_or(DepthFormat::Packed11),
            ..DepthMode::DEFAULT
        };
        let video_mode = modes.video.unwrap_or(VideoMode::DEFAULT);
        let source = SourceId::new(&name);
        let mut source = DeviceSource {
            source: source.clone(),
            name,
            session,
            calibration,
            frames,
            ready: VecDeque::new(),
            delivered: 0,
            pairing: VideoPairing::default(),
            taken: Vec::new(),
            depth: StreamIntake::new({
                let source = source.clone();
                move || RawDepthFrame {
                    mode: depth_mode,
                    payload: Vec::new(),
                    info: FrameInfo::untimed(source.clone()),
                }
            }),
            video: StreamIntake::new({
                let source = source.clone();
                move || RawVideoFrame {
                    mode: video_mode,
                    payload: Vec::new(),
                    info: FrameInfo::untimed(source.clone()),
                }
            }),
            started: Instant::now(),
            paced_by_consumer: false,
            dropped: Vec::new(),
            dropped_seen: (0, 0),
            events_seen: 0,
            stop: crate::stop::StopSignal::new(),
            state: Default::default(),
            replug: None,
            stalls: Vec::new(),
            modes,
            motor: MotorStream {
                head: None,
                unavailable: None,
                next_read: 0,
                readings: 0,
                failures: 0,
            },
        };
        source.open_head();
        Ok(source)
    }

    /// Opens the head for the motor stream; without one the source streams frames only and
    /// says why.
    fn open_head(&mut self) {
        match self.session.open_head() {
            Ok(head) => {
                self.motor.head = Some(head);
                self.motor.unavailable = None;
            }
            Err(e) => {
                tracing::warn!("{}: no motor/accelerometer stream: {e}", self.name);
                self.motor.unavailable = Some(e.to_string());
            }
        }
    }

    /// Reads tilt and accelerometer with every [`MOTOR_EVERY_FRAMES`]-th depth frame and
    /// hands the reading on as a side event; a failing read drops the head until the device
    /// comes back.
    fn read_motor_when_due(&mut self) {
        let Some((sequence, device_timestamp, host_wall)) = self.ready.front().map(|c| {
            let info = &c.depth.info;
            (info.sequence, info.device_timestamp, info.host_wall)
        }) else {
            return;
        };
        if sequence < self.motor.next_read {
            return;
        }
        self.motor.next_read = sequence + MOTOR_EVERY_FRAMES;
        let Some(head) = &mut self.motor.head else {
            return;
        };
        match head.state() {
            Ok(state) => {
                self.motor.readings += 1;
                // Timed with the depth frame it was read beside, so the recording keeps the
                // device's rate.
                self.pairing.push_side_event(SideEvent::Motor(
                    crate::frame::events::MotorReading {
                        host_wall,
                        device_timestamp,
                        state: crate::frame::events::TiltState {
                            accelerometer: state.accelerometer_counts,
                            tilt_angle: (state.tilt_deg * 2.0).round().clamp(-128.0, 127.0) as i8,
                            tilt_status: state.status.code(),
                        },
                    },
                ));
            }
            Err(e) => {
                self.motor.failures += 1;
                tracing::warn!(
                    "{}: motor read failed ({e}); reopening it with the device",
                    self.name
                );
                self.motor.head = None;
                self.motor.unavailable = Some(format!("the last read failed: {e}"));
            }
        }
    }

    /// What the device reported about itself at open.
    pub fn device_calibration(&self) -> &DeviceCalibration {
        self.session.calibration()
    }

    pub fn session(&self) -> &KinectSession {
        &self.session
    }

    /// Depth and video frame buffers allocated so far (constant in steady state).
    pub fn frame_buffers_allocated(&self) -> (usize, usize) {
        (
            self.depth.frames.allocations(),
            self.video.frames.allocations(),
        )
    }

    /// Pairs each depth frame of one poll with the video frame nearest to it in device time,
    /// from the latest one before the poll and those of the poll (colour may complete just
    /// after its depth frame), and queues the captures; video frames no depth frame took go
    /// out as side events.
    fn pair_and_queue(&mut self) {
        let previous = self.pairing.latest().cloned();
        // Candidate k: the previous frame (if any), then the poll's in arrival order.
        let candidates = usize::from(previous.is_some()) + self.video.batch.len();
        self.taken.clear();
        self.taken.resize(candidates, false);
        for depth in self.depth.batch.drain(..) {
            let at = depth.info.device_timestamp;
            let skew = |v: &Arc<RawVideoFrame>| skew_ms(at, v.info.device_timestamp).abs();
            let nearest = previous
                .iter()
                .chain(&self.video.batch)
                .enumerate()
                .min_by(|a, b| skew(a.1).total_cmp(&skew(b.1)));
            if let Some((k, _)) = nearest {
                self.taken[k] = true;
            }
            let video = nearest.map(|(_, v)| Arc::clone(v));
            self.ready.push_back(Capture::new(depth, video));
        }
        let mut taken = self.taken.iter().copied();
        if previous.is_some() && taken.next() == Some(true) {
            self.pairing.take();
        }
        for (video, taken) in self.video.batch.drain(..).zip(taken) {
            self.pairing.replace(video);
            if taken {
                self.pairing.take();
            }
        }
    }

    /// A depth frame that kept the pipeline waiting longer than a frame period (the time
    /// the source was asked and had nothing): the stall is reported, in the log as it
    /// happens and in the statistics, never silent.
    fn note_stall(&mut self, waited: Duration) {
        let Some(first) = self.ready.front() else {
            return;
        };
        if waited > STALL_REPORT_AFTER {
            let line = format!(
                "depth stream stalled: waited {:.3} s for depth frame {}",
                waited.as_secs_f64(),
                first.depth.info.sequence
            );
            tracing::warn!("{}: {line}", self.name);
            self.stalls.push(line);
        }
    }

    /// One poll of the device, at most 100 ms so that a stop request is seen even while the
    /// device is gone: the frames it completes go to the intakes, losses are noted, and an
    /// emulated device due for its replug is plugged back in.
    fn poll_once(&mut self) -> Result<(), SourceError> {
        let Self {
            session,
            depth,
            video,
            started,
            source,
            ..
        } = self;
        session
            .poll_with(
                Duration::from_millis(100),
                &mut |frame| match frame.stream {
                    StreamKind::Video => video.take(&frame, *started, source),
                    StreamKind::Depth => depth.take(&frame, *started, source),
                },
            )
            .map_err(|e| SourceError::Device(e.to_string()))?;
        self.note_losses();
        self.replug_when_due();
        use crate::source::SourceState;
        match (self.session.is_connected(), self.state.get()) {
            (false, _) => self.state.set(SourceState::Unplugged),
            (true, SourceState::Unplugged) => self.state.set(SourceState::Waiting),
            (true, _) => {}
        }
        Ok(())
    }

    /// Without depth (1280×1024 IR needs it off) there are no captures: `frames` video frames
    /// go out as side events, which the recorder writes, then the stream ends.
    fn stream_video_only(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        while self.video.count < self.frames {
            if self.stop.is_raised() {
                break;
            }
            self.poll_once()?;
            for frame in self.video.batch.drain(..) {
                self.pairing.push_side_event(SideEvent::Video(frame));
            }
            // Only a depth stream nobody asked for could fill this; none is started.
            self.depth.batch.clear();
        }
        Ok(None)
    }

    /// Plugs an emulated device that unplugged itself back in, once it has been gone for
    /// the set time.
    fn replug_when_due(&mut self) {
        let Some(replug) = &mut self.replug else {
            return;
        };
        if self.session.is_connected() {
            replug.lost_at = None;
            return;
        }
        let lost_at = *replug.lost_at.get_or_insert_with(Instant::now);
        if lost_at.elapsed() >= replug.after {
            replug.plug.replug();
            replug.lost_at = None;
        }
    }

    fn note_losses(&mut self) {
        let (depth, video) = self.session.stream_stats();
        let now = (depth.frames_dropped, video.frames_dropped);
        for (stream, before, after, stats) in [
            ("depth", self.dropped_seen.0, now.0, depth),
            ("video", self.dropped_seen.1, now.1, video),
        ] {
            for _ in before..after {
                self.dropped.push(format!(
                    "{stream} frame dropped by reassembly (so far: {} packets lost, {} bad headers, {} bad lengths)",
                    stats.packets_lost, stats.bad_headers, stats.bad_lengths
                ));
            }
        }
        self.dropped_seen = now;
        let mut reopened = false;
        for event in &self.session.events()[self.events_seen..] {
            match event {
                SessionEvent::Lost { serial, reason } => self.dropped.push(format!(
                    "device {serial} lost ({reason}); waiting for it to come back"
                )),
                SessionEvent::Reopened { .. } => reopened = true,
            }
        }
        self.events_seen = self.session.events().len();
        if reopened {
            self.open_head();
        }
    }
}

impl FrameSource for DeviceSource {
    fn is_live(&self) -> bool {
        !self.paced_by_consumer
    }

    fn control(&mut self, request: &DeviceRequest) -> Result<serde_json::Value, String> {
        let Some(head) = &mut self.motor.head else {
            return Err(format!(
                "{}: no motor: {}",
                self.name,
                self.motor
                    .unavailable
                    .as_deref()
                    .unwrap_or("it is not open")
            ));
        };
        match request {
            DeviceRequest::SetTilt { degrees } => head
                .set_tilt(*degrees)
                .map(|()| serde_json::json!({ "degrees": degrees })),
            DeviceRequest::SetLed { mode } => head.set_led(*mode).map(|()| {
                let name = clap::ValueEnum::to_possible_value(mode)
                    .map(|v| v.get_name().to_string())
                    .unwrap_or_default();
                serde_json::json!({ "mode": name })
            }),
        }
        .map_err(|e| format!("{}: {e}", self.name))
    }

    fn device_record(&self) -> Option<crate::channels::schema::DeviceCalibrationMessage> {
        let c = self.session.calibration();
        Some(crate::channels::schema::DeviceCalibrationMessage {
            model: format!("{:?}", self.session.model()),
            serial: self.session.serial().to_string(),
            firmware_words: self
                .session
                .firmware()
                .iter()
                .map(|&w| u32::from(w))
                .collect(),
            registration_info: c.registration.to_bytes(),
            pad_start_lines: u32::from(c.pad.start_lines),
            pad_end_lines: u32::from(c.pad.end_lines),
            pad_cropping_lines: u32::from(c.pad.cropping_lines),
            const_shift: u32::from(c.const_shift),
            emitter_distance_cm: c.zero_plane.emitter_distance_cm,
            rgb_distance_cm: c.zero_plane.rgb_distance_cm,
            reference_distance_mm: c.zero_plane.reference_distance_mm,
            reference_pixel_size_mm: c.zero_plane.reference_pixel_size_mm,
        })
    }

    fn name(&self) -> &str {
        &self.name
    }

    fn calibration(&self) -> &KinectCalibration {
        &self.calibration
    }

    fn next_capture(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        if self.modes.depth.is_none() {
            return self.stream_video_only();
        }
        if self.delivered >= self.frames {
            if !self.ready.is_empty() {
                self.dropped.push(format!(
                    "{} depth frames arrived after the {} asked for and were not delivered",
                    self.ready.len(),
                    self.frames
                ));
                self.ready.clear();
            }
            self.pairing.flush();
            return Ok(None);
        }
        // Since when polls have come back empty-handed: a device that sends nothing for
        // longer than a frame period stalled (a poll that brings frames may itself take long,
        // as the emulator renders; that is not the device's stall).
        let mut empty_since = None::<Instant>;
        let mut stalled = Duration::ZERO;
        while self.ready.is_empty() {
            // Polls last 100 ms at most, so a stop request is seen even while the device is
            // gone and being waited for.
            if self.stop.is_raised() {
                self.pairing.flush();
                return Ok(None);
            }
            let poll_start = Instant::now();
            let before = self.depth.count + self.video.count;
            self.poll_once()?;
            if self.depth.count + self.video.count == before {
                empty_since.get_or_insert(poll_start);
            } else if let Some(since) = empty_since.take() {
                stalled = stalled.max(poll_start.duration_since(since));
            }
            self.pair_and_queue();
        }
        self.read_motor_when_due();
        self.note_stall(stalled);
        self.delivered += 1;
        Ok(self.ready.pop_front())
    }

    fn side_events(&mut self) -> Vec<SideEvent> {
        self.pairing.take_side_events()
    }

    fn streams_depth(&self) -> bool {
        self.modes.depth.is_some()
    }

    fn stop_on(&mut self, stop: crate::stop::StopSignal) {
        self.stop = stop;
    }

    fn report_state_to(&mut self, state: crate::source::SourceStateCell) {
        self.state = state;
    }

    fn frames_dropped(&self) -> crate::frame::events::FramesDropped {
        let (depth, video) = self.session.stream_stats();
        crate::frame::events::FramesDropped {
            depth: depth.frames_dropped,
            video: video.frames_dropped,
        }
    }

    fn dropped(&self) -> &[String] {
        &self.dropped
    }

    fn statistics(&self) -> Vec<String> {
        let (d, v) = self.session.stream_stats();
        let line = |name: &str, s: crate::usb::iso::AssemblerStats| {
            format!(
                "{name}: {} packets, {} frames delivered ({} marked damaged), {} dropped; \
                 {} packets lost, {} bad headers, {} bad lengths, {} duplicates",
                s.packets,
                s.frames_delivered,
                s.frames_delivered_damaged,
                s.frames_dropped,
                s.packets_lost,
                s.bad_headers,
                s.bad_lengths,
                s.duplicate_packets
            )
        };
        let reconnects = self
            .session
            .events()
            .iter()
            .filter(|e| matches!(e, SessionEvent::Reopened { .. }))
            .count();
        let (depth_buffers, video_buffers) = self.frame_buffers_allocated();
        let mut lines = vec![
            line("depth stream", d),
            line("video stream", v),
            format!("device reconnections: {reconnects}"),
            format!("frame buffers allocated: {depth_buffers} depth, {video_buffers} video"),
            format!(
                "stalls longer than {} ms: {}",
                STALL_REPORT_AFTER.as_millis(),
                self.stalls.len()
            ),
        ];
        lines.extend(self.stalls.iter().map(|s| format!("  {s}")));
        lines.push(match &self.motor.unavailable {
            None => format!(
                "motor/accelerometer: {} readings (every {MOTOR_EVERY_FRAMES} depth frames), {} failed",
                self.motor.readings,
                self.motor.failures
            ),
            Some(why) => format!(
                "motor/accelerometer: {} readings, then none: {why}",
                self.motor.readings
            ),
        });
        lines
    }
}
