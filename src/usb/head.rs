//! The Kinect's head — tilt motor, LED and accelerometer — through whichever device carries
//! it: the model 1414's motor device, or the audio device of a 1473 or Kinect for Windows
//! (once its firmware runs). One type for `kinectd tilt`/`led` and for the device source's
//! motor stream.

use thiserror::Error;

use crate::usb::audio::{self, AudioError, AudioMotor, PRODUCTS_AUDIO};
use crate::usb::motor::{LedMode, Motor, MotorError, TiltState, MAX_TILT_DEG, PRODUCT_MOTOR_1414};
use crate::usb::transport::{DeviceInfo, UsbBus, UsbError};

#[derive(Debug, Error)]
pub enum HeadError {
    #[error(transparent)]
    Motor(#[from] MotorError),
    #[error(transparent)]
    Audio(#[from] AudioError),
    #[error("USB: {0}")]
    Usb(#[from] UsbError),
    #[error("no Kinect motor #{index} found ({motors} motor and {audio} audio devices attached)")]
    NotFound {
        index: usize,
        motors: usize,
        audio: usize,
    },
    #[error("no motor or audio device found beside the camera on bus {bus}")]
    NoneBeside { bus: u8 },
}

/// Refuses a tilt the motor must not be asked for (before any device is opened).
pub fn check_tilt(degrees: f64) -> Result<(), MotorError> {
    if degrees.is_finite() && degrees.abs() <= MAX_TILT_DEG {
        Ok(())
    } else {
        Err(MotorError::TiltRange(degrees))
    }
}

/// Tilt, LED and accelerometer of one Kinect.
pub enum Head {
    Motor(Motor),
    Audio(AudioMotor),
}

impl Head {
    /// The `index`-th Kinect's head in enumeration order: motor devices first (1414), then
    /// audio devices (1473, Kinect for Windows; their firmware uploaded if need be).
    pub fn open_index(bus: &dyn UsbBus, index: usize) -> Result<Head, HeadError> {
        let devices = bus.devices()?;
        let motors: Vec<&DeviceInfo> = devices
            .iter()
            .filter(|d| d.product_id == PRODUCT_MOTOR_1414)
            .collect();
        if let Some(info) = motors.get(index) {
            return Ok(Head::Motor(Motor::open(bus.open(info)?)?));
        }
        let audio: Vec<&DeviceInfo> = devices
            .iter()
            .filter(|d| PRODUCTS_AUDIO.contains(&d.product_id))
            .collect();
        match audio.get(index) {
            Some(info) => Ok(Head::Audio(audio::open_running(bus, info)?)),
            None => Err(HeadError::NotFound {
                index,
                motors: motors.len(),
                audio: audio.len(),
            }),
        }
    }

    /// The head of the Kinect whose camera is `camera`: the motor or audio device on the
    /// same bus, or the only one attached.
    pub fn open_beside(bus: &dyn UsbBus, camera: &DeviceInfo) -> Result<Head, HeadError> {
        let devices = bus.devices()?;
        let heads: Vec<&DeviceInfo> = devices
            .iter()
            .filter(|d| {
                d.product_id == PRODUCT_MOTOR_1414 || PRODUCTS_AUDIO.contains(&d.product_id)
            })
            .collect();
        let same_bus: Vec<&DeviceInfo> = heads
            .iter()
            .copied()
            .filter(|d| d.bus == camera.bus)
            .collect();
        let info = match (same_bus.as_slice(), heads.as_slice()) {
            ([one], _) => *one,
            (_, [only]) => *only,
            _ => return Err(HeadError::NoneBeside { bus: camera.bus }),
        };
        if info.product_id == PRODUCT_MOTOR_1414 {
            Ok(Head::Motor(Motor::open(bus.open(info)?)?))
        } else {
            Ok(Head::Audio(audio::open_running(bus, info)?))
        }
    }

    pub fn set_tilt(&mut self, degrees: f64) -> Result<(), HeadError> {
        match self {
            Head::Motor(m) => Ok(m.set_tilt(degrees)?),
            Head::Audio(a) => Ok(a.set_tilt(degrees)?),
        }
    }

    pub fn set_led(&mut self, mode: LedMode) -> Result<(), HeadError> {
        match self {
            Head::Motor(m) => Ok(m.set_led(mode)?),
            Head::Audio(a) => Ok(a.set_led(mode)?),
        }
    }

    /// The motor's angle and state, and the accelerometer.
    pub fn state(&mut self) -> Result<TiltState, HeadError> {
        match self {
            Head::Motor(m) => Ok(m.state()?),
            Head::Audio(a) => Ok(a.state()?),
        }
    }
}

/// Opens the `index`-th Kinect's head, tilts it and sets its LED as asked, and reads it back.
pub fn drive(
    bus: &dyn UsbBus,
    index: usize,
    tilt: Option<f64>,
    led: Option<LedMode>,
) -> Result<TiltState, HeadError> {
    if let Some(t) = tilt {
        check_tilt(t)?;
    }
    let mut head = Head::open_index(bus, index)?;
    if let Some(t) = tilt {
        head.set_tilt(t)?;
    }
    if let Some(l) = led {
        head.set_led(l)?;
    }
    head.state()
}
