//! Requests clients make of a running daemon (the transports' services): start and stop a
//! recording, measure, tilt the head, set the LED. A request goes to the thread that owns what
//! it needs: recordings and measurements to the chain thread (which owns the recorder and
//! computes the cloud), the head to the capture thread (which owns the device); each is served
//! between two captures and answered through a one-shot channel, so the server's async thread
//! never waits on either.

use std::sync::mpsc::{self, Receiver, Sender};

use serde_json::Value;
use tokio::sync::oneshot;

use crate::record::writer::ProductChoice;
use crate::source::DeviceRequest;

/// What a client asks for.
#[derive(Clone, Debug, PartialEq)]
pub enum Request {
    /// Record to `name` in the daemon's recording folder (a timestamped name when `None`),
    /// with `products` instead of the run's.
    StartRecording {
        name: Option<String>,
        products: Option<ProductChoice>,
    },
    StopRecording,
    /// Tilt the head or set the LED: the device's source serves it.
    Device(DeviceRequest),
    /// Measure the next capture.
    Measure {
        task: crate::measure::command::Task,
        /// A point this close to a plane belongs to it (the default when `None`).
        threshold_m: Option<f64>,
    },
}

/// The answer: a JSON object, or why the request was refused.
pub type Reply = Result<Value, String>;

/// A request and where its answer goes.
pub struct Call<R = Request> {
    pub request: R,
    pub reply: oneshot::Sender<Reply>,
}

impl<R> Call<R> {
    /// Answers the call; a caller that stopped waiting is no error.
    pub fn answer(self, reply: Reply) {
        let _ = self.reply.send(reply);
    }
}

/// The clients' side: a handle the server calls from its async thread. A session of several
/// Kinects has a pipeline per Kinect; a request goes to every one.
#[derive(Clone, Debug)]
pub struct Control {
    pipelines: Vec<PipelineControl>,
}

#[derive(Clone, Debug)]
struct PipelineControl {
    /// The Kinect's id in a session of several; `None` alone.
    id: Option<String>,
    /// Calls the chain thread serves: recordings and measurements.
    chain: Sender<Call>,
    /// Calls the capture thread serves: the device's own requests only.
    device: Sender<Call<DeviceRequest>>,
}

/// The daemon's side: the requests waiting for each of its threads.
pub struct ControlInbox {
    /// Calls the chain thread serves: recordings and measurements.
    pub chain: Receiver<Call>,
    /// Calls the capture thread serves: the device's own requests only.
    pub device: Receiver<Call<DeviceRequest>>,
}

/// A connected pair, for a session of one Kinect.
pub fn control_channel() -> (Control, ControlInbox) {
    let (pipeline, inbox) = pipeline_channel(None);
    (
        Control {
            pipelines: vec![pipeline],
        },
        inbox,
    )
}

/// The handle and one inbox per Kinect, for a session of the Kinects `ids`.
pub fn control_channels(ids: &[String]) -> (Control, Vec<ControlInbox>) {
    let (pipelines, inboxes) = ids
        .iter()
        .map(|id| pipeline_channel(Some(id.clone())))
        .unzip();
    (Control { pipelines }, inboxes)
}

fn pipeline_channel(id: Option<String>) -> (PipelineControl, ControlInbox) {
    let (chain, chain_rx) = mpsc::channel();
    let (device, device_rx) = mpsc::channel();
    (
        PipelineControl { id, chain, device },
        ControlInbox {
            chain: chain_rx,
            device: device_rx,
        },
    )
}

impl Control {
    /// The handle of the `index`-th Kinect alone, answering for itself (no id around its
    /// answer): for a transport that names each Kinect on its own (Zenoh's keys).
    pub fn for_kinect(&self, index: usize) -> Option<Control> {
        let pipeline = self.pipelines.get(index)?;
        Some(Control {
            pipelines: vec![PipelineControl {
                id: None,
                ..pipeline.clone()
            }],
        })
    }

    /// Sends `request` to the thread that serves it in every pipeline and waits (without
    /// blocking a thread) for the answers: alone, the answer itself; with several Kinects
    /// an object of the answers by Kinect id, or every refusal with the Kinect's id.
    pub async fn call(&self, request: Request) -> Reply {
        let mut answers = Vec::new();
        for pipeline in &self.pipelines {
            let (reply, answer) = oneshot::channel();
            let unsent = match &request {
                Request::Device(request) => {
                    let call = Call {
                        request: request.clone(),
                        reply,
                    };
                    pipeline.device.send(call).err().map(|e| e.0.reply)
                }
                other => {
                    let call = Call {
                        request: other.clone(),
                        reply,
                    };
                    pipeline.chain.send(call).err().map(|e| e.0.reply)
                }
            };
            if let Some(reply) = unsent {
                let _ = reply.send(Err("the daemon is stopping".into()));
            }
            answers.push((pipeline.id.clone(), answer));
        }
        let mut values = serde_json::Map::new();
        let mut refusals = Vec::new();
        for (id, answer) in answers {
            let reply = answer
                .await
                .unwrap_or_else(|_| Err("the daemon stopped before answering".into()));
            match (id, reply) {
                (None, reply) => return reply,
                (Some(id), Ok(value)) => {
                    values.insert(id, value);
                }
                (Some(id), Err(e)) => refusals.push(format!("{id}: {e}")),
            }
        }
        match refusals.is_empty() {
            true => Ok(Value::Object(values)),
            false => Err(refusals.join("; ")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_call_goes_to_every_kinect_and_their_answers_come_back_by_id() {
        let (control, inboxes) = control_channels(&["A".into(), "B".into()]);
        let servers: Vec<_> = inboxes
            .into_iter()
            .zip(["a.mcap", "b.mcap"])
            .map(|(inbox, path)| {
                std::thread::spawn(move || {
                    let call = inbox.chain.recv().unwrap();
                    call.answer(Ok(serde_json::json!({ "path": path })));
                })
            })
            .collect();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        let answer = runtime.block_on(control.call(Request::StopRecording));
        assert_eq!(
            answer,
            Ok(serde_json::json!({"A": {"path": "a.mcap"}, "B": {"path": "b.mcap"}}))
        );
        for s in servers {
            s.join().unwrap();
        }
    }

    #[test]
    fn a_call_to_a_stopped_daemon_is_answered_at_once() {
        let (control, inbox) = control_channel();
        drop(inbox);
        let runtime = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        assert_eq!(
            runtime.block_on(control.call(Request::StopRecording)),
            Err("the daemon is stopping".into())
        );
    }
}
