//! Any text as a calibration file, in whichever format it looks like (kinectd TOML, OpenCV
//! FileStorage YAML, ROS camera_info): an error or a calibration that passes validation,
//! never a panic, a stack overflow or an allocation sized by the file.
#![no_main]

use std::path::Path;

use kinectd::calib::files::{apply_text, LoadedCalibration};
use kinectd::calib::KinectCalibration;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let mut loaded = LoadedCalibration {
        calibration: KinectCalibration::kinect_v1_default(),
        notes: Vec::new(),
    };
    if apply_text(Path::new("fuzz.calib"), text, &mut loaded).is_ok() {
        assert!(loaded.calibration.validate().is_ok());
    }
});
