//! Point clouds in the depth camera frame: organized (one point per depth pixel, invalid
//! points NaN) and dense (valid points only). Each point is 16 bytes, x y z `f32` in metres
//! then r g b a, the layout Foxglove's `PointCloud` and PCL's `PointXYZRGBA` use, so clouds are
//! published without conversion.

use crate::process::registration::{Registration, Rgba};

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PointXyzRgba {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    /// Colour; alpha 0 means the RGB camera did not see this point.
    pub rgba: Rgba,
}

impl PointXyzRgba {
    pub const INVALID: PointXyzRgba = PointXyzRgba {
        x: f32::NAN,
        y: f32::NAN,
        z: f32::NAN,
        rgba: [0; 4],
    };

    pub fn is_valid(&self) -> bool {
        self.z.is_finite()
    }
}

/// A cloud; `height == 1` for dense clouds, the depth image's size for organized ones.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud {
    pub width: usize,
    pub height: usize,
    pub points: Vec<PointXyzRgba>,
}

impl PointCloud {
    /// An organized cloud of `width`×`height` invalid points.
    pub fn organized(width: usize, height: usize) -> PointCloud {
        PointCloud {
            width,
            height,
            points: vec![PointXyzRgba::INVALID; width * height],
        }
    }

    pub fn is_organized(&self) -> bool {
        self.height > 1
    }

    pub fn valid_count(&self) -> usize {
        self.points.iter().filter(|p| p.is_valid()).count()
    }

    /// Fills `out` with the valid points of this cloud, in pixel order (reusing its buffer).
    pub fn to_dense(&self, out: &mut PointCloud) {
        out.points.clear();
        out.points
            .extend(self.points.iter().filter(|p| p.is_valid()));
        out.width = out.points.len();
        out.height = 1;
    }
}

/// Back-projects metric depth into an organized cloud, colours optional (`None` = alpha 0).
pub fn organized_cloud(
    reg: &Registration,
    metric: &[f32],
    colours: Option<&[Rgba]>,
    out: &mut PointCloud,
) {
    out.width = reg.depth_width;
    out.height = reg.depth_height;
    out.points.resize(reg.depth_pixels(), PointXyzRgba::INVALID);
    for (i, (p, &z)) in out.points.iter_mut().zip(metric).enumerate() {
        if z > 0.0 {
            let (x, y) = reg.ray(i);
            *p = PointXyzRgba {
                x: x * z,
                y: y * z,
                z,
                rgba: colours.map_or([0; 4], |c| c[i]),
            };
        } else {
            *p = PointXyzRgba::INVALID;
        }
    }
}
