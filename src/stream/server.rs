//! The live server: the Foxglove WebSocket protocol on a tokio runtime of its own thread.
//! Publishing is a non-blocking call from the pipeline's threads: it copies the message into
//! the outbox of each subscribed client ([`super::outbox`]) and wakes that client's task,
//! which alone waits on the client's socket. A slow client costs only itself.

use std::net::{SocketAddr, TcpListener as StdListener};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use futures_util::StreamExt;
use thiserror::Error;
use tokio::sync::{oneshot, Notify};
use tokio_tungstenite::tungstenite::handshake::server::{Request, Response};
use tokio_tungstenite::tungstenite::protocol::{Role, WebSocketConfig};
use tokio_tungstenite::tungstenite::Message;

use crate::channels::catalogue::{self, MessageFormat, Stream, Weight, POINTS_DECIMATION};
use crate::control::Control;
use crate::process::demand::Demand;
use crate::stream::access::{self, AccessPolicy, Grant};
use crate::stream::frames::{FrameWriter, ReadOnly};
use crate::stream::outbox::{Outbox, OutboxLimits, Outgoing, Payload};
use crate::stream::pins::{PinBudget, PINNED_BYTES};
use crate::stream::protocol::{self, ClientBinary, ClientRequest, StatusLevel};
use crate::stream::services::{self, Service, SERVICE_ENCODING};
use crate::stream::settings::LiveSettings;

/// The address the server listens on unless told otherwise.
pub const DEFAULT_LISTEN: &str = "127.0.0.1:8765";

/// Client messages are requests; nothing a client sends needs more.
const MAX_CLIENT_MESSAGE: usize = 1 << 20;
/// Bad requests logged per client.
const LOGGED_BAD_REQUESTS: u64 = 5;
/// Messages kept per latched channel for clients that subscribe late.
const LATCHED_KEPT: usize = 8;
/// Service calls one client may have waiting for answers: a flood of calls is refused at
/// the door instead of queueing work for the daemon.
const CALLS_IN_FLIGHT: usize = 8;
/// How long one message may take to go out before the client is dropped.
const WRITE_TIMEOUT: Duration = Duration::from_secs(10);
/// A write that has not gone out after this is blocked: it pins its payload ([`super::pins`]).
const BLOCKED_AFTER: Duration = Duration::from_millis(100);
/// How long a service call may wait for the daemon (a recording's end flushes its queue).
const SERVICE_TIMEOUT: Duration = Duration::from_secs(30);

#[derive(Debug, Error)]
pub enum ServeError {
    #[error("cannot listen on {addr}: the port is in use (another kinectd or Foxglove bridge?); give another with --listen {host}:PORT, --listen {host}:0 for any free port, or --no-listen")]
    Busy { addr: SocketAddr, host: String },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot start the live server: {0}")]
    Runtime(std::io::Error),
}

#[derive(Clone, Debug)]
pub struct ServerOptions {
    pub listen: SocketAddr,
    /// Sent to clients in `serverInfo`.
    pub name: String,
    pub metadata: Vec<(&'static str, String)>,
    pub limits: OutboxLimits,
    /// What clients may change (the protocol's parameters).
    pub settings: Arc<LiveSettings>,
    /// Where service calls go; no services are advertised without it.
    pub control: Option<Control>,
    /// Foxglove's schemas, or ROS 2 messages where a channel has one.
    pub format: MessageFormat,
    /// Who may connect, and who may control.
    pub access: AccessPolicy,
    /// Connections served at once (handshakes included); more are refused with 503.
    pub max_clients: usize,
    /// A client that subscribes to nothing and sends nothing for this long is closed
    /// (`None`: never).
    pub idle_timeout: Option<Duration>,
}

impl ServerOptions {
    /// Listening on `listen` by the `access` rules, named after the source it serves, with
    /// the default limits.
    pub fn new(listen: SocketAddr, source: &str, access: AccessPolicy) -> ServerOptions {
        ServerOptions {
            listen,
            name: format!("kinectd {}", env!("CARGO_PKG_VERSION")),
            metadata: vec![("source", source.to_string())],
            limits: OutboxLimits::default(),
            settings: Arc::new(LiveSettings::new(
                80,
                POINTS_DECIMATION as u8,
                Arc::default(),
            )),
            control: None,
            format: MessageFormat::Foxglove,
            access,
            max_clients: DEFAULT_MAX_CLIENTS,
            idle_timeout: Some(DEFAULT_IDLE_TIMEOUT),
        }
    }
}

/// How long a client may hold a connection subscribed to nothing and silent, unless told
/// (`run --idle-timeout`).
pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(60);

/// Connections served at once unless told (`run --max-clients`).
pub const DEFAULT_MAX_CLIENTS: usize = 64;
/// File descriptors kept for the daemon's own files (recordings, the device, its inputs):
/// clients never take the last of them.
const DESCRIPTORS_KEPT: u64 = 64;

/// At most `asked` connections, and never so many that they would leave the daemon fewer
/// than [`DESCRIPTORS_KEPT`] descriptors under its limit (`ulimit -n`, the unit's
/// `LimitNOFILE=`).
fn connection_cap(asked: usize) -> usize {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes one rlimit into the struct it is given, which lives here.
    let known = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) } == 0;
    if !known || limit.rlim_cur == libc::RLIM_INFINITY {
        return asked.max(1);
    }
    // The descriptors a process starts with (standard streams, the listener, the runtime's)
    // count too: a margin of 16.
    let free = limit.rlim_cur.saturating_sub(DESCRIPTORS_KEPT + 16);
    asked
        .min(usize::try_from(free).unwrap_or(usize::MAX))
        .max(1)
}

