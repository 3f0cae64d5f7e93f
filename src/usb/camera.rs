//! The Kinect camera driver over a [`UsbDevice`]: command exchange with finite timeouts and
//! bounded retries, register writes, calibration readout, the start/stop sequences of each
//! stream mode, and reassembled frames from the iso endpoints.

use std::thread;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::calib::device::{
    parse_const_shift, CalibrationReadError, DeviceCalibration, PadInfo, RegistrationInfo,
    ZeroPlaneInfo,
};
use crate::frame::{DepthFormat, DepthMode, Resolution, VideoFormat, VideoMode};
use crate::usb::iso::{AssemblerStats, DamagePolicy, FrameAssembler, StreamKind, StreamLayout};
use crate::usb::protocol::{self, opcode, PacketError, REPLY_BUFFER_BYTES};
use crate::usb::transport::{
    ControlSetup, IsoConfig, IsoPacketStatus, UsbDevice, UsbError, BCD_DEVICE_1414, ENDPOINT_DEPTH,
    ENDPOINT_VIDEO, PRODUCT_CAMERA_K4W,
};

const COMMAND_OUT: ControlSetup = ControlSetup {
    request_type: 0x40,
    request: 0,
    value: 0,
    index: 0,
};
const REPLY_IN: ControlSetup = ControlSetup {
    request_type: 0xC0,
    request: 0,
    value: 0,
    index: 0,
};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Camera parameters (names from the PrimeSense protocol).
pub mod param {
    pub const STREAM0_MODE: u16 = 0x05;
    pub const STREAM1_MODE: u16 = 0x06;
    pub const IMAGE_FORMAT: u16 = 0x0C;
    pub const IMAGE_RESOLUTION: u16 = 0x0D;
    pub const IMAGE_FPS: u16 = 0x0E;
    pub const DEPTH_FORMAT: u16 = 0x12;
    pub const DEPTH_RESOLUTION: u16 = 0x13;
    pub const DEPTH_FPS: u16 = 0x14;
    pub const PROJECTOR_INTENSITY: u16 = 0x15;
    pub const DEPTH_MIRROR: u16 = 0x17;
    pub const IR_FORMAT: u16 = 0x19;
    pub const IR_RESOLUTION: u16 = 0x1A;
    pub const IR_FPS: u16 = 0x1B;
    pub const IMAGE_MIRROR: u16 = 0x47;
    pub const IR_MIRROR: u16 = 0x48;
    /// Writing 0 stops the firmware power-cycling the projector when it loses the pattern.
    pub const PROJECTOR_AUTO_CYCLE: u16 = 0x105;
}

/// Which Kinect this is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Model {
    Xbox1414,
    Xbox1473,
    KinectForWindows,
}

#[derive(Debug, Error)]
pub enum CameraError {
    #[error("USB: {0}")]
    Usb(#[from] UsbError),
    #[error("camera protocol: {0}")]
    Protocol(#[from] PacketError),
    #[error("camera refused opcode 0x{opcode:02x} with status {status}")]
    Nack { opcode: u16, status: u16 },
    #[error("no reply to opcode 0x{opcode:02x} within {waited:?} ({attempts} attempts)")]
    NoReply {
        opcode: u16,
        waited: Duration,
        attempts: u32,
    },
    #[error("SET_PARAM 0x{param:03x} reply carried {bytes} data bytes, expected none")]
    SetParamReply { param: u16, bytes: usize },
    #[error("device calibration: {0}")]
    Calibration(#[from] CalibrationReadError),
    #[error("{0}")]
    Mode(String),
}

/// Timeouts and retries of the command exchange.
#[derive(Clone, Copy, Debug)]
pub struct CommandTiming {
    /// Per control transfer.
    pub transfer: Duration,
    /// How long to keep polling for a reply before resending the command.
    pub reply: Duration,
    /// Pause between reply polls.
    pub poll_interval: Duration,
    /// How often a command is sent before giving up.
    pub attempts: u32,
}

impl Default for CommandTiming {
    fn default() -> CommandTiming {
        CommandTiming {
            transfer: Duration::from_millis(500),
            reply: Duration::from_millis(500),
            poll_interval: Duration::from_millis(1),
            attempts: 3,
        }
    }
}

/// A frame as the driver reassembled it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StreamFrame {
    pub stream: StreamKind,
    pub data: Vec<u8>,
    pub timestamp: u32,
    /// Set only when damaged frames are delivered marked.
    pub damaged: bool,
}

/// A frame as the driver reassembled it, borrowed from the reassembly buffer for the
/// duration of a [`Camera::poll_frames_with`] callback.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AssembledFrame<'a> {
    pub stream: StreamKind,
    pub data: &'a [u8],
    pub timestamp: u32,
    /// Set only when damaged frames are delivered marked.
    pub damaged: bool,
}

impl AssembledFrame<'_> {
    /// An owned copy.
    pub fn to_stream_frame(&self) -> StreamFrame {
        StreamFrame {
            stream: self.stream,
            data: self.data.to_vec(),
            timestamp: self.timestamp,
            damaged: self.damaged,
        }
    }
}

