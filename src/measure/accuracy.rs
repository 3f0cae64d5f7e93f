//! `kinectd accuracy`: every measurement method run on synthetic scenes whose geometry is
//! known exactly — rectangles of several sizes at 0.6–3.5 m, frontal and turned up to 60°,
//! two-wall corners, boxes on a floor — through the same renderer, chain and methods a
//! recording goes through, and the errors tabulated (docs/ACCURACY.md) beside the targets
//! they are held to, with how often each stated 1σ covers the true error.
//!
//! Polygons are measured twice: with their vertices on the true corners (the methods' own
//! error) and as a user would click them, the true corner's pixel
//! plus a seeded Gaussian error of [`CLICK_SIGMA_PX`] in each coordinate, the placement the
//! polygon's 1σ assumes.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use nalgebra::{Point3, Vector3};

use crate::calib::KinectCalibration;
use crate::frame::{FrameInfo, SourceId};
use crate::measure::boxes::find_boxes;
use crate::measure::footprint::{footprint, PixelScale};
use crate::measure::plane::{PlaneFinder, PlaneOptions};
use crate::measure::polygon::{measure_polygon, surface_area, Smoothing, CLICK_SIGMA_PX};
use crate::process::chain::{Chain, ProcessError};
use crate::process::demosaic::DemosaicMethod;
use crate::scene::render::Renderer;
use crate::scene::rng::SimRng;
use crate::scene::{Pose, Scene, SceneObject, SensorSettings, ShapeKind, Texture};
use crate::stop::StopSignal;

/// The distances the rectangles and corners are placed at (metres along the optical axis).
pub const DISTANCES_M: [f64; 7] = [0.6, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5];
/// How far the rectangles are turned about the vertical axis (degrees).
pub const TILTS_DEG: [f64; 5] = [0.0, 15.0, 30.0, 45.0, 60.0];
/// Rectangles' width × height (metres).
pub const RECTANGLES_M: [[f64; 2]; 3] = [[0.20, 0.15], [0.50, 0.40], [1.00, 0.75]];
/// The inside angle of the two-wall corners (degrees).
pub const CORNERS_DEG: [f64; 3] = [60.0, 90.0, 120.0];
/// Boxes' length × width × height (metres), each on the floor.
pub const BOXES_M: [[f64; 3]; 3] = [[0.30, 0.20, 0.15], [0.55, 0.40, 0.45], [0.80, 0.60, 0.50]];
/// Horizontal distances of the boxes from the camera (metres).
pub const BOX_DISTANCES_M: [f64; 5] = [1.0, 1.5, 2.0, 2.5, 3.0];
/// How the boxes are turned on the floor (degrees).
pub const BOX_YAWS_DEG: [f64; 2] = [0.0, 30.0];
/// The camera's height above the floor in the box scenes (metres).
pub const BOX_CAMERA_HEIGHT_M: f64 = 1.0;
/// A rectangle's corners must lie this far (pixels) inside the image, clear of the dead
/// right-hand columns, for the case to be run.
const MARGIN_PX: f64 = 6.0;

pub struct AccuracyOptions {
    /// Noise realisations (frames) per case.
    pub frames: u64,
    /// A reduced grid (one size of each; rectangles and corners at 1, 2 and 3.5 m, turned
    /// 0, 30 and 45°; boxes at 1.5 and 2.5 m, turned 30°), for tests.
    pub quick: bool,
    /// Worker threads (cases run independently).
    pub threads: usize,
}

/// One configuration of one scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Case {
    /// A rectangle of `size_m`, its centre `distance_m` ahead, turned `tilt_deg` about the
    /// vertical, a wall behind it.
    Rectangle {
        size_m: [f64; 2],
        distance_m: f64,
        tilt_deg: f64,
    },
    /// Two walls meeting at `inside_deg` in a vertical edge `distance_m` ahead.
    Corner { inside_deg: f64, distance_m: f64 },
    /// A box on the floor, `distance_m` ahead horizontally, turned `yaw_deg`.
    Box {
        size_m: [f64; 3],
        distance_m: f64,
        yaw_deg: f64,
    },
}

/// What is measured, and in which unit its error is given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Metric {
    /// 3D polygon edge length, % of the true length, vertices on the true corners.
    PolygonEdge,
    /// 3D polygon area, %, vertices on the true corners.
    PolygonArea,
    /// 3D polygon centroid, distance from the true centre as % of its range.
    PolygonCentroid,
    /// The same three with clicked vertices.
    ClickedEdge,
    ClickedArea,
    ClickedCentroid,
    /// The polygon's plane normal, degrees from the true normal.
    PolygonNormal,
    /// Footprint-method edge length, %.
    FootprintEdge,
    /// Footprint-method area (width × height), %.
    FootprintArea,
    /// Surface area, edge-preserving smoothing, %.
    SurfaceAreaSpatial,
    /// Surface area, 3×3 mean (the published method's smoothing), %.
    SurfaceAreaMean3,
    /// Angle between the two walls' planes, degrees.
    CornerAngle,
    /// A wall plane's distance from the camera, mm.
    CornerOffset,
    /// A box's length, width and height, mm.
    BoxLength,
    BoxWidth,
    BoxHeight,
    /// A box's centre, mm.
    BoxCentre,
}

