//! The Zenoh sink: a device's channels published on a Zenoh session, beside (or instead of)
//! the WebSocket server, by a publisher thread of its own (the same encoders, so the same
//! messages and schemas). Per channel, by its weight:
//!
//! - heavy (images, clouds): congestion control *drop*, so a slow subscriber or a cut link
//!   loses the oldest messages, never stalls the rest; the subscriber sees the gap in the
//!   sequence numbers;
//! - small (calibration, transforms, status, motor, measurements): *block* at a higher
//!   priority, so they are never dropped behind heavy ones (Zenoh closes a link that stays
//!   blocked for 5 s, as the WebSocket server closes a client whose small messages pile up).
//!
//! Nothing is encoded for a key no subscriber matches, and the chain computes only what the
//! matched keys need. Calibration, camera info and transforms are put once and then answered
//! to every query on their keys, so a late joiner gets them with a `get`. `PREFIX/ID/@channels`
//! answers the catalogue (keys, schemas); `PREFIX/ID/@srv/NAME` serves the live server's
//! services as queries (JSON request in, JSON reply or error out).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde_json::json;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::Wait;

use crate::channels::catalogue::{self, MessageFormat, Stream, Weight};
use crate::channels::header::RecordingHeader;
use crate::control::Control;
use crate::process::demand::Demand;
use crate::pubsub::{self, ros2_graph, Attachment, PubSubError, PubSubOptions};
use crate::stream::access::ControlAccess;
use crate::stream::outbox::Payload;
use crate::stream::publish::{Channels, PublisherThread, PublishingSink, Transport};
use crate::stream::services::{self, Service};
use crate::stream::settings::LiveSettings;

/// How long a request may wait for the daemon's answer (as on the WebSocket server).
const SERVICE_TIMEOUT: Duration = Duration::from_secs(30);
/// Latched messages kept per key for late joiners (the transforms are several).
const LATCHED_KEPT: usize = 8;

/// One device of the session, as the Zenoh sink publishes it.
pub struct ZenohDevice<'a> {
    /// Its key's last chunk (its serial, or `--zenoh-id`).
    pub id: String,
    pub header: &'a RecordingHeader,
    pub ground_truth: bool,
    /// Where its requests go; `None`: it serves no services.
    pub control: Option<Control>,
    /// Who may call them (a query names the token as `?token=…`).
    pub access: ControlAccess,
    /// Its topics' namespace as a ROS 2 node's (`/kinect/ID` when a session has several
    /// Kinects; `None`: `/kinect/…`).
    pub namespace: Option<String>,
}

/// ROS 2's graph on Zenoh, which the ROS 2 format joins (docs/ros2.md).
#[derive(Clone, Copy, Debug)]
pub struct RosGraph {
    /// The ROS domain id (`ROS_DOMAIN_ID`) of the topic keys and tokens.
    pub domain: u32,
}

/// The encoding a stream's messages carry in `format`: the message encoding with the
/// schema's name (`application/protobuf;foxglove.PointCloud`,
/// `application/cdr;sensor_msgs/msg/PointCloud2`), so a subscriber knows what it holds.
pub fn stream_encoding(stream: Stream, format: MessageFormat) -> Encoding {
    let schema = stream.schema_in(format).name;
    match stream.message_encoding_in(format) {
        "json" => Encoding::APPLICATION_JSON.with_schema(schema),
        "cdr" => Encoding::APPLICATION_CDR.with_schema(schema),
        _ => Encoding::APPLICATION_PROTOBUF.with_schema(schema),
    }
}

struct StreamPublisher {
    stream: Stream,
    key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    matching: Arc<AtomicBool>,
    sequence: AtomicU64,
    /// The same messages on the stream's ROS 2 topic key, in the ROS 2 format.
    ros: Option<RosPublisher>,
}

impl StreamPublisher {
    /// Whether a subscriber of its key or of its ROS 2 topic is there.
    fn matched(&self) -> bool {
        self.matching.load(Ordering::Relaxed)
            || self
                .ros
                .as_ref()
                .is_some_and(|r| r.matching.load(Ordering::Relaxed))
    }
}

