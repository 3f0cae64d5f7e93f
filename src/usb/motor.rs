//! Tilt motor, LED and accelerometer of the model 1414, on its own USB device (0x02B0),
//! through control transfers (protocol sheet §6.1). Models 1473 and Kinect for Windows
//! reach these through the audio device after a firmware upload; that path is not here yet.

use std::time::Duration;

use thiserror::Error;

use crate::frame::events::{
    pitch_from_gravity_deg, roll_from_gravity_deg, ACCELEROMETER_COUNTS_PER_G, STANDARD_GRAVITY,
};
use crate::usb::transport::{ControlSetup, UsbDevice, UsbError};

/// The 1414's motor device.
pub const PRODUCT_MOTOR_1414: u16 = 0x02B0;
/// The tilt range the motor is driven in (libfreenect clamps the same).
pub const MAX_TILT_DEG: f64 = 31.0;

const REQUEST_TILT: u8 = 0x31;
const REQUEST_LED: u8 = 0x06;
const REQUEST_STATE: u8 = 0x32;
const TIMEOUT: Duration = Duration::from_millis(250);

/// LED modes (libfreenect's numbering).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LedMode {
    Off,
    Green,
    Red,
    Yellow,
    BlinkGreen,
    BlinkRedYellow,
}

impl LedMode {
    pub fn code(self) -> u16 {
        match self {
            LedMode::Off => 0,
            LedMode::Green => 1,
            LedMode::Red => 2,
            LedMode::Yellow => 3,
            LedMode::BlinkGreen => 4,
            LedMode::BlinkRedYellow => 6,
        }
    }
}

/// What the motor reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MotorStatus {
    Stopped,
    AtLimit,
    Moving,
    Unknown(u8),
}

impl MotorStatus {
    /// The status byte as the device sends it (libfreenect's `tilt_status`).
    pub fn code(self) -> i32 {
        match self {
            MotorStatus::Stopped => 0,
            MotorStatus::AtLimit => 1,
            MotorStatus::Moving => 4,
            MotorStatus::Unknown(c) => i32::from(c),
        }
    }
}

/// One reading of the motor device.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TiltState {
    /// Raw accelerometer counts, camera axes (x right, y down, z forward; +y ≈ 819 when level).
    pub accelerometer_counts: [i16; 3],
    /// Motor angle in degrees.
    pub tilt_deg: f64,
    pub status: MotorStatus,
}

impl TiltState {
    /// Accelerometer in m/s².
    pub fn acceleration(&self) -> [f64; 3] {
        self.accelerometer_counts
            .map(|c| f64::from(c) / ACCELEROMETER_COUNTS_PER_G * STANDARD_GRAVITY)
    }

    /// Camera pitch in degrees, positive looking up, from gravity.
    pub fn pitch_deg(&self) -> f64 {
        pitch_from_gravity_deg(self.accelerometer_counts)
    }

    /// Camera roll in degrees, positive when the right side is down.
    pub fn roll_deg(&self) -> f64 {
        roll_from_gravity_deg(self.accelerometer_counts)
    }

    /// Parses the 10-byte state reply.
    pub fn parse(reply: &[u8]) -> Result<TiltState, MotorError> {
        if reply.len() != 10 {
            return Err(MotorError::StateLength(reply.len()));
        }
        let be = |i: usize| i16::from_be_bytes([reply[i], reply[i + 1]]);
        Ok(TiltState {
            accelerometer_counts: [be(2), be(4), be(6)],
            tilt_deg: f64::from(reply[8] as i8) / 2.0,
            status: match reply[9] {
                0 => MotorStatus::Stopped,
                1 => MotorStatus::AtLimit,
                4 => MotorStatus::Moving,
                other => MotorStatus::Unknown(other),
            },
        })
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum MotorError {
    #[error("USB: {0}")]
    Usb(#[from] UsbError),
    #[error("tilt {0}° is outside the motor's safe range of ±31°")]
    TiltRange(f64),
    #[error("motor state reply has {0} bytes, expected 10")]
    StateLength(usize),
}

/// The motor device of a model 1414.
pub struct Motor {
    device: Box<dyn UsbDevice>,
}

impl Motor {
    pub fn open(mut device: Box<dyn UsbDevice>) -> Result<Motor, MotorError> {
        device.claim_interface(0)?;
        Ok(Motor { device })
    }

    /// Tilts to `degrees` (relative to gravity), refusing angles outside ±31°.
    pub fn set_tilt(&mut self, degrees: f64) -> Result<(), MotorError> {
        if !degrees.is_finite() || degrees.abs() > MAX_TILT_DEG {
            return Err(MotorError::TiltRange(degrees));
        }
        let half_degrees = (degrees * 2.0).round() as i16;
        self.out(REQUEST_TILT, half_degrees as u16)
    }

    pub fn set_led(&mut self, mode: LedMode) -> Result<(), MotorError> {
        self.out(REQUEST_LED, mode.code())
    }

    pub fn state(&mut self) -> Result<TiltState, MotorError> {
        let mut reply = [0u8; 10];
        let setup = ControlSetup {
            request_type: 0xC0,
            request: REQUEST_STATE,
            value: 0,
            index: 0,
        };
        let n = self.device.control_in(setup, &mut reply, TIMEOUT)?;
        TiltState::parse(&reply[..n])
    }

    fn out(&mut self, request: u8, value: u16) -> Result<(), MotorError> {
        let setup = ControlSetup {
            request_type: 0x40,
            request,
            value,
            index: 0,
        };
        self.device.control_out(setup, &[], TIMEOUT)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_real_state_reply_decodes_to_gravity_along_y() {
        // The OpenISS recording's reading (9, 814, 17) with tilt 3 half-degrees, stopped.
        let mut reply = [0u8; 10];
        reply[2..4].copy_from_slice(&9i16.to_be_bytes());
        reply[4..6].copy_from_slice(&814i16.to_be_bytes());
        reply[6..8].copy_from_slice(&17i16.to_be_bytes());
        reply[8] = 3;
        let s = TiltState::parse(&reply).unwrap();
        assert_eq!(s.tilt_deg, 1.5);
        assert_eq!(s.status, MotorStatus::Stopped);
        let g = s.acceleration();
        assert!((g[1] - 9.747).abs() < 0.01, "{g:?}");
        assert!(s.pitch_deg().abs() < 1.3 && s.roll_deg().abs() < 0.7);
    }
}
