//! `kinectd measure FILE.mcap`: replays a recording through the chain and measures the
//! frames asked for — polygons drawn on the depth image, or the dominant planes — printing
//! one JSON object (or a few text lines) per frame, and with `--frame all` a summary.

use std::path::Path;

use nalgebra::{Isometry3, Point3};
use serde_json::{json, Value};
use thiserror::Error;

use crate::calib::KinectCalibration;
use crate::frame::image::DepthImage;
use crate::frame::pointcloud::PointCloud;
use crate::measure::boxes::find_boxes;
use crate::measure::footprint::{footprint, Footprint, PixelScale};
use crate::measure::plane::{PlaneFinder, PlaneFit, PlaneOptions};
use crate::measure::points::{
    depth_pixel, measure_distance, polygon_vertices, PointDistance, PointRefusal, SnappedPoint,
    MAX_SNAP_M,
};
use crate::measure::polygon::{
    depth_polygon_from_rgb, measure_polygon, surface_area, Measured, PolygonMeasurement, Refusal,
    Smoothing,
};
use crate::process::chain::{Chain, ProcessError};
use crate::process::demosaic::DemosaicMethod;
use crate::source::replay::{ReplayOptions, ReplayRate, ReplaySource};
use crate::source::{FrameSource, SourceError};
use crate::stop::StopSignal;

#[derive(Debug, Error)]
pub enum MeasureError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error(transparent)]
    Process(#[from] ProcessError),
    #[error(
        "{path}: holds {captures} captures; frame {frame} is not one of them (they count from 0)"
    )]
    NoSuchFrame {
        path: String,
        frame: u64,
        captures: u64,
    },
    #[error(
        "{path}: no capture at or after {seconds} s (the recording holds {captures} captures)"
    )]
    NoSuchTime {
        path: String,
        seconds: f64,
        captures: u64,
    },
}

/// Which frames are measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrameChoice {
    /// The n-th capture, from 0.
    Index(u64),
    /// The first capture at or after this many seconds from the recording's first.
    Time(f64),
    All,
}

/// Which image a polygon's pixel coordinates are on: the depth image, or the RGB image, whose
/// polygons are carried onto the depth image through the plane the RGB camera sees inside
/// each ([`depth_polygon_from_rgb`]). (`--image`'s help says so, so the variants carry no doc
/// comments of their own for clap to list.)
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum PolygonImage {
    #[default]
    Depth,
    Rgb,
}

/// What is measured on each frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Task {
    /// These polygons, in pixel coordinates of the image given.
    Polygons(Vec<Vec<(f64, f64)>>, PolygonImage),
    /// Up to this many dominant planes.
    Planes(usize),
    /// The support plane and the boxes standing on it.
    Boxes,
    /// Points in the depth camera's frame (metres), as clicked: two give the distance
    /// between the surface points under them, three or more a polygon (`measure::points`).
    Points(Vec<Point3<f64>>),
}

pub struct MeasureOptions {
    pub frames: FrameChoice,
    pub task: Task,
    pub planes: PlaneOptions,
    /// `camera_link` in `base_link`, for centroids in the robot's frame.
    pub base_from_camera: Option<Isometry3<f64>>,
    pub json: bool,
}

/// What the command measured.
#[derive(Debug, Default)]
pub struct MeasureReport {
    pub frames: u64,
    /// Polygons that could not be measured (each said why in its frame's output).
    pub refused: u64,
}