impl Metric {
    pub fn unit(self) -> &'static str {
        match self {
            Metric::PolygonNormal | Metric::CornerAngle => "°",
            Metric::CornerOffset
            | Metric::BoxLength
            | Metric::BoxWidth
            | Metric::BoxHeight
            | Metric::BoxCentre => "mm",
            _ => "%",
        }
    }
}

/// One error in one frame, in its metric's unit, with the 1σ the method stated (same unit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub case: Case,
    pub metric: Metric,
    pub error: f64,
    pub sigma: Option<f64>,
}

/// Everything the run found.
#[derive(Debug, Default)]
pub struct AccuracyReport {
    pub samples: Vec<Sample>,
    /// Cases run, and (case, reason) for each measurement a method refused or failed to make.
    pub cases: usize,
    pub failures: Vec<(Case, String)>,
    /// Rectangle configurations skipped because the rectangle does not fit in the image.
    pub skipped: usize,
    pub frames: u64,
}

/// A target the issue holds the methods to, and whether the run met it (`None`: too few
/// samples to judge).
#[derive(Clone, Debug, PartialEq)]
pub struct TargetCheck {
    pub name: String,
    pub limit: String,
    pub found: String,
    pub met: Option<bool>,
}

/// Fewer samples than this say too little about how often a 1σ covers the error (a
/// binomial share of 68 % is then known only to ±10 % or worse).
pub const MIN_COVERAGE_SAMPLES: usize = 100;

