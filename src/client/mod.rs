//! The clients of a running daemon, on both transports: `kinectd subscribe`, `call` and
//! `param` over the Foxglove WebSocket protocol ([`subscribe`], [`call`], [`param`]) and
//! `subscribe --zenoh`, `call --zenoh` over Zenoh ([`zenoh_subscribe`], [`zenoh_call`]). They
//! build on the transports' wire formats and never on the daemon. Their command-line side
//! ([`cli`]) is the binary's, built with libusb as it is (the usbshim build has neither).

pub mod call;
#[cfg(feature = "libusb")]
pub mod cli;
pub mod param;
pub mod subscribe;
#[cfg(feature = "zenoh")]
pub mod zenoh_call;
#[cfg(feature = "zenoh")]
pub mod zenoh_subscribe;