/// Measures the frames of `path` that `options` picks, printing through `print`; `progress`
/// hears how many captures have been read after each one.
pub fn measure_recording(
    path: &Path,
    options: &MeasureOptions,
    stop: &StopSignal,
    print: &mut dyn FnMut(&str),
    progress: &mut dyn FnMut(u64),
) -> Result<MeasureReport, MeasureError> {
    let mut source = ReplaySource::open(
        path,
        ReplayOptions {
            rate: ReplayRate::Max,
            ..ReplayOptions::default()
        },
    )?;
    source.stop_on(stop.clone());
    let calib = source.calibration().clone();
    let mut chain = Chain::new(&calib, DemosaicMethod::default())?;
    let mut measurer = Measurer::new(&calib, options.planes, options.base_from_camera);
    let mut report = MeasureReport::default();
    let mut summary = Summary::default();
    let (mut index, mut first_time) = (0u64, None);
    while let Some(capture) = source.next_capture()? {
        if stop.is_raised() {
            break;
        }
        let time = capture.depth.info.host_wall;
        let first = *first_time.get_or_insert(time);
        let seconds = time.duration_since(first).map_or(0.0, |d| d.as_secs_f64());
        let wanted = match options.frames {
            FrameChoice::Index(n) => index == n,
            FrameChoice::Time(t) => seconds + 1e-9 >= t,
            FrameChoice::All => true,
        };
        if wanted {
            let out = chain.process(&capture.depth, capture.video.as_deref())?;
            let mut m = measurer.measure(&out.metric_depth, &out.cloud, &options.task);
            m.json["frame"] = index.into();
            m.json["time_s"] = seconds.into();
            report.refused += m.refused;
            if let Some(first) = m.polygons.first().and_then(Option::as_ref) {
                summary.add(first);
            }
            match options.json {
                true => print(&m.json.to_string()),
                false => {
                    print(&format!("frame {index} ({seconds:.3} s):"));
                    m.text.iter().for_each(|l| print(l));
                }
            }
            report.frames += 1;
            if options.frames != FrameChoice::All {
                break;
            }
        }
        index += 1;
        progress(index);
    }
    if report.frames == 0 && !stop.is_raised() {
        let path = path.display().to_string();
        return Err(match options.frames {
            FrameChoice::Index(frame) => MeasureError::NoSuchFrame {
                path,
                frame,
                captures: index,
            },
            FrameChoice::Time(seconds) => MeasureError::NoSuchTime {
                path,
                seconds,
                captures: index,
            },
            FrameChoice::All => MeasureError::NoSuchFrame {
                path,
                frame: 0,
                captures: 0,
            },
        });
    }
    if options.frames == FrameChoice::All && matches!(options.task, Task::Polygons(..)) {
        match options.json {
            true => print(&json!({ "summary": summary.to_json() }).to_string()),
            false => summary.text_lines().iter().for_each(|l| print(l)),
        }
    }
    Ok(report)
}

/// What one frame's measurement gives.
pub struct FrameMeasurement {
    /// The frame's JSON object (without its frame number and time, which the caller knows).
    pub json: Value,
    /// The same as text lines.
    pub text: Vec<String>,
    /// Polygons that could not be measured.
    pub refused: u64,
    /// Each polygon's measurement, `None` where refused.
    pub polygons: Vec<Option<PolygonMeasurement>>,
    /// The planes found, largest first.
    pub planes: Vec<PlaneFit>,
    /// The support plane and the boxes on it.
    pub boxes: Option<crate::measure::boxes::Boxes>,
}

/// Measures frames of one camera, with buffers kept from one frame to the next (the
/// command and the live daemon's `/kinectd/measure` service both use it).
pub struct Measurer {
    calib: KinectCalibration,
    planes: PlaneOptions,
    base_from_optical: Option<Isometry3<f64>>,
    scale: PixelScale,
    finder: PlaneFinder,
    filled: Vec<f32>,
    points: Vec<Point3<f32>>,
    depth: Vec<f32>,
    filtered_depth: Vec<f32>,
}

impl Measurer {
    pub fn new(
        calib: &KinectCalibration,
        planes: PlaneOptions,
        base_from_camera: Option<Isometry3<f64>>,
    ) -> Measurer {
        Measurer {
            calib: calib.clone(),
            planes,
            base_from_optical: base_from_optical(base_from_camera),
            scale: PixelScale::of_camera(&calib.depth_camera),
            finder: PlaneFinder::default(),
            filled: Vec::new(),
            points: Vec::new(),
            depth: Vec::new(),
            filtered_depth: Vec::new(),
        }
    }

    /// Plane searches from now on use `options`.
    pub fn set_plane_options(&mut self, options: PlaneOptions) {
        self.planes = options;
    }

