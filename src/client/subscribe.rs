//! `kinectd subscribe`: a client of the live stream. It subscribes to the topics asked for,
//! prints each message as a line (JSON with `--json`: JSON channels as they are, Foxglove
//! messages summarised), and can save everything it receives as MCAP with the advertised
//! schemas, finished properly on Ctrl-C.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::PathBuf;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use prost::Message as _;
use serde_json::{json, Value};
use thiserror::Error;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::Message;

use crate::output::PendingOutput;
use crate::stop::StopSignal;
use crate::stream::access;
use crate::stream::protocol::{self, AdvertisedChannel, ServerText};

/// Where `kinectd subscribe` connects unless told.
pub const DEFAULT_URL: &str = "ws://127.0.0.1:8765";
/// The topic subscribed to when none is given.
pub const DEFAULT_TOPIC: &str = crate::channels::schema::TOPIC_STATUS;

#[derive(Debug, Error)]
pub enum SubscribeError {
    #[error("{url}: not a WebSocket URL (ws://HOST:PORT)")]
    Url { url: String },
    #[error("{url}: connection refused at {address}: no kinectd serves there; start one with `kinectd run --source …` (it serves {DEFAULT_URL} unless --listen says otherwise), or give the address a running one printed")]
    Refused { url: String, address: String },
    #[error("{url}: cannot connect to {address}: {source}")]
    Connect {
        url: String,
        address: String,
        source: std::io::Error,
    },
    #[error("{url}: the WebSocket handshake failed: {reason}")]
    Handshake { url: String, reason: String },
    #[error("{url}: {reason}")]
    Token { url: String, reason: String },
    #[error("{url}: {reason}")]
    Lost { url: String, reason: String },
    #[error("{url}: the server sent a malformed message: {source}")]
    Protocol {
        url: String,
        source: protocol::ProtocolError,
    },
    #[error("{url}: no channel has topic {topic}; the server offers: {available}")]
    NoSuchTopic {
        url: String,
        topic: String,
        available: String,
    },
    #[error("{url}: the server sent no channel list within {seconds} s")]
    NoAdvertise { url: String, seconds: u64 },
    #[error("{}: {what}: {source}", path.display())]
    Save {
        path: PathBuf,
        what: &'static str,
        source: mcap::McapError,
    },
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    #[error("cannot start the client: {0}")]
    Runtime(std::io::Error),
}

pub struct SubscribeOptions {
    pub url: String,
    /// Exact topics; empty means [`DEFAULT_TOPIC`].
    pub topics: Vec<String>,
    /// Stop after this many messages.
    pub count: Option<u64>,
    pub json: bool,
    /// Save every message received here (MCAP), finished at the end.
    pub save: Option<PendingOutput>,
    /// End after this long, whatever has arrived.
    pub timeout: Option<Duration>,
}

/// How long without a message before the subscriber says what it is waiting for (and a
/// latched channel counts as having sent all it holds).
/// Longer than the status channel's once a second, which arrives a little late at times.
pub const QUIET: Duration = Duration::from_millis(1500);

/// Why a subscription ended before it had received its `count`, besides the server closing.
#[derive(Debug, Clone, PartialEq)]
pub enum Shortfall {
    /// Every channel subscribed to is latched and has sent all it holds: these topics.
    LatchedSentAll { topics: Vec<String> },
    /// The `timeout` passed.
    TimedOut { after: Duration },
}

/// How a subscription ended and what it received.
#[derive(Debug, Default)]
pub struct SubscribeReport {
    pub messages: BTreeMap<String, u64>,
    pub bytes: u64,
    pub saved: Option<PathBuf>,
    /// Why the server ended the session, if it did.
    pub closed_by_server: Option<String>,
    pub interrupted: bool,
    /// Why it ended short of its count or at its timeout, if it did.
    pub shortfall: Option<Shortfall>,
}

impl SubscribeReport {
    pub fn total(&self) -> u64 {
        self.messages.values().sum()
    }

    /// Why `count` messages did not arrive, when the subscription knows (a server that
    /// closed says so itself).
    pub fn unmet(&self, count: Option<u64>) -> Option<String> {
        let total = self.total();
        let n = count.filter(|&n| total < n)?;
        match self.shortfall.as_ref()? {
            Shortfall::LatchedSentAll { topics } => {
                Some(format!(
                "--count {n} cannot be met: {} latched and sent all {} ({total} {}); a latched \
                 channel sends again only when what it holds changes",
                topics.join(" and "),
                if topics.len() == 1 { "it holds" } else { "they hold" },
                messages(total),
            ))
            }
            Shortfall::TimedOut { after } => Some(format!(
                "--timeout {} s passed after {total} of {n} messages",
                after.as_secs_f64()
            )),
        }
    }
}

