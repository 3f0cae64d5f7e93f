//! The MCAP recorder: a writer thread behind a bounded queue, so capture never waits for the
//! disk. When the queue is full the capture is not written, counted, and reported loudly.
//!
//! Chunks are compressed (zstd by default) and written in one piece each, so a file cut off by
//! `kill -9` or power loss holds every chunk completed before the cut; `kinectd recover`
//! rebuilds a finished file from them.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::channels::codec;
use crate::channels::header::RecordingHeader;
use crate::channels::schema::{self, *};
use crate::frame::events::{FramesDropped, SideEvent};
use crate::frame::{Capture, RawVideoFrame};
use crate::output::PendingOutput;

#[derive(Debug, Error)]
pub enum RecordError {
    #[error("{}: {source}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {what}: {source}", path.display())]
    Mcap {
        path: PathBuf,
        what: &'static str,
        source: mcap::McapError,
    },
    #[error("{}: the writer thread stopped unexpectedly", path.display())]
    WriterGone { path: PathBuf },
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    #[error("{}: only {} MB free there; kinectd keeps --record-min-free {} MB free and starts no recording below it", path.display(), free / 1_000_000, reserve / 1_000_000)]
    LowDisk {
        path: PathBuf,
        free: u64,
        reserve: u64,
    },
    #[error("{}: the recording stopped at a write error and keeps the {kept_captures} captures ({kept_messages} messages) that reached the disk before it; `kinectd recover` makes a finished file of them", path.display())]
    Failed {
        path: PathBuf,
        /// Reported the moment it happened ([`Recorder::failure`]), so not part of this
        /// message.
        error: Box<RecordError>,
        kept_captures: u64,
        kept_messages: u64,
    },
}

/// How chunks are compressed (`run --compression`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ChunkCompression {
    Zstd,
    Lz4,
    None,
}

/// Which processed products are recorded beside the raw frames (which always are).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecordedProducts {
    /// Metric depth, registered depth and RGB as `foxglove.RawImage`.
    pub images: bool,
    /// The coloured point cloud as `foxglove.PointCloud`.
    pub cloud: bool,
    /// Keep every n-th row and column of the cloud (1 = full).
    pub cloud_decimation: usize,
}

/// Which products a recording keeps beside the raw frames, as users choose them
/// (`--record-products`, `/kinectd/start_recording`'s `products`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ProductChoice {
    /// Raw frames, calibration, camera info, transforms, status and motor only.
    Raw,
    /// Also metric depth, registered depth and RGB as foxglove.RawImage.
    Images,
    /// Also the coloured point cloud as foxglove.PointCloud.
    All,
}

impl RecordedProducts {
    /// The products `choice` names, the cloud keeping every `cloud_decimation`-th row and
    /// column (at least 1).
    pub fn chosen(choice: ProductChoice, cloud_decimation: usize) -> RecordedProducts {
        RecordedProducts {
            images: choice != ProductChoice::Raw,
            cloud: choice == ProductChoice::All,
            cloud_decimation: cloud_decimation.max(1),
        }
    }

    pub const RAW_ONLY: RecordedProducts = RecordedProducts {
        images: false,
        cloud: false,
        cloud_decimation: 1,
    };

    /// Whether any processed product is recorded (the chain must run for the recording).
    pub fn any(self) -> bool {
        self.images || self.cloud
    }
}

#[derive(Clone, Debug)]
pub struct RecorderOptions {
    pub compression: ChunkCompression,
    /// Uncompressed bytes per chunk; a crash loses at most the chunk being filled.
    pub chunk_bytes: u64,
    /// Captures that may wait for the disk before new ones are dropped.
    pub queue_captures: usize,
    pub products: RecordedProducts,
    /// Wait for the disk instead of dropping (offline sources: replays, imports, scenes).
    pub wait_for_disk: bool,
    /// A recorder dropped without [`Recorder::finish`] (the run failed) still finishes its
    /// file and gives it its name: a capture keeps what it recorded. Conversions, which can
    /// simply be run again, set this to false and leave nothing half done behind.
    pub keep_if_dropped: bool,
    /// Free bytes kept on the recording's file system (`--record-min-free`): no recording
    /// starts below it, and a recording that brings the disk below it stops recording (its
    /// file finished whole); 0: none kept.
    pub min_free_bytes: u64,
}