    /// Runs `task` on a frame's metric depth and organized cloud.
    pub fn measure(
        &mut self,
        depth: &DepthImage,
        cloud: &PointCloud,
        task: &Task,
    ) -> FrameMeasurement {
        let mut json = json!({});
        let mut text = Vec::new();
        let mut refused = 0;
        let mut measured = Vec::new();
        let mut found_planes = Vec::new();
        let mut found_boxes = None;
        match task {
            Task::Polygons(polygons, image) => {
                let mut items = Vec::new();
                for (k, drawn) in polygons.iter().enumerate() {
                    let on_depth = match image {
                        PolygonImage::Depth => Ok(drawn.clone()),
                        PolygonImage::Rgb => depth_polygon_from_rgb(
                            cloud,
                            &self.calib,
                            drawn,
                            &self.planes,
                            &mut self.finder,
                        ),
                    };
                    let measured_polygon = on_depth.and_then(|polygon| {
                        measure_polygon(
                            cloud,
                            &self.calib,
                            &polygon,
                            &self.planes,
                            &mut self.finder,
                        )
                        .map(|m| (polygon, m))
                        .map_err(|refusal| match refusal {
                            // Said of the vertex the user drew, not of where it landed.
                            Refusal::OffImage { index, .. } if *image == PolygonImage::Rgb => {
                                Refusal::LandsOffDepth {
                                    index,
                                    u: drawn[index].0,
                                    v: drawn[index].1,
                                }
                            }
                            other => other,
                        })
                    });
                    match measured_polygon {
                        Ok((polygon, m)) => {
                            let polygon = &polygon;
                            let by_footprint =
                                footprint(depth, self.scale, polygon, &mut self.filled);
                            text.extend(polygon_text(k, &m, &by_footprint));
                            let mut item = polygon_json(&m, self.base_from_optical.as_ref());
                            if *image == PolygonImage::Rgb {
                                item["depth_polygon"] =
                                    polygon.iter().map(|&(u, v)| json!([u, v])).collect();
                            }
                            item["footprint"] = footprint_json(&by_footprint);
                            for (key, smoothing) in [
                                ("surface_area_m2", Smoothing::Spatial),
                                ("surface_area_mean3_m2", Smoothing::Mean3),
                                ("surface_area_unsmoothed_m2", Smoothing::None),
                            ] {
                                let area = surface_area(
                                    cloud,
                                    polygon,
                                    smoothing,
                                    &mut self.depth,
                                    &mut self.filtered_depth,
                                );
                                item[key] = area.into();
                            }
                            if let Some(base) = &self.base_from_optical {
                                let c = base * m.centroid_m;
                                text.push(format!(
                                    "    centroid in base_link ({:.4}, {:.4}, {:.4}) m",
                                    c.x, c.y, c.z
                                ));
                            }
                            let area = |key: &str| item[key].as_f64().unwrap_or(f64::NAN);
                            text.push(format!(
                                "    surface area {:.5} m² (3×3 mean: {:.5}, unsmoothed: {:.5})",
                                area("surface_area_m2"),
                                area("surface_area_mean3_m2"),
                                area("surface_area_unsmoothed_m2")
                            ));
                            items.push(item);
                            measured.push(Some(m));
                        }
                        Err(refusal) => {
                            refused += 1;
                            text.push(format!("  polygon {k}: not measured: {refusal}"));
                            items.push(json!({ "refused": refusal.to_string() }));
                            measured.push(None);
                        }
                    }
                }
                json["polygons"] = Value::Array(items);
                if polygons.len() > 1 {
                    let (angles, distances) = between_polygons(&measured);
                    for a in angles.as_array().into_iter().flatten() {
                        text.push(format!(
                            "  polygons {} and {}: planes at {:.2}°",
                            a["polygons"][0],
                            a["polygons"][1],
                            a["angle_deg"].as_f64().unwrap_or(f64::NAN)
                        ));
                    }
                    for d in distances.as_array().into_iter().flatten() {
                        text.push(format!(
                            "  polygon {}'s centroid is {:.4} m from polygon {}'s plane",
                            d["centroid_of"],
                            d["distance_m"].as_f64().unwrap_or(f64::NAN),
                            d["plane_of"]
                        ));
                    }
                    json["angles_deg"] = angles;
                    json["distances_m"] = distances;
                }
            }
            Task::Planes(max) => {
                self.points.clear();
                self.points
                    .extend(cloud.points.iter().map(|p| Point3::new(p.x, p.y, p.z)));
                let planes = self.finder.dominant(&self.points, &self.planes, *max);
                let areas = plane_areas(&self.points, &planes, &self.planes, &self.calib);
                for (k, p) in planes.iter().enumerate() {
                    text.push(format!(
                        "  plane {k}: normal ({:.4}, {:.4}, {:.4}), {:.4} m from the camera, rms {:.1} mm, {} points, {:.4} m² seen",
                        four_places(p.plane.normal.x),
                        four_places(p.plane.normal.y),
                        four_places(p.plane.normal.z),
                        -p.plane.offset_m,
                        p.rms_m * 1e3,
                        p.inliers,
                        areas[k]
                    ));
                }
                let angles = plane_angles(&planes);
                for a in &angles {
                    text.push(format!(
                        "  planes {} and {}: {:.2}°",
                        a["planes"][0],
                        a["planes"][1],
                        a["angle_deg"].as_f64().unwrap_or(f64::NAN)
                    ));
                }
                json["planes"] = planes
                    .iter()
                    .zip(&areas)
                    .map(|(p, area)| {
                        let mut v = plane_json(p);
                        v["area_m2"] = (*area).into();
                        v
                    })
                    .collect();
                json["angles_deg"] = Value::Array(angles);
                found_planes = planes;
            }
            Task::Boxes => match find_boxes(cloud, &self.calib, &self.planes, &mut self.finder) {
                None => text.push("  no support plane found".into()),
                Some(found) => {
                    text.push(format!(
                        "  support plane {:.4} m from the camera, {} points",
                        -found.support.plane.offset_m, found.support.inliers
                    ));
                    let mut items = Vec::new();
                    for (k, b) in found.boxes.iter().enumerate() {
                        let sigma = b.sigma_m;
                        text.push(format!(
                            "  box {k}: {:.3} × {:.3} × {:.3} m (± {:.4}, {:.4}, {:.4}), centre ({:.3}, {:.3}, {:.3}) m, yaw {}°, {} points",
                            b.size_m[0],
                            b.size_m[1],
                            b.size_m[2],
                            sigma[0],
                            sigma[1],
                            sigma[2],
                            b.centre_m.x,
                            b.centre_m.y,
                            b.centre_m.z,
                            one_decimal(b.yaw_deg),
                            b.points
                        ));
                        let mut item = json!({
                            "size_m": b.size_m,
                            "centre_m": point_json(&b.centre_m),
                            "yaw_deg": b.yaw_deg,
                            "points": b.points,
                            "sigma": { "size_m": sigma },
                        });
                        if let Some(base) = &self.base_from_optical {
                            let c = base * b.centre_m;
                            text.push(format!(
                                "    centre in base_link ({:.3}, {:.3}, {:.3}) m",
                                c.x, c.y, c.z
                            ));
                            item["centre_base_m"] = point_json(&c);
                        }
                        items.push(item);
                    }
                    json["support_plane"] = plane_json(&found.support);
                    json["boxes"] = Value::Array(items);
                    found_boxes = Some(found);
                }
            },
            Task::Points(points) => return self.measure_points(depth, cloud, points),
        }
        FrameMeasurement {
            json,
            text,
            refused,
            polygons: measured,
            planes: found_planes,
            boxes: found_boxes,
        }
    }