/// What the server has done so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServerStatistics {
    pub clients_now: usize,
    pub clients_served: u64,
    /// Clients disconnected for falling behind: even their small messages piled up, or
    /// they took nothing for [`WRITE_TIMEOUT`].
    pub clients_too_slow: u64,
    /// Clients closed for asking faster than they read the answers.
    pub clients_flooding: u64,
    /// Clients closed for breaking the WebSocket protocol (close codes 1002, 1007, 1009).
    pub clients_broke_protocol: u64,
    /// Clients closed for subscribing to nothing and saying nothing for the idle timeout.
    pub clients_idle: u64,
    /// Heavy messages replaced by newer ones before a slow client took them (all clients).
    pub heavy_dropped: u64,
    pub messages_sent: u64,
    /// Requests that were malformed or named unknown channels.
    pub bad_requests: u64,
    /// Handshakes refused: an origin not allowed, a wrong or missing token.
    pub refused_handshakes: u64,
    /// Service calls and parameter changes refused for want of the token.
    pub refused_control: u64,
}

struct ClientHandle {
    addr: SocketAddr,
    /// What this client's handshake entitles it to.
    grant: Grant,
    /// Its service calls not yet answered.
    calls_in_flight: AtomicUsize,
    /// Bad requests from this client, so that only the first few are logged.
    bad_requests: AtomicU64,
    /// channel id → subscription id.
    subscriptions: Mutex<Vec<(u32, u32)>>,
    outbox: Mutex<Outbox>,
    wake: Notify,
}

/// The last messages of a latched channel: (log time, payload).
type Latched = Vec<(u64, Payload)>;

/// One advertised channel: a stream of one device (its index in the session) under its
/// topic.
#[derive(Clone, Debug)]
pub struct LiveChannel {
    pub device: usize,
    pub stream: Stream,
    pub topic: String,
}

struct Shared {
    /// Channel id − 1 → (device, stream).
    streams: Vec<(usize, Stream)>,
    subscribers: Vec<AtomicUsize>,
    clients: Mutex<Vec<Arc<ClientHandle>>>,
    latched: Mutex<Vec<Latched>>,
    server_info: String,
    advertise: String,
    /// The `advertiseServices` message, when there are services.
    advertise_services: Option<String>,
    control: Option<Control>,
    access: AccessPolicy,
    limits: OutboxLimits,
    max_clients: usize,
    settings: Arc<LiveSettings>,
    clients_served: AtomicU64,
    clients_too_slow: AtomicU64,
    /// The payloads blocked writes hold, within a budget over all clients.
    pins: Arc<PinBudget>,
    clients_flooding: AtomicU64,
    clients_broke_protocol: AtomicU64,
    clients_idle: AtomicU64,
    idle_timeout: Option<Duration>,
    heavy_dropped: AtomicU64,
    messages_sent: AtomicU64,
    bad_requests: AtomicU64,
    refused_handshakes: AtomicU64,
    refused_control: AtomicU64,
}

