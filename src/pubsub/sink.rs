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

use crate::daemon::control::Control;
use crate::daemon::sink::Sink;
use crate::frame::Capture;
use crate::pubsub::{self, Attachment, PubSubError, PubSubOptions};
use crate::record::codec;
use crate::record::writer::RecordingHeader;
use crate::source::SideEvent;
use crate::stream::catalogue::{self, Demand, MessageFormat, Stream, Weight};
use crate::stream::outbox::Payload;
use crate::stream::publish::{Channels, PublisherThread};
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
}

/// What the session's Zenoh side has done, for the status and the report.
#[derive(Default)]
struct Counters {
    messages: AtomicU64,
    bytes: AtomicU64,
    failed: AtomicU64,
    queries: AtomicU64,
    bad_requests: AtomicU64,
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
            .filter(|s| s.matching.load(Ordering::Relaxed))
            .map(|s| s.stream);
        catalogue::demand_of(matched, self.settings.points_decimation())
    }

    fn any_matching(&self) -> bool {
        self.streams
            .iter()
            .any(|s| s.matching.load(Ordering::Relaxed))
    }

    fn put(&self, stream: Stream, nanos: u64, bytes: ZBytes) {
        let Some(target) = self.find(stream) else {
            return;
        };
        let latched = stream.latched();
        if !latched && !target.matching.load(Ordering::Relaxed) {
            return;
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

    /// Answers a query on a latched key with the messages kept for it.
    fn answer_latched(&self, stream: Stream, query: &Query) {
        self.counters.queries.fetch_add(1, Ordering::Relaxed);
        let Some(target) = self.find(stream) else {
            return;
        };
        let kept: Vec<(ZBytes, Attachment)> = self
            .latched
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .filter(|(s, _, _)| *s == stream)
            .map(|(_, b, a)| (b.clone(), *a))
            .collect();
        for (bytes, attachment) in kept {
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
        self.0
            .find(stream)
            .is_some_and(|s| s.matching.load(Ordering::Relaxed))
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
        let failed = c.failed.load(Ordering::Relaxed);
        if failed > 0 {
            lines.push(format!("zenoh: {failed} message(s) could not be put"));
        }
        lines
    }
}

pub struct ZenohSink {
    device: Arc<DevicePublishers>,
    shared: Arc<Shared>,
    publisher: PublisherThread,
    pending_header: Option<RecordingHeader>,
}

impl ZenohSink {
    /// Opens one session and declares every device's publishers, latched keys, catalogue
    /// and services, its messages in `format`; a sink (with its publisher thread) per
    /// device, in the order given.
    pub fn open_all(
        options: &PubSubOptions,
        devices: &[ZenohDevice<'_>],
        settings: Arc<LiveSettings>,
        format: MessageFormat,
    ) -> Result<Vec<ZenohSink>, PubSubError> {
        let session = pubsub::session::open(options)?;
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
        });
        let mut sinks = Vec::new();
        for spec in devices {
            let device_key = pubsub::device_key(&options.prefix, &spec.id)?;
            let device = Arc::new(declare_device(
                &session,
                &device_key,
                spec.ground_truth,
                Arc::clone(&settings),
                Arc::clone(&counters),
                format,
            )?);
            declare_answers(&session, &device, spec.control.as_ref(), &shared)?;
            let publisher = PublisherThread::spawn(
                "kinectd-zenoh-publish",
                ZenohChannels(Arc::clone(&device)),
                spec.header.frames.clone(),
                format,
            )
            .map_err(PubSubError::Thread)?;
            sinks.push(ZenohSink {
                device,
                shared: Arc::clone(&shared),
                publisher,
                pending_header: Some(spec.header.clone()),
            });
        }
        Ok(sinks)
    }

    /// The device's key (`PREFIX/ID`).
    pub fn device_key(&self) -> &str {
        &self.device.device_key
    }

    /// The session's Zenoh id.
    pub fn zid(&self) -> String {
        self.shared.session.zid().to_string()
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

fn declare_device(
    session: &zenoh::Session,
    device_key: &str,
    ground_truth: bool,
    settings: Arc<LiveSettings>,
    counters: Arc<Counters>,
    format: MessageFormat,
) -> Result<DevicePublishers, PubSubError> {
    let mut streams = Vec::new();
    for stream in Stream::ALL {
        if stream == Stream::GroundTruthDepth && !ground_truth {
            continue;
        }
        let key = pubsub::stream_key(device_key, stream);
        let (congestion, priority) = match stream.weight() {
            Weight::Heavy => (CongestionControl::Drop, Priority::Data),
            Weight::Small => (CongestionControl::Block, Priority::DataHigh),
        };
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(stream_encoding(stream, format))
            .congestion_control(congestion)
            .priority(priority)
            .wait()
            .map_err(declare_error("a publisher", &key))?;
        let matching = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&matching);
        publisher
            .matching_listener()
            .callback(move |status| flag.store(status.matching(), Ordering::Relaxed))
            .background()
            .wait()
            .map_err(declare_error("a matching listener", &key))?;
        if let Ok(status) = publisher.matching_status().wait() {
            matching.fetch_or(status.matching(), Ordering::Relaxed);
        }
        streams.push(StreamPublisher {
            stream,
            key,
            publisher,
            matching,
            sequence: AtomicU64::new(0),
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
    control: Option<&Control>,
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
    let Some(control) = control else {
        return Ok(());
    };
    for service in Service::ALL {
        let key = pubsub::service_key(&device.device_key, service);
        let (control, exact) = (control.clone(), key.clone());
        let (calls, counters) = (Arc::clone(&shared.calls), Arc::clone(&shared.counters));
        session
            .declare_queryable(key.clone())
            .callback(move |query| {
                // Only a query naming the service itself calls it.
                if query.key_expr().as_str() != exact {
                    return;
                }
                counters.queries.fetch_add(1, Ordering::Relaxed);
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

impl Sink for ZenohSink {
    fn demand(&self) -> Demand {
        self.device.demand()
    }

    fn capture(&mut self, capture: &Arc<Capture>) {
        // Through the publisher thread, which may wait on a blocked link; the chain never.
        if let Some(header) = self.pending_header.take() {
            let nanos = codec::unix_nanos(capture.depth.info.host_wall);
            for (stream, data) in codec::header_messages(&header, nanos, self.device.format) {
                self.publisher.message(stream, nanos, &data);
            }
        }
        if self.device.any_matching() {
            self.publisher.capture(capture);
        }
    }

    fn side_event(&mut self, event: &SideEvent) {
        self.publisher.side_event(event);
    }

    fn message(&mut self, stream: Stream, nanos: u64, data: &[u8]) {
        self.publisher.message(stream, nanos, data);
    }

    fn status(&mut self, nanos: u64, status: &serde_json::Value) {
        self.publisher.status(nanos, status);
    }

    fn status_fields(&self) -> Vec<(&'static str, serde_json::Value)> {
        let (skipped, small_dropped) = self.publisher.counts();
        let matched = self
            .device
            .streams
            .iter()
            .filter(|s| s.matching.load(Ordering::Relaxed))
            .count();
        vec![
            ("zenoh_keys_subscribed", matched.into()),
            ("zenoh_captures_skipped", skipped.into()),
            ("zenoh_small_dropped", small_dropped.into()),
        ]
    }

    fn dropped(&self) -> Vec<String> {
        self.publisher.dropped_lines("zenoh")
    }

    fn finish(mut self: Box<Self>) -> Vec<String> {
        self.publisher.stop();
        let skipped = self.publisher.skipped_lines("zenoh");
        let shared = Arc::clone(&self.shared);
        drop(self);
        // One session serves every Kinect of a run: the last sink to finish closes it.
        let mut lines = match Arc::try_unwrap(shared) {
            Ok(shared) => shared.close(),
            Err(_) => Vec::new(),
        };
        lines.extend(skipped);
        lines
    }
}
