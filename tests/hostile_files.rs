//! Hostile and damaged files through the `kinectd` binary: each class gets a clear error (or
//! a counted drop) within bounded memory and time, never a panic, a hang or a 40 GB
//! allocation.

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use kinectd::calib::KinectCalibration;
use kinectd::channels::header::RecordingHeader;
use kinectd::output::{OutputKind, PendingOutput};
use kinectd::record::writer::{Recorder, RecorderOptions};
use kinectd::source::FrameSource;

mod common;

use common::{replay, repo, text};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// What a run of `kinectd ARGS` left: its output and the most memory it held (kB).
struct Measured {
    output: std::process::Output,
    peak_kb: i64,
    took: Duration,
}

/// The address space a measured run may use: a claimed length that is merely reserved (and
/// so never shows in resident memory) still fails under it.
const ADDRESS_SPACE_LIMIT: u64 = 3 << 30;

/// Runs `kinectd ARGS`, killed after 30 s, within [`ADDRESS_SPACE_LIMIT`], and measures its
/// own peak resident memory.
fn measured(args: &[&str]) -> Measured {
    use std::io::Read;
    use std::os::unix::process::{CommandExt, ExitStatusExt};
    let started = Instant::now();
    let mut command = Command::new(env!("CARGO_BIN_EXE_kinectd"));
    // SAFETY: the closure runs in the forked child before exec and calls only setrlimit,
    // which is async-signal-safe; it allocates nothing.
    unsafe {
        command.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: ADDRESS_SPACE_LIMIT,
                rlim_max: ADDRESS_SPACE_LIMIT,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let mut child = command
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id() as i32;
    let read = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            let _ = pipe.read_to_end(&mut bytes);
            bytes
        })
    };
    let stdout = read(Box::new(child.stdout.take().unwrap()));
    let stderr = read(Box::new(child.stderr.take().unwrap()));
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watched = Arc::clone(&done);
    std::thread::spawn(move || {
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline {
            if watched.load(std::sync::atomic::Ordering::SeqCst) {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
    });
    // wait4 reports this child's own peak memory (getrusage would give the largest of every
    // child the test process has waited for, other tests' among them).
    let mut status = 0;
    // SAFETY: wait4 writes only the status and the rusage struct it is given; `pid` is our
    // child, which std never waits for (the Child is dropped without wait).
    let usage = unsafe {
        let mut usage: libc::rusage = std::mem::zeroed();
        let waited = libc::wait4(pid, &mut status, 0, &mut usage);
        assert_eq!(waited, pid, "wait4 failed");
        usage
    };
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    drop(child);
    Measured {
        output: std::process::Output {
            status: std::process::ExitStatus::from_raw(status),
            stdout: stdout.join().unwrap(),
            stderr: stderr.join().unwrap(),
        },
        peak_kb: usage.ru_maxrss,
        took: started.elapsed(),
    }
}

/// The output is a clear error or a counted drop: exit 1 or 3, no panic, no signal.
fn assert_clear_failure(m: &Measured, what: &str) {
    let t = text(&m.output);
    assert!(!t.contains("panicked"), "{what}: {t}");
    assert!(
        matches!(m.output.status.code(), Some(1) | Some(3)),
        "{what}: status {:?}: {t}",
        m.output.status
    );
    assert!(
        m.took < Duration::from_secs(25),
        "{what}: took {:?}",
        m.took
    );
}

fn default_toml() -> String {
    kinectd::calib::files::to_toml(&KinectCalibration::kinect_v1_default())
}

#[test]
fn calibration_sizes_that_are_no_sensor_mode_are_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    for width in ["4000000000", "100000", "641"] {
        let path = dir.path().join(format!("w{width}.toml"));
        std::fs::write(
            &path,
            default_toml().replacen("width = 640", &format!("width = {width}"), 1),
        )
        .unwrap();
        for args in [
            vec!["calib", "show", s(&path)],
            vec![
                "run",
                "--no-listen",
                "--source",
                "tests/data/desk-sim-5.mcap",
                "--rate",
                "max",
                "--calib",
                s(&path),
            ],
        ] {
            let m = measured(&args);
            assert_clear_failure(&m, width);
            let t = text(&m.output);
            assert!(t.contains("not a Kinect v1 image size"), "{width}: {t}");
            assert!(t.contains(s(&path)), "the error names the file: {t}");
            assert!(m.peak_kb < 400_000, "{width}: {} kB", m.peak_kb);
        }
    }
}

