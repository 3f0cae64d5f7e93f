//! The narrow boundary between the driver and USB: what the camera protocol and the stream
//! reassembly need, and nothing more. A libusb implementation drives real hardware; the
//! emulator implements the same traits, so the whole driver runs in tests byte for byte.

use std::time::Duration;

use thiserror::Error;

/// Microsoft's USB vendor id.
pub const VENDOR_MICROSOFT: u16 = 0x045E;
/// Camera of the Xbox 360 Kinect (models 1414 and 1473).
pub const PRODUCT_CAMERA_XBOX: u16 = 0x02AE;
/// Camera of the Kinect for Windows.
pub const PRODUCT_CAMERA_K4W: u16 = 0x02BF;
/// bcdDevice of a model 1414 camera; anything else with the Xbox camera id is a 1473.
pub const BCD_DEVICE_1414: u16 = 0x010B;

/// Isochronous IN endpoint of the video stream (Bayer, IR, UYVY).
pub const ENDPOINT_VIDEO: u8 = 0x81;
/// Isochronous IN endpoint of the depth stream.
pub const ENDPOINT_DEPTH: u8 = 0x82;

/// What enumeration tells about a device.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DeviceInfo {
    pub vendor_id: u16,
    pub product_id: u16,
    pub bcd_device: u16,
    pub serial: Option<String>,
    pub bus: u8,
    pub address: u8,
}

impl DeviceInfo {
    /// How messages name the device: its serial, or where it is when the serial is unreadable.
    pub fn label(&self) -> String {
        match &self.serial {
            Some(serial) => serial.clone(),
            None => format!(
                "at USB bus {} address {} (serial unreadable)",
                self.bus, self.address
            ),
        }
    }

    pub fn is_kinect_camera(&self) -> bool {
        self.vendor_id == VENDOR_MICROSOFT
            && matches!(self.product_id, PRODUCT_CAMERA_XBOX | PRODUCT_CAMERA_K4W)
    }
}

#[derive(Clone, Debug, Error, PartialEq, Eq)]
pub enum UsbError {
    #[error("device is gone (unplugged or re-enumerated)")]
    NoDevice,
    #[error("permission denied opening the device (install udev/51-kinect.rules)")]
    Access,
    #[error("device or interface is busy (another program has it)")]
    Busy,
    #[error("transfer timed out")]
    Timeout,
    #[error("endpoint stalled")]
    Pipe,
    #[error("{0}")]
    Other(String),
}

/// The setup fields of a control transfer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ControlSetup {
    pub request_type: u8,
    pub request: u8,
    pub value: u16,
    pub index: u16,
}

/// How an isochronous stream is buffered: slot size, packets per transfer, transfers in flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IsoConfig {
    pub packet_bytes: usize,
    pub packets_per_transfer: usize,
    pub transfers: usize,
}

impl IsoConfig {
    /// libfreenect's Linux choice: 16 transfers of 16 packets of 1920 bytes (≈32 ms).
    pub const DEFAULT: IsoConfig = IsoConfig {
        packet_bytes: 1920,
        packets_per_transfer: 16,
        transfers: 16,
    };
}

/// Status of one iso packet slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IsoPacketStatus {
    Completed,
    /// The host controller reported an error for this slot; its data is not usable.
    Error,
}

/// Enumerates and opens devices.
pub trait UsbBus {
    fn devices(&self) -> Result<Vec<DeviceInfo>, UsbError>;
    fn open(&self, device: &DeviceInfo) -> Result<Box<dyn UsbDevice>, UsbError>;
}

/// An opened device.
pub trait UsbDevice: Send {
    fn info(&self) -> &DeviceInfo;
    /// Devices with nothing to claim or select (the emulated motor and audio devices)
    /// succeed (the default).
    fn claim_interface(&mut self, _interface: u8) -> Result<(), UsbError> {
        Ok(())
    }
    fn set_alt_setting(&mut self, _interface: u8, _alt_setting: u8) -> Result<(), UsbError> {
        Ok(())
    }
    /// Devices without vendor control requests stall (the default).
    fn control_out(
        &mut self,
        _setup: ControlSetup,
        _data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        Err(UsbError::Pipe)
    }
    fn control_in(
        &mut self,
        _setup: ControlSetup,
        _buffer: &mut [u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        Err(UsbError::Pipe)
    }
    /// Devices without bulk endpoints stall (the default).
    fn bulk_out(
        &mut self,
        _endpoint: u8,
        _data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        Err(UsbError::Pipe)
    }
    fn bulk_in(
        &mut self,
        _endpoint: u8,
        _buffer: &mut [u8],
        _timeout: Duration,
    ) -> Result<usize, UsbError> {
        Err(UsbError::Pipe)
    }
    /// Resets the device (recovers one left busy by a killed process); the handle may be
    /// invalid afterwards, as the device can re-enumerate.
    fn reset(&mut self) -> Result<(), UsbError>;
    /// Starts receiving on an iso endpoint (transfers submitted, kept in flight). Devices
    /// without iso endpoints refuse (the default).
    fn start_iso(&mut self, endpoint: u8, _config: IsoConfig) -> Result<(), UsbError> {
        Err(UsbError::Other(format!(
            "device has no iso endpoint 0x{endpoint:02x}"
        )))
    }
    /// Cancels an iso endpoint's transfers and waits until they have returned.
    fn stop_iso(&mut self, _endpoint: u8) -> Result<(), UsbError> {
        Ok(())
    }
    /// Waits up to `timeout` for completed transfers and hands every packet slot, in order,
    /// to `sink` (endpoint, status, bytes received). Returns the number of packets handed on.
    fn poll_iso(
        &mut self,
        timeout: Duration,
        _sink: &mut dyn FnMut(u8, IsoPacketStatus, &[u8]),
    ) -> Result<usize, UsbError> {
        std::thread::sleep(timeout);
        Ok(0)
    }
}
