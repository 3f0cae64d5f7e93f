//! Renders a scene frame by frame as a source: packed 11-bit depth and GRBG Bayer exactly as
//! the sensor would send them, and each capture's true depth for `/groundtruth/depth`.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use crate::calib::KinectCalibration;
use crate::channels::codec;
use crate::channels::schema::{CameraFrames, TOPIC_GROUND_TRUTH_DEPTH};
use crate::frame::events::{MotorReading, PassedMessage, SideEvent};
use crate::frame::image::DepthImage;
use crate::frame::{
    Capture, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, SourceId, VideoMode,
};
use crate::process::raw::pack_11bit;
use crate::scene::render::{frame_times, Renderer, SIM_EPOCH_S};
use crate::scene::{scene_calibration, Scene, SceneError};
use crate::source::{FrameSource, SourceError};

pub struct SimSource {
    name: String,
    source: SourceId,
    renderer: Renderer,
    fps: u32,
    next: u64,
    frames: u64,
    /// The depth camera's frame id, which the true depth images carry.
    depth_frame: String,
    side: Vec<SideEvent>,
}

impl SimSource {
    /// Renders `frames` frames of the scene; `calibration` overrides the scene's own.
    pub fn open(
        scene_path: &Path,
        calibration: Option<KinectCalibration>,
        frames: u64,
    ) -> Result<SimSource, SceneError> {
        let scene = Scene::load(scene_path)?;
        let calib = match calibration {
            Some(c) => c,
            None => scene_calibration(&scene)?,
        };
        let name = format!("sim:{}", scene_path.display());
        Ok(SimSource {
            source: SourceId::new(&name),
            name,
            renderer: Renderer::new(&scene, &calib)?,
            fps: scene.sensor.fps,
            next: 0,
            frames,
            depth_frame: CameraFrames::default().depth,
            side: Vec::new(),
        })
    }

    /// The true depth of a capture (metres, depth camera grid, NaN where no surface) as the
    /// `/groundtruth/depth` message a recording of the capture holds at `wall`.
    fn ground_truth(&self, true_depth: Vec<f32>, wall: SystemTime) -> SideEvent {
        let nanos = codec::unix_nanos(wall);
        let image = DepthImage {
            width: 640,
            height: 480,
            metres: true_depth,
        };
        SideEvent::Message(PassedMessage {
            topic: TOPIC_GROUND_TRUTH_DEPTH,
            nanos,
            data: prost::Message::encode_to_vec(&codec::depth_image(
                &image,
                &self.depth_frame,
                nanos,
            )),
        })
    }
}

impl FrameSource for SimSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn calibration(&self) -> &KinectCalibration {
        self.renderer.calibration()
    }

    fn next_capture(&mut self) -> Result<Option<Arc<Capture>>, SourceError> {
        if self.next >= self.frames {
            return Ok(None);
        }
        let index = self.next;
        self.next += 1;
        let frame = self.renderer.render(index);
        let (wall, depth_ts, rgb_ts) = frame_times(index, self.fps);
        let info = |device_timestamp: u32| FrameInfo {
            device_timestamp,
            sequence: index,
            host_monotonic: Duration::from_secs_f64(wall - SIM_EPOCH_S),
            host_wall: SystemTime::UNIX_EPOCH + Duration::from_secs_f64(wall),
            host_estimate: None,
            source: self.source.clone(),
        };
        let mode = DepthMode::DEFAULT;
        let mut packed = vec![0u8; mode.frame_bytes()];
        pack_11bit(&frame.raw_depth, &mut packed).expect("rendered disparity is 11-bit");
        let depth = RawDepthFrame {
            mode,
            payload: packed,
            info: info(depth_ts),
        };
        let video = RawVideoFrame {
            mode: VideoMode::DEFAULT,
            payload: frame.bayer,
            info: info(rgb_ts),
        };
        self.side.push(SideEvent::Motor(MotorReading {
            host_wall: SystemTime::UNIX_EPOCH + Duration::from_secs_f64(wall),
            device_timestamp: depth_ts,
            state: crate::frame::events::TiltState {
                accelerometer: frame.accelerometer,
                tilt_angle: 0,
                tilt_status: 0,
            },
        }));
        let truth = self.ground_truth(frame.true_depth, depth.info.host_wall);
        self.side.push(truth);
        Ok(Some(Capture::new(Arc::new(depth), Some(Arc::new(video)))))
    }

    fn dropped(&self) -> &[String] {
        &[]
    }

    fn side_events(&mut self) -> Vec<SideEvent> {
        std::mem::take(&mut self.side)
    }

    fn has_ground_truth(&self) -> bool {
        true
    }
}