    /// Two points: their distance; three or more: the polygon they outline, measured as one
    /// drawn on the depth image where they land (its output says the points too).
    fn measure_points(
        &mut self,
        depth: &DepthImage,
        cloud: &PointCloud,
        points: &[Point3<f64>],
    ) -> FrameMeasurement {
        let given: Vec<Value> = points.iter().map(point_json).collect();
        if points.len() == 2 {
            let distance = measure_distance(
                cloud,
                &self.calib,
                &points[0],
                &points[1],
                &self.planes,
                &mut self.finder,
            );
            return match distance {
                Ok(d) => FrameMeasurement {
                    text: distance_text(&d),
                    json: json!({ "points_m": given, "distance": distance_json(&d) }),
                    refused: 0,
                    polygons: Vec::new(),
                    planes: Vec::new(),
                    boxes: None,
                },
                Err(refusal) => refused_points(given, &refusal),
            };
        }
        let pixels = polygon_vertices(points).and_then(|vertices| {
            vertices
                .iter()
                .enumerate()
                .map(|(k, p)| depth_pixel(&self.calib, k, p))
                .collect::<Result<Vec<_>, _>>()
        });
        match pixels {
            Ok(pixels) => {
                let task = Task::Polygons(vec![pixels], PolygonImage::Depth);
                let mut measured = self.measure(depth, cloud, &task);
                // Each point must lie on the surface measured, as a distance's ends must: a
                // polygon clicked on another capture is refused, not measured where it lands.
                let plane = measured
                    .polygons
                    .first()
                    .cloned()
                    .flatten()
                    .map(|m| m.plane);
                let off = plane.and_then(|fit| {
                    points.iter().enumerate().find_map(|(index, p)| {
                        let away = fit.plane.distance(p).abs();
                        (away > MAX_SNAP_M).then_some((index, away))
                    })
                });
                if let Some((index, away)) = off {
                    let refusal = PointRefusal::FarFromSurface {
                        index,
                        away_mm: away * 1e3,
                    };
                    return refused_points(given, &refusal);
                }
                measured.json["points_m"] = Value::Array(given);
                measured
            }
            Err(refusal) => refused_points(given, &refusal),
        }
    }
}

