//! What a recording and a live session start with: the calibrations, the cameras and the
//! transforms, as a [`RecordingHeader`] and as the channel messages it becomes.

use std::collections::BTreeMap;

use prost::Message;

use crate::calib::KinectCalibration;
use crate::channels::catalogue::{MessageFormat, Stream};
use crate::channels::codec::{
    camera_calibration, camera_frame_poses, foxglove_bytes, frame_transform,
};
use crate::channels::ros2;
use crate::channels::schema::{self, DeviceCalibrationMessage};

/// What a recording starts with.
#[derive(Clone, Debug)]
pub struct RecordingHeader {
    /// The calibration the pipeline applies.
    pub calibration: KinectCalibration,
    /// What the device reported about itself, for live and emulated devices.
    pub device: Option<DeviceCalibrationMessage>,
    /// The `kinectd` metadata record: device, versions, command line, source.
    pub metadata: BTreeMap<String, String>,
    /// Log time of the header messages (the first frame's time when known).
    pub start_nanos: u64,
    /// The depth camera's pose in the robot's `base_link` frame, when configured.
    pub base_from_camera: Option<nalgebra::Isometry3<f64>>,
    /// The camera's frame ids, in every message that has one.
    pub frames: crate::channels::schema::CameraFrames,
}

impl RecordingHeader {
    /// A header whose `kinectd` metadata record names the kinectd version, the source, the
    /// calibration's origin and, when there is one, the device; callers add their own keys.
    pub fn new(
        source_name: &str,
        calibration: &KinectCalibration,
        device: Option<DeviceCalibrationMessage>,
    ) -> RecordingHeader {
        let mut metadata = BTreeMap::new();
        metadata.insert("kinectd_version".into(), env!("CARGO_PKG_VERSION").into());
        metadata.insert("source".into(), source_name.to_string());
        metadata.insert("calibration_origin".into(), calibration.origin.clone());
        if let Some(d) = &device {
            metadata.insert("device_model".into(), d.model.clone());
            metadata.insert("device_serial".into(), d.serial.clone());
            metadata.insert("device_firmware".into(), d.firmware_text());
        }
        RecordingHeader {
            calibration: calibration.clone(),
            device,
            metadata,
            start_nanos: 0,
            base_from_camera: None,
            frames: Default::default(),
        }
    }
}

/// The messages a recording and a live session start with, at log time `t`: the applied and
/// device calibrations, both cameras' `CameraCalibration`, and the transforms (depth → RGB,
/// and `base_link` → camera when the pose on the robot is known). In the ROS 2 format the
/// camera infos are `sensor_msgs/CameraInfo` and the transforms one `tf2_msgs/TFMessage`.
pub fn header_messages(
    header: &RecordingHeader,
    t: u64,
    format: MessageFormat,
) -> Vec<(Stream, Vec<u8>)> {
    let calib = &header.calibration;
    // The applied calibration names the depth model the pipeline used, even where it stood
    // in for one the calibration did not give.
    let applied_model = KinectCalibration {
        depth_model_given: true,
        ..calib.clone()
    };
    let applied = schema::AppliedCalibrationMessage {
        format: "kinectd-calibration/1".into(),
        toml: crate::calib::files::to_toml(&applied_model),
        origin: calib.origin.clone(),
    };
    let mut out = vec![(Stream::AppliedCalibration, applied.encode_to_vec())];
    if let Some(device) = &header.device {
        out.push((Stream::DeviceCalibration, device.encode_to_vec()));
    }
    let frames = &header.frames;
    let cameras = [
        (Stream::DepthCameraInfo, &calib.depth_camera, &frames.depth),
        (Stream::RgbCameraInfo, &calib.rgb_camera, &frames.rgb),
    ];
    let mut poses = camera_frame_poses(calib, frames).to_vec();
    if let Some(pose) = &header.base_from_camera {
        poses.push((schema::FRAME_BASE, &frames.link, *pose));
    }
    match format {
        MessageFormat::Foxglove => {
            for (stream, camera, frame_id) in cameras {
                let info = camera_calibration(camera, frame_id, t);
                out.push((stream, foxglove_bytes(&info)));
            }
            for (parent, child, pose) in poses {
                let tf = frame_transform(parent, child, &pose, t);
                out.push((Stream::Transforms, foxglove_bytes(&tf)));
            }
        }
        MessageFormat::Ros2 => {
            for (stream, camera, frame_id) in cameras {
                let mut info = Vec::new();
                ros2::camera_info(&mut info, camera, frame_id, t);
                out.push((stream, info));
            }
            let mut tf = Vec::new();
            ros2::tf_message(&mut tf, &poses, t);
            out.push((Stream::Transforms, tf));
        }
    }
    out
}
