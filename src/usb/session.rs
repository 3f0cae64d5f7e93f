//! Finding Kinects on a bus, choosing one by index or serial, and keeping a streaming session
//! alive across unplugging: a vanished device is reported, and when a device with the same
//! serial comes back it is reopened, re-initialised and streams again.

use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;

use crate::calib::device::DeviceCalibration;
use crate::frame::{DepthMode, VideoMode};
use crate::usb::audio::{AudioError, AudioMotor, PRODUCTS_AUDIO};
use crate::usb::camera::{AssembledFrame, Camera, CameraError, Model, StreamFrame};
use crate::usb::iso::{AssemblerStats, DamagePolicy};
use crate::usb::motor::LedMode;
use crate::usb::transport::{DeviceInfo, UsbBus, UsbError, BCD_DEVICE_1414, PRODUCT_CAMERA_K4W};

/// Which Kinect to use.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeviceSelector {
    First,
    Index(usize),
    Serial(String),
}

impl FromStr for DeviceSelector {
    type Err = std::convert::Infallible;

    /// "" → the first, a small number → by index, anything else → by serial.
    fn from_str(s: &str) -> Result<DeviceSelector, Self::Err> {
        Ok(match s {
            "" => DeviceSelector::First,
            s if s.len() <= 3 && s.bytes().all(|b| b.is_ascii_digit()) => {
                DeviceSelector::Index(s.parse().unwrap_or(0))
            }
            s => DeviceSelector::Serial(s.to_string()),
        })
    }
}

/// An attached Kinect as enumeration shows it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KinectInfo {
    pub serial: String,
    pub model: Model,
    pub bus: u8,
    pub address: u8,
    pub device: DeviceInfo,
}

fn model_of(d: &DeviceInfo) -> Model {
    if d.product_id == PRODUCT_CAMERA_K4W {
        Model::KinectForWindows
    } else if d.bcd_device == BCD_DEVICE_1414 {
        Model::Xbox1414
    } else {
        Model::Xbox1473
    }
}

/// The serial a 1473's camera reports instead of its own.
const BLANK_SERIAL: &str = "0000000000000000";

/// The audio device belonging to a camera: the one on the same bus, else the only one.
/// (libfreenect also matches the parent hub, which enumeration here does not expose.)
fn sibling_audio<'a>(devices: &'a [DeviceInfo], camera: &DeviceInfo) -> Option<&'a DeviceInfo> {
    let audio: Vec<&DeviceInfo> = devices
        .iter()
        .filter(|d| PRODUCTS_AUDIO.contains(&d.product_id))
        .collect();
    let same_bus: Vec<&DeviceInfo> = audio
        .iter()
        .copied()
        .filter(|d| d.bus == camera.bus)
        .collect();
    match (same_bus.as_slice(), audio.as_slice()) {
        ([one], _) => Some(one),
        (_, [only]) => Some(only),
        _ => None,
    }
}

/// Every Kinect camera on the bus, in enumeration order. A 1473 or Kinect for Windows camera
/// whose serial reads all zeros is named by its audio device's serial, as libfreenect does.
pub fn list_kinects(bus: &dyn UsbBus) -> Result<Vec<KinectInfo>, UsbError> {
    let devices = bus.devices()?;
    Ok(devices
        .iter()
        .filter(|d| d.is_kinect_camera())
        .map(|d| {
            let own = d.serial.clone().filter(|s| s != BLANK_SERIAL);
            let serial = own
                .or_else(|| sibling_audio(&devices, d).and_then(|a| a.serial.clone()))
                .unwrap_or_else(|| "unknown".to_string());
            KinectInfo {
                serial,
                model: model_of(d),
                bus: d.bus,
                address: d.address,
                device: d.clone(),
            }
        })
        .collect())
}

/// Models 1473 and Kinect for Windows re-enumerate or die about 30 s after open unless their
/// audio device is reset and sent an LED command first (libfreenect #340, PR #361). Failures
/// are logged, not fatal: the camera may still work.
fn keep_alive(bus: &dyn UsbBus, camera: &DeviceInfo) {
    let Ok(devices) = bus.devices() else { return };
    let Some(audio) = sibling_audio(&devices, camera) else {
        tracing::warn!("no audio device found next to the camera; it may stop after ~30 s");
        return;
    };
    let result = bus
        .open(audio)
        .and_then(|mut d| d.reset())
        .map_err(AudioError::from)
        .and_then(|()| {
            let mut motor = AudioMotor::open(bus.open(audio)?)?;
            // The bootloader does not answer, but the command still keeps the device alive.
            match motor.set_led(LedMode::Green) {
                Err(AudioError::Usb(UsbError::Timeout)) | Ok(()) => Ok(()),
                Err(e) => Err(e),
            }
        });
    if let Err(e) = result {
        tracing::warn!("keep-alive through the audio device failed: {e}");
    }
}

