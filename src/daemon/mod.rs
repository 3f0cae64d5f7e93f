//! The capture pipeline behind `kinectd run`: captures from a source through the chain into
//! the recorder, the status channel once a second, the statistics of the run, and what the
//! run says at its end ([`report`]). The daemon's other sinks (the live server, then
//! measurements) join here.

pub mod report;

use std::time::Instant;

use thiserror::Error;

use crate::digest::OutputDigest;
use crate::process::chain::Chain;
use crate::record::writer::{RecordError, Recorder, RecordingReport};
use crate::source::{FrameSource, FramesDropped, SideEvent, SourceError};
use crate::stop::{InputLines, LineWait, StopSignal};

#[derive(Debug, Error)]
pub enum RunError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error("standard input: {0}")]
    Input(#[from] std::io::Error),
}

/// What to do when the recording cannot be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OnRecordError {
    /// End the run; the file keeps what reached the disk.
    Stop,
    /// Keep processing without recording.
    Continue,
}

/// How a run goes.
#[derive(Clone, Copy, Debug)]
pub struct RunOptions {
    /// Stop after this many captures.
    pub frames: Option<u64>,
    /// Wait for a line on standard input before each capture.
    pub step: bool,
    /// Fold every processed product into a digest.
    pub digest: bool,
    pub on_record_error: OnRecordError,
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
    pub registered_pct: f64,
    pub coloured_pct: f64,
    /// Median chain time, milliseconds.
    pub median_ms: Option<f64>,
    pub kernel: &'static str,
    /// Median depth→colour skew (ms), and whether it is from host times.
    pub skew: Option<(f64, bool)>,
    pub buffers_allocated: usize,
    pub digest: Option<(u64, u64)>,
    /// The recording, when there was one: its report, or why it could not be finished.
    pub recording: Option<Result<RecordingReport, RecordError>>,
    pub source_statistics: Vec<String>,
    pub dropped: Vec<String>,
    pub unprocessed: Vec<String>,
    /// The source gave nothing at all (no capture, nothing kept raw, no video).
    pub nothing: bool,
}

/// Frame counts over the last second of log time, for the status channel.
#[derive(Default)]
struct StatusClock {
    window_start: Option<u64>,
    depth: u64,
    video: u64,
    last_video: Option<u64>,
}