/// Locks a mutex, taking the data even if a thread panicked holding it (every update here
/// leaves the data consistent between statements).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    fn channel_id(&self, device: usize, stream: Stream) -> Option<u32> {
        self.streams
            .iter()
            .position(|s| *s == (device, stream))
            .map(|i| i as u32 + 1)
    }

    fn stream(&self, channel: u32) -> Option<Stream> {
        let i = usize::try_from(channel).ok()?.checked_sub(1)?;
        self.streams.get(i).map(|(_, s)| *s)
    }

    /// Queues a reply; a client whose outbox is full is closed.
    /// Answers a client's request; a client whose answers pile up unread asks faster than
    /// it reads, and is closed for it.
    fn reply(&self, client: &ClientHandle, message: String) {
        let mut outbox = lock(&client.outbox);
        if outbox.push_control(Outgoing::Text(message)).is_err() {
            self.flooding(&mut outbox);
        }
        drop(outbox);
        client.wake.notify_one();
    }

    /// Closes a client that cannot keep up with what it subscribed to.
    fn too_slow(&self, outbox: &mut Outbox) {
        if !outbox.is_closing() {
            self.clients_too_slow.fetch_add(1, Ordering::Relaxed);
            outbox.close("this client fell too far behind: its small messages piled up");
        }
    }

    /// Closes a client that asks faster than it reads the answers: it misbehaves, it is not
    /// slow.
    fn flooding(&self, outbox: &mut Outbox) {
        if !outbox.is_closing() {
            self.clients_flooding.fetch_add(1, Ordering::Relaxed);
            outbox.close("this client asked faster than it read the answers");
        }
    }

    fn error(&self, client: &ClientHandle, message: String) {
        self.count_bad_request(client, &message);
        self.reply(client, protocol::status(StatusLevel::Error, &message));
    }

    /// Counts a refused request and logs it, the first few of each client only: a flood of
    /// bad requests must not become a flood of log lines.
    fn count_bad_request(&self, client: &ClientHandle, message: &str) {
        self.bad_requests.fetch_add(1, Ordering::Relaxed);
        self.log_limited(client, message);
    }

    /// Logs what a client did wrong, the first few times per client only.
    fn log_limited(&self, client: &ClientHandle, message: &str) {
        match client.bad_requests.fetch_add(1, Ordering::Relaxed) {
            n if n < LOGGED_BAD_REQUESTS => warn_client(client.addr, message),
            LOGGED_BAD_REQUESTS => warn_client(
                client.addr,
                "more bad requests; the rest are answered but not logged",
            ),
            _ => {}
        }
    }

    /// Refuses a control request from a client without the token; true if refused.
    fn refuse_control(&self, client: &ClientHandle, what: &str) -> bool {
        if client.grant.control {
            return false;
        }
        self.refused_control.fetch_add(1, Ordering::Relaxed);
        let message = format!("{what}: {}", self.access.control_refusal());
        // Refused, not malformed: logged like a bad request, counted on its own.
        self.log_limited(client, &message);
        self.reply(client, protocol::status(StatusLevel::Error, &message));
        true
    }

    fn handle_text(&self, client: &ClientHandle, text: &str) {
        match protocol::parse_client_text(text) {
            Ok(ClientRequest::Subscribe(pairs)) => self.subscribe(client, &pairs),
            Ok(ClientRequest::Unsubscribe(ids)) => self.unsubscribe(client, &ids),
            Ok(ClientRequest::GetParameters { names, id }) => {
                let values = self.settings.get(&names);
                self.reply(client, protocol::parameter_values(&values, id.as_deref()));
            }
            Ok(ClientRequest::SetParameters { parameters, id }) => {
                // Refused, the values are answered unchanged, as for a refused value.
                if !self.refuse_control(client, "setParameters") {
                    for (name, value) in &parameters {
                        if let Err(e) = self.settings.set(name, value) {
                            self.error(client, e);
                        }
                    }
                }
                if id.is_some() {
                    let names: Vec<String> = parameters.into_iter().map(|(n, _)| n).collect();
                    let values = self.settings.get(&names);
                    self.reply(client, protocol::parameter_values(&values, id.as_deref()));
                }
            }
            Ok(ClientRequest::Unsupported(op)) => self.error(
                client,
                format!("kinectd does not serve the \"{op}\" operation"),
            ),
            Err(e) => self.error(client, format!("bad request: {e}")),
        }
    }

    fn handle_binary(self: &Arc<Self>, client: &Arc<ClientHandle>, bytes: &[u8]) {
        match protocol::parse_client_binary(bytes) {
            Ok(ClientBinary::ServiceCall {
                service,
                call,
                encoding,
                payload,
            }) => self.call_service(client, service, call, encoding, payload),
            Ok(ClientBinary::MessageData { channel, .. }) => self.error(
                client,
                format!("kinectd takes no client messages (client channel {channel})"),
            ),
            Err(e) => self.error(client, format!("bad binary message: {e}")),
        }
    }

    /// Parses a service call and hands it to the daemon; a task of the server's runtime
    /// waits for the answer and queues it to the client, so nothing here blocks.
    fn call_service(
        self: &Arc<Self>,
        client: &Arc<ClientHandle>,
        service: u32,
        call: u32,
        encoding: &str,
        payload: &[u8],
    ) {
        let fail = |message: String| {
            self.count_bad_request(client, &message);
            self.reply(
                client,
                protocol::service_call_failure(service, call, &message),
            );
        };
        let (Some(control), Some(known)) = (&self.control, Service::from_id(service)) else {
            return fail(format!("kinectd advertises no service with id {service}"));
        };
        if !client.grant.control {
            self.refused_control.fetch_add(1, Ordering::Relaxed);
            return fail(format!(
                "{}: {}",
                known.name(),
                self.access.control_refusal()
            ));
        }
        let request = match services::parse_request(known, encoding, payload) {
            Ok(r) => r,
            Err(e) => return fail(format!("{}: {e}", known.name())),
        };
        if client.calls_in_flight.fetch_add(1, Ordering::Relaxed) >= CALLS_IN_FLIGHT {
            client.calls_in_flight.fetch_sub(1, Ordering::Relaxed);
            return fail(format!(
                "{}: this client already waits for {CALLS_IN_FLIGHT} answers; call again once they come",
                known.name()
            ));
        }
        tracing::info!("live client {}: {} called", client.addr, known.name());
        let (shared, client, control) = (Arc::clone(self), Arc::clone(client), control.clone());
        tokio::spawn(async move {
            let reply = match tokio::time::timeout(SERVICE_TIMEOUT, control.call(request)).await {
                Ok(reply) => reply,
                Err(_) => Err(format!(
                    "no answer within {} s (is the source still delivering frames?)",
                    SERVICE_TIMEOUT.as_secs()
                )),
            };
            let message = match reply {
                Ok(value) => Outgoing::Binary(protocol::service_call_response(
                    service,
                    call,
                    SERVICE_ENCODING,
                    value.to_string().as_bytes(),
                )),
                Err(e) => {
                    let message = format!("{}: {e}", known.name());
                    tracing::info!("live client {}: {message}", client.addr);
                    Outgoing::Text(protocol::service_call_failure(service, call, &message))
                }
            };
            client.calls_in_flight.fetch_sub(1, Ordering::Relaxed);
            let mut outbox = lock(&client.outbox);
            if outbox.push_control(message).is_err() {
                shared.flooding(&mut outbox);
            }
            drop(outbox);
            client.wake.notify_one();
        });
    }

    fn subscribe(&self, client: &ClientHandle, pairs: &[(u32, u32)]) {
        for &(subscription, channel) in pairs {
            let Some(stream) = self.stream(channel) else {
                self.error(
                    client,
                    format!("subscription {subscription}: no channel has id {channel}"),
                );
                continue;
            };
            let mut subs = lock(&client.subscriptions);
            if subs.iter().any(|&(c, s)| c == channel || s == subscription) {
                drop(subs);
                self.error(
                    client,
                    format!("subscription {subscription} to channel {channel}: that subscription id or channel is already subscribed"),
                );
                continue;
            }
            subs.push((channel, subscription));
            drop(subs);
            self.subscribers[channel as usize - 1].fetch_add(1, Ordering::Relaxed);
            if stream.latched() {
                let latched = lock(&self.latched);
                let mut outbox = lock(&client.outbox);
                for (time, payload) in &latched[channel as usize - 1] {
                    let data = Outgoing::Data {
                        subscription,
                        log_time: *time,
                        payload: payload.clone(),
                    };
                    if outbox.push_small(data).is_err() {
                        self.too_slow(&mut outbox);
                    }
                }
                drop(outbox);
                client.wake.notify_one();
            }
        }
    }

    fn unsubscribe(&self, client: &ClientHandle, ids: &[u32]) {
        for &id in ids {
            let mut subs = lock(&client.subscriptions);
            match subs.iter().position(|&(_, s)| s == id) {
                Some(i) => {
                    let (channel, _) = subs.remove(i);
                    self.subscribers[channel as usize - 1].fetch_sub(1, Ordering::Relaxed);
                }
                None => {
                    drop(subs);
                    self.error(client, format!("no subscription has id {id}"));
                }
            }
        }
    }

    fn remove(&self, client: &Arc<ClientHandle>) {
        for (channel, _) in lock(&client.subscriptions).drain(..) {
            self.subscribers[channel as usize - 1].fetch_sub(1, Ordering::Relaxed);
        }
        let outbox = lock(&client.outbox);
        self.heavy_dropped
            .fetch_add(outbox.heavy_dropped, Ordering::Relaxed);
        self.messages_sent
            .fetch_add(outbox.sent_messages, Ordering::Relaxed);
        drop(outbox);
        lock(&self.clients).retain(|c| !Arc::ptr_eq(c, client));
    }
}

