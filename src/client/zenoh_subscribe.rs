//! `kinectd subscribe --zenoh`: a Zenoh subscriber of kinectd's keys. It subscribes to the
//! key expressions asked for, asks the network once for what is latched under them
//! (calibration, camera info, transforms: a late joiner gets them at once), prints each
//! message as a line (JSON with `--json`), and reports every gap in a key's sequence
//! numbers: messages a cut link, a slow subscriber or a restarted daemon lost.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::json;
use zenoh::sample::Sample;
use zenoh::Wait;

use crate::pubsub::{self, Attachment, PubSubError, PubSubOptions};
use crate::stop::StopSignal;

/// Samples that may wait for this subscriber's printing before new ones are dropped (and
/// counted).
const BACKLOG: usize = 4096;
/// How long the late joiner's query waits for its answers.
const QUERY_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the subscriber looks for peers and routers that joined.
const PEER_POLL: Duration = Duration::from_millis(250);

pub struct ZenohSubscribeOptions {
    pub session: PubSubOptions,
    /// Key expressions; empty means every device's status (`PREFIX/*/status`).
    pub keys: Vec<String>,
    /// Stop after this many messages (the latched answers count).
    pub count: Option<u64>,
    pub json: bool,
    /// End after this long, whatever has arrived.
    pub timeout: Option<Duration>,
}

/// What a key's messages looked like.
#[derive(Debug, Default, Clone)]
pub struct KeyTally {
    pub messages: u64,
    pub bytes: u64,
    /// Messages the sequence numbers say never arrived.
    pub missed: u64,
    /// Gaps: places where some were missed.
    pub gaps: u64,
    /// Times its sequence started again (its daemon restarted).
    pub restarts: u64,
    /// The last live message's sequence number (gaps are judged on live messages only).
    last_live: Option<u64>,
    /// The first sequence numbers received, live or as answers: a latched answer among them
    /// was already taken.
    first_seen: BTreeSet<u64>,
}

/// Sequence numbers a key remembers, for telling latched answers already taken (a key's
/// latched messages are its first few).
const REMEMBERED: usize = 64;

/// What a message's sequence number says.
#[derive(Debug, PartialEq, Eq)]
enum Seen {
    /// The next one, or the first.
    First,
    /// Taken already (a latched answer also received live, a duplicate).
    Again,
    /// After `missed` that never arrived, the last one before it being `last`.
    AfterGap { missed: u64, last: u64 },
    /// Lower than the last: its publisher started again.
    Restart,
}

impl KeyTally {
    /// Judges a message's sequence number (a live one, or a latched answer) and remembers it.
    fn observe(&mut self, sequence: u64, latched: bool) -> Seen {
        if latched && self.first_seen.contains(&sequence) {
            return Seen::Again;
        }
        let seen = match (self.last_live, latched) {
            (Some(last), false) if sequence == last => return Seen::Again,
            (Some(last), false) if sequence < last => {
                self.restarts += 1;
                Seen::Restart
            }
            (Some(last), false) if sequence > last + 1 => {
                let missed = sequence - last - 1;
                self.missed += missed;
                self.gaps += 1;
                Seen::AfterGap { missed, last }
            }
            _ => Seen::First,
        };
        if !latched {
            self.last_live = Some(sequence);
        }
        if self.first_seen.len() < REMEMBERED {
            self.first_seen.insert(sequence);
        }
        seen
    }
}

/// How the subscription ended and what it received.
#[derive(Debug, Default)]
pub struct ZenohReport {
    pub keys: BTreeMap<String, KeyTally>,
    /// Devices (`PREFIX/ID`) heard from.
    pub devices: BTreeSet<String>,
    /// Messages received as answers to the late joiner's query.
    pub latched: u64,
    /// Samples this subscriber dropped because it printed too slowly.
    pub dropped_here: u64,
    /// Messages without kinectd's attachment (published by something else).
    pub foreign: u64,
    /// Log time to arrival, ms, of the messages that carry a log time.
    pub latency_ms: Vec<f64>,
    /// The timeout, if the subscription ended at it.
    pub timed_out: Option<Duration>,
}

impl ZenohReport {
    pub fn total(&self) -> u64 {
        self.keys.values().map(|k| k.messages).sum()
    }

    pub fn bytes(&self) -> u64 {
        self.keys.values().map(|k| k.bytes).sum()
    }

    pub fn missed(&self) -> u64 {
        self.keys.values().map(|k| k.missed).sum()
    }

    /// Why `count` messages did not arrive: the timeout passed first.
    pub fn unmet(&self, count: Option<u64>) -> Option<String> {
        let total = self.total();
        let n = count.filter(|&n| total < n)?;
        self.timed_out.map(|after| {
            format!(
                "--timeout {} s passed after {total} of {n} messages",
                after.as_secs_f64()
            )
        })
    }
}

enum Event {
    Live(Sample),
    Latched(Sample),
}

