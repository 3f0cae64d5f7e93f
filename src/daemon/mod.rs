//! The capture pipeline behind `kinectd run`: a capture thread takes frames from the source
//! and hands them through a bounded queue to the chain thread, which computes what the
//! recorder and the sinks ([`sink`]: the live server, later other transports) ask for and
//! fans the capture out to them; the status channel once a second, the statistics of the
//! run, and what the run says at its end ([`report`]).

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
pub mod measure_worker;
pub mod measurements;
pub mod recording_plan;
pub mod recordings_folder;
pub mod report;
pub mod session;
pub mod status_line;

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::time::{Duration, Instant};

use thiserror::Error;

use crate::channels::sink::Sink;
use crate::control::{Call, ControlInbox, Request};
use crate::daemon::recording_plan::RecordingPlan;
use crate::frame::Capture;
use crate::process::demand::Demand;

use crate::digest::OutputDigest;
use crate::frame::events::{FramesDropped, SideEvent};
use crate::process::chain::Chain;
use crate::record::segments::{Segments, SegmentsReport};
use crate::record::writer::{RecordError, Recorder, RecordingReport};
use crate::source::{DeviceRequest, FrameSource, SourceError, SourceState, SourceStateCell};
use crate::stop::{InputLines, LineWait, StopSignal};

#[derive(Debug, Error)]
pub enum RunError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error("standard input: {0}")]
    Input(#[from] std::io::Error),
}

/// What to do when the recording cannot be written (`run --on-record-error`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum OnRecordError {
    /// End the run; the file keeps what reached the disk.
    Stop,
    /// Keep processing (and reporting) without recording.
    Continue,
}

/// How a run goes.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Stop after this many captures.
    pub frames: Option<u64>,
    /// Wait for a line on standard input before each capture.
    pub step: bool,
    /// Fold every processed product into a digest.
    pub digest: bool,
    pub on_record_error: OnRecordError,
    /// Show a status line while running (every second on a terminal, every ten seconds
    /// otherwise).
    pub status_line: bool,
    /// The Kinect's id in a session of several, which its status lines start with.
    pub label: Option<String>,
    /// What the run measures on its own, and where measurements are placed.
    pub measure: measurements::LiveMeasureOptions,
}

/// Everything a finished run has to say (see [`report`] for how it is said).
#[derive(Debug)]
pub struct RunOutcome {
    pub source: String,
    pub interrupted: bool,
    pub captures: u64,
    pub with_colour: u64,
    /// Captures recorded without processing: 10-bit depth.
    pub raw_only: u64,
    /// Video frames that came without a depth frame (a source streaming video alone).
    pub video_alone: u64,
    /// Means over processed captures, in per cent.
    pub valid_depth_pct: f64,
    /// Means over the captures registered (`None`: no capture was, nothing asked for it).
    pub registered_pct: Option<f64>,
    pub coloured_pct: Option<f64>,
    /// Captures whose registered image was sampled for `registered_pct`.
    pub registered_captures: u64,
    /// Captures whose cloud was sampled for `coloured_pct`.
    pub coloured_captures: u64,
    /// Captures the chain thread was too far behind to take (live sources only).
    pub chain_dropped: u64,
    /// Captures recorded raw but not processed: the chain was behind (live sources only).
    pub chain_skipped: u64,
    /// Report lines of the sinks (the live server's clients and messages).
    pub sink_lines: Vec<String>,
    /// What the run measured (docs/measure.md), for its report.
    pub measurement_lines: Vec<String>,
    /// Median chain time, milliseconds.
    pub median_ms: Option<f64>,
    pub kernel: &'static str,
    /// Median depth→colour skew (ms), and whether it is from host times.
    pub skew: Option<(f64, bool)>,
    pub buffers_allocated: usize,
    pub digest: Option<(u64, u64)>,
    /// The recording, when there was one: its report, or why it could not be finished.
    pub recording: Option<Result<RecordingReport, RecordError>>,
    /// Recordings that clients stopped during the run, in order.
    pub recordings_stopped: Vec<Result<RecordingReport, RecordError>>,
    /// The segments of a segmented recording finished before its last (which is
    /// `recording`), and those removed by `--record-keep`.
    pub segments: Option<SegmentsReport>,
    pub source_statistics: Vec<String>,
    /// What the source dropped.
    pub dropped: Vec<String>,
    /// What the pipeline did not process, record or publish (the chain or a sink behind).
    pub pipeline_dropped: Vec<String>,
    pub unprocessed: Vec<String>,
    /// The source gave nothing at all (no capture, nothing kept raw, no video).
    pub nothing: bool,
}

/// Captures that may wait for the chain thread to process them; beyond them a live
/// source's captures skip the live products (counted) and are only recorded.
const CHAIN_QUEUE: usize = 8;

/// Captures that may wait in all: those beyond [`CHAIN_QUEUE`] wait only to be recorded
/// raw, which takes a fraction of a millisecond, so a chain that falls behind costs the
/// recording nothing. Past this a live source's captures are dropped and counted (an
/// offline source waits instead).
const CAPTURE_QUEUE: usize = CHAIN_QUEUE + 32;