/// An opened Kinect camera.
pub struct Camera {
    device: Box<dyn UsbDevice>,
    model: Model,
    tag: u16,
    timing: CommandTiming,
    policy: DamagePolicy,
    depth: Option<(DepthMode, FrameAssembler)>,
    video: Option<(VideoMode, FrameAssembler)>,
    iso_errors: u64,
}

impl Camera {
    /// Claims the camera interface (and, on Kinect for Windows, selects alt setting 1).
    pub fn open(mut device: Box<dyn UsbDevice>) -> Result<Camera, CameraError> {
        let info = device.info().clone();
        let model = if info.product_id == PRODUCT_CAMERA_K4W {
            Model::KinectForWindows
        } else if info.bcd_device == BCD_DEVICE_1414 {
            Model::Xbox1414
        } else {
            Model::Xbox1473
        };
        device.claim_interface(0)?;
        if model == Model::KinectForWindows {
            device.set_alt_setting(0, 1)?;
        }
        Ok(Camera {
            device,
            model,
            tag: 0,
            timing: CommandTiming::default(),
            policy: DamagePolicy::Drop,
            depth: None,
            video: None,
            iso_errors: 0,
        })
    }

    pub fn model(&self) -> Model {
        self.model
    }

    pub fn set_timing(&mut self, timing: CommandTiming) {
        self.timing = timing;
    }

    /// Whether damaged frames are dropped (default) or delivered marked.
    pub fn set_damage_policy(&mut self, policy: DamagePolicy) {
        self.policy = policy;
    }

    /// Sends a command and returns the reply data after the status word. A reply length of
    /// 0 means "not ready"; 512 is a bogus length some xHCI controllers report (libfreenect
    /// #311); both are polled again, within finite timeouts, and the command is resent a
    /// bounded number of times.
    pub fn command(&mut self, op: u16, words: &[u16]) -> Result<Vec<u8>, CameraError> {
        let packet = protocol::encode_command(op, self.tag, words)?;
        tracing::trace!("camera command {}", hex(&packet));
        let started = Instant::now();
        let mut buffer = [0u8; REPLY_BUFFER_BYTES];
        for _ in 0..self.timing.attempts {
            match self
                .device
                .control_out(COMMAND_OUT, &packet, self.timing.transfer)
            {
                Ok(_) => {}
                Err(UsbError::Timeout | UsbError::Pipe) => continue,
                Err(e) => return Err(e.into()),
            }
            let deadline = Instant::now() + self.timing.reply;
            loop {
                let n = match self
                    .device
                    .control_in(REPLY_IN, &mut buffer, self.timing.transfer)
                {
                    Ok(n) => n,
                    Err(UsbError::Timeout | UsbError::Pipe) => 0,
                    Err(e) => return Err(e.into()),
                };
                if n != 0 && n != REPLY_BUFFER_BYTES {
                    tracing::trace!("camera reply {}", hex(&buffer[..n]));
                    let reply = protocol::parse_reply(&buffer[..n], op, self.tag)?;
                    self.tag = self.tag.wrapping_add(1);
                    if reply.status != protocol::status::OK {
                        return Err(CameraError::Nack {
                            opcode: op,
                            status: reply.status,
                        });
                    }
                    return Ok(reply.data);
                }
                if Instant::now() >= deadline {
                    break;
                }
                thread::sleep(self.timing.poll_interval);
            }
        }
        Err(CameraError::NoReply {
            opcode: op,
            waited: started.elapsed(),
            attempts: self.timing.attempts,
        })
    }

