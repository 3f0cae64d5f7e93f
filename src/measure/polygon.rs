//! A flat object's dimensions from a polygon drawn on the depth image: the plane of the valid
//! points inside it (RANSAC, then least squares), each vertex's ray met with that plane, and
//! from those 3D vertices the edges, diagonals, perimeter, area and centroid, each with a 1σ.
//! A vertex a little off the image (an object partly out of frame, a detector's box) is
//! extrapolated on that plane, with a wider σ. A polygon that cannot be measured says why.

use nalgebra::{Matrix2, Matrix3, Point3, Vector2, Vector3};
use thiserror::Error;

use crate::calib::KinectCalibration;
use crate::frame::pointcloud::PointCloud;
use crate::measure::noise;
use crate::measure::plane::{PlaneFinder, PlaneFit, PlaneOptions};
use crate::process::filter::{DepthFilters, FilterSpec};

/// Fewer valid points inside a polygon than this give no trustworthy plane.
pub const MIN_POLYGON_POINTS: usize = 50;
/// How far (1σ, pixels, each coordinate) a vertex is taken to be from where it was meant:
/// the placement every polygon's uncertainty assumes.
pub const CLICK_SIGMA_PX: f64 = 0.5;
/// A ray meeting the plane at less than this angle (between ray and plane) is grazing.
pub const MIN_RAY_ANGLE_DEG: f64 = 10.0;
/// A vertex at most this share of the image's width (height) beyond its left or right (top
/// or bottom) edge is extrapolated on the region's plane; one farther is refused.
pub const EXTRAPOLATION_MARGIN: f64 = 0.10;

#[derive(Clone, Debug, Error, PartialEq)]
pub enum Refusal {
    #[error("a polygon needs at least 3 vertices, not {0}")]
    TooFewVertices(usize),
    #[error("vertex {index} repeats the one before it (a double click?): give each corner once")]
    RepeatedVertex { index: usize },
    #[error(
        "vertex {index} ({u}, {v}) is off the {width}x{height} {image} image by more than the {} % margin ({:.0} px across, {:.0} px down) within which a vertex is extrapolated on the region's plane",
        EXTRAPOLATION_MARGIN * 100.0,
        EXTRAPOLATION_MARGIN * *width as f64,
        EXTRAPOLATION_MARGIN * *height as f64
    )]
    OffImage {
        index: usize,
        u: f64,
        v: f64,
        width: usize,
        height: usize,
        image: &'static str,
    },
    #[error("vertex {index} ({u}, {v}) of the RGB image lands off the depth image by more than the {} % margin within which a vertex is extrapolated", EXTRAPOLATION_MARGIN * 100.0)]
    LandsOffDepth { index: usize, u: f64, v: f64 },
    #[error(
        "vertex {index} ({u}, {v}) has no ray: the camera's distortion model does not invert there"
    )]
    NoRay { index: usize, u: f64, v: f64 },
    #[error("only {found} valid depth points inside the polygon; at least {needed} are needed")]
    TooFewPoints { found: usize, needed: usize },
    #[error("the points inside the polygon are not flat: no plane holds {needed} of them within {threshold_mm} mm")]
    NotFlat { needed: usize, threshold_mm: f64 },
    #[error("vertex {index}'s ray meets the plane at {angle_deg:.1}°, too grazing to measure (under {MIN_RAY_ANGLE_DEG}°)")]
    Grazing { index: usize, angle_deg: f64 },
}

/// A measurement with its 1σ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measured {
    pub value: f64,
    pub sigma: f64,
}

/// What a polygon measures.
#[derive(Clone, Debug, PartialEq)]
pub struct PolygonMeasurement {
    /// The vertices on the plane, in the depth camera's frame (metres).
    pub vertices_m: Vec<Point3<f64>>,
    /// How far (pixels) each vertex lies off the depth image, 0 on it; a vertex off it was
    /// extrapolated on the plane.
    pub outside_px: Vec<f64>,
    /// Edge k joins vertex k to vertex k+1 (the last back to the first).
    pub edges_m: Vec<Measured>,
    /// For a quadrilateral its two diagonals (0–2, 1–3); none otherwise.
    pub diagonals_m: Vec<Measured>,
    pub perimeter_m: Measured,
    pub area_m2: Measured,
    /// The centroid of the polygon on the plane, and the 1σ of its position (metres, the
    /// three axes together).
    pub centroid_m: Point3<f64>,
    pub centroid_sigma_m: f64,
    pub plane: PlaneFit,
    /// Valid depth points inside the polygon.
    pub points: usize,
}

