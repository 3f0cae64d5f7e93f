//! The publishing sink every transport shares: it encodes captures, side events and status
//! into the catalogue's messages and publishes them on a thread of its own, on the live
//! server ([`LiveSink`]) or on Zenoh (`pubsub::sink`), each a [`Transport`] of a
//! [`PublishingSink`]. The chain hands it captures through a latest-only slot (a capture not
//! yet encoded when the next arrives is skipped and counted) and small messages through a
//! bounded queue, so the chain never waits for it.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::calib::camera::PinholeCamera;
use crate::channels::catalogue::{MessageFormat, Stream};
use crate::channels::codec;
use crate::channels::header::RecordingHeader;
use crate::channels::ros2;
use crate::channels::schema::{self, CameraFrames};
use crate::channels::sink::Sink;
use crate::frame::events::SideEvent;
use crate::frame::pointcloud::{DecimatedPoints, WireCloud};
use crate::frame::Capture;
use crate::process::demand::Demand;
use crate::stream::outbox::Payload;
use crate::stream::server::{LiveChannel, LiveServer, ServeError, ServerOptions, ServerStatistics};

/// Small messages that may wait for the publisher thread before new ones are dropped.
const SMALL_QUEUE: usize = 1024;
/// How long finishing waits for slow clients to take what is queued for them.
const DRAIN: Duration = Duration::from_secs(2);

enum SmallJob {
    Side(SideEvent),
    Status(u64, Vec<u8>),
    Message(Stream, u64, Vec<u8>),
}

#[derive(Default)]
struct Queue {
    capture: Option<Arc<Capture>>,
    small: VecDeque<SmallJob>,
    closed: bool,
    captures_skipped: u64,
    small_dropped: u64,
}

struct Shared {
    queue: Mutex<Queue>,
    ready: Condvar,
}

fn lock(m: &Mutex<Queue>) -> MutexGuard<'_, Queue> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Where a publisher thread sends one device's messages: the live server's channels, or a
/// pub/sub engine's publishers. Each decides on its own what a subscriber that falls behind
/// loses (by [`crate::channels::catalogue::Weight`]) and never waits long for one.
pub trait Channels: Send + 'static {
    /// Whether anyone subscribes to `stream` (nothing is encoded for a stream nobody takes).
    fn wants(&self, stream: Stream) -> bool;
    /// Sends a message the publisher keeps no buffer for.
    fn publish(&self, stream: Stream, nanos: u64, data: &[u8]);
    /// Sends a message whose buffer the publisher reuses once nobody holds it any more.
    fn publish_shared(&self, stream: Stream, nanos: u64, data: Payload);
    /// What subscribers may change (JPEG quality, the decimated cloud's decimation).
    fn settings(&self) -> &crate::stream::settings::LiveSettings;
}

/// The live server's channels of one device of the session.
struct DeviceChannels {
    server: Arc<LiveServer>,
    device: usize,
}

impl Channels for DeviceChannels {
    fn wants(&self, stream: Stream) -> bool {
        self.server.wants(self.device, stream)
    }

    fn publish(&self, stream: Stream, nanos: u64, data: &[u8]) {
        self.server.publish(self.device, stream, nanos, data);
    }

    fn publish_shared(&self, stream: Stream, nanos: u64, data: Payload) {
        self.server.publish_shared(self.device, stream, nanos, data);
    }

    fn settings(&self) -> &crate::stream::settings::LiveSettings {
        self.server.settings()
    }
}