#[derive(Debug, Error)]
pub enum KinectSessionError {
    #[error("no Kinect found{}", if .attached.is_empty() { String::new() } else { format!(" matching the selection (attached: {})", .attached.join(", ")) })]
    NotFound { attached: Vec<String> },
    #[error("USB: {0}")]
    Usb(#[from] UsbError),
    #[error(transparent)]
    Camera(#[from] CameraError),
}

/// Picks the device a selector means.
pub fn select(
    bus: &dyn UsbBus,
    selector: &DeviceSelector,
) -> Result<KinectInfo, KinectSessionError> {
    let kinects = list_kinects(bus)?;
    let found = match selector {
        DeviceSelector::First => kinects.first(),
        DeviceSelector::Index(i) => kinects.get(*i),
        DeviceSelector::Serial(s) => kinects.iter().find(|k| k.serial == *s),
    };
    found.cloned().ok_or_else(|| KinectSessionError::NotFound {
        attached: kinects.iter().map(|k| k.serial.clone()).collect(),
    })
}

/// What to stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StreamConfig {
    pub depth: Option<DepthMode>,
    pub video: Option<VideoMode>,
    pub damage: DamagePolicy,
}

impl Default for StreamConfig {
    fn default() -> StreamConfig {
        StreamConfig {
            depth: Some(DepthMode::DEFAULT),
            video: Some(VideoMode::DEFAULT),
            damage: DamagePolicy::Drop,
        }
    }
}

/// Things that happened to a session, for logs and the status channel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SessionEvent {
    Lost { serial: String, reason: String },
    Reopened { serial: String },
}

/// A device streaming with the given configuration, reopened after it vanishes.
pub struct KinectSession {
    bus: Arc<dyn UsbBus + Send + Sync>,
    serial: String,
    config: StreamConfig,
    camera: Option<Camera>,
    calibration: DeviceCalibration,
    model: Model,
    /// GET_VERSION reply words, empty when the camera did not answer it.
    firmware: Vec<u16>,
    events: Vec<SessionEvent>,
    /// Reassembly counters of cameras that are gone.
    past_stats: (AssemblerStats, AssemblerStats),
}

/// Opens the device; one left claimed by a killed process is reset and opened again.
fn open_device(
    bus: &dyn UsbBus,
    device: &DeviceInfo,
) -> Result<Box<dyn crate::usb::transport::UsbDevice>, CameraError> {
    let mut handle = bus.open(device)?;
    match handle.claim_interface(0) {
        Err(UsbError::Busy) => {
            tracing::warn!("Kinect {} is busy; resetting it", device.label());
            handle.reset()?;
            drop(handle);
            // A reset device may re-enumerate at a new address: find it again by serial.
            let again = match &device.serial {
                Some(serial) => select(bus, &DeviceSelector::Serial(serial.clone()))
                    .map(|k| k.device)
                    .unwrap_or_else(|_| device.clone()),
                None => device.clone(),
            };
            Ok(bus.open(&again)?)
        }
        Err(e) => Err(e.into()),
        Ok(()) => Ok(handle),
    }
}

fn start(
    bus: &dyn UsbBus,
    device: &DeviceInfo,
    config: StreamConfig,
) -> Result<(Camera, DeviceCalibration, Vec<u16>), CameraError> {
    if model_of(device) != Model::Xbox1414 {
        keep_alive(bus, device);
    }
    let mut camera = Camera::open(open_device(bus, device)?)?;
    camera.set_damage_policy(config.damage);
    let calibration = camera.read_calibration()?;
    let firmware = camera.version_words().unwrap_or_else(|e| {
        tracing::warn!("Kinect {}: no firmware version ({e})", device.label());
        Vec::new()
    });
    if let Some(mode) = config.depth {
        camera.start_depth(mode)?;
    }
    if let Some(mode) = config.video {
        camera.start_video(mode)?;
    }
    Ok((camera, calibration, firmware))
}

