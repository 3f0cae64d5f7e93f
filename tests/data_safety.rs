//! No command destroys a recording: outputs never replace inputs, existing outputs need
//! `--force`, a stop request finishes the file at any moment, a full disk is reported at
//! once with what was kept, and damage in the middle of a file costs only the damaged part.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use kinectd::record::reader::{Item, RecordingReader};

mod common;

use common::{kinectd, replay, repo, text};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A fresh copy of the bundled sample recording.
fn sample_copy(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::copy(repo("tests/data/desk-sim-5.mcap"), &path).unwrap();
    path
}

fn depth_frames(path: &Path) -> usize {
    messages_on(path, "/kinect/depth/raw")
}

/// How many messages the recording at `path` holds on `topic`.
fn messages_on(path: &Path, topic: &str) -> usize {
    let mut reader = RecordingReader::open(path).unwrap();
    let mut n = 0;
    while let Ok(Some(item)) = reader.next_item() {
        if let Item::Message(m) = item {
            n += usize::from(m.channel.topic == topic);
        }
    }
    n
}

#[test]
fn recover_refuses_its_input_under_every_spelling() {
    let dir = tempfile::tempdir().unwrap();
    let input = sample_copy(dir.path(), "x.mcap");
    let before = std::fs::read(&input).unwrap();
    let link = dir.path().join("link.mcap");
    std::fs::hard_link(&input, &link).unwrap();
    let dotted = format!("{}/./x.mcap", dir.path().display());
    for output in [s(&input), dotted.as_str(), s(&link)] {
        let out = kinectd(&["recover", s(&input), "-o", output, "--force"]);
        assert_eq!(out.status.code(), Some(1), "{output}: {}", text(&out));
        assert!(
            text(&out).contains("never replaces an input"),
            "{}",
            text(&out)
        );
    }
    // Relative to the working directory, as a user types it.
    let out = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args(["recover", "x.mcap", "-o", "./x.mcap"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success(), "{}", text(&out));
    assert_eq!(
        std::fs::read(&input).unwrap(),
        before,
        "the input is intact"
    );
}

#[test]
fn run_never_records_onto_its_source_or_its_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let input = sample_copy(dir.path(), "x.mcap");
    let before = std::fs::read(&input).unwrap();
    let out = replay(s(&input), &["--record", s(&input), "--force"]);
    assert!(!out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("never replaces an input"),
        "{}",
        text(&out)
    );
    assert_eq!(std::fs::read(&input).unwrap(), before);

    let calib = dir.path().join("kinect.toml");
    std::fs::copy(repo("config/calibration.toml"), &calib).unwrap();
    let out = replay(
        s(&input),
        &["--calib", s(&calib), "--record", s(&calib), "--force"],
    );
    assert!(!out.status.success(), "{}", text(&out));
    assert_eq!(
        std::fs::read(&calib).unwrap(),
        std::fs::read(repo("config/calibration.toml")).unwrap()
    );
}