/// A stream's ROS 2 topic as `rmw_zenoh` sees a publisher of it.
struct RosPublisher {
    topic: ros2_graph::RosTopic,
    key: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    matching: Arc<AtomicBool>,
    sequence: AtomicU64,
    /// Its entity id in kinectd's node, and its GID.
    entity: u64,
    gid: [u8; 16],
    /// Its place in ROS 2's graph (and, transient local, its history's), while it lives.
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
}

/// What the session's Zenoh side has done, for the status and the report.
#[derive(Default)]
struct Counters {
    messages: AtomicU64,
    bytes: AtomicU64,
    failed: AtomicU64,
    queries: AtomicU64,
    bad_requests: AtomicU64,
    /// Service calls refused for want of the token.
    refused_control: AtomicU64,
    ros_messages: AtomicU64,
}

/// A device's publishers and its latched messages.
struct DevicePublishers {
    device_key: String,
    streams: Vec<StreamPublisher>,
    latched: Mutex<Vec<(Stream, ZBytes, Attachment)>>,
    settings: Arc<LiveSettings>,
    counters: Arc<Counters>,
    format: MessageFormat,
}

/// A buffer the publisher shares, seen as bytes by Zenoh without a copy.
struct SharedBuffer<T: ?Sized>(Arc<T>);

impl<T: AsRef<[u8]> + ?Sized> AsRef<[u8]> for SharedBuffer<T> {
    fn as_ref(&self) -> &[u8] {
        (*self.0).as_ref()
    }
}

fn zbytes_of(payload: Payload) -> ZBytes {
    let (head, body) = payload.into_parts();
    let mut writer = ZBytes::writer();
    writer.append(ZBytes::from(bytes::Bytes::from_owner(SharedBuffer(head))));
    if let Some(body) = body {
        writer.append(ZBytes::from(bytes::Bytes::from_owner(SharedBuffer(body))));
    }
    writer.finish()
}

impl DevicePublishers {
    fn find(&self, stream: Stream) -> Option<&StreamPublisher> {
        self.streams.iter().find(|s| s.stream == stream)
    }

    fn demand(&self) -> Demand {
        let matched = self
            .streams
            .iter()
            .filter(|s| s.matched())
            .map(|s| s.stream);
        catalogue::demand_of(matched, self.settings.points_decimation())
    }

    fn any_matching(&self) -> bool {
        self.streams.iter().any(StreamPublisher::matched)
    }

    fn put(&self, stream: Stream, nanos: u64, bytes: ZBytes) {
        let Some(target) = self.find(stream) else {
            return;
        };
        let latched = stream.latched();
        if !latched && !target.matched() {
            return;
        }
        if let Some(ros) = &target.ros {
            self.put_ros(ros, nanos, &bytes);
        }
        let attachment = Attachment {
            log_time: nanos,
            sequence: target.sequence.fetch_add(1, Ordering::Relaxed) + 1,
        };
        if latched {
            let mut kept = self.latched.lock().unwrap_or_else(|p| p.into_inner());
            if kept.iter().filter(|(s, _, _)| *s == stream).count() == LATCHED_KEPT {
                let oldest = kept.iter().position(|(s, _, _)| *s == stream);
                if let Some(i) = oldest {
                    kept.remove(i);
                }
            }
            kept.push((stream, bytes.clone(), attachment));
        }
        let len = bytes.len() as u64;
        match target
            .publisher
            .put(bytes)
            .attachment(attachment.encode())
            .wait()
        {
            Ok(()) => {
                self.counters.messages.fetch_add(1, Ordering::Relaxed);
                self.counters.bytes.fetch_add(len, Ordering::Relaxed);
            }
            Err(e) => {
                if self.counters.failed.fetch_add(1, Ordering::Relaxed) == 0 {
                    tracing::warn!("zenoh: put on {} failed: {e}", target.key);
                }
            }
        }
    }