/// Writes a recording of two synthetic captures whose header carries `calibration`.
fn recording_with_calibration(path: &Path, calibration: &KinectCalibration) {
    let mut source =
        kinectd::source::sim::SimSource::open(&repo("config/scenes/plane-1m.toml"), None, 2)
            .unwrap();
    let header = RecordingHeader::new("test", calibration, None);
    let pending = PendingOutput::plan(path, OutputKind::File, &[], false, None).unwrap();
    let mut rec = Recorder::create(pending, &header, &RecorderOptions::default(), false).unwrap();
    while let Some(capture) = source.next_capture().unwrap() {
        rec.record(&capture, Default::default());
    }
    rec.finish().unwrap();
}

#[test]
fn a_recording_with_an_unusable_calibration_is_refused_not_replayed_with_the_default() {
    let dir = tempfile::tempdir().unwrap();
    let mut nan = KinectCalibration::kinect_v1_default();
    nan.depth_to_rgb.translation.vector.x = f64::NAN;
    let mut wide = KinectCalibration::kinect_v1_default();
    wide.rgb_camera.width = 100_000;
    for (name, calib) in [("nan", nan), ("wide", wide)] {
        let path = dir.path().join(format!("{name}.mcap"));
        recording_with_calibration(&path, &calib);
        let m = measured(&["run", "--no-listen", "--source", s(&path), "--rate", "max"]);
        assert_clear_failure(&m, name);
        let t = text(&m.output);
        assert!(
            t.contains("calibration recorded in the file is unusable"),
            "{name}: {t}"
        );
        assert!(t.contains("--calib"), "{name}: says how to go on: {t}");
        // With a calibration of the user's, the frames replay.
        let m = measured(&[
            "run",
            "--no-listen",
            "--source",
            s(&path),
            "--rate",
            "max",
            "--calib",
            "config/calibration.toml",
        ]);
        assert!(m.output.status.success(), "{name}: {}", text(&m.output));
    }
}

#[test]
fn fakenect_names_with_impossible_times_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    for time in ["inf", "1e20", "-5", "nan"] {
        let folder = dir.path().join(format!("t{time}"));
        std::fs::create_dir(&folder).unwrap();
        let name = format!("d-{time}-2002155.pgm");
        std::fs::write(folder.join("INDEX.txt"), format!("{name}\n")).unwrap();
        let mut pgm = b"P5 640 480 65535\n".to_vec();
        pgm.resize(pgm.len() + 640 * 480 * 2, 0);
        std::fs::write(folder.join(&name), pgm).unwrap();
        let out = dir.path().join(format!("t{time}.mcap"));
        let m = measured(&["import", "fakenect", s(&folder), "-o", s(&out)]);
        assert_clear_failure(&m, time);
        assert!(
            text(&m.output).contains("is not a fakenect file name"),
            "{time}: {}",
            text(&m.output)
        );
    }
}

#[test]
fn deeply_nested_yaml_is_an_error_not_a_stack_overflow() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("deep.yml");
    let depth = 30_000;
    let mut yaml = String::from("%YAML:1.0\nM1: ");
    yaml.push_str(&"[".repeat(depth));
    yaml.push_str(&"]".repeat(depth));
    yaml.push('\n');
    std::fs::write(&path, yaml).unwrap();
    let m = measured(&["calib", "show", s(&path)]);
    assert_clear_failure(&m, "deep yaml");
    assert!(
        text(&m.output).contains("nested more than"),
        "{}",
        text(&m.output)
    );
}

/// An MCAP file: magic, a header record, then `records`.
fn mcap_with(records: &[u8]) -> Vec<u8> {
    let mut bytes = b"\x89MCAP0\r\n".to_vec();
    bytes.push(0x01);
    bytes.extend_from_slice(&8u64.to_le_bytes());
    bytes.extend_from_slice(&[0; 8]);
    bytes.extend_from_slice(records);
    bytes
}