/// A measurement of points that could not be made, saying why.
fn refused_points(given: Vec<Value>, refusal: &PointRefusal) -> FrameMeasurement {
    FrameMeasurement {
        json: json!({ "points_m": given, "refused": refusal.to_string() }),
        text: vec![format!("  points: not measured: {refusal}")],
        refused: 1,
        polygons: Vec::new(),
        planes: Vec::new(),
        boxes: None,
    }
}

fn distance_text(d: &PointDistance) -> Vec<String> {
    let mut text = vec![format!(
        "  distance {:.4} ± {:.4} m",
        d.distance_m.value, d.distance_m.sigma
    )];
    for (name, p) in [("from", &d.from), ("to", &d.to)] {
        text.push(format!(
            "    {name} ({:.4}, {:.4}, {:.4}) m on the surface ({:.1} mm from the point given, {} points)",
            p.surface_m.x,
            p.surface_m.y,
            p.surface_m.z,
            p.moved_m * 1e3,
            p.points
        ));
    }
    text
}

fn distance_json(d: &PointDistance) -> Value {
    let end = |p: &SnappedPoint| {
        json!({
            "given_m": point_json(&p.given_m),
            "surface_m": point_json(&p.surface_m),
            "snapped_mm": p.moved_m * 1e3,
            "normal": [p.normal.x, p.normal.y, p.normal.z],
            "points": p.points,
            "sigma": { "along_normal_m": p.sigma_m, "placement_m": p.placement_sigma_m },
        })
    };
    json!({
        "distance_m": d.distance_m.value,
        "sigma": { "distance_m": d.distance_m.sigma },
        "from": end(&d.from),
        "to": end(&d.to),
    })
}

/// `value` with one decimal, a value that rounds to zero without a sign ("0.0", not "-0.0").
fn one_decimal(value: f64) -> String {
    match format!("{value:.1}") {
        text if text == "-0.0" => "0.0".into(),
        text => text,
    }
}

/// The optical frame in `base_link`, when the camera's pose is known.
fn base_from_optical(base_from_camera: Option<Isometry3<f64>>) -> Option<Isometry3<f64>> {
    base_from_camera.map(|b| b * crate::channels::codec::link_from_optical())
}

fn point_json(p: &Point3<f64>) -> Value {
    json!([p.x, p.y, p.z])
}

/// The area of each plane the camera sees: every inlier (claimed by the first plane that
/// holds it, as the search claimed them) covers its pixel's footprint on the plane.
fn plane_areas(
    points: &[Point3<f32>],
    planes: &[PlaneFit],
    options: &PlaneOptions,
    calib: &KinectCalibration,
) -> Vec<f64> {
    let pixel = 1.0 / (calib.depth_camera.fx * calib.depth_camera.fy);
    let mut areas = vec![0.0; planes.len()];
    for p in points.iter().filter(|p| p.z.is_finite()) {
        let q = Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
        let Some(k) = planes
            .iter()
            .position(|f| crate::measure::plane::is_inlier(&f.plane, p, options))
        else {
            continue;
        };
        // A pixel sees the solid angle cos³α/(fx·fy) (α off the optical axis); at the ray's
        // length Z/cosα, meeting the plane at θ, that is Z²·cosα/(fx·fy·cosθ) of it, and
        // cosα/cosθ is Z/|n·p|.
        let facing = planes[k].plane.normal.dot(&q.coords).abs();
        let norm = q.coords.norm();
        areas[k] += q.z.powi(3) * pixel / facing.max(0.05 * norm);
    }
    areas
}

