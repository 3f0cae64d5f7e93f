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

/// Standard output followed by standard error.
#[allow(dead_code)]
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A path inside the repository.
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