    /// Puts a message on its ROS 2 topic, with the attachment `rmw_zenoh` reads.
    fn put_ros(&self, ros: &RosPublisher, nanos: u64, bytes: &ZBytes) {
        let transient = ros.topic.transient_local;
        if !transient && !ros.matching.load(Ordering::Relaxed) {
            return;
        }
        let sequence = ros.sequence.fetch_add(1, Ordering::Relaxed) + 1;
        let attachment = ros2_graph::attachment(sequence, nanos, &ros.gid);
        match ros
            .publisher
            .put(bytes.clone())
            .attachment(&attachment[..])
            .wait()
        {
            Ok(()) => {
                self.counters.ros_messages.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => {
                if self.counters.failed.fetch_add(1, Ordering::Relaxed) == 0 {
                    tracing::warn!("zenoh: put on {} failed: {e}", ros.key);
                }
            }
        }
    }

    /// Answers a late joiner of a transient-local ROS 2 topic (a query on its history key)
    /// with the last message kept for it, on the topic's key.
    fn answer_history(&self, stream: Stream, query: &Query) {
        self.counters.queries.fetch_add(1, Ordering::Relaxed);
        let Some(ros) = self.find(stream).and_then(|s| s.ros.as_ref()) else {
            return;
        };
        if let Some((bytes, kept)) = self.kept(stream).pop() {
            let attachment = ros2_graph::attachment(kept.sequence, kept.log_time, &ros.gid);
            let sent = query
                .reply(ros.key.as_str(), bytes)
                .encoding(stream_encoding(stream, self.format))
                .attachment(&attachment[..])
                .wait();
            if let Err(e) = sent {
                tracing::debug!("zenoh: a reply on {} failed: {e}", ros.key);
            }
        }
    }

    /// The latched messages kept for `stream`, oldest first.
    fn kept(&self, stream: Stream) -> Vec<(ZBytes, Attachment)> {
        self.latched
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .filter(|(s, _, _)| *s == stream)
            .map(|(_, b, a)| (b.clone(), *a))
            .collect()
    }

    /// Answers a query on a latched key with the messages kept for it.
    fn answer_latched(&self, stream: Stream, query: &Query) {
        self.counters.queries.fetch_add(1, Ordering::Relaxed);
        let Some(target) = self.find(stream) else {
            return;
        };
        for (bytes, attachment) in self.kept(stream) {
            let sent = query
                .reply(target.key.as_str(), bytes)
                .encoding(stream_encoding(stream, self.format))
                .attachment(attachment.encode())
                .wait();
            if let Err(e) = sent {
                tracing::debug!("zenoh: a reply on {} failed: {e}", target.key);
            }
        }
    }

    /// The catalogue of this device's keys, as the WebSocket server advertises its channels.
    fn catalogue(&self) -> String {
        let channels: Vec<serde_json::Value> = self
            .streams
            .iter()
            .map(|s| {
                let schema = s.stream.schema_in(self.format);
                json!({
                    "key": s.key,
                    "topic": s.stream.topic_in(self.format),
                    "encoding": s.stream.message_encoding_in(self.format),
                    "schemaName": schema.name,
                    "schemaEncoding": schema.encoding,
                    "schema": schema.text(),
                    "latched": s.stream.latched(),
                })
            })
            .collect();
        json!({ "device": self.device_key, "channels": channels }).to_string()
    }
}

struct ZenohChannels(Arc<DevicePublishers>);

impl Channels for ZenohChannels {
    fn wants(&self, stream: Stream) -> bool {
        self.0.find(stream).is_some_and(StreamPublisher::matched)
    }

    fn publish(&self, stream: Stream, nanos: u64, data: &[u8]) {
        self.0.put(stream, nanos, ZBytes::from(data));
    }

    fn publish_shared(&self, stream: Stream, nanos: u64, data: Payload) {
        self.0.put(stream, nanos, zbytes_of(data));
    }

