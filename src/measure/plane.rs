//! Planes in a cloud: RANSAC on a seeded sample for the hypothesis, then least squares on
//! every inlier (the eigenvector of the inliers' covariance with the smallest eigenvalue),
//! twice; sequential RANSAC for the dominant planes; angles and distances between them.
//!
//! Scoring every hypothesis on a fixed-size random sample rather than on all points keeps a
//! full frame's search to about a millisecond; the inliers of the best hypothesis are then
//! counted on every point, so the fit uses them all. The same seed gives the same planes.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

use crate::scene::rng::SimRng;

/// A plane `normal · p = offset_m`, `normal` a unit vector pointing towards the camera (its
/// z component negative or zero), so `offset_m` is minus the camera's distance to the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset_m: f64,
}

impl Plane {
    /// Signed distance of `p` from the plane, positive on the camera's side.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset_m
    }

    /// The angle between two planes, 0–90°.
    pub fn angle_deg(&self, other: &Plane) -> f64 {
        self.normal
            .dot(&other.normal)
            .abs()
            .min(1.0)
            .acos()
            .to_degrees()
    }

    /// Where the ray `direction` from the camera's origin meets the plane; `None` when it
    /// runs parallel or the plane is behind the camera.
    pub fn intersect_ray(&self, direction: &Vector3<f64>) -> Option<Point3<f64>> {
        let along = self.normal.dot(direction);
        if along.abs() < 1e-12 {
            return None;
        }
        let t = self.offset_m / along;
        (t > 0.0).then(|| Point3::from(direction * t))
    }

    /// Oriented towards the camera, as every plane here is stored.
    fn facing_camera(normal: Vector3<f64>, offset_m: f64) -> Plane {
        match normal.z > 0.0 {
            true => Plane {
                normal: -normal,
                offset_m: -offset_m,
            },
            false => Plane { normal, offset_m },
        }
    }
}

/// A plane fitted to points, and how well.
#[derive(Clone, Debug, PartialEq)]
pub struct PlaneFit {
    pub plane: Plane,
    /// Root mean square distance of the inliers from the plane.
    pub rms_m: f64,
    pub inliers: usize,
    pub centroid: Point3<f64>,
}

/// How planes are searched for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlaneOptions {
    /// A point within this distance of a plane is one of its inliers.
    pub threshold_m: f64,
    /// Hypotheses tried per plane.
    pub iterations: usize,
    /// Points each hypothesis is scored on.
    pub sample: usize,
    /// A plane needs at least this many inliers.
    pub min_inliers: usize,
    /// Farther away, where the sensor's depth noise and disparity steps outgrow
    /// `threshold_m`, a point is an inlier within this many times its depth's noise (1σ of
    /// one pixel) instead: a fixed threshold there keeps only one disparity step of a plane,
    /// and its distance is then off by up to half a step.
    pub noise_widths: f64,
    pub seed: u64,
}

impl PlaneOptions {
    /// How far from a plane a point at depth `z` may lie and still be one of its inliers.
    pub fn threshold_at(&self, z: f64) -> f64 {
        self.threshold_m
            .max(self.noise_widths * crate::measure::noise::pixel_depth_sigma(z))
    }
}

impl Default for PlaneOptions {
    fn default() -> PlaneOptions {
        PlaneOptions {
            threshold_m: 0.015,
            iterations: 200,
            sample: 4096,
            min_inliers: 200,
            noise_widths: 1.5,
            seed: 1,
        }
    }
}

/// Searches point sets for planes, with buffers kept from one search to the next.
#[derive(Default)]
pub struct PlaneFinder {
    sample: Sample,
    unclaimed: Vec<usize>,
}

impl PlaneFinder {
    /// The best plane through `points` (NaN points ignored), or `None` when no plane has
    /// `options.min_inliers` inliers.
    pub fn fit(&mut self, points: &[Point3<f32>], options: &PlaneOptions) -> Option<PlaneFit> {
        self.unclaimed.clear();
        self.unclaimed
            .extend((0..points.len()).filter(|&i| points[i].z.is_finite()));
        let mut rng = SimRng::new(options.seed);
        self.fit_unclaimed(points, options, &mut rng)
    }

    /// Up to `max_planes` planes, largest first: each found among the points no earlier
    /// plane claimed as an inlier.
    pub fn dominant(
        &mut self,
        points: &[Point3<f32>],
        options: &PlaneOptions,
        max_planes: usize,
    ) -> Vec<PlaneFit> {
        self.unclaimed.clear();
        self.unclaimed
            .extend((0..points.len()).filter(|&i| points[i].z.is_finite()));
        let mut rng = SimRng::new(options.seed);
        let mut planes = Vec::new();
        while planes.len() < max_planes {
            let Some(fit) = self.fit_unclaimed(points, options, &mut rng) else {
                break;
            };
            let plane = fit.plane;
            self.unclaimed
                .retain(|&i| !is_inlier(&plane, &points[i], options));
            planes.push(fit);
        }
        planes
    }