/// A source that was streaming and sent nothing for this long is said to be stalled.
const STALLED_AFTER: Duration = Duration::from_secs(1);

/// How often the status goes out when captures do not drive it (a device gone, a stall).
const STATUS_EVERY: Duration = Duration::from_secs(1);

/// Without a capture for this long, captures no longer drive the status (it goes out
/// [`STATUS_EVERY`] regardless).
const QUIET: Duration = Duration::from_millis(250);

/// Every how many registered captures the registration's coverage is measured for the report
/// (the counts cost as much as a third of the registration itself).
const COVERAGE_SAMPLE: u64 = 8;

/// How long the chain thread waits for a capture before it looks at clients' requests.
const REQUEST_POLL: Duration = Duration::from_millis(50);

/// What clients may ask of the run (the live server's services), and how recordings they
/// start are made.
pub struct Requests {
    pub inbox: ControlInbox,
    pub plan: RecordingPlan,
}

/// What the capture thread hands the chain thread.
enum Item {
    Capture {
        capture: Arc<Capture>,
        dropped_before: FramesDropped,
        /// The source's loss count so far, for the status channel.
        source_dropped: usize,
        /// When the source handed it over, for the latency.
        received: Instant,
    },
    Side(SideEvent),
}

/// Frame counts over the last second of log time, for the status channel, and when it
/// last went out.
struct StatusClock {
    window_start: Option<u64>,
    depth: u64,
    video: u64,
    last_video: Option<u64>,
    /// When the latest status went out, and its log time.
    sent: Instant,
    sent_nanos: Option<u64>,
    /// When the latest capture arrived.
    last_capture: Option<Instant>,
    /// Captures that reached the chain thread (processed or only recorded).
    captures: u64,
}

impl StatusClock {
    fn new() -> StatusClock {
        StatusClock {
            window_start: None,
            depth: 0,
            video: 0,
            last_video: None,
            sent: Instant::now(),
            sent_nanos: None,
            last_capture: None,
            captures: 0,
        }
    }
}

/// What the capture and chain threads share besides the queue: the captures waiting in it,
/// those a live source lost because [`CAPTURE_QUEUE`] were waiting, and the source's state.
#[derive(Default)]
struct Handover {
    waiting: AtomicUsize,
    lost: AtomicU64,
    source_state: SourceStateCell,
}

/// One Kinect's part of a session of several: its source, chain, recording, sinks and
/// requests.
pub struct Pipeline<'a> {
    pub source: &'a mut dyn FrameSource,
    pub chain: &'a mut Chain,
    pub recorder: Option<Recorder>,
    /// How `recorder` goes on in new files (`--record-segment-*`), when it does.
    pub segments: Option<Segments>,
    pub sinks: Vec<Box<dyn Sink>>,
    pub requests: Option<Requests>,
    pub options: RunOptions,
}

/// Runs every pipeline at once, each on threads of its own as [`run`] runs one, until each
/// ends or `stop` is raised; their outcomes in the order given.
pub fn run_all(
    pipelines: Vec<Pipeline<'_>>,
    stop: &StopSignal,
) -> Vec<Result<RunOutcome, RunError>> {
    std::thread::scope(|scope| {
        let running: Vec<_> = pipelines
            .into_iter()
            .map(|p| {
                std::thread::Builder::new()
                    .name("kinectd-pipeline".into())
                    .spawn_scoped(scope, move || {
                        run(
                            p.source,
                            p.chain,
                            (p.recorder, p.segments),
                            p.sinks,
                            p.requests,
                            &p.options,
                            stop,
                        )
                    })
                    .expect("a thread can be started")
            })
            .collect();
        running
            .into_iter()
            .map(|t| match t.join() {
                Ok(outcome) => outcome,
                Err(panic) => std::panic::resume_unwind(panic),
            })
            .collect()
    })
}