/// Measures the polygon `vertices` (depth-image pixel coordinates, in order around it) on
/// the organized `cloud` made with `calib`. A vertex off the image, within
/// [`EXTRAPOLATION_MARGIN`] of it, is extrapolated on the plane of the points inside.
pub fn measure_polygon(
    cloud: &PointCloud,
    calib: &KinectCalibration,
    vertices: &[(f64, f64)],
    options: &PlaneOptions,
    finder: &mut PlaneFinder,
) -> Result<PolygonMeasurement, Refusal> {
    let outside_px = check_vertices(vertices, cloud.width, cloud.height, "depth")?;
    let inside = points_inside(cloud, vertices);
    let fit = region_plane(&inside, options, finder)?;
    let plane = fit.plane;
    let tilt = PlaneTilt::of(&inside, &fit, options);
    let offset = calib.ir_offset_px;
    let camera = &calib.depth_camera;
    let ray_at = |u: f64, v: f64| camera.ray(u + offset[0], v + offset[1]);
    let on_plane = |u: f64, v: f64| ray_at(u, v).and_then(|ray| plane.intersect_ray(&ray));
    let mut corners = Vec::with_capacity(vertices.len());
    // How far (1σ, metres) each vertex may lie from where it was placed, as independent
    // moves: along u and along v for its placement on the image, and along its ray for the
    // plane's tilt where it was extrapolated.
    let mut moves = Vec::with_capacity(vertices.len());
    for (index, &(u, v)) in vertices.iter().enumerate() {
        let grazing = |angle_deg| Refusal::Grazing { index, angle_deg };
        let ray = ray_at(u, v).ok_or(Refusal::NoRay { index, u, v })?;
        let corner = plane.intersect_ray(&ray).ok_or(grazing(0.0))?;
        let facing = plane.normal.dot(&ray).abs() / ray.norm();
        let angle_deg = facing.min(1.0).asin().to_degrees();
        if angle_deg < MIN_RAY_ANGLE_DEG {
            return Err(grazing(angle_deg));
        }
        let sigma_px = placement_sigma_px(outside_px[index]);
        let step = |du: f64, dv: f64| -> Result<Vector3<f64>, Refusal> {
            let a = on_plane(u - du, v - dv).ok_or(grazing(angle_deg))?;
            let b = on_plane(u + du, v + dv).ok_or(grazing(angle_deg))?;
            Ok((b - a) / 2.0 * sigma_px)
        };
        // Off the image no point near the vertex holds the plane: an error in its tilt
        // carries the vertex along its ray by its distance from the surface over the cosine.
        let along_ray = match outside_px[index] > 0.0 {
            true => ray.normalize() * tilt.sigma_at(&corner) / facing,
            false => Vector3::zeros(),
        };
        moves.push([step(1.0, 0.0)?, step(0.0, 1.0)?, along_ray]);
        corners.push(corner);
    }
    let depth = fit.centroid.z;
    // The plane's distance is known to the sensor's noise over the points that fit it; an
    // error in it scales every length by the same share.
    let relative = noise::plane_depth_sigma(depth, fit.rms_m, fit.inliers) / depth;
    // The variance a quantity gains from the vertices' moves when it changes by
    // `gradient[k]` per metre vertex k moves.
    let placement = |gradient: &dyn Fn(usize) -> Vector3<f64>| -> f64 {
        (0..moves.len())
            .map(|k| {
                let g = gradient(k);
                moves[k].iter().map(|m| g.dot(m).powi(2)).sum::<f64>()
            })
            .sum()
    };
    let n = corners.len();
    let length = |a: usize, b: usize| {
        let value = (corners[b] - corners[a]).norm();
        let along = (corners[b] - corners[a]) / value.max(1e-12);
        let variance = placement(&|k| match k {
            k if k == a => -along,
            k if k == b => along,
            _ => Vector3::zeros(),
        });
        Measured {
            value,
            sigma: (variance + (value * relative).powi(2)).sqrt(),
        }
    };
    let edges_m: Vec<Measured> = (0..n).map(|k| length(k, (k + 1) % n)).collect();
    let diagonals_m = match n {
        4 => vec![length(0, 2), length(1, 3)],
        _ => Vec::new(),
    };
    let unit = |a: usize, b: usize| (corners[b] - corners[a]).normalize();
    let perimeter = edges_m.iter().map(|e| e.value).sum::<f64>();
    let perimeter_variance = placement(&|k| unit((k + n - 1) % n, k) - unit(k, (k + 1) % n));
    let area = polygon_area(&corners, &plane.normal);
    // Moving vertex k changes the area by half the cross product of its neighbours' chord
    // with the normal; the plane's distance scales it by twice the length's share.
    let area_variance = placement(&|k| {
        (corners[(k + 1) % n] - corners[(k + n - 1) % n]).cross(&plane.normal) / 2.0
    });
    let centroid = Point3::from(corners.iter().map(|c| c.coords).sum::<Vector3<f64>>() / n as f64);
    // The centroid moves by 1/n of each vertex's move, and along its line of sight with the
    // plane's distance; its 1σ is of its position (all three axes together).
    let centroid_variance: f64 = moves
        .iter()
        .flatten()
        .map(|m| m.norm_squared() / (n * n) as f64)
        .sum::<f64>()
        + (centroid.coords.norm() * relative).powi(2);
    Ok(PolygonMeasurement {
        vertices_m: corners,
        outside_px,
        edges_m,
        diagonals_m,
        perimeter_m: Measured {
            value: perimeter,
            sigma: (perimeter_variance + (perimeter * relative).powi(2)).sqrt(),
        },
        area_m2: Measured {
            value: area,
            sigma: (area_variance + (2.0 * area * relative).powi(2)).sqrt(),
        },
        centroid_sigma_m: centroid_variance.sqrt(),
        centroid_m: centroid,
        plane: fit,
        points: inside.len(),
    })
}

