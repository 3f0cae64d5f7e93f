//! The real libfreenect (Debian's `libfreenect-dev`, unmodified) against kinectd's emulated
//! Kinect through the libusb stand-in: it opens the device with the real device's init
//! replies, streams, and delivers exactly the frames the emulator sent; tilt requests reach
//! the emulated motor and its accelerometer reading comes back.
//!
//! Needs gcc and libfreenect-dev. Without them the test says so and passes, unless
//! `KINECTD_REQUIRE_LIBFREENECT=1` (CI sets it), where their absence is a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

use kinectd::calib::KinectCalibration;
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;
use kinectd::usb::emulator::Personality;

const FRAMES: usize = 4;

fn shim_path() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let target =
        std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| dir.join("target"), PathBuf::from);
    let profile = if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    };
    // `cargo test` builds this package's library into deps/ before running its tests (only
    // `cargo build` copies it up a level).
    let built = target
        .join(profile)
        .join("deps")
        .join("libkinectd_usbshim.so");
    if built.exists() {
        built
    } else {
        target.join(profile).join("libkinectd_usbshim.so")
    }
}

fn harness(out: &Path) -> Option<PathBuf> {
    let required = std::env::var("KINECTD_REQUIRE_LIBFREENECT").is_ok_and(|v| v == "1");
    if !Path::new("/usr/include/libfreenect.h").exists() {
        assert!(
            !required,
            "libfreenect-dev is not installed (apt-get install libfreenect-dev)"
        );
        eprintln!("SKIPPED: libfreenect-dev not installed (apt-get install libfreenect-dev)");
        return None;
    }
    let exe = out.join("lf_harness");
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lf_harness.c");
    let status = Command::new("gcc")
        .args(["-O1", "-Wall", "-o"])
        .arg(&exe)
        .arg(&source)
        .arg("-lfreenect")
        .status()
        .expect("gcc runs");
    assert!(status.success(), "the libfreenect harness does not compile");
    Some(exe)
}

fn desk_scene() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/desk.toml")
}

/// The harness reports that libfreenect delivered every depth frame asked for.
fn assert_all_depth_frames(stdout: &str) {
    assert!(
        stdout.contains(&format!("frames depth {FRAMES}")),
        "{stdout}"
    );
}

fn scene_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/scenes/box-on-floor.toml")
}

/// Runs the harness against the shim with the default personality; returns its stdout.
fn run_harness(exe: &Path, out: &Path, scene: &Path, mode: &str) -> String {
    run_harness_as(exe, out, scene, mode, "xbox-1414-2010")
}

/// Runs the harness against the shim emulating `personality`.
fn run_harness_as(exe: &Path, out: &Path, scene: &Path, mode: &str, personality: &str) -> String {
    run_harness_with(exe, out, scene, mode, personality, "")
}

/// The same, with packets dropped (`KINECTD_SHIM_DROP`).
fn run_harness_with(
    exe: &Path,
    out: &Path,
    scene: &Path,
    mode: &str,
    personality: &str,
    drop: &str,
) -> String {
    let camera_only = !personality.starts_with("xbox-1414-2010") || personality.contains('+');
    let shim = shim_path();
    assert!(shim.exists(), "{} not built", shim.display());
    let output = Command::new(exe)
        .arg(out)
        .arg(FRAMES.to_string())
        .arg(mode)
        .args(camera_only.then_some("camera"))
        .env("LD_PRELOAD", &shim)
        .env("KINECTD_SHIM_PERSONALITY", personality)
        .env("KINECTD_SHIM_DROP", drop)
        .env("KINECTD_SHIM_SCENE", scene)
        .env("KINECTD_SHIM_LOG", out.join("motor.log"))
        .output()
        .expect("harness runs");
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "harness failed: {stdout}\n{stderr}"
    );
    stdout
}

/// The scene the emulator renders, with the personality's own depth model.
fn renderer(scene: &Path) -> (Renderer, KinectCalibration) {
    renderer_as(scene, "xbox-1414-2010")
}

