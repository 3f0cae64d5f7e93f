//! An emulated Kinect camera behind the [`UsbDevice`] trait: it answers the command protocol
//! with a real device's recorded replies, keeps the parameters the driver writes, and streams
//! iso packets of frames from a [`FrameSupplier`] (a synthetic scene, a recording) at 30 fps
//! or as fast as asked, with faults injected on demand. The driver runs against it unchanged.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::calib::device::{
    parse_const_shift, CalibrationReadError, DeviceCalibration, PadInfo, RegistrationInfo,
    ZeroPlaneInfo,
};
use crate::frame::{DepthFormat, DepthMode, Resolution, VideoFormat, VideoMode};
use crate::usb::camera::param;
use crate::usb::iso::{StreamKind, StreamLayout, HEADER_BYTES};
use crate::usb::protocol::{self, opcode, status};
use crate::usb::transport::{
    ControlSetup, DeviceInfo, IsoConfig, IsoPacketStatus, UsbDevice, UsbError, BCD_DEVICE_1414,
    ENDPOINT_DEPTH, ENDPOINT_VIDEO, PRODUCT_CAMERA_XBOX, VENDOR_MICROSOFT,
};

/// The real init transcript the default personality answers from.
const XBOX_1414_2010: &str = include_str!("../../data/personalities/xbox-1414-2010-inits.txt");
/// A second real device's stored calibration, as fakenect recorded it.
const OPENISS_2017: &str = include_str!("../../data/personalities/openiss-2017-device.json");

/// Device ticks (60 MHz) per frame at 30 fps, as measured on a real recording.
pub const TICKS_PER_FRAME: u32 = 2_002_155;

/// How a device identifies itself and answers commands.
#[derive(Clone, Debug)]
pub struct Personality {
    pub name: String,
    pub product_id: u16,
    pub bcd_device: u16,
    /// Recorded replies: (opcode, command payload) → reply body (status word first).
    replies: Vec<(u16, Vec<u8>, Vec<u8>)>,
}

fn hex(text: &str) -> Result<Vec<u8>, String> {
    if !text.len().is_multiple_of(2) {
        return Err(format!("odd-length hex `{text}`"));
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).map_err(|_| format!("bad hex `{text}`")))
        .collect()
}