impl Default for RecorderOptions {
    fn default() -> RecorderOptions {
        RecorderOptions {
            compression: ChunkCompression::Zstd,
            chunk_bytes: 4 << 20,
            queue_captures: 30,
            products: RecordedProducts::RAW_ONLY,
            wait_for_disk: false,
            keep_if_dropped: true,
            min_free_bytes: 0,
        }
    }
}

/// Per-topic totals of a finished recording.
#[derive(Clone, Debug, Default)]
pub struct RecordingReport {
    pub path: PathBuf,
    pub messages: BTreeMap<String, u64>,
    /// Uncompressed message bytes written.
    pub message_bytes: u64,
    /// Size of the finished file.
    pub file_bytes: u64,
    pub captures_written: u64,
    /// Captures not written because the queue was full.
    pub captures_dropped: u64,
    /// Other messages (status, transforms) not written because the queue was full.
    pub messages_dropped: u64,
    /// Captures not written because the disk was down to the free-space reserve.
    pub captures_below_reserve: u64,
    /// Time the writer thread spent encoding, compressing and writing.
    pub busy: Duration,
}

impl RecordingReport {
    /// What a finished recording holds.
    pub fn lines(&self) -> Vec<String> {
        let report = self;
        let busy = report.busy.as_secs_f64();
        let mut lines = vec![format!(
            "recorded: {} ({} bytes, {} captures, {} messages; writer busy {:.3} s, {:.1} MB/s of messages)",
            report.path.display(),
            report.file_bytes,
            report.captures_written,
            report.messages.values().sum::<u64>(),
            busy,
            if busy > 0.0 { report.message_bytes as f64 / busy / 1e6 } else { 0.0 },
        )];
        lines.extend(
            report
                .messages
                .iter()
                .map(|(topic, count)| format!("  {topic}: {count}")),
        );
        if report.captures_dropped + report.messages_dropped > 0 {
            lines.push(format!(
                "NOT RECORDED (the disk was behind): {} captures, {} other messages",
                report.captures_dropped, report.messages_dropped
            ));
        }
        if report.captures_below_reserve > 0 {
            lines.push(format!(
                "NOT RECORDED (the disk was down to --record-min-free): {} captures",
                report.captures_below_reserve
            ));
        }
        lines
    }
}

enum Job {
    Video(Arc<RawVideoFrame>),
    Capture {
        capture: Arc<Capture>,
        dropped_before: FramesDropped,
    },
    Message {
        topic: &'static str,
        nanos: u64,
        data: Vec<u8>,
    },
    /// A looped replay's next pass starts at `nanos` (a metadata record marks it).
    LoopRestart {
        nanos: u64,
        pass: u64,
    },
}

pub struct Recorder {
    path: PathBuf,
    products: RecordedProducts,
    written: Arc<std::sync::atomic::AtomicU64>,
    /// The recording's temporary name until it is finished.
    output: Option<PendingOutput>,
    /// The writer thread's first error, the moment it happens.
    failure: Arc<Mutex<Option<String>>>,
    sender: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<Result<RecordingReport, RecordError>>>,
    captures_dropped: u64,
    messages_dropped: u64,
    captures_below_reserve: u64,
    last_warning: Option<Instant>,
    /// The free-space reserve, the folder it is looked up in, when it last was, and whether
    /// it has been reached (nothing more is recorded then).
    min_free_bytes: u64,
    folder: PathBuf,
    free_checked: Option<Instant>,
    reserve_reached: bool,
    wait_for_disk: bool,
    keep_if_dropped: bool,
}

/// The channels every recording declares, with their schemas.
struct Channels {
    ids: BTreeMap<&'static str, u16>,
}