fn chunk_record(uncompressed_size: u64, compression: &str, data: &[u8]) -> Vec<u8> {
    let mut body = Vec::new();
    body.extend_from_slice(&0u64.to_le_bytes());
    body.extend_from_slice(&0u64.to_le_bytes());
    body.extend_from_slice(&uncompressed_size.to_le_bytes());
    body.extend_from_slice(&0u32.to_le_bytes());
    body.extend_from_slice(&(compression.len() as u32).to_le_bytes());
    body.extend_from_slice(compression.as_bytes());
    body.extend_from_slice(&(data.len() as u64).to_le_bytes());
    body.extend_from_slice(data);
    let mut record = vec![0x06];
    record.extend_from_slice(&(body.len() as u64).to_le_bytes());
    record.extend_from_slice(&body);
    record
}

#[test]
fn a_tiny_mcap_claiming_a_huge_record_costs_no_memory() {
    let dir = tempfile::tempdir().unwrap();
    // A record that claims 60 MB (under every limit) in a file of 100 bytes.
    let mut claim = vec![0x0C];
    claim.extend_from_slice(&60_000_000u64.to_le_bytes());
    claim.extend_from_slice(&[0; 64]);
    let path = dir.path().join("claim.mcap");
    std::fs::write(&path, mcap_with(&claim)).unwrap();
    for args in [
        vec!["info", s(&path)],
        vec!["run", "--no-listen", "--source", s(&path)],
        vec!["recover", s(&path), "-o", s(&dir.path().join("out.mcap"))],
    ] {
        let m = measured(&args);
        assert_clear_failure(&m, &format!("{args:?}"));
        assert!(m.peak_kb < 40_000, "{args:?}: {} kB", m.peak_kb);
    }
}

#[test]
fn a_field_length_claiming_more_than_its_record_costs_no_memory() {
    // A schema record of 25 bytes whose name claims 4 GB (found by the mcap_reader fuzzer:
    // the MCAP parser reserves a string's claimed length before reading it).
    let mut body = 1u16.to_le_bytes().to_vec();
    body.extend_from_slice(&u32::MAX.to_le_bytes());
    body.extend_from_slice(b"name-and-more-bytes");
    let mut record = vec![0x03];
    record.extend_from_slice(&(body.len() as u64).to_le_bytes());
    record.extend_from_slice(&body);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("claim.mcap");
    std::fs::write(&path, mcap_with(&record)).unwrap();
    let m = measured(&["info", s(&path)]);
    assert_clear_failure(&m, "string claim");
    assert!(m.peak_kb < 100_000, "{} kB", m.peak_kb);
}

#[test]
fn a_zstd_bomb_is_refused_by_its_claimed_size() {
    let dir = tempfile::tempdir().unwrap();
    // Under the old 256 MiB record limit, over today's 64 MiB.
    let size = 200_000_000usize;
    let zeros = vec![0u8; size];
    let bomb = zstd::bulk::compress(&zeros, 3).unwrap();
    drop(zeros);
    let path = dir.path().join("bomb.mcap");
    std::fs::write(&path, mcap_with(&chunk_record(size as u64, "zstd", &bomb))).unwrap();
    let m = measured(&["info", s(&path)]);
    assert_clear_failure(&m, "bomb");
    assert!(m.peak_kb < 200_000, "{} kB", m.peak_kb);
    assert!(text(&m.output).contains("bomb.mcap"), "{}", text(&m.output));
}

