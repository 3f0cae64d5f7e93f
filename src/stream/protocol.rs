//! The Foxglove WebSocket protocol (`foxglove.websocket.v1`) on the wire: the JSON operations
//! and binary frames the server sends and the client requests it reads, for both ends
//! (the server in [`super::server`], `kinectd subscribe` in [`super::client`]). Parsing
//! checks every length against the bytes actually there.
//!
//! Spec: github.com/foxglove/ws-protocol, docs/spec.md.

use serde_json::{json, Value};
use thiserror::Error;

/// The WebSocket subprotocol clients ask for.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Server → client binary opcodes.
pub const OP_MESSAGE_DATA: u8 = 1;
pub const OP_TIME: u8 = 2;
pub const OP_SERVICE_CALL_RESPONSE: u8 = 3;
/// Client → server binary opcodes.
pub const OP_CLIENT_MESSAGE_DATA: u8 = 1;
pub const OP_SERVICE_CALL_REQUEST: u8 = 2;

/// Bytes before the payload of a message-data frame: opcode, subscription id, timestamp.
pub const MESSAGE_DATA_HEADER: usize = 1 + 4 + 8;

/// Status levels of the `status` operation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StatusLevel {
    Info = 0,
    Warning = 1,
    Error = 2,
}

#[derive(Debug, Error, PartialEq)]
pub enum ProtocolError {
    #[error("not JSON: {0}")]
    NotJson(String),
    #[error("not a JSON object with a string \"op\"")]
    NoOp,
    #[error("\"{op}\": field \"{field}\" is missing or not {expected}")]
    Field {
        op: String,
        field: &'static str,
        expected: &'static str,
    },
    #[error("binary message is empty")]
    EmptyBinary,
    #[error(
        "binary message with opcode {opcode} is {got} bytes, shorter than its {needed}-byte header"
    )]
    ShortBinary {
        opcode: u8,
        needed: usize,
        got: usize,
    },
    #[error("unknown binary opcode {0}")]
    UnknownOpcode(u8),
    #[error("service call names an encoding of {claimed} bytes; only {left} follow")]
    EncodingLength { claimed: usize, left: usize },
}

/// A channel as the server advertises it.
#[derive(Clone, Debug, PartialEq)]
pub struct AdvertisedChannel {
    pub id: u32,
    pub topic: String,
    pub encoding: String,
    pub schema_name: String,
    /// The schema: base64 of the FileDescriptorSet for protobuf, the text for JSON schemas.
    pub schema: String,
    pub schema_encoding: String,
    /// Whether the server keeps the channel's last messages and sends them to every client
    /// that subscribes (advertised as kinectd's `"latched": true`; other servers omit it).
    pub latched: bool,
}

/// What a client asks of the server in a text message.
#[derive(Clone, Debug, PartialEq)]
pub enum ClientRequest {
    /// (subscription id, channel id) pairs.
    Subscribe(Vec<(u32, u32)>),
    Unsubscribe(Vec<u32>),
    /// Parameter names (empty: all) and the request id to answer with.
    GetParameters {
        names: Vec<String>,
        id: Option<String>,
    },
    /// (name, value) pairs and the request id to answer with.
    SetParameters {
        parameters: Vec<(String, Value)>,
        id: Option<String>,
    },
    /// An operation of the protocol kinectd does not serve (client publishing, parameters,
    /// connection graph, assets).
    Unsupported(String),
}

/// A binary message from a client.
#[derive(Debug, PartialEq)]
pub enum ClientBinary<'a> {
    MessageData {
        channel: u32,
        payload: &'a [u8],
    },
    ServiceCall {
        service: u32,
        call: u32,
        encoding: &'a str,
        payload: &'a [u8],
    },
}

/// What the server says, as a client reads it.
#[derive(Clone, Debug, PartialEq)]
pub enum ServerText {
    ServerInfo {
        name: String,
        session_id: Option<String>,
    },
    Advertise(Vec<AdvertisedChannel>),
    Unadvertise(Vec<u32>),
    Status {
        level: u64,
        message: String,
    },
    Other(String),
}

