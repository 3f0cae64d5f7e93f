//! The measured shapes as `foxglove.SceneUpdate` markers, so Foxglove's 3D panel draws them
//! over the cloud: each polygon's outline on its plane with its edges and area, each plane's
//! normal at its inliers' centroid, each box as a translucent cube with its size. One entity
//! per measurement task, replaced whole by the next update of that task.

use foxglove::messages::{
    line_primitive, ArrowPrimitive, Color, CubePrimitive, LinePrimitive, Point3 as MarkerPoint,
    Pose, Quaternion, SceneEntity, SceneUpdate, TextPrimitive, Vector3 as MarkerVector,
};
use nalgebra::{Point3, UnitQuaternion, Vector3};

use crate::channels::codec::timestamp;
use crate::measure::command::FrameMeasurement;

const POLYGON_COLOUR: Color = Color {
    r: 0.1,
    g: 0.9,
    b: 0.3,
    a: 1.0,
};
const PLANE_COLOUR: Color = Color {
    r: 0.2,
    g: 0.6,
    b: 1.0,
    a: 1.0,
};
const BOX_COLOUR: Color = Color {
    r: 1.0,
    g: 0.6,
    b: 0.1,
    a: 0.35,
};
const TEXT_COLOUR: Color = Color {
    r: 1.0,
    g: 1.0,
    b: 1.0,
    a: 1.0,
};
/// Outline thickness (metres) and label size (pixels).
const LINE_M: f64 = 0.004;
const FONT_PX: f64 = 14.0;
/// How long a plane's normal arrow is drawn (metres).
const NORMAL_ARROW_M: f64 = 0.2;

/// The markers of one task's measurement, as entity `id` in `frame_id` at `nanos`.
pub fn scene_update(frame_id: &str, nanos: u64, id: &str, m: &FrameMeasurement) -> SceneUpdate {
    let mut entity = SceneEntity {
        timestamp: Some(timestamp(nanos)),
        frame_id: frame_id.to_string(),
        id: id.to_string(),
        ..SceneEntity::default()
    };
    for (k, polygon) in m.polygons.iter().enumerate() {
        let Some(p) = polygon else { continue };
        entity.lines.push(LinePrimitive {
            r#type: line_primitive::Type::LineLoop as i32,
            pose: Some(pose(&Point3::origin(), &UnitQuaternion::identity())),
            thickness: LINE_M,
            scale_invariant: false,
            points: p.vertices_m.iter().map(point).collect(),
            color: Some(POLYGON_COLOUR),
            ..LinePrimitive::default()
        });
        let edges: Vec<String> = p
            .edges_m
            .iter()
            .map(|e| format!("{:.3}", e.value))
            .collect();
        entity.texts.push(label(
            &p.centroid_m,
            format!(
                "polygon {k}: {} m, {:.4} m²",
                edges.join(" × "),
                p.area_m2.value
            ),
        ));
    }
    for (k, plane) in m.planes.iter().enumerate() {
        let normal = plane.plane.normal;
        entity.arrows.push(ArrowPrimitive {
            pose: Some(pose(&plane.centroid, &rotation_from_x(&normal))),
            shaft_length: NORMAL_ARROW_M * 0.8,
            shaft_diameter: 0.01,
            head_length: NORMAL_ARROW_M * 0.2,
            head_diameter: 0.03,
            color: Some(PLANE_COLOUR),
        });
        entity.texts.push(label(
            &plane.centroid,
            format!("plane {k}: {:.3} m away", -plane.plane.offset_m),
        ));
    }
    if let Some(found) = &m.boxes {
        for (k, b) in found.boxes.iter().enumerate() {
            let [l, w, h] = b.size_m;
            entity.cubes.push(CubePrimitive {
                pose: Some(pose(&b.centre_m, &b.orientation)),
                size: Some(MarkerVector { x: l, y: w, z: h }),
                color: Some(BOX_COLOUR),
            });
            entity.texts.push(label(
                &b.centre_m,
                format!("box {k}: {l:.3} × {w:.3} × {h:.3} m"),
            ));
        }
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![entity],
    }
}