/// How far (1σ, pixels, each coordinate) a vertex `outside_px` off the image lies from
/// where it was put. On the image it is [`CLICK_SIGMA_PX`]; off it nothing on the image
/// shows where the corner is, which may be anywhere between the image's edge and where it
/// was put: uniform over that distance, `d/√12`, added to the click's.
pub fn placement_sigma_px(outside_px: f64) -> f64 {
    (CLICK_SIGMA_PX.powi(2) + outside_px.powi(2) / 12.0).sqrt()
}

/// How well the tilt of a region's plane is known, for vertices extrapolated beyond the
/// points that fit it: the plane's height over the inliers is a least-squares line in each
/// direction on the plane, so at an offset r from their centroid it is off by
/// σ·√(rᵀS⁻¹r), S the inliers' scatter on the plane and σ one point's noise.
struct PlaneTilt {
    centroid: Point3<f64>,
    axes: [Vector3<f64>; 2],
    inverse_scatter: Matrix2<f64>,
    point_sigma_m: f64,
}

impl PlaneTilt {
    /// The tilt of `fit`, from its inliers among `points`.
    fn of(points: &[Point3<f32>], fit: &PlaneFit, options: &PlaneOptions) -> PlaneTilt {
        let n = fit.plane.normal;
        let helper = match n.x.abs() < 0.9 {
            true => Vector3::x(),
            false => Vector3::y(),
        };
        let first = (helper - n * n.dot(&helper)).normalize();
        let axes = [first, n.cross(&first)];
        let scatter3: Matrix3<f64> = points
            .iter()
            .filter(|p| crate::measure::plane::is_inlier(&fit.plane, p, options))
            .map(|p| {
                let r = Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z)) - fit.centroid;
                r * r.transpose()
            })
            .sum();
        let scatter = Matrix2::from_fn(|i, j| axes[i].dot(&(scatter3 * axes[j])));
        PlaneTilt {
            centroid: fit.centroid,
            axes,
            inverse_scatter: scatter
                .pseudo_inverse(f64::EPSILON)
                .expect("the tolerance is not negative"),
            point_sigma_m: fit.rms_m.max(noise::pixel_depth_sigma(fit.centroid.z)),
        }
    }

    /// 1σ of the plane's distance from the true surface at `p` (on the plane).
    fn sigma_at(&self, p: &Point3<f64>) -> f64 {
        let r = p - self.centroid;
        let r = Vector2::new(r.dot(&self.axes[0]), r.dot(&self.axes[1]));
        self.point_sigma_m * r.dot(&(self.inverse_scatter * r)).sqrt()
    }
}