/// A publisher thread and the queue the chain hands it work through: the latest capture
/// (one not yet encoded when the next arrives is skipped and counted) and small messages
/// (dropped and counted beyond [`SMALL_QUEUE`]).
pub struct PublisherThread {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl PublisherThread {
    /// Starts a thread called `name` publishing to `channels` in `format`, with the frame ids
    /// and cameras of `header`.
    pub fn spawn(
        name: &str,
        channels: impl Channels,
        header: &RecordingHeader,
        format: MessageFormat,
    ) -> std::io::Result<PublisherThread> {
        let frames = header.frames.clone();
        let calibration = &header.calibration;
        let cameras = [calibration.depth_camera, calibration.rgb_camera];
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue::default()),
            ready: Condvar::new(),
        });
        let thread = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name(name.into())
                .spawn(move || Publisher::new(channels, frames, cameras, format).run(&shared))?
        };
        Ok(PublisherThread {
            shared,
            thread: Some(thread),
        })
    }

    /// Hands over a capture, replacing (and counting) one still waiting.
    pub fn capture(&self, capture: &Arc<Capture>) {
        let mut q = lock(&self.shared.queue);
        if q.capture.replace(Arc::clone(capture)).is_some() {
            q.captures_skipped += 1;
        }
        drop(q);
        self.shared.ready.notify_one();
    }

    pub fn side_event(&self, event: &SideEvent) {
        self.push_small(SmallJob::Side(event.clone()));
    }

    pub fn message(&self, stream: Stream, nanos: u64, data: &[u8]) {
        self.push_small(SmallJob::Message(stream, nanos, data.to_vec()));
    }

    pub fn status(&self, nanos: u64, status: &serde_json::Value) {
        self.push_small(SmallJob::Status(nanos, status.to_string().into_bytes()));
    }

    fn push_small(&self, job: SmallJob) {
        let mut q = lock(&self.shared.queue);
        if q.small.len() >= SMALL_QUEUE {
            q.small_dropped += 1;
        } else {
            q.small.push_back(job);
        }
        drop(q);
        self.shared.ready.notify_one();
    }

    /// Captures skipped and small messages dropped so far.
    pub fn counts(&self) -> (u64, u64) {
        let q = lock(&self.shared.queue);
        (q.captures_skipped, q.small_dropped)
    }

    /// What the thread lost, for the end-of-run report, each line starting with `label`.
    pub fn dropped_lines(&self, label: &str) -> Vec<String> {
        let (_, small_dropped) = self.counts();
        let mut lines = Vec::new();
        if small_dropped > 0 {
            lines.push(format!(
                "{label}: {small_dropped} status/motor/measurement message(s) not published (the publisher fell behind)"
            ));
        }
        lines
    }

    /// The captures it skipped, said once it stopped.
    pub fn skipped_lines(&self, label: &str) -> Vec<String> {
        let (skipped, _) = self.counts();
        let mut lines = Vec::new();
        if skipped > 0 {
            lines.push(format!(
                "{label}: {skipped} capture(s) not published (newer ones came before they were encoded)"
            ));
        }
        lines
    }

    /// Publishes what is queued, then ends the thread.
    pub fn stop(&mut self) {
        lock(&self.shared.queue).closed = true;
        self.shared.ready.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PublisherThread {
    fn drop(&mut self) {
        self.stop();
    }
}

/// One device of a live session: its channels' namespace (`None`: the plain `/kinect/…`
/// topics of a single Kinect), its header, whether its source has ground truth.
pub struct LiveDevice<'a> {
    pub namespace: Option<String>,
    pub header: &'a RecordingHeader,
    pub ground_truth: bool,
}

/// A transport's side of a [`PublishingSink`]: what it knows that the publisher does not.
pub trait Transport: Send + 'static {
    /// The word its report lines start with ("live", "zenoh").
    fn name(&self) -> &'static str;
    /// What its subscribers want the chain to compute.
    fn demand(&self) -> Demand;
    /// Whether anyone takes any of its channels now: a capture is encoded only then.
    fn anyone_listening(&self) -> bool;
    /// Sends one of the session header's messages (latched for late subscribers): through
    /// the publisher thread, which may wait on a blocked link while the chain never does,
    /// unless the transport can take it at once.
    fn publish_header(&self, publisher: &PublisherThread, stream: Stream, nanos: u64, data: &[u8]) {
        publisher.message(stream, nanos, data);
    }
    /// Its fields of the status report, given what the publisher skipped and dropped.
    fn status_fields(
        &self,
        skipped: u64,
        small_dropped: u64,
    ) -> Vec<(&'static str, serde_json::Value)>;
    /// Lets go of the transport (the last device of a session closes it); its report lines.
    fn finish(self) -> Vec<String>;
}