#[test]
fn frame_files_that_are_devices_fifos_or_oversized_are_refused_without_hanging() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("rec");
    std::fs::create_dir(&folder).unwrap();
    let mut pgm = b"P5 640 480 65535\n".to_vec();
    pgm.resize(pgm.len() + 640 * 480 * 2, 0);
    std::fs::write(folder.join("d-1.000000-1.pgm"), &pgm).unwrap();
    std::os::unix::fs::symlink("/dev/zero", folder.join("d-1.100000-2.pgm")).unwrap();
    let fifo = folder.join("a-1.200000-3.dump");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let mut huge = pgm.clone();
    huge.resize(20 << 20, 7);
    std::fs::write(folder.join("d-1.300000-4.pgm"), huge).unwrap();
    std::fs::write(
        folder.join("INDEX.txt"),
        "d-1.000000-1.pgm\nd-1.100000-2.pgm\na-1.200000-3.dump\nd-1.300000-4.pgm\n",
    )
    .unwrap();
    let out = dir.path().join("out.mcap");
    let m = measured(&["import", "fakenect", s(&folder), "-o", s(&out)]);
    assert_clear_failure(&m, "fakenect");
    let t = text(&m.output);
    assert!(t.contains("imported 1 captures"), "{t}");
    assert_eq!(t.matches("not a regular file").count(), 2, "{t}");
    assert!(t.contains("more than such a file can hold"), "{t}");
    assert!(m.peak_kb < 200_000, "{} kB", m.peak_kb);

    // A TUM list that is a FIFO.
    let tum = dir.path().join("rgbd_dataset_freiburg1_fifo");
    std::fs::create_dir(&tum).unwrap();
    assert!(Command::new("mkfifo")
        .arg(tum.join("depth.txt"))
        .status()
        .unwrap()
        .success());
    std::fs::write(tum.join("rgb.txt"), "").unwrap();
    let m = measured(&[
        "import",
        "tum",
        s(&tum),
        "-o",
        s(&dir.path().join("t.mcap")),
    ]);
    assert_clear_failure(&m, "tum fifo");
    assert!(
        text(&m.output).contains("not a regular file"),
        "{}",
        text(&m.output)
    );
}

/// A PNG whose header claims `width`×`height`, with a valid CRC and a token IDAT.
fn png_claiming(width: u32, height: u32) -> Vec<u8> {
    fn crc(bytes: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in bytes {
            c ^= u32::from(b);
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc(&body).to_be_bytes());
    }
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[16, 0, 0, 0, 0]);
    chunk(&mut png, b"IHDR", &ihdr);
    chunk(
        &mut png,
        b"IDAT",
        &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    );
    chunk(&mut png, b"IEND", &[]);
    png
}

#[test]
fn a_png_claiming_a_giant_image_is_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let tum = dir.path().join("rgbd_dataset_freiburg1_giant");
    std::fs::create_dir_all(tum.join("depth")).unwrap();
    std::fs::write(tum.join("depth/1.0.png"), png_claiming(65535, 65535)).unwrap();
    std::fs::write(tum.join("depth.txt"), "1.0 depth/1.0.png\n").unwrap();
    std::fs::write(tum.join("rgb.txt"), "").unwrap();
    let m = measured(&[
        "import",
        "tum",
        s(&tum),
        "-o",
        s(&dir.path().join("g.mcap")),
    ]);
    assert_clear_failure(&m, "giant png");
    assert!(
        text(&m.output).contains("65535x65535 is not a Kinect v1 image size"),
        "{}",
        text(&m.output)
    );
    assert!(m.peak_kb < 200_000, "{} kB", m.peak_kb);
}

#[test]
fn non_finite_calibration_and_scene_values_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let calib = dir.path().join("nan.toml");
    let toml = default_toml();
    let at = toml.find("translation_m = [").unwrap() + "translation_m = [".len();
    let mut bad = toml.clone();
    bad.insert_str(at, "nan, ");
    let end = bad[at..].find(']').unwrap() + at;
    let first_comma = bad[at..end].rfind(',').unwrap() + at;
    bad.replace_range(first_comma..end, "");
    std::fs::write(&calib, &bad).unwrap();
    let m = measured(&["calib", "show", s(&calib)]);
    assert_clear_failure(&m, "nan calibration");
    assert!(
        text(&m.output).contains("depth_to_rgb"),
        "{}",
        text(&m.output)
    );

    let scene = std::fs::read_to_string(repo("config/scenes/plane-1m.toml")).unwrap();
    let path = dir.path().join("nan-scene.toml");
    assert!(!scene.contains("[camera]"));
    let scene = format!("{scene}\n[camera]\nposition = [nan, 0.0, 0.0]\n");
    std::fs::write(&path, scene).unwrap();
    let m = measured(&[
        "sim",
        s(&path),
        "--frames",
        "1",
        "-o",
        s(&dir.path().join("o")),
    ]);
    assert_clear_failure(&m, "nan scene");
    assert!(text(&m.output).contains("camera"), "{}", text(&m.output));
}