    fn settings(&self) -> &LiveSettings {
        &self.0.settings
    }
}

/// A service call waiting for the request thread.
struct PendingCall {
    service: Service,
    control: Control,
    query: Query,
}

/// The session's Zenoh side: one session for every device, and one thread that serves the
/// requests (so a measurement that takes a while holds no Zenoh thread).
struct Shared {
    session: zenoh::Session,
    counters: Arc<Counters>,
    /// Shared with the services' queryables (not `Shared` itself, which they would keep
    /// alive); taken at the end, which ends the request thread.
    calls: Arc<Mutex<Option<mpsc::Sender<PendingCall>>>>,
    requests: Option<JoinHandle<()>>,
    /// kinectd's node in ROS 2's graph, in the ROS 2 format.
    _node_token: Option<zenoh::liveliness::LivelinessToken>,
}

impl Shared {
    fn close(mut self) -> Vec<String> {
        drop(self.calls.lock().unwrap_or_else(|p| p.into_inner()).take());
        if let Some(t) = self.requests.take() {
            let _ = t.join();
        }
        let zid = self.session.zid();
        if let Err(e) = self.session.close().wait() {
            tracing::warn!("zenoh: closing the session: {e}");
        }
        let c = &self.counters;
        let mut lines = vec![format!(
            "zenoh: session {zid}: {} messages put ({} bytes), {} queries answered, {} bad request(s)",
            c.messages.load(Ordering::Relaxed),
            c.bytes.load(Ordering::Relaxed),
            c.queries.load(Ordering::Relaxed),
            c.bad_requests.load(Ordering::Relaxed),
        )];
        let refused = c.refused_control.load(Ordering::Relaxed);
        if refused > 0 {
            lines.push(format!(
                "zenoh: {refused} service call(s) refused for want of the token"
            ));
        }
        let ros = c.ros_messages.load(Ordering::Relaxed);
        if ros > 0 {
            lines.push(format!("zenoh: {ros} messages put on ROS 2 topics"));
        }
        let failed = c.failed.load(Ordering::Relaxed);
        if failed > 0 {
            lines.push(format!("zenoh: {failed} message(s) could not be put"));
        }
        lines
    }
}

/// One device's publishers on the session, for a [`PublishingSink`].
pub struct ZenohPublishers {
    device: Arc<DevicePublishers>,
    shared: Arc<Shared>,
}

/// The Zenoh sink of one device.
pub type ZenohSink = PublishingSink<ZenohPublishers>;

impl ZenohSink {
    /// Opens one session and declares every device's publishers, latched keys, catalogue
    /// and services, its messages in `format`; a sink (with its publisher thread) per
    /// device, in the order given.
    pub fn open_all(
        options: &PubSubOptions,
        devices: &[ZenohDevice<'_>],
        settings: Arc<LiveSettings>,
        format: MessageFormat,
        ros: RosGraph,
    ) -> Result<Vec<ZenohSink>, PubSubError> {
        let session = pubsub::session::open(options)?;
        let zid = session.zid().to_string();
        // In the ROS 2 format kinectd is a ROS 2 node too: each stream with a ROS 2 message
        // is one of its topics.
        let graph = match format {
            MessageFormat::Ros2 => Some(Graph {
                domain: ros.domain,
                zid: zid.clone(),
                zid_bytes: session.zid().to_le_bytes(),
                entities: AtomicU64::new(0),
            }),
            MessageFormat::Foxglove => None,
        };
        let node_token = match &graph {
            Some(g) => {
                let key = ros2_graph::node_token(g.domain, &g.zid);
                let token = session.liveliness().declare_token(key.clone()).wait();
                Some(token.map_err(declare_error("a liveliness token", &key))?)
            }
            None => None,
        };
        let counters = Arc::new(Counters::default());
        let (calls, inbox) = mpsc::channel::<PendingCall>();
        let serving = Arc::clone(&counters);
        let requests = std::thread::Builder::new()
            .name("kinectd-zenoh-requests".into())
            .spawn(move || serve_calls(inbox, serving))
            .map_err(PubSubError::Thread)?;
        let shared = Arc::new(Shared {
            session: session.clone(),
            counters: Arc::clone(&counters),
            calls: Arc::new(Mutex::new(Some(calls))),
            requests: Some(requests),
            _node_token: node_token,
        });
        let mut sinks = Vec::new();
        for spec in devices {
            let device_key = pubsub::device_key(&options.prefix, &spec.id)?;
            let device = Arc::new(declare_device(
                &session,
                &device_key,
                spec,
                graph.as_ref(),
                DeviceSharing {
                    settings: Arc::clone(&settings),
                    counters: Arc::clone(&counters),
                    format,
                },
            )?);
            let services = spec.control.as_ref().map(|c| (c, &spec.access));
            declare_answers(&session, &device, services, &shared)?;
            let publisher = PublisherThread::spawn(
                "kinectd-zenoh-publish",
                ZenohChannels(Arc::clone(&device)),
                spec.header,
                format,
            )
            .map_err(PubSubError::Thread)?;
            let publishers = ZenohPublishers {
                device,
                shared: Arc::clone(&shared),
            };
            sinks.push(ZenohSink::new(publishers, publisher, spec.header, format));
        }
        Ok(sinks)
    }

    /// The device's key (`PREFIX/ID`).
    pub fn device_key(&self) -> &str {
        &self.transport().device.device_key
    }

    /// The session's Zenoh id.
    pub fn zid(&self) -> String {
        self.transport().shared.session.zid().to_string()
    }
}

fn declare_error<'k>(
    what: &'static str,
    key: &'k str,
) -> impl FnOnce(zenoh::Error) -> PubSubError + 'k {
    move |e| PubSubError::Declare {
        what,
        key: key.to_string(),
        reason: e.to_string(),
    }
}

