//! Measurements on the metric, coloured clouds: planes and the angles between them
//! ([`plane`]), a flat object's dimensions from a polygon drawn on the image ([`polygon`];
//! [`footprint`] the published per-pixel baseline beside it),
//! each with a 1σ from the sensor's noise ([`noise`]). `kinectd measure` ([`command`]) runs
//! them on recordings; docs/measure.md describes the methods and their accuracy.

pub mod accuracy;
pub mod boxes;
// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
pub mod command;
pub mod footprint;
pub mod markers;
pub mod noise;
pub mod plane;
pub mod points;
pub mod polygon;

#[cfg(test)]
mod tests {
    use nalgebra::Point3;

    use crate::calib::KinectCalibration;
    use crate::frame::pointcloud::PointCloud;
    use crate::frame::{FrameInfo, SourceId};
    use crate::measure::plane::{PlaneFinder, PlaneOptions};
    use crate::measure::polygon::{measure_polygon, Refusal};
    use crate::process::chain::Chain;
    use crate::scene::render::Renderer;
    use crate::scene::Scene;

    /// The desk scene's first frame through the chain, and the scene.
    fn desk() -> (Scene, KinectCalibration, PointCloud) {
        let scene =
            Scene::parse(std::path::Path::new("desk.toml"), crate::scene::DESK_SCENE).unwrap();
        let calib = KinectCalibration::kinect_v1_default();
        let (depth, video) = Renderer::new(&scene, &calib)
            .unwrap()
            .render(0)
            .into_device_frames(FrameInfo::untimed(SourceId::new("test")));
        let out = Chain::new(&calib, Default::default())
            .unwrap()
            .process(&depth, Some(&video))
            .unwrap();
        (scene, calib, (*out.cloud).clone())
    }

    /// An object's corners (its own frame) in the depth camera's frame.
    fn in_camera(scene: &Scene, object: &str, corners: &[[f64; 3]]) -> Vec<Point3<f64>> {
        let placed = scene.objects.iter().find(|o| o.name == object).unwrap();
        let depth_from_object = scene.camera.isometry().inverse() * placed.pose.isometry();
        corners
            .iter()
            .map(|c| depth_from_object * Point3::from(*c))
            .collect()
    }

    /// The corners of the face of the desk box (0.55 m wide, 0.45 m high, 0.40 m deep) that
    /// faces the camera, in the camera's frame.
    fn box_front(scene: &Scene) -> Vec<Point3<f64>> {
        in_camera(
            scene,
            "box",
            &[
                [-0.275, -0.225, -0.2],
                [0.275, -0.225, -0.2],
                [0.275, 0.225, -0.2],
                [-0.275, 0.225, -0.2],
            ],
        )
    }

    /// Where the cloud's pixel grid sees a point (the IR offset undone).
    fn pixel(calib: &KinectCalibration, p: &Point3<f64>) -> (f64, f64) {
        let (u, v) = calib.depth_camera.project(p).unwrap();
        (u - calib.ir_offset_px[0], v - calib.ir_offset_px[1])
    }

    #[test]
    fn the_box_fronts_edges_and_corners_are_measured_within_a_percent() {
        let (scene, calib, cloud) = desk();
        // 1.6–1.9 m away.
        let truth = box_front(&scene);
        let polygon: Vec<(f64, f64)> = truth.iter().map(|p| pixel(&calib, p)).collect();
        let m = measure_polygon(
            &cloud,
            &calib,
            &polygon,
            &PlaneOptions::default(),
            &mut PlaneFinder::default(),
        )
        .unwrap();
        let expected = [0.55, 0.45, 0.55, 0.45];
        for (edge, want) in m.edges_m.iter().zip(expected) {
            let error = (edge.value - want).abs();
            println!(
                "edge {:.4} m (true {want}), error {:.2} mm, 1σ {:.2} mm",
                edge.value,
                error * 1e3,
                edge.sigma * 1e3
            );
            assert!(error < 0.01 * want, "{edge:?} vs {want}");
        }
        for (v, t) in m.vertices_m.iter().zip(&truth) {
            assert!((v - t).norm() < 0.008, "corner {v} vs {t}");
        }
        assert!(
            (m.area_m2.value - 0.2475).abs() < 0.02 * 0.2475,
            "{:?}",
            m.area_m2
        );
        let diagonal = (0.55f64 * 0.55 + 0.45 * 0.45).sqrt();
        for d in &m.diagonals_m {
            assert!((d.value - diagonal).abs() < 0.01 * diagonal, "{d:?}");
        }
        // The surface's own area: what the squares of pixels wholly inside cover (a pixel's
        // width short of the face on each side), more with the sensor's noise, less smoothed.
        let (mut a, mut b) = (Vec::new(), Vec::new());
        use crate::measure::polygon::{surface_area, Smoothing};
        let mut area = |s| surface_area(&cloud, &polygon, s, &mut a, &mut b);
        let (raw, mean3, spatial) = (
            area(Smoothing::None),
            area(Smoothing::Mean3),
            area(Smoothing::Spatial),
        );
        println!("surface area {raw:.5} m², mean3 {mean3:.5}, spatial {spatial:.5} (true 0.2475)");
        assert!((spatial - 0.2475).abs() < 0.03 * 0.2475, "{spatial}");
        assert!(
            mean3 < raw && (mean3 - 0.2475).abs() < 0.2 * 0.2475,
            "{mean3}"
        );
        assert!(
            raw > 2.0 * 0.2475,
            "disparity steps tilt every unsmoothed triangle: {raw}"
        );
        // The camera looks 30° down at the upright face.
        let tilt = m.plane.plane.normal.z.abs().acos().to_degrees();
        assert!((tilt - 30.0).abs() < 0.5, "{tilt}");
    }

