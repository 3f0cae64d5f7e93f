//! What `kinectd info FILE.mcap` reports: duration, channels and their rates, frame gaps and
//! drops, the device and the calibration, and whether the file is finished.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use prost::Message;
use serde::Serialize;

use crate::channels::schema::{self, AppliedCalibrationMessage, DeviceCalibrationMessage};
use crate::record::reader::{Item, ReadError, RecordingReader};

#[derive(Debug, Default, Serialize)]
pub struct ChannelSummary {
    pub topic: String,
    pub schema: String,
    pub message_encoding: String,
    pub messages: u64,
    pub bytes: u64,
    /// Messages per second over the channel's own first-to-last span.
    pub rate_hz: Option<f64>,
}

#[derive(Debug, Default, Serialize)]
pub struct StreamSummary {
    pub frames: u64,
    pub format: String,
    pub resolution: String,
    /// Median interval from the device clock, as frames per second.
    pub fps: Option<f64>,
    /// Frames missing by sequence number.
    pub sequence_gaps: u64,
    /// Intervals longer than 1.5 frame periods (device clock), those across a looped
    /// replay's restart left out.
    pub timing_gaps: u64,
    /// Frames the transport dropped, as recorded with the frames.
    pub dropped_by_transport: u64,
    /// Frames that could not be decoded.
    pub undecodable: u64,
}

#[derive(Debug, Default, Serialize)]
pub struct RecordingInfo {
    pub path: String,
    pub file_bytes: u64,
    /// `finished`, or why reading stopped.
    pub state: String,
    pub finished: bool,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub duration_s: f64,
    pub messages: u64,
    pub channels: Vec<ChannelSummary>,
    pub depth: StreamSummary,
    pub video: StreamSummary,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub device: Option<BTreeMap<String, String>>,
    pub calibration_origin: Option<String>,
    /// The applied calibration in the fields of kinectd's calibration TOML
    /// (`config/calibration.toml` documents them).
    pub calibration: Option<serde_json::Value>,
    /// The same, as `kinectd calib show` prints it.
    #[serde(skip)]
    pub calibration_text: Option<String>,
    /// Captures the recorder could not write (the last status message's count).
    pub dropped_by_recorder: Option<u64>,
    /// Damaged parts the reader skipped (it read on after each).
    pub skipped: Vec<String>,
    /// Times a looped replay started again in this recording (each marked by a
    /// `kinectd.loop_restart` metadata record): the jumps back are not timing gaps.
    pub loop_restarts: u64,
}

/// The device-clock interval between two frames of a stream and their log times.
struct Interval {
    ticks: u32,
    from_ns: u64,
    to_ns: u64,
}

#[derive(Default)]
struct StreamScan {
    summary: StreamSummary,
    last_sequence: Option<u64>,
    last_stamp: Option<(u32, u64)>,
    intervals: Vec<Interval>,
}

impl StreamScan {
    /// Counts a frame logged at `log_time`.
    fn add(&mut self, m: &schema::RawFrameMessage, log_time: u64) {
        let s = &mut self.summary;
        s.frames += 1;
        s.format = m.format.clone();
        s.resolution = format!("{}x{}", m.width, m.height);
        s.dropped_by_transport += m.dropped_before;
        if let Some(prev) = self.last_sequence {
            s.sequence_gaps += m.sequence.saturating_sub(prev + 1);
        }
        if let Some((prev, from_ns)) = self.last_stamp {
            self.intervals.push(Interval {
                ticks: m.device_timestamp.wrapping_sub(prev),
                from_ns,
                to_ns: log_time,
            });
        }
        self.last_sequence = Some(m.sequence);
        self.last_stamp = Some((m.device_timestamp, log_time));
    }

    /// The stream's summary; intervals across a loop restart (at the log times `restarts`)
    /// are neither frame periods nor gaps.
    fn finish(self, restarts: &[u64]) -> StreamSummary {
        let mut summary = self.summary;
        let mut ticks: Vec<u32> = self
            .intervals
            .iter()
            .filter(|i| !restarts.iter().any(|&t| i.from_ns < t && t <= i.to_ns))
            .map(|i| i.ticks)
            .collect();
        ticks.sort_unstable();
        if let Some(&median) = ticks.get(ticks.len() / 2) {
            if median > 0 {
                summary.fps = Some(f64::from(crate::frame::DEVICE_CLOCK_HZ) / f64::from(median));
                let limit = u64::from(median) * 3 / 2;
                summary.timing_gaps =
                    ticks.iter().filter(|&&i| u64::from(i) > limit).count() as u64;
            }
        }
        summary
    }
}