#[test]
fn an_existing_output_is_kept_unless_force_is_given() {
    let dir = tempfile::tempdir().unwrap();
    let input = sample_copy(dir.path(), "x.mcap");
    let scene = repo("config/scenes/box-on-floor.toml");
    let existing = dir.path().join("precious.mcap");
    let folder = dir.path().join("precious");
    let cases: Vec<Vec<String>> = vec![
        vec![
            "recover".into(),
            s(&input).into(),
            "-o".into(),
            s(&existing).into(),
        ],
        vec![
            "run".into(),
            "--no-listen".into(),
            "--source".into(),
            s(&input).into(),
            "--rate".into(),
            "max".into(),
            "--record".into(),
            s(&existing).into(),
        ],
        vec![
            "sim".into(),
            s(&scene).into(),
            "--frames".into(),
            "1".into(),
            "--format".into(),
            "mcap".into(),
            "-o".into(),
            s(&existing).into(),
        ],
        vec![
            "export".into(),
            "ply".into(),
            s(&input).into(),
            "-o".into(),
            s(&existing).into(),
        ],
        vec![
            "calib".into(),
            "convert".into(),
            s(&repo("config/calibration.toml")).into(),
            "-o".into(),
            s(&existing).into(),
        ],
    ];
    for args in &cases {
        std::fs::write(&existing, b"precious").unwrap();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = kinectd(&args);
        assert!(!out.status.success(), "{args:?}: {}", text(&out));
        assert!(text(&out).contains("--force"), "{args:?}: {}", text(&out));
        assert_eq!(std::fs::read(&existing).unwrap(), b"precious", "{args:?}");
        let mut forced = args.clone();
        forced.push("--force");
        let out = kinectd(&forced);
        assert!(out.status.success(), "{forced:?}: {}", text(&out));
        assert_ne!(std::fs::read(&existing).unwrap(), b"precious", "{forced:?}");
    }
    for kind in ["fakenect", "png"] {
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::write(folder.join("notes.txt"), b"precious").unwrap();
        let out = kinectd(&["export", kind, s(&input), "-o", s(&folder), "--force"]);
        assert!(!out.status.success(), "{kind}: {}", text(&out));
        assert!(
            text(&out).contains("kinectd only replaces its own outputs"),
            "{}",
            text(&out)
        );
        assert_eq!(
            std::fs::read(folder.join("notes.txt")).unwrap(),
            b"precious"
        );
        std::fs::remove_dir_all(&folder).unwrap();
        let first = kinectd(&["export", kind, s(&input), "-o", s(&folder)]);
        assert!(first.status.success(), "{kind}: {}", text(&first));
        let again = kinectd(&["export", kind, s(&input), "-o", s(&folder)]);
        assert!(!again.status.success(), "{kind}: {}", text(&again));
        let forced = kinectd(&["export", kind, s(&input), "-o", s(&folder), "--force"]);
        assert!(forced.status.success(), "{kind}: {}", text(&forced));
        std::fs::remove_dir_all(&folder).unwrap();
    }
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".partial") || n.contains(".replaced"))
        .collect();
    assert!(
        leftovers.is_empty(),
        "temporary outputs left: {leftovers:?}"
    );
}

