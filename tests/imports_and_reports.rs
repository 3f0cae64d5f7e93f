//! Imports and reports that tell the truth: which camera a TUM import used and why, JPEG
//! colour and accelerometer readings kept, the device record of a fakenect folder kept, byte
//! order and index order recognised, real skews, looped re-recordings in time order, and
//! reports a program can read.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use kinectd::record::reader::{Item, RecordingReader};

mod common;

use common::{kinectd, replay, repo, run_offline, text};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Real Kinect data bundled with the tests (provenance in tests/data/README.md).
fn data(p: &str) -> PathBuf {
    repo("tests/data").join(p)
}

fn log_times(path: &Path, topic: &str) -> Vec<u64> {
    let mut reader = RecordingReader::open(path).unwrap();
    let mut out = Vec::new();
    while let Some(item) = reader.next_item().unwrap() {
        if let Item::Message(m) = item {
            if m.channel.topic == topic {
                out.push(m.log_time);
            }
        }
    }
    out
}

/// A one-frame TUM sequence folder at `dir` (a 16-bit depth PNG and an RGB PNG).
fn tiny_tum(dir: &Path) {
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    let write = |path: PathBuf, colour: png::ColorType, depth: png::BitDepth, data: &[u8]| {
        let mut e = png::Encoder::new(std::fs::File::create(path).unwrap(), 640, 480);
        e.set_color(colour);
        e.set_depth(depth);
        e.write_header().unwrap().write_image_data(data).unwrap();
    };
    write(
        dir.join("depth/1.000.png"),
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &[0x27, 0x10].repeat(640 * 480),
    );
    write(
        dir.join("rgb/1.004.png"),
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &[90u8; 640 * 480 * 3],
    );
    std::fs::write(dir.join("depth.txt"), "1.000 depth/1.000.png\n").unwrap();
    std::fs::write(dir.join("rgb.txt"), "1.004 rgb/1.004.png\n").unwrap();
}