impl KinectSession {
    pub fn open(
        bus: Arc<dyn UsbBus + Send + Sync>,
        selector: &DeviceSelector,
        config: StreamConfig,
    ) -> Result<KinectSession, KinectSessionError> {
        let info = select(bus.as_ref(), selector)?;
        let (camera, calibration, firmware) = start(bus.as_ref(), &info.device, config)?;
        Ok(KinectSession {
            bus,
            serial: info.serial,
            config,
            camera: Some(camera),
            calibration,
            model: info.model,
            firmware,
            events: Vec::new(),
            past_stats: Default::default(),
        })
    }

    pub fn serial(&self) -> &str {
        &self.serial
    }

    pub fn model(&self) -> Model {
        self.model
    }

    /// The camera's GET_VERSION words as read at open.
    pub fn firmware(&self) -> &[u16] {
        &self.firmware
    }

    pub fn calibration(&self) -> &DeviceCalibration {
        &self.calibration
    }

    /// Opens this Kinect's head (motor, LED, accelerometer): its motor device (1414) or its
    /// audio device (1473, Kinect for Windows).
    pub fn open_head(&self) -> Result<crate::usb::head::Head, crate::usb::head::HeadError> {
        let kinects = list_kinects(self.bus.as_ref())?;
        let camera = kinects
            .iter()
            .find(|k| k.serial == self.serial)
            .ok_or(crate::usb::head::HeadError::Usb(UsbError::NoDevice))?;
        crate::usb::head::Head::open_beside(self.bus.as_ref(), &camera.device)
    }

    pub fn is_connected(&self) -> bool {
        self.camera.is_some()
    }

    pub fn events(&self) -> &[SessionEvent] {
        &self.events
    }

    /// Reassembly counters over the whole session, across reconnections.
    pub fn stream_stats(&self) -> (AssemblerStats, AssemblerStats) {
        let (d, v) = self
            .camera
            .as_ref()
            .map(Camera::stream_stats)
            .unwrap_or_default();
        (self.past_stats.0 + d, self.past_stats.1 + v)
    }

    /// Frames that arrived within `timeout`. While the device is gone this returns no frames
    /// and looks for it again; errors other than a vanished device are returned.
    pub fn poll(&mut self, timeout: Duration) -> Result<Vec<StreamFrame>, KinectSessionError> {
        let mut frames = Vec::new();
        self.poll_with(timeout, &mut |frame| frames.push(frame.to_stream_frame()))?;
        Ok(frames)
    }

    /// As [`KinectSession::poll`], handing each frame to `sink` borrowed from the driver's
    /// reassembly buffer instead of returning copies.
    pub fn poll_with(
        &mut self,
        timeout: Duration,
        sink: &mut dyn FnMut(AssembledFrame<'_>),
    ) -> Result<(), KinectSessionError> {
        let Some(camera) = self.camera.as_mut() else {
            return self.try_reopen(timeout);
        };
        match camera.poll_frames_with(timeout, sink) {
            Ok(()) => Ok(()),
            Err(CameraError::Usb(UsbError::NoDevice)) => {
                // A frame in progress when the device vanished is lost, and counted.
                camera.abandon_frames_in_progress();
                let (d, v) = camera.stream_stats();
                self.past_stats = (self.past_stats.0 + d, self.past_stats.1 + v);
                self.camera = None;
                tracing::warn!("Kinect {} lost; waiting for it to come back", self.serial);
                self.events.push(SessionEvent::Lost {
                    serial: self.serial.clone(),
                    reason: UsbError::NoDevice.to_string(),
                });
                Ok(())
            }
            Err(e) => Err(e.into()),
        }
    }

    fn try_reopen(&mut self, timeout: Duration) -> Result<(), KinectSessionError> {
        let selector = DeviceSelector::Serial(self.serial.clone());
        match select(self.bus.as_ref(), &selector) {
            Ok(info) => match start(self.bus.as_ref(), &info.device, self.config) {
                Ok((camera, calibration, _)) => {
                    self.camera = Some(camera);
                    self.calibration = calibration;
                    tracing::info!("Kinect {} is back; streaming again", self.serial);
                    self.events.push(SessionEvent::Reopened {
                        serial: self.serial.clone(),
                    });
                }
                // It may vanish again while we open it; keep waiting.
                Err(CameraError::Usb(UsbError::NoDevice)) => std::thread::sleep(timeout),
                Err(e) => return Err(e.into()),
            },
            Err(KinectSessionError::NotFound { .. }) => std::thread::sleep(timeout),
            Err(e) => return Err(e),
        }
        Ok(())
    }
}