/// Sends SIGINT to `child` once `ready` holds, and returns the time from signal to exit.
fn interrupt_when(child: &mut std::process::Child, ready: impl Fn() -> bool) -> Duration {
    // A failed test must not leave a long run behind.
    fn give_up(child: &mut std::process::Child, why: &str) -> ! {
        let _ = child.kill();
        let _ = child.wait();
        panic!("{why}");
    }
    let deadline = Instant::now() + Duration::from_secs(60);
    while !ready() {
        if Instant::now() >= deadline {
            give_up(child, "the run never got going");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let sent = Instant::now();
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    while child.try_wait().unwrap().is_none() {
        if sent.elapsed() >= Duration::from_secs(20) {
            give_up(child, "SIGINT was ignored while the source waited");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    sent.elapsed()
}

/// Collects a child's standard error as it comes.
fn collect_stderr(child: &mut std::process::Child) -> std::sync::Arc<std::sync::Mutex<String>> {
    use std::io::Read;
    let seen = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let mut stderr = child.stderr.take().unwrap();
    let into = std::sync::Arc::clone(&seen);
    std::thread::spawn(move || {
        let mut buf = [0u8; 256];
        while let Ok(n) = stderr.read(&mut buf) {
            if n == 0 {
                break;
            }
            into.lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    });
    seen
}

/// Replays the 5-capture fixture at a thousandth of its rate into `rec`, stepping: the
/// second capture is due 33 s after the first, which the prompt of --step announces (answered
/// at once). Ctrl-C comes half a second after that prompt, while the replay waits; returns
/// the run's output, how long it took to stop, and its standard error.
fn interrupted_slow_stepped_replay(rec: &Path) -> (std::process::Output, Duration, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--no-listen",
            "--source",
            "tests/data/desk-sim-5.mcap",
            "--rate",
            "0.001",
        ])
        .args(["--record", s(rec), "--step"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin.write_all("\n".repeat(10).as_bytes()).unwrap();
    let stderr = collect_stderr(&mut child);
    let took = interrupt_when(&mut child, || {
        let prompted = stderr.lock().unwrap().contains("Enter for capture 0");
        if prompted {
            // Capture 0 is processed at once; then the replay waits for capture 1.
            std::thread::sleep(Duration::from_millis(500));
        }
        prompted
    });
    let out = child.wait_with_output().unwrap();
    let said = stderr.lock().unwrap().clone();
    (out, took, said)
}

#[test]
fn ctrl_c_during_a_long_replay_wait_finishes_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("slow.mcap");
    let (out, took, stderr) = interrupted_slow_stepped_replay(&rec);
    assert!(out.status.success(), "{}{}", text(&out), stderr);
    assert!(took < Duration::from_secs(5), "stopped after {took:?}");
    let info = kinectd(&["info", s(&rec)]);
    assert!(info.status.success(), "{}", text(&info));
    assert!(text(&info).contains("state: finished"), "{}", text(&info));
    assert_eq!(depth_frames(&rec), 1);
}

#[test]
fn ctrl_c_while_step_waits_for_enter_finishes_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("stepped.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--no-listen",
            "--source",
            "tests/data/desk-sim-5.mcap",
            "--step",
        ])
        .args(["--record", s(&rec)])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin.write_all(b"\n\n").unwrap();
    let stderr = collect_stderr(&mut child);
    // Two captures taken; the third waits for an Enter that never comes.
    let took = interrupt_when(&mut child, || {
        stderr.lock().unwrap().contains("Enter for capture 2")
    });
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(took < Duration::from_secs(5), "stopped after {took:?}");
    assert!(
        text(&out).contains("captures processed: 2 "),
        "{}",
        text(&out)
    );
    assert_eq!(depth_frames(&rec), 2);
}

#[test]
fn ctrl_c_during_a_replay_wait_records_no_true_depth_without_its_capture() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("slow.mcap");
    // Capture 1's true depth is read just before its depth frame, whose time is 33 s away.
    let (out, _, _) = interrupted_slow_stepped_replay(&rec);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(depth_frames(&rec), 1);
    assert_eq!(messages_on(&rec, "/groundtruth/depth"), 1);
}

#[test]
fn a_run_ended_at_a_step_prompt_records_no_true_depth_without_its_capture() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("stepped.mcap");
    // Two Enters, then the end of input at the third capture's prompt.
    let out = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--no-listen",
            "--source",
            "tests/data/desk-sim-5.mcap",
        ])
        .args(["--record", s(&rec), "--step"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .and_then(|mut child| {
            child.stdin.take().unwrap().write_all(b"\n\n")?;
            child.wait_with_output()
        })
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(depth_frames(&rec), 2);
    assert_eq!(messages_on(&rec, "/groundtruth/depth"), 2);
}

#[test]
fn step_asks_once_per_capture_and_not_after_the_last() {
    let out = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--no-listen",
            "--source",
            "tests/data/desk-sim-5.mcap",
            "--step",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .and_then(|mut child| {
            child
                .stdin
                .take()
                .unwrap()
                .write_all("\n".repeat(50).as_bytes())?;
            child.wait_with_output()
        })
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let captures = text(&out)
        .lines()
        .find_map(|l| l.strip_prefix("captures processed: "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse::<usize>().ok())
        .unwrap();
    let asked = String::from_utf8_lossy(&out.stderr)
        .matches("Enter for capture")
        .count();
    assert_eq!(asked, captures, "{}", text(&out));
}

#[test]
fn a_stop_request_ends_the_wait_for_an_unplugged_kinect() {
    use kinectd::source::FrameSource;
    let options = kinectd::usb::emulator::EmulatorOptions {
        disconnect_after_frames: Some(3),
        ..Default::default()
    };
    let mut source = kinectd::source::device::DeviceSource::open_emulated(
        kinectd::source::device::EmulatedSetup {
            options,
            ..Default::default()
        },
        None,
        1000,
        Default::default(),
    )
    .unwrap();
    let stop = kinectd::stop::StopSignal::new();
    source.stop_on(stop.clone());
    let raiser = stop.clone();
    let mut delivered = 0;
    let started = Instant::now();
    let raise_at = Duration::from_millis(800);
    std::thread::spawn(move || {
        std::thread::sleep(raise_at);
        raiser.raise();
    });
    while source.next_capture().unwrap().is_some() {
        delivered += 1;
        assert!(started.elapsed() < Duration::from_secs(20), "never stopped");
    }
    assert!(
        delivered <= 3,
        "{delivered} captures from a device gone after 3"
    );
    assert!(
        started.elapsed() < raise_at + Duration::from_secs(2),
        "{:?}",
        started.elapsed()
    );
}

/// Runs `kinectd ARGS` with `dir` a fresh tmpfs of `size` in a mount namespace of its own,
/// or `None` where this machine does not allow that.
fn on_small_disk(dir: &Path, size: &str, args: &[&str]) -> Option<std::process::Output> {
    let probe = Command::new("unshare")
        .args(["-m", "--propagation", "private", "true"])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        assert!(
            std::env::var_os("KINECTD_REQUIRE_UNSHARE").is_none(),
            "unshare -m is required here"
        );
        eprintln!("skipped: unshare -m is not permitted on this machine");
        return None;
    }
    let script = format!(
        "mount -t tmpfs -o size={size} kinectd-test {} && exec \"$0\" \"$@\"",
        dir.display()
    );
    Some(
        Command::new("unshare")
            .args(["-m", "--propagation", "private", "sh", "-c", &script])
            .arg(env!("CARGO_BIN_EXE_kinectd"))
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .unwrap(),
    )
}

/// The numbers after `key` in `text`'s first line that has it.
fn number_after(text: &str, key: &str) -> u64 {
    let at = text
        .find(key)
        .unwrap_or_else(|| panic!("no `{key}` in {text}"))
        + key.len();
    text[at..]
        .trim_start()
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap_or_else(|_| panic!("no number after `{key}` in {text}"))
}

/// Records `frames` captures of the plane scene onto a 2 MB disk, with `extra` arguments
/// (`--no-listen`, or where to serve).
fn record_onto_a_small_disk(frames: &str, extra: &[&str]) -> Option<std::process::Output> {
    let dir = tempfile::tempdir().unwrap();
    let disk = dir.path().join("disk");
    std::fs::create_dir(&disk).unwrap();
    let rec = disk.join("full.mcap");
    // kinectd reports the recording's contents while the tmpfs is still mounted.
    // The disk is meant to fill: no free-space reserve stops the recording first.
    let mut args = vec![
        "run",
        "--record-min-free",
        "0",
        "--source",
        "config/scenes/plane-1m.toml",
        "--frames",
        frames,
        "--record",
        s(&rec),
    ];
    args.extend_from_slice(extra);
    on_small_disk(&disk, "2m", &args)
}

#[test]
fn a_full_disk_stops_the_run_at_once_and_says_what_was_kept() {
    let Some(out) = record_onto_a_small_disk("400", &["--no-listen"]) else {
        return;
    };
    let t = text(&out);
    assert_eq!(out.status.code(), Some(1), "{t}");
    assert!(t.contains("recording failed"), "{t}");
    assert!(t.contains("No space left on device"), "{t}");
    assert!(t.contains("stopping the run"), "{t}");
    let processed = number_after(&t, "captures processed:");
    assert!(
        processed < 400,
        "the run went on after the disk filled: {t}"
    );
    let kept = number_after(&t, "and keeps the");
    assert!(kept > 0 && kept <= processed, "{t}");
}

#[test]
fn a_full_disk_with_continue_keeps_processing_without_recording() {
    let Some(out) =
        record_onto_a_small_disk("120", &["--no-listen", "--on-record-error", "continue"])
    else {
        return;
    };
    let t = text(&out);
    assert!(!out.status.success(), "{t}");
    assert!(t.contains("going on without recording"), "{t}");
    assert_eq!(number_after(&t, "captures processed:"), 120, "{t}");
    assert!(t.contains("and keeps the"), "{t}");
}

#[test]
fn a_full_disk_ends_the_recording_of_a_serving_daemon_never_the_daemon() {
    let Some(out) = record_onto_a_small_disk("120", &["--listen", "127.0.0.1:0"]) else {
        return;
    };
    let t = text(&out);
    assert!(t.contains("No space left on device"), "{t}");
    assert!(t.contains("going on without recording"), "{t}");
    assert!(!t.contains("stopping the run"), "{t}");
    assert_eq!(number_after(&t, "captures processed:"), 120, "{t}");
    assert!(t.contains("and keeps the"), "{t}");
}

#[test]
fn a_recording_stops_whole_at_the_free_space_reserve_before_the_disk_fills() {
    let dir = tempfile::tempdir().unwrap();
    let disk = dir.path().join("disk");
    std::fs::create_dir(&disk).unwrap();
    let rec = disk.join("reserve.mcap");
    // 24 MB of disk, 12 MB kept free (well above a chunk): the recording ends when it has
    // written about 12 MB.
    let args = [
        "run",
        "--no-listen",
        "--record-min-free",
        "12",
        "--source",
        "config/scenes/plane-1m.toml",
        "--frames",
        "400",
        "--record",
        s(&rec),
    ];
    let Some(out) = on_small_disk(&disk, "24m", &args) else {
        return;
    };
    let t = text(&out);
    assert!(t.contains("below --record-min-free 12 MB"), "{t}");
    assert!(!t.contains("No space left on device"), "{t}");
    assert!(!t.contains("stopped at a write error"), "{t}");
    assert!(t.contains("stopping the run"), "{t}");
}

#[test]
fn no_recording_starts_below_the_free_space_reserve() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("never.mcap");
    let out = kinectd(&[
        "run",
        "--no-listen",
        "--record-min-free",
        "1000000000",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--record",
        s(&rec),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        text(&out).contains("starts no recording below it"),
        "{}",
        text(&out)
    );
    assert!(!rec.exists());
}

/// Offsets and lengths of the chunk records of an MCAP file.
fn chunks(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut at = 8;
    let mut out = Vec::new();
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        match bytes[at] {
            0x06 => out.push((at, len)),
            0x0f => break,
            _ => {}
        }
        at += 9 + len;
    }
    out
}

