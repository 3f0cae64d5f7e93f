//! Any bytes as a recording, through everything a user runs on one: `kinectd info`'s
//! inspection, and a replay through the whole processing chain. Each ends in a report or an
//! error, within bounded memory (CI runs this with -rss_limit_mb), never a panic.
#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use kinectd::process::chain::Chain;
use kinectd::process::demosaic::DemosaicMethod;
use kinectd::source::replay::{ReplayOptions, ReplaySource};
use kinectd::source::FrameSource;
use libfuzzer_sys::fuzz_target;

fn file() -> &'static Path {
    static PATH: OnceLock<PathBuf> = OnceLock::new();
    PATH.get_or_init(|| {
        std::env::temp_dir().join(format!("kinectd-fuzz-{}.mcap", std::process::id()))
    })
}

fuzz_target!(|data: &[u8]| {
    let path = file();
    std::fs::write(path, data).expect("writable");
    let _ = kinectd::record::inspect::inspect(path);
    let Ok(mut source) = ReplaySource::open(path, ReplayOptions::default()) else {
        return;
    };
    let Ok(mut chain) = Chain::new(source.calibration(), DemosaicMethod::Bilinear) else {
        return;
    };
    // Bounded: a hostile file may hold many small frames.
    for _ in 0..64 {
        match source.next_capture() {
            Ok(Some(capture)) => {
                let _ = chain.attach(&capture);
            }
            _ => break,
        }
    }
    let _ = source.dropped();
});