impl Personality {
    /// Parses an init transcript: per line `opcode,tag,payload hex,reply hex`.
    pub fn from_init_transcript(name: &str, text: &str) -> Result<Personality, String> {
        let mut replies = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').collect();
            let [op, _tag, payload, reply] = fields[..] else {
                return Err(format!("line {}: expected 4 fields", n + 1));
            };
            let op = u16::from_str_radix(op, 16).map_err(|_| format!("line {}: opcode", n + 1))?;
            replies.push((op, hex(payload)?, hex(reply)?));
        }
        Ok(Personality {
            name: name.to_string(),
            product_id: PRODUCT_CAMERA_XBOX,
            bcd_device: BCD_DEVICE_1414,
            replies,
        })
    }

    /// The model 1414 whose init replies libfreenect's first commit transcribed (2010).
    pub fn xbox_1414_2010() -> Personality {
        Personality::from_init_transcript("xbox-1414-2010", XBOX_1414_2010)
            .expect("the bundled transcript parses")
    }

    /// The device whose calibration OpenISS's fakenect recording kept (2017), with replies
    /// built from that record.
    pub fn openiss_2017() -> Personality {
        Personality::from_fakenect_device_json("openiss-2017", OPENISS_2017)
            .expect("the bundled device record parses")
    }

    /// Whether the device is a model 1414, whose head is a motor device of its own (1473 and
    /// Kinect for Windows drive motor and LED through their audio device).
    pub fn is_1414(&self) -> bool {
        self.product_id == crate::usb::transport::PRODUCT_CAMERA_XBOX
            && self.bcd_device == crate::usb::transport::BCD_DEVICE_1414
    }

    /// The names [`Personality::by_name`] knows.
    pub const NAMES: [&'static str; 6] = [
        "xbox-1414-2010",
        "openiss-2017",
        "xbox-1414-2010+1473",
        "openiss-2017+1473",
        "xbox-1414-2010+k4w",
        "openiss-2017+k4w",
    ];

    /// Every bundled personality by name.
    pub fn by_name(name: &str) -> Option<Personality> {
        let (base, model) = match name.rsplit_once('+') {
            Some((base, model)) => (base, Some(model)),
            None => (name, None),
        };
        let personality = match base {
            "xbox-1414-2010" => Personality::xbox_1414_2010(),
            "openiss-2017" => Personality::openiss_2017(),
            _ => return None,
        };
        match model {
            None => Some(personality),
            Some("1473") => Some(personality.as_model(crate::usb::camera::Model::Xbox1473)),
            Some("k4w") => Some(personality.as_model(crate::usb::camera::Model::KinectForWindows)),
            Some(_) => None,
        }
    }

    /// Builds the calibration replies from libfreenect's fakenect `device.json`.
    pub fn from_fakenect_device_json(name: &str, text: &str) -> Result<Personality, String> {
        let number = |key: &str| -> Result<f64, String> {
            let quoted = format!("\"{key}\"");
            let at = text
                .find(&quoted)
                .ok_or_else(|| format!("key `{key}` missing"))?;
            let rest = text[at + quoted.len()..].trim_start();
            let rest = rest
                .strip_prefix(':')
                .ok_or_else(|| format!("key `{key}` has no value"))?;
            let end = rest.find([',', '}', '\n']).unwrap_or(rest.len());
            rest[..end]
                .trim()
                .parse()
                .map_err(|_| format!("key `{key}`: `{}` is not a number", rest[..end].trim()))
        };
        let mut registration = Vec::with_capacity(2 + 29 * 4);
        registration.extend_from_slice(&[0, 0]);
        for field in crate::calib::device::REGISTRATION_FIELDS {
            // fakenect records only the fields libfreenect uses; the rest stay zero.
            let value = if text.contains(&format!("\"{field}\"")) {
                number(field)?
            } else {
                0.0
            };
            registration.extend_from_slice(&(value as i32).to_le_bytes());
        }
        let mut pad = vec![0, 0];
        for key in ["start_lines", "end_lines", "cropping_lines"] {
            pad.extend_from_slice(&(number(key)? as u16).to_le_bytes());
        }
        let mut shift = vec![0, 0];
        shift.extend_from_slice(&(number("const_shift")? as u16).to_le_bytes());
        let mut fixed = vec![0u8; 2 + crate::calib::device::FIXED_PARAMS_1414_BYTES];
        for (k, key) in [
            "dcmos_emitter_distance",
            "dcmos_rcmos_distance",
            "reference_distance",
            "reference_pixel_size",
        ]
        .iter()
        .enumerate()
        {
            let at = 2 + crate::calib::device::ZERO_PLANE_OFFSET + 4 * k;
            fixed[at..at + 4].copy_from_slice(&(number(key)? as f32).to_le_bytes());
        }
        let query = |id: u8| vec![id, 0, 0, 0, 1, 0, 30, 0, 0, 0];
        Ok(Personality {
            name: name.to_string(),
            product_id: PRODUCT_CAMERA_XBOX,
            bcd_device: BCD_DEVICE_1414,
            replies: vec![
                (opcode::ALGORITHM_PARAMS, query(0x40), registration),
                (opcode::ALGORITHM_PARAMS, query(0x41), pad),
                (opcode::ALGORITHM_PARAMS, query(0x00), shift),
                (opcode::GET_FIXED_PARAMS, vec![0, 0], fixed),
            ],
        })
    }

    /// The same device's answers as another model gives them: product id and bcdDevice, and
    /// the longer fixed-parameter block of 1473 and Kinect for Windows.
    pub fn as_model(mut self, model: crate::usb::camera::Model) -> Personality {
        use crate::usb::camera::Model;
        let (product, bcd, fixed_bytes) = match model {
            Model::Xbox1414 => (
                PRODUCT_CAMERA_XBOX,
                BCD_DEVICE_1414,
                crate::calib::device::FIXED_PARAMS_1414_BYTES,
            ),
            Model::Xbox1473 => (
                PRODUCT_CAMERA_XBOX,
                0x010C,
                crate::calib::device::FIXED_PARAMS_1473_BYTES,
            ),
            Model::KinectForWindows => (
                crate::usb::transport::PRODUCT_CAMERA_K4W,
                0x010C,
                crate::calib::device::FIXED_PARAMS_1473_BYTES,
            ),
        };
        self.product_id = product;
        self.bcd_device = bcd;
        for (op, _, reply) in &mut self.replies {
            if *op == opcode::GET_FIXED_PARAMS
                && reply.len() >= 2 + crate::calib::device::FIXED_PARAMS_1414_BYTES
            {
                reply.resize(2 + fixed_bytes, 0);
            }
        }
        self.name = format!("{}+{model:?}", self.name);
        self
    }

    /// The calibration this personality reports, decoded with the driver's own parsers.
    pub fn device_calibration(&self) -> Result<DeviceCalibration, CalibrationReadError> {
        let algorithm =
            |id: u8| self.reply(opcode::ALGORITHM_PARAMS, &[id, 0, 0, 0, 1, 0, 30, 0, 0, 0]);
        let data =
            |reply: Option<&[u8]>| reply.map_or(Vec::new(), |r| r.get(2..).unwrap_or(&[]).to_vec());
        Ok(DeviceCalibration {
            registration: RegistrationInfo::parse(&data(algorithm(0x40)))?,
            pad: match algorithm(0x41) {
                Some(r) => PadInfo::parse(r.get(2..).unwrap_or(&[]))?,
                None => PadInfo::default(),
            },
            const_shift: parse_const_shift(&data(algorithm(0x00)))?,
            zero_plane: ZeroPlaneInfo::parse_fixed_params(&data(
                self.reply(opcode::GET_FIXED_PARAMS, &[0, 0]),
            ))?,
        })
    }

    /// The recorded reply to exactly this command, or for opcodes whose payload is an
    /// offset the device ignores, to the opcode.
    fn reply(&self, op: u16, payload: &[u8]) -> Option<&[u8]> {
        let exact = self
            .replies
            .iter()
            .find(|(o, p, _)| *o == op && p.as_slice() == payload);
        let by_opcode = || {
            let any = matches!(
                op,
                opcode::GET_FIXED_PARAMS | opcode::GET_VERSION | opcode::GET_MODE
            );
            // The fixed-parameter block is the longest reply recorded for that opcode.
            any.then(|| {
                self.replies
                    .iter()
                    .filter(|(o, _, _)| *o == op)
                    .max_by_key(|(_, _, r)| r.len())
            })
            .flatten()
        };
        exact.or_else(by_opcode).map(|(_, _, r)| r.as_slice())
    }
}