    /// Writes a camera parameter.
    pub fn set_param(&mut self, param: u16, value: u16) -> Result<(), CameraError> {
        let data = self.command(opcode::SET_PARAM, &[param, value])?;
        if !data.is_empty() {
            return Err(CameraError::SetParamReply {
                param,
                bytes: data.len(),
            });
        }
        Ok(())
    }

    fn algorithm_params(&mut self, id: u16) -> Result<Vec<u8>, CameraError> {
        // Parameter id, format 0, resolution 1 (VGA), 30 fps, offset 0 (libfreenect's query).
        self.command(opcode::ALGORITHM_PARAMS, &[id, 0, 1, 30, 0])
    }

    /// Reads the calibration stored in the camera, as libfreenect does at open.
    pub fn read_calibration(&mut self) -> Result<DeviceCalibration, CameraError> {
        let registration = RegistrationInfo::parse(&self.algorithm_params(0x40)?)?;
        let pad = PadInfo::parse(&self.algorithm_params(0x41)?)?;
        let const_shift = parse_const_shift(&self.algorithm_params(0x00)?)?;
        let fixed = self.command(opcode::GET_FIXED_PARAMS, &[0])?;
        let zero_plane = ZeroPlaneInfo::parse_fixed_params(&fixed)?;
        Ok(DeviceCalibration {
            registration,
            pad,
            const_shift,
            zero_plane,
        })
    }

    /// The reply words of GET_VERSION (firmware and chip versions; their exact layout is not
    /// established, so they are kept as the device sent them).
    pub fn version_words(&mut self) -> Result<Vec<u16>, CameraError> {
        let data = self.command(opcode::GET_VERSION, &[])?;
        Ok(data
            .chunks_exact(2)
            .map(|w| u16::from_le_bytes([w[0], w[1]]))
            .collect())
    }

    /// IR projector intensity, 1..=50 (libfreenect's range; the firmware's default is 30).
    pub fn set_projector_intensity(&mut self, level: u16) -> Result<(), CameraError> {
        if !(1..=50).contains(&level) {
            return Err(CameraError::Mode(format!(
                "projector intensity {level} is outside 1..=50"
            )));
        }
        self.set_param(param::PROJECTOR_INTENSITY, level)
    }

    /// Mirrors a stream horizontally in the sensor.
    pub fn set_mirror(&mut self, stream: StreamKind, mirrored: bool) -> Result<(), CameraError> {
        let p = match (stream, &self.video) {
            (StreamKind::Depth, _) => param::DEPTH_MIRROR,
            (StreamKind::Video, Some((mode, _))) if mode.format == VideoFormat::Ir10Packed => {
                param::IR_MIRROR
            }
            (StreamKind::Video, _) => param::IMAGE_MIRROR,
        };
        self.set_param(p, u16::from(mirrored))
    }