#[derive(Debug, thiserror::Error)]
pub enum AccuracyError {
    #[error("the chain: {0}")]
    Process(#[from] ProcessError),
    #[error("the default calibration: {0}")]
    Calibration(String),
    #[error("stopped after {done} of {total} cases")]
    Stopped { done: usize, total: usize },
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    #[error("{}: cannot write the report: {source}", path.display())]
    Write {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

/// Frames per case unless told.
pub const DEFAULT_FRAMES: u64 = 3;

/// `kinectd accuracy`: runs the cases, then prints the report through `say` or writes it
/// to `out` (planned first, so a path that cannot be written fails before the run; an
/// existing file only with `force`). Returns how many targets were missed.
pub fn accuracy_command(
    options: &AccuracyOptions,
    out: Option<&std::path::Path>,
    force: bool,
    stop: &StopSignal,
    progress: &(dyn Fn(usize, usize) + Sync),
    say: &mut dyn FnMut(&str),
) -> Result<usize, AccuracyError> {
    use crate::output::{OutputKind, PendingOutput};
    let pending = match out {
        Some(path) => Some(PendingOutput::plan(
            path,
            OutputKind::File,
            &[],
            force,
            None,
        )?),
        None => None,
    };
    let report = run_accuracy(options, stop, progress)?;
    let mut command = String::from("kinectd accuracy");
    if options.quick {
        command.push_str(" --quick");
    }
    if options.frames != DEFAULT_FRAMES {
        command.push_str(&format!(" --frames {}", options.frames));
    }
    let text = markdown(&report, &command);
    let missed = targets(&report)
        .iter()
        .filter(|t| t.met == Some(false))
        .count();
    match pending {
        Some(pending) => {
            std::fs::write(pending.path(), &text).map_err(|source| AccuracyError::Write {
                path: pending.target().to_path_buf(),
                source,
            })?;
            let path = pending.commit()?;
            say(&format!(
                "wrote {} ({} cases, {} frames each; {missed} target(s) missed)",
                path.display(),
                report.cases,
                report.frames
            ));
        }
        None => say(&text),
    }
    Ok(missed)
}

/// The cases of a full (or quick) run, in a fixed order; also the rectangle configurations
/// skipped because they do not fit.
pub fn cases(quick: bool, calib: &KinectCalibration) -> (Vec<Case>, usize) {
    let pick = |all: &[f64], few: &[f64]| -> Vec<f64> {
        match quick {
            true => few.to_vec(),
            false => all.to_vec(),
        }
    };
    let distances = pick(&DISTANCES_M, &[1.0, 2.0, 3.5]);
    let tilts = pick(&TILTS_DEG, &[0.0, 30.0, 45.0]);
    let rectangles: &[[f64; 2]] = match quick {
        true => &RECTANGLES_M[1..2],
        false => &RECTANGLES_M,
    };
    let (mut out, mut skipped) = (Vec::new(), 0);
    for &size_m in rectangles {
        for &distance_m in &distances {
            for &tilt_deg in &tilts {
                let case = Case::Rectangle {
                    size_m,
                    distance_m,
                    tilt_deg,
                };
                match rectangle_fits(calib, &rectangle_corners(size_m, distance_m, tilt_deg)) {
                    true => out.push(case),
                    false => skipped += 1,
                }
            }
        }
    }
    for &inside_deg in &pick(&CORNERS_DEG, &[90.0]) {
        for &distance_m in &distances {
            out.push(Case::Corner {
                inside_deg,
                distance_m,
            });
        }
    }
    let boxes: &[[f64; 3]] = match quick {
        true => &BOXES_M[1..2],
        false => &BOXES_M,
    };
    for &size_m in boxes {
        for &distance_m in &pick(&BOX_DISTANCES_M, &[1.5, 2.5]) {
            for &yaw_deg in &pick(&BOX_YAWS_DEG, &[30.0]) {
                out.push(Case::Box {
                    size_m,
                    distance_m,
                    yaw_deg,
                });
            }
        }
    }
    (out, skipped)
}

/// Runs every case, reporting `(cases done, cases)` through `progress` as they finish.
pub fn run_accuracy(
    options: &AccuracyOptions,
    stop: &StopSignal,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<AccuracyReport, AccuracyError> {
    let calib = KinectCalibration::kinect_v1_default();
    let (cases, skipped) = cases(options.quick, &calib);
    let total = cases.len();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<CaseResult, AccuracyError>>>> =
        Mutex::new((0..total).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..options.threads.max(1) {
            scope.spawn(|| {
                let mut worker = match Worker::new(&calib) {
                    Ok(w) => w,
                    Err(e) => {
                        lock(&results)[0] = Some(Err(e));
                        return;
                    }
                };
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= total || stop.is_raised() {
                        return;
                    }
                    let result = worker.run(k as u64, &cases[k], options.frames);
                    lock(&results)[k] = Some(result);
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                }
            });
        }
    });
    let mut report = AccuracyReport {
        cases: total,
        skipped,
        frames: options.frames,
        ..AccuracyReport::default()
    };
    let results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    let finished = results.iter().filter(|r| r.is_some()).count();
    if finished < total {
        if let Some(Some(Err(e))) = results.into_iter().find(|r| matches!(r, Some(Err(_)))) {
            return Err(e);
        }
        return Err(AccuracyError::Stopped {
            done: finished,
            total,
        });
    }
    for result in results.into_iter().flatten() {
        let result = result?;
        report.samples.extend(result.samples);
        report.failures.extend(result.failures);
    }
    Ok(report)
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

#[derive(Default)]
struct CaseResult {
    samples: Vec<Sample>,
    failures: Vec<(Case, String)>,
}

/// One thread's chain and measurement buffers.
struct Worker {
    calib: KinectCalibration,
    chain: Chain,
    finder: PlaneFinder,
    filled: Vec<f32>,
    depth: Vec<f32>,
    filtered: Vec<f32>,
}

impl Worker {
    fn new(calib: &KinectCalibration) -> Result<Worker, AccuracyError> {
        Ok(Worker {
            calib: calib.clone(),
            chain: Chain::new(calib, DemosaicMethod::default())?,
            finder: PlaneFinder::default(),
            filled: Vec::new(),
            depth: Vec::new(),
            filtered: Vec::new(),
        })
    }

    fn run(&mut self, index: u64, case: &Case, frames: u64) -> Result<CaseResult, AccuracyError> {
        let scene = scene_of(case, index);
        let renderer = Renderer::new(&scene, &self.calib)
            .map_err(|e| AccuracyError::Calibration(e.to_string()))?;
        let mut result = CaseResult::default();
        for frame in 0..frames {
            let depth = renderer.depth_frame(frame, FrameInfo::untimed(SourceId::new("accuracy")));
            let out = self.chain.process(&depth, None)?;
            let mut sample = |metric, error, sigma| {
                result.samples.push(Sample {
                    case: *case,
                    metric,
                    error,
                    sigma,
                })
            };
            match *case {
                Case::Rectangle {
                    size_m,
                    distance_m,
                    tilt_deg,
                } => {
                    let corners = rectangle_corners(size_m, distance_m, tilt_deg);
                    let exact: Vec<(f64, f64)> = corners
                        .iter()
                        .map(|c| cloud_pixel(&self.calib, c))
                        .collect();
                    let mut rng = SimRng::new(0x5eed ^ (index << 16) ^ frame);
                    let clicked: Vec<(f64, f64)> = exact
                        .iter()
                        .map(|&(u, v)| {
                            (
                                u + CLICK_SIGMA_PX * rng.normal(),
                                v + CLICK_SIGMA_PX * rng.normal(),
                            )
                        })
                        .collect();
                    let [w, h] = size_m;
                    let edges = [w, h, w, h];
                    let area = w * h;
                    let by_footprint = footprint(
                        &out.metric_depth,
                        PixelScale::of_camera(&self.calib.depth_camera),
                        &exact,
                        &mut self.filled,
                    );
                    for (e, truth) in by_footprint.edges_m.iter().zip(edges) {
                        if let Some(e) = e {
                            sample(Metric::FootprintEdge, percent(*e, truth), None);
                        }
                    }
                    if let (Some(fw), Some(fh)) = (by_footprint.width_m, by_footprint.height_m) {
                        sample(Metric::FootprintArea, percent(fw * fh, area), None);
                    }
                    for (metric, smoothing) in [
                        (Metric::SurfaceAreaSpatial, Smoothing::Spatial),
                        (Metric::SurfaceAreaMean3, Smoothing::Mean3),
                    ] {
                        let a = surface_area(
                            &out.cloud,
                            &exact,
                            smoothing,
                            &mut self.depth,
                            &mut self.filtered,
                        );
                        sample(metric, percent(a, area), None);
                    }
                    let centre = Point3::new(0.0, 0.0, distance_m);
                    let range = centre.coords.norm();
                    for (polygon, metrics) in [
                        (
                            &exact,
                            [
                                Metric::PolygonEdge,
                                Metric::PolygonArea,
                                Metric::PolygonCentroid,
                            ],
                        ),
                        (
                            &clicked,
                            [
                                Metric::ClickedEdge,
                                Metric::ClickedArea,
                                Metric::ClickedCentroid,
                            ],
                        ),
                    ] {
                        let m = match measure_polygon(
                            &out.cloud,
                            &self.calib,
                            polygon,
                            &PlaneOptions::default(),
                            &mut self.finder,
                        ) {
                            Ok(m) => m,
                            Err(refusal) => {
                                result.failures.push((*case, refusal.to_string()));
                                continue;
                            }
                        };
                        // The 1σ assumes clicked vertices, so only those are held to it.
                        let clicked = metrics[0] == Metric::ClickedEdge;
                        let sigma = |s: f64, truth: f64| clicked.then(|| 100.0 * s / truth);
                        for (e, truth) in m.edges_m.iter().zip(edges) {
                            sample(metrics[0], percent(e.value, truth), sigma(e.sigma, truth));
                        }
                        sample(
                            metrics[1],
                            percent(m.area_m2.value, area),
                            sigma(m.area_m2.sigma, area),
                        );
                        sample(
                            metrics[2],
                            100.0 * (m.centroid_m - centre).norm() / range,
                            sigma(m.centroid_sigma_m, range),
                        );
                        if !clicked {
                            let normal = rectangle_normal(tilt_deg);
                            let off = m.plane.plane.normal.dot(&normal).abs().min(1.0).acos();
                            sample(Metric::PolygonNormal, off.to_degrees(), None);
                        }
                    }
                }
                Case::Corner {
                    inside_deg,
                    distance_m,
                } => {
                    let points: Vec<Point3<f32>> = out
                        .cloud
                        .points
                        .iter()
                        .map(|p| Point3::new(p.x, p.y, p.z))
                        .collect();
                    let planes = self.finder.dominant(&points, &PlaneOptions::default(), 2);
                    if planes.len() < 2 {
                        result
                            .failures
                            .push((*case, format!("found {} of the 2 walls", planes.len())));
                        continue;
                    }
                    let truth_angle = 180.0 - inside_deg;
                    let found = planes[0].plane.angle_deg(&planes[1].plane);
                    sample(
                        Metric::CornerAngle,
                        found - truth_angle.min(180.0 - truth_angle),
                        None,
                    );
                    let edge = Point3::new(0.0, 0.0, distance_m);
                    for fit in &planes {
                        // Match each found plane to the wall whose normal it is nearest.
                        let wall = corner_normals(inside_deg)
                            .into_iter()
                            .max_by(|a, b| {
                                fit.plane
                                    .normal
                                    .dot(a)
                                    .abs()
                                    .total_cmp(&fit.plane.normal.dot(b).abs())
                            })
                            .expect("two walls");
                        let true_distance = wall.dot(&edge.coords).abs();
                        sample(
                            Metric::CornerOffset,
                            1e3 * (fit.plane.offset_m.abs() - true_distance),
                            None,
                        );
                    }
                }
                Case::Box {
                    size_m, distance_m, ..
                } => {
                    let Some(found) = find_boxes(
                        &out.cloud,
                        &self.calib,
                        &PlaneOptions::default(),
                        &mut self.finder,
                    ) else {
                        result.failures.push((*case, "no support plane".into()));
                        continue;
                    };
                    let camera_from_world = box_camera(distance_m).isometry().inverse();
                    let centre = camera_from_world * box_centre(size_m, distance_m);
                    let Some(b) = found
                        .boxes
                        .iter()
                        .min_by(|a, b| {
                            (a.centre_m - centre)
                                .norm()
                                .total_cmp(&(b.centre_m - centre).norm())
                        })
                        .filter(|b| (b.centre_m - centre).norm() < size_m[0])
                    else {
                        result
                            .failures
                            .push((*case, "the box was not found".into()));
                        continue;
                    };
                    for (k, metric) in [Metric::BoxLength, Metric::BoxWidth, Metric::BoxHeight]
                        .into_iter()
                        .enumerate()
                    {
                        sample(
                            metric,
                            1e3 * (b.size_m[k] - size_m[k]),
                            Some(1e3 * b.sigma_m[k]),
                        );
                    }
                    sample(Metric::BoxCentre, 1e3 * (b.centre_m - centre).norm(), None);
                }
            }
        }
        Ok(result)
    }
}

fn percent(found: f64, truth: f64) -> f64 {
    100.0 * (found - truth) / truth
}

/// Where the cloud's pixel grid sees a point of the depth camera's frame (the IR offset
/// undone, as the chain's cloud is laid out).
fn cloud_pixel(calib: &KinectCalibration, p: &Point3<f64>) -> (f64, f64) {
    let (u, v) = calib
        .depth_camera
        .project(p)
        .unwrap_or((f64::NAN, f64::NAN));
    (u - calib.ir_offset_px[0], v - calib.ir_offset_px[1])
}

fn rectangle_fits(calib: &KinectCalibration, corners: &[Point3<f64>]) -> bool {
    let right = 640.0 - f64::from(SensorSettings::default().dead_columns) - 1.0 - MARGIN_PX;
    corners.iter().all(|c| {
        let (u, v) = cloud_pixel(calib, c);
        (MARGIN_PX..=right).contains(&u) && (MARGIN_PX..=479.0 - MARGIN_PX).contains(&v)
    })
}

fn rectangle_pose(distance_m: f64, tilt_deg: f64) -> Pose {
    Pose {
        position: [0.0, 0.0, distance_m],
        rpy_deg: [0.0, tilt_deg, 0.0],
    }
}

/// The rectangle's corners in the camera's frame (the camera sits at the world's origin),
/// in order: top left, top right, bottom right, bottom left.
fn rectangle_corners(size_m: [f64; 2], distance_m: f64, tilt_deg: f64) -> Vec<Point3<f64>> {
    let pose = rectangle_pose(distance_m, tilt_deg).isometry();
    let [hw, hh] = size_m.map(|s| s / 2.0);
    [[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]]
        .iter()
        .map(|&[x, y]| pose * Point3::new(x, y, 0.0))
        .collect()
}

fn rectangle_normal(tilt_deg: f64) -> Vector3<f64> {
    rectangle_pose(0.0, tilt_deg).isometry().rotation * Vector3::z()
}

/// Each wall's normal: the walls turn (180° − inside)/2 each way from frontal.
fn corner_normals(inside_deg: f64) -> [Vector3<f64>; 2] {
    let turn = (180.0 - inside_deg) / 2.0;
    [turn, -turn].map(|t| {
        Pose {
            position: [0.0; 3],
            rpy_deg: [0.0, t, 0.0],
        }
        .isometry()
        .rotation
            * Vector3::z()
    })
}

/// The box scenes' camera: [`BOX_CAMERA_HEIGHT_M`] above the floor, pitched down to look at
/// the box's centre.
fn box_camera(distance_m: f64) -> Pose {
    let pitch = (BOX_CAMERA_HEIGHT_M - 0.2).atan2(distance_m).to_degrees();
    Pose {
        position: [0.0; 3],
        rpy_deg: [-pitch, 0.0, 0.0],
    }
}

/// The box's centre in the world (y is down; the floor is at y = camera height).
fn box_centre(size_m: [f64; 3], distance_m: f64) -> Point3<f64> {
    Point3::new(0.0, BOX_CAMERA_HEIGHT_M - size_m[2] / 2.0, distance_m)
}

fn object(
    name: &str,
    shape: ShapeKind,
    size: Vec<f64>,
    pose: Pose,
    colour: [u8; 3],
) -> SceneObject {
    SceneObject {
        name: name.into(),
        shape,
        size: Some(size),
        radius: None,
        pose,
        velocity_m_s: None,
        texture: Texture::Solid { colour },
    }
}

/// The scene of a case; `index` seeds its noise.
fn scene_of(case: &Case, index: u64) -> Scene {
    let mut scene = Scene {
        name: format!("accuracy case {index}"),
        camera: Pose::default(),
        sensor: SensorSettings {
            seed: 1000 + index,
            ..SensorSettings::default()
        },
        background: [40, 40, 48],
        objects: Vec::new(),
    };
    match *case {
        Case::Rectangle {
            size_m,
            distance_m,
            tilt_deg,
        } => {
            scene.objects.push(object(
                "rectangle",
                ShapeKind::Plane,
                size_m.to_vec(),
                rectangle_pose(distance_m, tilt_deg),
                [200, 80, 60],
            ));
            scene.objects.push(object(
                "wall",
                ShapeKind::Plane,
                vec![20.0, 20.0],
                Pose {
                    position: [0.0, 0.0, distance_m + 0.3 + size_m[0]],
                    rpy_deg: [0.0; 3],
                },
                [200, 200, 190],
            ));
        }
        Case::Corner {
            inside_deg,
            distance_m,
        } => {
            // Each wall 6 m wide, hinged on the vertical edge ahead of the camera.
            let turn = (180.0 - inside_deg) / 2.0;
            for (name, t, side) in [("left wall", turn, -1.0), ("right wall", -turn, 1.0)] {
                let pose = Pose {
                    position: [0.0; 3],
                    rpy_deg: [0.0, t, 0.0],
                };
                let along = pose.isometry().rotation * Vector3::x() * (side * 3.0);
                scene.objects.push(object(
                    name,
                    ShapeKind::Plane,
                    vec![6.0, 6.0],
                    Pose {
                        position: [along.x, along.y, distance_m + along.z],
                        ..pose
                    },
                    [200, 200, 190],
                ));
            }
        }
        Case::Box {
            size_m,
            distance_m,
            yaw_deg,
        } => {
            scene.camera = box_camera(distance_m);
            scene.objects.push(object(
                "floor",
                ShapeKind::Plane,
                vec![20.0, 20.0],
                Pose {
                    position: [0.0, BOX_CAMERA_HEIGHT_M, 0.0],
                    rpy_deg: [90.0, 0.0, 0.0],
                },
                [150, 120, 90],
            ));
            let c = box_centre(size_m, distance_m);
            scene.objects.push(object(
                "box",
                ShapeKind::Box,
                vec![size_m[0], size_m[2], size_m[1]],
                Pose {
                    position: [c.x, c.y, c.z],
                    rpy_deg: [0.0, yaw_deg, 0.0],
                },
                [40, 90, 200],
            ));
        }
    }
    scene
}

/// The mean and largest absolute error, the mean error (its bias), and the count.
fn summary<'a>(errors: impl Iterator<Item = &'a Sample>) -> Option<(f64, f64, f64, usize)> {
    let (mut sum, mut signed, mut max, mut n) = (0.0, 0.0, 0.0f64, 0);
    for s in errors {
        sum += s.error.abs();
        signed += s.error;
        max = max.max(s.error.abs());
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64, max, signed / n as f64, n))
}

/// Checks the run against the targets (at 1 m, frontal to 45°: edges within 1 %
/// (2 % at 2 m), plane angles within 0.5°, areas within 3 %, centroids within 1 % of range;
/// each 1σ covering the true error about 68 % of the time).
pub fn targets(report: &AccuracyReport) -> Vec<TargetCheck> {
    let rect = |s: &Sample, d: f64| match s.case {
        Case::Rectangle {
            distance_m,
            tilt_deg,
            ..
        } => (distance_m - d).abs() < 1e-9 && tilt_deg <= 45.0 + 1e-9,
        _ => false,
    };
    let max_of = |metric: Metric, d: f64| {
        summary(
            report
                .samples
                .iter()
                .filter(|s| s.metric == metric && rect(s, d)),
        )
        .map(|(_, max, _, _)| max)
    };
    let mut out = Vec::new();
    let mut bound = |name: &str, found: Option<f64>, limit: f64, unit: &str| {
        out.push(TargetCheck {
            name: name.into(),
            limit: format!("≤ {limit} {unit}"),
            found: found.map_or("not measured".into(), |f| format!("{f:.3} {unit}")),
            met: Some(found.is_some_and(|f| f <= limit)),
        })
    };
    bound(
        "edges at 1 m, 0–45° (largest error)",
        max_of(Metric::PolygonEdge, 1.0),
        1.0,
        "%",
    );
    bound(
        "edges at 2 m, 0–45° (largest error)",
        max_of(Metric::PolygonEdge, 2.0),
        2.0,
        "%",
    );
    let corner_1m = summary(report.samples.iter().filter(|s| {
        s.metric == Metric::CornerAngle
            && matches!(s.case, Case::Corner { distance_m, .. } if (distance_m - 1.0).abs() < 1e-9)
    }))
    .map(|(_, max, _, _)| max);
    bound(
        "plane normals at 1 m, 0–45° (largest error)",
        max_of(Metric::PolygonNormal, 1.0),
        0.5,
        "°",
    );
    bound("corner angles at 1 m (largest error)", corner_1m, 0.5, "°");
    bound(
        "polygon areas at 1 m, 0–45° (largest error)",
        max_of(Metric::PolygonArea, 1.0),
        3.0,
        "%",
    );
    bound(
        "surface areas at 1 m, 0–45° (largest error)",
        max_of(Metric::SurfaceAreaSpatial, 1.0),
        3.0,
        "%",
    );
    bound(
        "centroids at 1 m, 0–45° (largest error, of range)",
        max_of(Metric::PolygonCentroid, 1.0),
        1.0,
        "%",
    );
    for metric in COVERED {
        let (covered, n) = coverage(report, metric);
        let share = (n > 0).then(|| 100.0 * covered as f64 / n as f64);
        out.push(TargetCheck {
            name: format!("1σ covers the error: {}", metric_name(metric)),
            limit: "about 68 % (55–80 %)".into(),
            found: share.map_or("not measured".into(), |s| format!("{s:.1} % of {n}")),
            met: match n >= MIN_COVERAGE_SAMPLES {
                true => Some(share.is_some_and(|s| (55.0..=80.0).contains(&s))),
                false => None,
            },
        });
    }
    out
}

/// The quantities whose stated 1σ is checked.
const COVERED: [Metric; 6] = [
    Metric::ClickedEdge,
    Metric::ClickedArea,
    Metric::ClickedCentroid,
    Metric::BoxLength,
    Metric::BoxWidth,
    Metric::BoxHeight,
];

/// How many of a metric's samples lie within their stated 1σ, of how many.
pub fn coverage(report: &AccuracyReport, metric: Metric) -> (usize, usize) {
    let with_sigma = report
        .samples
        .iter()
        .filter(|s| s.metric == metric)
        .filter_map(|s| s.sigma.map(|sigma| s.error.abs() <= sigma));
    with_sigma.fold((0, 0), |(c, n), inside| (c + usize::from(inside), n + 1))
}

fn metric_name(metric: Metric) -> &'static str {
    match metric {
        Metric::PolygonEdge => "3D polygon edges",
        Metric::PolygonArea => "3D polygon areas",
        Metric::PolygonCentroid => "3D polygon centroids",
        Metric::ClickedEdge => "3D polygon edges, clicked vertices",
        Metric::ClickedArea => "3D polygon areas, clicked vertices",
        Metric::ClickedCentroid => "3D polygon centroids, clicked vertices",
        Metric::PolygonNormal => "polygon plane normals",
        Metric::FootprintEdge => "footprint edges",
        Metric::FootprintArea => "footprint areas",
        Metric::SurfaceAreaSpatial => "surface areas (spatial smoothing)",
        Metric::SurfaceAreaMean3 => "surface areas (3×3 mean)",
        Metric::CornerAngle => "corner angles",
        Metric::CornerOffset => "corner wall distances",
        Metric::BoxLength => "box lengths",
        Metric::BoxWidth => "box widths",
        Metric::BoxHeight => "box heights",
        Metric::BoxCentre => "box centres",
    }
}