fn renderer_as(scene: &Path, personality: &str) -> (Renderer, KinectCalibration) {
    let scene = Scene::load(scene).unwrap();
    let mut calib = KinectCalibration::kinect_v1_default();
    calib.depth_model = Personality::by_name(personality)
        .unwrap()
        .device_calibration()
        .unwrap()
        .depth_model();
    (Renderer::new(&scene, &calib).unwrap(), calib)
}

#[test]
fn kinectd_device_depth_model_equals_libfreenect_depth_mm_within_a_millimetre() {
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let desk = desk_scene();
    let stdout = run_harness(&exe, dir.path(), &desk, "mm");
    assert_all_depth_frames(&stdout);
    let (renderer, calib) = renderer(&desk);
    let lut = calib.depth_model.lut(calib.depth_range).unwrap();
    let (mut agree, mut worst, mut only_libfreenect, mut neither) = (0usize, 0f64, 0usize, 0usize);
    for k in 0..FRAMES {
        let raw = renderer.render(k as u64).raw_depth;
        let bytes = std::fs::read(dir.path().join(format!("depth-{k}.raw"))).unwrap();
        for (r, b) in raw.iter().zip(bytes.chunks_exact(2)) {
            let theirs = u16::from_le_bytes([b[0], b[1]]);
            let ours = lut.metres(*r);
            match (theirs, ours.is_finite()) {
                (0, false) => neither += 1,
                (0, true) => panic!("raw {r}: libfreenect says no data, kinectd {ours} m"),
                (mm, true) => {
                    worst = worst.max((f64::from(ours) * 1000.0 - f64::from(mm)).abs());
                    agree += 1;
                }
                (mm, false) => {
                    // Only outside kinectd's trusted range (0.3–10 m).
                    let z = calib
                        .depth_model
                        .metres(*r)
                        .map_or(f64::NAN, |z| z * 1000.0);
                    assert!(
                        !(300.0..=10_000.0).contains(&z),
                        "raw {r}: libfreenect {mm} mm, kinectd none"
                    );
                    only_libfreenect += 1;
                }
            }
        }
    }
    eprintln!("DEPTH_MM: {agree} pixels agree (worst {worst:.3} mm), {neither} no data in both, {only_libfreenect} only in libfreenect");
    assert!(agree > FRAMES * 250_000, "{agree}");
    assert!(worst < 1.0, "worst difference {worst} mm");
}

#[test]
fn libfreenect_streams_the_emulated_kinect_bit_for_bit_and_drives_its_motor() {
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let stdout = run_harness(&exe, dir.path(), &scene_path(), "11bit");
    assert!(stdout.contains("devices 1"), "{stdout}");
    assert!(
        stdout.contains(&format!("frames depth {FRAMES} video {FRAMES}")),
        "{stdout}"
    );
    // freenect_set_tilt_degs(10) → the motor reports 10° and gravity tilted by 10°.
    assert!(stdout.contains("tilt 10.0 accel 0 807 -142"), "{stdout}");
    // The requests on the wire: tilt in half-degrees (0x31, 20), LED red (0x06, 2).
    let log = std::fs::read_to_string(dir.path().join("motor.log")).unwrap();
    assert!(log.contains("motor request 0x31 value 20"), "{log}");
    assert!(log.contains("motor request 0x06 value 2"), "{log}");

    let (renderer, _) = renderer(&scene_path());
    for k in 0..FRAMES {
        let frame = renderer.render(k as u64);
        let depth = std::fs::read(dir.path().join(format!("depth-{k}.raw"))).unwrap();
        let expected: Vec<u8> = frame
            .raw_depth
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        assert!(
            depth == expected,
            "depth frame {k} differs from what the emulator sent"
        );
        let bayer = std::fs::read(dir.path().join(format!("bayer-{k}.raw"))).unwrap();
        assert!(
            bayer == frame.bayer,
            "video frame {k} differs from what the emulator sent"
        );
    }
}

