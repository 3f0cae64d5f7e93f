//! Helpers shared by the tests that drive the `kinectd` binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `kinectd ARGS` in the repository root.
#[allow(dead_code)]
pub fn kinectd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("kinectd runs")
}

/// Runs the daemon on `source` with no live server: `kinectd run --no-listen --source SOURCE
/// ARGS`.
#[allow(dead_code)]
pub fn run_offline(source: &str, args: &[&str]) -> Output {
    let mut all = vec!["run", "--no-listen", "--source", source];
    all.extend_from_slice(args);
    kinectd(&all)
}

/// Replays `recording` through the daemon as fast as it reads, with no live server:
/// `kinectd run --no-listen --source RECORDING --rate max ARGS`.
#[allow(dead_code)]
pub fn replay(recording: &str, args: &[&str]) -> Output {
    let mut all = vec!["--rate", "max"];
    all.extend_from_slice(args);
    run_offline(recording, &all)
}

/// Standard output followed by standard error.
#[allow(dead_code)]
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Runs `kinectd ARGS` in the repository root until its standard error shows a status line
/// of more than `captures` captures (one comes every ten seconds off a terminal), checks it
/// is still running then, and stops it with SIGINT (as Ctrl-C): its exit status and its
/// standard output and error.
#[allow(dead_code)]
pub fn interrupted_past(args: &[&str], captures: u64) -> (Option<i32>, String) {
    use std::io::Read;
    let mut child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("kinectd runs");
    let said = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let mut stderr = child.stderr.take().unwrap();
    let kept = std::sync::Arc::clone(&said);
    let reader = std::thread::spawn(move || {
        let mut chunk = [0u8; 4096];
        while let Ok(n @ 1..) = stderr.read(&mut chunk) {
            kept.lock()
                .unwrap()
                .push_str(&String::from_utf8_lossy(&chunk[..n]));
        }
    });
    let past = |text: &str| {
        text.lines()
            .filter_map(|l| l.strip_prefix("kinectd: ")?.split(" captures,").next())
            .filter_map(|n| n.parse::<u64>().ok())
            .any(|n| n > captures)
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(90);
    let running = loop {
        if child.try_wait().unwrap().is_some() {
            break false;
        }
        if past(&said.lock().unwrap()) || std::time::Instant::now() >= deadline {
            break true;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    if running {
        // SAFETY: kill(2) on a child this test started and has not yet reaped.
        unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    }
    let out = child.wait_with_output().unwrap();
    reader.join().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        said.lock().unwrap()
    );
    assert!(running, "{args:?} ended by itself: {text}");
    (out.status.code(), text)
}

/// The number of captures a run's report says it processed.
#[allow(dead_code)]
pub fn captures_processed(report: &str) -> u64 {
    let line = report
        .lines()
        .find_map(|l| l.split("captures processed: ").nth(1))
        .unwrap_or_else(|| panic!("no `captures processed` in {report}"));
    line.split(' ').next().unwrap().parse().unwrap()
}

/// A path inside the repository.
#[allow(dead_code)]
pub fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A PLY file's text header and the binary records after it.
#[allow(dead_code)]
pub fn ply_parts(bytes: &[u8]) -> (String, &[u8]) {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("a PLY header")
        + 11;
    (
        String::from_utf8_lossy(&bytes[..end]).into_owned(),
        &bytes[end..],
    )
}

/// The calibration a source (`emulated`, `emulated:SCENE.toml`, a scene, a recording) gives,
/// as the daemon reads it: the truth its published camera infos and transforms must match.
#[allow(dead_code)]
pub fn source_calibration(source: &str) -> kinectd::calib::KinectCalibration {
    kinectd::source::open(
        Path::new(source),
        None,
        Some(1),
        Default::default(),
        Default::default(),
    )
    .expect("the source opens")
    .calibration()
    .clone()
}

/// `sensor_msgs/PointCloud2` fields as kinectd writes them, `[name, offset, datatype, count]`:
/// x y z float32, then rgba packed in a uint32.
#[allow(dead_code)]
pub fn point_cloud2_fields() -> serde_json::Value {
    serde_json::json!([
        ["x", 0, 7, 1],
        ["y", 4, 7, 1],
        ["z", 8, 7, 1],
        ["rgba", 12, 6, 1]
    ])
}

/// A decoded camera info's row-major K is `camera`'s, within rounding.
#[allow(dead_code)]
pub fn assert_k_is(k: &serde_json::Value, camera: &kinectd::calib::camera::PinholeCamera) {
    let k: Vec<f64> = serde_json::from_value(k.clone()).expect("K is nine numbers");
    let c = camera;
    let want = [c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0];
    for (got, want) in k.iter().zip(want) {
        assert!((got - want).abs() < 1e-9, "K {k:?}, want {want:?}");
    }
}
