//! `kinectd export ros2`: a recording as a ROS 2 bag, an MCAP file that `ros2 bag play` and
//! the other ROS 2 tools read. It holds CDR-encoded ROS 2 messages only (rosbag2 refuses a
//! file whose topics mix serializations), made by replaying the recording through the chain:
//! metric and registered depth and colour as `sensor_msgs/Image`, both cameras'
//! `sensor_msgs/CameraInfo` with every capture (as ROS drivers publish them), the coloured
//! cloud as `sensor_msgs/PointCloud2`, and the camera's frames on `/tf_static`.

use std::io::BufWriter;
use std::path::Path;

use crate::channels::ros2_bag::Ros2Bag;
use crate::export::{for_each_processed, ExportError};
use crate::output::{OutputKind, PendingOutput};
use crate::source::replay::ReplayOptions;
use crate::source::FrameSource;
use crate::stop::Progress;

/// What a ROS 2 export wrote and what it could not.
#[derive(Debug, Default)]
pub struct Ros2Report {
    pub captures: u64,
    pub messages: u64,
    pub skipped: Vec<String>,
}

/// Writes `input` as the ROS 2 bag `out` (replaced only with `force`; never one of the
/// inputs), calling `progress` with the captures written so far.
pub fn export_ros2(
    input: &Path,
    out: &Path,
    force: bool,
    mut progress: impl FnMut(u64) -> Progress,
) -> Result<Ros2Report, ExportError> {
    let mut pending =
        PendingOutput::plan(out, OutputKind::File, &[input.to_path_buf()], force, None)?;
    let path = pending.path().to_path_buf();
    let io = |source| ExportError::Io {
        path: path.clone(),
        source,
    };
    let mcap_error = |e: mcap::McapError| ExportError::Content {
        path: path.clone(),
        problem: format!("writing the bag: {e}"),
    };
    let file = pending.take_file().ok_or_else(|| {
        io(std::io::Error::other(
            "its temporary file was already taken",
        ))
    })?;
    let mut bag =
        Ros2Bag::create(BufWriter::new(file), Some(mcap::Compression::Zstd)).map_err(mcap_error)?;
    let mut report = Ros2Report::default();
    let seen = for_each_processed(input, ReplayOptions::default(), |_, capture, source| {
        let frames = source.camera_frames().unwrap_or_default();
        bag.capture(capture, source.calibration(), &frames)
            .map_err(mcap_error)?;
        report.captures = bag.captures();
        match progress(report.captures) {
            Progress::Continue => Ok(true),
            Progress::Stop => Err(ExportError::Interrupted),
        }
    })?;
    if report.captures == 0 {
        return Err(ExportError::Content {
            path: input.to_path_buf(),
            problem: "has no capture to export".into(),
        });
    }
    report.messages = bag.messages();
    let file = bag
        .finish()
        .map_err(mcap_error)?
        .into_inner()
        .map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(&io)?;
    pending.commit()?;
    report.skipped = seen.skipped;
    Ok(report)
}