/// One device's channels on one transport, as the pipeline sees them: a [`Sink`] that hands
/// captures and messages to its [`PublisherThread`]. The live server and Zenoh are each one
/// of these, so they forward alike.
pub struct PublishingSink<T: Transport> {
    transport: T,
    /// Published at the first capture's time, so calibration and transforms carry the
    /// session's times (a replay's are those of its recording).
    pending_header: Option<RecordingHeader>,
    format: MessageFormat,
    publisher: PublisherThread,
}

impl<T: Transport> PublishingSink<T> {
    /// The sink of `transport`, publishing through `publisher` in `format`; `header` goes out
    /// with the first capture.
    pub fn new(
        transport: T,
        publisher: PublisherThread,
        header: &RecordingHeader,
        format: MessageFormat,
    ) -> PublishingSink<T> {
        PublishingSink {
            transport,
            pending_header: Some(header.clone()),
            format,
            publisher,
        }
    }

    pub fn transport(&self) -> &T {
        &self.transport
    }
}

impl<T: Transport> Sink for PublishingSink<T> {
    fn demand(&self) -> Demand {
        self.transport.demand()
    }

    fn capture(&mut self, capture: &Arc<Capture>) {
        if let Some(header) = self.pending_header.take() {
            let nanos = codec::unix_nanos(capture.depth.info.host_wall);
            for (stream, data) in
                crate::channels::header::header_messages(&header, nanos, self.format)
            {
                self.transport
                    .publish_header(&self.publisher, stream, nanos, &data);
            }
        }
        // Through the publisher thread, which may wait on a slow transport; the chain never.
        if self.transport.anyone_listening() {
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
        self.transport.status_fields(skipped, small_dropped)
    }

    fn dropped(&self) -> Vec<String> {
        self.publisher.dropped_lines(self.transport.name())
    }

    fn finish(self: Box<Self>) -> Vec<String> {
        let PublishingSink {
            transport,
            mut publisher,
            ..
        } = *self;
        publisher.stop();
        let skipped = publisher.skipped_lines(transport.name());
        drop(publisher);
        let mut lines = transport.finish();
        lines.extend(skipped);
        lines
    }
}

/// The live server's side of one device: its clients, for a [`PublishingSink`].
pub struct LiveClients {
    server: Arc<LiveServer>,
    device: usize,
}

/// The live server's sink of one device.
pub type LiveSink = PublishingSink<LiveClients>;

impl Transport for LiveClients {
    fn name(&self) -> &'static str {
        "live"
    }

    fn demand(&self) -> Demand {
        self.server.demand(self.device)
    }

    fn anyone_listening(&self) -> bool {
        self.server.client_count() > 0
    }

    // The server queues per client and never blocks: the header goes out at once.
    fn publish_header(&self, _: &PublisherThread, stream: Stream, nanos: u64, data: &[u8]) {
        self.server.publish(self.device, stream, nanos, data);
    }

    fn status_fields(
        &self,
        skipped: u64,
        small_dropped: u64,
    ) -> Vec<(&'static str, serde_json::Value)> {
        let stats = self.server.statistics();
        vec![
            ("subscribers", stats.clients_now.into()),
            ("live_heavy_dropped", stats.heavy_dropped.into()),
            ("live_captures_skipped", skipped.into()),
            ("live_small_dropped", small_dropped.into()),
        ]
    }

    fn finish(self) -> Vec<String> {
        let addr = self.server.local_addr();
        // The server is shared by every Kinect of a session: the last sink to finish closes
        // it and reports it.
        match Arc::try_unwrap(self.server) {
            Ok(server) => report_lines(addr, &server.finish(DRAIN)),
            Err(_) => Vec::new(),
        }
    }
}