/// "message" or "messages", for `n` of them.
fn messages(n: u64) -> &'static str {
    if n == 1 {
        "message"
    } else {
        "messages"
    }
}

/// The MCAP file being saved, with the channels declared so far.
struct Saver {
    writer: mcap::Writer<File>,
    pending: PendingOutput,
    /// subscription id → (MCAP channel id, sequence).
    channels: BTreeMap<u32, (u16, u32)>,
}

impl Saver {
    fn save_error(&self, what: &'static str) -> impl FnOnce(mcap::McapError) -> SubscribeError {
        let path = self.pending.target().to_path_buf();
        move |source| SubscribeError::Save { path, what, source }
    }
}

/// A subscribed channel.
struct Subscribed {
    channel: AdvertisedChannel,
}

/// What a quiet spell (no message for [`QUIET`]) means for the channels subscribed to: a line
/// for each, saying what is awaited or that a latched channel has sent all it holds.
fn quiet_lines(
    subscribed: &BTreeMap<u32, Subscribed>,
    received: &BTreeMap<String, u64>,
) -> Vec<String> {
    let quiet = QUIET.as_secs_f64();
    subscribed
        .values()
        .map(|s| {
            let topic = &s.channel.topic;
            match (s.channel.latched, received.get(topic).copied().unwrap_or(0)) {
                (true, 0) => format!(
                    "waiting for {topic} (latched, and nothing was published on it yet)"
                ),
                (true, n) => format!(
                    "{topic} is latched and has sent all it holds ({n} {}); it sends again only when that changes",
                    messages(n)
                ),
                (false, _) => format!("waiting for {topic} (no message for {quiet} s)"),
            }
        })
        .collect()
}

/// The latched channels subscribed to, if every one is latched and has sent something: after
/// a quiet spell they have sent all they hold.
fn all_latched_and_sent(
    subscribed: &BTreeMap<u32, Subscribed>,
    received: &BTreeMap<String, u64>,
) -> Option<Vec<String>> {
    let sent_all = |s: &Subscribed| s.channel.latched && received.contains_key(&s.channel.topic);
    (!subscribed.is_empty() && subscribed.values().all(sent_all)).then(|| {
        subscribed
            .values()
            .map(|s| s.channel.topic.clone())
            .collect()
    })
}

/// Connects, subscribes and prints (through `print`) until `count` messages, the server
/// closing, the timeout, or `stop`. After a second without a message it says (through
/// `notice`) what it waits for; when every channel is latched and has sent all it holds
/// before `count`, it ends (the report's `shortfall` says so).
pub fn subscribe(
    options: SubscribeOptions,
    stop: &StopSignal,
    print: &mut dyn FnMut(&str),
    notice: &mut dyn FnMut(&str),
) -> Result<SubscribeReport, SubscribeError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()
        .map_err(SubscribeError::Runtime)?;
    runtime.block_on(session(options, stop, print, notice))
}

fn host_port(url: &str) -> Option<String> {
    let rest = url.strip_prefix("ws://")?;
    let authority = rest.split(['/', '?']).next()?;
    if authority.is_empty() {
        return None;
    }
    Some(if authority.contains(':') && !authority.ends_with(']') {
        authority.to_string()
    } else {
        format!("{authority}:80")
    })
}

/// A client connection to a kinectd (or any Foxglove WebSocket) server.
pub(crate) type Connection = tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>;

