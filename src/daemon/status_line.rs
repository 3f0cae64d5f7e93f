//! What a running daemon shows while it runs: on a terminal one status line rewritten in
//! place every second; otherwise (a log, journald) a plain line every ten seconds. It shows
//! captures, frame rates, the chain's time, the latency from the source handing a capture
//! over to the recorder and sinks having it, subscribers, drops and the recording's size.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

/// The counters a status line shows, besides the rates it measures itself.
pub struct StatusCounts {
    pub captures: u64,
    /// Live-stream clients, when serving.
    pub subscribers: Option<u64>,
    /// Everything lost so far (source, chain queue, recorder, live publisher).
    pub dropped: u64,
    /// The recording's size on the disk so far, when recording.
    pub recorded_bytes: Option<u64>,
    /// What the device is doing, when it is not streaming (unplugged, stalled, …).
    pub device: Option<&'static str>,
}

pub struct StatusLine {
    terminal: bool,
    /// A Kinect's id, in a session of several (whose lines are then plain ones).
    label: Option<String>,
    interval: Duration,
    last: Instant,
    depth: u64,
    video: u64,
    last_video: Option<u64>,
    chain_ms: f64,
    chained: u64,
    /// Sum and maximum of the captures' latency over the interval.
    latency_ms: f64,
    latency_max_ms: f64,
    shown: bool,
}

impl StatusLine {
    pub fn new() -> StatusLine {
        StatusLine::labelled(None)
    }

    /// A status line of one Kinect among several: plain lines, each starting with its id,
    /// since several lines cannot share one place on the terminal.
    pub fn labelled(label: Option<String>) -> StatusLine {
        let tty = std::io::stderr().is_terminal();
        let terminal = tty && label.is_none();
        StatusLine {
            terminal,
            label,
            interval: if tty {
                Duration::from_secs(1)
            } else {
                Duration::from_secs(10)
            },
            last: Instant::now(),
            depth: 0,
            video: 0,
            last_video: None,
            chain_ms: 0.0,
            chained: 0,
            latency_ms: 0.0,
            latency_max_ms: 0.0,
            shown: false,
        }
    }

    /// Counts a capture: its video frame's sequence, the chain's time if it ran, and its
    /// latency (from the source handing it over to the recorder and sinks having it).
    pub fn capture(&mut self, video: Option<u64>, chain_ms: Option<f64>, latency_ms: f64) {
        self.latency_ms += latency_ms;
        self.latency_max_ms = self.latency_max_ms.max(latency_ms);
        self.depth += 1;
        if video.is_some() && video != self.last_video {
            self.video += 1;
            self.last_video = video;
        }
        if let Some(ms) = chain_ms {
            self.chain_ms += ms;
            self.chained += 1;
        }
    }

    pub fn due(&self) -> bool {
        self.last.elapsed() >= self.interval
    }

    /// Shows the line and starts the next interval.
    pub fn show(&mut self, counts: &StatusCounts) {
        let seconds = self.last.elapsed().as_secs_f64().max(1e-9);
        let mut line = format!(
            "kinectd{}: {} captures, depth {:.1} fps, video {:.1} fps",
            self.label
                .as_ref()
                .map_or(String::new(), |l| format!(" [{l}]")),
            counts.captures,
            self.depth as f64 / seconds,
            self.video as f64 / seconds
        );
        if self.chained > 0 {
            line.push_str(&format!(
                ", chain {:.2} ms",
                self.chain_ms / self.chained as f64
            ));
        }
        if self.depth > 0 {
            line.push_str(&format!(
                ", latency {:.1} ms (max {:.1})",
                self.latency_ms / self.depth as f64,
                self.latency_max_ms
            ));
        }
        if let Some(n) = counts.subscribers {
            line.push_str(&format!(", {n} subscriber(s)"));
        }
        line.push_str(&format!(", {} dropped", counts.dropped));
        if let Some(device) = counts.device {
            line.push_str(&format!(", device {device}"));
        }
        if let Some(bytes) = counts.recorded_bytes {
            line.push_str(&format!(", recorded {:.1} MB", bytes as f64 / 1e6));
        }
        let mut err = std::io::stderr().lock();
        let _ = if self.terminal {
            // \x1b[K clears what a longer earlier line left.
            write!(err, "\r{line}\x1b[K")
        } else {
            writeln!(err, "{line}")
        };
        let _ = err.flush();
        self.shown = true;
        self.last = Instant::now();
        self.depth = 0;
        self.video = 0;
        self.chain_ms = 0.0;
        self.chained = 0;
        self.latency_ms = 0.0;
        self.latency_max_ms = 0.0;
    }

    /// Ends the line on a terminal, so the report starts on a line of its own.
    pub fn end(&mut self) {
        if self.terminal && self.shown {
            eprintln!();
        }
    }
}

impl Default for StatusLine {
    fn default() -> StatusLine {
        StatusLine::new()
    }
}