#[test]
fn kinectd_device_table_registration_reproduces_libfreenect_depth_registered() {
    use kinectd::calib::device_registration::{DeviceRegistration, LIBFREENECT_RGB_DISTANCE_CM};
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let desk = desk_scene();
    let stdout = run_harness(&exe, dir.path(), &desk, "registered");
    assert_all_depth_frames(&stdout);
    let (renderer, _) = renderer(&desk);
    let device = Personality::xbox_1414_2010().device_calibration().unwrap();
    let registration = DeviceRegistration::new(&device, Some(LIBFREENECT_RGB_DISTANCE_CM));
    let mut ours = vec![0u16; 640 * 480];
    let (mut same, mut total, mut filled) = (0usize, 0usize, 0usize);
    for k in 0..FRAMES {
        registration.register(&renderer.render(k as u64).raw_depth, &mut ours);
        let bytes = std::fs::read(dir.path().join(format!("depth-{k}.raw"))).unwrap();
        for (o, b) in ours.iter().zip(bytes.chunks_exact(2)) {
            let theirs = u16::from_le_bytes([b[0], b[1]]);
            same += usize::from(*o == theirs);
            filled += usize::from(theirs != 0);
            total += 1;
        }
    }
    eprintln!(
        "DEPTH_REGISTERED: {same} of {total} pixels identical ({:.4} %), {filled} registered",
        100.0 * same as f64 / total as f64
    );
    assert!(filled > FRAMES * 200_000, "{filled}");
    assert_eq!(same, total, "registered depth differs from libfreenect's");
}

#[test]
fn libfreenect_opens_every_personality_and_model_and_streams_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    for personality in ["openiss-2017", "xbox-1414-2010+1473", "openiss-2017+k4w"] {
        let out = dir.path().join(personality);
        std::fs::create_dir(&out).unwrap();
        let stdout = run_harness_as(&exe, &out, &scene_path(), "11bit", personality);
        assert!(stdout.contains("devices 1"), "{personality}: {stdout}");
        assert!(
            stdout.contains(&format!("frames depth {FRAMES} video {FRAMES}")),
            "{personality}: {stdout}"
        );
        let (renderer, _) = renderer_as(&scene_path(), personality);
        for k in 0..FRAMES {
            let frame = renderer.render(k as u64);
            let depth = std::fs::read(out.join(format!("depth-{k}.raw"))).unwrap();
            let expected: Vec<u8> = frame
                .raw_depth
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect();
            assert!(depth == expected, "{personality}: depth frame {k} differs");
        }
    }
}

#[test]
fn device_table_registration_matches_libfreenect_for_the_second_device_too() {
    use kinectd::calib::device_registration::{DeviceRegistration, LIBFREENECT_RGB_DISTANCE_CM};
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let personality = "openiss-2017";
    let stdout = run_harness_as(&exe, dir.path(), &scene_path(), "registered", personality);
    assert_all_depth_frames(&stdout);
    let (renderer, _) = renderer_as(&scene_path(), personality);
    let device = Personality::by_name(personality)
        .unwrap()
        .device_calibration()
        .unwrap();
    let registration = DeviceRegistration::new(&device, Some(LIBFREENECT_RGB_DISTANCE_CM));
    let mut ours = vec![0u16; 640 * 480];
    for k in 0..FRAMES {
        registration.register(&renderer.render(k as u64).raw_depth, &mut ours);
        let bytes = std::fs::read(dir.path().join(format!("depth-{k}.raw"))).unwrap();
        let theirs: Vec<u16> = bytes
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        let differing: Vec<(usize, u16, u16)> = ours
            .iter()
            .zip(&theirs)
            .enumerate()
            .filter(|(_, (a, b))| a != b)
            .map(|(i, (a, b))| (i, *a, *b))
            .collect();
        assert!(
            differing.is_empty(),
            "frame {k}: (pixel, kinectd mm, libfreenect mm) {differing:?}"
        );
    }
}