/// The log time a `kinectd.loop_restart` metadata record marks, if it is one.
fn loop_restart_time(m: &mcap::records::Metadata) -> Option<u64> {
    (m.name == schema::METADATA_LOOP_RESTART)
        .then(|| m.metadata.get("log_time_ns")?.parse().ok())
        .flatten()
}

/// Reads the whole file (it may be cut off or damaged; what is readable is reported).
pub fn inspect(path: &Path) -> Result<RecordingInfo, ReadError> {
    let file_bytes = std::fs::metadata(path)
        .map(|m| m.len())
        .map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    let mut reader = RecordingReader::open(path)?;
    let mut info = RecordingInfo {
        path: path.display().to_string(),
        file_bytes,
        ..Default::default()
    };
    let mut channels: BTreeMap<u16, (ChannelSummary, u64, u64)> = BTreeMap::new();
    let (mut depth, mut video) = (StreamScan::default(), StreamScan::default());
    let mut restarts = Vec::new();
    let stop = loop {
        let item = match reader.next_item() {
            Ok(Some(item)) => item,
            Ok(None) => break None,
            Err(e) => break Some(e),
        };
        match item {
            Item::Channel(c) => {
                channels.entry(c.id).or_insert_with(|| {
                    (
                        ChannelSummary {
                            topic: c.topic.clone(),
                            schema: c.schema_name.clone(),
                            message_encoding: c.message_encoding.clone(),
                            ..Default::default()
                        },
                        u64::MAX,
                        0,
                    )
                });
            }
            Item::Message(m) => {
                info.messages += 1;
                info.start_ns = Some(info.start_ns.map_or(m.log_time, |s| s.min(m.log_time)));
                info.end_ns = Some(info.end_ns.map_or(m.log_time, |e| e.max(m.log_time)));
                if let Some((c, first, last)) = channels.get_mut(&m.channel.id) {
                    c.messages += 1;
                    c.bytes += m.data.len() as u64;
                    *first = (*first).min(m.log_time);
                    *last = (*last).max(m.log_time);
                }
                let frame = (m.log_time, &m.data[..]);
                scan_message(&m.channel.topic, frame, &mut info, &mut depth, &mut video);
            }
            Item::Metadata(m) => match loop_restart_time(&m) {
                Some(t) => restarts.push(t),
                None => {
                    info.metadata.insert(m.name, m.metadata);
                }
            },
            Item::Schema(_) | Item::Attachment { .. } => {}
        }
    };
    info.skipped = reader
        .take_skipped()
        .iter()
        .map(|e| e.to_string())
        .collect();
    info.finished = stop.is_none() && reader.finished_cleanly() && info.skipped.is_empty();
    info.state = match (&stop, info.skipped.len()) {
        (None, 0) => "finished".into(),
        (None, n) => format!("finished, but damaged: {n} parts skipped (listed below; `kinectd recover` copies the rest)"),
        (Some(e), _) => e.to_string(),
    };
    if let (Some(s), Some(e)) = (info.start_ns, info.end_ns) {
        info.duration_s = (e - s) as f64 * 1e-9;
    }
    info.channels = channels
        .into_values()
        .map(|(mut c, first, last)| {
            if c.messages > 1 && last > first {
                c.rate_hz = Some((c.messages - 1) as f64 / ((last - first) as f64 * 1e-9));
            }
            c
        })
        .collect();
    info.loop_restarts = restarts.len() as u64;
    info.depth = depth.finish(&restarts);
    info.video = video.finish(&restarts);
    Ok(info)
}