fn field_u32(v: &Value, op: &str, field: &'static str) -> Result<u32, ProtocolError> {
    v.get(field)
        .and_then(Value::as_u64)
        .and_then(|n| u32::try_from(n).ok())
        .ok_or_else(|| ProtocolError::Field {
            op: op.to_string(),
            field,
            expected: "an integer within 0..2^32",
        })
}

fn field_array<'a>(
    v: &'a Value,
    op: &str,
    field: &'static str,
) -> Result<&'a Vec<Value>, ProtocolError> {
    v.get(field)
        .and_then(Value::as_array)
        .ok_or_else(|| ProtocolError::Field {
            op: op.to_string(),
            field,
            expected: "an array",
        })
}

fn field_str<'a>(v: &'a Value, op: &str, field: &'static str) -> Result<&'a str, ProtocolError> {
    v.get(field)
        .and_then(Value::as_str)
        .ok_or_else(|| ProtocolError::Field {
            op: op.to_string(),
            field,
            expected: "a string",
        })
}

fn parse_json(text: &str) -> Result<(Value, String), ProtocolError> {
    let v: Value = serde_json::from_str(text).map_err(|e| ProtocolError::NotJson(e.to_string()))?;
    let op = v
        .get("op")
        .and_then(Value::as_str)
        .ok_or(ProtocolError::NoOp)?
        .to_string();
    Ok((v, op))
}

/// Reads a client's text message.
pub fn parse_client_text(text: &str) -> Result<ClientRequest, ProtocolError> {
    let (v, op) = parse_json(text)?;
    match op.as_str() {
        "subscribe" => {
            let mut pairs = Vec::new();
            for s in field_array(&v, &op, "subscriptions")? {
                pairs.push((field_u32(s, &op, "id")?, field_u32(s, &op, "channelId")?));
            }
            Ok(ClientRequest::Subscribe(pairs))
        }
        "unsubscribe" => {
            let ids = field_array(&v, &op, "subscriptionIds")?
                .iter()
                .map(|id| {
                    id.as_u64()
                        .and_then(|n| u32::try_from(n).ok())
                        .ok_or_else(|| ProtocolError::Field {
                            op: op.clone(),
                            field: "subscriptionIds",
                            expected: "an array of integers within 0..2^32",
                        })
                })
                .collect::<Result<_, _>>()?;
            Ok(ClientRequest::Unsubscribe(ids))
        }
        "getParameters" => {
            let names = field_array(&v, &op, "parameterNames")?
                .iter()
                .map(|n| {
                    n.as_str()
                        .map(String::from)
                        .ok_or_else(|| ProtocolError::Field {
                            op: op.clone(),
                            field: "parameterNames",
                            expected: "an array of strings",
                        })
                })
                .collect::<Result<_, _>>()?;
            Ok(ClientRequest::GetParameters {
                names,
                id: v.get("id").and_then(Value::as_str).map(String::from),
            })
        }
        "setParameters" => {
            let mut parameters = Vec::new();
            for p in field_array(&v, &op, "parameters")? {
                let name = field_str(p, &op, "name")?.to_string();
                parameters.push((name, p.get("value").cloned().unwrap_or(Value::Null)));
            }
            Ok(ClientRequest::SetParameters {
                parameters,
                id: v.get("id").and_then(Value::as_str).map(String::from),
            })
        }
        _ => Ok(ClientRequest::Unsupported(op)),
    }
}

/// The `parameterValues` operation.
pub fn parameter_values(values: &[(&str, Value)], id: Option<&str>) -> String {
    let parameters: Vec<Value> = values
        .iter()
        .map(|(name, value)| json!({ "name": name, "value": value }))
        .collect();
    let mut reply = json!({ "op": "parameterValues", "parameters": parameters });
    if let Some(id) = id {
        reply["id"] = Value::from(id);
    }
    reply.to_string()
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(bytes[at..at + 4].try_into().expect("four bytes"))
}

