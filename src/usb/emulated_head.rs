//! The Kinect's "head" devices, emulated: the model 1414's motor device, and the audio device
//! of 1473 / Kinect for Windows (bootloader until its firmware is uploaded), so tilt, LED,
//! accelerometer and firmware upload run through the real driver code in tests.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::usb::transport::{ControlSetup, DeviceInfo, UsbDevice, UsbError, VENDOR_MICROSOFT};

/// Gravity as the accelerometer reads it (counts, camera axes) when the camera, mounted so
/// that it reads `at_rest` with the motor at 0°, is tilted by `tilt_deg` (positive up): the
/// tilt turns the camera about its x axis.
pub fn gravity_counts(at_rest: [f64; 3], tilt_deg: f64) -> [f64; 3] {
    let (sin, cos) = tilt_deg.to_radians().sin_cos();
    let [x, y, z] = at_rest;
    [x, y * cos + z * sin, z * cos - y * sin]
}

/// A level camera's reading: 1 g along +y.
pub const LEVEL: [f64; 3] = [0.0, crate::frame::events::ACCELEROMETER_COUNTS_PER_G, 0.0];

/// What the emulated motor was told, for tests.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotorObserved {
    pub tilt_half_degrees: i16,
    pub led: Option<u16>,
}

/// The model 1414's motor device: takes tilt and LED requests and reports an accelerometer
/// reading of the camera tilted by the commanded angle (the motor moves instantly).
pub struct EmulatedMotor {
    info: DeviceInfo,
    observed: Arc<Mutex<MotorObserved>>,
    /// The reading at 0° tilt (the camera's mount).
    at_rest: [f64; 3],
}

impl EmulatedMotor {
    pub fn new(serial: &str) -> EmulatedMotor {
        EmulatedMotor {
            info: DeviceInfo {
                vendor_id: VENDOR_MICROSOFT,
                product_id: crate::usb::motor::PRODUCT_MOTOR_1414,
                bcd_device: 0x0105,
                serial: Some(serial.to_string()),
                bus: 1,
                address: 3,
            },
            observed: Arc::default(),
            at_rest: LEVEL,
        }
    }

    /// The motor of a camera mounted so that it reads `at_rest` (counts) at 0° tilt.
    pub fn mounted(mut self, at_rest: [f64; 3]) -> EmulatedMotor {
        self.at_rest = at_rest;
        self
    }