    fn fit_unclaimed(
        &mut self,
        points: &[Point3<f32>],
        options: &PlaneOptions,
        rng: &mut SimRng,
    ) -> Option<PlaneFit> {
        let n = self.unclaimed.len();
        if n < options.min_inliers.max(3) {
            return None;
        }
        self.sample.clear();
        for _ in 0..options.sample.min(n) {
            let pick = self.unclaimed[(rng.next_u64() % n as u64) as usize];
            self.sample.push(&points[pick], options);
        }
        let best = best_hypothesis(&self.sample, options, rng)?;
        let mut plane = best;
        let mut fit = None;
        // Least squares on the inliers, then again on the inliers of the refined plane; each
        // in one pass that tests and accumulates together.
        for _ in 0..2 {
            let mut moments = Moments::about(&points[self.unclaimed[0]]);
            for &i in &self.unclaimed {
                if is_inlier(&plane, &points[i], options) {
                    moments.add(&points[i]);
                }
            }
            if moments.count < options.min_inliers.max(3) {
                return fit;
            }
            let refined = moments.plane()?;
            plane = refined.plane;
            fit = Some(refined);
        }
        fit
    }
}

/// Whether `p` is one of the plane's inliers under `options` (see [`PlaneOptions::threshold_at`]).
#[inline]
pub fn is_inlier(plane: &Plane, p: &Point3<f32>, options: &PlaneOptions) -> bool {
    let d = plane.distance(&point64(p)).abs();
    // The fixed threshold decides most points; only the rest pay for the depth's noise.
    d < options.threshold_m || d < options.threshold_at(f64::from(p.z))
}

fn point64(p: &Point3<f32>) -> Point3<f64> {
    Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z))
}

/// The points hypotheses are scored on, by coordinate, with each point's inlier threshold,
/// so that scoring runs as one branch-free pass the compiler vectorises.
#[derive(Default)]
struct Sample {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    threshold: Vec<f32>,
}

impl Sample {
    fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.threshold.clear();
    }

    fn push(&mut self, p: &Point3<f32>, options: &PlaneOptions) {
        self.x.push(p.x);
        self.y.push(p.y);
        self.z.push(p.z);
        self.threshold
            .push(options.threshold_at(f64::from(p.z)) as f32);
    }

    fn len(&self) -> usize {
        self.x.len()
    }

    fn point(&self, k: usize) -> Point3<f64> {
        Point3::new(
            f64::from(self.x[k]),
            f64::from(self.y[k]),
            f64::from(self.z[k]),
        )
    }

    /// How many sample points lie within their threshold of `plane`.
    fn score(&self, plane: &Plane) -> usize {
        let [nx, ny, nz] = [plane.normal.x, plane.normal.y, plane.normal.z].map(|c| c as f32);
        let offset = plane.offset_m as f32;
        let mut count = 0;
        for k in 0..self.x.len() {
            let d = nx * self.x[k] + ny * self.y[k] + nz * self.z[k] - offset;
            count += usize::from(d.abs() < self.threshold[k]);
        }
        count
    }
}

/// The hypothesis through three sample points that most sample points lie near.
fn best_hypothesis(sample: &Sample, options: &PlaneOptions, rng: &mut SimRng) -> Option<Plane> {
    let n = sample.len() as u64;
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..options.iterations {
        let [a, b, c] = [0; 3].map(|_| sample.point((rng.next_u64() % n) as usize));
        let normal = (b - a).cross(&(c - a));
        let length = normal.norm();
        // Nearly collinear points (or the same one twice) say nothing about a plane.
        if length < 1e-9 {
            continue;
        }
        let normal = normal / length;
        let plane = Plane::facing_camera(normal, normal.dot(&a.coords));
        let score = sample.score(&plane);
        if best.is_none_or(|(s, _)| score > s) {
            best = Some((score, plane));
        }
    }
    best.map(|(_, plane)| plane)
}

/// The first and second moments of points, taken about a reference point near them (so that
/// one pass in f64 loses nothing to cancellation), for their least-squares plane.
struct Moments {
    reference: Vector3<f64>,
    count: usize,
    sum: Vector3<f64>,
    /// xx, xy, xz, yy, yz, zz of the offsets from the reference.
    products: [f64; 6],
}

impl Moments {
    fn about(reference: &Point3<f32>) -> Moments {
        Moments {
            reference: point64(reference).coords,
            count: 0,
            sum: Vector3::zeros(),
            products: [0.0; 6],
        }
    }

    #[inline]
    fn add(&mut self, p: &Point3<f32>) {
        let d = point64(p).coords - self.reference;
        self.count += 1;
        self.sum += d;
        let [xx, xy, xz, yy, yz, zz] = &mut self.products;
        *xx += d.x * d.x;
        *xy += d.x * d.y;
        *xz += d.x * d.z;
        *yy += d.y * d.y;
        *yz += d.y * d.z;
        *zz += d.z * d.z;
    }

