//! The bundled desk scene rendered as the device would send it, for tests that run the chain.

use std::path::Path;

use kinectd::calib::KinectCalibration;
use kinectd::frame::{DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, SourceId, VideoMode};
use kinectd::sim::render::Renderer;
use kinectd::sim::scene::Scene;

/// Frame `index` of the desk scene with the default calibration: packed 11-bit depth and the
/// Bayer mosaic.
pub fn desk_capture(index: u64) -> (RawDepthFrame, RawVideoFrame) {
    let calib = KinectCalibration::kinect_v1_default();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/desk.toml");
    let frame = Renderer::new(&Scene::load(&path).unwrap(), &calib)
        .unwrap()
        .render(index);
    let mut packed = vec![0; DepthMode::DEFAULT.frame_bytes()];
    kinectd::process::raw::pack_11bit(&frame.raw_depth, &mut packed).unwrap();
    let info = FrameInfo::untimed(SourceId::new("desk"));
    let depth = RawDepthFrame {
        mode: DepthMode::DEFAULT,
        payload: packed,
        info: info.clone(),
    };
    let video = RawVideoFrame {
        mode: VideoMode::DEFAULT,
        payload: frame.bayer,
        info,
    };
    (depth, video)
}