/// Takes what a message says; `(log_time, data)` is the message.
fn scan_message(
    topic: &str,
    (log_time, data): (u64, &[u8]),
    info: &mut RecordingInfo,
    depth: &mut StreamScan,
    video: &mut StreamScan,
) {
    match topic {
        schema::TOPIC_DEPTH_RAW | schema::TOPIC_VIDEO_RAW => {
            let scan = if topic == schema::TOPIC_DEPTH_RAW {
                depth
            } else {
                video
            };
            match schema::RawFrameMessage::decode(data) {
                Ok(m) => scan.add(&m, log_time),
                Err(_) => scan.summary.undecodable += 1,
            }
        }
        schema::TOPIC_DEVICE_CALIBRATION => {
            if let Ok(d) = DeviceCalibrationMessage::decode(data) {
                let mut map = BTreeMap::new();
                map.insert("model".into(), d.model.clone());
                map.insert("serial".into(), d.serial.clone());
                map.insert("firmware".into(), d.firmware_text());
                map.insert("const_shift".into(), d.const_shift.to_string());
                map.insert(
                    "zero_plane".into(),
                    format!(
                        "emitter {} cm, rgb {} cm, reference {} mm, pixel {} mm",
                        d.emitter_distance_cm,
                        d.rgb_distance_cm,
                        d.reference_distance_mm,
                        d.reference_pixel_size_mm
                    ),
                );
                info.device = Some(map);
            }
        }
        schema::TOPIC_APPLIED_CALIBRATION => {
            if let Ok(c) = AppliedCalibrationMessage::decode(data) {
                info.calibration_origin = Some(c.origin);
                let parsed = crate::calib::files::parse_toml(Path::new(topic), &c.toml);
                info.calibration_text = Some(match &parsed {
                    Ok(calib) => {
                        let mut text = crate::calib::files::describe(calib);
                        if crate::calib::files::toml_uses_device_tables(&c.toml) {
                            text.push_str(&format!(
                                "registration: the device's stored tables (recorded on {}); the cameras above are the pinhole models fitted to them\n",
                                schema::TOPIC_DEVICE_CALIBRATION
                            ));
                        }
                        text
                    }
                    Err(e) => format!("unusable: {e}"),
                });
                info.calibration = Some(match parsed {
                    Ok(_) => toml::from_str::<toml::Value>(&c.toml)
                        .ok()
                        .and_then(|v| serde_json::to_value(v).ok())
                        .unwrap_or(serde_json::Value::Null),
                    Err(e) => serde_json::json!({ "unusable": e.to_string() }),
                });
            }
        }
        schema::TOPIC_STATUS => {
            if let Ok(v) = serde_json::from_slice::<serde_json::Value>(data) {
                if let Some(n) = v.get("dropped_by_recorder").and_then(|n| n.as_u64()) {
                    info.dropped_by_recorder = Some(n);
                }
            }
        }
        _ => {}
    }
}

impl RecordingInfo {
    /// The human-readable report.
    pub fn describe(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(s, "file: {} ({} bytes)", self.path, self.file_bytes);
        let _ = writeln!(s, "state: {}", self.state);
        let _ = writeln!(
            s,
            "duration: {:.3} s, {} messages",
            self.duration_s, self.messages
        );
        if let Some(meta) = self.metadata.get(schema::METADATA_NAME) {
            for (k, v) in meta {
                match v.lines().count() {
                    0 | 1 => {
                        let _ = writeln!(s, "  {k}: {v}");
                    }
                    n => {
                        let _ = writeln!(s, "  {k}: ({n} lines; see --json)");
                    }
                }
            }
        }
        if let Some(device) = &self.device {
            let _ = writeln!(s, "device:");
            for (k, v) in device {
                let _ = writeln!(s, "  {k}: {v}");
            }
        }
        let _ = writeln!(s, "channels:");
        for c in &self.channels {
            let rate = c
                .rate_hz
                .map(|r| format!("{r:.2} Hz"))
                .unwrap_or_else(|| "-".into());
            let _ = writeln!(
                s,
                "  {:<32} {:<28} {:>6} msgs {:>12} bytes {:>10}",
                c.topic, c.schema, c.messages, c.bytes, rate
            );
        }
        for (name, st) in [("depth", &self.depth), ("video", &self.video)] {
            if st.frames == 0 {
                continue;
            }
            let fps = st
                .fps
                .map(|f| format!("{f:.2} fps"))
                .unwrap_or_else(|| "- fps".into());
            let _ = writeln!(
                s,
                "{name}: {} frames {} {}, {fps} (device clock), {} missing by sequence, {} timing gaps, {} dropped by the transport, {} undecodable",
                st.frames,
                st.resolution,
                st.format,
                st.sequence_gaps,
                st.timing_gaps,
                st.dropped_by_transport,
                st.undecodable
            );
        }
        if self.loop_restarts > 0 {
            let _ = writeln!(
                s,
                "loop restarts: {} (a looped replay started again; not counted as timing gaps)",
                self.loop_restarts
            );
        }
        for skipped in &self.skipped {
            let _ = writeln!(s, "skipped: {skipped}");
        }
        if let Some(n) = self.dropped_by_recorder {
            let _ = writeln!(s, "captures the recorder could not write: {n}");
        }
        if let Some(origin) = &self.calibration_origin {
            let _ = writeln!(s, "calibration applied: {origin}");
        }
        if let Some(c) = &self.calibration_text {
            for line in c.lines() {
                let _ = writeln!(s, "  {line}");
            }
        }
        s
    }
}
