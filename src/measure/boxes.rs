//! Automatic box dimensioning: the support plane (the largest plane, a floor or a table),
//! the points standing on it, grouped into objects by connectivity on the image, and each
//! object's oriented bounding box on the plane — its footprint the smallest rectangle around
//! its points projected onto the plane, its height the highest point above it.

use nalgebra::{Matrix3, Point2, Point3, Rotation3, UnitQuaternion, Vector2, Vector3};

use crate::calib::KinectCalibration;
use crate::frame::pointcloud::PointCloud;
use crate::measure::noise;
use crate::measure::plane::{PlaneFinder, PlaneFit, PlaneOptions};
use crate::measure::polygon::Measured;

/// Points closer to the support plane than this belong to it, not to what stands on it.
pub const ABOVE_PLANE_M: f64 = 0.02;
/// Points this far above the plane at least outline an object's footprint.
pub const FOOTPRINT_ABOVE_M: f64 = 0.04;
/// An object's lowest point must be this close to the support plane: it stands on it.
pub const STANDING_M: f64 = 0.05;
/// Neighbouring pixels whose points are farther apart than this (relative to depth) belong
/// to different objects.
pub const CLUSTER_STEP: f32 = 0.03;
/// Objects of fewer points are noise.
pub const MIN_OBJECT_POINTS: usize = 400;

/// A box standing on the support plane.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxFit {
    /// Length (the footprint's longer side), width, height, metres.
    pub size_m: [f64; 3],
    /// The centre of the box, in the camera's frame.
    pub centre_m: Point3<f64>,
    /// The longer side's direction on the plane (degrees, in (−90°, 90°]; see [`yaw_deg`]).
    pub yaw_deg: f64,
    /// The box's axes in the camera's frame: x along its length, y along its width, z up
    /// from the support plane (towards the camera's side).
    pub orientation: UnitQuaternion<f64>,
    /// 1σ of each of `size_m`.
    pub sigma_m: [f64; 3],
    pub points: usize,
}

/// The support plane and the boxes standing on it.
#[derive(Clone, Debug, PartialEq)]
pub struct Boxes {
    pub support: PlaneFit,
    pub boxes: Vec<BoxFit>,
}

/// Finds the support plane of the organized `cloud` and the boxes on it, largest first.
pub fn find_boxes(
    cloud: &PointCloud,
    calib: &KinectCalibration,
    options: &PlaneOptions,
    finder: &mut PlaneFinder,
) -> Option<Boxes> {
    let points: Vec<Point3<f32>> = cloud
        .points
        .iter()
        .map(|p| Point3::new(p.x, p.y, p.z))
        .collect();
    let support = finder.fit(&points, options)?;
    let plane = support.plane;
    let (w, h) = (cloud.width, cloud.height);
    // Height above the plane of every point on the camera's side of it (NaN for the rest).
    let above: Vec<f64> = points
        .iter()
        .map(|p| {
            let d = plane.distance(&Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z)));
            if p.z.is_finite() && d > ABOVE_PLANE_M {
                d
            } else {
                f64::NAN
            }
        })
        .collect();
    let objects = connected_objects(&points, &above, w, h);
    let (ex, ey) = plane_axes(&plane.normal);
    // How well the support plane's distance is known, which every height shares.
    let support_sigma = noise::plane_depth_sigma(
        support.centroid.coords.norm(),
        support.rms_m,
        support.inliers,
    );
    let mut boxes = Vec::new();
    for members in objects {
        let lowest = members
            .iter()
            .map(|&i| above[i])
            .fold(f64::INFINITY, f64::min);
        if lowest > STANDING_M {
            continue;
        }
        let heights: Vec<f64> = members.iter().map(|&i| above[i]).collect();
        let top = top_height(heights, options, points[members[0]].z);
        let height = top.value;
        // The footprint from points clear of the plane's noise: stray plane points just
        // above the threshold, touching the object's foot, would widen it.
        let flat: Vec<Point2<f64>> = members
            .iter()
            .filter(|&&i| above[i] > FOOTPRINT_ABOVE_M)
            .map(|&i| {
                let p = point64(&points[i]);
                Point2::new(p.coords.dot(&ex), p.coords.dot(&ey))
            })
            .collect();
        let sight = points[members[0]];
        let sight = point64(&sight).coords.normalize();
        let Some(rect) = robust_rectangle(&flat, Vector2::new(sight.dot(&ex), sight.dot(&ey)))
        else {
            continue;
        };
        let (length, width, angle) = match rect.sides[0] >= rect.sides[1] {
            true => (rect.sides[0], rect.sides[1], rect.angle),
            false => (
                rect.sides[1],
                rect.sides[0],
                rect.angle + std::f64::consts::FRAC_PI_2,
            ),
        };
        let yaw = yaw_deg(angle);
        // The length's direction as the yaw says it (a half-turn from `angle` or not).
        let angle = -yaw.to_radians();
        // The footprint's centre on the plane, lifted half the height towards the camera.
        let on_plane = ex * rect.centre.x + ey * rect.centre.y;
        let base = on_plane + plane.normal * (plane.offset_m - plane.normal.dot(&on_plane));
        let centre_m = Point3::from(base + plane.normal * (height / 2.0));
        let along_length = ex * angle.cos() + ey * angle.sin();
        let along_width = plane.normal.cross(&along_length);
        let sight = centre_m.coords.normalize();
        let axes = Matrix3::from_columns(&[along_length, along_width, plane.normal]);
        boxes.push(BoxFit {
            size_m: [length, width, height],
            sigma_m: box_sigma(
                centre_m.coords.norm(),
                calib.depth_camera.fx,
                [along_length.dot(&sight), along_width.dot(&sight)],
                (top.sigma.powi(2) + support_sigma.powi(2)).sqrt(),
            ),
            orientation: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                axes,
            )),
            centre_m,
            yaw_deg: yaw,
            points: members.len(),
        });
    }
    boxes.sort_by_key(|b| std::cmp::Reverse(b.points));
    Some(Boxes { support, boxes })
}