/// A table of `metric`: a row per distance, a column per `column(case)` value, each cell
/// the mean and largest absolute error.
fn table(
    out: &mut String,
    report: &AccuracyReport,
    metric: Metric,
    column_name: &str,
    column: impl Fn(&Case) -> Option<f64>,
    distance: impl Fn(&Case) -> f64,
) {
    let samples: Vec<&Sample> = report
        .samples
        .iter()
        .filter(|s| s.metric == metric)
        .collect();
    let mut columns: Vec<f64> = samples.iter().filter_map(|s| column(&s.case)).collect();
    columns.sort_by(f64::total_cmp);
    columns.dedup();
    let mut rows: Vec<f64> = samples.iter().map(|s| distance(&s.case)).collect();
    rows.sort_by(f64::total_cmp);
    rows.dedup();
    let _ = writeln!(
        out,
        "\n**{}** — mean / largest |error| (mean signed error) in {}; columns: {column_name}\n",
        metric_name(metric),
        metric.unit()
    );
    let header: Vec<String> = columns.iter().map(|c| format!("{c}")).collect();
    let _ = writeln!(out, "| distance | {} |", header.join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(columns.len()));
    for d in rows {
        let cells: Vec<String> = columns
            .iter()
            .map(|c| {
                let cell = samples.iter().copied().filter(|s| {
                    (distance(&s.case) - d).abs() < 1e-9
                        && column(&s.case).is_some_and(|v| (v - c).abs() < 1e-9)
                });
                summary(cell).map_or("—".into(), |(mean, max, bias, _)| {
                    format!("{mean:.2} / {max:.2} ({bias:+.2})")
                })
            })
            .collect();
        let _ = writeln!(out, "| {d} m | {} |", cells.join(" | "));
    }
}

