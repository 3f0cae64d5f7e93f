//! Measuring by points in space, as a person clicks them in a 3D view (`/clicked_point`) or
//! types them (`kinectd measure --points`): two points give the distance between the surface
//! points under them; three or more, a polygon measured as one drawn on the depth image is.
//!
//! A clicked point lies near a surface, never exactly on it (a viewer picks a rendered
//! point, a person types a rounded one): each is snapped to the surface the capture saw
//! around it, the plane of the valid points within [`SNAP_RADIUS_PX`] pixels of where it
//! projects, which also averages away most of one pixel's depth noise.

use nalgebra::{Point3, Vector3};
use thiserror::Error;

use crate::calib::KinectCalibration;
use crate::frame::pointcloud::PointCloud;
use crate::measure::noise;
use crate::measure::plane::{PlaneFinder, PlaneOptions};
use crate::measure::polygon::{Measured, CLICK_SIGMA_PX};

/// A point is snapped to the surface seen within this many pixels (each way) of it.
pub const SNAP_RADIUS_PX: usize = 4;
/// Fewer valid points than this around a point give no surface to snap to.
pub const MIN_SNAP_POINTS: usize = 12;
/// A point farther than this from the surface under it was not on this capture's surface.
pub const MAX_SNAP_M: f64 = 0.03;
/// At most this many points a measurement (as a measured polygon's vertices).
pub const MAX_POINTS: usize = 256;
/// The last of three or more points this close to the first closes the polygon (it is the
/// closing click, not a vertex).
pub const CLOSE_M: f64 = 0.02;

/// Why a point cannot be measured.
#[derive(Debug, Error, PartialEq)]
pub enum PointRefusal {
    #[error("point {index} is not a finite position")]
    NotFinite { index: usize },
    #[error("point {index} is not in front of the depth camera (z ≤ 0 in its frame)")]
    BehindCamera { index: usize },
    #[error("point {index} lands at pixel ({u:.1}, {v:.1}), off the depth image")]
    OffImage { index: usize, u: f64, v: f64 },
    #[error("point {index}: only {found} valid depth points within {SNAP_RADIUS_PX} px (at least {MIN_SNAP_POINTS} needed to find the surface)")]
    NoSurface { index: usize, found: usize },
    #[error("point {index}: the points around it lie on no one plane")]
    NotFlat { index: usize },
    #[error("point {index} is {away_mm:.0} mm from the surface under it (at most {} mm): was it picked on this capture?", MAX_SNAP_M * 1e3)]
    FarFromSurface { index: usize, away_mm: f64 },
    #[error("{vertices} vertices: a polygon needs three or more (a last point within {} mm of the first closes it)", CLOSE_M * 1e3)]
    TooFewVertices { vertices: usize },
}

/// A point on the surface under a given one.
#[derive(Clone, Debug, PartialEq)]
pub struct SnappedPoint {
    /// The point as given (metres, depth camera frame).
    pub given_m: Point3<f64>,
    /// The nearest point of the surface plane around it.
    pub surface_m: Point3<f64>,
    /// How far it was moved onto the surface.
    pub moved_m: f64,
    /// The surface's normal there (towards the camera).
    pub normal: Vector3<f64>,
    /// 1σ of the surface point along the normal.
    pub sigma_m: f64,
    /// 1σ of where on the surface the point was meant ([`CLICK_SIGMA_PX`] at its depth),
    /// each way along the surface: what a click's placement leaves open.
    pub placement_sigma_m: f64,
    /// Valid depth points the surface was fitted to.
    pub points: usize,
}

/// The distance between two snapped points, with its 1σ.
#[derive(Clone, Debug, PartialEq)]
pub struct PointDistance {
    pub from: SnappedPoint,
    pub to: SnappedPoint,
    pub distance_m: Measured,
}