/// A polygon drawn on the RGB image (`vertices` in its pixels) as the same polygon on the
/// depth image: the plane of the cloud's points that the RGB camera sees inside it (RANSAC
/// and least squares, as [`measure_polygon`] fits), each vertex's RGB ray met with that
/// plane, and the point projected into the depth image. Measuring the result with
/// [`measure_polygon`] gives the object's size, whichever image it was drawn on. A vertex
/// off the RGB image within [`EXTRAPOLATION_MARGIN`] is carried the same way; whether it
/// is extrapolated is said of where it lands on the depth image.
pub fn depth_polygon_from_rgb(
    cloud: &PointCloud,
    calib: &KinectCalibration,
    vertices: &[(f64, f64)],
    options: &PlaneOptions,
    finder: &mut PlaneFinder,
) -> Result<Vec<(f64, f64)>, Refusal> {
    let rgb = &calib.rgb_camera;
    check_vertices(vertices, rgb.width as usize, rgb.height as usize, "RGB")?;
    let to_rgb = calib.depth_to_rgb;
    let inside: Vec<Point3<f32>> = cloud
        .points
        .iter()
        .filter(|p| p.is_valid())
        .map(|p| Point3::new(p.x, p.y, p.z))
        .filter(|p| {
            let q = to_rgb * Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
            rgb.project(&q)
                .is_some_and(|(u, v)| contains(vertices, u, v))
        })
        .collect();
    let plane = region_plane(&inside, options, finder)?.plane;
    // The RGB camera's centre and rays in the depth camera's frame.
    let to_depth = to_rgb.inverse();
    let centre = to_depth * Point3::origin();
    let mut out = Vec::with_capacity(vertices.len());
    for (index, &(u, v)) in vertices.iter().enumerate() {
        let grazing = |angle_deg| Refusal::Grazing { index, angle_deg };
        let ray = to_depth.rotation * rgb.ray(u, v).ok_or(Refusal::NoRay { index, u, v })?;
        let along = plane.normal.dot(&ray);
        let angle_deg = (along.abs() / ray.norm()).min(1.0).asin().to_degrees();
        if angle_deg < MIN_RAY_ANGLE_DEG {
            return Err(grazing(angle_deg));
        }
        let t = (plane.offset_m - plane.normal.dot(&centre.coords)) / along;
        if t <= 0.0 {
            return Err(grazing(angle_deg));
        }
        let corner = centre + ray * t;
        let (du, dv) = calib
            .depth_camera
            .project(&corner)
            .ok_or(grazing(angle_deg))?;
        out.push((du - calib.ir_offset_px[0], dv - calib.ir_offset_px[1]));
    }
    Ok(out)
}

/// A depth step between neighbouring pixels larger than this share of their depth is a
/// discontinuity (an object's edge), which no surface triangle spans.
pub const DISCONTINUITY: f32 = 0.03;

/// How depth is smoothed before a surface is triangulated: the sensor's noise and its
/// disparity steps tilt every little triangle and so add area.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Smoothing {
    None,
    /// The 3×3 mean of the valid neighbours (the published method's).
    Mean3,
    /// The edge-preserving spatial filter (`--filter spatial`'s defaults).
    Spatial,
}

