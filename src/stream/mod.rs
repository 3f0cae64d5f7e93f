//! The live stream on the Foxglove WebSocket protocol: [`protocol`] is its wire format,
//! [`frames`] writes its WebSocket frames, [`outbox`] is a client's queue and [`pins`] the
//! budget of messages stalled clients hold, [`server`] serves the protocol, [`access`] says
//! who may connect and control, [`settings`] what clients may change, [`services`] what they
//! may ask for, and [`publish`] turns captures into channel messages (`channels/` names
//! them). The clients are in `client/`.

pub mod access;
pub mod frames;
pub mod outbox;
pub mod pins;
pub mod protocol;
pub mod publish;
pub mod server;
pub mod services;
pub mod settings;