/// Connects to `url` and completes the handshake with the protocol's subprotocol.
pub(crate) async fn connect(url: &str) -> Result<Connection, SubscribeError> {
    let address = host_port(url).ok_or_else(|| SubscribeError::Url { url: url.into() })?;
    let mut request = url
        .into_client_request()
        .map_err(|_| SubscribeError::Url { url: url.into() })?;
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        protocol::SUBPROTOCOL.parse().expect("a valid header value"),
    );
    // The daemon's token, unless the URL carries one (as the URL the daemon prints does).
    if !url.contains("token=") {
        let port = address
            .rsplit(':')
            .next()
            .and_then(|p| p.parse().ok())
            .unwrap_or(80);
        let token = access::client_token(None, port).map_err(|e| SubscribeError::Token {
            url: url.into(),
            reason: e.to_string(),
        })?;
        if let Some(token) = token {
            let value = format!("Bearer {}", token.as_str());
            request.headers_mut().insert(
                "Authorization",
                value.parse().expect("a token is letters and digits"),
            );
        }
    }
    let tcp = tokio::net::TcpStream::connect(&address)
        .await
        .map_err(|source| match source.kind() {
            std::io::ErrorKind::ConnectionRefused => SubscribeError::Refused {
                url: url.into(),
                address: address.clone(),
            },
            _ => SubscribeError::Connect {
                url: url.into(),
                address: address.clone(),
                source,
            },
        })?;
    let _ = tcp.set_nodelay(true);
    let config = WebSocketConfig::default()
        .max_message_size(Some(256 << 20))
        .max_frame_size(Some(256 << 20));
    let (ws, _) = tokio_tungstenite::client_async_with_config(request, tcp, Some(config))
        .await
        .map_err(|e| SubscribeError::Handshake {
            url: url.into(),
            reason: handshake_refusal(e),
        })?;
    Ok(ws)
}

/// What a failed handshake says: a server's refusal gives its status and its reason.
fn handshake_refusal(e: tokio_tungstenite::tungstenite::Error) -> String {
    match e {
        tokio_tungstenite::tungstenite::Error::Http(response) => {
            let body = response
                .body()
                .as_deref()
                .map(|b| String::from_utf8_lossy(b).trim().to_string())
                .filter(|b| !b.is_empty());
            match body {
                Some(reason) => format!("refused ({}): {reason}", response.status()),
                None => format!("refused ({})", response.status()),
            }
        }
        other => other.to_string(),
    }
}