/// Runs captures from `source` through `chain` into `recording` (a recorder, and how it goes
/// on in new files when segmented) and `sinks` until the source ends, `options.frames`
/// captures are taken, or `stop` is raised; a recording that fails is said at once on
/// standard error and handled as `options.on_record_error` says.
pub fn run(
    source: &mut dyn FrameSource,
    chain: &mut Chain,
    recording: (Option<Recorder>, Option<Segments>),
    sinks: Vec<Box<dyn Sink>>,
    requests: Option<Requests>,
    options: &RunOptions,
    stop: &StopSignal,
) -> Result<RunOutcome, RunError> {
    let (items, queue) = mpsc::sync_channel(CAPTURE_QUEUE);
    let halt = AtomicBool::new(false);
    let handover = Handover::default();
    source.report_state_to(handover.source_state.clone());
    let live = source.is_live();
    let (device_calls, recording_calls) = match requests {
        Some(r) => (Some(r.inbox.device), Some((r.inbox.chain, r.plan))),
        None => (None, None),
    };
    let (captured, processed) = std::thread::scope(|scope| {
        let (halt, handover) = (&halt, &handover);
        let chain_thread = std::thread::Builder::new()
            .name("kinectd-chain".into())
            .spawn_scoped(scope, move || {
                let (recorder, segments) = recording;
                let mut chain_loop = ChainLoop::new(chain, recorder, sinks, options, halt);
                chain_loop.segmented = segments.is_some();
                chain_loop.segments = segments;
                chain_loop.recording_calls = recording_calls;
                chain_loop.live = live;
                chain_loop.handover = Some(handover);
                chain_loop.run(queue)
            })
            .expect("a thread can be started");
        let captured = capture_loop(source, items, device_calls, options, stop, halt, handover);
        handover.source_state.set(SourceState::Ended);
        let processed = match chain_thread.join() {
            Ok(p) => p,
            Err(panic) => std::panic::resume_unwind(panic),
        };
        (captured, processed)
    });
    let captured = captured?;
    let p = processed;
    let registered_n = p.registered_captures.max(1) as f64;
    let coloured_n = p.coloured_captures.max(1) as f64;
    let mut times = p.times;
    let mut skews = p.skews;
    times.sort_by(f64::total_cmp);
    skews.sort_by(f64::total_cmp);
    let dropped = source.dropped().to_vec();
    let mut pipeline_dropped = Vec::new();
    if p.chain_skipped > 0 {
        pipeline_dropped.push(format!(
            "{} capture(s) recorded but not processed or published: the chain thread was behind (live products skip captures, the recording does not)",
            p.chain_skipped
        ));
    }
    if captured.chain_dropped > 0 {
        pipeline_dropped.push(format!(
            "{} capture(s) not processed or recorded: {CAPTURE_QUEUE} captures were already waiting for the chain thread",
            captured.chain_dropped
        ));
    }
    if captured.side_dropped > 0 {
        pipeline_dropped.push(format!(
            "{} motor reading(s) or unpaired video frame(s) not passed on: the chain thread was behind",
            captured.side_dropped
        ));
    }
    pipeline_dropped.extend(p.sink_dropped);
    Ok(RunOutcome {
        source: source.name().to_string(),
        interrupted: stop.is_raised(),
        captures: p.captures,
        with_colour: p.with_colour,
        raw_only: p.raw_only,
        video_alone: captured.video_alone,
        valid_depth_pct: 100.0 * p.valid_depth / p.captures.max(1) as f64,
        registered_pct: (p.registered_captures > 0).then(|| 100.0 * p.registered / registered_n),
        coloured_pct: (p.coloured_captures > 0).then(|| 100.0 * p.coloured / coloured_n),
        registered_captures: p.registered_captures,
        coloured_captures: p.coloured_captures,
        chain_dropped: captured.chain_dropped,
        chain_skipped: p.chain_skipped,
        sink_lines: p.sink_lines,
        measurement_lines: p.measurement_lines,
        median_ms: times.get(times.len() / 2).copied(),
        kernel: p.kernel,
        skew: skews.get(skews.len() / 2).map(|s| (*s, p.host_clock_skews)),
        buffers_allocated: p.buffers_allocated,
        digest: p.digest,
        recording: p.recording,
        recordings_stopped: p.recordings_stopped,
        segments: p.segments,
        source_statistics: source.statistics(),
        dropped,
        pipeline_dropped,
        unprocessed: p.unprocessed,
        nothing: p.captures == 0
            && p.raw_only == 0
            && (source.streams_depth() || captured.video_alone == 0),
    })
}

/// What the capture thread counted.
struct Captured {
    video_alone: u64,
    chain_dropped: u64,
    side_dropped: u64,
}

