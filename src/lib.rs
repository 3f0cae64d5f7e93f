//! kinectd: a capture daemon for the Microsoft Kinect v1.
//!
//! The library holds everything the `kinectd` binary runs: frame types, raw format handling,
//! calibration, the processing chain, the scene simulator and the benchmarks.

pub mod bench;
pub mod calib;
pub mod channels;
pub mod client;
pub mod config;
// The terminal side of the commands, which are the binary's (built with libusb).
#[cfg(feature = "libusb")]
pub mod console;
pub mod control;
pub mod daemon;
pub mod digest;
pub mod errors;
pub mod export;
pub mod fakenect;
pub mod frame;
pub mod import;
pub mod input_file;
pub mod measure;
pub mod output;
pub mod pool;
pub mod process;
pub mod pubsub;
pub mod record;
pub mod scene;
pub mod sim;
pub mod source;
pub mod stop;
pub mod stream;
pub mod usb;
