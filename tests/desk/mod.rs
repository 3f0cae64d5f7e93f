//! The bundled desk scene rendered as the device would send it, for tests that run the chain.

use std::path::Path;

use kinectd::calib::KinectCalibration;
use kinectd::frame::{FrameInfo, RawDepthFrame, RawVideoFrame, SourceId};
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;

/// Frame `index` of the desk scene with the default calibration: packed 11-bit depth and the
/// Bayer mosaic.
pub fn desk_capture(index: u64) -> (RawDepthFrame, RawVideoFrame) {
    let calib = KinectCalibration::kinect_v1_default();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/desk.toml");
    Renderer::new(&Scene::load(&path).unwrap(), &calib)
        .unwrap()
        .render(index)
        .into_device_frames(FrameInfo::untimed(SourceId::new("desk")))
}
