//! Requests clients make of a running daemon (the live server's services): start and stop a
//! recording, measure, tilt the head, set the LED. A request goes to the thread that owns what
//! it needs: recordings and measurements to the chain thread (which owns the recorder and
//! computes the cloud), the head to the capture thread (which owns the device); each is served
//! between two captures and answered through a one-shot channel, so the server's async thread
//! never waits on either.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, Sender};

use serde_json::Value;
use tokio::sync::oneshot;

use crate::channels::header::RecordingHeader;
use crate::output::{OutputError, OutputKind, PendingOutput};
use crate::record::writer::{RecordedProducts, Recorder, RecorderOptions};
use crate::usb::motor::LedMode;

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
    SetTilt {
        degrees: f64,
    },
    SetLed {
        mode: LedMode,
    },
    /// Measure the next capture.
    Measure {
        task: crate::measure::command::Task,
        /// A point this close to a plane belongs to it (the default when `None`).
        threshold_m: Option<f64>,
    },
}

/// Which products a client-started recording keeps beside the raw frames (as
/// `--record-products`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProductChoice {
    Raw,
    Images,
    All,
}

/// The answer: a JSON object, or why the request was refused.
pub type Reply = Result<Value, String>;

/// A request and where its answer goes.
pub struct Call {
    pub request: Request,
    pub reply: oneshot::Sender<Reply>,
}

impl Call {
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
    device: Sender<Call>,
}

/// The daemon's side: the requests waiting for each of its threads.
pub struct ControlInbox {
    /// Calls the chain thread serves: recordings and measurements.
    pub chain: Receiver<Call>,
    pub device: Receiver<Call>,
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
            let to = match request {
                Request::StartRecording { .. }
                | Request::StopRecording
                | Request::Measure { .. } => &pipeline.chain,
                Request::SetTilt { .. } | Request::SetLed { .. } => &pipeline.device,
            };
            let call = Call {
                request: request.clone(),
                reply,
            };
            if let Err(mpsc::SendError(call)) = to.send(call) {
                call.answer(Err("the daemon is stopping".into()));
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

/// How recordings that clients start are made: in one folder, with the run's header and
/// options, never onto one of the run's inputs nor over an existing file.
pub struct RecordingPlan {
    pub folder: PathBuf,
    pub header: RecordingHeader,
    pub options: RecorderOptions,
    pub inputs: Vec<PathBuf>,
    pub ground_truth: bool,
    /// The Kinect's id in a session of several: its recordings are named NAME-ID.mcap.
    pub kinect: Option<String>,
}

impl RecordingPlan {
    /// Starts a recording named `name` (a plain `.mcap` file name: no folders) in the
    /// folder, or `kinectd-YYYYMMDD-HHMMSS.mcap` (UTC) when none is given.
    pub fn start(
        &self,
        name: Option<&str>,
        products: Option<ProductChoice>,
    ) -> Result<Recorder, String> {
        let name = match name {
            Some(n) => checked_name(n)?.to_string(),
            None => timestamped_name(std::time::SystemTime::now()),
        };
        let name = match &self.kinect {
            Some(id) => format!("{}-{id}.mcap", name.trim_end_matches(".mcap")),
            None => name,
        };
        let path = self.folder.join(&name);
        let pending = PendingOutput::plan(&path, OutputKind::File, &self.inputs, false, None)
            .map_err(|e| match e {
                // A client cannot force: recordings are never replaced from afar.
                OutputError::Exists { path } => format!(
                    "{}: already exists; a client never replaces a file, name another",
                    path.display()
                ),
                other => other.to_string(),
            })?;
        let mut options = self.options.clone();
        if let Some(choice) = products {
            options.products = RecordedProducts {
                images: choice != ProductChoice::Raw,
                cloud: choice == ProductChoice::All,
                cloud_decimation: options.products.cloud_decimation,
            };
        }
        let mut header = self.header.clone();
        header
            .metadata
            .insert("started_by".into(), "a live client".into());
        Recorder::create(pending, &header, &options, self.ground_truth).map_err(|e| e.to_string())
    }
}

/// A client's file name, refused when it could reach outside the folder, is not MCAP, or
/// holds control characters (a newline in a name would forge lines in the daemon's log).
fn checked_name(name: &str) -> Result<&str, String> {
    if name.chars().any(char::is_control) || name.len() > 255 {
        let shown: String = name.escape_debug().take(80).collect();
        return Err(format!(
            "\"{shown}\" is no file name for a recording: control characters or over 255 bytes"
        ));
    }
    let plain = Path::new(name).file_name().and_then(|n| n.to_str()) == Some(name);
    if !plain || name.starts_with('.') {
        return Err(format!(
            "`{name}` is not a plain file name: recordings go in the daemon's recording folder"
        ));
    }
    if !name.ends_with(".mcap") {
        return Err(format!("`{name}`: a recording's name ends in .mcap"));
    }
    Ok(name)
}

/// `kinectd-YYYYMMDD-HHMMSS.mcap` for a UTC time.
fn timestamped_name(time: std::time::SystemTime) -> String {
    let secs = time
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rest) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!(
        "kinectd-{y:04}{m:02}{d:02}-{:02}{:02}{:02}.mcap",
        rest / 3600,
        rest / 60 % 60,
        rest % 60
    )
}

/// The proleptic Gregorian date of a day count since 1970-01-01 (Howard Hinnant's
/// days-to-civil algorithm).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recording_names_must_be_plain_mcap_file_names() {
        assert_eq!(checked_name("take-1.mcap"), Ok("take-1.mcap"));
        for bad in [
            "../x.mcap",
            "/tmp/x.mcap",
            "a/b.mcap",
            ".hidden.mcap",
            "x.txt",
            "",
        ] {
            assert!(checked_name(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_recording_name_with_a_control_character_is_refused_shown_escaped() {
        let e = checked_name("take.mcap\nkinectd: error: forged line.mcap").unwrap_err();
        assert!(e.contains("\\n") && !e.contains('\n'), "{e}");
        assert!(checked_name("tab\tname.mcap").is_err());
        assert!(checked_name(&format!("{}.mcap", "a".repeat(300))).is_err());
    }

    #[test]
    fn timestamped_names_are_utc_dates() {
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_797_379_200 + 3_723);
        assert_eq!(timestamped_name(t), "kinectd-20261216-010203.mcap");
        assert_eq!(
            timestamped_name(std::time::UNIX_EPOCH + std::time::Duration::from_secs(951_782_400)),
            "kinectd-20000229-000000.mcap"
        );
    }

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