#[test]
fn a_lost_packet_libfreenect_delivers_with_a_stale_hole_kinectd_drops_the_frame() {
    use kinectd::usb::camera::Camera;
    use kinectd::usb::emulator::{EmulatedKinect, EmulatorOptions, Fault, FaultAt};
    use kinectd::usb::iso::{StreamKind, DEPTH_PAYLOAD};
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let stdout = run_harness_with(
        &exe,
        dir.path(),
        &scene_path(),
        "11bit",
        "xbox-1414-2010",
        "depth:1:180",
    );
    // libfreenect still delivers all four frames: frame 1 has packet 30's pixels from
    // whatever its buffer held before (the previous frame).
    assert_all_depth_frames(&stdout);
    let (renderer, _) = renderer(&scene_path());
    let sent: Vec<Vec<u8>> = (0..FRAMES as u64)
        .map(|k| {
            renderer
                .render(k)
                .raw_depth
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect()
        })
        .collect();
    let got: Vec<Vec<u8>> = (0..FRAMES)
        .map(|k| std::fs::read(dir.path().join(format!("depth-{k}.raw"))).unwrap())
        .collect();
    assert_eq!(got[0], sent[0]);
    assert_eq!(got[2], sent[2]);
    assert!(got[1] != sent[1], "frame 1 is not what was sent");
    // Packet 180 carries packed bytes 180·1748 … 181·1748: the pixels with any bit there
    // (rows 358–360, the floor) are damaged; those wholly inside it hold the previous frame's
    // values (the two at its edges mix both), and every other pixel is right.
    let first = 180 * DEPTH_PAYLOAD * 8 / 11;
    let end = (181 * DEPTH_PAYLOAD * 8).div_ceil(11);
    let (outside_before, outside_after) = (first * 2, end * 2);
    let inside = (first + 1) * 2..(end - 1) * 2;
    assert!(got[1][..outside_before] == sent[1][..outside_before]);
    assert!(got[1][outside_after..] == sent[1][outside_after..]);
    assert!(
        got[1][inside.clone()] == sent[0][inside],
        "the hole holds the previous frame's pixels"
    );

    // kinectd's driver, against the same fault, drops exactly that frame.
    let options = EmulatorOptions {
        faults: vec![FaultAt {
            stream: StreamKind::Depth,
            frame: 1,
            packet: 180,
            fault: Fault::Drop,
        }],
        ..EmulatorOptions::default()
    };
    let device = EmulatedKinect::new(
        Personality::xbox_1414_2010(),
        Box::new(kinectd::source::device::SceneSupplier::new(renderer)),
        options,
    );
    let mut camera = Camera::open(Box::new(device)).unwrap();
    camera
        .start_depth(kinectd::frame::DepthMode::DEFAULT)
        .unwrap();
    let mut delivered = Vec::new();
    for _ in 0..FRAMES {
        delivered.extend(
            camera
                .poll_frames(std::time::Duration::from_millis(5))
                .unwrap(),
        );
    }
    assert_eq!(delivered.len(), FRAMES - 1);
    assert_eq!(camera.stream_stats().0.frames_dropped, 1);
}

/// Real frames from tests/data (provenance in tests/data/README.md).
fn real_data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data")
        .join(name)
}

