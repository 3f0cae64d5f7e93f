//! The emulated Kinect from the command line: whose device it is, real frames instead of a
//! scene, faults with exact counts, unplugging, stalls, the motor stream, tilt and LED.

mod common;

use common::{captures_processed, interrupted_past, kinectd, replay, repo, run_offline, text};

fn run_emulated(extra: &[&str]) -> (std::process::Output, String) {
    let mut args = vec!["run", "--no-listen", "--source", "emulated"];
    args.extend_from_slice(extra);
    let out = kinectd(&args);
    let t = text(&out);
    (out, t)
}

/// The number after `label` on the line that has it.
fn count_after(t: &str, label: &str) -> u64 {
    let line = t
        .lines()
        .find(|l| l.contains(label))
        .unwrap_or_else(|| panic!("no `{label}` in {t}"));
    let rest = &line[line.find(label).unwrap() + label.len()..];
    rest.trim_start()
        .split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap_or_else(|_| panic!("`{line}`"))
}

#[test]
fn packet_faults_from_the_command_line_drop_exactly_the_damaged_frames() {
    let (out, t) = run_emulated(&[
        "--frames",
        "10",
        "--fault",
        "depth:3:10:drop",
        "--fault",
        "depth:6:0:truncate=100",
        "--fault",
        "video:4:7:corrupt",
        "--fault",
        "video:5:7:duplicate",
    ]);
    assert_eq!(out.status.code(), Some(3), "losses give exit status 3: {t}");
    assert!(t.contains("captures processed: 10"), "{t}");
    assert!(
        t.contains(", 2 dropped; 1 packets lost"),
        "two depth frames: {t}"
    );
    let video = t.lines().find(|l| l.starts_with("video stream")).unwrap();
    assert!(
        video.contains(", 1 dropped;")
            && video.contains("1 bad headers")
            && video.contains("1 duplicates"),
        "one video frame lost to the corrupt header, none to the duplicate: {video}"
    );
    assert_eq!(count_after(&t, "dropped by the source:"), 3, "{t}");
}