impl LiveSink {
    /// Listens for clients of every stream of the catalogue (the ground truth only when the
    /// source has it) and starts the publisher thread. The session's header (calibration,
    /// camera info, transforms; latched for late subscribers) goes out with the first
    /// capture.
    pub fn listen(
        server: ServerOptions,
        header: &RecordingHeader,
        ground_truth: bool,
    ) -> Result<LiveSink, ServeError> {
        let device = LiveDevice {
            namespace: None,
            header,
            ground_truth,
        };
        let mut sinks = LiveSink::listen_all(server, &[device])?;
        Ok(sinks.pop().expect("one sink per device"))
    }

    /// One server for several devices, each device's channels under its namespace, and a
    /// sink (with its publisher thread) per device, in the order given.
    pub fn listen_all(
        server: ServerOptions,
        devices: &[LiveDevice<'_>],
    ) -> Result<Vec<LiveSink>, ServeError> {
        let format = server.format;
        let mut channels = Vec::new();
        for (device, spec) in devices.iter().enumerate() {
            for stream in Stream::ALL {
                if spec.ground_truth || stream != Stream::GroundTruthDepth {
                    channels.push(LiveChannel {
                        device,
                        stream,
                        topic: stream.topic_under(spec.namespace.as_deref(), format),
                    });
                }
            }
        }
        let server = Arc::new(LiveServer::start(server, &channels)?);
        let mut sinks = Vec::new();
        for (device, spec) in devices.iter().enumerate() {
            let channels = DeviceChannels {
                server: Arc::clone(&server),
                device,
            };
            let publisher =
                PublisherThread::spawn("kinectd-publish", channels, spec.header, format)
                    .map_err(ServeError::Runtime)?;
            let clients = LiveClients {
                server: Arc::clone(&server),
                device,
            };
            sinks.push(LiveSink::new(clients, publisher, spec.header, format));
        }
        Ok(sinks)
    }

    pub fn server(&self) -> &LiveServer {
        &self.transport().server
    }
}

/// The report lines of a live session.
pub fn report_lines(addr: std::net::SocketAddr, stats: &ServerStatistics) -> Vec<String> {
    let mut lines = vec![format!(
        "live: ws://{addr}: {} client(s) served, {} messages sent, {} heavy messages a slow client missed, {} client(s) disconnected for falling behind, {} bad request(s)",
        stats.clients_served,
        stats.messages_sent,
        stats.heavy_dropped,
        stats.clients_too_slow,
        stats.bad_requests
    )];
    if stats.clients_flooding + stats.clients_broke_protocol + stats.clients_idle > 0 {
        lines.push(format!(
            "live: ws://{addr}: client(s) closed: {} for asking faster than they read, {} for breaking the protocol, {} for idling",
            stats.clients_flooding, stats.clients_broke_protocol, stats.clients_idle
        ));
    }
    if stats.refused_handshakes + stats.refused_control > 0 {
        lines.push(format!(
            "live: ws://{addr}: {} connection(s) refused (origin, token, subprotocol or --max-clients), {} control request(s) refused (no token, or --read-only)",
            stats.refused_handshakes, stats.refused_control
        ));
    }
    lines
}

/// Points the chain wrote in their wire layout: the whole cloud or a decimated one.
trait SharedPoints: AsRef<[u8]> + Send + Sync + 'static {
    fn cloud(&self) -> &WireCloud;
}

impl SharedPoints for WireCloud {
    fn cloud(&self) -> &WireCloud {
        self
    }
}

impl SharedPoints for DecimatedPoints {
    fn cloud(&self) -> &WireCloud {
        &self.points
    }
}

/// The publisher thread's state: buffers reused from capture to capture.
struct Publisher<C> {
    server: C,
    /// Per stream, the buffer its last message was encoded into: reused once no client's
    /// outbox holds it any more, so steady streaming allocates nothing.
    buffers: Vec<(Stream, Arc<Vec<u8>>)>,
    last_video: Option<u64>,
    /// The camera's frame ids (shared, so encoding borrows no `self`).
    frames: Arc<CameraFrames>,
    /// The depth and RGB cameras, whose infos the ROS 2 format sends with every capture.
    cameras: [PinholeCamera; 2],
    format: MessageFormat,
}