    /// Starts the depth stream (640×480 at 30 fps, 11- or 10-bit packed).
    pub fn start_depth(&mut self, mode: DepthMode) -> Result<(), CameraError> {
        let format = match mode.format {
            DepthFormat::Packed11 => 3,
            DepthFormat::Packed10 => 2,
            DepthFormat::Unpacked11
            | DepthFormat::Unpacked10
            | DepthFormat::MetricU16 { .. }
            | DepthFormat::MetricF32 => {
                return Err(CameraError::Mode(
                    "the sensor sends packed disparity; unpacking is done on the host".into(),
                ))
            }
        };
        if mode.resolution != Resolution::VGA || mode.fps != 30 {
            return Err(CameraError::Mode(format!(
                "depth is only 640x480 at 30 fps, not {} at {}",
                mode.resolution, mode.fps
            )));
        }
        if self.depth.is_some() {
            return Err(CameraError::Mode("depth is already streaming".into()));
        }
        if let Some((video, _)) = &self.video {
            if video.format == VideoFormat::Ir10Packed && video.resolution == Resolution::SXGA {
                return Err(CameraError::Mode("1280x1024 IR excludes depth".into()));
            }
        }
        // Transfers are submitted before the writes, as libfreenect does.
        self.device.start_iso(ENDPOINT_DEPTH, IsoConfig::DEFAULT)?;
        let layout = StreamLayout::new(StreamKind::Depth, mode.frame_bytes());
        self.depth = Some((mode, FrameAssembler::new(layout, self.policy)));
        for (p, v) in [
            (param::PROJECTOR_AUTO_CYCLE, 0),
            (param::STREAM1_MODE, 0),
            (param::DEPTH_FORMAT, format),
            (param::DEPTH_RESOLUTION, 1),
            (param::DEPTH_FPS, 30),
            (param::STREAM1_MODE, 2),
            (param::DEPTH_MIRROR, 0),
        ] {
            self.set_param(p, v)?;
        }
        Ok(())
    }

    pub fn stop_depth(&mut self) -> Result<(), CameraError> {
        if let Some((_, mut assembler)) = self.depth.take() {
            assembler.reset();
            self.set_param(param::STREAM1_MODE, 0)?;
            self.device.stop_iso(ENDPOINT_DEPTH)?;
        }
        Ok(())
    }

    /// The register writes that select a video mode, or why the sensor has no such mode.
    pub fn video_mode_writes(mode: VideoMode) -> Result<Vec<(u16, u16)>, CameraError> {
        use VideoFormat::*;
        let vga = Resolution::VGA;
        let writes = match (mode.format, mode.resolution, mode.fps) {
            (BayerGrbg, r, 30) if r == vga => {
                vec![(0x0C, 0), (0x0D, 1), (0x0E, 30), (0x05, 1), (0x47, 0)]
            }
            (BayerGrbg, r, 15) if r == Resolution::SXGA => {
                vec![(0x0C, 0), (0x0D, 2), (0x0E, 15), (0x05, 1), (0x47, 0)]
            }
            (Uyvy, r, 15) if r == vga => {
                vec![(0x0C, 5), (0x0D, 1), (0x0E, 15), (0x05, 1), (0x47, 0)]
            }
            (Ir10Packed, r, 30) if r == Resolution::IR_VGA => {
                vec![
                    (0x19, 0),
                    (0x1A, 1),
                    (0x1B, 30),
                    (0x105, 0),
                    (0x05, 3),
                    (0x48, 0),
                ]
            }
            (Ir10Packed, r, 15) if r == Resolution::SXGA => vec![
                // Firmware quirk: cycle the depth stream once before high-resolution IR.
                (0x13, 1),
                (0x14, 30),
                (0x06, 2),
                (0x06, 0),
                (0x19, 0),
                (0x1A, 2),
                (0x1B, 15),
                (0x105, 0),
                (0x05, 3),
                (0x48, 0),
            ],
            _ => {
                return Err(CameraError::Mode(format!(
                    "the sensor has no {:?} {} at {} fps video mode",
                    mode.format, mode.resolution, mode.fps
                )))
            }
        };
        Ok(writes)
    }