#[test]
fn a_bad_fault_spec_is_refused_naming_what_is_wrong() {
    let out = run_offline("emulated", &["--fault", "depth:3:drop"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("STREAM:FRAME:PACKET:KIND"),
        "{}",
        text(&out)
    );
    let out = run_offline("emulated", &["--fault", "depth:3:1:melt"]);
    assert!(text(&out).contains("truncate=BYTES"), "{}", text(&out));
    let out = run_offline("emulated", &["--personality", "xbox-1999"]);
    assert!(
        text(&out).contains("openiss-2017+k4w"),
        "the known personalities are listed: {}",
        text(&out)
    );
}

#[test]
fn emulator_options_on_another_source_are_refused() {
    let out = run_offline("tests/data/desk-sim-5.mcap", &["--fault", "depth:1:1:drop"]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("apply to --source emulated"),
        "{}",
        text(&out)
    );
}

#[test]
fn an_unplugged_and_replugged_emulated_kinect_resumes_with_the_gap_reported() {
    let (out, t) = run_emulated(&[
        "--frames",
        "10",
        "--unplug-after",
        "4",
        "--replug-after",
        "0.2",
    ]);
    assert_eq!(out.status.code(), Some(3), "{t}");
    assert!(
        t.contains("captures processed: 10"),
        "all captures after the replug: {t}"
    );
    assert!(t.contains("device reconnections: 1"), "{t}");
    assert!(
        t.contains("lost (") && t.contains("waiting for it to come back"),
        "{t}"
    );
    // The gap: the driver waited at least the replug time for the next frame.
    let stalled = t
        .lines()
        .find(|l| l.contains("stalled: waited"))
        .unwrap_or_else(|| panic!("the gap is reported: {t}"));
    let seconds: f64 = stalled
        .split("waited ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(seconds >= 0.2, "{stalled}");
}

#[test]
fn a_stall_longer_than_a_frame_period_is_reported() {
    let (out, t) = run_emulated(&["--frames", "8", "--stall", "4:0.3"]);
    assert!(out.status.success(), "a stall loses nothing: {t}");
    assert_eq!(count_after(&t, "stalls longer than 50 ms:"), 1, "{t}");
    assert!(t.contains("stalled: waited 0.3"), "{t}");
    assert!(t.contains("dropped by the source: 0"), "{t}");
}

#[test]
fn real_frames_and_a_personality_go_through_the_driver_with_that_devices_calibration() {
    let depth = repo("tests/data/nyu-raw-depth.pgm");
    let bayer = repo("tests/data/libfreenect-2010-bayer-grbg-640x480.raw");
    let (out, t) = run_emulated(&[
        "--personality",
        "openiss-2017+1473",
        "--emulated-depth",
        depth.to_str().unwrap(),
        "--emulated-bayer",
        bayer.to_str().unwrap(),
        "--frames",
        "3",
        "--digest",
    ]);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("captures processed: 3 (3 with colour)"), "{t}");
    assert!(t.contains("the device's factory calibration"), "{t}");
    // The NYU frame has 22 199 invalid pixels of 307 200; the rest is in range.
    assert!(t.contains("valid depth: 92."), "{t}");
    let missing = run_offline("emulated", &["--emulated-depth", "/nonexistent/d.pgm"]);
    assert!(!missing.status.success());
    assert!(
        text(&missing).contains("/nonexistent/d.pgm"),
        "{}",
        text(&missing)
    );
}

#[test]
fn the_emulated_kinect_records_its_motor_and_accelerometer_with_the_cameras_pitch() {
    let dir = tempfile::tempdir().unwrap();
    let out_file = dir.path().join("motor.mcap");
    let scene = repo("config/scenes/desk.toml");
    let out = run_offline(
        &format!("emulated:{}", scene.display()),
        &["--frames", "9", "--record", out_file.to_str().unwrap()],
    );
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(
        t.contains("motor/accelerometer: 3 readings (every 3 depth frames), 0 failed"),
        "{t}"
    );
    let mut reader = kinectd::record::reader::RecordingReader::open(&out_file).unwrap();
    let mut readings = Vec::new();
    while let Some(item) = reader.next_item().unwrap() {
        if let kinectd::record::reader::Item::Message(m) = item {
            if m.channel.topic == kinectd::channels::schema::TOPIC_MOTOR {
                readings.push(serde_json::from_slice::<serde_json::Value>(&m.data).unwrap());
            }
        }
    }
    assert_eq!(readings.len(), 3);
    for r in &readings {
        // The desk scene's camera looks 30° down.
        let pitch = r["pitch_deg"].as_f64().unwrap();
        assert!((pitch + 30.0).abs() < 0.2, "{r}");
        assert!(r["roll_deg"].as_f64().unwrap().abs() < 0.2, "{r}");
        assert!(r["device_timestamp"].as_u64().unwrap() > 0, "{r}");
    }
}

#[test]
fn tilt_and_led_drive_the_emulated_kinect_and_refuse_a_bad_angle_before_any_device() {
    let out = kinectd(&["tilt", "10", "--source", "emulated"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("pitch +10.0°"), "{}", text(&out));
    let out = kinectd(&[
        "tilt",
        "-20",
        "--source",
        "emulated",
        "--personality",
        "xbox-1414-2010+k4w",
    ]);
    assert!(
        text(&out).contains("pitch -20.0°"),
        "through the audio device: {}",
        text(&out)
    );
    let out = kinectd(&["led", "red", "--source", "emulated"]);
    assert!(out.status.success(), "{}", text(&out));
    // No Kinect is needed to be told the angle is wrong.
    let out = kinectd(&["tilt", "45"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out).contains("outside the motor's safe range"),
        "{}",
        text(&out)
    );
    let out = kinectd(&["tilt", "nan"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
}

/// `kinectd info` of a recording: its depth and video lines.
fn stream_lines(recording: &std::path::Path) -> String {
    let out = kinectd(&["info", recording.to_str().unwrap()]);
    text(&out)
        .lines()
        .filter(|l| l.starts_with("depth:") || l.starts_with("video:"))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn every_sensor_mode_streams_records_replays_and_exports() {
    let dir = tempfile::tempdir().unwrap();
    // (depth mode, video mode, what `info` says of the recording, captures on replay)
    let cases = [
        (
            "packed11",
            "bayer",
            ["640x480 packed11", "640x480 bayer_grbg"],
            Some("3 (3 with colour)"),
        ),
        (
            "unpacked11",
            "bayer",
            ["640x480 unpacked11", "640x480 bayer_grbg"],
            Some("3 (3 with colour)"),
        ),
        (
            "packed10",
            "bayer",
            ["640x480 packed10", "640x480 bayer_grbg"],
            None,
        ),
        ("unpacked10", "off", ["640x480 unpacked10", ""], None),
        (
            "packed11",
            "bayer-1280x1024",
            ["640x480 packed11", "1280x1024 bayer_grbg"],
            Some("3 (3 with colour)"),
        ),
        (
            "packed11",
            "uyvy",
            ["640x480 packed11", "640x480 uyvy"],
            Some("3 (3 with colour)"),
        ),
        (
            "packed11",
            "ir",
            ["640x480 packed11", "640x488 ir10_packed"],
            Some("3 (0 with colour)"),
        ),
        ("off", "ir-1280x1024", ["", "1280x1024 ir10_packed"], None),
    ];
    for (depth, video, expect, replayed) in cases {
        let rec = dir.path().join(format!("{depth}-{video}.mcap"));
        let (out, t) = run_emulated(&[
            "--depth-mode",
            depth,
            "--video-mode",
            video,
            "--frames",
            "3",
            "--record",
            rec.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{depth} {video}: {t}");
        let lines = stream_lines(&rec);
        for e in expect.iter().filter(|e| !e.is_empty()) {
            assert!(
                lines.contains(&format!("3 frames {e}")),
                "{depth} {video}: {lines}"
            );
        }
        if let Some(captures) = replayed {
            let out = replay(rec.to_str().unwrap(), &[]);
            assert!(out.status.success(), "{depth} {video}: {}", text(&out));
            assert!(
                text(&out).contains(&format!("captures processed: {captures}")),
                "{depth} {video}: {}",
                text(&out)
            );
        }
        if video.starts_with("ir") {
            let png = dir.path().join(format!("{depth}-{video}-png"));
            let out = kinectd(&[
                "export",
                "png",
                rec.to_str().unwrap(),
                "-o",
                png.to_str().unwrap(),
            ]);
            assert!(out.status.success(), "{depth} {video}: {}", text(&out));
            assert!(png.join("ir-000002.png").is_file(), "{depth} {video}");
        }
    }
    // 10-bit depth is kept raw and said so, not failed.
    let (out, t) = run_emulated(&["--depth-mode", "packed10", "--frames", "2"]);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("captures kept raw (10-bit depth): 2"), "{t}");
    // High-resolution IR cannot stream beside depth: the error says how to.
    let (out, t) = run_emulated(&["--video-mode", "ir-1280x1024", "--frames", "2"]);
    assert!(!out.status.success());
    assert!(t.contains("--depth-mode off"), "{t}");
    // Modes belong to a device, not to a recording.
    let out = run_offline("tests/data/desk-sim-5.mcap", &["--video-mode", "uyvy"]);
    assert!(!out.status.success());
    assert!(text(&out).contains("recorded source"), "{}", text(&out));
}

#[test]
fn an_ir_calibration_at_640x488_drives_the_640x480_depth_image_with_the_stated_offset() {
    let dir = tempfile::tempdir().unwrap();
    let ir = dir.path().join("ir_A00366A20113045A.yaml");
    let depth = std::fs::read_to_string(repo("tests/data/ros-depth-camera-info.yaml")).unwrap();
    std::fs::write(&ir, depth.replace("image_height: 480", "image_height: 488")).unwrap();
    let rgb = repo("tests/data/ros-rgb-camera-info.yaml");
    let toml = dir.path().join("kinect.toml");
    let out = kinectd(&[
        "calib",
        "convert",
        ir.to_str().unwrap(),
        rgb.to_str().unwrap(),
        "-o",
        toml.to_str().unwrap(),
    ]);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(
        t.contains("640x488 IR calibration") && t.contains("(u + 5, v + 4)"),
        "{t}"
    );
    let written = std::fs::read_to_string(&toml).unwrap();
    assert!(
        written.contains("height = 480") && written.contains("ir_offset_px = [5.0, 4.0]"),
        "{written}"
    );
    let out = run_offline(
        "emulated",
        &["--calib", toml.to_str().unwrap(), "--frames", "2"],
    );
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("registration: the calibration's pinhole cameras"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_fault_happens_once_even_when_the_device_is_replugged() {
    let (out, t) = run_emulated(&[
        "--fault",
        "depth:3:10:drop",
        "--stall",
        "2:0.2",
        "--unplug-after",
        "6",
        "--replug-after",
        "0.2",
        "--frames",
        "14",
    ]);
    assert_eq!(out.status.code(), Some(3), "{t}");
    assert!(t.contains("captures processed: 14"), "{t}");
    // The replugged device starts counting frames again; the fault and stall are not repeated.
    assert!(t.contains(", 1 dropped; 1 packets lost"), "{t}");
    assert!(t.contains("device reconnections: 1"), "{t}");
    // Each at least its 0.2 s; the replug's gap also holds the time to notice the unplug and
    // to reopen the device, which a loaded machine makes longer.
    let waits: Vec<f64> = t
        .lines()
        .filter_map(|l| l.strip_prefix("  depth stream stalled: waited "))
        .map(|l| l.split(' ').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(
        waits.len(),
        2,
        "the stall and the replug gap, once each: {t}"
    );
    assert!(
        waits.iter().all(|w| (0.2..1.0).contains(w)),
        "{waits:?}: {t}"
    );
}

#[test]
fn faults_that_can_never_happen_and_modes_that_cannot_stream_are_usage_errors() {
    for args in [
        vec!["--fault", "depth:3:999:drop"],
        vec!["--fault", "depth:50:1:drop", "--frames", "5"],
        vec!["--stall", "40:0.1", "--frames", "5"],
        vec!["--video-mode", "off", "--fault", "video:1:1:drop"],
        vec!["--video-mode", "ir-1280x1024"],
        vec!["--depth-mode", "off", "--video-mode", "off"],
    ] {
        let (out, t) = run_emulated(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {t}");
    }
}

#[test]
fn a_calibration_file_with_a_depth_model_keeps_it_on_a_device_and_one_without_takes_the_devices() {
    let (out, t) = run_emulated(&["--calib", "config/calibration.toml", "--frames", "2"]);
    assert!(out.status.success(), "{t}");
    assert!(
        !t.contains("depth model from the device"),
        "the file's own model is kept: {t}"
    );
    let (out, t) = run_emulated(&[
        "--calib",
        "tests/data/ros-depth-camera-info.yaml",
        "--calib",
        "tests/data/ros-rgb-camera-info.yaml",
        "--frames",
        "2",
    ]);
    assert!(out.status.success(), "{t}");
    assert!(
        t.contains("depth model from the device"),
        "cameras-only files: {t}"
    );
}

#[test]
fn ten_bit_and_video_only_recordings_export_what_their_formats_can_hold() {
    let dir = tempfile::tempdir().unwrap();
    let ten = dir.path().join("ten.mcap");
    let (out, t) = run_emulated(&[
        "--depth-mode",
        "packed10",
        "--frames",
        "2",
        "--record",
        ten.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{t}");
    let fake = dir.path().join("fake");
    let out = kinectd(&[
        "export",
        "fakenect",
        ten.to_str().unwrap(),
        "-o",
        fake.to_str().unwrap(),
    ]);
    assert_eq!(
        out.status.code(),
        Some(3),
        "10-bit frames are listed, not written as 11-bit: {}",
        text(&out)
    );
    assert!(
        text(&out).contains("fakenect holds 11-bit disparity"),
        "{}",
        text(&out)
    );
    let colour = dir.path().join("colour.mcap");
    let (out, t) = run_emulated(&[
        "--depth-mode",
        "off",
        "--video-mode",
        "uyvy",
        "--frames",
        "2",
        "--record",
        colour.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{t}");
    let png = dir.path().join("png");
    let out = kinectd(&[
        "export",
        "png",
        colour.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(png.join("rgb-000001.png").is_file());
    let out = run_offline(colour.to_str().unwrap(), &[]);
    assert!(
        text(&out).contains("--depth-mode off holds video alone"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_standard_pgm_with_its_header_on_several_lines_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let pgm = dir.path().join("std.pgm");
    let mut bytes = b"P5\n# written by hand\n640 480\n2047\n".to_vec();
    for _ in 0..640 * 480 {
        bytes.extend_from_slice(&700u16.to_be_bytes());
    }
    std::fs::write(&pgm, bytes).unwrap();
    let (out, t) = run_emulated(&["--emulated-depth", pgm.to_str().unwrap(), "--frames", "1"]);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("valid depth: 100.0 %"), "{t}");
}

#[test]
fn an_emulated_kinect_streams_past_30_captures_until_interrupted() {
    let (code, t) = interrupted_past(&["run", "--no-listen", "--source", "emulated"], 30);
    assert_eq!(code, Some(0), "{t}");
    assert!(
        t.contains("interrupted: stopping and finishing every output"),
        "{t}"
    );
    assert!(captures_processed(&t) > 30, "{t}");
}

#[test]
fn a_fault_past_the_packets_of_a_frame_is_refused_in_plain_words() {
    let (out, t) = run_emulated(&["--frames", "2", "--fault", "depth:0:99999:drop"]);
    assert_eq!(out.status.code(), Some(2), "{t}");
    assert!(
        t.contains(
            "--fault depth:0:99999:drop: there is no packet 99999 of a depth frame, which has "
        ),
        "{t}"
    );
    assert!(!t.contains("Depth"), "{t}");
}

#[test]
fn a_kinect_without_a_firmware_version_is_named_by_its_serial() {
    let (out, t) = run_emulated(&["--personality", "openiss-2017", "--frames", "1"]);
    assert!(out.status.success(), "{t}");
    assert!(
        t.contains("Kinect EMULATED00000001: no firmware version"),
        "{t}"
    );
    assert!(!t.contains("Some("), "{t}");
}

#[test]
fn info_shows_the_devices_zero_plane_to_the_precision_the_device_stores() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("one.mcap");
    let (out, t) = run_emulated(&["--frames", "1", "--record", rec.to_str().unwrap()]);
    assert!(out.status.success(), "{t}");
    let info = text(&kinectd(&["info", rec.to_str().unwrap()]));
    assert!(
        info.contains(
            "depth model: the device's zero plane: emitter 7.5 cm, reference 120 mm, pixel 0.1042 mm, const shift 200"
        ),
        "{info}"
    );
}

#[test]
fn a_stall_or_fault_after_the_unplug_is_refused_as_one_that_never_happens() {
    for planned in [["--stall", "8:0.3"], ["--fault", "depth:9:1:drop"]] {
        let out = run_offline(
            "emulated",
            &[
                "--frames",
                "20",
                "--unplug-after",
                "4",
                "--replug-after",
                "0.1",
                planned[0],
                planned[1],
            ],
        );
        assert_eq!(out.status.code(), Some(2), "{}", text(&out));
        assert!(
            text(&out).contains("never happens: the Kinect is unplugged after 4 frames"),
            "{}",
            text(&out)
        );
    }
}