impl<C: Channels> Publisher<C> {
    fn new(
        server: C,
        frames: CameraFrames,
        cameras: [PinholeCamera; 2],
        format: MessageFormat,
    ) -> Publisher<C> {
        Publisher {
            server,
            buffers: Vec::new(),
            last_video: None,
            frames: Arc::new(frames),
            cameras,
            format,
        }
    }

    /// Whether `stream` goes out as a ROS 2 message.
    fn ros2(&self, stream: Stream) -> bool {
        stream.is_ros2_in(self.format)
    }

    /// Publishes a message of `stream` encoded by `foxglove` or, in the ROS 2 format, by
    /// `ros2`.
    fn publish_in_format(
        &mut self,
        stream: Stream,
        nanos: u64,
        foxglove: impl FnOnce(&mut Vec<u8>),
        ros2: impl FnOnce(&mut Vec<u8>),
    ) {
        match self.ros2(stream) {
            true => self.publish_with(stream, nanos, ros2),
            false => self.publish_with(stream, nanos, foxglove),
        }
    }

    fn run(mut self, shared: &Shared) {
        loop {
            let (capture, small) = {
                let mut q = lock(&shared.queue);
                while q.capture.is_none() && q.small.is_empty() && !q.closed {
                    q = shared.ready.wait(q).unwrap_or_else(|p| p.into_inner());
                }
                if q.capture.is_none() && q.small.is_empty() {
                    return;
                }
                (q.capture.take(), std::mem::take(&mut q.small))
            };
            for job in small {
                self.small(job);
            }
            if let Some(capture) = capture {
                self.capture(&capture);
            }
        }
    }

    /// Encodes a message of `stream` with `encode` into a buffer of its own and publishes it.
    fn publish_with(&mut self, stream: Stream, nanos: u64, encode: impl FnOnce(&mut Vec<u8>)) {
        let head = self.encode_in_own_buffer(stream, encode);
        self.server.publish_shared(stream, nanos, head.into());
    }

    /// Publishes a cloud of `stream` whose points the chain wrote in their wire layout: as a
    /// `foxglove.PointCloud` a head is encoded here and the points are sent after it as they
    /// are; as a `sensor_msgs/PointCloud2` they are copied (its colour bytes are in another
    /// order).
    fn publish_points(&mut self, stream: Stream, nanos: u64, points: Arc<impl SharedPoints>) {
        let frames = Arc::clone(&self.frames);
        if self.ros2(stream) {
            return self.publish_with(stream, nanos, |out| {
                ros2::point_cloud2(out, points.cloud(), &frames.depth, nanos)
            });
        }
        let points: Arc<dyn AsRef<[u8]> + Send + Sync> = points;
        let data_bytes = (*points).as_ref().len();
        let head = self.encode_in_own_buffer(stream, |out| {
            codec::encode_points_head(data_bytes, &frames.depth, nanos, out)
        });
        self.server
            .publish_shared(stream, nanos, Payload::with_body(head, points));
    }

    /// `stream`'s buffer, filled by `encode`: the last one again once no client's outbox
    /// holds it, so steady streaming allocates nothing.
    fn encode_in_own_buffer(
        &mut self,
        stream: Stream,
        encode: impl FnOnce(&mut Vec<u8>),
    ) -> Arc<Vec<u8>> {
        let slot = match self.buffers.iter().position(|(s, _)| *s == stream) {
            Some(i) => i,
            None => {
                self.buffers.push((stream, Arc::new(Vec::new())));
                self.buffers.len() - 1
            }
        };
        let buffer = &mut self.buffers[slot].1;
        if Arc::get_mut(buffer).is_none() {
            // A slow client still holds the last one: that one goes with it.
            *buffer = Arc::new(Vec::with_capacity(buffer.capacity()));
        }
        let bytes = Arc::get_mut(buffer).expect("not shared");
        bytes.clear();
        encode(bytes);
        Arc::clone(buffer)
    }