async fn session(
    options: SubscribeOptions,
    stop: &StopSignal,
    print: &mut dyn FnMut(&str),
    notice: &mut dyn FnMut(&str),
) -> Result<SubscribeReport, SubscribeError> {
    let url = options.url.clone();
    let mut ws = connect(&url).await?;
    let topics = if options.topics.is_empty() {
        vec![DEFAULT_TOPIC.to_string()]
    } else {
        options.topics.clone()
    };
    let mut saver = match options.save {
        Some(pending) => {
            let file = File::create(pending.path()).map_err(|source| SubscribeError::Save {
                path: pending.target().to_path_buf(),
                what: "creating the file",
                source: mcap::McapError::Io(source),
            })?;
            let writer = mcap::WriteOptions::new()
                .profile("")
                .create(file)
                .map_err(|source| SubscribeError::Save {
                    path: pending.target().to_path_buf(),
                    what: "starting the recording",
                    source,
                })?;
            Some(Saver {
                writer,
                pending,
                channels: BTreeMap::new(),
            })
        }
        None => None,
    };
    let mut subscribed: BTreeMap<u32, Subscribed> = BTreeMap::new();
    let mut report = SubscribeReport::default();
    let started = tokio::time::Instant::now();
    const ADVERTISE_WAIT: Duration = Duration::from_secs(10);
    // The last message (or the subscription), and whether this quiet spell was told.
    let mut last_message = started;
    let mut quiet_told = false;
    loop {
        if stop.is_raised() {
            report.interrupted = true;
            break;
        }
        if options.count.is_some_and(|n| report.total() >= n) {
            break;
        }
        if let Some(after) = options.timeout.filter(|&t| started.elapsed() >= t) {
            report.shortfall = Some(Shortfall::TimedOut { after });
            break;
        }
        if !subscribed.is_empty() && !quiet_told && last_message.elapsed() >= QUIET {
            quiet_told = true;
            if options.count.is_some() {
                if let Some(topics) = all_latched_and_sent(&subscribed, &report.messages) {
                    report.shortfall = Some(Shortfall::LatchedSentAll { topics });
                    break;
                }
            }
            for line in quiet_lines(&subscribed, &report.messages) {
                notice(&line);
            }
        }
        if subscribed.is_empty() && started.elapsed() > ADVERTISE_WAIT {
            return Err(SubscribeError::NoAdvertise {
                url,
                seconds: ADVERTISE_WAIT.as_secs(),
            });
        }
        let next = tokio::time::timeout(Duration::from_millis(100), ws.next()).await;
        let message = match next {
            Err(_) => continue,
            Ok(None) => {
                report.closed_by_server = Some("the connection ended".into());
                break;
            }
            Ok(Some(Err(e))) => {
                return Err(SubscribeError::Lost {
                    url,
                    reason: e.to_string(),
                })
            }
            Ok(Some(Ok(m))) => m,
        };
        match message {
            Message::Text(text) => {
                let parsed = protocol::parse_server_text(text.as_str()).map_err(|source| {
                    SubscribeError::Protocol {
                        url: url.clone(),
                        source,
                    }
                })?;
                match parsed {
                    ServerText::Advertise(channels) => {
                        let mut pairs = Vec::new();
                        for topic in &topics {
                            let Some(channel) = channels.iter().find(|c| &c.topic == topic) else {
                                if subscribed.is_empty() {
                                    return Err(SubscribeError::NoSuchTopic {
                                        url,
                                        topic: topic.clone(),
                                        available: channels
                                            .iter()
                                            .map(|c| c.topic.as_str())
                                            .collect::<Vec<_>>()
                                            .join(" "),
                                    });
                                }
                                continue;
                            };
                            let id = subscribed.len() as u32 + 1;
                            if let Some(saver) = saver.as_mut() {
                                declare(saver, id, channel)?;
                            }
                            pairs.push((id, channel.id));
                            subscribed.insert(
                                id,
                                Subscribed {
                                    channel: channel.clone(),
                                },
                            );
                        }
                        if !pairs.is_empty() {
                            last_message = tokio::time::Instant::now();
                            let request = protocol::subscribe(&pairs);
                            ws.send(Message::text(request)).await.map_err(|e| {
                                SubscribeError::Lost {
                                    url: url.clone(),
                                    reason: e.to_string(),
                                }
                            })?;
                        }
                    }
                    ServerText::Status { level, message } => {
                        let line = if options.json {
                            json!({ "status": { "level": level, "message": message } }).to_string()
                        } else {
                            format!("server status ({level}): {message}")
                        };
                        print(&line);
                    }
                    _ => {}
                }
            }
            Message::Binary(bytes) => {
                let Ok((subscription, log_time, payload)) = protocol::parse_message_data(&bytes)
                else {
                    // Other binary operations (time, service replies) are not asked for.
                    continue;
                };
                let Some(sub) = subscribed.get(&subscription) else {
                    continue;
                };
                *report
                    .messages
                    .entry(sub.channel.topic.clone())
                    .or_insert(0) += 1;
                report.bytes += payload.len() as u64;
                (last_message, quiet_told) = (tokio::time::Instant::now(), false);
                print(&describe(&sub.channel, log_time, payload, options.json));
                if let Some(saver) = saver.as_mut() {
                    let Some((channel_id, sequence)) = saver.channels.get_mut(&subscription) else {
                        continue;
                    };
                    let header = mcap::records::MessageHeader {
                        channel_id: *channel_id,
                        sequence: *sequence,
                        log_time,
                        publish_time: log_time,
                    };
                    *sequence = sequence.wrapping_add(1);
                    saver
                        .writer
                        .write_to_known_channel(&header, payload)
                        .map_err(saver.save_error("writing a message"))?;
                }
            }
            Message::Close(frame) => {
                report.closed_by_server = Some(
                    frame
                        .map(|f| f.reason.to_string())
                        .filter(|r| !r.is_empty())
                        .unwrap_or_else(|| "closed without a reason".into()),
                );
                break;
            }
            _ => {}
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(1), ws.close(None)).await;
    if let Some(mut saver) = saver {
        saver
            .writer
            .finish()
            .map_err(saver.save_error("finishing the recording"))?;
        drop(saver.writer);
        report.saved = Some(saver.pending.commit()?);
    }
    Ok(report)
}

/// Declares a subscribed channel, with its advertised schema, in the saved file.
fn declare(
    saver: &mut Saver,
    subscription: u32,
    c: &AdvertisedChannel,
) -> Result<(), SubscribeError> {
    let data = match c.schema_encoding.as_str() {
        "protobuf" => crate::channels::base64::decode(&c.schema).unwrap_or_default(),
        _ => c.schema.clone().into_bytes(),
    };
    let schema = saver
        .writer
        .add_schema(&c.schema_name, &c.schema_encoding, &data)
        .map_err(saver.save_error("declaring a schema"))?;
    let channel = saver
        .writer
        .add_channel(schema, &c.topic, &c.encoding, &BTreeMap::new())
        .map_err(saver.save_error("declaring a channel"))?;
    saver.channels.insert(subscription, (channel, 0));
    Ok(())
}

/// A line for one message: JSON channels as they are, Foxglove messages summarised.
fn describe(channel: &AdvertisedChannel, log_time: u64, payload: &[u8], as_json: bool) -> String {
    let content = content(channel.encoding == "json", &channel.schema_name, payload);
    if as_json {
        json!({
            "topic": channel.topic,
            "log_time_ns": log_time,
            "schema": channel.schema_name,
            "bytes": payload.len(),
            "message": content,
        })
        .to_string()
    } else {
        format!("{} {} {}", channel.topic, log_time, content)
    }
}

/// A message as a line shows it: a JSON message as it is, a Foxglove one summarised.
pub(crate) fn content(is_json: bool, schema: &str, payload: &[u8]) -> Value {
    match is_json {
        true => serde_json::from_slice(payload)
            .unwrap_or_else(|_| json!({ "invalid_json_bytes": payload.len() })),
        false => summary(schema, payload),
    }
}

fn summary(schema: &str, payload: &[u8]) -> Value {
    use foxglove::messages::{
        CameraCalibration, CompressedImage, FrameTransform, PointCloud, RawImage, SceneUpdate,
    };
    let undecodable = || json!({ "undecodable": schema });
    if schema.contains("/msg/") {
        return crate::channels::ros2::summary(schema, payload).unwrap_or_else(undecodable);
    }
    match schema {
        "foxglove.RawImage" => RawImage::decode(payload).map_or_else(
            |_| undecodable(),
            |m| json!({ "width": m.width, "height": m.height, "encoding": m.encoding, "frame_id": m.frame_id }),
        ),
        "foxglove.PointCloud" => PointCloud::decode(payload).map_or_else(
            |_| undecodable(),
            |m| json!({
                "points": m.data.len() / (m.point_stride.max(1) as usize),
                "frame_id": m.frame_id,
            }),
        ),
        "foxglove.CompressedImage" => CompressedImage::decode(payload).map_or_else(
            |_| undecodable(),
            |m| json!({ "format": m.format, "bytes": m.data.len(), "frame_id": m.frame_id }),
        ),
        "foxglove.CameraCalibration" => CameraCalibration::decode(payload).map_or_else(
            |_| undecodable(),
            |m| json!({ "width": m.width, "height": m.height, "k": m.k, "frame_id": m.frame_id }),
        ),
        "foxglove.FrameTransform" => FrameTransform::decode(payload).map_or_else(
            |_| undecodable(),
            |m| {
                let t = m.translation.unwrap_or_default();
                let q = m.rotation.unwrap_or_default();
                json!({
                    "parent_frame_id": m.parent_frame_id,
                    "child_frame_id": m.child_frame_id,
                    "translation": [t.x, t.y, t.z],
                    "rotation": [q.x, q.y, q.z, q.w],
                })
            },
        ),
        "foxglove.SceneUpdate" => SceneUpdate::decode(payload).map_or_else(
            |_| undecodable(),
            |m| {
                let entities: Vec<Value> = m
                    .entities
                    .iter()
                    .map(|e| {
                        json!({
                            "id": e.id,
                            "frame_id": e.frame_id,
                            "lines": e.lines.len(),
                            "cubes": e.cubes.len(),
                            "arrows": e.arrows.len(),
                            "texts": e.texts.iter().map(|t| t.text.as_str()).collect::<Vec<_>>(),
                        })
                    })
                    .collect();
                json!({ "entities": entities })
            },
        ),
        _ => json!({ "bytes": payload.len() }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transforms_are_summarised_by_their_frames() {
        let tf = crate::channels::codec::frame_transform(
            "base_link",
            "left_link",
            &nalgebra::Isometry3::translation(0.0, 0.0, 1.0),
            0,
        );
        let v = summary(
            "foxglove.FrameTransform",
            &crate::channels::codec::foxglove_bytes(&tf),
        );
        assert_eq!(v["parent_frame_id"], "base_link");
        assert_eq!(v["child_frame_id"], "left_link");
        assert_eq!(v["translation"], json!([0.0, 0.0, 1.0]));
    }

    #[test]
    fn urls_give_the_address_to_connect_to() {
        assert_eq!(
            host_port("ws://127.0.0.1:8765").as_deref(),
            Some("127.0.0.1:8765")
        );
        assert_eq!(host_port("ws://rig/").as_deref(), Some("rig:80"));
        assert_eq!(
            host_port("ws://127.0.0.1:8765/?token=abc").as_deref(),
            Some("127.0.0.1:8765")
        );
        assert_eq!(
            host_port("ws://127.0.0.1:8765?token=abc").as_deref(),
            Some("127.0.0.1:8765")
        );
        assert_eq!(host_port("http://x:1"), None);
        assert_eq!(host_port("ws://"), None);
    }
}