/// Where the emulator's frames come from.
pub trait FrameSupplier: Send {
    /// Depth payload of frame `index`, packed as `mode` says.
    fn depth(&mut self, index: u64, mode: DepthMode) -> Vec<u8>;
    /// Video payload of frame `index` in `mode`.
    fn video(&mut self, index: u64, mode: VideoMode) -> Vec<u8>;
}

/// A fault to inject into one packet of one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// The packet never arrives.
    Drop,
    /// Its magic is overwritten.
    CorruptHeader,
    /// Only this many bytes arrive.
    Truncate(usize),
    /// It arrives after the next packet.
    SwapWithNext,
    /// It arrives twice.
    Duplicate,
    /// The host controller reports an error for its slot.
    SlotError,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FaultAt {
    pub stream: StreamKind,
    pub frame: u64,
    pub packet: usize,
    pub fault: Fault,
}

/// The text form `--fault` takes, `STREAM:FRAME:PACKET:KIND` (`depth:3:10:drop`).
impl std::fmt::Display for FaultAt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}:{}:", self.stream, self.frame, self.packet)?;
        match self.fault {
            Fault::Drop => f.write_str("drop"),
            Fault::CorruptHeader => f.write_str("corrupt"),
            Fault::Truncate(bytes) => write!(f, "truncate={bytes}"),
            Fault::SwapWithNext => f.write_str("swap"),
            Fault::Duplicate => f.write_str("duplicate"),
            Fault::SlotError => f.write_str("slot-error"),
        }
    }
}