impl Channels {
    /// Declares the catalogue's channels a recording with `products` has, schemas shared
    /// between channels that have the same one.
    fn declare(
        w: &mut mcap::Writer<File>,
        products: RecordedProducts,
        ground_truth: bool,
    ) -> Result<Channels, mcap::McapError> {
        use crate::channels::catalogue::Stream;
        let mut streams = vec![
            Stream::RawDepth,
            Stream::RawVideo,
            Stream::DeviceCalibration,
            Stream::AppliedCalibration,
            Stream::Status,
            Stream::Motor,
            Stream::Measurements,
            Stream::MeasurementMarkers,
            Stream::DepthCameraInfo,
            Stream::RgbCameraInfo,
            Stream::Transforms,
        ];
        if products.images {
            streams.extend([Stream::DepthImage, Stream::RegisteredDepth, Stream::Rgb]);
        }
        if ground_truth {
            streams.push(Stream::GroundTruthDepth);
        }
        if products.cloud {
            streams.push(Stream::Points);
        }
        let mut schemas: BTreeMap<String, u16> = BTreeMap::new();
        let mut ids = BTreeMap::new();
        for stream in streams {
            let schema = stream.schema();
            let schema_id = match schemas.get(&schema.name) {
                Some(&id) => id,
                None => {
                    let id = w.add_schema(&schema.name, schema.encoding, &schema.data)?;
                    schemas.insert(schema.name.clone(), id);
                    id
                }
            };
            let channel = w.add_channel(
                schema_id,
                stream.topic(),
                stream.message_encoding(),
                &BTreeMap::new(),
            )?;
            ids.insert(stream.topic(), channel);
        }
        Ok(Channels { ids })
    }
}

struct WriterThread {
    /// The name errors give (the recording's real name).
    path: PathBuf,
    /// Where the bytes go until the recording is finished.
    file_path: PathBuf,
    writer: mcap::Writer<File>,
    channels: Channels,
    products: RecordedProducts,
    sequence: BTreeMap<u16, u32>,
    last_video: Option<u64>,
    /// Video frames lost since the last video frame written.
    video_dropped: u64,
    /// Written just before the first message, at that message's log time, so a recording's
    /// time span is that of its frames.
    pending_header: Option<RecordingHeader>,
    /// Reused for every raw frame's encoding, so frames cost no allocation here.
    frame_buffer: Vec<u8>,
    /// The frame ids of the recording's messages (shared, so encoding borrows no `self`).
    frames: Arc<crate::channels::schema::CameraFrames>,
    /// The same file, for pushing finished chunks to the disk now and then (power loss
    /// then costs at most the last second or so, not whatever the OS had cached).
    sync_handle: Option<File>,
    last_sync: Instant,
    report: RecordingReport,
    /// Message bytes written so far, for the live status line.
    written: Arc<std::sync::atomic::AtomicU64>,
}