    /// Starts the video stream in one of the sensor's modes.
    pub fn start_video(&mut self, mode: VideoMode) -> Result<(), CameraError> {
        let writes = Camera::video_mode_writes(mode)?;
        if self.video.is_some() {
            return Err(CameraError::Mode(
                "video is already streaming (colour and IR share one endpoint)".into(),
            ));
        }
        let hires_ir =
            mode.format == VideoFormat::Ir10Packed && mode.resolution == Resolution::SXGA;
        if hires_ir && self.depth.is_some() {
            return Err(CameraError::Mode(
                "1280x1024 IR cannot run while depth streams (stream it alone: kinectd run --depth-mode off)".into(),
            ));
        }
        self.device.start_iso(ENDPOINT_VIDEO, IsoConfig::DEFAULT)?;
        let layout = StreamLayout::new(StreamKind::Video, mode.frame_bytes());
        self.video = Some((mode, FrameAssembler::new(layout, self.policy)));
        for (p, v) in writes {
            self.set_param(p, v)?;
        }
        Ok(())
    }

    pub fn stop_video(&mut self) -> Result<(), CameraError> {
        if let Some((_, mut assembler)) = self.video.take() {
            assembler.reset();
            self.set_param(param::STREAM0_MODE, 0)?;
            self.device.stop_iso(ENDPOINT_VIDEO)?;
        }
        Ok(())
    }

    /// Waits up to `timeout` for iso packets and returns the frames they completed.
    pub fn poll_frames(&mut self, timeout: Duration) -> Result<Vec<StreamFrame>, CameraError> {
        let mut frames = Vec::new();
        self.poll_frames_with(timeout, &mut |frame| frames.push(frame.to_stream_frame()))?;
        Ok(frames)
    }

    /// Waits up to `timeout` for iso packets and hands each frame they complete to `sink`,
    /// in arrival order, straight from the reassembly buffer (no copy, no allocation).
    pub fn poll_frames_with(
        &mut self,
        timeout: Duration,
        sink: &mut dyn FnMut(AssembledFrame<'_>),
    ) -> Result<(), CameraError> {
        let (depth, video, iso_errors) = (&mut self.depth, &mut self.video, &mut self.iso_errors);
        self.device
            .poll_iso(timeout, &mut |endpoint, status, data| {
                let assembler = match endpoint {
                    ENDPOINT_DEPTH => depth.as_mut().map(|(_, a)| a),
                    ENDPOINT_VIDEO => video.as_mut().map(|(_, a)| a),
                    _ => None,
                };
                let Some(assembler) = assembler else {
                    return;
                };
                if status == IsoPacketStatus::Error {
                    *iso_errors += 1;
                    // An unusable slot is a lost packet; feeding nothing lets the sequence check
                    // catch the gap.
                    return;
                }
                if data.is_empty() {
                    return;
                }
                let stream = assembler.layout().stream;
                let dropped_before = assembler.stats().frames_dropped;
                let completed = assembler.push(data).map(|frame| AssembledFrame {
                    stream,
                    data: frame.data,
                    timestamp: frame.timestamp,
                    damaged: frame.damage.is_some(),
                });
                if let Some(frame) = completed {
                    sink(frame);
                }
                if assembler.stats().frames_dropped != dropped_before {
                    tracing::debug!("{stream:?} frame dropped: {:?}", assembler.stats());
                }
            })?;
        Ok(())
    }

    /// Counts frames half-received as dropped (the device vanished mid-frame).
    pub fn abandon_frames_in_progress(&mut self) {
        for assembler in [
            self.depth.as_mut().map(|(_, a)| a),
            self.video.as_mut().map(|(_, a)| a),
        ]
        .into_iter()
        .flatten()
        {
            assembler.reset();
        }
    }

    /// Reassembly counters of the depth and video streams (zero when not streaming).
    pub fn stream_stats(&self) -> (AssemblerStats, AssemblerStats) {
        (
            self.depth
                .as_ref()
                .map(|(_, a)| a.stats())
                .unwrap_or_default(),
            self.video
                .as_ref()
                .map(|(_, a)| a.stats())
                .unwrap_or_default(),
        )
    }

    /// Iso packet slots the host controller reported as failed.
    pub fn iso_errors(&self) -> u64 {
        self.iso_errors
    }
}