#[test]
fn on_real_kinect_frames_kinectd_matches_libfreenect_mm_and_registration() {
    use kinectd::calib::device_registration::{DeviceRegistration, LIBFREENECT_RGB_DISTANCE_CM};
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let frames = [
        real_data("openiss-d-1513096835.219278-2320228015.pgm"),
        real_data("nyu-raw-depth.pgm"),
    ];
    let files = frames
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(",");
    let raw: Vec<Vec<u16>> = frames
        .iter()
        .map(|p| kinectd::fakenect::read_depth(p).unwrap().2)
        .collect();
    for personality in ["openiss-2017", "xbox-1414-2010"] {
        let device = Personality::by_name(personality)
            .unwrap()
            .device_calibration()
            .unwrap();
        let lut = device
            .depth_model()
            .lut(kinectd::calib::depth_model::DepthRange::KINECT_V1)
            .unwrap();
        let registration = DeviceRegistration::new(&device, Some(LIBFREENECT_RGB_DISTANCE_CM));
        for mode in ["mm", "registered"] {
            let out = dir.path().join(format!("{personality}-{mode}"));
            std::fs::create_dir(&out).unwrap();
            let shim = shim_path();
            let output = Command::new(&exe)
                .arg(&out)
                .arg(FRAMES.to_string())
                .arg(mode)
                .arg("camera")
                .env("LD_PRELOAD", &shim)
                .env("KINECTD_SHIM_PERSONALITY", personality)
                .env("KINECTD_SHIM_DEPTH_FILES", &files)
                .env(
                    "KINECTD_SHIM_BAYER_FILE",
                    real_data("libfreenect-2010-bayer-grbg-640x480.raw"),
                )
                .output()
                .unwrap();
            assert!(
                output.status.success(),
                "{}",
                String::from_utf8_lossy(&output.stderr)
            );
            let (mut compared, mut worst, mut differing) = (0usize, 0f64, 0usize);
            for k in 0..FRAMES {
                let source = &raw[k % raw.len()];
                let bytes = std::fs::read(out.join(format!("depth-{k}.raw"))).unwrap();
                let theirs: Vec<u16> = bytes
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect();
                if mode == "mm" {
                    for (r, t) in source.iter().zip(&theirs) {
                        let ours = lut.metres(*r);
                        if *t != 0 && ours.is_finite() {
                            worst = worst.max((f64::from(ours) * 1000.0 - f64::from(*t)).abs());
                            compared += 1;
                        }
                        // libfreenect gives a distance kinectd refuses only outside 0.3–10 m.
                        if *t != 0 && !ours.is_finite() {
                            assert!(!(300..=10_000).contains(t), "{personality} raw {r}: {t} mm");
                        }
                    }
                } else {
                    let mut ours = vec![0u16; 640 * 480];
                    registration.register(source, &mut ours);
                    differing += ours.iter().zip(&theirs).filter(|(a, b)| a != b).count();
                    compared += theirs.iter().filter(|&&t| t != 0).count();
                }
            }
            eprintln!("{personality} {mode}: {compared} pixels compared, worst {worst:.3} mm, {differing} differing");
            assert!(
                compared > FRAMES * 150_000,
                "{personality} {mode}: {compared}"
            );
            assert!(worst < 1.0, "{personality}: worst {worst} mm");
            assert_eq!(differing, 0, "{personality}: registered pixels differ");
        }
    }
}