fn plane_json(p: &PlaneFit) -> Value {
    json!({
        "normal": [p.plane.normal.x, p.plane.normal.y, p.plane.normal.z],
        "offset_m": p.plane.offset_m,
        "rms_m": p.rms_m,
        "inliers": p.inliers,
        "centroid_m": point_json(&p.centroid),
    })
}

fn polygon_json(m: &PolygonMeasurement, base_from_optical: Option<&Isometry3<f64>>) -> Value {
    let values = |v: &[Measured]| v.iter().map(|m| m.value).collect::<Vec<_>>();
    let sigmas = |v: &[Measured]| v.iter().map(|m| m.sigma).collect::<Vec<_>>();
    let mut out = json!({
        "vertices_m": m.vertices_m.iter().map(point_json).collect::<Vec<_>>(),
        "extrapolated": m.outside_px.iter().map(|d| *d > 0.0).collect::<Vec<_>>(),
        "edges_m": values(&m.edges_m),
        "diagonals_m": values(&m.diagonals_m),
        "perimeter_m": m.perimeter_m.value,
        "area_m2": m.area_m2.value,
        "centroid_m": point_json(&m.centroid_m),
        "plane": plane_json(&m.plane),
        "points": m.points,
        "sigma": {
            "edges_m": sigmas(&m.edges_m),
            "diagonals_m": sigmas(&m.diagonals_m),
            "perimeter_m": m.perimeter_m.sigma,
            "area_m2": m.area_m2.sigma,
            "centroid_m": m.centroid_sigma_m,
        },
    });
    if let Some(base) = base_from_optical {
        out["centroid_base_m"] = point_json(&(base * m.centroid_m));
    }
    out
}

fn footprint_json(f: &Footprint) -> Value {
    json!({ "edges_m": f.edges_m, "width_m": f.width_m, "height_m": f.height_m })
}

fn polygon_text(k: usize, m: &PolygonMeasurement, by_footprint: &Footprint) -> Vec<String> {
    let edges: Vec<String> = m
        .edges_m
        .iter()
        .map(|e| format!("{:.4} ± {:.4}", e.value, e.sigma))
        .collect();
    let mut lines = vec![
        format!("  polygon {k}: edges {} m", edges.join(", ")),
        format!(
            "    perimeter {:.4} ± {:.4} m, area {:.5} ± {:.5} m², centroid ({:.4}, {:.4}, {:.4}) m, {} points, plane rms {:.1} mm",
            m.perimeter_m.value,
            m.perimeter_m.sigma,
            m.area_m2.value,
            m.area_m2.sigma,
            m.centroid_m.x,
            m.centroid_m.y,
            m.centroid_m.z,
            m.points,
            m.plane.rms_m * 1e3
        ),
        format!(
            "    per-pixel footprint (the published baseline): edges {} m",
            by_footprint
                .edges_m
                .iter()
                .map(|e| match e {
                    Some(e) => format!("{e:.4}"),
                    None => "n/a (an end off the image)".to_string(),
                })
                .collect::<Vec<_>>()
                .join(", ")
        ),
    ];
    for (index, outside) in m.outside_px.iter().enumerate() {
        if *outside > 0.0 {
            lines.push(format!(
                "    vertex {index} extrapolated on the plane: {outside:.1} px off the image"
            ));
        }
    }
    lines
}

/// Angles between every two measured polygons' planes, and each centroid's distance from
/// every other polygon's plane.
fn between_polygons(measured: &[Option<PolygonMeasurement>]) -> (Value, Value) {
    let mut angles = Vec::new();
    let mut distances = Vec::new();
    for (i, a) in measured.iter().enumerate() {
        for (j, b) in measured.iter().enumerate() {
            let (Some(a), Some(b)) = (a, b) else { continue };
            if i < j {
                angles.push(json!({
                    "polygons": [i, j],
                    "angle_deg": a.plane.plane.angle_deg(&b.plane.plane),
                }));
            }
            if i != j {
                distances.push(json!({
                    "centroid_of": i,
                    "plane_of": j,
                    "distance_m": b.plane.plane.distance(&a.centroid_m).abs(),
                }));
            }
        }
    }
    (Value::Array(angles), Value::Array(distances))
}

