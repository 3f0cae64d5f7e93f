//! Measurements made while the daemon runs: the tasks of the run's options (`--measure-*`,
//! the config's `measure_*` keys) on every n-th capture, and clients' `/kinectd/measure`
//! requests on the next one. Each result goes out on the measurements channel (JSON) with
//! its shapes on the markers channel (`foxglove.SceneUpdate`), to the recording and every
//! sink alike; a request is also answered with it.

use std::borrow::Cow;

use nalgebra::Isometry3;
use serde_json::Value;

use crate::calib::KinectCalibration;
use crate::channels::catalogue::Stream;
use crate::channels::codec::{foxglove_encode, unix_nanos};
use crate::channels::schema::CameraFrames;
use crate::frame::Capture;
use crate::measure::command::{FrameMeasurement, Measurer, Task};
use crate::measure::markers::scene_update;
use crate::measure::plane::PlaneOptions;

/// What a run measures on its own, and where its measurements are placed.
#[derive(Clone, Debug)]
pub struct LiveMeasureOptions {
    /// Measured on every `every`-th capture; none: only what clients ask for.
    pub tasks: Vec<Task>,
    pub every: u64,
    pub planes: PlaneOptions,
    /// The camera's frames (measurements are in its depth optical frame).
    pub frames: CameraFrames,
    /// `camera_link` in `base_link`, for positions in the robot's frame.
    pub base_from_camera: Option<Isometry3<f64>>,
}

impl Default for LiveMeasureOptions {
    fn default() -> LiveMeasureOptions {
        LiveMeasureOptions {
            tasks: Vec::new(),
            every: 1,
            planes: PlaneOptions::default(),
            frames: CameraFrames::default(),
            base_from_camera: None,
        }
    }
}

/// Where a measurement came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Origin {
    /// The run's task of this index.
    Config(usize),
    /// A client's request.
    Request,
}

/// One measurement ready to send: its JSON (the measurements channel and a request's
/// answer) and its markers.
pub struct Published {
    pub nanos: u64,
    pub json: Value,
    pub markers: Vec<u8>,
}

impl Published {
    /// The two messages, by channel.
    pub fn messages(&self) -> [(Stream, Cow<'_, [u8]>); 2] {
        [
            (
                Stream::Measurements,
                Cow::Owned(self.json.to_string().into_bytes()),
            ),
            (Stream::MeasurementMarkers, Cow::Borrowed(&self.markers)),
        ]
    }
}

/// The run's measurer (its schedule is the measurement thread's, `super::measure_worker`).
pub struct LiveMeasurements {
    options: LiveMeasureOptions,
    measurer: Measurer,
    /// Measurements sent, of the run's tasks and on request.
    published: u64,
    requested: u64,
    /// Due captures of the run's tasks that could not be measured, and the latest reason.
    unmeasured: u64,
    reason: Option<String>,
    /// Polygons of the run's tasks refused (measured, but the polygon could not be), and
    /// the latest reason.
    refused: u64,
    refusal: Option<String>,
}

impl LiveMeasurements {
    pub fn new(calib: &KinectCalibration, options: LiveMeasureOptions) -> LiveMeasurements {
        LiveMeasurements {
            measurer: Measurer::new(calib, options.planes, options.base_from_camera),
            options,
            published: 0,
            requested: 0,
            unmeasured: 0,
            reason: None,
            refused: 0,
            refusal: None,
        }
    }

    /// What the end-of-run report says about measurements (nothing when none were made or
    /// asked for).
    pub fn report_lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        if self.published + self.requested > 0 {
            lines.push(format!(
                "measurements: {} published on /kinect/measurements ({} on request)",
                self.published + self.requested,
                self.requested
            ));
        }
        if self.unmeasured > 0 {
            lines.push(format!(
                "measurements: {} due capture(s) not measured: {}",
                self.unmeasured,
                self.reason.as_deref().unwrap_or("")
            ));
        }
        if self.refused > 0 {
            lines.push(format!(
                "measurements: {} polygon measurement(s) refused: {}",
                self.refused,
                self.refusal.as_deref().unwrap_or("")
            ));
        }
        lines
    }