/// The points of a polygon given in space: the last one dropped when it closes the polygon
/// on the first; fewer than three vertices are refused.
pub fn polygon_vertices(points: &[Point3<f64>]) -> Result<&[Point3<f64>], PointRefusal> {
    let closed = points.len() >= 3 && (points[points.len() - 1] - points[0]).norm() <= CLOSE_M;
    let vertices = match closed {
        true => &points[..points.len() - 1],
        false => points,
    };
    match vertices.len() {
        0..=2 => Err(PointRefusal::TooFewVertices {
            vertices: vertices.len(),
        }),
        _ => Ok(vertices),
    }
}

/// Where `point` lands in the depth image's pixel coordinates (those polygons are drawn in),
/// on the image or off it (a polygon's vertex may lie a little off it, as `--polygon`'s).
pub fn depth_pixel(
    calib: &KinectCalibration,
    index: usize,
    point: &Point3<f64>,
) -> Result<(f64, f64), PointRefusal> {
    if !point.coords.iter().all(|c| c.is_finite()) {
        return Err(PointRefusal::NotFinite { index });
    }
    let (u, v) = calib
        .depth_camera
        .project(point)
        .ok_or(PointRefusal::BehindCamera { index })?;
    // The cloud's pixel (u, v) is the camera's pixel (u, v) + the IR offset.
    Ok((u - calib.ir_offset_px[0], v - calib.ir_offset_px[1]))
}

/// `point` moved onto the surface of `cloud` around it.
pub fn snap_to_surface(
    cloud: &PointCloud,
    calib: &KinectCalibration,
    index: usize,
    point: &Point3<f64>,
    options: &PlaneOptions,
    finder: &mut PlaneFinder,
) -> Result<SnappedPoint, PointRefusal> {
    let (u, v) = depth_pixel(calib, index, point)?;
    let on_image = (-0.5..cloud.width as f64 - 0.5).contains(&u)
        && (-0.5..cloud.height as f64 - 0.5).contains(&v);
    if !on_image {
        return Err(PointRefusal::OffImage { index, u, v });
    }
    let (cu, cv) = (u.round() as usize, v.round() as usize);
    let mut around = Vec::with_capacity((2 * SNAP_RADIUS_PX + 1).pow(2));
    for row in cv.saturating_sub(SNAP_RADIUS_PX)..(cv + SNAP_RADIUS_PX + 1).min(cloud.height) {
        for column in cu.saturating_sub(SNAP_RADIUS_PX)..(cu + SNAP_RADIUS_PX + 1).min(cloud.width)
        {
            let p = &cloud.points[row * cloud.width + column];
            if p.is_valid() {
                around.push(Point3::new(p.x, p.y, p.z));
            }
        }
    }
    if around.len() < MIN_SNAP_POINTS {
        return Err(PointRefusal::NoSurface {
            index,
            found: around.len(),
        });
    }
    // The window's planes (at an object's edge, a face and what lies beside or behind it),
    // and of them the one the point is nearest: the face it was clicked on.
    let plane_options = PlaneOptions {
        min_inliers: MIN_SNAP_POINTS,
        ..*options
    };
    let fit = finder
        .dominant(&around, &plane_options, 3)
        .into_iter()
        .min_by(|a, b| {
            a.plane
                .distance(point)
                .abs()
                .total_cmp(&b.plane.distance(point).abs())
        })
        .ok_or(PointRefusal::NotFlat { index })?;
    let away = fit.plane.distance(point);
    if away.abs() > MAX_SNAP_M {
        return Err(PointRefusal::FarFromSurface {
            index,
            away_mm: away.abs() * 1e3,
        });
    }
    let surface = point - fit.plane.normal * away;
    Ok(SnappedPoint {
        given_m: *point,
        surface_m: surface,
        moved_m: away.abs(),
        normal: fit.plane.normal,
        sigma_m: noise::plane_depth_sigma(surface.z, fit.rms_m, fit.inliers),
        // Half a pixel across the image is this much across the surface, more where the
        // surface is seen obliquely.
        placement_sigma_m: CLICK_SIGMA_PX * surface.z
            / calib.depth_camera.fx
            / fit
                .plane
                .normal
                .dot(&surface.coords.normalize())
                .abs()
                .max(0.2),
        points: fit.inliers,
    })
}