#[test]
fn recover_and_replay_go_on_past_a_damaged_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(repo("tests/data/desk-sim-5.mcap")).unwrap();
    let total = depth_frames(&repo("tests/data/desk-sim-5.mcap"));
    let list = chunks(&good);
    assert!(list.len() >= 4, "{} chunks", list.len());
    let (at, len) = list[1];
    for (name, damage) in [
        ("payload", at + 9 + len / 2),
        // A length field: the framing is lost and only the summary's index finds the rest.
        ("length", at + 3),
    ] {
        let mut bad = good.clone();
        bad[damage] ^= 0x5a;
        let path = dir.path().join(format!("{name}.mcap"));
        std::fs::write(&path, &bad).unwrap();
        let fixed = dir.path().join(format!("{name}-fixed.mcap"));
        let out = kinectd(&["recover", s(&path), "-o", s(&fixed)]);
        assert!(out.status.success(), "{name}: {}", text(&out));
        assert!(text(&out).contains("skipped"), "{name}: {}", text(&out));
        let recovered = depth_frames(&fixed);
        assert!(
            recovered > 0 && recovered < total && recovered >= total - 5,
            "{name}: {recovered} of {total} frames"
        );
        let out = replay(s(&path), &[]);
        assert_eq!(out.status.code(), Some(3), "{name}: {}", text(&out));
        assert_eq!(
            number_after(&text(&out), "captures processed:") as usize,
            recovered,
            "{name}: replay reads what recover saved"
        );
        let info = kinectd(&["info", s(&path)]);
        assert_eq!(info.status.code(), Some(3), "{name}: {}", text(&info));
        assert!(text(&info).contains("damaged"), "{name}: {}", text(&info));
    }
}