    #[test]
    fn the_floor_and_the_wall_are_found_at_a_right_angle() {
        let (_, _, cloud) = desk();
        let points: Vec<Point3<f32>> = cloud
            .points
            .iter()
            .map(|p| Point3::new(p.x, p.y, p.z))
            .collect();
        let planes = PlaneFinder::default().dominant(&points, &PlaneOptions::default(), 2);
        assert_eq!(planes.len(), 2);
        let angle = planes[0].plane.angle_deg(&planes[1].plane);
        println!("floor/wall angle {angle:.3}°");
        assert!((angle - 90.0).abs() < 0.5, "{angle}");
    }

    #[test]
    fn the_box_on_the_floor_is_found_and_dimensioned() {
        let (_, calib, cloud) = desk();
        let found = crate::measure::boxes::find_boxes(
            &cloud,
            &calib,
            &PlaneOptions::default(),
            &mut PlaneFinder::default(),
        )
        .unwrap();
        for b in &found.boxes {
            println!(
                "box {:?} at {:.3} yaw {:.1}° ({} points)",
                b.size_m, b.centre_m, b.yaw_deg, b.points
            );
        }
        // The desk scene's box: 0.55 × 0.40 on the floor, 0.45 high (the panel and the ball
        // float above the floor and stand on nothing).
        let b = found
            .boxes
            .iter()
            .find(|b| (b.size_m[2] - 0.45).abs() < 0.05)
            .expect("the box");
        let [l, w, h] = b.size_m;
        assert!(
            (l - 0.55).abs() < 0.02 && (w - 0.40).abs() < 0.02 && (h - 0.45).abs() < 0.02,
            "{:?}",
            b.size_m
        );
    }

    #[test]
    fn a_polygon_drawn_on_the_rgb_image_measures_the_same_face() {
        let (scene, calib, cloud) = desk();
        let truth = box_front(&scene);
        let on_rgb: Vec<(f64, f64)> = truth
            .iter()
            .map(|p| calib.rgb_camera.project(&(calib.depth_to_rgb * p)).unwrap())
            .collect();
        println!("the box front on the RGB image: {on_rgb:.2?}");
        let mut finder = PlaneFinder::default();
        let options = PlaneOptions::default();
        let on_depth = crate::measure::polygon::depth_polygon_from_rgb(
            &cloud,
            &calib,
            &on_rgb,
            &options,
            &mut finder,
        )
        .unwrap();
        for (d, t) in on_depth.iter().zip(&truth) {
            let (u, v) = pixel(&calib, t);
            assert!(
                (d.0 - u).abs() < 0.5 && (d.1 - v).abs() < 0.5,
                "{d:?} vs {u}, {v}"
            );
        }
        let m = measure_polygon(&cloud, &calib, &on_depth, &options, &mut finder).unwrap();
        for (edge, want) in m.edges_m.iter().zip([0.55, 0.45, 0.55, 0.45]) {
            assert!(
                (edge.value - want).abs() < 0.01 * want,
                "{edge:?} vs {want}"
            );
        }
        assert!(matches!(
            crate::measure::polygon::depth_polygon_from_rgb(
                &cloud,
                &calib,
                &[(1.0, 1.0), (800.0, 1.0), (1.0, 9.0)],
                &options,
                &mut finder
            ),
            Err(Refusal::OffImage {
                index: 1,
                image: "RGB",
                ..
            })
        ));
    }

    #[test]
    fn polygons_that_cannot_be_measured_say_why() {
        let (_, calib, cloud) = desk();
        let measure = |polygon: &[(f64, f64)]| {
            measure_polygon(
                &cloud,
                &calib,
                polygon,
                &PlaneOptions::default(),
                &mut PlaneFinder::default(),
            )
            .unwrap_err()
        };
        assert_eq!(
            measure(&[(10.0, 10.0), (20.0, 10.0)]),
            Refusal::TooFewVertices(2)
        );
        assert!(matches!(
            measure(&[(10.0, 10.0), (800.0, 10.0), (10.0, 20.0)]),
            Refusal::OffImage { index: 1, .. }
        ));
        assert!(matches!(
            measure(&[(100.0, 100.0), (103.0, 100.0), (100.0, 103.0)]),
            Refusal::TooFewPoints { .. }
        ));
        // The dead right-hand columns of the sensor hold no depth.
        assert!(matches!(
            measure(&[
                (634.0, 200.0),
                (639.0, 200.0),
                (639.0, 260.0),
                (634.0, 260.0)
            ]),
            Refusal::TooFewPoints { found: 0, .. }
        ));
    }
}