/// Reads a client's binary message.
pub fn parse_client_binary(bytes: &[u8]) -> Result<ClientBinary<'_>, ProtocolError> {
    let (&opcode, _) = bytes.split_first().ok_or(ProtocolError::EmptyBinary)?;
    let need = |needed: usize| {
        if bytes.len() < needed {
            Err(ProtocolError::ShortBinary {
                opcode,
                needed,
                got: bytes.len(),
            })
        } else {
            Ok(())
        }
    };
    match opcode {
        OP_CLIENT_MESSAGE_DATA => {
            need(5)?;
            Ok(ClientBinary::MessageData {
                channel: read_u32(bytes, 1),
                payload: &bytes[5..],
            })
        }
        OP_SERVICE_CALL_REQUEST => {
            need(13)?;
            let claimed = read_u32(bytes, 9) as usize;
            let left = bytes.len() - 13;
            if claimed > left {
                return Err(ProtocolError::EncodingLength { claimed, left });
            }
            let encoding = std::str::from_utf8(&bytes[13..13 + claimed]).unwrap_or("");
            Ok(ClientBinary::ServiceCall {
                service: read_u32(bytes, 1),
                call: read_u32(bytes, 5),
                encoding,
                payload: &bytes[13 + claimed..],
            })
        }
        other => Err(ProtocolError::UnknownOpcode(other)),
    }
}

/// The `serverInfo` operation, the first thing a client receives.
pub fn server_info(
    name: &str,
    session_id: &str,
    metadata: &[(&str, String)],
    services: bool,
) -> String {
    let metadata: serde_json::Map<String, Value> = metadata
        .iter()
        .map(|(k, v)| (k.to_string(), Value::String(v.clone())))
        .collect();
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": match services {
            true => json!(["parameters", "services"]),
            false => json!(["parameters"]),
        },
        "supportedEncodings": match services {
            true => json!([crate::stream::services::SERVICE_ENCODING]),
            false => json!([]),
        },
        "metadata": metadata,
        "sessionId": session_id,
    })
    .to_string()
}

pub fn advertise(channels: &[AdvertisedChannel]) -> String {
    let channels: Vec<Value> = channels
        .iter()
        .map(|c| {
            let mut channel = json!({
                "id": c.id,
                "topic": c.topic,
                "encoding": c.encoding,
                "schemaName": c.schema_name,
                "schema": c.schema,
                "schemaEncoding": c.schema_encoding,
            });
            if c.latched {
                channel["latched"] = json!(true);
            }
            channel
        })
        .collect();
    json!({ "op": "advertise", "channels": channels }).to_string()
}

pub fn status(level: StatusLevel, message: &str) -> String {
    json!({ "op": "status", "level": level as u8, "message": message }).to_string()
}

pub fn service_call_failure(service: u32, call: u32, message: &str) -> String {
    json!({
        "op": "serviceCallFailure",
        "serviceId": service,
        "callId": call,
        "message": message,
    })
    .to_string()
}

/// A service call's answer: opcode, service id, call id, encoding, payload.
pub fn service_call_response(service: u32, call: u32, encoding: &str, payload: &[u8]) -> Vec<u8> {
    service_frame(OP_SERVICE_CALL_RESPONSE, service, call, encoding, payload)
}

/// A client's service call: opcode, service id, call id, encoding, payload.
pub fn service_call_request(service: u32, call: u32, encoding: &str, payload: &[u8]) -> Vec<u8> {
    service_frame(OP_SERVICE_CALL_REQUEST, service, call, encoding, payload)
}

fn service_frame(opcode: u8, service: u32, call: u32, encoding: &str, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(13 + encoding.len() + payload.len());
    out.push(opcode);
    out.extend_from_slice(&service.to_le_bytes());
    out.extend_from_slice(&call.to_le_bytes());
    out.extend_from_slice(&(encoding.len() as u32).to_le_bytes());
    out.extend_from_slice(encoding.as_bytes());
    out.extend_from_slice(payload);
    out
}