/// The names `FaultAt`'s text form gives each fault.
pub const FAULT_KINDS: &str = "drop, corrupt, truncate=BYTES, swap, duplicate, slot-error";

impl std::str::FromStr for FaultAt {
    type Err = String;

    /// `STREAM:FRAME:PACKET:KIND`, e.g. `depth:3:10:drop` or `video:0:5:truncate=100`
    /// (frames and packets counted from 0; kinds in [`FAULT_KINDS`]).
    fn from_str(text: &str) -> Result<FaultAt, String> {
        let bad = |why: &str| format!("`{text}`: {why} (expected STREAM:FRAME:PACKET:KIND)");
        let parts: Vec<&str> = text.split(':').collect();
        let [stream, frame, packet, kind] = parts[..] else {
            return Err(bad("four fields separated by `:`"));
        };
        let stream = match stream {
            "depth" => StreamKind::Depth,
            "video" => StreamKind::Video,
            _ => return Err(bad("STREAM is `depth` or `video`")),
        };
        let frame = frame.parse().map_err(|_| bad("FRAME is a frame number"))?;
        let packet = packet
            .parse()
            .map_err(|_| bad("PACKET is a packet number within the frame"))?;
        let fault = match kind.split_once('=') {
            None => match kind {
                "drop" => Fault::Drop,
                "corrupt" => Fault::CorruptHeader,
                "swap" => Fault::SwapWithNext,
                "duplicate" => Fault::Duplicate,
                "slot-error" => Fault::SlotError,
                _ => return Err(bad(&format!("KIND is one of {FAULT_KINDS}"))),
            },
            Some(("truncate", bytes)) => Fault::Truncate(
                bytes
                    .parse()
                    .map_err(|_| bad("truncate=BYTES takes a byte count"))?,
            ),
            Some(_) => return Err(bad(&format!("KIND is one of {FAULT_KINDS}"))),
        };
        Ok(FaultAt {
            stream,
            frame,
            packet,
            fault,
        })
    }
}

/// How fast frames come.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pacing {
    /// One frame period per 1/30 s, like the sensor.
    RealTime,
    /// One frame period per poll.
    AsFastAsPossible,
}

#[derive(Clone, Debug)]
pub struct EmulatorOptions {
    pub serial: String,
    pub pacing: Pacing,
    pub faults: Vec<FaultAt>,
    /// The device disappears after sending this many frame periods.
    pub disconnect_after_frames: Option<u64>,
    /// Faults, the stall and the unplugging happen to the device as first plugged in only;
    /// once replugged (when its frame count starts again) it streams cleanly. What `run
    /// --fault/--stall/--unplug-after` mean: each happens once.
    pub one_shot: bool,
    /// Keep a copy of every frame sent, for tests that compare bit for bit.
    pub keep_sent_frames: bool,
    /// The stream stalls (nothing arrives) for this long before this frame period.
    pub stall: Option<(u64, Duration)>,
    /// At this frame period, one poll delivers this many frame periods at once, as a host
    /// that fell behind finds several frames completed when it next looks.
    pub backlog: Option<(u64, u32)>,
    /// While set, claiming the interface fails as busy, as when a killed process left the
    /// device claimed; a USB reset clears it. Shared, so it outlives one open handle.
    pub stale_claim: Option<Arc<std::sync::atomic::AtomicBool>>,
}

impl Default for EmulatorOptions {
    fn default() -> EmulatorOptions {
        EmulatorOptions {
            serial: "EMULATED00000001".to_string(),
            pacing: Pacing::AsFastAsPossible,
            faults: Vec::new(),
            disconnect_after_frames: None,
            one_shot: false,
            keep_sent_frames: false,
            stall: None,
            backlog: None,
            stale_claim: None,
        }
    }
}

/// A frame the emulator sent.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SentFrame {
    pub stream: StreamKind,
    pub index: u64,
    pub timestamp: u32,
    pub data: Vec<u8>,
}

/// What tests can observe of an emulator after the driver took it over.
#[derive(Debug, Default)]
struct Observed {
    params: HashMap<u16, u16>,
    sent: Vec<SentFrame>,
    commands_rejected: u64,
    resets: u64,
}

