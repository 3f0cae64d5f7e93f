//! Recording, replay, recovery, import and export, used the way a user would: through the
//! `kinectd` binary, checked against what went in.

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use kinectd::record::reader::{Item, RecordingReader};

mod common;

use common::{kinectd, replay, repo, run_offline, text};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn digest_line(o: &Output) -> String {
    text(o)
        .lines()
        .find(|l| l.starts_with("output digest:"))
        .unwrap_or_else(|| panic!("no digest in {}", text(o)))
        .to_string()
}

fn messages_on(path: &Path, topic: &str) -> Vec<Vec<u8>> {
    let mut reader = RecordingReader::open(path).unwrap();
    let mut out = Vec::new();
    while let Some(item) = reader.next_item().unwrap() {
        if let Item::Message(m) = item {
            if m.channel.topic == topic {
                out.push(m.data);
            }
        }
    }
    out
}

#[test]
fn replaying_a_recording_gives_the_same_outputs_as_the_live_source() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("box.mcap");
    let scene = "config/scenes/box-on-floor.toml";
    let live = run_offline(scene, &["--frames", "3", "--digest", "--record", s(&rec)]);
    assert!(live.status.success(), "{}", text(&live));
    let replayed = replay(s(&rec), &["--digest"]);
    assert!(replayed.status.success(), "{}", text(&replayed));
    assert_eq!(digest_line(&live), digest_line(&replayed));
    assert!(digest_line(&replayed).contains("over 3 captures"));
}

#[test]
fn replaying_twice_gives_identical_outputs() {
    let first = replay("tests/data/desk-sim-5.mcap", &["--digest"]);
    let second = replay("tests/data/desk-sim-5.mcap", &["--digest"]);
    assert!(first.status.success(), "{}", text(&first));
    assert_eq!(digest_line(&first), digest_line(&second));
}

#[test]
fn re_recording_a_replay_keeps_every_raw_frame_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    let again = dir.path().join("again.mcap");
    let out = replay(
        "tests/data/desk-sim-5.mcap",
        &["--record", s(&again), "--record-products", "all"],
    );
    assert!(out.status.success(), "{}", text(&out));
    let original = repo("tests/data/desk-sim-5.mcap");
    for topic in ["/kinect/depth/raw", "/kinect/video/raw", "/kinect/motor"] {
        let a = messages_on(&original, topic);
        assert_eq!(a.len(), 5, "{topic}");
        assert_eq!(a, messages_on(&again, topic), "{topic}");
    }
    assert_eq!(messages_on(&again, "/kinect/points").len(), 5);
    assert_eq!(messages_on(&again, "/kinect/depth/image").len(), 5);
}

#[test]
fn a_configured_camera_pose_is_recorded_as_a_base_transform() {
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("posed.mcap");
    let out = replay(
        "tests/data/desk-sim-5.mcap",
        &["--record", s(&rec), "--camera-pose", "0.1,-0.2,0.5,0,0,90"],
    );
    assert!(out.status.success(), "{}", text(&out));
    let transforms: Vec<_> = messages_on(&rec, "/tf")
        .iter()
        .map(|m| foxglove::messages::FrameTransform::decode(m.as_slice()).unwrap())
        .collect();
    let base = transforms
        .iter()
        .find(|t| t.parent_frame_id == "base_link")
        .expect("a base_link transform");
    assert_eq!(base.child_frame_id, "camera_link");
    let t = base.translation.as_ref().unwrap();
    assert_eq!((t.x, t.y, t.z), (0.1, -0.2, 0.5));
    let q = base.rotation.as_ref().unwrap();
    let half = std::f64::consts::FRAC_PI_4;
    assert!((q.z - half.sin()).abs() < 1e-12 && (q.w - half.cos()).abs() < 1e-12);
    // Through the tree, a point 1 m straight ahead of the camera (optical z) is 1 m along
    // the camera's x axis, which the 90° yaw turns to the robot's y axis.
    let pose = |t: &foxglove::messages::FrameTransform| {
        let (p, q) = (t.translation.unwrap(), t.rotation.unwrap());
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(p.x, p.y, p.z),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                q.w, q.x, q.y, q.z,
            )),
        )
    };
    let optical = transforms
        .iter()
        .find(|t| t.parent_frame_id == "camera_link")
        .expect("a camera_link transform");
    assert_eq!(optical.child_frame_id, "camera_depth_optical_frame");
    let ahead = pose(base) * pose(optical) * nalgebra::Point3::new(0.0, 0.0, 1.0);
    assert!(
        (ahead - nalgebra::Point3::new(0.1, 0.8, 0.5)).norm() < 1e-9,
        "{ahead}"
    );
    let bad = run_offline(
        "tests/data/desk-sim-5.mcap",
        &["--record", s(&rec), "--camera-pose", "1,2,3"],
    );
    assert!(!bad.status.success());
    assert!(
        text(&bad).contains("X,Y,Z,ROLL,PITCH,YAW"),
        "{}",
        text(&bad)
    );
}