/// The area of the surface itself inside the polygon (not of its image, nor of its plane):
/// the organized cloud triangulated, two triangles per square of four valid neighbouring
/// pixels whose centres are all inside, none across a depth discontinuity, their areas
/// summed and the strip along the edges between those squares and the polygon added at the
/// same surface per image pixel, depth smoothed first as `smoothing` says. `depth` and `filtered` are scratch.
pub fn surface_area(
    cloud: &PointCloud,
    vertices: &[(f64, f64)],
    smoothing: Smoothing,
    depth: &mut Vec<f32>,
    filtered: &mut Vec<f32>,
) -> f64 {
    let (w, h) = (cloud.width, cloud.height);
    if vertices.len() < 3 || w < 2 || h < 2 {
        return 0.0;
    }
    depth.clear();
    depth.extend(cloud.points.iter().map(|p| p.z));
    let scale_to = |i: usize, z: &[f32]| -> Option<Vector3<f64>> {
        let p = &cloud.points[i];
        let zf = z[i];
        if !(p.z.is_finite() && zf.is_finite()) {
            return None;
        }
        let k = f64::from(zf / p.z);
        Some(Vector3::new(
            f64::from(p.x) * k,
            f64::from(p.y) * k,
            f64::from(zf),
        ))
    };
    let z: &[f32] = match smoothing {
        Smoothing::None => depth,
        Smoothing::Mean3 => {
            filtered.resize(depth.len(), f32::NAN);
            crate::process::filter::window::mean3(depth, w, h, filtered, &mut Vec::new());
            filtered
        }
        Smoothing::Spatial => {
            filtered.clear();
            filtered.extend_from_slice(depth);
            DepthFilters::new(&[FilterSpec::SPATIAL]).apply(filtered, w, h, 0);
            filtered
        }
    };
    let (u0, u1) = span(vertices.iter().map(|v| v.0), w);
    let (v0, v1) = span(vertices.iter().map(|v| v.1), h);
    let (mut area, mut squares) = (0.0, 0usize);
    for v in v0..v1.min(h - 1) {
        for u in u0..u1.min(w - 1) {
            let corners = [(u, v), (u + 1, v), (u + 1, v + 1), (u, v + 1)];
            if !corners
                .iter()
                .all(|&(x, y)| contains(vertices, x as f64, y as f64))
            {
                continue;
            }
            squares += 1;
            let index = corners.map(|(x, y)| y * w + x);
            let points = index.map(|i| scale_to(i, z));
            for tri in [[0, 1, 2], [0, 2, 3]] {
                let [Some(a), Some(b), Some(c)] = tri.map(|k| points[k]) else {
                    continue;
                };
                let depths = [a.z, b.z, c.z];
                let mean = (a.z + b.z + c.z) / 3.0;
                let spread = depths.iter().fold(f64::NEG_INFINITY, |m, d| m.max(*d))
                    - depths.iter().fold(f64::INFINITY, |m, d| m.min(*d));
                if spread > f64::from(DISCONTINUITY) * mean {
                    continue;
                }
                area += 0.5 * (b - a).cross(&(c - a)).norm();
            }
        }
    }
    // The squares between pixel centres wholly inside miss a strip along the polygon's
    // edges (half a pixel wide); it is taken to hold as much surface per pixel of image as
    // the squares inside do.
    match squares {
        0 => 0.0,
        _ => area * image_area(vertices) / squares as f64,
    }
}

/// The area of a polygon on the image (pixels²), by the shoelace formula.
fn image_area(vertices: &[(f64, f64)]) -> f64 {
    let n = vertices.len();
    let twice: f64 = (0..n)
        .map(|k| {
            let ((x0, y0), (x1, y1)) = (vertices[k], vertices[(k + 1) % n]);
            x0 * y1 - x1 * y0
        })
        .sum();
    twice.abs() / 2.0
}

/// How far (pixels) each vertex lies off the `width`×`height` `image` (0 on it); refuses
/// fewer than three vertices, or one farther off than [`EXTRAPOLATION_MARGIN`] allows.
fn check_vertices(
    vertices: &[(f64, f64)],
    width: usize,
    height: usize,
    image: &'static str,
) -> Result<Vec<f64>, Refusal> {
    if vertices.len() < 3 {
        return Err(Refusal::TooFewVertices(vertices.len()));
    }
    // A zero-length edge has no direction to measure along (its σ would be NaN).
    let repeated = (0..vertices.len()).find(|&k| {
        let (a, b) = (
            vertices[k],
            vertices[(k + vertices.len() - 1) % vertices.len()],
        );
        (a.0 - b.0).hypot(a.1 - b.1) < 1e-6
    });
    if let Some(index) = repeated {
        return Err(Refusal::RepeatedVertex { index });
    }
    let beyond = |x: f64, size: usize| {
        let (lo, hi) = (-0.5, size as f64 - 0.5);
        (lo - x).max(x - hi).max(0.0)
    };
    vertices
        .iter()
        .enumerate()
        .map(|(index, &(u, v))| {
            let (du, dv) = (beyond(u, width), beyond(v, height));
            let within = |d: f64, size: usize| d <= EXTRAPOLATION_MARGIN * size as f64;
            let finite = u.is_finite() && v.is_finite();
            match finite && within(du, width) && within(dv, height) {
                true => Ok(du.hypot(dv)),
                false => Err(Refusal::OffImage {
                    index,
                    u,
                    v,
                    width,
                    height,
                    image,
                }),
            }
        })
        .collect()
}

