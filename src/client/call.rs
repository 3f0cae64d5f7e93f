//! `kinectd call SERVICE [REQUEST]`: calls one of a live daemon's services (start or stop a
//! recording, tilt, LED) and prints its JSON answer; a refusal is an error saying why.

use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use thiserror::Error;
use tokio_tungstenite::tungstenite::Message;

use crate::client::subscribe::{self, SubscribeError};
use crate::stream::protocol;
use crate::stream::services::SERVICE_ENCODING;

/// How long to wait for the service list and then for the answer.
const ADVERTISE_WAIT: Duration = Duration::from_secs(10);
const ANSWER_WAIT: Duration = Duration::from_secs(40);
/// The call id of the one call made.
const CALL_ID: u32 = 1;

#[derive(Debug, Error)]
pub enum CallError {
    #[error(transparent)]
    Connection(#[from] SubscribeError),
    #[error("the request is not JSON: {0}")]
    Request(serde_json::Error),
    #[error("{url}: the server offers no service {name}; it offers: {available}")]
    NoSuchService {
        url: String,
        name: String,
        available: String,
    },
    #[error("{url}: the server advertised no services within {} s", ADVERTISE_WAIT.as_secs())]
    NoServices { url: String },
    /// The daemon's reason, which names the service.
    #[error("{message}")]
    Refused { message: String },
    #[error("{url}: {reason}")]
    Lost { url: String, reason: String },
    #[error("cannot start the client: {0}")]
    Runtime(std::io::Error),
}

/// Calls `service` at `url` with `request` (JSON text; `{}` when empty) and returns the
/// answer.
pub fn call(url: &str, service: &str, request: &str) -> Result<Value, CallError> {
    let payload = match request.trim() {
        "" => Value::Object(Default::default()),
        text => serde_json::from_str(text).map_err(CallError::Request)?,
    };
    client_runtime()?.block_on(session(url, service, &payload))
}

/// The single-threaded runtime a one-request client runs on.
pub(crate) fn client_runtime() -> Result<tokio::runtime::Runtime, CallError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()
        .map_err(CallError::Runtime)
}

async fn session(url: &str, service: &str, payload: &Value) -> Result<Value, CallError> {
    let mut ws = subscribe::connect(url).await?;
    let lost = |reason: String| CallError::Lost {
        url: url.to_string(),
        reason,
    };
    let started = tokio::time::Instant::now();
    let mut called = false;
    loop {
        let wait = match called {
            false => ADVERTISE_WAIT,
            true => ANSWER_WAIT,
        };
        let remaining = wait.saturating_sub(started.elapsed());
        let message = match tokio::time::timeout(remaining, ws.next()).await {
            Err(_) if called => return Err(lost("no answer to the call".into())),
            Err(_) => {
                return Err(CallError::NoServices {
                    url: url.to_string(),
                })
            }
            Ok(None) => return Err(lost("the connection ended".into())),
            Ok(Some(Err(e))) => return Err(lost(e.to_string())),
            Ok(Some(Ok(m))) => m,
        };
        match message {
            Message::Text(text) => {
                let Ok(v) = serde_json::from_str::<Value>(text.as_str()) else {
                    continue;
                };
                match v["op"].as_str() {
                    Some("advertiseServices") if !called => {
                        let services = v["services"].as_array().cloned().unwrap_or_default();
                        let Some(id) = services
                            .iter()
                            .find(|s| s["name"] == service)
                            .and_then(|s| s["id"].as_u64())
                            .and_then(|id| u32::try_from(id).ok())
                        else {
                            let available: Vec<&str> =
                                services.iter().filter_map(|s| s["name"].as_str()).collect();
                            let _ = ws.close(None).await;
                            return Err(CallError::NoSuchService {
                                url: url.to_string(),
                                name: service.to_string(),
                                available: available.join(" "),
                            });
                        };
                        let frame = protocol::service_call_request(
                            id,
                            CALL_ID,
                            SERVICE_ENCODING,
                            payload.to_string().as_bytes(),
                        );
                        ws.send(Message::binary(frame))
                            .await
                            .map_err(|e| lost(e.to_string()))?;
                        called = true;
                    }
                    Some("serviceCallFailure") if v["callId"] == CALL_ID => {
                        let _ = ws.close(None).await;
                        return Err(CallError::Refused {
                            message: v["message"].as_str().unwrap_or("refused").to_string(),
                        });
                    }
                    _ => {}
                }
            }
            Message::Binary(bytes) if called => {
                if let Ok((_, CALL_ID, answer)) = protocol::parse_service_call_response(&bytes) {
                    let _ = ws.close(None).await;
                    return serde_json::from_slice(answer)
                        .map_err(|e| lost(format!("the answer is not JSON: {e}")));
                }
            }
            _ => {}
        }
    }
}