impl WriterThread {
    fn mcap(&self, what: &'static str) -> impl FnOnce(mcap::McapError) -> RecordError + '_ {
        move |source| RecordError::Mcap {
            path: self.path.clone(),
            what,
            source,
        }
    }

    /// Marks where a looped replay's pass `pass` starts (`kinectd info` reads it).
    fn loop_restart(&mut self, nanos: u64, pass: u64) -> Result<(), RecordError> {
        let metadata = std::collections::BTreeMap::from([
            ("log_time_ns".to_string(), nanos.to_string()),
            ("pass".to_string(), pass.to_string()),
        ]);
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: schema::METADATA_LOOP_RESTART.to_string(),
                metadata,
            })
            .map_err(self.mcap("marking a loop restart"))
    }

    fn write(&mut self, topic: &'static str, nanos: u64, data: &[u8]) -> Result<(), RecordError> {
        let Some(&channel_id) = self.channels.ids.get(topic) else {
            return Ok(());
        };
        let seq = self.sequence.entry(channel_id).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *seq,
            log_time: nanos,
            publish_time: nanos,
        };
        *seq = seq.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|source| match source {
                // The disk's own words (no space left, an I/O error), not the library's.
                mcap::McapError::Io(source) => RecordError::Write {
                    path: self.path.clone(),
                    source,
                },
                source => RecordError::Mcap {
                    path: self.path.clone(),
                    what: "writing a message",
                    source,
                },
            })?;
        *self.report.messages.entry(topic.to_string()).or_insert(0) += 1;
        self.report.message_bytes += data.len() as u64;
        self.written
            .fetch_add(data.len() as u64, std::sync::atomic::Ordering::Relaxed);
        Ok(())
    }

    /// Writes a message that `encode` appends to the reused frame buffer.
    fn write_with(
        &mut self,
        topic: &'static str,
        nanos: u64,
        encode: impl FnOnce(&mut Vec<u8>),
    ) -> Result<(), RecordError> {
        let mut buf = std::mem::take(&mut self.frame_buffer);
        buf.clear();
        encode(&mut buf);
        let written = self.write(topic, nanos, &buf);
        self.frame_buffer = buf;
        written
    }

    /// Writes a video frame unless it is the one written last.
    fn video(&mut self, video: &RawVideoFrame) -> Result<(), RecordError> {
        if self.last_video != Some(video.info.sequence) {
            let nanos = codec::unix_nanos(video.info.host_wall);
            let mut buf = std::mem::take(&mut self.frame_buffer);
            buf.clear();
            codec::encode_video(video, &self.frames.rgb, self.video_dropped, &mut buf);
            let written = self.write(TOPIC_VIDEO_RAW, nanos, &buf);
            self.frame_buffer = buf;
            written?;
            self.video_dropped = 0;
            self.last_video = Some(video.info.sequence);
        }
        Ok(())
    }

    fn capture(
        &mut self,
        capture: &Capture,
        dropped_before: FramesDropped,
    ) -> Result<(), RecordError> {
        let nanos = codec::unix_nanos(capture.depth.info.host_wall);
        // Video losses go with the next video frame written.
        self.video_dropped += dropped_before.video;
        // A video frame can be paired with several depth frames; it is written once, first.
        let paired = capture.video.as_ref().map(|v| v.info.sequence);
        if let Some(video) = &capture.video {
            self.video(video)?;
        }
        let mut buf = std::mem::take(&mut self.frame_buffer);
        buf.clear();
        let frames = Arc::clone(&self.frames);
        codec::encode_depth(
            &capture.depth,
            &frames.depth,
            paired,
            dropped_before.depth,
            &mut buf,
        );
        let written = self.write(TOPIC_DEPTH_RAW, nanos, &buf);
        self.frame_buffer = buf;
        written?;
        let p = &capture.products;
        if self.products.images {
            if let Some(d) = p.metric_depth.get() {
                self.write_with(TOPIC_DEPTH_IMAGE, nanos, |out| {
                    codec::encode_depth_image(d, &frames.depth, nanos, out)
                })?;
            }
            if let Some(d) = p.registered_depth.get() {
                self.write_with(TOPIC_REGISTERED_DEPTH_IMAGE, nanos, |out| {
                    codec::encode_depth_image(d, &frames.rgb, nanos, out)
                })?;
            }
            if let Some(rgb) = p.rgb.get() {
                self.write_with(TOPIC_RGB_IMAGE, nanos, |out| {
                    codec::encode_rgb_image(rgb, &frames.rgb, nanos, out)
                })?;
            }
        }
        if self.products.cloud {
            let decimation = self.products.cloud_decimation;
            let decimated = p
                .decimated_points
                .get()
                .filter(|d| d.decimation == decimation);
            match (p.points.get(), decimated, p.cloud.get()) {
                (Some(points), _, _) if decimation <= 1 => {
                    self.write_with(TOPIC_POINTS, nanos, |out| {
                        codec::encode_points(points, &frames.depth, nanos, out)
                    })?;
                }
                (_, Some(d), _) => {
                    self.write_with(TOPIC_POINTS, nanos, |out| {
                        codec::encode_points(&d.points, &frames.depth, nanos, out)
                    })?;
                }
                (_, _, Some(cloud)) => {
                    self.write_with(TOPIC_POINTS, nanos, |out| {
                        codec::encode_point_cloud(cloud, decimation, &frames.depth, nanos, out)
                    })?;
                }
                _ => {}
            }
        }
        self.report.captures_written += 1;
        Ok(())
    }

    /// Writes every job until the queue closes; the first error is published at once in
    /// `failure` (the capture loop reports it and applies its policy) and ends the thread.
    fn run_reporting(
        self,
        jobs: Receiver<Job>,
        failure: Arc<Mutex<Option<String>>>,
    ) -> Result<RecordingReport, RecordError> {
        let result = self.run(jobs);
        if let Err(e) = &result {
            *failure.lock().unwrap_or_else(|p| p.into_inner()) =
                Some(crate::errors::full_message(e));
        }
        result
    }

    fn run(mut self, jobs: Receiver<Job>) -> Result<RecordingReport, RecordError> {
        while let Ok(job) = jobs.recv() {
            let start = Instant::now();
            if let Some(header) = self.pending_header.take() {
                self.header(&header, job_time(&job))?;
            }
            match job {
                Job::Capture {
                    capture,
                    dropped_before,
                } => {
                    let sequence = capture.depth.info.sequence;
                    let _span = tracing::debug_span!("record", sequence).entered();
                    self.capture(&capture, dropped_before)?
                }
                Job::Video(video) => self.video(&video)?,
                Job::Message { topic, nanos, data } => self.write(topic, nanos, &data)?,
                Job::LoopRestart { nanos, pass } => self.loop_restart(nanos, pass)?,
            }
            if self.last_sync.elapsed() >= SYNC_INTERVAL {
                self.sync();
            }
            self.report.busy += start.elapsed();
        }
        let start = Instant::now();
        if let Some(header) = self.pending_header.take() {
            self.header(&header, header.start_nanos)?;
        }
        self.writer.finish().map_err(self.mcap("finishing"))?;
        self.report.busy += start.elapsed();
        self.report.file_bytes = std::fs::metadata(&self.file_path)
            .map(|m| m.len())
            .unwrap_or(0);
        Ok(self.report)
    }
}