/// Logs what a client did wrong; what it sent is cut to a line of its own (no control
/// characters, at most 200 characters), so no client forges or floods the log.
fn warn_client(addr: SocketAddr, message: &str) {
    let line = access::printable(message, 200);
    tracing::warn!("live client {addr}: {line}");
}

/// A running live server.
pub struct LiveServer {
    shared: Arc<Shared>,
    addr: SocketAddr,
    stop: Option<oneshot::Sender<Duration>>,
    thread: Option<JoinHandle<()>>,
}

impl LiveServer {
    /// Binds (so a busy port is an error here, before anything runs) and starts serving
    /// `channels` as channels 1, 2, … in that order.
    pub fn start(
        options: ServerOptions,
        channels: &[LiveChannel],
    ) -> Result<LiveServer, ServeError> {
        let listener = StdListener::bind(options.listen).map_err(|source| {
            if source.kind() == std::io::ErrorKind::AddrInUse {
                ServeError::Busy {
                    addr: options.listen,
                    host: options.listen.ip().to_string(),
                }
            } else {
                ServeError::Bind {
                    addr: options.listen,
                    source,
                }
            }
        })?;
        let addr = listener.local_addr().map_err(ServeError::Runtime)?;
        let access = options.access.clone().bound_to(addr.port());
        listener
            .set_nonblocking(true)
            .map_err(ServeError::Runtime)?;
        let streams: Vec<(usize, Stream)> = channels.iter().map(|c| (c.device, c.stream)).collect();
        let channels: Vec<protocol::AdvertisedChannel> = channels
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let s = c.stream;
                let schema = s.schema_in(options.format);
                protocol::AdvertisedChannel {
                    id: i as u32 + 1,
                    topic: c.topic.clone(),
                    encoding: s.message_encoding_in(options.format).to_string(),
                    schema: schema.text(),
                    schema_name: schema.name,
                    schema_encoding: schema.encoding.to_string(),
                    latched: s.latched(),
                }
            })
            .collect();
        let session = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        let shared = Arc::new(Shared {
            streams: streams.clone(),
            subscribers: streams.iter().map(|_| AtomicUsize::new(0)).collect(),
            clients: Mutex::new(Vec::new()),
            latched: Mutex::new(vec![Vec::new(); streams.len()]),
            server_info: protocol::server_info(
                &options.name,
                &session.to_string(),
                &options.metadata,
                options.control.is_some(),
            ),
            advertise: protocol::advertise(&channels),
            advertise_services: options.control.is_some().then(services::advertise_services),
            control: options.control.clone(),
            access,
            max_clients: connection_cap(options.max_clients),
            limits: options.limits,
            settings: Arc::clone(&options.settings),
            clients_served: AtomicU64::new(0),
            clients_too_slow: AtomicU64::new(0),
            pins: PinBudget::new(PINNED_BYTES),
            clients_flooding: AtomicU64::new(0),
            clients_broke_protocol: AtomicU64::new(0),
            clients_idle: AtomicU64::new(0),
            idle_timeout: options.idle_timeout,
            heavy_dropped: AtomicU64::new(0),
            messages_sent: AtomicU64::new(0),
            bad_requests: AtomicU64::new(0),
            refused_handshakes: AtomicU64::new(0),
            refused_control: AtomicU64::new(0),
        });
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_io()
            .enable_time()
            .build()
            .map_err(ServeError::Runtime)?;
        let (stop, stop_rx) = oneshot::channel();
        let serving = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("kinectd-live".into())
            .spawn(move || runtime.block_on(serve(serving, listener, stop_rx)))
            .map_err(ServeError::Runtime)?;
        Ok(LiveServer {
            shared,
            addr,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// What clients may change, as they set it.
    pub fn settings(&self) -> &LiveSettings {
        &self.shared.settings
    }

    /// Whether any client subscribes to `device`'s `stream`.
    pub fn wants(&self, device: usize, stream: Stream) -> bool {
        self.shared
            .channel_id(device, stream)
            .is_some_and(|id| self.shared.subscribers[id as usize - 1].load(Ordering::Relaxed) > 0)
    }

    /// What `device`'s chain must compute for the current subscribers.
    pub fn demand(&self, device: usize) -> Demand {
        let subscribed = self
            .shared
            .streams
            .iter()
            .zip(&self.shared.subscribers)
            .filter(|((d, _), n)| *d == device && n.load(Ordering::Relaxed) > 0)
            .map(|((_, s), _)| *s);
        catalogue::demand_of(subscribed, self.settings().points_decimation())
    }

    /// Sends a message to every subscriber of `device`'s `stream` (and keeps it for late
    /// subscribers if the channel is latched). Never waits for a client.
    pub fn publish(&self, device: usize, stream: Stream, log_time: u64, payload: &[u8]) {
        if self.wants(device, stream) || stream.latched() {
            self.publish_shared(device, stream, log_time, Arc::new(payload.to_vec()));
        }
    }

    /// [`LiveServer::publish`] without a copy: every client's outbox holds `payload` itself
    /// until its message is sent (the publisher reuses the buffer once nobody does).
    pub fn publish_shared(
        &self,
        device: usize,
        stream: Stream,
        log_time: u64,
        payload: impl Into<Payload>,
    ) {
        let payload = payload.into();
        let Some(channel) = self.shared.channel_id(device, stream) else {
            return;
        };
        let index = channel as usize - 1;
        let subscribed = self.shared.subscribers[index].load(Ordering::Relaxed) > 0;
        if !subscribed && !stream.latched() {
            return;
        }
        if stream.latched() {
            let mut latched = lock(&self.shared.latched);
            let kept = &mut latched[index];
            if kept.len() == LATCHED_KEPT {
                kept.remove(0);
            }
            kept.push((log_time, payload.clone()));
        }
        if !subscribed {
            return;
        }
        let clients = lock(&self.shared.clients).clone();
        for client in clients {
            let subscription = lock(&client.subscriptions)
                .iter()
                .find(|(c, _)| *c == channel)
                .map(|&(_, s)| s);
            let Some(subscription) = subscription else {
                continue;
            };
            let frame = Outgoing::Data {
                subscription,
                log_time,
                payload: payload.clone(),
            };
            let mut outbox = lock(&client.outbox);
            match stream.weight() {
                Weight::Heavy => outbox.push_heavy(channel, frame),
                Weight::Small => {
                    if outbox.push_small(frame).is_err() {
                        self.shared.too_slow(&mut outbox);
                    }
                }
            }
            drop(outbox);
            client.wake.notify_one();
        }
    }

    pub fn client_count(&self) -> usize {
        lock(&self.shared.clients).len()
    }

    pub fn statistics(&self) -> ServerStatistics {
        let s = &self.shared;
        let clients = lock(&s.clients);
        let (mut heavy, mut sent) = (0, 0);
        for c in clients.iter() {
            let outbox = lock(&c.outbox);
            heavy += outbox.heavy_dropped;
            sent += outbox.sent_messages;
        }
        ServerStatistics {
            clients_now: clients.len(),
            clients_served: s.clients_served.load(Ordering::Relaxed),
            clients_too_slow: s.clients_too_slow.load(Ordering::Relaxed),
            clients_flooding: s.clients_flooding.load(Ordering::Relaxed),
            clients_broke_protocol: s.clients_broke_protocol.load(Ordering::Relaxed),
            clients_idle: s.clients_idle.load(Ordering::Relaxed),
            heavy_dropped: s.heavy_dropped.load(Ordering::Relaxed) + heavy,
            messages_sent: s.messages_sent.load(Ordering::Relaxed) + sent,
            bad_requests: s.bad_requests.load(Ordering::Relaxed),
            refused_handshakes: s.refused_handshakes.load(Ordering::Relaxed),
            refused_control: s.refused_control.load(Ordering::Relaxed),
        }
    }

    /// Stops accepting, sends every client what is queued for it and closes it, waiting at
    /// most `drain` for slow clients; returns the final statistics.
    pub fn finish(mut self, drain: Duration) -> ServerStatistics {
        self.shutdown(drain);
        self.statistics()
    }

    fn shutdown(&mut self, drain: Duration) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(drain);
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shutdown(Duration::from_millis(200));
    }
}

