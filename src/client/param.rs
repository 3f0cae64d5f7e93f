//! `kinectd param [NAME [VALUE]]`: reads a live daemon's parameters (the protocol's
//! `getParameters`), or sets one (`setParameters`) and prints the value it then has; a
//! refused value is an error with the daemon's reason.

use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Map, Value};
use tokio_tungstenite::tungstenite::Message;

use crate::client::call::{client_runtime, CallError};
use crate::client::subscribe;
use crate::stream::protocol::StatusLevel;

/// How long to wait for the answer.
const ANSWER_WAIT: Duration = Duration::from_secs(10);
/// The request id of the one request made.
const REQUEST_ID: &str = "kinectd-param";

/// The value of a parameter as typed: JSON when it reads as JSON (`2`, `"x"`), else the text
/// itself (a filter list such as `median3 temporal`).
pub fn value_from_text(text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|_| Value::from(text))
}

/// `url`'s parameters, all of them or the one `name`, after setting it to `value` if given:
/// a JSON object from name to value.
pub fn param(url: &str, name: Option<&str>, value: Option<Value>) -> Result<Value, CallError> {
    let request = match (name, value) {
        (Some(name), Some(value)) => json!({
            "op": "setParameters",
            "parameters": [{ "name": name, "value": value }],
            "id": REQUEST_ID,
        }),
        (name, _) => json!({
            "op": "getParameters",
            "parameterNames": name.into_iter().collect::<Vec<_>>(),
            "id": REQUEST_ID,
        }),
    };
    let values = client_runtime()?.block_on(session(url, &request))?;
    if let Some(name) = name {
        if !values.contains_key(name) {
            return Err(CallError::Refused {
                message: format!("the server has no parameter {name}"),
            });
        }
    }
    Ok(Value::Object(values))
}

async fn session(url: &str, request: &Value) -> Result<Map<String, Value>, CallError> {
    let mut ws = subscribe::connect(url).await?;
    let lost = |reason: String| CallError::Lost {
        url: url.to_string(),
        reason,
    };
    ws.send(Message::text(request.to_string()))
        .await
        .map_err(|e| lost(e.to_string()))?;
    // A refused value comes as an error status before the values are sent back.
    let mut refusals = Vec::new();
    let deadline = tokio::time::Instant::now() + ANSWER_WAIT;
    loop {
        let message = match tokio::time::timeout_at(deadline, ws.next()).await {
            Err(_) => return Err(lost("no answer to the request".into())),
            Ok(None) => return Err(lost("the connection ended".into())),
            Ok(Some(Err(e))) => return Err(lost(e.to_string())),
            Ok(Some(Ok(m))) => m,
        };
        let Message::Text(text) = message else {
            continue;
        };
        let Ok(v) = serde_json::from_str::<Value>(text.as_str()) else {
            continue;
        };
        match v["op"].as_str() {
            Some("status") if v["level"] == StatusLevel::Error as u8 => {
                refusals.push(v["message"].as_str().unwrap_or("refused").to_string());
            }
            Some("parameterValues") if v["id"] == REQUEST_ID => {
                let _ = ws.close(None).await;
                if !refusals.is_empty() {
                    return Err(CallError::Refused {
                        message: refusals.join("; "),
                    });
                }
                let mut values = Map::new();
                for p in v["parameters"].as_array().into_iter().flatten() {
                    if let Some(name) = p["name"].as_str() {
                        values.insert(name.to_string(), p["value"].clone());
                    }
                }
                return Ok(values);
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_typed_value_is_json_when_it_reads_as_json_and_text_otherwise() {
        assert_eq!(value_from_text("2"), Value::from(2));
        assert_eq!(value_from_text("\"x\""), Value::from("x"));
        assert_eq!(
            value_from_text("median3 temporal"),
            Value::from("median3 temporal")
        );
    }
}