/// A service call response as a client reads it: (service, call, payload).
pub fn parse_service_call_response(bytes: &[u8]) -> Result<(u32, u32, &[u8]), ProtocolError> {
    let (&opcode, _) = bytes.split_first().ok_or(ProtocolError::EmptyBinary)?;
    if opcode != OP_SERVICE_CALL_RESPONSE {
        return Err(ProtocolError::UnknownOpcode(opcode));
    }
    if bytes.len() < 13 {
        return Err(ProtocolError::ShortBinary {
            opcode,
            needed: 13,
            got: bytes.len(),
        });
    }
    let claimed = read_u32(bytes, 9) as usize;
    let left = bytes.len() - 13;
    if claimed > left {
        return Err(ProtocolError::EncodingLength { claimed, left });
    }
    Ok((
        read_u32(bytes, 1),
        read_u32(bytes, 5),
        &bytes[13 + claimed..],
    ))
}

/// A message-data frame's header: opcode, subscription id, log time (ns); the payload follows.
pub fn message_data_header(subscription: u32, log_time: u64) -> [u8; MESSAGE_DATA_HEADER] {
    let mut header = [0; MESSAGE_DATA_HEADER];
    header[0] = OP_MESSAGE_DATA;
    header[1..5].copy_from_slice(&subscription.to_le_bytes());
    header[5..].copy_from_slice(&log_time.to_le_bytes());
    header
}

/// A client's `subscribe` operation.
pub fn subscribe(pairs: &[(u32, u32)]) -> String {
    let subscriptions: Vec<Value> = pairs
        .iter()
        .map(|(id, channel)| json!({ "id": id, "channelId": channel }))
        .collect();
    json!({ "op": "subscribe", "subscriptions": subscriptions }).to_string()
}

/// Reads the server's text message, as a client.
pub fn parse_server_text(text: &str) -> Result<ServerText, ProtocolError> {
    let (v, op) = parse_json(text)?;
    match op.as_str() {
        "serverInfo" => Ok(ServerText::ServerInfo {
            name: field_str(&v, &op, "name")?.to_string(),
            session_id: v.get("sessionId").and_then(Value::as_str).map(String::from),
        }),
        "advertise" => {
            let mut channels = Vec::new();
            for c in field_array(&v, &op, "channels")? {
                channels.push(AdvertisedChannel {
                    id: field_u32(c, &op, "id")?,
                    topic: field_str(c, &op, "topic")?.to_string(),
                    encoding: field_str(c, &op, "encoding")?.to_string(),
                    schema_name: field_str(c, &op, "schemaName")?.to_string(),
                    schema: field_str(c, &op, "schema")?.to_string(),
                    schema_encoding: c
                        .get("schemaEncoding")
                        .and_then(Value::as_str)
                        .unwrap_or("")
                        .to_string(),
                    latched: c.get("latched").and_then(Value::as_bool).unwrap_or(false),
                });
            }
            Ok(ServerText::Advertise(channels))
        }
        "unadvertise" => Ok(ServerText::Unadvertise(
            field_array(&v, &op, "channelIds")?
                .iter()
                .filter_map(|id| id.as_u64().and_then(|n| u32::try_from(n).ok()))
                .collect(),
        )),
        "status" => Ok(ServerText::Status {
            level: v.get("level").and_then(Value::as_u64).unwrap_or(0),
            message: field_str(&v, &op, "message")?.to_string(),
        }),
        _ => Ok(ServerText::Other(op)),
    }
}