#[test]
fn fakenect_export_of_a_cut_off_recording_keeps_its_last_readable_frames() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(repo("tests/data/desk-sim-5.mcap")).unwrap();
    let list = chunks(&good);
    let (at, len) = *list.last().unwrap();
    // Cut inside the summary: every chunk is whole.
    let cut = &good[..at + 9 + len + 10];
    let path = dir.path().join("cut.mcap");
    std::fs::write(&path, cut).unwrap();
    let folder = dir.path().join("out");
    let out = kinectd(&["export", "fakenect", s(&path), "-o", s(&folder)]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    let index = kinectd::fakenect::read_index(&folder).unwrap();
    let depth = index
        .iter()
        .filter(|e| e.kind == kinectd::fakenect::EntryKind::Depth)
        .count();
    assert_eq!(depth, depth_frames(&path), "{}", text(&out));
}

#[test]
fn png_export_of_a_damaged_recording_says_so_in_its_exit_status() {
    let dir = tempfile::tempdir().unwrap();
    let mut bad = std::fs::read(repo("tests/data/desk-sim-5.mcap")).unwrap();
    let (at, len) = chunks(&bad)[2];
    bad[at + 9 + len / 2] ^= 0x5a;
    let path = dir.path().join("bad.mcap");
    std::fs::write(&path, &bad).unwrap();
    let out = kinectd(&["export", "png", s(&path), "-o", s(&dir.path().join("png"))]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(text(&out).contains("damaged chunk"), "{}", text(&out));
}

#[test]
fn a_loop_over_a_damaged_recording_lists_the_damage_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut bad = std::fs::read(repo("tests/data/desk-sim-5.mcap")).unwrap();
    let (at, len) = chunks(&bad)[1];
    bad[at + 9 + len / 2] ^= 0x5a;
    let path = dir.path().join("bad.mcap");
    std::fs::write(&path, &bad).unwrap();
    let out = replay(s(&path), &["--loop", "--frames", "30"]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(3), "{t}");
    assert_eq!(t.matches("damaged chunk at byte").count(), 1, "{t}");
    assert!(t.contains("not listed again"), "{t}");
}