/// Runs the harness (camera only) on a real depth frame and the real Bayer mosaic, writing to
/// `out`; returns its stdout.
fn run_on_real_frames(exe: &Path, out: &Path, frames: usize, mode: &str, depth: &Path) -> String {
    let output = Command::new(exe)
        .arg(out)
        .arg(frames.to_string())
        .arg(mode)
        .arg("camera")
        .env("LD_PRELOAD", shim_path())
        .env("KINECTD_SHIM_DEPTH_FILES", depth)
        .env(
            "KINECTD_SHIM_BAYER_FILE",
            real_data("libfreenect-2010-bayer-grbg-640x480.raw"),
        )
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "{mode}: {stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

#[test]
fn libfreenect_and_kinectd_bilinear_demosaic_of_a_real_mosaic_agree() {
    use kinectd::process::demosaic::{demosaic_grbg, DemosaicMethod};
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let mosaic = real_data("libfreenect-2010-bayer-grbg-640x480.raw");
    run_on_real_frames(&exe, dir.path(), 1, "rgb", &real_data("nyu-raw-depth.pgm"));
    let theirs = std::fs::read(dir.path().join("rgb-0.raw")).unwrap();
    let mut ours = vec![0u8; 640 * 480 * 3];
    demosaic_grbg(
        &std::fs::read(&mosaic).unwrap(),
        640,
        480,
        DemosaicMethod::Bilinear,
        &mut ours,
    )
    .unwrap();
    // Interior pixels (borders are filled differently: libfreenect repeats, kinectd mirrors).
    let (mut sum, mut n, mut same) = (0u64, 0u64, 0u64);
    for y in 2..478 {
        for x in 2..638 {
            for c in 0..3 {
                let i = (y * 640 + x) * 3 + c;
                let d = (i32::from(ours[i]) - i32::from(theirs[i])).unsigned_abs();
                sum += u64::from(d);
                same += u64::from(d == 0);
                n += 1;
            }
        }
    }
    let mean = sum as f64 / n as f64;
    eprintln!(
        "RGB demosaic: mean |kinectd − libfreenect| {mean:.3}, {:.2} % of samples identical",
        100.0 * same as f64 / n as f64
    );
    assert!(mean < 1.0, "mean difference {mean}");
}

/// The harness's timing modes (scripts/bench-vs-peers.sh): "packed" hands over the sensor's
/// own bit stream, "chain" registered depth and demosaiced RGB together.
#[test]
fn libfreenect_packed_mode_delivers_the_sensor_stream_and_chain_mode_every_conversion() {
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let depth = real_data("openiss-d-1513096835.219278-2320228015.pgm");
    let run = |mode: &str, out: &Path| {
        std::fs::create_dir_all(out).unwrap();
        let stdout = run_on_real_frames(&exe, out, 2, mode, &depth);
        assert!(
            stdout.contains("frames depth 2 video 2"),
            "{mode}: {stdout}"
        );
    };

    let packed_dir = dir.path().join("packed");
    run("packed", &packed_dir);
    let raw = kinectd::fakenect::read_depth(&depth).unwrap().2;
    let mut expected = vec![0u8; raw.len() / 8 * 11];
    kinectd::process::raw::pack_11bit(&raw, &mut expected).unwrap();
    assert_eq!(
        std::fs::read(packed_dir.join("depth-0.raw")).unwrap(),
        expected
    );
    assert_eq!(
        std::fs::read(packed_dir.join("bayer-0.raw")).unwrap().len(),
        640 * 480
    );

    let chain_dir = dir.path().join("chain");
    run("chain", &chain_dir);
    let registered = std::fs::read(chain_dir.join("depth-0.raw")).unwrap();
    assert_eq!(registered.len(), 640 * 480 * 2);
    // Registered depth is in millimetres: far more than 11-bit raw values reach.
    let max_mm = registered
        .chunks_exact(2)
        .map(|b| u16::from_ne_bytes([b[0], b[1]]))
        .max()
        .unwrap();
    assert!(max_mm > 2047, "largest registered depth {max_mm}");
    assert_eq!(
        std::fs::read(chain_dir.join("rgb-0.raw")).unwrap().len(),
        640 * 480 * 3
    );
}

/// Every real raw-disparity frame at hand: the bundled ones (tests/data) and, where the
/// workplace's shared data set is present, its real recordings (OpenISS's two fakenect
/// recordings, the NYU raw frame, Herrera's calibration set); provenance in
/// tests/data/README.md and ../shared/data/kinect/MANIFEST.md.
fn real_raw_frames() -> Vec<PathBuf> {
    let mut frames = vec![
        real_data("openiss-d-1513096835.219278-2320228015.pgm"),
        real_data("nyu-raw-depth.pgm"),
    ];
    let pgms_in = |dir: &Path| -> Vec<PathBuf> {
        let mut list: Vec<PathBuf> = std::fs::read_dir(dir)
            .map(|d| d.filter_map(Result::ok).map(|e| e.path()).collect())
            .unwrap_or_default();
        list.retain(|p| p.extension().is_some_and(|e| e == "pgm"));
        list.sort();
        list
    };
    frames.extend(pgms_in(&real_data("openiss-depthonly-2")));
    let shared = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/kinect");
    for set in [
        "openiss-fakenect-depthonly",
        "openiss-fakenect-rgbd",
        "nyu-raw-open3d",
        "herrera-kinect-calib-dataset",
    ] {
        frames.extend(pgms_in(&shared.join(set)));
    }
    frames
}

/// A 16-bit grey PNG as kinectd's PNG export writes it (millimetres, 0 = none).
fn read_mm_png(path: &Path) -> Vec<u16> {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (640, 480));
    buf[..info.buffer_size()]
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect()
}

/// The kinectd binary of the main package, built if need be.
fn kinectd_binary() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let status = Command::new(env!("CARGO"))
        .args(["build", "--quiet", "--bin", "kinectd", "--manifest-path"])
        .arg(root.join("Cargo.toml"))
        .status()
        .unwrap();
    assert!(status.success(), "kinectd does not build");
    root.join("target/debug/kinectd")
}