#[test]
fn a_tum_camera_is_named_by_the_sequence_folder_not_its_parents() {
    let dir = tempfile::tempdir().unwrap();
    let seq = dir
        .path()
        .join("fr1-experiments/rgbd_dataset_freiburg3_long_office");
    tiny_tum(&seq);
    let out = kinectd(&[
        "import",
        "tum",
        s(&seq),
        "-o",
        s(&dir.path().join("a.mcap")),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("published freiburg3 intrinsics (named by the folder"),
        "{}",
        text(&out)
    );

    let unknown = dir.path().join("my-desk-scan");
    tiny_tum(&unknown);
    let out = kinectd(&[
        "import",
        "tum",
        s(&unknown),
        "-o",
        s(&dir.path().join("b.mcap")),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(t.contains("ROS OpenNI default intrinsics"), "{t}");
    assert!(t.contains("names no TUM camera"), "{t}");
    assert!(!t.contains("TUM RGB-D published"), "{t}");

    let out = kinectd(&[
        "import",
        "tum",
        s(&unknown),
        "-o",
        s(&dir.path().join("c.mcap")),
        "--camera",
        "fr2",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("freiburg2 intrinsics (chosen with --camera"),
        "{}",
        text(&out)
    );
}

#[test]
fn tum_import_keeps_jpeg_colour_and_the_accelerometer() {
    let dir = tempfile::tempdir().unwrap();
    // fr3/cabinet keyframes, whose colour is JPEG, as a TUM sequence folder.
    let seq = dir.path().join("rgbd_dataset_freiburg3_cabinet");
    std::fs::create_dir_all(seq.join("rgb")).unwrap();
    std::fs::create_dir_all(seq.join("depth")).unwrap();
    let cab = data("tum-fr3-cabinet-1");
    for k in 0..2 {
        std::fs::copy(
            cab.join("0000_rgb_raw.jpg"),
            seq.join(format!("rgb/{k}.jpg")),
        )
        .unwrap();
        std::fs::copy(
            cab.join("0000_depth_raw.png"),
            seq.join(format!("depth/{k}.png")),
        )
        .unwrap();
    }
    std::fs::write(seq.join("rgb.txt"), "1.000 rgb/0.jpg\n2.000 rgb/1.jpg\n").unwrap();
    std::fs::write(
        seq.join("depth.txt"),
        "1.001 depth/0.png\n2.001 depth/1.png\n",
    )
    .unwrap();
    let rec = dir.path().join("cab.mcap");
    let out = kinectd(&["import", "tum", s(&seq), "-o", s(&rec)]);
    assert!(out.status.success(), "{}", text(&out));
    let out = replay(s(&rec), &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("captures processed: 2 (2 with colour)"),
        "{}",
        text(&out)
    );

    let rpy = dir.path().join("rpy.mcap");
    let out = kinectd(&["import", "tum", s(&data("tum-fr1-rpy-2")), "-o", s(&rpy)]);
    assert!(out.status.success(), "{}", text(&out));
    let lines = std::fs::read_to_string(data("tum-fr1-rpy-2/accelerometer.txt"))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .count();
    assert_eq!(log_times(&rpy, "/kinect/motor").len(), lines);
}

#[test]
fn a_tum_replay_reports_the_real_skew_between_its_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rpy.mcap");
    let out = kinectd(&["import", "tum", s(&data("tum-fr1-rpy-2")), "-o", s(&rec)]);
    assert!(out.status.success(), "{}", text(&out));
    let out = replay(s(&rec), &[]);
    let t = text(&out);
    let line = t
        .lines()
        .find(|l| l.starts_with("depth→colour skew"))
        .unwrap();
    let ms: f64 = line.split_whitespace().nth(3).unwrap().parse().unwrap();
    // The pairs' own timestamps (rgb.txt minus depth.txt) are 4–15 ms apart.
    assert!(ms.abs() > 1.0 && ms.abs() < 20.0, "{line}");
    assert!(line.contains("host times"), "{line}");
}

#[test]
fn fakenect_import_keeps_the_folders_device_record() {
    let dir = tempfile::tempdir().unwrap();
    // One real frame of the OpenISS recording with its device.json, as fakenect keeps them.
    let folder = dir.path().join("openiss");
    std::fs::create_dir(&folder).unwrap();
    let frame = "openiss-d-1513096835.219278-2320228015.pgm";
    let name = frame.strip_prefix("openiss-").unwrap();
    std::fs::copy(data(frame), folder.join(name)).unwrap();
    std::fs::copy(data("openiss-device.json"), folder.join("device.json")).unwrap();
    std::fs::write(folder.join("INDEX.txt"), format!("{name}\n")).unwrap();
    let rec = dir.path().join("oi.mcap");
    let out = kinectd(&["import", "fakenect", s(&folder), "-o", s(&rec)]);
    assert!(out.status.success(), "{}", text(&out));
    let info = kinectd(&["info", s(&rec), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&info.stdout).unwrap();
    assert_eq!(v["device"]["const_shift"], "200", "{}", text(&info));
    assert!(v["device"]["zero_plane"]
        .as_str()
        .unwrap()
        .contains("reference 120 mm"));
}

#[test]
fn a_big_endian_pgm_is_read_in_its_own_order() {
    let dir = tempfile::tempdir().unwrap();
    let original = data("openiss-depthonly-2");
    let swapped = dir.path().join("be");
    std::fs::create_dir(&swapped).unwrap();
    for entry in std::fs::read_dir(&original).unwrap() {
        let path = entry.unwrap().path();
        let mut bytes = std::fs::read(&path).unwrap();
        if path.extension().is_some_and(|e| e == "pgm") {
            let header = bytes.iter().position(|&b| b == b'\n').unwrap() + 1;
            for pair in bytes[header..].chunks_exact_mut(2) {
                pair.swap(0, 1);
            }
        }
        std::fs::write(swapped.join(path.file_name().unwrap()), bytes).unwrap();
    }
    let digest = |folder: &Path| {
        let out = run_offline(s(folder), &["--digest"]);
        assert!(out.status.success(), "{}", text(&out));
        let t = text(&out);
        (
            t.lines()
                .find(|l| l.starts_with("output digest"))
                .unwrap()
                .to_string(),
            t,
        )
    };
    let (a, _) = digest(&original);
    let (b, report) = digest(&swapped);
    assert_eq!(a, b, "the same frames in either byte order");
    assert!(report.contains("2 depth files were big-endian"), "{report}");
}

#[test]
fn repeated_and_out_of_order_index_entries_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let original = data("openiss-depthonly-2");
    let copy = dir.path().join("dup");
    std::fs::create_dir(&copy).unwrap();
    for entry in std::fs::read_dir(&original).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, copy.join(path.file_name().unwrap())).unwrap();
    }
    let index = std::fs::read_to_string(copy.join("INDEX.txt")).unwrap();
    let mut lines: Vec<&str> = index.lines().collect();
    let first_depth = *lines.iter().find(|l| l.starts_with("d-")).unwrap();
    lines.push(first_depth);
    lines.swap(1, 2);
    std::fs::write(copy.join("INDEX.txt"), lines.join("\n")).unwrap();
    let out = run_offline(s(&copy), &[]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(3), "{t}");
    assert!(t.contains("a second time"), "{t}");
    assert!(
        t.contains("earlier than the one of their kind before them"),
        "{t}"
    );
    assert!(t.contains("captures processed: 2 "), "{t}");
}

#[test]
fn a_looped_re_recording_keeps_time_order_ground_truth_and_transforms() {
    let dir = tempfile::tempdir().unwrap();
    let sim = dir.path().join("sim.mcap");
    let out = kinectd(&[
        "sim",
        "config/scenes/box-on-floor.toml",
        "--frames",
        "4",
        "--format",
        "mcap",
        "-o",
        s(&sim),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let again = dir.path().join("again.mcap");
    let out = replay(
        s(&sim),
        &["--loop", "--frames", "10", "--record", s(&again)],
    );
    assert!(out.status.success(), "{}", text(&out));
    let depth = log_times(&again, "/kinect/depth/raw");
    assert_eq!(depth.len(), 10);
    assert!(depth.windows(2).all(|w| w[0] < w[1]), "{depth:?}");
    let truth = log_times(&again, "/groundtruth/depth");
    assert_eq!(truth.len(), 10, "ground truth of every replayed capture");

    let tum = dir.path().join("xyz.mcap");
    let out = kinectd(&["import", "tum", s(&data("tum-fr1-rpy-2")), "-o", s(&tum)]);
    assert!(out.status.success(), "{}", text(&out));
    let poses = log_times(&tum, "/tf").len();
    let tum_again = dir.path().join("xyz-again.mcap");
    let out = replay(s(&tum), &["--record", s(&tum_again)]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(
        log_times(&tum_again, "/tf").len(),
        poses,
        "ground-truth poses kept"
    );
}

#[test]
fn info_json_gives_the_calibration_as_fields() {
    let out = kinectd(&["info", "tests/data/desk-sim-5.mcap", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &v["calibration"];
    assert!(c["depth_camera"]["fx"].as_f64().unwrap() > 500.0, "{c}");
    assert_eq!(c["rgb_camera"]["width"], 640);
    assert_eq!(c["depth_model"]["kind"], "reciprocal");
}

#[test]
fn sim_reports_the_coverage_the_sensor_delivered_in_both_formats() {
    let dir = tempfile::tempdir().unwrap();
    let coverage = |args: &[&str]| {
        let out = kinectd(args);
        assert!(out.status.success(), "{}", text(&out));
        let t = text(&out);
        let at = t.find(" % valid depth").unwrap();
        t[..at].rsplit('(').next().unwrap().to_string()
    };
    let a = coverage(&[
        "sim",
        "config/scenes/box-on-floor.toml",
        "--frames",
        "2",
        "-o",
        s(&dir.path().join("f")),
    ]);
    let b = coverage(&[
        "sim",
        "config/scenes/box-on-floor.toml",
        "--frames",
        "2",
        "--format",
        "mcap",
        "-o",
        s(&dir.path().join("m.mcap")),
    ]);
    assert_eq!(a, b);
}

#[test]
fn a_closed_standard_output_is_not_a_panic() {
    let out = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "{} info tests/data/desk-sim-5.mcap | head -1; {} calib show config/calibration.toml | head -1",
            env!("CARGO_BIN_EXE_kinectd"),
            env!("CARGO_BIN_EXE_kinectd")
        ))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .output()
        .unwrap();
    assert!(
        !String::from_utf8_lossy(&out.stderr).contains("panicked"),
        "{}",
        text(&out)
    );
}

#[test]
fn an_error_is_said_once() {
    let out = kinectd(&["calib", "show", "no-such-file.yaml"]);
    assert!(!out.status.success());
    assert_eq!(
        text(&out).matches("No such file").count(),
        1,
        "{}",
        text(&out)
    );
}

#[test]
fn the_depth_model_prints_as_a_formula() {
    let out = kinectd(&["calib", "show", "config/calibration.toml"]);
    let t = text(&out);
    assert!(t.contains("depth model: reciprocal: z = 1 / ("), "{t}");
    assert!(!t.contains("Reciprocal {"), "{t}");
}

#[test]
fn meaningless_ranges_are_refused() {
    for args in [
        vec![
            "run",
            "--no-listen",
            "--source",
            "tests/data/desk-sim-5.mcap",
            "--frames",
            "0",
        ],
        vec![
            "sim",
            "config/scenes/desk.toml",
            "--frames",
            "0",
            "-o",
            "/tmp/never",
        ],
        vec![
            "run",
            "--no-listen",
            "--source",
            "tests/data/desk-sim-5.mcap",
            "--start",
            "2",
            "--end",
            "1",
        ],
        vec![
            "run",
            "--no-listen",
            "--source",
            "tests/data/desk-sim-5.mcap",
            "--start",
            "100",
        ],
    ] {
        let out = kinectd(&args);
        assert!(!out.status.success(), "{args:?}: {}", text(&out));
        assert!(!text(&out).contains("panicked"), "{args:?}");
    }
    let out = run_offline("tests/data/desk-sim-5.mcap", &["--start", "100"]);
    assert!(
        text(&out).contains("past the recording's end"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_dataset_given_as_a_source_points_at_import() {
    let out = run_offline(s(&data("tum-fr1-rpy-2")), &[]);
    assert!(!out.status.success());
    assert!(text(&out).contains("kinectd import tum"), "{}", text(&out));
    let out = run_offline("recordings/typo.mcap", &[]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(t.contains(".mcap") && t.contains("kinectd import"), "{t}");
}

#[test]
fn an_organized_ply_holds_every_pixel_with_its_index() {
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("org.ply");
    let out = kinectd(&[
        "export",
        "ply",
        "tests/data/desk-sim-5.mcap",
        "--organized",
        "-o",
        s(&ply),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let bytes = std::fs::read(&ply).unwrap();
    let (header, records) = common::ply_parts(&bytes);
    assert!(header.contains("element vertex 307200"), "{header}");
    assert!(header.contains("property ushort u"), "{header}");
    assert_eq!(records.len(), 307200 * 20);
    for k in [0usize, 639, 640, 307199] {
        let r = &records[k * 20..k * 20 + 20];
        let u = u16::from_le_bytes([r[16], r[17]]) as usize;
        let v = u16::from_le_bytes([r[18], r[19]]) as usize;
        assert_eq!((u, v), (k % 640, k / 640));
    }
}

#[test]
fn an_nyu_dump_in_standard_byte_order_is_recognised() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("basement");
    std::fs::create_dir(&folder).unwrap();
    let mut pgm = std::fs::read(data("nyu-raw-depth.pgm")).unwrap();
    let header = pgm.iter().position(|&b| b == b'\n').unwrap() + 1;
    for pair in pgm[header..].chunks_exact_mut(2) {
        pair.swap(0, 1);
    }
    std::fs::write(folder.join("frame-0001.pgm"), pgm).unwrap();
    let mut ppm = b"P6 640 480 255\n".to_vec();
    ppm.resize(ppm.len() + 640 * 480 * 3, 90);
    std::fs::write(folder.join("frame-0001.ppm"), ppm).unwrap();
    let out = kinectd(&[
        "import",
        "nyu",
        s(&folder),
        "-o",
        s(&dir.path().join("n.mcap")),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("1 depth files were big-endian"),
        "{}",
        text(&out)
    );
}
