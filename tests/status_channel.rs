//! The status channel tells the truth: it goes out every second whatever the source does
//! (a Kinect unplugged or stalled included), says what the device is doing, counts drops by
//! their cause, and says how the recording is doing and how much disk is left.

use std::path::Path;

use kinectd::record::reader::{Item, RecordingReader};

mod common;

use common::{kinectd, text};

/// Every status report a recording holds, with its log time, in order.
fn statuses(path: &Path) -> Vec<(u64, serde_json::Value)> {
    let mut reader = RecordingReader::open(path).unwrap();
    let mut found = Vec::new();
    while let Ok(Some(item)) = reader.next_item() {
        if let Item::Message(m) = item {
            if m.channel.topic == "/kinect/status" {
                found.push((m.log_time, serde_json::from_slice(&m.data).unwrap()));
            }
        }
    }
    found.sort_by_key(|(t, _)| *t);
    found
}

/// Records an emulated Kinect with `extra` options; the statuses it recorded.
fn record_emulated(extra: &[&str]) -> (String, Vec<(u64, serde_json::Value)>) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.mcap");
    let mut args = vec![
        "run",
        "--no-listen",
        "--source",
        "emulated",
        "--record",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let run = kinectd(&args);
    let t = text(&run);
    assert!(run.status.code().is_some_and(|c| c == 0 || c == 3), "{t}");
    (t, statuses(&out))
}

/// The longest time between two consecutive statuses, in seconds.
fn longest_gap(statuses: &[(u64, serde_json::Value)]) -> f64 {
    statuses
        .windows(2)
        .map(|w| (w[1].0 - w[0].0) as f64 * 1e-9)
        .fold(0.0, f64::max)
}

#[test]
fn status_goes_out_every_second_while_the_kinect_is_unplugged_and_says_unplugged() {
    let (t, statuses) = record_emulated(&[
        "--real-time",
        "--frames",
        "50",
        "--unplug-after",
        "10",
        "--replug-after",
        "3.5",
    ]);
    let unplugged = statuses
        .iter()
        .filter(|(_, s)| s["device"] == "unplugged")
        .count();
    assert!(
        unplugged >= 2,
        "a 3.5 s unplug: {unplugged} statuses say so; {t}"
    );
    assert!(
        longest_gap(&statuses) < 1.6,
        "gap of {} s between statuses: {t}",
        longest_gap(&statuses)
    );
    assert_eq!(statuses.last().unwrap().1["device"], "streaming", "{t}");
}

#[test]
fn a_stream_that_sends_nothing_for_seconds_is_reported_stalled() {
    let (t, statuses) = record_emulated(&["--real-time", "--frames", "12", "--stall", "6:3"]);
    let stalled: Vec<_> = statuses
        .iter()
        .filter(|(_, s)| s["device"] == "stalled")
        .collect();
    assert!(stalled.len() >= 2, "a 3 s stall: {statuses:?}; {t}");
    assert!(
        stalled.iter().all(|(_, s)| s["depth_fps"] == 0.0),
        "{stalled:?}"
    );
    assert!(longest_gap(&statuses) < 1.6, "{statuses:?}");
}

#[test]
fn status_says_the_recording_its_size_on_disk_and_the_free_space() {
    let (t, statuses) = record_emulated(&["--frames", "60", "--real-time"]);
    let (_, last) = statuses.last().unwrap_or_else(|| panic!("no status: {t}"));
    let recording = &last["recording"];
    assert_eq!(recording["state"], "recording", "{last}");
    assert!(
        recording["path"].as_str().unwrap().ends_with("run.mcap"),
        "{last}"
    );
    // The file on the disk, compressed: far less than the raw frames' 0.9 MB a capture.
    let file_bytes = recording["file_bytes"].as_u64().unwrap();
    assert!(file_bytes > 100_000 && file_bytes < 40_000_000, "{last}");
    assert!(last["free_disk_bytes"].as_u64().unwrap() > 0, "{last}");
    for key in [
        "dropped_by_source",
        "dropped_by_chain",
        "dropped_by_pipeline",
        "dropped_by_recorder",
        "not_recorded_below_reserve",
    ] {
        assert_eq!(last[key], 0, "{key}: {last}");
    }
}