/// The distance between the surface points under `from` and `to`. Its 1σ: each end's
/// uncertainty along its surface normal and its placement on the surface, each as far as it
/// lies along the line between them.
pub fn measure_distance(
    cloud: &PointCloud,
    calib: &KinectCalibration,
    from: &Point3<f64>,
    to: &Point3<f64>,
    options: &PlaneOptions,
    finder: &mut PlaneFinder,
) -> Result<PointDistance, PointRefusal> {
    let from = snap_to_surface(cloud, calib, 0, from, options, finder)?;
    let to = snap_to_surface(cloud, calib, 1, to, options, finder)?;
    let line = to.surface_m - from.surface_m;
    let length = line.norm();
    let along = |p: &SnappedPoint| {
        let cos = match length > 0.0 {
            true => p.normal.dot(&line).abs() / length,
            false => 1.0,
        };
        (p.sigma_m * cos).hypot(p.placement_sigma_m * (1.0 - cos * cos).max(0.0).sqrt())
    };
    let sigma = along(&from).hypot(along(&to));
    Ok(PointDistance {
        from,
        to,
        distance_m: Measured {
            value: length,
            sigma,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    #[test]
    fn a_last_point_near_the_first_closes_the_polygon_and_is_no_vertex() {
        let square = [
            p(0., 0., 1.),
            p(0.1, 0., 1.),
            p(0.1, 0.1, 1.),
            p(0., 0.1, 1.),
        ];
        let mut clicked = square.to_vec();
        clicked.push(p(0.005, 0.0, 1.0));
        assert_eq!(polygon_vertices(&clicked).unwrap(), &square);
        assert_eq!(polygon_vertices(&square).unwrap(), &square);
    }

    #[test]
    fn a_triangle_is_a_polygon_and_two_points_are_not() {
        let triangle = [p(0., 0., 1.), p(0.1, 0., 1.), p(0., 0.1, 1.)];
        assert_eq!(polygon_vertices(&triangle).unwrap().len(), 3);
        assert_eq!(
            polygon_vertices(&triangle[..2]),
            Err(PointRefusal::TooFewVertices { vertices: 2 })
        );
        // Two points and the closing click are no polygon.
        let back = [triangle[0], triangle[1], p(0.005, 0.0, 1.0)];
        assert_eq!(
            polygon_vertices(&back),
            Err(PointRefusal::TooFewVertices { vertices: 2 })
        );
    }

    #[test]
    fn points_behind_the_camera_off_the_image_or_not_finite_are_refused() {
        let calib = KinectCalibration::kinect_v1_default();
        assert_eq!(
            depth_pixel(&calib, 0, &p(0.0, 0.0, -1.0)),
            Err(PointRefusal::BehindCamera { index: 0 })
        );
        let cloud = PointCloud::organized(640, 480);
        let mut finder = PlaneFinder::default();
        let options = PlaneOptions::default();
        assert!(matches!(
            snap_to_surface(&cloud, &calib, 1, &p(5.0, 0.0, 1.0), &options, &mut finder),
            Err(PointRefusal::OffImage { index: 1, .. })
        ));
        assert_eq!(
            snap_to_surface(&cloud, &calib, 0, &p(0.0, 0.0, 1.0), &options, &mut finder),
            Err(PointRefusal::NoSurface { index: 0, found: 0 })
        );
        assert_eq!(
            depth_pixel(&calib, 2, &p(f64::NAN, 0.0, 1.0)),
            Err(PointRefusal::NotFinite { index: 2 })
        );
        let (u, v) = depth_pixel(&calib, 0, &p(0.0, 0.0, 1.0)).unwrap();
        assert!(
            (u - 320.0).abs() < 20.0 && (v - 240.0).abs() < 20.0,
            "{u} {v}"
        );
    }
}