/// A handle on an emulator's observable state: registers, frames sent, commands refused.
#[derive(Clone, Debug, Default)]
pub struct EmulatorProbe(Arc<Mutex<Observed>>);

impl EmulatorProbe {
    fn lock(&self) -> std::sync::MutexGuard<'_, Observed> {
        // A panic while holding the lock cannot leave the counters inconsistent.
        self.0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// The value the driver last wrote to a camera parameter.
    pub fn param(&self, param: u16) -> Option<u16> {
        self.lock().params.get(&param).copied()
    }

    /// Frames sent so far (only with `keep_sent_frames`).
    pub fn sent_frames(&self) -> Vec<SentFrame> {
        self.lock().sent.clone()
    }

    /// USB resets the device received.
    pub fn resets(&self) -> u64 {
        self.lock().resets
    }

    /// Commands refused (NACK) or ignored (malformed).
    pub fn commands_rejected(&self) -> u64 {
        self.lock().commands_rejected
    }
}

pub struct EmulatedKinect {
    info: DeviceInfo,
    personality: Personality,
    supplier: Box<dyn FrameSupplier>,
    options: EmulatorOptions,
    claimed: bool,
    probe: EmulatorProbe,
    pending_reply: Option<Vec<u8>>,
    depth_iso: bool,
    video_iso: bool,
    frame_index: u64,
    depth_sequence: u8,
    video_sequence: u8,
    clock: u32,
    next_frame_at: Option<Instant>,
    disconnected: bool,
    /// End of a stall in progress.
    stalled_until: Option<Instant>,
    /// The bus slot this device sits in, and the plug generation it was opened under.
    plug: Option<(Plug, u64)>,
}

/// Whether a device is plugged in; each unplug starts a new generation, so handles opened
/// before it stay dead, as on real hardware.
#[derive(Clone, Debug, Default)]
pub struct Plug(Arc<Mutex<PlugState>>);

#[derive(Debug, Default)]
struct PlugState {
    present: bool,
    generation: u64,
}