/// The plane of the points inside a polygon: enough of them, and a plane holding at least
/// half.
fn region_plane(
    inside: &[Point3<f32>],
    options: &PlaneOptions,
    finder: &mut PlaneFinder,
) -> Result<PlaneFit, Refusal> {
    if inside.len() < MIN_POLYGON_POINTS {
        return Err(Refusal::TooFewPoints {
            found: inside.len(),
            needed: MIN_POLYGON_POINTS,
        });
    }
    let needed = (inside.len() / 2).max(MIN_POLYGON_POINTS);
    let plane_options = PlaneOptions {
        min_inliers: needed,
        ..*options
    };
    finder.fit(inside, &plane_options).ok_or(Refusal::NotFlat {
        needed,
        threshold_mm: options.threshold_m * 1e3,
    })
}

/// The valid points of the cloud whose pixels lie inside the polygon (even-odd rule).
fn points_inside(cloud: &PointCloud, vertices: &[(f64, f64)]) -> Vec<Point3<f32>> {
    let (u0, u1) = span(vertices.iter().map(|v| v.0), cloud.width);
    let (v0, v1) = span(vertices.iter().map(|v| v.1), cloud.height);
    let mut out = Vec::new();
    for v in v0..=v1 {
        for u in u0..=u1 {
            if !contains(vertices, u as f64, v as f64) {
                continue;
            }
            let p = &cloud.points[v * cloud.width + u];
            if p.is_valid() {
                out.push(Point3::new(p.x, p.y, p.z));
            }
        }
    }
    out
}

/// The whole pixels between the smallest and largest coordinate, within the image.
fn span(values: impl Iterator<Item = f64> + Clone, size: usize) -> (usize, usize) {
    let lo = values
        .clone()
        .fold(f64::INFINITY, f64::min)
        .floor()
        .max(0.0) as usize;
    let hi = values.fold(f64::NEG_INFINITY, f64::max).ceil() as usize;
    (lo, hi.min(size - 1))
}

/// Whether (x, y) lies inside the polygon, by the even-odd rule.
fn contains(vertices: &[(f64, f64)], x: f64, y: f64) -> bool {
    let mut inside = false;
    let mut j = vertices.len() - 1;
    for (i, &(xi, yi)) in vertices.iter().enumerate() {
        let (xj, yj) = vertices[j];
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// The area of a planar polygon in 3D, from its vertices and its plane's normal.
fn polygon_area(corners: &[Point3<f64>], normal: &Vector3<f64>) -> f64 {
    let n = corners.len();
    let twice: Vector3<f64> = (0..n)
        .map(|k| corners[k].coords.cross(&corners[(k + 1) % n].coords))
        .sum();
    0.5 * twice.dot(normal).abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_even_odd_rule_tells_inside_from_outside() {
        let square = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)];
        assert!(contains(&square, 5.0, 5.0));
        assert!(!contains(&square, 15.0, 5.0));
        let notch = [
            (0.0, 0.0),
            (10.0, 0.0),
            (5.0, 5.0),
            (10.0, 10.0),
            (0.0, 10.0),
        ];
        assert!(!contains(&notch, 9.0, 5.0));
        assert!(contains(&notch, 2.0, 5.0));
    }

    #[test]
    fn a_square_metre_has_an_area_of_one_whatever_its_tilt() {
        let tilt = 0.6f64;
        let (c, s) = (tilt.cos(), tilt.sin());
        let corners = [
            Point3::new(0.0, 0.0, 2.0),
            Point3::new(c, 0.0, 2.0 + s),
            Point3::new(c, 1.0, 2.0 + s),
            Point3::new(0.0, 1.0, 2.0),
        ];
        let normal = Vector3::new(-s, 0.0, c);
        assert!((polygon_area(&corners, &normal) - 1.0).abs() < 1e-12);
    }
}
