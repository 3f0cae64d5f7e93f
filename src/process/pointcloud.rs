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

// The wire layout below relies on it: three f32 and four bytes, no padding.
const _: () = assert!(std::mem::size_of::<PointXyzRgba>() == 16);

impl PointXyzRgba {
    /// The point as `foxglove.PointCloud` packs it: x, y, z as little-endian f32, then rgba.
    pub fn wire_bytes(&self) -> [u8; 16] {
        let mut b = [0u8; 16];
        b[0..4].copy_from_slice(&self.x.to_le_bytes());
        b[4..8].copy_from_slice(&self.y.to_le_bytes());
        b[8..12].copy_from_slice(&self.z.to_le_bytes());
        b[12..16].copy_from_slice(&self.rgba);
        b
    }
}

/// Appends the points' wire bytes ([`PointXyzRgba::wire_bytes`]) to `out`.
pub fn append_wire_bytes(points: &[PointXyzRgba], out: &mut Vec<u8>) {
    #[cfg(target_endian = "little")]
    {
        // SAFETY: PointXyzRgba is repr(C): three f32 and a [u8; 4], 16 bytes with no padding
        // (asserted above), so every byte of the slice's memory is initialized, and u8 has no
        // alignment to meet. The byte slice covers exactly the points' memory and lives no
        // longer than the borrow of `points`. On a little-endian target those bytes are the
        // wire layout.
        let bytes = unsafe {
            std::slice::from_raw_parts(points.as_ptr().cast::<u8>(), std::mem::size_of_val(points))
        };
        out.extend_from_slice(bytes);
    }
    #[cfg(not(target_endian = "little"))]
    for p in points {
        out.extend_from_slice(&p.wire_bytes());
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