/// The session's place in ROS 2's graph: its domain, its id, the next entity id.
struct Graph {
    domain: u32,
    zid: String,
    zid_bytes: [u8; 16],
    entities: AtomicU64,
}

/// What every device of a session shares.
struct DeviceSharing {
    settings: Arc<LiveSettings>,
    counters: Arc<Counters>,
    format: MessageFormat,
}

/// A publisher with a listener that keeps `matching` saying whether anyone subscribes.
fn matched_publisher(
    session: &zenoh::Session,
    key: &str,
    stream: Stream,
    format: MessageFormat,
) -> Result<(zenoh::pubsub::Publisher<'static>, Arc<AtomicBool>), PubSubError> {
    let (congestion, priority) = match stream.weight() {
        Weight::Heavy => (CongestionControl::Drop, Priority::Data),
        Weight::Small => (CongestionControl::Block, Priority::DataHigh),
    };
    let publisher = session
        .declare_publisher(key.to_string())
        .encoding(stream_encoding(stream, format))
        .congestion_control(congestion)
        .priority(priority)
        .wait()
        .map_err(declare_error("a publisher", key))?;
    let matching = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&matching);
    publisher
        .matching_listener()
        .callback(move |status| flag.store(status.matching(), Ordering::Relaxed))
        .background()
        .wait()
        .map_err(declare_error("a matching listener", key))?;
    if let Ok(status) = publisher.matching_status().wait() {
        matching.fetch_or(status.matching(), Ordering::Relaxed);
    }
    Ok((publisher, matching))
}