/// Runs captures from `source` through `chain` into `recorder` until the source ends,
/// `options.frames` captures are done, or `stop` is raised; a recording that fails is said
/// at once on standard error and handled as `options.on_record_error` says.
pub fn run(
    source: &mut dyn FrameSource,
    chain: &mut Chain,
    mut recorder: Option<Recorder>,
    options: &RunOptions,
    stop: &StopSignal,
) -> Result<RunOutcome, RunError> {
    let mut captures = 0u64;
    let mut with_colour = 0u64;
    let (mut valid_depth, mut registered, mut coloured) = (0f64, 0f64, 0f64);
    let mut times = Vec::new();
    let mut skews = Vec::new();
    let mut digest = OutputDigest::default();
    let mut frames_dropped_seen = FramesDropped::default();
    let mut status = StatusClock::default();
    let mut first_time = None::<u64>;
    let input_lines = options.step.then(InputLines::stdin);
    let mut record_failed = false;
    let mut unprocessed = Vec::new();
    let mut host_clock_skews = false;
    let mut video_alone = 0u64;
    let mut raw_only = 0u64;
    loop {
        if stop.is_raised()
            || options
                .frames
                .is_some_and(|n| captures + unprocessed.len() as u64 >= n)
        {
            break;
        }
        let next = source.next_capture()?;
        for event in source.side_events() {
            if let SideEvent::Video(_) = event {
                video_alone += 1;
            }
            if let Some(rec) = recorder.as_mut() {
                rec.record_side_event(&event);
            }
        }
        let Some(capture) = next else { break };
        if let Some(lines) = &input_lines {
            eprint!("kinectd: Enter for capture {captures}: ");
            match lines.next(stop)? {
                LineWait::Line => {}
                LineWait::EndOfInput | LineWait::Stopped => {
                    eprintln!();
                    break;
                }
            }
        }
        skews.extend(capture.skew_ms());
        host_clock_skews |= capture.video.is_some() && !capture.has_device_clock();
        let start = Instant::now();
        // A frame the chain cannot process (an unexpected mode) is counted and recorded
        // raw; the run goes on.
        let ten_bit = capture.depth.mode.format.bits() == 10;
        let processed = match chain.attach(&capture) {
            Ok(()) => true,
            // Said once at the start; such captures are recorded raw.
            Err(_) if ten_bit => {
                raw_only += 1;
                false
            }
            Err(e) => {
                unprocessed.push(format!(
                    "capture {} (depth frame {}): {e}; recorded raw, not processed",
                    captures + unprocessed.len() as u64,
                    capture.depth.info.sequence
                ));
                false
            }
        };
        if processed {
            times.push(start.elapsed().as_secs_f64() * 1e3);
            if options.digest {
                digest.add_capture(&capture);
            }
        }
        let nanos = crate::record::codec::unix_nanos(capture.depth.info.host_wall);
        let first = *first_time.get_or_insert(nanos);
        let dropped_now = source.dropped().len();
        let frames_dropped = source.frames_dropped();
        if let Some(rec) = recorder.as_mut() {
            rec.record(&capture, frames_dropped.since(frames_dropped_seen));
            status.depth += 1;
            if let Some(v) = &capture.video {
                if status.last_video != Some(v.info.sequence) {
                    status.video += 1;
                    status.last_video = Some(v.info.sequence);
                }
            }
            let window_start = *status.window_start.get_or_insert(nanos);
            let span = nanos.saturating_sub(window_start);
            if span >= 1_000_000_000 {
                let seconds = span as f64 * 1e-9;
                let report = serde_json::json!({
                    "elapsed_s": nanos.saturating_sub(first) as f64 * 1e-9,
                    "captures": captures + 1,
                    "depth_fps": (status.depth - 1) as f64 / seconds,
                    "video_fps": status.video.saturating_sub(1) as f64 / seconds,
                    "dropped_by_source": dropped_now,
                    "dropped_by_recorder": rec.captures_dropped(),
                });
                rec.record_status(nanos, &report);
                status.window_start = Some(nanos);
                status.depth = 1;
                status.video = u64::from(capture.video.is_some());
            }
        }
        frames_dropped_seen = frames_dropped;
        if !record_failed {
            if let Some(failure) = recorder.as_ref().and_then(|r| r.failure()) {
                eprintln!("kinectd: error: recording failed: {failure}");
                match options.on_record_error {
                    OnRecordError::Stop => {
                        eprintln!("kinectd: stopping the run (--on-record-error continue keeps it going without recording)");
                        break;
                    }
                    OnRecordError::Continue => {
                        eprintln!(
                            "kinectd: going on without recording (--on-record-error continue)"
                        );
                        record_failed = true;
                    }
                }
            }
        }
        if !processed {
            continue;
        }
        let p = &capture.products;
        let metric = p.metric_depth.get().expect("attached by the chain");
        valid_depth += metric.valid_count() as f64 / metric.metres.len() as f64;
        let reg = p.registered_depth.get().expect("attached by the chain");
        registered += reg.valid_count() as f64 / reg.metres.len() as f64;
        let cloud = p.cloud.get().expect("attached by the chain");
        let valid = cloud.valid_count().max(1) as f64;
        coloured += cloud.points.iter().filter(|q| q.rgba[3] == 255).count() as f64 / valid;
        if capture
            .video
            .as_ref()
            .is_some_and(|v| v.mode.format.is_colour())
        {
            with_colour += 1;
        }
        captures += 1;
    }
    let n = captures.max(1) as f64;
    times.sort_by(f64::total_cmp);
    skews.sort_by(f64::total_cmp);
    let recording = recorder.map(Recorder::finish);
    Ok(RunOutcome {
        source: source.name().to_string(),
        interrupted: stop.is_raised(),
        captures,
        with_colour,
        raw_only,
        video_alone,
        valid_depth_pct: 100.0 * valid_depth / n,
        registered_pct: 100.0 * registered / n,
        coloured_pct: 100.0 * coloured / n,
        median_ms: times.get(times.len() / 2).copied(),
        kernel: chain.kernel().name(),
        skew: skews.get(skews.len() / 2).map(|s| (*s, host_clock_skews)),
        buffers_allocated: chain.allocations(),
        digest: options.digest.then(|| (digest.value(), captures)),
        recording,
        source_statistics: source.statistics(),
        dropped: source.dropped().to_vec(),
        unprocessed,
        nothing: captures == 0 && raw_only == 0 && (source.streams_depth() || video_alone == 0),
    })
}
