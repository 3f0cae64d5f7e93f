//! The boundary between the pipeline and what it feeds: a transport (the live server today;
//! a pub/sub engine or ROS 2 later) implements [`Sink`] and the pipeline hands it every
//! capture, side event and status report without knowing how it is sent. A sink never
//! blocks the chain: it queues or drops (and counts) on its own.

use std::sync::Arc;

use crate::channels::catalogue::Stream;
use crate::frame::events::SideEvent;
use crate::frame::Capture;
use crate::process::demand::Demand;

pub trait Sink: Send {
    /// What the chain must compute for this sink's next capture (its subscribers' wants).
    fn demand(&self) -> Demand;
    /// A processed capture, with the products the demand asked for attached.
    fn capture(&mut self, capture: &Arc<Capture>);
    /// What a source delivered outside a capture (unpaired video, motor readings).
    fn side_event(&mut self, event: &SideEvent);
    /// A small message the pipeline made (a measurement and its markers), encoded for
    /// `stream`.
    fn message(&mut self, stream: Stream, nanos: u64, data: &[u8]);
    /// The pipeline's status report (JSON, once a second of log time).
    fn status(&mut self, nanos: u64, status: &serde_json::Value);
    /// Fields this sink adds to the status report (its subscribers, what it dropped).
    fn status_fields(&self) -> Vec<(&'static str, serde_json::Value)>;
    /// Sends what is queued and stops; returns the lines of the end-of-run report.
    fn finish(self: Box<Self>) -> Vec<String>;
    /// What it lost, for the end-of-run report (empty when nothing).
    fn dropped(&self) -> Vec<String>;
}