fn plane_angles(planes: &[PlaneFit]) -> Vec<Value> {
    let mut out = Vec::new();
    for i in 0..planes.len() {
        for j in i + 1..planes.len() {
            out.push(json!({
                "planes": [i, j],
                "angle_deg": planes[i].plane.angle_deg(&planes[j].plane),
            }));
        }
    }
    out
}

/// Means and standard deviations of the first polygon's figures over frames.
#[derive(Default)]
struct Summary {
    count: u64,
    edges: Vec<Vec<f64>>,
    area: Vec<f64>,
    perimeter: Vec<f64>,
}

impl Summary {
    fn add(&mut self, m: &PolygonMeasurement) {
        self.count += 1;
        if self.edges.len() < m.edges_m.len() {
            self.edges.resize(m.edges_m.len(), Vec::new());
        }
        for (k, e) in m.edges_m.iter().enumerate() {
            self.edges[k].push(e.value);
        }
        self.area.push(m.area_m2.value);
        self.perimeter.push(m.perimeter_m.value);
    }

    fn text_lines(&self) -> Vec<String> {
        let mut lines = vec![format!(
            "summary over {} measurement(s) (mean ± standard deviation):",
            self.count
        )];
        for (k, e) in self.edges.iter().enumerate() {
            let (mean, std) = mean_std(e);
            lines.push(format!("  edge {k}: {mean:.5} ± {std:.5} m"));
        }
        let (mean, std) = mean_std(&self.perimeter);
        lines.push(format!("  perimeter: {mean:.5} ± {std:.5} m"));
        let (mean, std) = mean_std(&self.area);
        lines.push(format!("  area: {mean:.6} ± {std:.6} m²"));
        lines
    }

    fn to_json(&self) -> Value {
        let stats = |v: &[f64]| {
            let (mean, std) = mean_std(v);
            json!({ "mean": mean, "std": std, "n": v.len() })
        };
        json!({
            "edges_m": self.edges.iter().map(|e| stats(e)).collect::<Vec<_>>(),
            "perimeter_m": stats(&self.perimeter),
            "area_m2": stats(&self.area),
        })
    }
}

/// The mean and the sample standard deviation.
fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

/// A polygon written as `u,v u,v u,v …` (depth-image pixels).
pub fn parse_polygon(text: &str) -> Result<Vec<(f64, f64)>, String> {
    let vertices = text
        .split_whitespace()
        .map(|pair| {
            let (u, v) = pair
                .split_once(',')
                .ok_or_else(|| format!("`{pair}` is not u,v"))?;
            let number = |s: &str| {
                s.trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| format!("`{pair}`: `{s}` is not a number"))
            };
            Ok((number(u)?, number(v)?))
        })
        .collect::<Result<Vec<_>, String>>()?;
    if vertices.len() < 3 {
        return Err(format!(
            "a polygon needs at least 3 vertices (\"u,v u,v u,v\"), not {}",
            vertices.len()
        ));
    }
    Ok(vertices)
}

/// `x` as printed with four decimals, without the sign of a value that rounds to zero
/// (`-0.0000` reads like a measurement of something).
fn four_places(x: f64) -> f64 {
    (x * 1e4).round() / 1e4 + 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygons_parse_from_pixel_pairs_and_bad_ones_say_why() {
        assert_eq!(
            parse_polygon("10,20 30.5,20 30,40"),
            Ok(vec![(10.0, 20.0), (30.5, 20.0), (30.0, 40.0)])
        );
        assert!(parse_polygon("10,20 30,20")
            .unwrap_err()
            .contains("3 vertices"));
        assert!(parse_polygon("10,20 30;20 1,1")
            .unwrap_err()
            .contains("30;20"));
        assert!(parse_polygon("10,20 x,20 1,1").unwrap_err().contains("`x`"));
        assert!(parse_polygon("10,20 nan,20 1,1").is_err());
    }
}