/// `stream`'s ROS 2 topic: its publisher, and its token in ROS 2's graph (with a history
/// token when it is transient local).
fn declare_ros_topic(
    session: &zenoh::Session,
    graph: &Graph,
    stream: Stream,
    namespace: Option<&str>,
) -> Result<Option<RosPublisher>, PubSubError> {
    let Some(topic) = ros2_graph::RosTopic::of(stream, namespace) else {
        return Ok(None);
    };
    let entity = graph.entities.fetch_add(1, Ordering::Relaxed) + 1;
    let key = topic.data_key(graph.domain);
    let (publisher, matching) = matched_publisher(session, &key, stream, MessageFormat::Ros2)?;
    let mut tokens = Vec::new();
    let mut token_keys = vec![topic.publisher_token(graph.domain, &graph.zid, entity)];
    if topic.transient_local {
        token_keys.push(ros2_graph::history_key(&key, &graph.zid, entity));
    }
    for token_key in token_keys {
        let token = session.liveliness().declare_token(token_key.clone()).wait();
        tokens.push(token.map_err(declare_error("a liveliness token", &token_key))?);
    }
    Ok(Some(RosPublisher {
        gid: ros2_graph::gid(&graph.zid_bytes, entity),
        entity,
        topic,
        key,
        publisher,
        matching,
        sequence: AtomicU64::new(0),
        _tokens: tokens,
    }))
}

fn declare_device(
    session: &zenoh::Session,
    device_key: &str,
    spec: &ZenohDevice<'_>,
    graph: Option<&Graph>,
    sharing: DeviceSharing,
) -> Result<DevicePublishers, PubSubError> {
    let DeviceSharing {
        settings,
        counters,
        format,
    } = sharing;
    let mut streams = Vec::new();
    for stream in Stream::ALL {
        if stream == Stream::GroundTruthDepth && !spec.ground_truth {
            continue;
        }
        let key = pubsub::stream_key(device_key, stream);
        let (publisher, matching) = matched_publisher(session, &key, stream, format)?;
        let ros = match graph {
            Some(graph) => declare_ros_topic(session, graph, stream, spec.namespace.as_deref())?,
            None => None,
        };
        streams.push(StreamPublisher {
            stream,
            key,
            publisher,
            matching,
            sequence: AtomicU64::new(0),
            ros,
        });
    }
    Ok(DevicePublishers {
        device_key: device_key.to_string(),
        streams,
        latched: Mutex::new(Vec::new()),
        settings,
        counters,
        format,
    })
}

/// Declares the queryables of a device: its latched keys, its catalogue, its services.
fn declare_answers(
    session: &zenoh::Session,
    device: &Arc<DevicePublishers>,
    services: Option<(&Control, &ControlAccess)>,
    shared: &Arc<Shared>,
) -> Result<(), PubSubError> {
    for s in device.streams.iter().filter(|s| s.stream.latched()) {
        let (answering, stream) = (Arc::clone(device), s.stream);
        session
            .declare_queryable(s.key.clone())
            .callback(move |query| answering.answer_latched(stream, &query))
            .background()
            .wait()
            .map_err(declare_error("a queryable", &s.key))?;
    }
    for s in &device.streams {
        let Some(ros) = s.ros.as_ref().filter(|r| r.topic.transient_local) else {
            continue;
        };
        let key = ros2_graph::history_key(&ros.key, &session.zid().to_string(), ros.entity);
        let (answering, stream) = (Arc::clone(device), s.stream);
        session
            .declare_queryable(key.clone())
            .callback(move |query| answering.answer_history(stream, &query))
            .background()
            .wait()
            .map_err(declare_error("a queryable", &key))?;
    }
    let key = format!("{}/{}", device.device_key, pubsub::CHANNELS_CHUNK);
    let catalogue = device.catalogue();
    let counters = Arc::clone(&device.counters);
    let answer_key = key.clone();
    session
        .declare_queryable(key.clone())
        .callback(move |query| {
            counters.queries.fetch_add(1, Ordering::Relaxed);
            let _ = query
                .reply(answer_key.as_str(), catalogue.as_str())
                .encoding(Encoding::APPLICATION_JSON)
                .wait();
        })
        .background()
        .wait()
        .map_err(declare_error("a queryable", &key))?;
    let Some((control, access)) = services else {
        return Ok(());
    };
    for service in Service::ALL {
        let key = pubsub::service_key(&device.device_key, service);
        let (control, exact, access) = (control.clone(), key.clone(), access.clone());
        let (calls, counters) = (Arc::clone(&shared.calls), Arc::clone(&shared.counters));
        session
            .declare_queryable(key.clone())
            .callback(move |query| {
                // Only a query naming the service itself calls it.
                if query.key_expr().as_str() != exact {
                    return;
                }
                counters.queries.fetch_add(1, Ordering::Relaxed);
                if let Err(reason) = access.allows(query.parameters().get("token")) {
                    counters.refused_control.fetch_add(1, Ordering::Relaxed);
                    let message = format!("{}: {reason}", service.name());
                    let _ = query
                        .reply_err(message)
                        .encoding(Encoding::TEXT_PLAIN)
                        .wait();
                    return;
                }
                let call = PendingCall {
                    service,
                    control: control.clone(),
                    query,
                };
                let calls = calls.lock().unwrap_or_else(|p| p.into_inner());
                let refused = match calls.as_ref() {
                    Some(calls) => calls.send(call).err().map(|e| e.0),
                    None => Some(call),
                };
                if let Some(call) = refused {
                    let _ = call.query.reply_err("the daemon is stopping").wait();
                }
            })
            .background()
            .wait()
            .map_err(declare_error("a queryable", &key))?;
    }
    Ok(())
}