async fn serve(shared: Arc<Shared>, listener: StdListener, stop: oneshot::Receiver<Duration>) {
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("live server: {e}");
            return;
        }
    };
    let mut tasks = tokio::task::JoinSet::new();
    let mut refusals = tokio::task::JoinSet::new();
    tokio::pin!(stop);
    let drain = loop {
        tokio::select! {
            drain = &mut stop => break drain.unwrap_or(Duration::ZERO),
            accepted = listener.accept() => match accepted {
                Ok((stream, addr)) if tasks.len() < shared.max_clients => {
                    let _ = stream.set_nodelay(true);
                    tasks.spawn(connection(Arc::clone(&shared), stream, addr));
                }
                Ok((stream, addr)) => {
                    shared.refused_handshakes.fetch_add(1, Ordering::Relaxed);
                    tracing::info!("live client {addr}: refused: {} connections already", shared.max_clients);
                    // A few refusals at a time are answered (beyond that the socket is just
                    // closed): each reads the request, so the answer is not lost to a reset.
                    if refusals.len() < REFUSALS_ANSWERED {
                        refusals.spawn(refuse_busy(stream, shared.max_clients));
                    }
                }
                // Out of file descriptors and the like: wait instead of spinning.
                Err(e) => {
                    tracing::warn!("live server: accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            },
            Some(_) = tasks.join_next(), if !tasks.is_empty() => {}
            Some(_) = refusals.join_next(), if !refusals.is_empty() => {}
        }
    };
    drop(listener);
    for client in lock(&shared.clients).iter() {
        lock(&client.outbox).close("kinectd is stopping");
        client.wake.notify_one();
    }
    let _ = tokio::time::timeout(drain, async { while tasks.join_next().await.is_some() {} }).await;
}

/// Connections past the cap answered with 503 at once; more are closed unanswered.
const REFUSALS_ANSWERED: usize = 16;

/// Answers a connection past the cap: reads its request (for at most a second), says 503
/// and why, and closes it.
async fn refuse_busy(mut stream: tokio::net::TcpStream, max_clients: usize) {
    use tokio::io::AsyncReadExt;
    let mut request = vec![0u8; 4096];
    let mut read = 0;
    let reading = async {
        while read < request.len() {
            match stream.read(&mut request[read..]).await {
                Ok(0) | Err(_) => break,
                Ok(n) => read += n,
            }
            if request[..read].windows(4).any(|w| w == b"\r\n\r\n") {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(Duration::from_secs(1), reading).await;
    let busy = format!(
        "kinectd serves {max_clients} connections at most (--max-clients); try again later\n"
    );
    answer_http(
        stream,
        "503 Service Unavailable",
        "",
        &busy,
        Duration::from_secs(1),
    )
    .await;
}

/// Answers a connection with a plain HTTP response, `body` as text, and closes it; at most
/// `limit` for a peer that takes nothing.
async fn answer_http(
    mut stream: tokio::net::TcpStream,
    status: &str,
    headers: &str,
    body: &str,
    limit: Duration,
) {
    use tokio::io::AsyncWriteExt;
    let answer = format!(
        "HTTP/1.1 {status}\r\n{headers}Connection: close\r\nContent-Type: text/plain; charset=utf-8\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let send = async {
        let _ = stream.write_all(answer.as_bytes()).await;
        let _ = stream.shutdown().await;
    };
    let _ = tokio::time::timeout(limit, send).await;
}

/// Close codes (RFC 6455 §7.4.1): a normal close, and the server going away.
const CLOSE_NORMAL: u16 = 1000;
const CLOSE_GOING_AWAY: u16 = 1001;

/// The close code and reason for a client's broken frame (RFC 6455 §7.4.1): a protocol
/// error (1002), text that is not UTF-8 (1007), a message over the size a request may have
/// (1009); `None` for a connection that just ended.
fn close_for(e: &tokio_tungstenite::tungstenite::Error) -> Option<(u16, &'static str)> {
    use tokio_tungstenite::tungstenite::error::ProtocolError;
    use tokio_tungstenite::tungstenite::Error;
    match e {
        // A client that hangs up without a close frame broke nothing worth an answer.
        Error::Protocol(ProtocolError::ResetWithoutClosingHandshake) => None,
        Error::Protocol(_) => Some((1002, "protocol error")),
        Error::Utf8(_) => Some((1007, "text that is not UTF-8")),
        Error::Capacity(_) => Some((1009, "message too big: a request is at most 1 MiB")),
        _ => None,
    }
}

/// Admits a handshake that offers the protocol's subprotocol by the access policy (the
/// grant goes to `grant`), refusing any other with a status and the reason.
#[allow(clippy::result_large_err)]
fn admit(
    shared: &Shared,
    addr: SocketAddr,
    grant: &std::sync::OnceLock<Grant>,
    request: &Request,
    mut response: Response,
) -> Result<Response, tokio_tungstenite::tungstenite::handshake::server::ErrorResponse> {
    let offered = request
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == protocol::SUBPROTOCOL);
    let (origin, token) = access::credentials(request);
    let admitted = match offered {
        true => shared.access.admit(origin.as_deref(), token.as_deref()),
        false => Err(access::Refusal {
            status: 400,
            reason: format!(
                "kinectd speaks the Foxglove WebSocket protocol: offer the subprotocol {}",
                protocol::SUBPROTOCOL
            ),
        }),
    };
    match admitted {
        Ok(g) => {
            let _ = grant.set(g);
        }
        Err(refusal) => {
            shared.refused_handshakes.fetch_add(1, Ordering::Relaxed);
            tracing::info!(
                "live client {addr}: refused ({}): {}",
                refusal.status,
                refusal.reason
            );
            return Err(http_refusal(refusal.status, &refusal.reason));
        }
    }
    response.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        protocol::SUBPROTOCOL.parse().expect("a valid header value"),
    );
    Ok(response)
}

/// A handshake's refusal: the status, and the reason as the body.
fn http_refusal(
    status: u16,
    reason: &str,
) -> tokio_tungstenite::tungstenite::handshake::server::ErrorResponse {
    let mut refused =
        tokio_tungstenite::tungstenite::http::Response::new(Some(format!("{reason}\n")));
    *refused.status_mut() = tokio_tungstenite::tungstenite::http::StatusCode::from_u16(status)
        .expect("the server's statuses are valid");
    refused
}

/// How long a client may take to send its handshake.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// The start of a request as far as it has arrived, up to its blank line (peeked: the
/// handshake still reads it all).
async fn peek_head(stream: &tokio::net::TcpStream) -> Vec<u8> {
    let mut head = vec![0u8; 8192];
    loop {
        match stream.peek(&mut head).await {
            Ok(0) | Err(_) => return Vec::new(),
            Ok(n) if n == head.len() || head[..n].windows(4).any(|w| w == b"\r\n\r\n") => {
                head.truncate(n);
                return head;
            }
            // A peek returns at once while the rest is on its way.
            Ok(_) => tokio::time::sleep(Duration::from_millis(5)).await,
        }
    }
}

/// Whether a request head asks for a WebSocket (`Upgrade: websocket`).
fn asks_for_websocket(head: &[u8]) -> bool {
    String::from_utf8_lossy(head).lines().any(|line| {
        let line = line.to_ascii_lowercase();
        line.strip_prefix("upgrade:")
            .is_some_and(|v| v.contains("websocket"))
    })
}

/// Answers a plain HTTP request (a browser, curl) with what this address serves.
async fn answer_plain_http(stream: tokio::net::TcpStream, addr: SocketAddr) {
    let hint = format!(
        "kinectd serves the Foxglove WebSocket protocol here, not web pages: open ws://{addr} in Foxglove (Open connection, Foxglove WebSocket) or run `kinectd subscribe ws://{addr}`; docs/stream.md\n"
    );
    answer_http(
        stream,
        "426 Upgrade Required",
        "Upgrade: websocket\r\n",
        &hint,
        WRITE_TIMEOUT,
    )
    .await;
}

async fn connection(shared: Arc<Shared>, stream: tokio::net::TcpStream, addr: SocketAddr) {
    let deadline = tokio::time::Instant::now() + HANDSHAKE_TIMEOUT;
    let Ok(head) = tokio::time::timeout_at(deadline, peek_head(&stream)).await else {
        tracing::info!("live client {addr}: no handshake within 10 s");
        return;
    };
    if !head.is_empty() && !asks_for_websocket(&head) {
        tracing::info!("live client {addr}: a plain HTTP request, answered with a hint");
        let local = stream.local_addr().unwrap_or(addr);
        answer_plain_http(stream, local).await;
        return;
    }
    // Clients send small requests and the server writes its own frames: tungstenite's
    // 128 KiB read and write buffers would cost 50 MB over 200 clients for nothing.
    let config = WebSocketConfig::default()
        .max_message_size(Some(MAX_CLIENT_MESSAGE))
        .max_frame_size(Some(MAX_CLIENT_MESSAGE))
        .read_buffer_size(4096)
        .write_buffer_size(0);
    let grant = std::sync::OnceLock::new();
    let handshake = tokio_tungstenite::accept_hdr_async_with_config(
        stream,
        |request: &Request, response| admit(&shared, addr, &grant, request, response),
        Some(config),
    );
    let ws = match tokio::time::timeout_at(deadline, handshake).await {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => {
            tracing::info!("live client {addr}: handshake failed: {e}");
            return;
        }
        Err(_) => {
            tracing::info!("live client {addr}: no handshake within 10 s");
            return;
        }
    };
    let Some(&grant) = grant.get() else {
        return;
    };
    let client = Arc::new(ClientHandle {
        addr,
        grant,
        calls_in_flight: AtomicUsize::new(0),
        bad_requests: AtomicU64::new(0),
        subscriptions: Mutex::new(Vec::new()),
        outbox: Mutex::new(Outbox::new(shared.limits)),
        wake: Notify::new(),
    });
    {
        let mut outbox = lock(&client.outbox);
        let _ = outbox.push_control(Outgoing::Text(shared.server_info.clone()));
        let _ = outbox.push_control(Outgoing::Text(shared.advertise.clone()));
        if let Some(services) = &shared.advertise_services {
            let _ = outbox.push_control(Outgoing::Text(services.clone()));
        }
    }
    lock(&shared.clients).push(Arc::clone(&client));
    shared.clients_served.fetch_add(1, Ordering::Relaxed);
    tracing::info!("live client {addr} connected");
    // tungstenite has read the handshake and nothing more (a client sends no frame before
    // the server's answer), so the socket is split here: tungstenite reads the client's
    // frames, the server writes its own (see `frames`).
    let (read, write) = ws.into_inner().into_split();
    let mut rx = tokio_tungstenite::WebSocketStream::from_raw_socket(
        ReadOnly(read),
        Role::Server,
        Some(config),
    )
    .await;
    let mut tx = FrameWriter::new(write);
    let mut heard = tokio::time::Instant::now();
    'serving: loop {
        loop {
            let Some(next) = lock(&client.outbox).pop() else {
                break;
            };
            // A client stuck on the answers to what it asked is flooding, not slow.
            let answering = matches!(next, Outgoing::Text(_) | Outgoing::Binary(_));
            let pinning = match &next {
                Outgoing::Data { payload, .. } => Some((payload.identity(), payload.len())),
                _ => None,
            };
            let write = async {
                match next {
                    Outgoing::Text(t) => tx.text(&t).await.map(|()| true),
                    Outgoing::Binary(b) => tx.binary(&b).await.map(|()| true),
                    Outgoing::Data {
                        subscription,
                        log_time,
                        payload,
                    } => tx
                        .message_data(subscription, log_time, payload.parts())
                        .await
                        .map(|()| true),
                    Outgoing::Close(reason) => {
                        let _ = tx.close(CLOSE_GOING_AWAY, reason).await;
                        Ok(false)
                    }
                }
            };
            tokio::pin!(write);
            // A write blocked mid-message keeps its payload alive: within the budget all
            // clients share, or the client is closed now instead of holding it.
            let written = match tokio::time::timeout(BLOCKED_AFTER, &mut write).await {
                Ok(done) => Ok(done),
                Err(_) => {
                    let pin = pinning.map(|(key, bytes)| shared.pins.pin(key, bytes));
                    if let Some(None) = pin {
                        shared.clients_too_slow.fetch_add(1, Ordering::Relaxed);
                        tracing::info!(
                            "live client {addr}: stalled mid-message while stalled clients hold {} MB already: closed",
                            PINNED_BYTES >> 20
                        );
                        break 'serving;
                    }
                    let _pin = pin.flatten();
                    tokio::time::timeout(WRITE_TIMEOUT - BLOCKED_AFTER, &mut write).await
                }
            };
            // A client that takes nothing for this long is gone: its socket is closed, not
            // kept with the bytes waiting for it.
            match written {
                Ok(Ok(true)) => {}
                Ok(Ok(false)) | Ok(Err(_)) => break 'serving,
                Err(_) => {
                    let flooding = answering || lock(&client.outbox).answers_waiting();
                    let (count, why) = match flooding {
                        true => (
                            &shared.clients_flooding,
                            "asked faster than it read the answers",
                        ),
                        false => (&shared.clients_too_slow, "fell behind"),
                    };
                    count.fetch_add(1, Ordering::Relaxed);
                    tracing::info!(
                        "live client {addr}: took nothing for {} s ({why}): closed",
                        WRITE_TIMEOUT.as_secs()
                    );
                    break 'serving;
                }
            }
        }
        let idle = async {
            match shared.idle_timeout {
                Some(timeout) => tokio::time::sleep_until(heard + timeout).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            incoming = rx.next() => match incoming {
                Some(Ok(Message::Text(text))) => {
                    heard = tokio::time::Instant::now();
                    shared.handle_text(&client, text.as_str())
                }
                Some(Ok(Message::Binary(bytes))) => {
                    heard = tokio::time::Instant::now();
                    shared.handle_binary(&client, &bytes)
                }
                Some(Ok(Message::Ping(payload))) => {
                    if tx.pong(&payload).await.is_err() {
                        break;
                    }
                }
                Some(Ok(Message::Close(frame))) => {
                    let code = frame.map_or(CLOSE_NORMAL, |f| u16::from(f.code));
                    let _ = tx.close(code, "").await;
                    break;
                }
                None => break,
                Some(Ok(_)) => {}
                Some(Err(e)) => {
                    tracing::info!("live client {addr}: {e}");
                    // A client that broke the protocol is told how, with RFC 6455's code.
                    if let Some((code, reason)) = close_for(&e) {
                        shared.clients_broke_protocol.fetch_add(1, Ordering::Relaxed);
                        let _ = tokio::time::timeout(WRITE_TIMEOUT, tx.close(code, reason)).await;
                    }
                    break;
                }
            },
            _ = client.wake.notified() => {}
            () = idle => {
                if !lock(&client.subscriptions).is_empty() {
                    // A subscriber that only reads is not idle.
                    heard = tokio::time::Instant::now();
                    continue;
                }
                let timeout = shared.idle_timeout.unwrap_or_default().as_secs();
                shared.clients_idle.fetch_add(1, Ordering::Relaxed);
                tracing::info!("live client {addr}: subscribed to nothing and silent for {timeout} s: closed");
                let reason = format!("idle: subscribed to nothing and silent for {timeout} s");
                let _ = tokio::time::timeout(WRITE_TIMEOUT, tx.close(CLOSE_NORMAL, &reason)).await;
                break;
            }
        }
    }
    shared.remove(&client);
    tracing::info!("live client {addr} disconnected");
}