fn case_distance(case: &Case) -> f64 {
    match *case {
        Case::Rectangle { distance_m, .. }
        | Case::Corner { distance_m, .. }
        | Case::Box { distance_m, .. } => distance_m,
    }
}

/// What `describe` says of the cases run, each once, in the order first run.
fn sizes_run(report: &AccuracyReport, describe: impl Fn(&Case) -> Option<String>) -> String {
    let mut seen: Vec<String> = Vec::new();
    for s in &report.samples {
        if let Some(d) = describe(&s.case) {
            if !seen.contains(&d) {
                seen.push(d);
            }
        }
    }
    seen.join(", ")
}

/// The report as Markdown (docs/ACCURACY.md is this, from a full run).
pub fn markdown(report: &AccuracyReport, command: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# Measurement accuracy\n");
    let _ = writeln!(
        out,
        "Written by `{command}`: {} synthetic cases, {} frames each (independent sensor noise), \
         {} rectangle configurations skipped because the rectangle does not fit in the image. \
         Every frame goes through the renderer (exact geometry; σ_Z = 1.4·10⁻³·Z² noise, \
         disparity quantisation, projector shadows, dead columns), the chain and the methods \
         `kinectd measure` runs. Polygon vertices are placed on the true corners (the methods' \
         own error, which the targets hold) and again as a user clicks them, {CLICK_SIGMA_PX} \
         px (1σ) off in each coordinate (what the stated 1σ assumes and is checked on). Errors are signed found − true; tables give the mean and \
         the largest absolute error over sizes, frames and (for boxes) yaws.\n",
        report.cases, report.frames, report.skipped
    );
    let _ = writeln!(out, "## Targets\n");
    let _ = writeln!(out, "| target | limit | found | met |");
    let _ = writeln!(out, "|---|---|---|---|");
    for t in targets(report) {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            t.name,
            t.limit,
            t.found,
            match t.met {
                Some(true) => "yes".to_string(),
                Some(false) => "**no**".to_string(),
                None => format!("not judged (under {MIN_COVERAGE_SAMPLES} samples)"),
            }
        );
    }
    let tilt = |c: &Case| match *c {
        Case::Rectangle { tilt_deg, .. } => Some(tilt_deg),
        _ => None,
    };
    let _ = writeln!(
        out,
        "\n## Rectangles\n\nRectangles of {} m (width × height) with a wall behind, turned \
         about the vertical axis; the 3D methods beside the per-pixel footprint baseline.",
        sizes_run(report, |c| match c {
            Case::Rectangle { size_m: [w, h], .. } => Some(format!("{w} × {h}")),
            _ => None,
        })
    );
    for metric in [
        Metric::PolygonEdge,
        Metric::ClickedEdge,
        Metric::FootprintEdge,
        Metric::PolygonArea,
        Metric::ClickedArea,
        Metric::FootprintArea,
        Metric::SurfaceAreaSpatial,
        Metric::SurfaceAreaMean3,
        Metric::PolygonCentroid,
        Metric::ClickedCentroid,
        Metric::PolygonNormal,
    ] {
        table(&mut out, report, metric, "turn (°)", tilt, case_distance);
    }
    let inside = |c: &Case| match *c {
        Case::Corner { inside_deg, .. } => Some(inside_deg),
        _ => None,
    };
    let _ = writeln!(
        out,
        "\n## Two-wall corners\n\nTwo walls meeting in a vertical edge at the given distance, \
         the dominant two planes found by RANSAC (15 mm threshold)."
    );
    for metric in [Metric::CornerAngle, Metric::CornerOffset] {
        table(
            &mut out,
            report,
            metric,
            "inside angle (°)",
            inside,
            case_distance,
        );
    }
    let size = |c: &Case| match *c {
        Case::Box { size_m, .. } => Some(size_m[2]),
        _ => None,
    };
    let _ = writeln!(
        out,
        "\n## Boxes\n\nBoxes of {} m (length × width × height) on a floor, the camera \
         {BOX_CAMERA_HEIGHT_M} m above it looking down at the box, turned {}° on the floor; \
         found by `--boxes` (support plane, segmentation, oriented footprint, height). \
         Columns are the boxes' heights.",
        sizes_run(report, |c| match c {
            Case::Box {
                size_m: [l, w, h], ..
            } => Some(format!("{l} × {w} × {h}")),
            _ => None,
        }),
        sizes_run(report, |c| match c {
            Case::Box { yaw_deg, .. } => Some(format!("{yaw_deg}")),
            _ => None,
        })
    );
    for metric in [
        Metric::BoxLength,
        Metric::BoxWidth,
        Metric::BoxHeight,
        Metric::BoxCentre,
    ] {
        table(
            &mut out,
            report,
            metric,
            "box height (m)",
            size,
            case_distance,
        );
    }
    let _ = writeln!(out, "\n## How often the 1σ covers the error\n");
    let _ = writeln!(out, "| quantity | within 1σ | samples |");
    let _ = writeln!(out, "|---|---|---|");
    for metric in COVERED {
        let (c, n) = coverage(report, metric);
        if n > 0 {
            let _ = writeln!(
                out,
                "| {} | {:.1} % | {n} |",
                metric_name(metric),
                100.0 * c as f64 / n as f64
            );
        }
    }
    let _ = writeln!(out, "\n## Refused or failed\n");
    if report.failures.is_empty() {
        let _ = writeln!(out, "None: every method measured every case.");
    }
    for (case, why) in &report.failures {
        let _ = writeln!(out, "- {case:?}: {why}");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_corners_walls_meet_at_its_inside_angle() {
        for inside in CORNERS_DEG {
            let [a, b] = corner_normals(inside);
            let between = a.dot(&b).acos().to_degrees();
            assert!(
                (between - (180.0 - inside)).abs() < 1e-9,
                "{inside}: {between}"
            );
        }
    }

    #[test]
    fn the_rendered_rectangle_lies_where_its_corners_say() {
        let calib = KinectCalibration::kinect_v1_default();
        let case = Case::Rectangle {
            size_m: [0.5, 0.4],
            distance_m: 1.5,
            tilt_deg: 30.0,
        };
        let frame = Renderer::new(&scene_of(&case, 0), &calib)
            .unwrap()
            .render(0);
        let corners = rectangle_corners([0.5, 0.4], 1.5, 30.0);
        let centre = corners.iter().map(|c| c.coords).sum::<Vector3<f64>>() / 4.0;
        let (u, v) = calib.depth_camera.project(&Point3::from(centre)).unwrap();
        let depth = frame.true_depth[v.round() as usize * 640 + u.round() as usize];
        assert!(
            (f64::from(depth) - centre.z).abs() < 0.005,
            "{depth} vs {}",
            centre.z
        );
        assert_eq!(
            frame.labels[v.round() as usize * 640 + u.round() as usize],
            1
        );
    }

    #[test]
    fn rectangles_too_big_for_the_view_are_skipped_not_measured() {
        let calib = KinectCalibration::kinect_v1_default();
        let (cases, skipped) = cases(false, &calib);
        assert!(skipped > 0);
        assert!(!cases.iter().any(|c| matches!(
            c,
            Case::Rectangle { size_m, distance_m, .. } if size_m[0] == 1.0 && *distance_m == 0.6
        )));
        let (quick, _) = super::cases(true, &calib);
        assert!(quick.len() < cases.len() / 4);
    }
}