/// A box's yaw (degrees) from `angle`, its length's direction on the plane (radians, from
/// the plane's x axis towards its y axis, right-handed about the normal that points to the
/// camera). The yaw is counted the other way, about the normal pointing away from the camera
/// (for a floor, down: the camera's y axis, about which a scene file turns a box), from the
/// camera's x axis on the plane; and since a box turned a half-turn is the same box, within
/// one half-turn, (−90°, 90°], so that a box square to the camera reads 0° on every frame.
pub fn yaw_deg(angle: f64) -> f64 {
    let half_turns = (-angle.to_degrees()).rem_euclid(180.0);
    // + 0.0 turns a negative zero (from -0° itself) into 0.
    match half_turns > 90.0 {
        true => half_turns - 180.0,
        false => half_turns + 0.0,
    }
}

/// The height of an object's top over the plane: the median of the points in the top band
/// (within the inlier threshold at its depth below the 99.5th percentile), so that
/// neither the sensor's noise (which lifts the highest points) nor stray points raise it.
fn top_height(heights: Vec<f64>, options: &PlaneOptions, depth: f32) -> Measured {
    let highest = percentile(heights.clone(), 0.995);
    let band = options.threshold_at(f64::from(depth));
    let top: Vec<f64> = heights
        .into_iter()
        .filter(|h| *h >= highest - band)
        .collect();
    let n = top.len() as f64;
    let mean = top.iter().sum::<f64>() / n;
    let spread = (top.iter().map(|h| (h - mean).powi(2)).sum::<f64>() / n).sqrt();
    let median = percentile(top, 0.5);
    // A median's scatter is 1.25 times the mean's; the points of the sides that reach into
    // the band pull the median down by about as far as the band's mean lies from it.
    Measured {
        value: median,
        sigma: ((1.25 * spread).powi(2) / n + (mean - median).powi(2)).sqrt(),
    }
}

/// The 1σ of a box's length, width and height seen from `range` metres with focal length
/// `fx`, its length and width running at `cosines` to the line of sight: each side runs
/// between two outline points, each placed to within a pixel's footprint (uniform, so
/// footprint/√12) and moved along the line of sight by a pixel's depth noise, and its far
/// end found only to a disparity step along the line of sight (where in its last step the
/// surface ends, the trimmed points cannot tell); the height is given its own `height_sigma`.
fn box_sigma(range: f64, fx: f64, cosines: [f64; 2], height_sigma: f64) -> [f64; 3] {
    let pixel = range / fx;
    let depth = noise::pixel_depth_sigma(range);
    let step = noise::DISPARITY_STEP_PER_Z2 * range * range;
    let side = |cos: f64| {
        (2.0 * (pixel * pixel / 12.0 + (depth * cos).powi(2)) + (step * cos).powi(2)).sqrt()
    };
    [side(cosines[0]), side(cosines[1]), height_sigma]
}

fn point64(p: &Point3<f32>) -> Point3<f64> {
    Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z))
}

/// Two unit vectors spanning the plane with normal `n`.
fn plane_axes(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if n.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let ex = (helper - n * n.dot(&helper)).normalize();
    (ex, n.cross(&ex))
}

