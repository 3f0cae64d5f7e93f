//! `kinectd call --zenoh`: calls one of a daemon's services as a Zenoh query on
//! `PREFIX/ID/@srv/NAME` and returns its JSON answer; a refusal is an error with the
//! daemon's reason.

use std::time::Duration;

use serde_json::Value;
use zenoh::Wait;

use crate::pubsub::{self, PubSubError, PubSubOptions};
use crate::stream::services::Service;

/// How long to wait for the answer (a measurement waits for the next capture).
const ANSWER_WAIT: Duration = Duration::from_secs(40);

#[derive(Debug, thiserror::Error)]
pub enum ZenohCallError {
    #[error(transparent)]
    Session(#[from] PubSubError),
    #[error("the request is not JSON: {0}")]
    Request(serde_json::Error),
    #[error("kinectd has no service {name}; it has: {available}")]
    NoSuchService { name: String, available: String },
    #[error("no daemon answered on {key} within {} s (is it running with --zenoh, and reachable?)", ANSWER_WAIT.as_secs())]
    NoAnswer { key: String },
    /// The daemon's reason, which names the service.
    #[error("{0}")]
    Refused(String),
    #[error("{key}: the answer is not JSON: {source}")]
    BadAnswer {
        key: String,
        source: serde_json::Error,
    },
    #[error("zenoh: {0}")]
    Query(String),
}

/// Calls `service` (`/kinectd/set_tilt`, or just `set_tilt`) of the Kinect whose keys are
/// under `device` (`kinect/SERIAL`) with `request`.
pub fn call(
    options: &PubSubOptions,
    device: &str,
    service: &str,
    request: &str,
) -> Result<Value, ZenohCallError> {
    let known = Service::ALL
        .into_iter()
        .find(|s| s.name() == service || s.name().rsplit('/').next() == Some(service))
        .ok_or_else(|| ZenohCallError::NoSuchService {
            name: service.to_string(),
            available: Service::ALL.map(Service::name).join(", "),
        })?;
    serde_json::from_str::<Value>(request).map_err(ZenohCallError::Request)?;
    let key = pubsub::service_key(device, known);
    // Control needs the daemon's token, which a service query names as a parameter.
    let id = device.rsplit('/').next().unwrap_or(device);
    let selector = match crate::stream::access::zenoh_client_token(id) {
        Some(token) => format!("{key}?token={}", token.as_str()),
        None => key,
    };
    let session = pubsub::session::open(options)?;
    let result = ask(&session, &selector, request);
    let _ = session.close().wait();
    result
}

fn ask(session: &zenoh::Session, key: &str, request: &str) -> Result<Value, ZenohCallError> {
    // The daemon may not be connected yet when the session opens: ask until it answers.
    let deadline = std::time::Instant::now() + ANSWER_WAIT;
    while std::time::Instant::now() < deadline {
        let replies = session
            .get(key)
            .payload(request)
            .timeout(ANSWER_WAIT)
            .wait()
            .map_err(|e| ZenohCallError::Query(e.to_string()))?;
        if let Ok(reply) = replies.recv() {
            return match reply.into_result() {
                Ok(sample) => {
                    serde_json::from_slice(&sample.payload().to_bytes()).map_err(|source| {
                        ZenohCallError::BadAnswer {
                            key: key.to_string(),
                            source,
                        }
                    })
                }
                Err(e) => Err(ZenohCallError::Refused(
                    String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
                )),
            };
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Err(ZenohCallError::NoAnswer {
        key: key.to_string(),
    })
}