/// How often finished chunks are forced to the disk.
const SYNC_INTERVAL: Duration = Duration::from_secs(1);
/// How often a recording looks up the free space its reserve is kept in (a statvfs call).
const FREE_CHECK_INTERVAL: Duration = Duration::from_millis(250);

impl WriterThread {
    fn sync(&mut self) {
        if let Some(file) = &self.sync_handle {
            if let Err(e) = file.sync_data() {
                tracing::warn!("{}: cannot sync to disk: {e}", self.path.display());
            }
        }
        self.last_sync = Instant::now();
    }
}

/// The log time of a queued job: a capture's earliest frame.
fn job_time(job: &Job) -> u64 {
    match job {
        Job::Video(v) => codec::unix_nanos(v.info.host_wall),
        Job::Capture { capture, .. } => {
            let depth = codec::unix_nanos(capture.depth.info.host_wall);
            match &capture.video {
                Some(v) => depth.min(codec::unix_nanos(v.info.host_wall)),
                None => depth,
            }
        }
        Job::Message { nanos, .. } | Job::LoopRestart { nanos, .. } => *nanos,
    }
}

impl Recorder {
    /// Starts the recording planned as `output` (written under its temporary name, given its
    /// real name by [`Recorder::finish`]) and writes the channels and metadata before
    /// returning, so a file that cannot be written fails here, not mid-run. The calibration
    /// messages follow at the log time of the first frame.
    pub fn create(
        output: PendingOutput,
        header: &RecordingHeader,
        options: &RecorderOptions,
        ground_truth: bool,
    ) -> Result<Recorder, RecordError> {
        let mut output = output;
        let path = output.target().to_path_buf();
        let path = path.as_path();
        let folder = crate::output::folder_of(path);
        if options.min_free_bytes > 0 {
            if let Some(free) = crate::output::free_bytes(&folder) {
                if free < options.min_free_bytes {
                    return Err(RecordError::LowDisk {
                        path: folder,
                        free,
                        reserve: options.min_free_bytes,
                    });
                }
            }
        }
        let file = output.take_file().ok_or_else(|| RecordError::Create {
            path: output.path().to_path_buf(),
            source: std::io::Error::other("its temporary file was already taken"),
        })?;
        let sync_handle = file.try_clone().ok();
        let mcap_err = |what: &'static str| {
            let path = path.to_path_buf();
            move |source| RecordError::Mcap { path, what, source }
        };
        let compression = match options.compression {
            ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
            ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
            ChunkCompression::None => None,
        };
        // disable_seeking: each chunk is assembled in memory and written in one piece, so a
        // cut-off file never ends in a chunk whose header still holds placeholder lengths.
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("kinectd {}", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .chunk_size(Some(options.chunk_bytes))
            .disable_seeking(true)
            .create(file)
            .map_err(mcap_err("starting the file"))?;
        let channels = Channels::declare(&mut writer, options.products, ground_truth)
            .map_err(mcap_err("declaring channels"))?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_string(),
                metadata: header.metadata.clone(),
            })
            .map_err(mcap_err("writing metadata"))?;
        let mut thread = WriterThread {
            path: path.to_path_buf(),
            file_path: output.path().to_path_buf(),
            writer,
            channels,
            products: options.products,
            sequence: BTreeMap::new(),
            last_video: None,
            video_dropped: 0,
            pending_header: Some(header.clone()),
            frame_buffer: Vec::new(),
            frames: Arc::new(header.frames.clone()),
            sync_handle,
            last_sync: Instant::now(),
            report: RecordingReport {
                path: path.to_path_buf(),
                ..Default::default()
            },
            written: Arc::default(),
        };
        let written = Arc::clone(&thread.written);
        // Everything written so far reaches the file now, before the first frame.
        thread
            .writer
            .flush()
            .map_err(mcap_err("writing the header chunk"))?;
        let (sender, jobs) = mpsc::sync_channel(options.queue_captures.max(1));
        let failure = Arc::new(Mutex::new(None));
        let thread_failure = Arc::clone(&failure);
        let handle = std::thread::Builder::new()
            .name("kinectd-recorder".into())
            .spawn(move || thread.run_reporting(jobs, thread_failure))
            .map_err(|source| RecordError::Create {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Recorder {
            path: path.to_path_buf(),
            products: options.products,
            written,
            output: Some(output),
            failure,
            sender: Some(sender),
            thread: Some(handle),
            captures_dropped: 0,
            messages_dropped: 0,
            captures_below_reserve: 0,
            last_warning: None,
            min_free_bytes: options.min_free_bytes,
            folder: folder.clone(),
            free_checked: None,
            reserve_reached: false,
            wait_for_disk: options.wait_for_disk,
            keep_if_dropped: options.keep_if_dropped,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the chain must compute for the products this recording keeps.
    pub fn demand(&self) -> crate::process::demand::Demand {
        let p = self.products;
        // A full cloud is written from the points as they are; a decimated one is taken from
        // the organized cloud's grid.
        let images = crate::process::demand::Demand {
            rgb: p.images,
            registered_depth: p.images,
            ..crate::process::demand::Demand::NOTHING
        };
        match p.cloud {
            true => images.union(crate::process::demand::Demand::decimated_cloud(
                p.cloud_decimation,
            )),
            false => images,
        }
    }

    /// Queues a capture (and whatever products are attached to it). Never blocks: when the
    /// writer is behind, the capture is dropped, counted and reported. `dropped_before` is
    /// what the source lost since the previous capture, per stream.
    pub fn record(&mut self, capture: &Arc<Capture>, dropped_before: FramesDropped) -> bool {
        // A failed recording writes nothing more; what follows is not the disk being slow.
        if self.has_failed() && !self.reserve_reached {
            return false;
        }
        if self.below_reserve() {
            self.captures_below_reserve += 1;
            return false;
        }
        let job = Job::Capture {
            capture: Arc::clone(capture),
            dropped_before,
        };
        let queued = self.try_send(job);
        if !queued {
            self.captures_dropped += 1;
            self.warn();
        }
        queued
    }

    /// Queues what a source delivered outside a capture (an unpaired video frame, a motor
    /// reading).
    pub fn record_side_event(&mut self, event: &SideEvent) -> bool {
        match event {
            SideEvent::Video(v) => {
                let queued = self.try_send(Job::Video(Arc::clone(v)));
                if !queued {
                    self.messages_dropped += 1;
                    self.warn();
                }
                queued
            }
            SideEvent::Message(m) => self.queue_message(m.topic, m.nanos, m.data.clone()),
            SideEvent::LoopRestart { nanos, pass } => {
                let queued = self.try_send(Job::LoopRestart {
                    nanos: *nanos,
                    pass: *pass,
                });
                if !queued {
                    self.messages_dropped += 1;
                    self.warn();
                }
                queued
            }
            SideEvent::Motor(m) => {
                let json = schema::motor_json(m.device_timestamp, &m.state);
                self.queue_message(
                    TOPIC_MOTOR,
                    codec::unix_nanos(m.host_wall),
                    json.to_string().into_bytes(),
                )
            }
        }
    }

    /// Queues a small message the pipeline made (a measurement, its markers) on `stream`'s
    /// channel.
    pub fn record_message(
        &mut self,
        stream: crate::channels::catalogue::Stream,
        nanos: u64,
        data: &[u8],
    ) -> bool {
        self.queue_message(stream.topic(), nanos, data.to_vec())
    }

    /// Queues a status report (JSON) on the status channel.
    pub fn record_status(&mut self, nanos: u64, status: &serde_json::Value) -> bool {
        let data = status.to_string().into_bytes();
        self.queue_message(TOPIC_STATUS, nanos, data)
    }

    /// Queues a transform on `/tf`.
    pub fn record_transform(
        &mut self,
        nanos: u64,
        transform: &foxglove::messages::FrameTransform,
    ) -> bool {
        self.queue_message(TOPIC_TF, nanos, prost::Message::encode_to_vec(transform))
    }

    /// Queues the true depth of a synthetic frame.
    pub fn record_ground_truth(
        &mut self,
        nanos: u64,
        image: &foxglove::messages::RawImage,
    ) -> bool {
        self.queue_message(
            TOPIC_GROUND_TRUTH_DEPTH,
            nanos,
            prost::Message::encode_to_vec(image),
        )
    }

    fn queue_message(&mut self, topic: &'static str, nanos: u64, data: Vec<u8>) -> bool {
        let queued = self.try_send(Job::Message { topic, nanos, data });
        if !queued {
            self.messages_dropped += 1;
            self.warn();
        }
        queued
    }

    fn try_send(&mut self, job: Job) -> bool {
        if self.wait_for_disk {
            return self.sender.as_ref().is_some_and(|s| s.send(job).is_ok());
        }
        match self.sender.as_ref().map(|s| s.try_send(job)) {
            Some(Ok(())) => true,
            Some(Err(TrySendError::Full(_))) | Some(Err(TrySendError::Disconnected(_))) | None => {
                false
            }
        }
    }

    fn warn(&mut self) {
        if self.has_failed() {
            // The capture loop reports a failed writer itself, once.
            return;
        }
        let now = Instant::now();
        if self
            .last_warning
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1))
        {
            tracing::warn!(
                "{}: the disk is not keeping up; {} captures and {} other messages not recorded so far",
                self.path.display(),
                self.captures_dropped,
                self.messages_dropped
            );
            self.last_warning = Some(now);
        }
    }

    /// Whether the disk is below the free-space reserve (looked up every quarter second);
    /// the first time, the recording stops recording and says why as its failure.
    fn below_reserve(&mut self) -> bool {
        if self.reserve_reached || self.min_free_bytes == 0 {
            return self.reserve_reached;
        }
        if self
            .free_checked
            .is_some_and(|t| t.elapsed() < FREE_CHECK_INTERVAL)
        {
            return false;
        }
        self.free_checked = Some(Instant::now());
        let Some(free) = crate::output::free_bytes(&self.folder) else {
            return false;
        };
        if free >= self.min_free_bytes {
            return false;
        }
        self.reserve_reached = true;
        let mut failure = self.failure.lock().unwrap_or_else(|p| p.into_inner());
        failure.get_or_insert(format!(
            "{}: only {} MB free on its disk, below --record-min-free {} MB: it records no more captures (the file is finished whole)",
            self.path.display(),
            free / 1_000_000,
            self.min_free_bytes / 1_000_000
        ));
        true
    }

    /// Whether the writer has failed (without copying its message, as every capture asks).
    fn has_failed(&self) -> bool {
        self.failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .is_some()
    }

    /// The writer's error, as soon as it has one: nothing more is recorded after it.
    pub fn failure(&self) -> Option<String> {
        self.failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Message bytes the writer has written so far.
    pub fn bytes_written(&self) -> u64 {
        self.written.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Captures dropped because the queue was full, so far.
    pub fn captures_dropped(&self) -> u64 {
        self.captures_dropped
    }

    /// Captures not recorded because the disk was down to the free-space reserve, so far.
    pub fn captures_below_reserve(&self) -> u64 {
        self.captures_below_reserve
    }

    /// The size of the file on the disk so far (compressed, what the disk holds).
    pub fn file_bytes(&self) -> u64 {
        self.output
            .as_ref()
            .and_then(|o| std::fs::metadata(o.path()).ok())
            .map_or(0, |m| m.len())
    }

    /// The folder the recording is in, whose disk its free-space reserve is kept on.
    pub fn folder(&self) -> &Path {
        &self.folder
    }

    /// Waits for the queue to drain, finishes the file (summary, indexes, footer) and gives
    /// it its real name. When the writer failed (a full disk), the file keeps its real name
    /// with what reached the disk, and the error says how much that is.
    pub fn finish(mut self) -> Result<RecordingReport, RecordError> {
        self.close()
    }

    fn close(&mut self) -> Result<RecordingReport, RecordError> {
        drop(self.sender.take());
        let handle = self.thread.take().expect("finish is called once");
        let joined = handle.join().map_err(|_| RecordError::WriterGone {
            path: self.path.clone(),
        });
        let output = self.output.take().expect("the output is kept until closed");
        match joined.and_then(|r| r) {
            Ok(mut report) => {
                output.commit()?;
                report.captures_dropped = self.captures_dropped;
                report.captures_below_reserve = self.captures_below_reserve;
                report.messages_dropped = self.messages_dropped;
                Ok(report)
            }
            Err(error) => {
                // What reached the disk keeps the real name, where the user looks for it.
                let (kept_captures, kept_messages) = crate::record::inspect::inspect(output.path())
                    .map_or((0, 0), |info| (info.depth.frames, info.messages));
                output.commit()?;
                Err(RecordError::Failed {
                    path: self.path.clone(),
                    error: Box::new(error),
                    kept_captures,
                    kept_messages,
                })
            }
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.thread.is_none() {
            return;
        }
        if self.keep_if_dropped {
            // An error path of a capture: the file is finished and kept.
            if let Err(e) = self.close() {
                tracing::error!("{e}");
            }
        } else {
            drop(self.sender.take());
            if let Some(handle) = self.thread.take() {
                let _ = handle.join();
            }
            // Dropping the pending output removes the unfinished file.
            self.output.take();
        }
    }
}

impl WriterThread {
    fn header(&mut self, header: &RecordingHeader, t: u64) -> Result<(), RecordError> {
        for (stream, data) in crate::channels::header::header_messages(
            header,
            t,
            crate::channels::catalogue::MessageFormat::Foxglove,
        ) {
            self.write(stream.topic(), t, &data)?;
        }
        Ok(())
    }
}