/// The objects among the pixels whose `above` is finite, by 4-connectivity, neighbours
/// joined when their points lie within [`CLUSTER_STEP`] of their depth of each other: each
/// object's pixels, objects of fewer than [`MIN_OBJECT_POINTS`] left out.
fn connected_objects(points: &[Point3<f32>], above: &[f64], w: usize, h: usize) -> Vec<Vec<usize>> {
    let mut seen: Vec<bool> = above.iter().map(|a| !a.is_finite()).collect();
    let mut objects = Vec::new();
    let mut members = Vec::new();
    for start in 0..points.len() {
        if seen[start] {
            continue;
        }
        seen[start] = true;
        members.clear();
        members.push(start);
        // `members` is the flood's stack too: everything before `next` has been expanded.
        let mut next = 0;
        while next < members.len() {
            let i = members[next];
            next += 1;
            let (u, v) = (i % w, i / w);
            let neighbours = [
                (u > 0).then(|| i - 1),
                (u + 1 < w).then(|| i + 1),
                (v > 0).then(|| i - w),
                (v + 1 < h).then(|| i + w),
            ];
            for j in neighbours.into_iter().flatten() {
                if seen[j] {
                    continue;
                }
                let gap = (points[i] - points[j]).norm();
                if gap < CLUSTER_STEP * points[i].z {
                    seen[j] = true;
                    members.push(j);
                }
            }
        }
        if members.len() >= MIN_OBJECT_POINTS {
            objects.push(members.clone());
        }
    }
    objects
}

/// The value below which `share` of `values` lie.
fn percentile(mut values: Vec<f64>, share: f64) -> f64 {
    percentile_in(&mut values, share)
}

/// [`percentile`] on a slice it may reorder.
fn percentile_in(values: &mut [f64], share: f64) -> f64 {
    let k = ((values.len() as f64 - 1.0) * share).round() as usize;
    let k = k.min(values.len() - 1);
    *values.select_nth_unstable_by(k, f64::total_cmp).1
}

/// A rectangle on the plane: its centre, its sides' lengths, the first side's direction.
#[derive(Debug)]
struct Rectangle {
    centre: Point2<f64>,
    sides: [f64; 2],
    angle: f64,
}

/// The footprint: oriented as the smallest rectangle around the points, its sides from the
/// 0.5 % and 99.5 % points along each side rather than the extremes, which the sensor's noise
/// (largest where the surface is seen at a grazing angle) pushes outwards. A side running
/// across the line of sight (`sight`, on the plane) has its trimming undone ([`edges`]); one
/// running with it keeps it, as the noise along the line of sight pushes its far edge out.
fn robust_rectangle(points: &[Point2<f64>], sight: Vector2<f64>) -> Option<Rectangle> {
    let around = min_area_rectangle(points)?;
    let (c, s) = (around.angle.cos(), around.angle.sin());
    let along: Vec<f64> = points.iter().map(|p| p.x * c + p.y * s).collect();
    let across: Vec<f64> = points.iter().map(|p| -p.x * s + p.y * c).collect();
    let across_sight = |direction: Vector2<f64>| direction.dot(&sight).abs() < 0.5;
    let (a0, a1) = edges(along, across_sight(Vector2::new(c, s)));
    let (b0, b1) = edges(across, across_sight(Vector2::new(-s, c)));
    let (ma, mb) = ((a0 + a1) / 2.0, (b0 + b1) / 2.0);
    Some(Rectangle {
        centre: Point2::new(ma * c - mb * s, ma * s + mb * c),
        sides: [a1 - a0, b1 - b0],
        angle: around.angle,
    })
}

/// Where a side's two edges lie, from positions along it: the 0.5 % and 99.5 % points, with
/// `extrapolate` each moved out from the 1 % (99 %) point by as far again, which undoes the
/// trimming wherever the points are about evenly spread near the edge.
fn edges(mut positions: Vec<f64>, extrapolate: bool) -> (f64, f64) {
    let mut at = |share: f64| percentile_in(&mut positions, share);
    let (low, high) = (at(0.005), at(0.995));
    match extrapolate {
        true => (2.0 * low - at(0.01), 2.0 * high - at(0.99)),
        false => (low, high),
    }
}

/// Columns this wide (metres) keep only their lowest and highest point for the hull: the
/// hull of what is kept lies within a column's width of the whole one, and is found from a
/// few hundred points rather than tens of thousands.
const HULL_COLUMN_M: f64 = 0.002;