    /// Publishes a `foxglove.RawImage`, or in the ROS 2 format the same `sensor_msgs/Image`.
    fn publish_raw_image(
        &mut self,
        stream: Stream,
        nanos: u64,
        image: &foxglove::messages::RawImage,
    ) {
        self.publish_in_format(
            stream,
            nanos,
            |out| codec::foxglove_encode(image, out),
            |out| ros2::image_of(out, image),
        );
    }

    fn small(&mut self, job: SmallJob) {
        match job {
            SmallJob::Status(nanos, data) => self.server.publish(Stream::Status, nanos, &data),
            SmallJob::Message(stream, nanos, data) => self.server.publish(stream, nanos, &data),
            SmallJob::Side(SideEvent::Motor(m)) => {
                let json = schema::motor_json(m.device_timestamp, &m.state).to_string();
                let nanos = codec::unix_nanos(m.host_wall);
                self.server.publish(Stream::Motor, nanos, json.as_bytes());
            }
            SmallJob::Side(SideEvent::Video(v)) => self.video(&v),
            SmallJob::Side(SideEvent::Message(m)) => {
                if let Some(stream) = Stream::from_topic(m.topic) {
                    self.server.publish(stream, m.nanos, &m.data);
                }
            }
            // A recording's mark; a live client sees the replay's time run on.
            SmallJob::Side(SideEvent::LoopRestart { .. }) => {}
        }
    }

    fn video(&mut self, video: &crate::frame::RawVideoFrame) {
        if self.last_video == Some(video.info.sequence) {
            return;
        }
        self.last_video = Some(video.info.sequence);
        let nanos = codec::unix_nanos(video.info.host_wall);
        let frames = Arc::clone(&self.frames);
        if self.server.wants(Stream::RawVideo) {
            self.publish_with(Stream::RawVideo, nanos, |out| {
                codec::encode_video(video, &frames.rgb, 0, out)
            });
        }
        if self.server.wants(Stream::Bayer) {
            if let Some(image) = codec::bayer_image(video, &frames.rgb) {
                self.publish_raw_image(Stream::Bayer, nanos, &image);
            }
        }
    }

