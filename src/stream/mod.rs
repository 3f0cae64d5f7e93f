//! The live stream: what kinectd publishes while it runs and how clients receive it.
//! [`catalogue`] names every channel (the recorder's too), [`protocol`] is the Foxglove
//! WebSocket protocol's wire format, [`frames`] writes its WebSocket frames, [`outbox`] a client's queue, [`server`] serves the
//! protocol, [`settings`] what clients may change, [`services`] what they may ask for,
//! [`publish`] turns captures into channel messages, [`client`] is `kinectd subscribe` and
//! [`call`] is `kinectd call`.

pub mod access;
pub mod call;
// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
pub mod client;
pub mod frames;
pub mod outbox;
pub mod param;
pub mod pins;
pub mod protocol;
pub mod publish;
pub mod server;
pub mod services;
pub mod settings;