fn point(p: &Point3<f64>) -> MarkerPoint {
    MarkerPoint {
        x: p.x,
        y: p.y,
        z: p.z,
    }
}

fn pose(position: &Point3<f64>, rotation: &UnitQuaternion<f64>) -> Pose {
    Pose {
        position: Some(MarkerVector {
            x: position.x,
            y: position.y,
            z: position.z,
        }),
        orientation: Some(Quaternion {
            x: rotation.i,
            y: rotation.j,
            z: rotation.k,
            w: rotation.w,
        }),
    }
}

/// The rotation that turns +x to `direction` (arrows point along their x axis).
fn rotation_from_x(direction: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::x(), direction).unwrap_or_else(|| {
        // Opposite to +x: half a turn about any perpendicular axis.
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    })
}

fn label(at: &Point3<f64>, text: String) -> TextPrimitive {
    TextPrimitive {
        pose: Some(pose(at, &UnitQuaternion::identity())),
        billboard: true,
        font_size: FONT_PX,
        scale_invariant: true,
        color: Some(TEXT_COLOUR),
        text,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::measure::command::{Measurer, Task};

    fn desk_measurement(task: &Task) -> FrameMeasurement {
        let scene =
            crate::scene::Scene::parse(std::path::Path::new("desk.toml"), crate::scene::DESK_SCENE)
                .unwrap();
        let calib = crate::calib::KinectCalibration::kinect_v1_default();
        let (depth, video) = crate::scene::render::Renderer::new(&scene, &calib)
            .unwrap()
            .render(0)
            .into_device_frames(crate::frame::FrameInfo::untimed(
                crate::frame::SourceId::new("test"),
            ));
        let out = crate::process::chain::Chain::new(&calib, Default::default())
            .unwrap()
            .process(&depth, Some(&video))
            .unwrap();
        Measurer::new(&calib, Default::default(), None).measure(&out.metric_depth, &out.cloud, task)
    }

    #[test]
    fn a_polygon_is_drawn_as_its_outline_on_the_plane_with_its_size() {
        let task = Task::Polygons(
            vec![vec![
                (303.72, 127.50),
                (500.52, 127.50),
                (481.31, 263.40),
                (307.99, 263.40),
            ]],
            crate::measure::command::PolygonImage::Depth,
        );
        let m = desk_measurement(&task);
        let update = scene_update("kinect_depth_optical_frame", 5, "config/0", &m);
        let entity = &update.entities[0];
        assert_eq!(entity.frame_id, "kinect_depth_optical_frame");
        assert_eq!(entity.id, "config/0");
        let line = &entity.lines[0];
        assert_eq!(line.r#type, line_primitive::Type::LineLoop as i32);
        let vertices = &m.polygons[0].as_ref().unwrap().vertices_m;
        assert_eq!(line.points.len(), 4);
        for (drawn, measured) in line.points.iter().zip(vertices) {
            assert_eq!(
                (drawn.x, drawn.y, drawn.z),
                (measured.x, measured.y, measured.z)
            );
        }
        assert!(
            entity.texts[0].text.contains("0.550 × 0.450"),
            "{}",
            entity.texts[0].text
        );
    }

    #[test]
    fn a_box_is_drawn_as_a_cube_of_its_size_standing_on_the_floor() {
        let m = desk_measurement(&Task::Boxes);
        let update = scene_update("f", 0, "request/boxes", &m);
        let entity = &update.entities[0];
        let found = m.boxes.as_ref().unwrap();
        assert_eq!(entity.cubes.len(), found.boxes.len());
        for (cube, b) in entity.cubes.iter().zip(&found.boxes) {
            let size = cube.size.as_ref().unwrap();
            assert_eq!([size.x, size.y, size.z], b.size_m);
            // The cube's z axis is the support plane's normal.
            let q = cube.pose.as_ref().unwrap().orientation.as_ref().unwrap();
            let rotation =
                UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
            let up = rotation * Vector3::z();
            assert!((up - found.support.plane.normal).norm() < 1e-9, "{up}");
        }
    }
}