    fn capture(&mut self, capture: &Capture) {
        let _span =
            tracing::debug_span!("publish", sequence = capture.depth.info.sequence).entered();
        let nanos = codec::unix_nanos(capture.depth.info.host_wall);
        let frames = Arc::clone(&self.frames);
        if self.server.wants(Stream::RawDepth) {
            let paired = capture.video.as_ref().map(|v| v.info.sequence);
            self.publish_with(Stream::RawDepth, nanos, |out| {
                codec::encode_depth(&capture.depth, &frames.depth, paired, 0, out)
            });
        }
        if let Some(video) = &capture.video {
            self.video(video);
        }
        if self.server.wants(Stream::Disparity) {
            if let Some(image) = codec::disparity_image(&capture.depth, &frames.depth, nanos) {
                self.publish_raw_image(Stream::Disparity, nanos, &image);
            }
        }
        if self.format == MessageFormat::Ros2 {
            // As ROS drivers publish them: beside every image, with its stamp, so that a
            // node pairing images with their camera info finds one for each.
            let cameras = self.cameras;
            for (stream, camera, frame_id) in [
                (Stream::DepthCameraInfo, &cameras[0], &frames.depth),
                (Stream::RgbCameraInfo, &cameras[1], &frames.rgb),
            ] {
                if self.server.wants(stream) {
                    self.publish_with(stream, nanos, |out| {
                        ros2::camera_info(out, camera, frame_id, nanos)
                    });
                }
            }
        }
        let p = &capture.products;
        if let Some(d) = p.metric_depth.get() {
            if self.server.wants(Stream::DepthImage) {
                self.publish_in_format(
                    Stream::DepthImage,
                    nanos,
                    |out| codec::encode_depth_image(d, &frames.depth, nanos, out),
                    |out| ros2::depth_image(out, d, &frames.depth, nanos),
                );
            }
            if self.server.wants(Stream::DepthImageMm) {
                self.publish_in_format(
                    Stream::DepthImageMm,
                    nanos,
                    |out| codec::encode_depth_image_mm(d, &frames.depth, nanos, out),
                    |out| ros2::depth_image_mm(out, d, &frames.depth, nanos),
                );
            }
        }
        if let Some(d) = p.registered_depth.get() {
            if self.server.wants(Stream::RegisteredDepth) {
                self.publish_in_format(
                    Stream::RegisteredDepth,
                    nanos,
                    |out| codec::encode_depth_image(d, &frames.rgb, nanos, out),
                    |out| ros2::depth_image(out, d, &frames.rgb, nanos),
                );
            }
        }
        if let Some(rgb) = p.rgb.get() {
            if self.server.wants(Stream::Rgb) {
                self.publish_in_format(
                    Stream::Rgb,
                    nanos,
                    |out| codec::encode_rgb_image(rgb, &frames.rgb, nanos, out),
                    |out| ros2::rgb_image(out, rgb, &frames.rgb, nanos),
                );
            }
            if self.server.wants(Stream::RgbJpeg) {
                let quality = self.server.settings().jpeg_quality();
                match codec::rgb_jpeg(rgb, quality, &frames.rgb, nanos) {
                    Ok(image) => self.publish_in_format(
                        Stream::RgbJpeg,
                        nanos,
                        |out| codec::foxglove_encode(&image, out),
                        |out| ros2::compressed_image_of(out, &image),
                    ),
                    Err(e) => tracing::warn!("live: JPEG encoding failed: {e}"),
                }
            }
        }
        match (p.points.get(), p.cloud.get()) {
            // The points go out as the chain wrote them, after a head encoded here.
            (Some(points), _) if self.server.wants(Stream::Points) => {
                self.publish_points(Stream::Points, nanos, Arc::clone(points))
            }
            // The pinhole pass leaves them in the organized cloud.
            (None, Some(cloud)) if self.server.wants(Stream::Points) => self.publish_in_format(
                Stream::Points,
                nanos,
                |out| codec::encode_point_cloud(cloud, 1, &frames.depth, nanos, out),
                |out| ros2::decimated_point_cloud2(out, cloud, 1, &frames.depth, nanos),
            ),
            _ => {}
        }
        if let Some(cloud) = p.cloud.get() {
            if self.server.wants(Stream::PointsOrganized) {
                self.publish_in_format(
                    Stream::PointsOrganized,
                    nanos,
                    |out| codec::encode_organized_cloud(cloud, &frames.depth, nanos, out),
                    |out| ros2::organized_point_cloud2(out, cloud, &frames.depth, nanos),
                );
            }
        }
        if self.server.wants(Stream::PointsDecimated) {
            let decimation = self.server.settings().points_decimation();
            match (p.decimated_points.get(), p.points.get(), p.cloud.get()) {
                // As the chain wrote them (at the decimation asked for when the capture was
                // processed, should a client have changed it since and no organized cloud
                // be there to take the new one from).
                (Some(d), _, cloud) if d.decimation == decimation || cloud.is_none() => {
                    self.publish_points(Stream::PointsDecimated, nanos, Arc::clone(d))
                }
                // A decimation of 1 is the whole cloud.
                (_, Some(points), _) if decimation <= 1 => {
                    self.publish_points(Stream::PointsDecimated, nanos, Arc::clone(points))
                }
                (_, _, Some(cloud)) => self.publish_in_format(
                    Stream::PointsDecimated,
                    nanos,
                    |out| codec::encode_point_cloud(cloud, decimation, &frames.depth, nanos, out),
                    |out| {
                        ros2::decimated_point_cloud2(out, cloud, decimation, &frames.depth, nanos)
                    },
                ),
                _ => {}
            }
        }
    }
}
