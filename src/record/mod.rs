//! MCAP recording: the channels and their messages (`schema`, `codec`), the non-blocking
//! writer and its segments, the tolerant reader, recovery of cut-off files, and what `kinectd info` reports.

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
pub mod inspect;
pub mod reader;
pub mod recover;
pub mod ros2_recording;
pub mod segments;
pub mod writer;