/// The lowest and highest point of each [`HULL_COLUMN_M`] column along x (and the points
/// farthest left and right), at most a few thousand.
fn column_extremes(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let (lo, hi) = points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.x), hi.max(p.x))
        });
    if hi.partial_cmp(&lo) != Some(std::cmp::Ordering::Greater) {
        return points.to_vec();
    }
    let columns = (((hi - lo) / HULL_COLUMN_M).ceil() as usize).clamp(1, 4096);
    let width = (hi - lo) / columns as f64;
    let mut extremes: Vec<Option<(Point2<f64>, Point2<f64>)>> = vec![None; columns];
    for p in points {
        let k = (((p.x - lo) / width) as usize).min(columns - 1);
        let e = extremes[k].get_or_insert((*p, *p));
        if p.y < e.0.y {
            e.0 = *p;
        }
        if p.y > e.1.y {
            e.1 = *p;
        }
    }
    let mut out: Vec<Point2<f64>> = extremes
        .into_iter()
        .flatten()
        .flat_map(|(a, b)| [a, b])
        .collect();
    let (left, right) = points.iter().fold((points[0], points[0]), |(l, r), p| {
        (
            if p.x < l.x { *p } else { l },
            if p.x > r.x { *p } else { r },
        )
    });
    out.extend([left, right]);
    out
}

/// The smallest-area rectangle around `points`: one of its sides lies along an edge of their
/// convex hull, so each edge's direction is tried.
fn min_area_rectangle(points: &[Point2<f64>]) -> Option<Rectangle> {
    let hull = convex_hull(points);
    if hull.len() < 3 {
        return None;
    }
    let mut best: Option<(f64, Rectangle)> = None;
    for k in 0..hull.len() {
        let edge = hull[(k + 1) % hull.len()] - hull[k];
        let angle = edge.y.atan2(edge.x);
        let (c, s) = (angle.cos(), angle.sin());
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &hull {
            let a = p.x * c + p.y * s;
            let b = -p.x * s + p.y * c;
            lo = [lo[0].min(a), lo[1].min(b)];
            hi = [hi[0].max(a), hi[1].max(b)];
        }
        let sides = [hi[0] - lo[0], hi[1] - lo[1]];
        let area = sides[0] * sides[1];
        if best.as_ref().is_none_or(|(a, _)| area < *a) {
            let (ma, mb) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
            let centre = Point2::new(ma * c - mb * s, ma * s + mb * c);
            best = Some((
                area,
                Rectangle {
                    centre,
                    sides,
                    angle,
                },
            ));
        }
    }
    best.map(|(_, r)| r)
}

/// The convex hull, counter-clockwise (Andrew's monotone chain).
fn convex_hull(points: &[Point2<f64>]) -> Vec<Point2<f64>> {
    let mut sorted = column_extremes(points);
    sorted.sort_unstable_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    sorted.dedup();
    if sorted.len() < 3 {
        return sorted;
    }
    let cross = |o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>| {
        (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
    };
    let mut hull: Vec<Point2<f64>> = Vec::with_capacity(sorted.len() * 2);
    for pass in [false, true] {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Point2<f64>>> = match pass {
            false => Box::new(sorted.iter()),
            true => Box::new(sorted.iter().rev()),
        };
        for p in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_smallest_rectangle_around_a_turned_rectangle_is_itself() {
        let angle = 0.4f64;
        let (c, s) = (angle.cos(), angle.sin());
        let mut points = Vec::new();
        for i in 0..=20 {
            for j in 0..=10 {
                let (x, y) = (i as f64 * 0.05, j as f64 * 0.04);
                points.push(Point2::new(x * c - y * s + 3.0, x * s + y * c - 1.0));
            }
        }
        let r = min_area_rectangle(&points).unwrap();
        let mut sides = r.sides;
        sides.sort_by(f64::total_cmp);
        assert!(
            (sides[0] - 0.4).abs() < 1e-9 && (sides[1] - 1.0).abs() < 1e-9,
            "{r:?}"
        );
    }

    #[test]
    fn a_hull_keeps_only_the_outer_points() {
        let square = [
            (0.0, 0.0),
            (1.0, 0.0),
            (1.0, 1.0),
            (0.0, 1.0),
            (0.5, 0.5),
            (0.5, 0.0),
        ]
        .map(|(x, y)| Point2::new(x, y));
        assert_eq!(convex_hull(&square).len(), 4);
    }

    #[test]
    fn a_yaw_is_one_half_turn_counted_about_the_normal_away_from_the_camera() {
        let yaw = |deg: f64| yaw_deg(deg.to_radians());
        for (angle, expected) in [
            (0.0, 0.0),
            (-15.0, 15.0),
            (15.0, -15.0),
            (165.0, 15.0),
            (-179.9, -0.1),
            (179.9, 0.1),
            (90.0, 90.0),
            (-90.0, 90.0),
            (-105.0, -75.0),
        ] {
            let got = yaw(angle);
            assert!((got - expected).abs() < 1e-9, "{angle}° gives {got}°");
        }
        assert!(
            yaw(0.0).is_sign_positive(),
            "0°, not -0° (JSON shows the sign)"
        );
    }
}