impl Plug {
    pub fn plugged() -> Plug {
        let plug = Plug::default();
        plug.lock().present = true;
        plug
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, PlugState> {
        self.0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    pub fn is_present(&self) -> bool {
        self.lock().present
    }

    pub fn generation(&self) -> u64 {
        self.lock().generation
    }

    pub fn unplug(&self) {
        let mut state = self.lock();
        if state.present {
            state.present = false;
            state.generation += 1;
        }
    }

    pub fn replug(&self) {
        self.lock().present = true;
    }
}

impl EmulatedKinect {
    pub fn new(
        personality: Personality,
        supplier: Box<dyn FrameSupplier>,
        options: EmulatorOptions,
    ) -> EmulatedKinect {
        EmulatedKinect {
            info: DeviceInfo {
                vendor_id: VENDOR_MICROSOFT,
                product_id: personality.product_id,
                bcd_device: personality.bcd_device,
                serial: Some(options.serial.clone()),
                bus: 1,
                address: 1,
            },
            personality,
            supplier,
            options,
            claimed: false,
            probe: EmulatorProbe::default(),
            pending_reply: None,
            depth_iso: false,
            video_iso: false,
            frame_index: 0,
            depth_sequence: 0,
            video_sequence: 0,
            clock: 1_000_000,
            next_frame_at: None,
            disconnected: false,
            stalled_until: None,
            plug: None,
        }
    }

    /// Puts the device in a bus slot: it dies when the slot is unplugged, and unplugs the
    /// slot itself when `disconnect_after_frames` is reached.
    pub fn in_slot(mut self, plug: Plug) -> EmulatedKinect {
        let generation = plug.generation();
        if generation > 0 && self.options.one_shot {
            self.options.faults.clear();
            self.options.stall = None;
            self.options.disconnect_after_frames = None;
        }
        self.plug = Some((plug, generation));
        self
    }

    /// A handle to watch this emulator once the driver owns it.
    pub fn probe(&self) -> EmulatorProbe {
        self.probe.clone()
    }

    fn param(&self, param: u16) -> Option<u16> {
        self.probe.param(param)
    }

    fn check_alive(&self) -> Result<(), UsbError> {
        let unplugged = self.plug.as_ref().is_some_and(|(plug, generation)| {
            !plug.is_present() || plug.generation() != *generation
        });
        if self.disconnected || unplugged {
            Err(UsbError::NoDevice)
        } else {
            Ok(())
        }
    }

    fn handle_command(&mut self, packet: &[u8]) {
        let Ok((header, payload)) = protocol::parse_command(packet) else {
            // Garbage (bad magic, wrong length) gets no reply; the host times out.
            self.probe.lock().commands_rejected += 1;
            return;
        };
        let word = |i: usize| u16::from_le_bytes([payload[2 * i], payload[2 * i + 1]]);
        let (code, data): (u16, Vec<u8>) = match header.opcode {
            opcode::SET_PARAM if payload.len() == 4 => {
                self.probe.lock().params.insert(word(0), word(1));
                (status::OK, Vec::new())
            }
            opcode::GET_PARAM if payload.len() == 2 => match self.param(word(0)) {
                Some(v) => (status::OK, v.to_le_bytes().to_vec()),
                None => (status::BAD_PARAMS, Vec::new()),
            },
            opcode::SET_PARAM | opcode::GET_PARAM => (status::BAD_PARAMS, Vec::new()),
            op => match self.personality.reply(op, payload) {
                Some(reply) if reply.len() >= 2 => (
                    u16::from_le_bytes([reply[0], reply[1]]),
                    reply[2..].to_vec(),
                ),
                _ if op == opcode::ALGORITHM_PARAMS && payload.len() == 10 && word(0) == 0x41 => {
                    (status::OK, vec![0; 6])
                }
                _ if op == opcode::ALGORITHM_PARAMS => (status::BAD_PARAMS, Vec::new()),
                _ => (status::INVALID_COMMAND, Vec::new()),
            },
        };
        if code != status::OK {
            self.probe.lock().commands_rejected += 1;
        }
        self.pending_reply = Some(protocol::encode_reply(
            header.opcode,
            header.tag,
            code,
            &data,
        ));
    }

    fn depth_mode(&self) -> Option<DepthMode> {
        if !self.depth_iso || self.param(param::STREAM1_MODE) != Some(2) {
            return None;
        }
        let format = match self.param(param::DEPTH_FORMAT) {
            Some(3) => DepthFormat::Packed11,
            Some(2) => DepthFormat::Packed10,
            _ => return None,
        };
        Some(DepthMode {
            format,
            ..DepthMode::DEFAULT
        })
    }

    fn video_mode(&self) -> Option<VideoMode> {
        if !self.video_iso {
            return None;
        }
        let p = |k| self.param(k).unwrap_or(0);
        let (format, resolution) = match (p(param::STREAM0_MODE), p(param::IMAGE_FORMAT)) {
            (1, 0) if p(param::IMAGE_RESOLUTION) == 2 => (VideoFormat::BayerGrbg, Resolution::SXGA),
            (1, 0) => (VideoFormat::BayerGrbg, Resolution::VGA),
            (1, 5) => (VideoFormat::Uyvy, Resolution::VGA),
            (3, _) if p(param::IR_RESOLUTION) == 2 => (VideoFormat::Ir10Packed, Resolution::SXGA),
            (3, _) => (VideoFormat::Ir10Packed, Resolution::IR_VGA),
            _ => return None,
        };
        Some(VideoMode {
            format,
            resolution,
            fps: 30,
        })
    }

    /// Sends one frame period: a frame on every active stream.
    fn send_frame_period(&mut self, sink: &mut dyn FnMut(u8, IsoPacketStatus, &[u8])) -> usize {
        let index = self.frame_index;
        let mut count = 0;
        if let Some(mode) = self.depth_mode() {
            let data = self.supplier.depth(index, mode);
            let timestamp = self.clock;
            let layout = StreamLayout::new(StreamKind::Depth, data.len());
            self.depth_sequence = self.emit(
                layout,
                &data,
                self.depth_sequence,
                timestamp,
                index,
                ENDPOINT_DEPTH,
                sink,
                &mut count,
            );
            if self.options.keep_sent_frames {
                self.probe.lock().sent.push(SentFrame {
                    stream: StreamKind::Depth,
                    index,
                    timestamp,
                    data,
                });
            }
        }
        if let Some(mode) = self.video_mode() {
            let data = self.supplier.video(index, mode);
            // Colour lags depth by 13.5 ms in a real recording.
            let timestamp = self.clock.wrapping_add(810_559);
            let layout = StreamLayout::new(StreamKind::Video, data.len());
            self.video_sequence = self.emit(
                layout,
                &data,
                self.video_sequence,
                timestamp,
                index,
                ENDPOINT_VIDEO,
                sink,
                &mut count,
            );
            if self.options.keep_sent_frames {
                self.probe.lock().sent.push(SentFrame {
                    stream: StreamKind::Video,
                    index,
                    timestamp,
                    data,
                });
            }
        }
        self.frame_index += 1;
        self.clock = self.clock.wrapping_add(TICKS_PER_FRAME);
        if self
            .options
            .disconnect_after_frames
            .is_some_and(|n| self.frame_index >= n)
        {
            self.disconnected = true;
            if let Some((plug, _)) = &self.plug {
                plug.unplug();
            }
        }
        count
    }

    #[allow(clippy::too_many_arguments)]
    fn emit(
        &self,
        layout: StreamLayout,
        data: &[u8],
        sequence: u8,
        timestamp: u32,
        index: u64,
        endpoint: u8,
        sink: &mut dyn FnMut(u8, IsoPacketStatus, &[u8]),
        count: &mut usize,
    ) -> u8 {
        let mut packets: Vec<(IsoPacketStatus, Vec<u8>)> = Vec::with_capacity(layout.packets());
        let next = layout.packetize(data, sequence, timestamp, |p| {
            packets.push((IsoPacketStatus::Completed, p.to_vec()))
        });
        let faults = self
            .options
            .faults
            .iter()
            .filter(|f| f.stream == layout.stream && f.frame == index);
        // Apply from the last packet back so indices stay meaningful.
        let mut faults: Vec<&FaultAt> = faults.collect();
        faults.sort_by_key(|f| std::cmp::Reverse(f.packet));
        for f in faults {
            if f.packet >= packets.len() {
                continue;
            }
            match f.fault {
                Fault::Drop => {
                    packets.remove(f.packet);
                }
                Fault::CorruptHeader => packets[f.packet].1[0] ^= 0xFF,
                Fault::Truncate(n) => packets[f.packet].1.truncate(n.max(1)),
                Fault::SwapWithNext if f.packet + 1 < packets.len() => {
                    packets.swap(f.packet, f.packet + 1)
                }
                Fault::SwapWithNext => {}
                Fault::Duplicate => {
                    let copy = packets[f.packet].clone();
                    packets.insert(f.packet + 1, copy);
                }
                Fault::SlotError => packets[f.packet].0 = IsoPacketStatus::Error,
            }
        }
        for (status, packet) in &packets {
            debug_assert!(packet.len() <= HEADER_BYTES + layout.stream.payload());
            sink(endpoint, *status, packet);
            *count += 1;
        }
        next
    }
}

impl UsbDevice for EmulatedKinect {
    fn info(&self) -> &DeviceInfo {
        &self.info
    }

    fn claim_interface(&mut self, interface: u8) -> Result<(), UsbError> {
        self.check_alive()?;
        if interface != 0 {
            return Err(UsbError::Other(format!("no interface {interface}")));
        }
        let stale =
            |f: &Arc<std::sync::atomic::AtomicBool>| f.load(std::sync::atomic::Ordering::Acquire);
        if self.options.stale_claim.as_ref().is_some_and(stale) {
            return Err(UsbError::Busy);
        }
        self.claimed = true;
        Ok(())
    }

    fn set_alt_setting(&mut self, _interface: u8, alt_setting: u8) -> Result<(), UsbError> {
        self.check_alive()?;
        // Kinect for Windows streams on alt setting 1; the Xbox models have only 0.
        let k4w = self.info.product_id == crate::usb::transport::PRODUCT_CAMERA_K4W;
        match alt_setting {
            0 => Ok(()),
            1 if k4w => Ok(()),
            _ => Err(UsbError::Other(format!("no alt setting {alt_setting}"))),
        }
    }

    fn control_out(
        &mut self,
        setup: ControlSetup,
        data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.check_alive()?;
        if (setup.request_type, setup.request) != (0x40, 0) {
            return Err(UsbError::Pipe);
        }
        self.handle_command(data);
        Ok(data.len())
    }

    fn control_in(
        &mut self,
        setup: ControlSetup,
        buffer: &mut [u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.check_alive()?;
        if (setup.request_type, setup.request) != (0xC0, 0) {
            return Err(UsbError::Pipe);
        }
        match self.pending_reply.take() {
            Some(reply) => {
                let n = reply.len().min(buffer.len());
                buffer[..n].copy_from_slice(&reply[..n]);
                Ok(n)
            }
            None => Ok(0),
        }
    }

    fn reset(&mut self) -> Result<(), UsbError> {
        self.check_alive()?;
        self.probe.lock().resets += 1;
        if let Some(flag) = &self.options.stale_claim {
            flag.store(false, std::sync::atomic::Ordering::Release);
        }
        self.claimed = false;
        self.depth_iso = false;
        self.video_iso = false;
        self.pending_reply = None;
        Ok(())
    }

    fn start_iso(&mut self, endpoint: u8, _config: IsoConfig) -> Result<(), UsbError> {
        self.check_alive()?;
        if !self.claimed {
            return Err(UsbError::Other("interface 0 not claimed".into()));
        }
        match endpoint {
            ENDPOINT_DEPTH => self.depth_iso = true,
            ENDPOINT_VIDEO => self.video_iso = true,
            _ => return Err(UsbError::Other(format!("no iso endpoint 0x{endpoint:02x}"))),
        }
        Ok(())
    }

    fn stop_iso(&mut self, endpoint: u8) -> Result<(), UsbError> {
        match endpoint {
            ENDPOINT_DEPTH => self.depth_iso = false,
            ENDPOINT_VIDEO => self.video_iso = false,
            _ => {}
        }
        Ok(())
    }

    fn poll_iso(
        &mut self,
        timeout: Duration,
        sink: &mut dyn FnMut(u8, IsoPacketStatus, &[u8]),
    ) -> Result<usize, UsbError> {
        self.check_alive()?;
        if self.depth_mode().is_none() && self.video_mode().is_none() {
            std::thread::sleep(timeout.min(Duration::from_millis(5)));
            return Ok(0);
        }
        if let Some((frame, length)) = self.options.stall {
            if frame == self.frame_index && self.stalled_until.is_none() {
                self.stalled_until = Some(Instant::now() + length);
            }
        }
        if let Some(until) = self.stalled_until {
            let now = Instant::now();
            if now < until {
                std::thread::sleep(timeout.min(until - now));
                return Ok(0);
            }
            // Stalled once; the same frame index must not stall again.
            self.options.stall = None;
            self.stalled_until = None;
        }
        if self.options.pacing == Pacing::RealTime {
            let now = Instant::now();
            let due = *self.next_frame_at.get_or_insert(now);
            if due > now + timeout {
                std::thread::sleep(timeout);
                return Ok(0);
            }
            std::thread::sleep(due.saturating_duration_since(now));
            self.next_frame_at = Some(due + Duration::from_secs(1) / 30);
        }
        let periods = match self.options.backlog {
            Some((frame, periods)) if frame == self.frame_index => {
                self.options.backlog = None;
                periods.max(1)
            }
            _ => 1,
        };
        Ok((0..periods).map(|_| self.send_frame_period(sink)).sum())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_personality_answers_the_calibration_reads_with_real_bytes() {
        let p = Personality::xbox_1414_2010();
        let reg = p
            .reply(0x16, &[0x40, 0, 0, 0, 1, 0, 0x1e, 0, 0, 0])
            .unwrap();
        assert_eq!(reg.len(), 118);
        let shift = p.reply(0x16, &[0, 0, 0, 0, 1, 0, 0x1e, 0, 0, 0]).unwrap();
        assert_eq!(shift, &[0, 0, 200, 0]);
        assert_eq!(p.reply(0x04, &[0, 0]).unwrap().len(), 322);
    }
}