#[test]
fn ctrl_c_of_a_conversion_leaves_no_half_written_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("long.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args(["sim", "config/scenes/plane-1m.toml", "--frames", "100000"])
        .args(["--format", "mcap", "-o", s(&out)])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let partial = out.with_file_name("long.mcap.partial");
    let took = interrupt_when(&mut child, || {
        std::fs::metadata(&partial).is_ok_and(|m| m.len() > 0)
    });
    let result = child.wait_with_output().unwrap();
    assert!(!result.status.success(), "{}", text(&result));
    assert!(
        text(&result).contains("interrupted: nothing was written"),
        "{}",
        text(&result)
    );
    assert!(took < Duration::from_secs(5), "stopped after {took:?}");
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn a_chain_too_slow_for_a_live_kinect_skips_live_products_but_records_every_capture() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("slow.mcap");
    // Twenty spatial filters make each capture take several frame periods to process.
    let mut args = vec![
        "run",
        "--no-listen",
        "--source",
        "emulated",
        "--real-time",
        "--frames",
        "60",
        "--record",
        s(&out),
    ];
    for _ in 0..20 {
        args.extend(["--filter", "spatial"]);
    }
    let run = kinectd(&args);
    let t = text(&run);
    assert_eq!(
        run.status.code(),
        Some(3),
        "skipped captures are reported: {t}"
    );
    assert_eq!(depth_frames(&out), 60, "every capture recorded: {t}");
    let skipped = t
        .lines()
        .find(|l| l.contains("recorded but not processed or published"))
        .unwrap_or_else(|| panic!("{t}"));
    let n: u64 = skipped.split_whitespace().next().unwrap().parse().unwrap();
    assert_eq!(
        common::captures_processed(&t) + n,
        60,
        "each capture processed or skipped: {t}"
    );
    assert!(!t.contains("not processed or recorded"), "{t}");
}