/// The request thread: parses each call's JSON, asks the daemon, replies (or replies an
/// error saying why), one call at a time, until the sink closes.
fn serve_calls(inbox: mpsc::Receiver<PendingCall>, counters: Arc<Counters>) {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!("zenoh: cannot serve requests: {e}");
            return;
        }
    };
    for call in inbox {
        let name = call.service.name();
        let payload = call
            .query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let reply =
            match services::parse_request(call.service, services::SERVICE_ENCODING, &payload) {
                Err(e) => {
                    counters.bad_requests.fetch_add(1, Ordering::Relaxed);
                    Err(format!("{name}: {e}"))
                }
                Ok(request) => {
                    tracing::info!("zenoh: {name} called");
                    // The timer is made inside the runtime, which drives it.
                    let answer = runtime.block_on(async {
                        tokio::time::timeout(SERVICE_TIMEOUT, call.control.call(request)).await
                    });
                    match answer {
                        Ok(Ok(value)) => Ok(value),
                        Ok(Err(e)) => Err(format!("{name}: {e}")),
                        Err(_) => Err(format!(
                        "{name}: no answer within {} s (is the source still delivering frames?)",
                        SERVICE_TIMEOUT.as_secs()
                    )),
                    }
                }
            };
        let key = call.query.key_expr().clone();
        let sent = match reply {
            Ok(value) => call
                .query
                .reply(key, value.to_string())
                .encoding(Encoding::APPLICATION_JSON)
                .wait(),
            Err(message) => {
                tracing::info!("zenoh: {message}");
                call.query
                    .reply_err(message)
                    .encoding(Encoding::TEXT_PLAIN)
                    .wait()
            }
        };
        if let Err(e) = sent {
            tracing::debug!("zenoh: a reply to {name} failed: {e}");
        }
    }
}

impl Transport for ZenohPublishers {
    fn name(&self) -> &'static str {
        "zenoh"
    }

    fn demand(&self) -> Demand {
        self.device.demand()
    }

    fn anyone_listening(&self) -> bool {
        self.device.any_matching()
    }

    fn status_fields(
        &self,
        skipped: u64,
        small_dropped: u64,
    ) -> Vec<(&'static str, serde_json::Value)> {
        let matched = self.device.streams.iter().filter(|s| s.matched()).count();
        vec![
            ("zenoh_keys_subscribed", matched.into()),
            ("zenoh_captures_skipped", skipped.into()),
            ("zenoh_small_dropped", small_dropped.into()),
        ]
    }

    fn finish(self) -> Vec<String> {
        let ZenohPublishers { device, shared } = self;
        drop(device);
        // One session serves every Kinect of a run: the last sink to finish closes it.
        match Arc::try_unwrap(shared) {
            Ok(shared) => shared.close(),
            Err(_) => Vec::new(),
        }
    }
}