fn write_depth_image_recording(path: &Path, metres: f32) {
    use foxglove::Encode;
    let file = std::fs::File::create(path).unwrap();
    let mut w = mcap::WriteOptions::new().create(file).unwrap();
    let schema = foxglove::messages::RawImage::get_schema().unwrap();
    let schema_id = w
        .add_schema(&schema.name, &schema.encoding, &schema.data)
        .unwrap();
    let channel = w
        .add_channel(
            schema_id,
            kinectd::channels::schema::TOPIC_DEPTH_IMAGE,
            "protobuf",
            &Default::default(),
        )
        .unwrap();
    let mut data = Vec::new();
    for k in 0..640 * 480 {
        let z: f32 = if k % 2 == 0 { metres } else { 1.5 };
        data.extend_from_slice(&z.to_le_bytes());
    }
    let image = foxglove::messages::RawImage {
        timestamp: None,
        frame_id: "camera_depth_optical_frame".into(),
        width: 640,
        height: 480,
        encoding: "32FC1".into(),
        step: 640 * 4,
        data: data.into(),
    };
    let mut buf = Vec::new();
    image.encode(&mut buf).unwrap();
    for n in 0..2u64 {
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: n as u32,
                log_time: 1_000_000_000 + n * 33_000_000,
                publish_time: 0,
            },
            &buf,
        )
        .unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn absurd_metric_depth_is_no_depth() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("absurd.mcap");
    write_depth_image_recording(&path, 3e38);
    let ply = dir.path().join("absurd.ply");
    let out = common::kinectd(&["export", "ply", s(&path), "-o", s(&ply)]);
    assert!(out.status.success(), "{}", text(&out));
    let bytes = std::fs::read(&ply).unwrap();
    let (_, points) = common::ply_parts(&bytes);
    assert_eq!(
        points.len() / 16,
        640 * 480 / 2,
        "only the 1.5 m pixels are points"
    );
    for p in points.chunks_exact(16) {
        let z = f32::from_le_bytes(p[8..12].try_into().unwrap());
        assert!((z - 1.5).abs() < 1e-6, "{z}");
    }
}

#[test]
fn a_frame_of_an_unexpected_mode_is_counted_and_the_replay_goes_on() {
    use kinectd::frame::{Capture, DepthFormat, DepthMode, RawDepthFrame, Resolution};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("mixed.mcap");
    let mut source =
        kinectd::source::sim::SimSource::open(&repo("config/scenes/plane-1m.toml"), None, 3)
            .unwrap();
    let header = RecordingHeader::new("test", source.calibration(), None);
    let pending = PendingOutput::plan(&path, OutputKind::File, &[], false, None).unwrap();
    let mut rec = Recorder::create(pending, &header, &RecorderOptions::default(), false).unwrap();
    let mut n = 0;
    while let Some(capture) = source.next_capture().unwrap() {
        rec.record(&capture, Default::default());
        if n == 0 {
            // A frame of the IR image's size between the first and second depth frames.
            let mut info = capture.depth.info.clone();
            info.host_wall += Duration::from_millis(10);
            info.sequence = 100;
            let odd = RawDepthFrame {
                mode: DepthMode {
                    resolution: Resolution {
                        width: 640,
                        height: 488,
                    },
                    format: DepthFormat::Packed11,
                    fps: 30,
                },
                payload: vec![0; 640 * 488 * 11 / 8],
                info,
            };
            rec.record(&Capture::new(Arc::new(odd), None), Default::default());
        }
        n += 1;
    }
    rec.finish().unwrap();
    let out = replay(s(&path), &[]);
    let t = text(&out);
    assert_eq!(out.status.code(), Some(3), "{t}");
    assert!(t.contains("captures processed: 3 "), "{t}");
    assert!(t.contains("not processed: 1"), "{t}");
    assert!(t.contains("640x488"), "{t}");
    let png = dir.path().join("png");
    let out = common::kinectd(&["export", "png", s(&path), "-o", s(&png)]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(text(&out).contains("wrote 3 captures"), "{}", text(&out));
}