/// Takes captures from the source and hands them on, never waiting for the chain when the
/// source is live.
fn capture_loop(
    source: &mut dyn FrameSource,
    items: SyncSender<Item>,
    device_calls: Option<Receiver<Call<DeviceRequest>>>,
    options: &RunOptions,
    stop: &StopSignal,
    halt: &AtomicBool,
    handover: &Handover,
) -> Result<Captured, RunError> {
    let live = source.is_live();
    let mut counts = Captured {
        video_alone: 0,
        chain_dropped: 0,
        side_dropped: 0,
    };
    let input_lines = options.step.then(InputLines::stdin);
    let mut frames_dropped_seen = FramesDropped::default();
    let mut taken = 0u64;
    // Hands an item on; false once the chain thread has stopped.
    let send = |item: Item, counts: &mut Captured| -> bool {
        let is_capture = matches!(item, Item::Capture { .. });
        // Counted before it is sent, so the chain thread never sees it before its count.
        if is_capture {
            handover.waiting.fetch_add(1, Ordering::Relaxed);
        }
        let sent = match live {
            false => items
                .send(item)
                .map_err(|e| TrySendError::Disconnected(e.0)),
            true => items.try_send(item),
        };
        if is_capture && sent.is_err() {
            handover.waiting.fetch_sub(1, Ordering::Relaxed);
        }
        match sent {
            Ok(()) => true,
            Err(TrySendError::Full(Item::Capture { .. })) => {
                counts.chain_dropped += 1;
                handover.lost.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Full(Item::Side(_))) => {
                counts.side_dropped += 1;
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        }
    };
    loop {
        if stop.is_raised()
            || halt.load(Ordering::Relaxed)
            || options.frames.is_some_and(|n| taken >= n)
        {
            break;
        }
        if let Some(calls) = &device_calls {
            while let Ok(call) = calls.try_recv() {
                let reply = source.control(&call.request);
                call.answer(reply);
            }
        }
        let mut next = source.next_capture()?;
        let received = Instant::now();
        let mut events = source.side_events();
        if let (Some(_), Some(lines)) = (&next, &input_lines) {
            eprint!("kinectd: Enter for capture {taken}: ");
            match lines.next(stop)? {
                LineWait::Line => {}
                LineWait::EndOfInput | LineWait::Stopped => {
                    eprintln!();
                    // The capture is not delivered, and nor is its ground truth.
                    events.retain(|e| !crate::source::is_ground_truth(e));
                    next = None;
                }
            }
        }
        for event in events {
            if let SideEvent::Video(_) = event {
                counts.video_alone += 1;
            }
            if !send(Item::Side(event), &mut counts) {
                return Ok(counts);
            }
        }
        let Some(capture) = next else { break };
        taken += 1;
        handover.source_state.set(SourceState::Streaming);
        let frames_dropped = source.frames_dropped();
        let item = Item::Capture {
            capture,
            dropped_before: frames_dropped.since(frames_dropped_seen),
            source_dropped: source.dropped().len(),
            received,
        };
        frames_dropped_seen = frames_dropped;
        if !send(item, &mut counts) {
            break;
        }
    }
    Ok(counts)
}

/// Measurement requests that may wait for one capture, from all clients together.
const PENDING_MEASURES: usize = 16;

/// What the chain thread computed and counted.
struct Processed {
    captures: u64,
    with_colour: u64,
    raw_only: u64,
    valid_depth: f64,
    registered: f64,
    coloured: f64,
    /// Captures whose registered image, and whose cloud, was measured (every
    /// COVERAGE_SAMPLE-th of those that have one).
    registered_captures: u64,
    coloured_captures: u64,
    registration_runs: u64,
    times: Vec<f64>,
    skews: Vec<f64>,
    host_clock_skews: bool,
    kernel: &'static str,
    buffers_allocated: usize,
    digest: Option<(u64, u64)>,
    recording: Option<Result<RecordingReport, RecordError>>,
    recordings_stopped: Vec<Result<RecordingReport, RecordError>>,
    segments: Option<SegmentsReport>,
    unprocessed: Vec<String>,
    /// Captures recorded raw but not processed: the chain was behind a live source.
    chain_skipped: u64,
    sink_lines: Vec<String>,
    sink_dropped: Vec<String>,
    measurement_lines: Vec<String>,
}

/// The chain thread: processes each capture for what is wanted and fans it out.
struct ChainLoop<'a> {
    chain: &'a mut Chain,
    recorder: Option<Recorder>,
    sinks: Vec<Box<dyn Sink>>,
    options: &'a RunOptions,
    halt: &'a AtomicBool,
    record_failed: bool,
    status: StatusClock,
    first_time: Option<u64>,
    digest: OutputDigest,
    out: Processed,
    status_line: Option<status_line::StatusLine>,
    /// The source's loss count at the latest capture.
    source_dropped: usize,
    /// Clients' requests to start and stop recording, and how to start one.
    recording_calls: Option<(Receiver<Call>, RecordingPlan)>,
    /// The latest capture's latency (ms), for the status channel.
    latency_ms: f64,
    /// Measurements asked for, answered on the next capture.
    pending_measures: Vec<Call>,
    measurements: measure_worker::MeasureWorker,
    /// Whether the recording now running is one a client started.
    client_recording: bool,
    /// Whether the source is live: then captures the chain is too far behind for are only
    /// recorded.
    live: bool,
    /// Shared with the capture thread (none in a chain loop run on its own).
    handover: Option<&'a Handover>,
    /// How the run's recording goes on in new files, and whether the recording now running
    /// is theirs (not once a client stopped it or started its own).
    segments: Option<Segments>,
    segmented: bool,
    /// No new segment is tried before this, after one could not start.
    segment_retry: Option<Instant>,
}