/// libfreenect's output for `frames` streamed in turn by the emulated `personality`.
fn libfreenect_frames(
    exe: &Path,
    out: &Path,
    personality: &str,
    mode: &str,
    frames: &[PathBuf],
) -> Vec<Vec<u16>> {
    std::fs::create_dir_all(out).unwrap();
    let files = frames
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(",");
    let output = Command::new(exe)
        .arg(out)
        .arg(frames.len().to_string())
        .arg(mode)
        .arg("camera")
        .env("LD_PRELOAD", shim_path())
        .env("KINECTD_SHIM_PERSONALITY", personality)
        .env("KINECTD_SHIM_DEPTH_FILES", &files)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    (0..frames.len())
        .map(|k| {
            std::fs::read(out.join(format!("depth-{k}.raw")))
                .unwrap()
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect()
        })
        .collect()
}

#[test]
fn kinectd_run_and_export_register_real_frames_as_libfreenect_does_with_each_devices_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let Some(exe) = harness(dir.path()) else {
        return;
    };
    let kinectd = kinectd_binary();
    let frames = real_raw_frames();
    eprintln!("{} real raw frames", frames.len());
    for personality in ["xbox-1414-2010", "openiss-2017"] {
        let work = dir.path().join(personality);
        let theirs_registered = libfreenect_frames(
            &exe,
            &work.join("lf-registered"),
            personality,
            "registered",
            &frames,
        );
        let theirs_mm = libfreenect_frames(&exe, &work.join("lf-mm"), personality, "mm", &frames);
        // The user's way: run the emulated Kinect on the same frames, no calibration given,
        // record, then export the recording's depth and registered depth.
        let recording = work.join("run.mcap");
        let mut run = Command::new(&kinectd);
        run.args([
            "run",
            "--no-listen",
            "--source",
            "emulated",
            "--personality",
            personality,
        ]);
        for f in &frames {
            run.arg("--emulated-depth").arg(f);
        }
        let run = run
            .args(["--frames", &frames.len().to_string(), "--record"])
            .arg(&recording)
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&run.stdout);
        assert!(
            run.status.success(),
            "{said}{}",
            String::from_utf8_lossy(&run.stderr)
        );
        assert!(
            said.contains("registration: the device's registration tables"),
            "{said}"
        );
        let pngs = work.join("png");
        let export = Command::new(&kinectd)
            .arg("export")
            .arg("png")
            .arg(&recording)
            .arg("-o")
            .arg(&pngs)
            .output()
            .unwrap();
        assert!(
            export.status.success(),
            "{}",
            String::from_utf8_lossy(&export.stderr)
        );
        let (mut registered_pixels, mut registered_agree) = (0usize, 0usize);
        let (mut metric_compared, mut metric_worst) = (0usize, 0i32);
        for k in 0..frames.len() {
            let ours = read_mm_png(&pngs.join(format!("registered-{k:06}.png")));
            for (&a, &b) in ours.iter().zip(&theirs_registered[k]) {
                if a != 0 || b != 0 {
                    registered_pixels += 1;
                    registered_agree += usize::from(a != 0 && b != 0 && a.abs_diff(b) <= 1);
                }
            }
            let ours = read_mm_png(&pngs.join(format!("depth-{k:06}.png")));
            for (&a, &b) in ours.iter().zip(&theirs_mm[k]) {
                match (a, b) {
                    (0, 0) => {}
                    // kinectd trusts 0.3–10 m only; libfreenect converts beyond.
                    (0, b) => assert!(!(300..10_000).contains(&b), "frame {k}: {b} mm refused"),
                    (a, 0) => panic!("frame {k}: kinectd has {a} mm where libfreenect has none"),
                    (a, b) => {
                        metric_compared += 1;
                        metric_worst = metric_worst.max((i32::from(a) - i32::from(b)).abs());
                    }
                }
            }
        }
        let share = registered_agree as f64 / registered_pixels.max(1) as f64;
        eprintln!(
            "{personality}: registered depth within 1 mm of libfreenect's on {registered_agree} of {registered_pixels} pixels ({:.3} %); metric depth: {metric_compared} pixels, worst {metric_worst} mm",
            100.0 * share
        );
        assert!(registered_pixels > frames.len() * 150_000);
        assert!(share >= 0.99, "{personality}: {:.3} %", 100.0 * share);
        assert!(metric_compared > frames.len() * 150_000);
        assert!(metric_worst <= 1, "{personality}: worst {metric_worst} mm");
    }
}
