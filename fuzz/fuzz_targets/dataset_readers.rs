//! Any bytes as the files of a dataset folder: fakenect depth, RGB and accelerometer files,
//! its INDEX.txt and device.json, TUM's lists, ground truth and accelerometer text, and TUM
//! depth and colour images (PNG or JPEG). Each reader gives an error or a value within the
//! sizes the formats allow, never a panic.
#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use kinectd::fakenect;
use kinectd::source::tum;
use libfuzzer_sys::fuzz_target;

/// A folder of our own for the files each input becomes (readers take paths).
fn folder() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("kinectd-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary folder");
        dir
    })
}

fuzz_target!(|data: &[u8]| {
    let dir = folder();
    let (max_w, max_h) = fakenect::MAX_IMAGE;
    for name in [
        "d.pgm",
        "r.ppm",
        "INDEX.txt",
        "device.json",
        "list.txt",
        "image",
    ] {
        std::fs::write(dir.join(name), data).expect("writable");
    }
    if let Ok(file) = fakenect::read_depth_file(&dir.join("d.pgm")) {
        assert!(file.width <= max_w && file.height <= max_h);
        assert_eq!(file.raw.len(), file.width * file.height);
        assert!(file.raw.iter().all(|&v| v <= 2047));
    }
    if let Ok((w, h, rgb)) = fakenect::read_rgb(&dir.join("r.ppm")) {
        assert!(w <= max_w && h <= max_h);
        assert_eq!(rgb.len(), w * h * 3);
    }
    let _ = kinectd::frame::events::TiltState::from_bytes(data);
    if let Ok(entries) = fakenect::read_index(dir) {
        for e in entries {
            assert!(e.wall_time.is_finite() && e.wall_time >= 0.0);
        }
    }
    let _ = fakenect::read_device_json(dir);
    let list = dir.join("list.txt");
    if let Ok(mut entries) = tum::parse_list(&list) {
        let _ = tum::order_list("list.txt", &mut entries);
    }
    let _ = tum::parse_ground_truth(&list);
    let _ = tum::parse_accelerometer(&list);
    for read in [tum::read_depth_png, tum::read_rgb_image] {
        if let Ok((resolution, _)) = read(&dir.join("image")) {
            assert!(resolution.width as usize <= max_w && resolution.height as usize <= max_h);
        }
    }
});