/// A message-data frame as a client reads it: (subscription, log time, payload).
pub fn parse_message_data(bytes: &[u8]) -> Result<(u32, u64, &[u8]), ProtocolError> {
    let (&opcode, _) = bytes.split_first().ok_or(ProtocolError::EmptyBinary)?;
    if opcode != OP_MESSAGE_DATA {
        return Err(ProtocolError::UnknownOpcode(opcode));
    }
    if bytes.len() < MESSAGE_DATA_HEADER {
        return Err(ProtocolError::ShortBinary {
            opcode,
            needed: MESSAGE_DATA_HEADER,
            got: bytes.len(),
        });
    }
    let time = u64::from_le_bytes(bytes[5..13].try_into().expect("eight bytes"));
    Ok((read_u32(bytes, 1), time, &bytes[MESSAGE_DATA_HEADER..]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_subscribe_request_gives_its_subscription_and_channel_ids() {
        let text =
            r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":3},{"id":8,"channelId":4}]}"#;
        assert_eq!(
            parse_client_text(text),
            Ok(ClientRequest::Subscribe(vec![(7, 3), (8, 4)]))
        );
        assert_eq!(
            parse_client_text(&subscribe(&[(7, 3), (8, 4)])),
            parse_client_text(text)
        );
    }

    #[test]
    fn malformed_requests_are_errors_that_name_what_is_wrong() {
        assert!(matches!(
            parse_client_text("{not json"),
            Err(ProtocolError::NotJson(_))
        ));
        assert_eq!(parse_client_text("[1,2]"), Err(ProtocolError::NoOp));
        let negative = r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":3}]}"#;
        assert!(matches!(
            parse_client_text(negative),
            Err(ProtocolError::Field { field: "id", .. })
        ));
        let huge = r#"{"op":"unsubscribe","subscriptionIds":[4294967296]}"#;
        assert!(parse_client_text(huge).is_err());
    }

    #[test]
    fn operations_kinectd_does_not_serve_are_named() {
        assert_eq!(
            parse_client_text(r#"{"op":"subscribeConnectionGraph"}"#),
            Ok(ClientRequest::Unsupported(
                "subscribeConnectionGraph".into()
            ))
        );
    }

    #[test]
    fn parameter_requests_give_names_values_and_the_id_to_answer() {
        assert_eq!(
            parse_client_text(r#"{"op":"getParameters","parameterNames":["a"],"id":"q"}"#),
            Ok(ClientRequest::GetParameters {
                names: vec!["a".into()],
                id: Some("q".into())
            })
        );
        assert_eq!(
            parse_client_text(r#"{"op":"setParameters","parameters":[{"name":"a","value":3}]}"#),
            Ok(ClientRequest::SetParameters {
                parameters: vec![("a".into(), Value::from(3))],
                id: None
            })
        );
        assert!(parse_client_text(r#"{"op":"setParameters","parameters":[{"value":3}]}"#).is_err());
    }

    #[test]
    fn binary_requests_never_read_past_their_bytes() {
        assert_eq!(parse_client_binary(&[]), Err(ProtocolError::EmptyBinary));
        assert!(matches!(
            parse_client_binary(&[2, 0, 0]),
            Err(ProtocolError::ShortBinary { .. })
        ));
        let mut call = vec![2];
        call.extend_from_slice(&1u32.to_le_bytes());
        call.extend_from_slice(&9u32.to_le_bytes());
        call.extend_from_slice(&1000u32.to_le_bytes());
        call.extend_from_slice(b"json");
        assert_eq!(
            parse_client_binary(&call),
            Err(ProtocolError::EncodingLength {
                claimed: 1000,
                left: 4
            })
        );
        assert_eq!(
            parse_client_binary(&[9, 1]),
            Err(ProtocolError::UnknownOpcode(9))
        );
    }

    #[test]
    fn message_data_frames_carry_subscription_time_and_payload() {
        let mut frame = message_data_header(5, 1_700_000_000_123).to_vec();
        frame.extend_from_slice(b"abc");
        assert_eq!(frame.len(), MESSAGE_DATA_HEADER + 3);
        assert_eq!(
            parse_message_data(&frame),
            Ok((5, 1_700_000_000_123, &b"abc"[..]))
        );
        assert!(parse_message_data(&frame[..10]).is_err());
    }

    #[test]
    fn advertised_channels_read_back_as_written() {
        let channel = AdvertisedChannel {
            id: 3,
            topic: "/kinect/points".into(),
            encoding: "protobuf".into(),
            schema_name: "foxglove.PointCloud".into(),
            schema: crate::channels::base64::encode(b"descriptor"),
            schema_encoding: "protobuf".into(),
            latched: false,
        };
        let camera_info = AdvertisedChannel {
            id: 4,
            topic: "/kinect/depth/camera_info".into(),
            schema_name: "foxglove.CameraCalibration".into(),
            latched: true,
            ..channel.clone()
        };
        let both = vec![channel, camera_info];
        assert_eq!(
            parse_server_text(&advertise(&both)),
            Ok(ServerText::Advertise(both))
        );
    }
}