/// Subscribes and prints (through `print`) until `count` messages, the timeout or `stop`;
/// after a second without a message it says (through `notice`) what it waits for.
pub fn subscribe(
    options: ZenohSubscribeOptions,
    stop: &StopSignal,
    print: &mut dyn FnMut(&str),
    notice: &mut dyn FnMut(&str),
) -> Result<ZenohReport, PubSubError> {
    let session = pubsub::session::open(&options.session)?;
    let keys = match options.keys.is_empty() {
        true => vec![format!("{}/*/status", options.session.prefix)],
        false => options.keys.clone(),
    };
    let (events, inbox) = mpsc::sync_channel::<Event>(BACKLOG);
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    for key in &keys {
        let (events, dropped) = (events.clone(), std::sync::Arc::clone(&dropped));
        session
            .declare_subscriber(key.as_str())
            .callback(move |sample| {
                if events.try_send(Event::Live(sample)).is_err() {
                    dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .background()
            .wait()
            .map_err(|e| PubSubError::Declare {
                what: "a subscriber",
                key: key.clone(),
                reason: e.to_string(),
            })?;
    }
    let mut report = ZenohReport::default();
    let prefix = options.session.prefix.clone();
    let mut peers = BTreeSet::new();
    let mut looked = Instant::now() - PEER_POLL;
    let started = Instant::now();
    // The last message (or the start), and whether this quiet spell was told.
    let (mut last_message, mut quiet_told) = (started, false);
    let result = loop {
        if stop.is_raised() {
            break Ok(());
        }
        if let Some(after) = options.timeout.filter(|&t| started.elapsed() >= t) {
            report.timed_out = Some(after);
            break Ok(());
        }
        if !quiet_told && last_message.elapsed() >= crate::client::subscribe::QUIET {
            quiet_told = true;
            notice(&format!(
                "waiting for {} (no message for {} s)",
                keys.join(" "),
                crate::client::subscribe::QUIET.as_secs_f64()
            ));
        }
        // Whenever a peer or router joins (a daemon starts, a link comes back), what is
        // latched is asked for again: the answers already seen are told apart by sequence.
        if looked.elapsed() >= PEER_POLL {
            looked = Instant::now();
            let now = connected(&session);
            if now.iter().any(|p| !peers.contains(p)) {
                ask_latched(&session, &keys, &events, &dropped);
            }
            peers = now;
        }
        if options.count.is_some_and(|n| report.total() >= n) {
            break Ok(());
        }
        let event = match inbox.recv_timeout(Duration::from_millis(50)) {
            Ok(e) => e,
            Err(_) => continue,
        };
        (last_message, quiet_told) = (Instant::now(), false);
        match event {
            Event::Live(sample) => take(&mut report, &prefix, &sample, false, options.json, print),
            Event::Latched(sample) => {
                take(&mut report, &prefix, &sample, true, options.json, print)
            }
        }
    };
    report.dropped_here = dropped.load(std::sync::atomic::Ordering::Relaxed);
    if let Err(e) = session.close().wait() {
        tracing::warn!("zenoh: closing the session: {e}");
    }
    result.map(|()| report)
}

/// The Zenoh ids of the peers and routers the session is connected to.
fn connected(session: &zenoh::Session) -> BTreeSet<String> {
    let info = session.info();
    let peers = info.peers_zid().wait().map(|z| z.to_string());
    let routers = info.routers_zid().wait().map(|z| z.to_string());
    peers.chain(routers).collect()
}

/// Asks for the latched messages under `keys`; the answers arrive as events.
fn ask_latched(
    session: &zenoh::Session,
    keys: &[String],
    events: &mpsc::SyncSender<Event>,
    dropped: &std::sync::Arc<std::sync::atomic::AtomicU64>,
) {
    for key in keys {
        let (answers, dropped) = (events.clone(), std::sync::Arc::clone(dropped));
        let asked = session
            .get(key.as_str())
            // Every answer: a latched key may hold several messages (both of /tf's
            // transforms), which Zenoh's default consolidation would cut to the latest.
            .consolidation(zenoh::query::ConsolidationMode::None)
            .timeout(QUERY_TIMEOUT)
            .callback(move |reply| {
                if let Ok(sample) = reply.into_result() {
                    if answers.try_send(Event::Latched(sample)).is_err() {
                        dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                }
            })
            .wait();
        if let Err(e) = asked {
            tracing::warn!("zenoh: asking for {key}'s latched messages failed: {e}");
        }
    }
}

fn take(
    report: &mut ZenohReport,
    prefix: &str,
    sample: &Sample,
    latched: bool,
    as_json: bool,
    print: &mut dyn FnMut(&str),
) {
    let key = sample.key_expr().as_str().to_string();
    let payload = sample.payload().to_bytes();
    let attachment = sample
        .attachment()
        .and_then(|a| Attachment::decode(&a.to_bytes()));
    if let Some((device, _)) = pubsub::split_key(prefix, &key) {
        report.devices.insert(device.to_string());
    }
    let tally = report.keys.entry(key.clone()).or_default();
    let Some(attachment) = attachment else {
        report.foreign += 1;
        tally.messages += 1;
        tally.bytes += payload.len() as u64;
        return;
    };
    let sequence = attachment.sequence;
    match tally.observe(sequence, latched) {
        Seen::Again => return,
        Seen::First => {}
        Seen::Restart => {
            let line = match as_json {
                true => json!({ "restart": { "key": key, "sequence": sequence } }).to_string(),
                false => {
                    format!("restart: {key}: its sequence began again (the publisher restarted)")
                }
            };
            print(&line);
        }
        Seen::AfterGap { missed, last } => {
            let line = match as_json {
                true => json!({ "gap": {
                    "key": key,
                    "missed": missed,
                    "after_sequence": last,
                    "sequence": sequence,
                }})
                .to_string(),
                false => format!(
                    "gap: {key}: {missed} message(s) missed (sequence {last} to {sequence})"
                ),
            };
            print(&line);
        }
    }
    tally.messages += 1;
    tally.bytes += payload.len() as u64;
    if latched {
        report.latched += 1;
    } else if let Some(ms) = age_ms(attachment.log_time) {
        report.latency_ms.push(ms);
    }
    let encoding = sample.encoding().to_string();
    let (kind, schema) = encoding.split_once(';').unwrap_or((&encoding, ""));
    let content = crate::client::subscribe::content(kind == "application/json", schema, &payload);
    let line = match as_json {
        true => json!({
            "key": key,
            "log_time_ns": attachment.log_time,
            "sequence": attachment.sequence,
            "latched": latched,
            "schema": schema,
            "bytes": payload.len(),
            "message": content,
        })
        .to_string(),
        false => format!("{key} {} {content}", attachment.log_time),
    };
    print(&line);
}

/// How long ago `log_time` (ns since the Unix epoch) was, in ms.
fn age_ms(log_time: u64) -> Option<f64> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_nanos() as u64;
    now.checked_sub(log_time).map(|ns| ns as f64 / 1e6)
}

/// The end-of-run lines: per key its messages and gaps, then the devices and the totals.
pub fn report_lines(report: &ZenohReport, started: Instant) -> Vec<String> {
    let mut lines = Vec::new();
    for (key, t) in &report.keys {
        let mut line = format!("{key}: {} messages, {} bytes", t.messages, t.bytes);
        if t.missed > 0 {
            line.push_str(&format!(", {} missed in {} gap(s)", t.missed, t.gaps));
        }
        if t.restarts > 0 {
            line.push_str(&format!(", restarted {} time(s)", t.restarts));
        }
        lines.push(line);
    }
    lines.push(format!(
        "received {} messages ({} bytes) from {} device(s) in {:.1} s; {} latched answer(s) to the late joiner's query; {} missed",
        report.total(),
        report.bytes(),
        report.devices.len(),
        started.elapsed().as_secs_f64(),
        report.latched,
        report.missed(),
    ));
    if report.dropped_here > 0 {
        lines.push(format!(
            "{} message(s) dropped here: this subscriber printed too slowly",
            report.dropped_here
        ));
    }
    if report.foreign > 0 {
        lines.push(format!(
            "{} message(s) without kinectd's attachment (not published by kinectd)",
            report.foreign
        ));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_jump_in_live_sequence_numbers_is_a_gap_of_the_ones_between() {
        let mut t = KeyTally::default();
        assert_eq!(t.observe(7, false), Seen::First);
        assert_eq!(t.observe(8, false), Seen::First);
        assert_eq!(
            t.observe(20, false),
            Seen::AfterGap {
                missed: 11,
                last: 8
            }
        );
        assert_eq!(t.observe(21, false), Seen::First);
        assert_eq!((t.missed, t.gaps), (11, 1));
    }

    #[test]
    fn latched_answers_in_any_order_are_taken_once_and_make_no_gap() {
        let mut t = KeyTally::default();
        // Three transforms answered out of order, then the same three put live.
        assert_eq!(t.observe(3, true), Seen::First);
        assert_eq!(t.observe(1, true), Seen::First);
        assert_eq!(t.observe(2, true), Seen::First);
        assert_eq!(t.observe(1, true), Seen::Again);
        assert_eq!(t.observe(4, false), Seen::First);
        assert_eq!(t.observe(4, false), Seen::Again);
        assert_eq!(t.missed, 0);
    }

    #[test]
    fn a_lower_sequence_number_is_a_restarted_publisher() {
        let mut t = KeyTally::default();
        t.observe(100, false);
        assert_eq!(t.observe(1, false), Seen::Restart);
        assert_eq!(t.observe(2, false), Seen::First);
        assert_eq!((t.restarts, t.missed), (1, 0));
    }
}