    /// The plane through the centroid whose normal is the covariance's smallest eigenvector.
    fn plane(&self) -> Option<PlaneFit> {
        if self.count < 3 {
            return None;
        }
        let n = self.count as f64;
        let mean = self.sum / n;
        let [xx, xy, xz, yy, yz, zz] = self.products.map(|v| v / n);
        let covariance = Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz) - mean * mean.transpose();
        let eigen = SymmetricEigen::new(covariance);
        let smallest = eigen.eigenvalues.imin();
        let normal = eigen.eigenvectors.column(smallest).into_owned();
        if !normal.iter().all(|c| c.is_finite()) {
            return None;
        }
        let centroid = mean + self.reference;
        let plane = Plane::facing_camera(normal, normal.dot(&centroid));
        Some(PlaneFit {
            plane,
            rms_m: eigen.eigenvalues[smallest].max(0.0).sqrt(),
            inliers: self.count,
            centroid: Point3::from(centroid),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points of the plane through `origin` with unit vectors `a`, `b` spanning it, on a
    /// grid `n`×`n` of `step`, with seeded noise of `sigma` along the normal.
    fn patch(
        origin: Vector3<f64>,
        a: Vector3<f64>,
        b: Vector3<f64>,
        n: usize,
        step: f64,
        sigma: f64,
        seed: u64,
    ) -> Vec<Point3<f32>> {
        let normal = a.cross(&b).normalize();
        let mut rng = SimRng::new(seed);
        (0..n * n)
            .map(|k| {
                let (i, j) = ((k % n) as f64, (k / n) as f64);
                let p = origin + a * (i * step) + b * (j * step) + normal * (sigma * rng.normal());
                Point3::new(p.x as f32, p.y as f32, p.z as f32)
            })
            .collect()
    }

    #[test]
    fn a_noisy_wall_is_found_with_its_distance_and_noise() {
        let wall = patch(
            Vector3::new(-0.5, -0.4, 1.2),
            Vector3::x(),
            Vector3::y(),
            100,
            0.01,
            0.002,
            3,
        );
        let fit = PlaneFinder::default()
            .fit(&wall, &PlaneOptions::default())
            .unwrap();
        assert!((fit.plane.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3);
        assert!((fit.plane.offset_m + 1.2).abs() < 1e-3, "{:?}", fit.plane);
        assert!((fit.rms_m - 0.002).abs() < 3e-4, "{}", fit.rms_m);
        assert_eq!(fit.inliers, 100 * 100);
    }

    #[test]
    fn two_walls_of_a_corner_are_found_at_right_angles_in_order_of_size() {
        let left = patch(
            Vector3::new(0.0, -0.3, 1.0),
            Vector3::new(-1.0, 0.0, 1.0).normalize(),
            Vector3::y(),
            80,
            0.01,
            0.001,
            1,
        );
        let right = patch(
            Vector3::new(0.0, -0.3, 1.0),
            Vector3::new(1.0, 0.0, 1.0).normalize(),
            Vector3::y(),
            60,
            0.01,
            0.001,
            2,
        );
        let points: Vec<Point3<f32>> = left.iter().chain(&right).copied().collect();
        let planes = PlaneFinder::default().dominant(&points, &PlaneOptions::default(), 3);
        assert_eq!(planes.len(), 2, "{planes:?}");
        assert!(planes[0].inliers > planes[1].inliers);
        let angle = planes[0].plane.angle_deg(&planes[1].plane);
        assert!((angle - 90.0).abs() < 0.2, "{angle}");
    }

    #[test]
    fn the_same_seed_finds_the_same_plane() {
        let wall = patch(
            Vector3::new(0.0, 0.0, 2.0),
            Vector3::x(),
            Vector3::new(0.0, 1.0, 0.3).normalize(),
            50,
            0.02,
            0.005,
            9,
        );
        let options = PlaneOptions::default();
        let a = PlaneFinder::default().fit(&wall, &options);
        let b = PlaneFinder::default().fit(&wall, &options);
        assert_eq!(a, b);
    }

    #[test]
    fn too_few_points_or_nothing_flat_gives_no_plane() {
        let few = vec![Point3::new(0.0f32, 0.0, 1.0); 10];
        assert_eq!(
            PlaneFinder::default().fit(&few, &PlaneOptions::default()),
            None
        );
        let mut rng = SimRng::new(5);
        let scattered: Vec<Point3<f32>> = (0..5000)
            .map(|_| {
                Point3::new(
                    rng.uniform() as f32,
                    rng.uniform() as f32,
                    1.0 + rng.uniform() as f32,
                )
            })
            .collect();
        let options = PlaneOptions {
            min_inliers: 2000,
            ..PlaneOptions::default()
        };
        assert_eq!(PlaneFinder::default().fit(&scattered, &options), None);
    }

    #[test]
    fn a_ray_meets_the_plane_where_the_geometry_says() {
        let plane = Plane::facing_camera(Vector3::new(0.0, 0.0, 1.0), 2.0);
        assert_eq!(plane.normal, Vector3::new(0.0, 0.0, -1.0));
        let hit = plane.intersect_ray(&Vector3::new(0.5, 0.0, 1.0)).unwrap();
        assert!((hit - Point3::new(1.0, 0.0, 2.0)).norm() < 1e-12);
        assert_eq!(plane.intersect_ray(&Vector3::new(1.0, 0.0, 0.0)), None);
    }
}
