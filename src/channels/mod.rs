//! What kinectd publishes and records, apart from how: the channel catalogue (every topic,
//! its schema and encoding), the messages' schemas and encoders (Foxglove protobuf, JSON and
//! ROS 2 CDR), the header every recording and live session starts with, and the [`sink::Sink`]
//! the pipeline hands its products to. Both the recorder (`record/`) and the transports
//! (`stream/`, `pubsub/`) build on it; it builds only on the frames, the calibration and the
//! chain's types (`process`: what a product is and what a consumer demands).
pub mod base64;
pub mod catalogue;
pub mod codec;
pub mod header;
pub mod ros2;
pub mod ros2_bag;
pub mod schema;
pub mod sink;