impl<'a> ChainLoop<'a> {
    fn new(
        chain: &'a mut Chain,
        recorder: Option<Recorder>,
        sinks: Vec<Box<dyn Sink>>,
        options: &'a RunOptions,
        halt: &'a AtomicBool,
    ) -> ChainLoop<'a> {
        let kernel = chain.kernel().name();
        let measurements =
            measure_worker::MeasureWorker::start(chain.calibration(), options.measure.clone())
                .expect("a thread can be started");
        ChainLoop {
            chain,
            recorder,
            sinks,
            options,
            halt,
            record_failed: false,
            status: StatusClock::new(),
            first_time: None,
            digest: OutputDigest::default(),
            status_line: (options.status_line && !options.step)
                .then(|| status_line::StatusLine::labelled(options.label.clone())),
            source_dropped: 0,
            recording_calls: None,
            latency_ms: 0.0,
            pending_measures: Vec::new(),
            measurements,
            client_recording: false,
            live: false,
            handover: None,
            segments: None,
            segmented: false,
            segment_retry: None,
            out: Processed {
                captures: 0,
                with_colour: 0,
                raw_only: 0,
                valid_depth: 0.0,
                registered: 0.0,
                coloured: 0.0,
                registered_captures: 0,
                coloured_captures: 0,
                registration_runs: 0,
                times: Vec::new(),
                skews: Vec::new(),
                host_clock_skews: false,
                kernel,
                buffers_allocated: 0,
                digest: None,
                recording: None,
                recordings_stopped: Vec::new(),
                segments: None,
                unprocessed: Vec::new(),
                chain_skipped: 0,
                sink_lines: Vec::new(),
                sink_dropped: Vec::new(),
                measurement_lines: Vec::new(),
            },
        }
    }

    fn run(mut self, queue: Receiver<Item>) -> Processed {
        loop {
            self.serve_chain_calls();
            self.publish_measurements();
            self.status_when_idle();
            if self.live {
                self.show_status(None);
            }
            let item = match queue.recv_timeout(REQUEST_POLL) {
                Ok(item) => item,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            match item {
                Item::Side(event) => {
                    if let Some(rec) = self.recorder.as_mut() {
                        rec.record_side_event(&event);
                    }
                    for sink in &mut self.sinks {
                        sink.side_event(&event);
                    }
                }
                Item::Capture {
                    capture,
                    dropped_before,
                    source_dropped,
                    received,
                } => {
                    let behind = self.handover.map_or(0, |h| {
                        h.waiting.fetch_sub(1, Ordering::Relaxed).saturating_sub(1)
                    });
                    let go_on = match self.live && behind >= CHAIN_QUEUE {
                        true => self.record_only(&capture, dropped_before, source_dropped),
                        false => self.capture(&capture, dropped_before, source_dropped, received),
                    };
                    if !go_on {
                        self.halt.store(true, Ordering::Relaxed);
                        break;
                    }
                }
            }
        }
        if let Some(line) = self.status_line.as_mut() {
            line.end();
        }
        self.out.buffers_allocated = self.chain.allocations();
        self.out.digest = self
            .options
            .digest
            .then(|| (self.digest.value(), self.out.captures));
        // The last measurements go out before the recording and the sinks end.
        let (remaining, lines) = self.measurements.finish();
        for p in &remaining {
            self.send_measurement(p);
        }
        self.out.measurement_lines = lines;
        self.out.recording = self.recorder.take().map(Recorder::finish);
        // The last segment is listed (and counts towards --record-keep) once it is finished.
        let last = match (&self.out.recording, self.segmented) {
            (Some(Ok(r)), true) => Some(r.path.clone()),
            (Some(Err(RecordError::Failed { path, .. })), true) => Some(path.clone()),
            _ => None,
        };
        self.out.segments = self
            .segments
            .take()
            .map(|segments| segments.finish(last.as_deref()));
        for sink in self.sinks.drain(..) {
            self.out.sink_dropped.extend(sink.dropped());
            self.out.sink_lines.extend(sink.finish());
        }
        self.out
    }

    /// Starts and stops recordings as clients asked, between two captures; measurements
    /// wait for the next capture.
    fn serve_chain_calls(&mut self) {
        let Some((calls, _)) = &self.recording_calls else {
            return;
        };
        let waiting: Vec<Call> = calls.try_iter().collect();
        for call in waiting {
            let reply = match &call.request {
                Request::StartRecording { name, products } => {
                    self.start_recording(name.as_deref(), *products)
                }
                Request::StopRecording => self.stop_recording(),
                Request::Measure { .. } if self.pending_measures.len() < PENDING_MEASURES => {
                    self.pending_measures.push(call);
                    continue;
                }
                Request::Measure { .. } => Err(format!(
                    "{PENDING_MEASURES} measurements already wait for the next capture; ask again after it"
                )),
                Request::Device(_) => {
                    Err("the chain thread serves recordings and measurements only".into())
                }
            };
            call.answer(reply);
        }
    }

    /// Hands the capture to the measurement thread when the run's tasks are due or
    /// measurements were asked for since the last capture (it answers those); never waits.
    fn measure(&mut self, capture: &Arc<Capture>) {
        let requests = std::mem::take(&mut self.pending_measures);
        self.measurements.submit(capture, requests);
        self.publish_measurements();
    }

    /// Records and publishes the measurements the measurement thread has finished.
    fn publish_measurements(&mut self) {
        let done: Vec<_> = self.measurements.results().collect();
        for p in &done {
            self.send_measurement(p);
        }
    }

    fn send_measurement(&mut self, p: &measurements::Published) {
        for (stream, data) in p.messages() {
            if let Some(rec) = self.recorder.as_mut() {
                rec.record_message(stream, p.nanos, &data);
            }
            for sink in &mut self.sinks {
                sink.message(stream, p.nanos, &data);
            }
        }
    }

    fn start_recording(
        &mut self,
        name: Option<&str>,
        products: Option<crate::record::writer::ProductChoice>,
    ) -> crate::control::Reply {
        if let Some(rec) = &self.recorder {
            if !self.record_failed {
                return Err(format!(
                    "already recording to {} (stop that first)",
                    rec.path().display()
                ));
            }
        }
        // A recording that failed (and was left behind by --on-record-error continue) is
        // closed before another starts.
        if let Some(failed) = self.recorder.take() {
            self.out.recordings_stopped.push(failed.finish());
        }
        let (_, plan) = self.recording_calls.as_ref().expect("served with a plan");
        let recorder = plan.start(name, products)?;
        let path = recorder.path().display().to_string();
        tracing::info!("recording to {path}, as a client asked");
        eprintln!("kinectd: recording to {path} (a client asked)");
        self.recorder = Some(recorder);
        self.record_failed = false;
        self.client_recording = true;
        self.segmented = false;
        Ok(serde_json::json!({ "path": path }))
    }

    fn stop_recording(&mut self) -> crate::control::Reply {
        let Some(recorder) = self.recorder.take() else {
            return Err("not recording".into());
        };
        let finished = recorder.finish();
        let reply = match &finished {
            Ok(report) => {
                eprintln!(
                    "kinectd: recording {} stopped (a client asked): {} captures, {} bytes",
                    report.path.display(),
                    report.captures_written,
                    report.file_bytes
                );
                Ok(serde_json::json!({
                    "path": report.path.display().to_string(),
                    "captures": report.captures_written,
                    "captures_dropped": report.captures_dropped,
                    "file_bytes": report.file_bytes,
                }))
            }
            Err(e) => Err(e.to_string()),
        };
        self.out.recordings_stopped.push(finished);
        self.record_failed = false;
        self.client_recording = false;
        self.segmented = false;
        reply
    }

    /// What the recorder, the sinks, the digest and waiting measurements want computed.
    fn demand(&self) -> Demand {
        let measuring = self
            .measurements
            .wants_next(!self.pending_measures.is_empty());
        // The digest covers every product; measurements work on the organized cloud.
        let mut demand = match (self.options.digest, measuring) {
            (true, _) => Demand::EVERYTHING,
            (false, true) => Demand::ORGANIZED_CLOUD,
            (false, false) => Demand::NOTHING,
        };
        if let Some(rec) = &self.recorder {
            demand = demand.union(rec.demand());
        }
        self.sinks
            .iter()
            .fold(demand, |d, sink| d.union(sink.demand()))
    }

    /// Processes, records and publishes one capture; false when the run must stop (the
    /// recording failed and the policy says stop).
    fn capture(
        &mut self,
        capture: &Arc<Capture>,
        dropped_before: FramesDropped,
        source_dropped: usize,
        received: Instant,
    ) -> bool {
        let demand = self.demand();
        let _span =
            tracing::debug_span!("capture", sequence = capture.depth.info.sequence).entered();
        let out = &mut self.out;
        out.skews.extend(capture.skew_ms());
        out.host_clock_skews |= capture.video.is_some() && !capture.has_device_clock();
        let start = Instant::now();
        // A frame the chain cannot process (an unexpected mode) is counted and recorded
        // raw; the run goes on.
        let ten_bit = capture.depth.mode.format.bits() == 10;
        let attached = {
            let _chain = tracing::debug_span!("chain").entered();
            self.chain.attach_for(capture, demand)
        };
        let processed = match attached {
            Ok(()) => true,
            // Said once at the start; such captures are recorded raw.
            Err(_) if ten_bit => {
                out.raw_only += 1;
                false
            }
            Err(e) => {
                out.unprocessed.push(format!(
                    "capture {} (depth frame {}): {e}; recorded raw, not processed",
                    out.captures + out.unprocessed.len() as u64,
                    capture.depth.info.sequence
                ));
                false
            }
        };
        if processed {
            out.times.push(start.elapsed().as_secs_f64() * 1e3);
            if self.options.digest {
                self.digest.add_capture(capture);
            }
        }
        if let Some(rec) = self.recorder.as_mut() {
            rec.record(capture, dropped_before);
        }
        self.roll_segment(capture);
        if processed {
            for sink in &mut self.sinks {
                sink.capture(capture);
            }
            self.measure(capture);
        }
        let latency_ms = received.elapsed().as_secs_f64() * 1e3;
        self.latency_ms = latency_ms;
        self.status(capture, source_dropped);
        let go_on = self.check_recording();
        if processed {
            self.count(capture);
        }
        self.source_dropped = source_dropped;
        let chain_ms = processed.then(|| self.out.times.last().copied()).flatten();
        let video = capture.video.as_ref().map(|v| v.info.sequence);
        self.show_status(Some((video, chain_ms, latency_ms)));
        go_on
    }

    /// Records a capture of a live source that the chain is too far behind to process: the
    /// live products skip it (counted), the recording keeps it. False as for [`Self::capture`].
    fn record_only(
        &mut self,
        capture: &Arc<Capture>,
        dropped_before: FramesDropped,
        source_dropped: usize,
    ) -> bool {
        if let Some(rec) = self.recorder.as_mut() {
            rec.record(capture, dropped_before);
        }
        self.roll_segment(capture);
        self.out.chain_skipped += 1;
        self.status(capture, source_dropped);
        let go_on = self.check_recording();
        self.source_dropped = source_dropped;
        let video = capture.video.as_ref().map(|v| v.info.sequence);
        self.show_status(Some((video, None, self.latency_ms)));
        go_on
    }

    /// Ends the recording's segment once it is due (`--record-segment-*`) and goes on in the
    /// next, the finished one closed in the background; when the next cannot start, the
    /// current goes on and it is tried again ten seconds later.
    fn roll_segment(&mut self, capture: &Capture) {
        let Some(segments) = self.segments.as_mut() else {
            return;
        };
        let Some(current) = self.recorder.as_ref() else {
            return;
        };
        let nanos = crate::channels::codec::unix_nanos(capture.depth.info.host_wall);
        if !self.segmented
            || self.record_failed
            || self.segment_retry.is_some_and(|t| Instant::now() < t)
            || !segments.due(current, nanos)
        {
            return;
        }
        let current = self.recorder.take().expect("looked at above");
        let (recorder, next) = segments.roll(current);
        self.recorder = Some(recorder);
        match next {
            Ok(path) => tracing::info!("recording to {} (the next segment)", path.display()),
            Err(e) => {
                eprintln!(
                    "kinectd: warning: the next segment cannot start ({}); the current one goes on",
                    crate::errors::full_message(&e)
                );
                self.segment_retry = Some(Instant::now() + Duration::from_secs(10));
            }
        }
    }

    /// Says at once when the recording has failed, and whether the run goes on (as
    /// `--on-record-error` says; a client's recording never ends the run).
    fn check_recording(&mut self) -> bool {
        if self.record_failed {
            return true;
        }
        let Some(failure) = self.recorder.as_ref().and_then(|r| r.failure()) else {
            return true;
        };
        eprintln!("kinectd: error: recording failed: {failure}");
        let policy = match self.client_recording {
            true => OnRecordError::Continue,
            false => self.options.on_record_error,
        };
        match policy {
            OnRecordError::Stop => {
                eprintln!("kinectd: stopping the run (--on-record-error continue keeps it going without recording)");
                false
            }
            OnRecordError::Continue => {
                eprintln!(
                    "kinectd: going on without recording (--on-record-error continue, the default while serving; a client may start another recording once there is space)"
                );
                self.record_failed = true;
                true
            }
        }
    }

    /// Counts a capture (its video frame, chain time and latency) on the status line, or
    /// none (nothing arrived), and shows the line when it is due.
    fn show_status(&mut self, capture: Option<(Option<u64>, Option<f64>, f64)>) {
        let device = self.device_state();
        let Some(line) = self.status_line.as_mut() else {
            return;
        };
        if let Some((video, chain_ms, latency_ms)) = capture {
            line.capture(video, chain_ms, latency_ms);
        }
        if !line.due() {
            return;
        }
        let mut subscribers = None;
        let mut dropped = self.source_dropped as u64;
        for sink in &self.sinks {
            for (key, value) in sink.status_fields() {
                match key {
                    "subscribers" => subscribers = value.as_u64(),
                    "live_small_dropped" => dropped += value.as_u64().unwrap_or(0),
                    _ => {}
                }
            }
        }
        if let Some(rec) = &self.recorder {
            dropped += rec.captures_dropped();
        }
        dropped += self.out.chain_skipped;
        dropped += self.handover.map_or(0, |h| h.lost.load(Ordering::Relaxed));
        line.show(&status_line::StatusCounts {
            captures: self.out.captures,
            subscribers,
            dropped,
            recorded_bytes: self.recorder.as_ref().map(Recorder::file_bytes),
            device: (device != "streaming").then_some(device),
        });
    }

    fn count(&mut self, capture: &Capture) {
        let (out, p) = (&mut self.out, &capture.products);
        let metric = p.metric_depth.get().expect("attached by the chain");
        out.valid_depth += metric.valid_count() as f64 / metric.metres.len() as f64;
        let (registered, cloud, points, decimated) = (
            p.registered_depth.get(),
            p.cloud.get(),
            p.points.get(),
            p.decimated_points.get(),
        );
        if registered.is_some() || cloud.is_some() || points.is_some() || decimated.is_some() {
            if out.registration_runs % COVERAGE_SAMPLE == 0 {
                if let Some(reg) = registered {
                    out.registered += reg.valid_count() as f64 / reg.metres.len() as f64;
                    out.registered_captures += 1;
                }
                let coloured = match (cloud, points) {
                    (Some(cloud), _) => Some((
                        cloud.points.iter().filter(|q| q.rgba[3] == 255).count(),
                        cloud.valid_count(),
                    )),
                    (None, Some(points)) => Some((points.coloured_count(), points.len())),
                    (None, None) => decimated.map(|d| (d.points.coloured_count(), d.points.len())),
                };
                if let Some((coloured, valid)) = coloured {
                    out.coloured += coloured as f64 / valid.max(1) as f64;
                    out.coloured_captures += 1;
                }
            }
            out.registration_runs += 1;
        }
        if capture
            .video
            .as_ref()
            .is_some_and(|v| v.mode.format.is_colour())
        {
            out.with_colour += 1;
        }
        out.captures += 1;
    }

    /// Counts the capture towards the frame rates and, once a second of log time (or of
    /// the host's, whichever comes first), sends the status report to the recorder and the
    /// sinks.
    fn status(&mut self, capture: &Capture, source_dropped: usize) {
        if self.recorder.is_none() && self.sinks.is_empty() {
            return;
        }
        let nanos = crate::channels::codec::unix_nanos(capture.depth.info.host_wall);
        self.first_time.get_or_insert(nanos);
        let status = &mut self.status;
        status.last_capture = Some(Instant::now());
        status.captures += 1;
        status.depth += 1;
        if let Some(v) = &capture.video {
            if status.last_video != Some(v.info.sequence) {
                status.video += 1;
                status.last_video = Some(v.info.sequence);
            }
        }
        let window_start = *status.window_start.get_or_insert(nanos);
        let span = nanos.saturating_sub(window_start);
        // Once a second of log time; for a live source at least once a second of the
        // host's too (an offline source's statuses depend on its frames alone).
        let host_due = self.live && status.sent.elapsed() >= STATUS_EVERY;
        if span < 1_000_000_000 && !host_due {
            return;
        }
        let seconds = span as f64 * 1e-9;
        let rates = match span {
            0 => (0.0, 0.0),
            _ => (
                (status.depth - 1) as f64 / seconds,
                status.video.saturating_sub(1) as f64 / seconds,
            ),
        };
        // The capture that closes this window opens the next.
        status.window_start = Some(nanos);
        status.depth = 1;
        status.video = u64::from(capture.video.is_some());
        self.send_status(nanos, rates, source_dropped);
    }

    /// Sends the status of a live source when no capture has for a second (the device gone
    /// or stalled, not started yet), so that it goes out every second whatever it does.
    fn status_when_idle(&mut self) {
        if !self.live || (self.recorder.is_none() && self.sinks.is_empty()) {
            return;
        }
        let status = &mut self.status;
        let quiet = status.last_capture.is_none_or(|t| t.elapsed() >= QUIET);
        if status.sent.elapsed() < STATUS_EVERY || !quiet {
            return;
        }
        // Log time goes on from the latest status by the time that has passed since.
        let nanos = match status.sent_nanos {
            Some(n) => n + status.sent.elapsed().as_nanos() as u64,
            None => crate::channels::codec::unix_nanos(std::time::SystemTime::now()),
        };
        // Nothing arrived for a second: the next capture opens a new window.
        status.window_start = None;
        status.depth = 0;
        status.video = 0;
        self.send_status(nanos, (0.0, 0.0), self.source_dropped);
    }

    /// What the source is doing: a source that streamed and sent nothing for a second is
    /// stalled.
    fn device_state(&self) -> &'static str {
        let state = self
            .handover
            .map_or(SourceState::Streaming, |h| h.source_state.get());
        let silent = self
            .status
            .last_capture
            .is_some_and(|t| t.elapsed() >= STALLED_AFTER);
        match state {
            SourceState::Streaming if silent => "stalled",
            other => other.name(),
        }
    }

    /// The recording's state for the status: recording, failed (with the reason) or off;
    /// and the free space on the disk recordings go to.
    fn recording_status(&self) -> (serde_json::Value, Option<u64>) {
        let folder_free = |folder: &std::path::Path| crate::output::free_bytes(folder);
        let plan_free = || {
            self.recording_calls
                .as_ref()
                .and_then(|(_, plan)| folder_free(&plan.folder))
        };
        let Some(rec) = &self.recorder else {
            return (serde_json::json!({ "state": "off" }), plan_free());
        };
        let mut value = serde_json::json!({
            "state": "recording",
            "path": rec.path().display().to_string(),
            "file_bytes": rec.file_bytes(),
        });
        if let Some(reason) = rec.failure() {
            value["state"] = "failed".into();
            value["reason"] = reason.into();
        }
        (value, folder_free(rec.folder()))
    }

    /// Sends the status report, with these frame rates, to the recorder and the sinks.
    fn send_status(&mut self, nanos: u64, rates: (f64, f64), source_dropped: usize) {
        let first = self.first_time.unwrap_or(nanos);
        // Thousandths are all these figures mean; more digits are float noise to a reader.
        let thousandths = |x: f64| (x * 1e3).round() / 1e3;
        let (recording, free_disk) = self.recording_status();
        let recorder = self.recorder.as_ref();
        let mut report = serde_json::json!({
            "elapsed_s": thousandths(nanos.saturating_sub(first) as f64 * 1e-9),
            "captures": self.status.captures,
            "depth_fps": thousandths(rates.0),
            "video_fps": thousandths(rates.1),
            "chain_ms": thousandths(self.out.times.last().copied().unwrap_or(0.0)),
            "latency_ms": thousandths(self.latency_ms),
            "device": self.device_state(),
            "dropped_by_source": source_dropped,
            "dropped_by_chain": self.out.chain_skipped,
            "dropped_by_pipeline": self.handover.map_or(0, |h| h.lost.load(Ordering::Relaxed)),
            "dropped_by_recorder": recorder.map_or(0, |r| r.captures_dropped()),
            "not_recorded_below_reserve": recorder.map_or(0, |r| r.captures_below_reserve()),
            "recording": recording,
            "free_disk_bytes": free_disk,
        });
        for sink in &self.sinks {
            for (key, value) in sink.status_fields() {
                report[key] = value;
            }
        }
        self.status.sent = Instant::now();
        self.status.sent_nanos = Some(nanos);
        if let Some(rec) = self.recorder.as_mut() {
            rec.record_status(nanos, &report);
        }
        for sink in &mut self.sinks {
            sink.status(nanos, &report);
        }
    }
}