#[test]
fn the_camera_name_names_every_frame_and_a_replay_keeps_it() {
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let (named, replayed) = (dir.path().join("named.mcap"), dir.path().join("again.mcap"));
    let out = replay(
        "tests/data/desk-sim-5.mcap",
        &[
            "--record",
            s(&named),
            "--record-products",
            "all",
            "--camera-name",
            "left_kinect",
            "--camera-pose",
            "0,0,1,0,0,0",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let pairs = |rec: &Path| -> Vec<(String, String)> {
        messages_on(rec, "/tf")
            .iter()
            .map(|m| foxglove::messages::FrameTransform::decode(m.as_slice()).unwrap())
            .map(|t| (t.parent_frame_id, t.child_frame_id))
            .collect()
    };
    let pair = |p: &str, c: &str| (p.to_string(), c.to_string());
    assert_eq!(
        pairs(&named),
        vec![
            pair("left_kinect_link", "left_kinect_depth_optical_frame"),
            pair(
                "left_kinect_depth_optical_frame",
                "left_kinect_rgb_optical_frame"
            ),
            pair("base_link", "left_kinect_link"),
        ]
    );
    let frame_of = |rec: &Path, topic: &str| -> String {
        let m = &messages_on(rec, topic)[0];
        match topic {
            "/kinect/depth/camera_info" => {
                foxglove::messages::CameraCalibration::decode(m.as_slice())
                    .unwrap()
                    .frame_id
            }
            "/kinect/points" => {
                foxglove::messages::PointCloud::decode(m.as_slice())
                    .unwrap()
                    .frame_id
            }
            _ => {
                foxglove::messages::RawImage::decode(m.as_slice())
                    .unwrap()
                    .frame_id
            }
        }
    };
    for (topic, frame) in [
        (
            "/kinect/depth/camera_info",
            "left_kinect_depth_optical_frame",
        ),
        ("/kinect/depth/image", "left_kinect_depth_optical_frame"),
        ("/kinect/points", "left_kinect_depth_optical_frame"),
        ("/kinect/rgb/image", "left_kinect_rgb_optical_frame"),
        (
            "/kinect/depth_registered/image",
            "left_kinect_rgb_optical_frame",
        ),
    ] {
        assert_eq!(frame_of(&named, topic), frame, "{topic}");
    }
    // Replayed without --camera-name: the recording's name, and its header transforms are
    // written anew rather than copied.
    let out = replay(s(&named), &["--record", s(&replayed)]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        frame_of(&replayed, "/kinect/depth/camera_info"),
        "left_kinect_depth_optical_frame"
    );
    assert_eq!(pairs(&replayed).len(), 2, "{:?}", pairs(&replayed));
}

#[test]
fn replay_at_the_recorded_rate_takes_the_recorded_time() {
    // desk-sim-5.mcap spans 4 frame periods (133 ms); at rate 0.5 that is 267 ms.
    let start = Instant::now();
    let out = run_offline("tests/data/desk-sim-5.mcap", &["--rate", "0.5"]);
    let took = start.elapsed();
    assert!(out.status.success(), "{}", text(&out));
    assert!(took >= Duration::from_millis(260), "{took:?}");
    let start = Instant::now();
    replay("tests/data/desk-sim-5.mcap", &[]);
    assert!(start.elapsed() < took, "max is faster than half speed");
}

#[test]
fn a_looped_replay_keeps_the_recorded_rate_across_its_wraps() {
    // 31 captures of the 5-frame recording: 30 frame periods (1.0 s), 6 of them the gaps
    // between one pass's last frame and the next pass's first.
    let start = Instant::now();
    let out = run_offline("tests/data/desk-sim-5.mcap", &["--loop", "--frames", "31"]);
    let took = start.elapsed();
    assert!(out.status.success(), "{}", text(&out));
    assert!(took >= Duration::from_millis(990), "{took:?}");
}

#[test]
fn start_end_and_loop_select_the_captures_replayed() {
    // Frames are 33.4 ms apart; 0.05..0.11 s holds captures 2 and 3 (of 0..4).
    let out = replay(
        "tests/data/desk-sim-5.mcap",
        &["--start", "0.05", "--end", "0.11"],
    );
    assert!(
        text(&out).contains("captures processed: 2 "),
        "{}",
        text(&out)
    );
    let out = replay("tests/data/desk-sim-5.mcap", &["--loop", "--frames", "12"]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(t.contains("captures processed: 12 "), "{t}");
    assert!(t.contains("3 passes"), "{t}");
}

#[test]
fn info_describes_a_recording_in_text_and_json() {
    let out = kinectd(&["info", "tests/data/desk-sim-5.mcap", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["finished"], true);
    assert_eq!(v["depth"]["frames"], 5);
    assert_eq!(v["depth"]["format"], "packed11");
    let fps = v["depth"]["fps"].as_f64().unwrap();
    assert!((fps - 29.97).abs() < 0.05, "{fps}");
    assert_eq!(v["depth"]["sequence_gaps"], 0);
    let channels = v["channels"].as_array().unwrap();
    let gt = channels
        .iter()
        .find(|c| c["topic"] == "/groundtruth/depth")
        .unwrap();
    assert_eq!(gt["messages"], 5);
    assert_eq!(gt["schema"], "foxglove.RawImage");
    let out = kinectd(&["info", "recordings/openiss-depthonly.mcap"]);
    let t = text(&out);
    assert!(t.contains("state: finished"), "{t}");
    assert!(t.contains("depth: 5 frames 640x480 unpacked11"), "{t}");
    assert!(t.contains("/kinect/motor"), "{t}");
}

/// The name a recording has while it is being written.
fn partial(rec: &Path) -> std::path::PathBuf {
    let mut name = rec.file_name().unwrap().to_os_string();
    name.push(".partial");
    rec.with_file_name(name)
}

/// Starts recording an endless scene to `rec` (its output captured when `capture`) and
/// returns once the file being written (`REC.partial` until it is finished) holds `bytes`.
fn start_recording(rec: &Path, capture: bool, bytes: u64) -> Child {
    let output = || {
        if capture {
            Stdio::piped()
        } else {
            Stdio::null()
        }
    };
    let child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--no-listen",
            "--source",
            "config/scenes/plane-1m.toml",
            "--frames",
            "100000",
            "--record",
            s(rec),
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(output())
        .stderr(output())
        .spawn()
        .unwrap();
    let mut child = child;
    let deadline = Instant::now() + Duration::from_secs(120);
    while std::fs::metadata(partial(rec))
        .map(|m| m.len())
        .unwrap_or(0)
        < bytes
    {
        if Instant::now() >= deadline {
            // A failed test must not leave an endless recording running.
            let _ = child.kill();
            let _ = child.wait();
            panic!("the recording did not grow");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child
}

#[test]
fn a_recording_killed_mid_stream_is_recovered_and_replays() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("cut.mcap");
    // Several 4 MiB chunks, then SIGKILL (Child::kill sends SIGKILL on Unix).
    let mut child = start_recording(&rec, false, 3_000_000);
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        !rec.exists(),
        "an unfinished recording never takes the final name"
    );
    let rec = partial(&rec);
    let info = kinectd(&["info", s(&rec)]);
    assert_eq!(info.status.code(), Some(3), "{}", text(&info));
    assert!(text(&info).contains("cut off"), "{}", text(&info));
    let fixed = dir.path().join("fixed.mcap");
    let out = kinectd(&["recover", s(&rec), "-o", s(&fixed)]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("input ended:"), "{}", text(&out));
    // Every depth frame in the recovered file is complete and replays; none is lost twice.
    let depth = messages_on(&fixed, "/kinect/depth/raw");
    assert!(depth.len() >= 2, "{} frames recovered", depth.len());
    let out = replay(s(&fixed), &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains(&format!("captures processed: {} ", depth.len())),
        "{}",
        text(&out)
    );
    let out = kinectd(&["info", s(&fixed)]);
    assert!(text(&out).contains("state: finished"), "{}", text(&out));
}

#[test]
fn ctrl_c_finishes_the_recording_properly() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("stopped.mcap");
    let child = start_recording(&rec, true, 1_000_000);
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let out = child.wait_with_output().unwrap();
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("interrupted"), "{t}");
    let info = kinectd(&["info", s(&rec), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(v["finished"], true, "{}", text(&info));
    let processed: u64 = t
        .lines()
        .find_map(|l| l.strip_prefix("captures processed: "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert_eq!(
        v["depth"]["frames"], processed,
        "every processed capture is recorded"
    );
}

#[test]
fn hostile_recordings_get_clear_errors_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(repo("recordings/openiss-depthonly.mcap")).unwrap();
    let mut cases: Vec<(String, Vec<u8>)> = vec![
        ("empty".into(), Vec::new()),
        (
            "garbage".into(),
            (0..5000u32).map(|i| (i * 131 % 251) as u8).collect(),
        ),
        ("magic only".into(), good[..8].to_vec()),
    ];
    for cut in [
        9,
        100,
        1000,
        good.len() / 3,
        good.len() / 2,
        good.len() - 10,
    ] {
        cases.push((format!("cut at {cut}"), good[..cut].to_vec()));
    }
    for (k, at) in [100usize, 700, 5000, good.len() / 2, good.len() - 100]
        .iter()
        .enumerate()
    {
        let mut bad = good.clone();
        bad[*at] ^= 0x20 << (k % 3);
        cases.push((format!("bit flip at {at}"), bad));
    }
    for (name, bytes) in &cases {
        let path = dir.path().join("hostile.mcap");
        std::fs::write(&path, bytes).unwrap();
        for args in [
            vec!["info", s(&path)],
            vec!["run", "--no-listen", "--source", s(&path), "--rate", "max"],
            vec![
                "recover",
                s(&path),
                "-o",
                s(&dir.path().join("out.mcap")),
                "--force",
            ],
        ] {
            let out = kinectd(&args);
            let t = text(&out);
            assert!(!t.contains("panicked"), "{name}: {args:?}: {t}");
            assert_ne!(out.status.code(), Some(101), "{name}: {t}");
            if !out.status.success() {
                assert!(
                    t.contains("hostile.mcap"),
                    "{name}: the error names the file: {t}"
                );
            }
        }
    }
}

#[test]
fn the_reader_survives_thousands_of_mutations() {
    let good = std::fs::read(repo("recordings/openiss-depthonly.mcap")).unwrap();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let (mut clean, mut errors) = (0, 0);
    for _ in 0..300 {
        let mut bytes = good[..(next() as usize % good.len()).max(8)].to_vec();
        for _ in 0..(next() % 4) {
            let at = next() as usize % bytes.len();
            bytes[at] = next() as u8;
        }
        let mut reader = RecordingReader::from_reader(
            Path::new("mutated.mcap"),
            Box::new(std::io::Cursor::new(bytes)),
        );
        loop {
            match reader.next_item() {
                Ok(Some(_)) => {}
                Ok(None) => {
                    clean += 1;
                    break;
                }
                Err(e) => {
                    assert!(e.to_string().contains("mutated.mcap"));
                    errors += 1;
                    break;
                }
            }
        }
    }
    assert_eq!(clean + errors, 300);
    assert!(errors > 250, "mutations are detected: {errors} errors");
}

#[test]
fn fakenect_import_then_export_gives_the_folder_back_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    // A fakenect folder as fakenect-record writes it (files in time order): from the
    // simulator, plus a real depth frame appended after the last one.
    let folder = dir.path().join("in");
    let out = kinectd(&[
        "sim",
        "config/scenes/desk.toml",
        "--frames",
        "3",
        "-o",
        s(&folder),
        "--without-ground-truth",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let real = "openiss-d-1513096835.219278-2320228015.pgm";
    let real_name = "d-1700000000.100000-2320228015.pgm";
    std::fs::copy(repo("tests/data").join(real), folder.join(real_name)).unwrap();
    let index = folder.join("INDEX.txt");
    let mut text_index = std::fs::read_to_string(&index).unwrap();
    text_index.push_str(real_name);
    text_index.push('\n');
    std::fs::write(&index, &text_index).unwrap();

    let rec = dir.path().join("imported.mcap");
    let out = kinectd(&["import", "fakenect", s(&folder), "-o", s(&rec)]);
    assert!(out.status.success(), "{}", text(&out));
    let back = dir.path().join("back");
    let out = kinectd(&["export", "fakenect", s(&rec), "-o", s(&back)]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        std::fs::read_to_string(back.join("INDEX.txt")).unwrap(),
        text_index
    );
    for name in text_index.lines() {
        assert_eq!(
            std::fs::read(folder.join(name)).unwrap(),
            std::fs::read(back.join(name)).unwrap(),
            "{name}"
        );
    }
}

#[test]
fn tum_import_pairs_by_time_scales_depth_and_keeps_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let tum = dir.path().join("rgbd_dataset_freiburg1_xyz");
    std::fs::create_dir_all(tum.join("depth")).unwrap();
    std::fs::create_dir_all(tum.join("rgb")).unwrap();
    // Two depth images of 4x3 pixels; the first has an RGB 5 ms away, the second none.
    let depth_png = |path: &Path, value: u16| {
        let mut e = png::Encoder::new(std::fs::File::create(path).unwrap(), 640, 480);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Sixteen);
        let data: Vec<u8> = (0..640 * 480).flat_map(|_| value.to_be_bytes()).collect();
        e.write_header().unwrap().write_image_data(&data).unwrap();
    };
    depth_png(&tum.join("depth/1.000.png"), 10_000); // 2.0 m
    depth_png(&tum.join("depth/2.000.png"), 0); // no data
    let mut e = png::Encoder::new(
        std::fs::File::create(tum.join("rgb/1.005.png")).unwrap(),
        640,
        480,
    );
    e.set_color(png::ColorType::Rgb);
    e.set_depth(png::BitDepth::Eight);
    e.write_header()
        .unwrap()
        .write_image_data(&vec![200u8; 640 * 480 * 3])
        .unwrap();
    std::fs::write(
        tum.join("depth.txt"),
        "# depth\n1.000 depth/1.000.png\n2.000 depth/2.000.png\n",
    )
    .unwrap();
    std::fs::write(tum.join("rgb.txt"), "# rgb\n1.005 rgb/1.005.png\n").unwrap();
    std::fs::write(
        tum.join("groundtruth.txt"),
        "# t tx ty tz qx qy qz qw\n1.0 0.1 0.2 0.3 0 0 0 1\n1.5 0.2 0.2 0.3 0 0 0.7071068 0.7071068\n",
    )
    .unwrap();
    let rec = dir.path().join("tum.mcap");
    let out = kinectd(&["import", "tum", s(&tum), "-o", s(&rec)]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("freiburg1"), "{}", text(&out));
    assert_eq!(
        messages_on(&rec, "/tf").len(),
        4,
        "link→depth, depth→rgb, and the two poses"
    );
    assert_eq!(messages_on(&rec, "/kinect/video/raw").len(), 1);
    let out = replay(s(&rec), &[]);
    let t = text(&out);
    assert!(t.contains("captures processed: 2 (1 with colour)"), "{t}");
    // 2.0 m everywhere in the first, nothing in the second: half the pixels on average.
    assert!(t.contains("valid depth: 50.0 %"), "{t}");
    let png_dir = dir.path().join("png");
    let out = kinectd(&["export", "png", s(&rec), "--frame", "0", "-o", s(&png_dir)]);
    assert!(out.status.success(), "{}", text(&out));
    let decoder = png::Decoder::new(std::fs::File::open(png_dir.join("depth-000000.png")).unwrap());
    let mut r = decoder.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    r.next_frame(&mut buf).unwrap();
    assert_eq!(u16::from_be_bytes([buf[0], buf[1]]), 2000, "millimetres");
}

#[test]
fn ply_export_writes_the_valid_points_of_a_capture() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("cloud.ply");
    let out = kinectd(&[
        "export",
        "ply",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "2",
        "-o",
        s(&ply),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let bytes = std::fs::read(&ply).unwrap();
    let (header, records) = common::ply_parts(&bytes);
    let count: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(count > 250_000, "{count}");
    assert_eq!(records.len(), count * 16, "x y z float, r g b a uchar");
    // Every point lies in front of the camera within the scene (the wall is at 3.5 m).
    for rec in records.chunks_exact(16).step_by(97) {
        let z = f32::from_le_bytes(rec[8..12].try_into().unwrap());
        assert!(z > 0.3 && z < 3.6, "{z}");
    }
    assert!(
        header.contains("comment depth camera 640x480 fx "),
        "{header}"
    );
    let out = kinectd(&[
        "export",
        "ply",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "9",
        "-o",
        s(&ply),
        "--force",
    ]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("there is no capture 9"),
        "{}",
        text(&out)
    );
}

#[test]
fn nyu_import_uses_the_toolbox_calibration() {
    let out = kinectd(&["info", "recordings/nyu-basement.mcap"]);
    let t = text(&out);
    assert!(t.contains("NYU Depth V2 toolbox"), "{t}");
    let out = run_offline("recordings/nyu-basement.mcap", &[]);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(t.contains("captures processed: 1 (1 with colour)"), "{t}");
}

/// The official Python reader (PyPI `mcap` + `mcap-protobuf-support`), installed by .ci/run.
/// Without it the test says so and passes, unless KINECTD_REQUIRE_PYMCAP=1.
#[test]
fn the_official_python_mcap_reader_decodes_every_message() {
    let probe = Command::new("python3")
        .args(["-c", "import mcap, mcap_protobuf"])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        assert!(
            std::env::var("KINECTD_REQUIRE_PYMCAP").is_err(),
            "python3 with mcap and mcap-protobuf-support is required"
        );
        eprintln!("skipped: python3 mcap / mcap-protobuf-support not installed");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    let out = replay(
        "tests/data/desk-sim-5.mcap",
        &["--record", s(&full), "--record-products", "all"],
    );
    assert!(out.status.success(), "{}", text(&out));
    for (file, frames) in [
        (full.clone(), 5),
        (repo("tests/data/desk-sim-5.mcap"), 5),
        (repo("recordings/openiss-depthonly.mcap"), 5),
        (repo("recordings/nyu-basement.mcap"), 1),
    ] {
        let out = Command::new("python3")
            .arg(repo("tests/python/read_mcap.py"))
            .arg(&file)
            .arg(frames.to_string())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}: {}", file.display(), text(&out));
        if file == full {
            let t = text(&out);
            // /tf: camera_link → depth optical, depth → RGB optical.
            for topic in ["/kinect/points 5", "/kinect/rgb/image 5", "/tf 2"] {
                assert!(t.contains(topic), "{topic}: {t}");
            }
        }
    }
}

/// libfreenect's own fakenect library plays a folder kinectd exported and returns the frames
/// we wrote. Needs gcc and Debian's libfreenect; without them the test says so and passes,
/// unless KINECTD_REQUIRE_LIBFREENECT=1.
#[test]
fn libfreenect_fakenect_plays_an_exported_recording() {
    let fakenect_lib = Path::new("/usr/lib/x86_64-linux-gnu/fakenect");
    let dir = tempfile::tempdir().unwrap();
    let exe = dir.path().join("lf_harness");
    let built = Command::new("gcc")
        .arg("-O1")
        .arg("-o")
        .arg(&exe)
        .arg(repo("usbshim/tests/lf_harness.c"))
        .arg("-lfreenect")
        .output();
    if !fakenect_lib.is_dir() || !built.as_ref().is_ok_and(|o| o.status.success()) {
        assert!(
            std::env::var("KINECTD_REQUIRE_LIBFREENECT").is_err(),
            "libfreenect (fakenect) and gcc are required: {built:?}"
        );
        eprintln!("skipped: no libfreenect fakenect library or gcc");
        return;
    }
    let folder = dir.path().join("exported");
    let out = kinectd(&[
        "export",
        "fakenect",
        "tests/data/desk-sim-5.mcap",
        "-o",
        s(&folder),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let captured = dir.path().join("captured");
    std::fs::create_dir(&captured).unwrap();
    let out = Command::new(&exe)
        .arg(&captured)
        .arg("5")
        .arg("rgb")
        .arg("camera")
        .env("FAKENECT_PATH", &folder)
        .env("LD_LIBRARY_PATH", fakenect_lib)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("frames depth 5 video 5"),
        "{}",
        text(&out)
    );
    let index = kinectd::fakenect::read_index(&folder).unwrap();
    let depth: Vec<_> = index
        .iter()
        .filter(|e| e.kind == kinectd::fakenect::EntryKind::Depth)
        .collect();
    let rgb: Vec<_> = index
        .iter()
        .filter(|e| e.kind == kinectd::fakenect::EntryKind::Rgb)
        .collect();
    for (i, e) in depth.iter().enumerate() {
        let (_, _, ours) = kinectd::fakenect::read_depth(&folder.join(&e.file_name)).unwrap();
        let theirs = std::fs::read(captured.join(format!("depth-{i}.raw"))).unwrap();
        let theirs: Vec<u16> = theirs
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        assert_eq!(ours, theirs, "depth frame {i}");
    }
    for (i, e) in rgb.iter().enumerate() {
        let (_, _, ours) = kinectd::fakenect::read_rgb(&folder.join(&e.file_name)).unwrap();
        let theirs = std::fs::read(captured.join(format!("rgb-{i}.raw"))).unwrap();
        assert_eq!(ours, theirs, "RGB frame {i}");
    }
    // The exported raw disparity is the recorded packed payload, unpacked.
    let recorded = messages_on(&repo("tests/data/desk-sim-5.mcap"), "/kinect/depth/raw");
    let first = <kinectd::channels::schema::RawFrameMessage as prost::Message>::decode(
        recorded[0].as_slice(),
    )
    .unwrap();
    let mut unpacked = vec![0u16; 640 * 480];
    kinectd::process::raw::unpack_11bit(&first.payload, &mut unpacked).unwrap();
    let (_, _, exported) =
        kinectd::fakenect::read_depth(&folder.join(&depth[0].file_name)).unwrap();
    assert_eq!(unpacked, exported);
}

#[test]
fn a_scene_source_records_the_true_depth_of_every_capture() {
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("scene.mcap");
    let out = run_offline(
        "config/scenes/plane-1m.toml",
        &["--frames", "4", "--record", s(&rec)],
    );
    assert!(out.status.success(), "{}", text(&out));
    let info = kinectd(&["info", s(&rec), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    let messages = |topic: &str| {
        v["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("no {topic} in {v}"))["messages"]
            .clone()
    };
    assert_eq!(messages("/groundtruth/depth"), 4, "{v}");
    assert_eq!(messages("/kinect/depth/raw"), 4, "{v}");
    // The wall 1 m ahead, exactly, at the image's centre.
    for m in messages_on(&rec, "/groundtruth/depth") {
        let image = foxglove::messages::RawImage::decode(m.as_slice()).unwrap();
        assert_eq!(
            (image.encoding.as_str(), image.width, image.height),
            ("32FC1", 640, 480)
        );
        let at = (240 * 640 + 320) * 4;
        let z = f32::from_le_bytes(image.data[at..at + 4].try_into().unwrap());
        assert!((z - 1.0).abs() < 1e-4, "{z}");
    }
}

#[test]
fn the_bundled_sample_is_seconds_of_a_moving_scene_that_loops() {
    use prost::Message;
    let sample = repo("recordings/desk-sim.mcap");
    let info = kinectd(&["info", s(&sample), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(v["depth"]["frames"], 75, "{v}");
    assert!(v["duration_s"].as_f64().unwrap() > 2.4, "{v}");
    // Its ball rises: the true depth of the first and last captures differ where it was.
    let truth = messages_on(&sample, "/groundtruth/depth");
    let depth = |m: &[u8]| foxglove::messages::RawImage::decode(m).unwrap().data;
    let (first, last) = (depth(&truth[0]), depth(&truth[truth.len() - 1]));
    let moved = first
        .chunks_exact(4)
        .zip(last.chunks_exact(4))
        .filter(|(a, b)| {
            let z = |c: &[u8]| f32::from_le_bytes(c.try_into().unwrap());
            (z(a) - z(b)).abs() > 0.01 || z(a).is_nan() != z(b).is_nan()
        })
        .count();
    assert!((5_000..60_000).contains(&moved), "{moved} pixels moved");
    // The README's first command, for more captures than one pass holds.
    let out = run_offline(
        "recordings/desk-sim.mcap",
        &["--loop", "--rate", "max", "--frames", "100"],
    );
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("captures processed: 100 "),
        "{}",
        text(&out)
    );
}

#[test]
fn a_recording_of_a_looped_replay_counts_its_loop_restarts_not_timing_gaps() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("looped.mcap");
    // desk-sim-5.mcap holds 5 captures: 12 take three passes.
    let out = run_offline(
        "tests/data/desk-sim-5.mcap",
        &[
            "--loop",
            "--rate",
            "max",
            "--frames",
            "12",
            "--record",
            s(&rec),
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let info = text(&kinectd(&["info", s(&rec)]));
    assert!(
        info.contains(
            "loop restarts: 2 (a looped replay started again; not counted as timing gaps)"
        ),
        "{info}"
    );
    let depth = info.lines().find(|l| l.starts_with("depth: ")).unwrap();
    assert!(depth.contains("depth: 12 frames"), "{depth}");
    assert!(depth.contains(", 0 timing gaps,"), "{depth}");
}

#[test]
fn recovering_a_cut_off_file_counts_its_whole_records_apart_from_the_cut_one() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("long.mcap");
    let out = run_offline(
        "recordings/desk-sim.mcap",
        &[
            "--loop",
            "--rate",
            "max",
            "--frames",
            "20",
            "--record",
            s(&rec),
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let bytes = std::fs::read(&rec).unwrap();
    let cut = dir.path().join("cut.mcap");
    let kept = bytes.len() * 3 / 4;
    std::fs::write(&cut, &bytes[..kept]).unwrap();
    let info = text(&kinectd(&["info", s(&cut)]));
    assert!(
        info.contains(&format!(
            "ends after {kept} bytes in the middle of a record"
        )),
        "{info}"
    );
    let out = kinectd(&["recover", s(&cut), "-o", s(&dir.path().join("fixed.mcap"))]);
    assert!(out.status.success(), "{}", text(&out));
    let said = text(&out);
    let whole: usize = said
        .split(" bytes in whole records")
        .next()
        .and_then(|l| l.rsplit('(').next())
        .and_then(|l| l.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of bytes in whole records: {said}"));
    assert!(
        said.contains(&format!(
            "({whole} of {kept} bytes in whole records; the last {} are a record cut off, left out)",
            kept - whole
        )),
        "{said}"
    );
    assert!(whole < kept, "{said}");
    assert!(
        info.contains(&format!(
            "({whole} bytes in whole records, then {} bytes of the cut one;",
            kept - whole
        )),
        "info and recover agree: {info}"
    );
}

/// The recordings in `dir` (finished or not), by name; not the segments' list.
fn segments_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|name| !name.ends_with(".segments"))
        .collect();
    names.sort();
    names
}

/// Records the bundled 75-capture sample as fast as it replays, into `dir/take.mcap`
/// with `segmenting` options.
fn record_segments(dir: &Path, segmenting: &[&str]) -> Output {
    let out = dir.join("take.mcap");
    let mut args = vec![
        "run",
        "--no-listen",
        "--source",
        "recordings/desk-sim.mcap",
        "--rate",
        "max",
        "--record",
        s(&out),
    ];
    args.extend_from_slice(segmenting);
    kinectd(&args)
}

#[test]
fn a_segmented_recording_is_whole_files_that_together_hold_every_raw_frame() {
    let dir = tempfile::tempdir().unwrap();
    let run = record_segments(dir.path(), &["--record-segment-seconds", "1"]);
    assert!(run.status.success(), "{}", text(&run));
    let names = segments_in(dir.path());
    assert_eq!(
        names,
        ["take-0001.mcap", "take-0002.mcap", "take-0003.mcap"],
        "2.5 s of captures: {}",
        text(&run)
    );
    let mut depth = Vec::new();
    for name in &names {
        let path = dir.path().join(name);
        // Each is a recording of its own: calibration first, then its frames.
        assert_eq!(messages_on(&path, "/kinect/calibration/applied").len(), 1);
        let replay = run_offline(s(&path), &[]);
        assert!(replay.status.success(), "{name}: {}", text(&replay));
        depth.extend(messages_on(&path, "/kinect/depth/raw"));
    }
    let original = messages_on(&repo("recordings/desk-sim.mcap"), "/kinect/depth/raw");
    assert_eq!(depth.len(), original.len());
    assert!(depth == original, "every raw frame once, in order");
}

#[test]
fn segments_end_at_their_size_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let run = record_segments(dir.path(), &["--record-segment-size", "2"]);
    assert!(run.status.success(), "{}", text(&run));
    let names = segments_in(dir.path());
    assert!(names.len() >= 3, "a 6 MB recording: {names:?}");
    for name in &names[..names.len() - 1] {
        let bytes = std::fs::metadata(dir.path().join(name)).unwrap().len();
        // A segment ends at the first capture past its size (chunks reach the disk whole).
        assert!((2_000_000..4_000_000).contains(&bytes), "{name}: {bytes}");
    }
}

#[test]
fn record_keep_leaves_the_newest_segments_and_numbers_go_on_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let keep = ["--record-segment-seconds", "1", "--record-keep", "2"];
    let first = record_segments(dir.path(), &keep);
    assert!(first.status.success(), "{}", text(&first));
    assert!(
        text(&first).contains("segments removed by --record-keep: 1"),
        "{}",
        text(&first)
    );
    assert_eq!(
        segments_in(dir.path()),
        ["take-0002.mcap", "take-0003.mcap"]
    );
    let again = record_segments(dir.path(), &keep);
    assert!(again.status.success(), "{}", text(&again));
    assert_eq!(
        segments_in(dir.path()),
        ["take-0005.mcap", "take-0006.mcap"]
    );
}

#[test]
fn record_keep_never_removes_the_segment_being_replayed() {
    let dir = tempfile::tempdir().unwrap();
    let made = record_segments(dir.path(), &["--record-segment-seconds", "1"]);
    assert!(made.status.success(), "{}", text(&made));
    let input = dir.path().join("take-0001.mcap");
    let out = dir.path().join("take.mcap");
    let run = replay(
        s(&input),
        &[
            "--record",
            s(&out),
            "--record-segment-seconds",
            "1",
            "--record-keep",
            "1",
        ],
    );
    assert!(run.status.success(), "{}", text(&run));
    assert!(input.exists(), "{:?}", segments_in(dir.path()));
}

#[test]
fn segment_options_without_a_recording_to_split_are_refused() {
    let run = run_offline(
        "tests/data/desk-sim-5.mcap",
        &["--record-segment-seconds", "10"],
    );
    assert_eq!(run.status.code(), Some(2), "{}", text(&run));
    assert!(
        text(&run).contains("give --record OUT.mcap"),
        "{}",
        text(&run)
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("take.mcap");
    let run = run_offline(
        "tests/data/desk-sim-5.mcap",
        &["--record", s(&out), "--record-keep", "3"],
    );
    assert_eq!(run.status.code(), Some(2), "{}", text(&run));
    assert!(
        text(&run).contains("--record-segment-size"),
        "{}",
        text(&run)
    );
}

#[test]
fn segments_are_numbered_past_an_unfinished_one_and_never_remove_files_they_did_not_write() {
    let dir = tempfile::tempdir().unwrap();
    // What a run killed mid-segment leaves, and a client's recording named like a segment.
    std::fs::write(dir.path().join("take-0003.mcap.partial"), b"cut off").unwrap();
    std::fs::copy(
        repo("tests/data/desk-sim-5.mcap"),
        dir.path().join("take-0001.mcap"),
    )
    .unwrap();
    let keep = ["--record-segment-seconds", "1", "--record-keep", "1"];
    let run = record_segments(dir.path(), &keep);
    assert!(run.status.success(), "{}", text(&run));
    assert!(
        text(&run).contains("take-0003.mcap.partial: an unfinished segment"),
        "{}",
        text(&run)
    );
    let names = segments_in(dir.path());
    assert_eq!(
        names,
        ["take-0001.mcap", "take-0003.mcap.partial", "take-0006.mcap"],
        "{}",
        text(&run)
    );
    let listed = std::fs::read_to_string(dir.path().join("take.segments")).unwrap();
    assert_eq!(listed, "take-0006.mcap\n");
}
