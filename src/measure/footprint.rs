//! The per-pixel footprint method (the published "dynamic resolution matrix"), kept as the
//! baseline the 3D methods are compared with: each pixel covers `Z/fx` × `Z/fy` metres at its
//! depth (from the calibrated intrinsics, or from the IR camera's 58.5° × 45.6° field of view
//! when there are none); holes are first filled with the statistical mode of their 5×5
//! neighbourhood; an edge's length is the sum of the footprints of the pixels it crosses,
//! each at the depth of the object's pixel just inside it.
//! It ignores how the surface is tilted, which is why it under-measures what is not square
//! to the camera.

use crate::calib::camera::PinholeCamera;
use crate::frame::image::DepthImage;
use crate::process::filter::window::fill_holes_mode5;

/// The Kinect v1 IR camera's field of view, horizontal and vertical (degrees).
pub const IR_FIELD_OF_VIEW_DEG: [f64; 2] = [58.5, 45.6];

/// Metres per pixel per metre of depth, across and down.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PixelScale {
    pub across: f64,
    pub down: f64,
}

impl PixelScale {
    /// From calibrated intrinsics.
    pub fn of_camera(camera: &PinholeCamera) -> PixelScale {
        PixelScale {
            across: 1.0 / camera.fx,
            down: 1.0 / camera.fy,
        }
    }

    /// From the IR camera's field of view, for a `width`×`height` depth image.
    pub fn of_field_of_view(width: usize, height: usize) -> PixelScale {
        let [h, v] = IR_FIELD_OF_VIEW_DEG.map(|d| (d.to_radians() / 2.0).tan() * 2.0);
        PixelScale {
            across: h / width as f64,
            down: v / height as f64,
        }
    }
}

/// An edge's depth is read this far (pixels) inside the polygon: on the edge itself half
/// the pixels see what lies behind the object.
pub const INSET_PX: f64 = 2.0;

/// A polygon's edges by footprints.
#[derive(Clone, Debug, PartialEq)]
pub struct Footprint {
    /// Each edge's length; `None` for an edge with an end off the image, which the
    /// footprint's walk over the image's pixels cannot measure.
    pub edges_m: Vec<Option<f64>>,
    /// For a quadrilateral: the mean of edges 0 and 2, and of edges 1 and 3.
    pub width_m: Option<f64>,
    pub height_m: Option<f64>,
}

/// The footprint measurement of the polygon `vertices` (depth-image pixels) on `depth`,
/// whose holes `filled` receives filled.
pub fn footprint(
    depth: &DepthImage,
    scale: PixelScale,
    vertices: &[(f64, f64)],
    filled: &mut Vec<f32>,
) -> Footprint {
    filled.resize(depth.metres.len(), f32::NAN);
    fill_holes_mode5(&depth.metres, depth.width, depth.height, 1, filled);
    let n = vertices.len();
    // Which side of each edge is inside: the polygon's winding, from its signed area.
    let winding: f64 = (0..n)
        .map(|k| {
            let ((x0, y0), (x1, y1)) = (vertices[k], vertices[(k + 1) % n]);
            x0 * y1 - x1 * y0
        })
        .sum::<f64>()
        .signum();
    let on_image = |(u, v): (f64, f64)| {
        (-0.5..depth.width as f64 - 0.5).contains(&u)
            && (-0.5..depth.height as f64 - 0.5).contains(&v)
    };
    let edges_m: Vec<Option<f64>> = (0..n)
        .map(|k| {
            let (a, b) = (vertices[k], vertices[(k + 1) % n]);
            if !on_image(a) || !on_image(b) {
                return None;
            }
            let (du, dv) = (b.0 - a.0, b.1 - a.1);
            let norm = du.hypot(dv).max(1e-12);
            let inward = (
                -dv / norm * winding * INSET_PX,
                du / norm * winding * INSET_PX,
            );
            Some(edge_length(
                filled,
                depth.width,
                depth.height,
                scale,
                (a, b),
                inward,
            ))
        })
        .collect();
    let mean = |i: usize, j: usize| Some((edges_m[i]? + edges_m[j]?) / 2.0);
    let (width_m, height_m) = match n {
        4 => (mean(0, 2), mean(1, 3)),
        _ => (None, None),
    };
    Footprint {
        edges_m,
        width_m,
        height_m,
    }
}

/// Walks from `a` to `b` a pixel at a time, adding each step's footprint at the depth of
/// the object's pixel beside it (`inward` of the edge; holes that filling left contribute
/// nothing).
fn edge_length(
    depth: &[f32],
    width: usize,
    height: usize,
    scale: PixelScale,
    (a, b): ((f64, f64), (f64, f64)),
    inward: (f64, f64),
) -> f64 {
    let (du, dv) = (b.0 - a.0, b.1 - a.1);
    let steps = du.abs().max(dv.abs()).ceil().max(1.0) as usize;
    let (su, sv) = (du / steps as f64, dv / steps as f64);
    let mut length = 0.0;
    for k in 0..steps {
        let (u, v) = (a.0 + su * (k as f64 + 0.5), a.1 + sv * (k as f64 + 0.5));
        let (x, y) = ((u + inward.0).round(), (v + inward.1).round());
        if x < 0.0 || y < 0.0 || x >= width as f64 || y >= height as f64 {
            continue;
        }
        let z = f64::from(depth[y as usize * width + x as usize]);
        if z.is_finite() {
            length += z * ((su * scale.across).powi(2) + (sv * scale.down).powi(2)).sqrt();
        }
    }
    length
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frontal_rectangle_measures_its_size() {
        let mut depth = DepthImage::new(64, 48);
        depth.metres.fill(2.0);
        depth.metres[10 * 64 + 20] = f32::NAN;
        let scale = PixelScale {
            across: 1.0 / 500.0,
            down: 1.0 / 400.0,
        };
        let rect = [(10.0, 10.0), (60.0, 10.0), (60.0, 40.0), (10.0, 40.0)];
        let f = footprint(&depth, scale, &rect, &mut Vec::new());
        // 50 px at 2 m / 500 px per metre of depth = 0.2 m; 30 px down at 400 = 0.15 m.
        assert!((f.width_m.unwrap() - 0.2).abs() < 1e-9, "{f:?}");
        assert!((f.height_m.unwrap() - 0.15).abs() < 1e-9, "{f:?}");
    }

    #[test]
    fn the_field_of_view_gives_the_kinects_usual_scale() {
        let s = PixelScale::of_field_of_view(640, 480);
        // About 571 pixels per unit of depth both ways, near the calibrated focal lengths.
        assert!((1.0 / s.across - 571.0).abs() < 5.0, "{}", 1.0 / s.across);
        assert!((1.0 / s.down - 571.0).abs() < 5.0, "{}", 1.0 / s.down);
    }
}