    /// A handle on what the motor was told.
    pub fn observed(&self) -> Arc<Mutex<MotorObserved>> {
        self.observed.clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, MotorObserved> {
        self.observed
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

impl UsbDevice for EmulatedMotor {
    fn info(&self) -> &DeviceInfo {
        &self.info
    }

    fn control_out(
        &mut self,
        setup: ControlSetup,
        _data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        match (setup.request_type, setup.request) {
            (0x40, 0x31) => self.lock().tilt_half_degrees = setup.value as i16,
            (0x40, 0x06) if setup.value <= 7 => self.lock().led = Some(setup.value),
            _ => return Err(UsbError::Pipe),
        }
        Ok(0)
    }

    fn control_in(
        &mut self,
        setup: ControlSetup,
        buffer: &mut [u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        if (setup.request_type, setup.request) != (0xC0, 0x32) || buffer.len() < 10 {
            return Err(UsbError::Pipe);
        }
        let half = self.lock().tilt_half_degrees;
        let counts = gravity_counts(self.at_rest, f64::from(half) / 2.0).map(|c| c.round() as i16);
        buffer[..10].fill(0);
        for (k, c) in counts.iter().enumerate() {
            buffer[2 + 2 * k..4 + 2 * k].copy_from_slice(&c.to_be_bytes());
        }
        buffer[8] = half.clamp(-128, 127) as i8 as u8;
        Ok(10)
    }

    fn reset(&mut self) -> Result<(), UsbError> {
        Ok(())
    }
}

/// What the emulated audio device saw, for tests.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AudioObserved {
    /// Firmware bytes received, by address.
    pub firmware: Vec<(u32, Vec<u8>)>,
    /// Entry point it was started at, once running.
    pub started_at: Option<u32>,
    pub tilt_degrees: Option<i32>,
    pub led: Option<u32>,
}

/// The audio device of a 1473 / Kinect for Windows: a bootloader until firmware is uploaded
/// and started, then the motor, LED and accelerometer over bulk endpoints.
pub struct EmulatedAudio {
    info: DeviceInfo,
    observed: Arc<Mutex<AudioObserved>>,
    running: bool,
    /// Bytes still expected for the firmware page being received: (address, remaining, data).
    page: Option<(u32, usize, Vec<u8>)>,
    replies: std::collections::VecDeque<Vec<u8>>,
    /// The reading at 0° tilt (the camera's mount).
    at_rest: [f64; 3],
}

impl EmulatedAudio {
    /// A device fresh from power-up (bootloader), or already running its firmware.
    pub fn new(serial: &str, running: bool) -> EmulatedAudio {
        EmulatedAudio::observed_by(serial, running, Arc::default())
    }

    /// The same, recording into `observed` (shared by every instance a bus slot makes).
    pub fn observed_by(
        serial: &str,
        running: bool,
        observed: Arc<Mutex<AudioObserved>>,
    ) -> EmulatedAudio {
        EmulatedAudio {
            info: DeviceInfo {
                vendor_id: VENDOR_MICROSOFT,
                product_id: 0x02AD,
                bcd_device: 0x0100,
                serial: Some(serial.to_string()),
                bus: 1,
                address: 4,
            },
            observed,
            running,
            page: None,
            replies: Default::default(),
            at_rest: LEVEL,
        }
    }

    /// The device of a camera mounted so that it reads `at_rest` (counts) at 0° tilt.
    pub fn mounted(mut self, at_rest: [f64; 3]) -> EmulatedAudio {
        self.at_rest = at_rest;
        self
    }

    pub fn observed(&self) -> Arc<Mutex<AudioObserved>> {
        self.observed.clone()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, AudioObserved> {
        self.observed
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn status(&mut self, tag: u32) {
        let words = [crate::usb::audio::STATUS_MAGIC, tag, 0];
        self.replies
            .push_back(words.iter().flat_map(|w| w.to_le_bytes()).collect());
    }

    fn handle(&mut self, data: &[u8]) {
        use crate::usb::audio::*;
        if let Some((address, remaining, mut bytes)) = self.page.take() {
            bytes.extend_from_slice(&data[..data.len().min(remaining)]);
            let remaining = remaining.saturating_sub(data.len());
            if remaining == 0 {
                self.lock().firmware.push((address, bytes));
                self.status(0);
            } else {
                self.page = Some((address, remaining, bytes));
            }
            return;
        }
        let words: Vec<u32> = data
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if words.len() < 4 || words[0] != COMMAND_MAGIC {
            return;
        }
        let (tag, arg1, cmd) = (words[1], words[2], words[3]);
        let arg2 = words.get(4).copied().unwrap_or(0);
        match (self.running, cmd) {
            (false, CMD_FIRMWARE_PAGE) => self.page = Some((arg2, arg1 as usize, Vec::new())),
            (false, CMD_FIRMWARE_START) => {
                self.lock().started_at = Some(arg2);
                self.running = true;
            }
            (true, CMD_LED) => {
                self.lock().led = Some(arg2);
                self.status(tag);
            }
            (true, CMD_TILT) => {
                self.lock().tilt_degrees = Some(arg2 as i32);
                self.status(tag);
            }
            (true, CMD_STATE) => {
                let tilt = self.lock().tilt_degrees.unwrap_or(0);
                let mut reply = vec![0u8; 104];
                for (k, c) in gravity_counts(self.at_rest, f64::from(tilt))
                    .iter()
                    .enumerate()
                {
                    reply[16 + 4 * k..20 + 4 * k]
                        .copy_from_slice(&(c.round() as i32).to_le_bytes());
                }
                reply[28..32].copy_from_slice(&tilt.to_le_bytes());
                self.replies.push_back(reply);
                self.status(tag);
            }
            // A bootloader ignores running-firmware commands and vice versa.
            _ => {}
        }
    }
}

impl UsbDevice for EmulatedAudio {
    fn info(&self) -> &DeviceInfo {
        &self.info
    }

    fn bulk_out(
        &mut self,
        endpoint: u8,
        data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        if endpoint != crate::usb::audio::ENDPOINT_OUT {
            return Err(UsbError::Pipe);
        }
        self.handle(data);
        Ok(data.len())
    }

    fn bulk_in(
        &mut self,
        endpoint: u8,
        buffer: &mut [u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        if endpoint != crate::usb::audio::ENDPOINT_IN {
            return Err(UsbError::Pipe);
        }
        let reply = self.replies.pop_front().ok_or(UsbError::Timeout)?;
        let n = reply.len().min(buffer.len());
        buffer[..n].copy_from_slice(&reply[..n]);
        Ok(n)
    }

    fn reset(&mut self) -> Result<(), UsbError> {
        self.page = None;
        self.replies.clear();
        Ok(())
    }
}
