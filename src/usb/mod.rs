//! Everything that talks to a Kinect over USB: the transport boundary, the camera's command
//! protocol, the isochronous stream format, and the emulated device the tests run against.

pub mod audio;
pub mod camera;
pub mod emulated_bus;
pub mod emulated_head;
pub mod emulator;
pub mod head;
pub mod iso;
#[cfg(feature = "libusb")]
pub mod libusb;
pub mod motor;
pub mod protocol;
pub mod recorded_frames;
pub mod session;
pub mod transport;
