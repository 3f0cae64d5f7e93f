//! Helpers shared by the tests that drive the `kinectd` binary.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `kinectd ARGS` in the repository root.
pub fn kinectd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("kinectd runs")
}

/// Standard output followed by standard error.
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