    /// Measures the run's tasks on `capture`, the run's `index`-th, which is due for them.
    pub fn on_due_capture(&mut self, capture: &Capture, index: u64) -> Vec<Published> {
        // Taken out while they are measured (the measurer borrows the rest), not copied.
        let tasks = std::mem::take(&mut self.options.tasks);
        let planes = self.options.planes;
        let mut out = Vec::new();
        for (k, task) in tasks.iter().enumerate() {
            match self.measure(capture, index, task, planes, Origin::Config(k)) {
                Ok(p) => {
                    self.published += 1;
                    out.push(p);
                }
                Err(why) => {
                    self.unmeasured += 1;
                    self.reason = Some(why);
                }
            }
        }
        self.options.tasks = tasks;
        out
    }

    /// Measures a client's `task` on `capture` (with its own plane threshold, if it gave
    /// one); the error says why it cannot be.
    pub fn on_request(
        &mut self,
        capture: &Capture,
        index: u64,
        task: &Task,
        threshold_m: Option<f64>,
    ) -> Result<Published, String> {
        let mut planes = self.options.planes;
        if let Some(t) = threshold_m {
            planes.threshold_m = t;
        }
        let p = self.measure(capture, index, task, planes, Origin::Request)?;
        self.requested += 1;
        Ok(p)
    }

    fn measure(
        &mut self,
        capture: &Capture,
        index: u64,
        task: &Task,
        planes: PlaneOptions,
        origin: Origin,
    ) -> Result<Published, String> {
        let products = &capture.products;
        let (Some(depth), Some(cloud)) = (products.metric_depth.get(), products.cloud.get()) else {
            return Err(
                "this capture has no point cloud to measure (no colour frame or registration)"
                    .into(),
            );
        };
        self.measurer.set_plane_options(planes);
        let m = self.measurer.measure(depth, cloud, task);
        if m.refused > 0 && matches!(origin, Origin::Config(_)) {
            let why = m.json["polygons"]
                .as_array()
                .into_iter()
                .flatten()
                .find_map(|p| p["refused"].as_str())
                .unwrap_or("")
                .to_string();
            if self.refused == 0 {
                eprintln!("kinectd: warning: a --measure-polygon could not be measured: {why} (each refusal is published, and counted in the report)");
            }
            self.refused += m.refused;
            self.refusal = Some(why);
        }
        let nanos = unix_nanos(capture.depth.info.host_wall);
        Ok(self.published(m, task, origin, capture.depth.info.sequence, index, nanos))
    }

    fn published(
        &self,
        m: FrameMeasurement,
        task: &Task,
        origin: Origin,
        sequence: u64,
        index: u64,
        nanos: u64,
    ) -> Published {
        let frame_id = &self.options.frames.depth;
        let task_name = match task {
            Task::Polygons(..) => "polygons",
            Task::Planes(_) => "planes",
            Task::Boxes => "boxes",
            Task::Points(_) => "points",
        };
        let (origin_name, entity) = match origin {
            Origin::Config(k) => ("config", format!("config/{k}")),
            Origin::Request => ("request", format!("request/{task_name}")),
        };
        let mut markers = Vec::new();
        foxglove_encode(&scene_update(frame_id, nanos, &entity, &m), &mut markers);
        let mut json = m.json;
        json["sequence"] = sequence.into();
        json["capture"] = index.into();
        json["log_time_ns"] = nanos.into();
        json["frame_id"] = frame_id.as_str().into();
        json["origin"] = origin_name.into();
        json["task"] = task_name.into();
        if let Origin::Config(k) = origin {
            json["index"] = k.into();
        }
        Published {
            nanos,
            json,
            markers,
        }
    }
}
