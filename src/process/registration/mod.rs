//! Depth ↔ RGB registration with the pinhole models and extrinsics of a [`KinectCalibration`].
//!
//! Each depth pixel (u, v) with depth Z back-projects through the depth camera's ray table to
//! `P_ir = Z·(x, y, 1)`, moves to the RGB frame with `P_rgb = R·P_ir + T`, and projects through
//! the RGB camera's distortion and intrinsics. From that one mapping:
//! - [`Registration::register_depth`] writes depth into the RGB pixel grid, keeping the nearest
//!   surface where several depth pixels land on one RGB pixel (z-buffer);
//! - [`Registration::colour_depth`] samples the RGB image bilinearly for every depth pixel;
//! - [`Registration::register_and_build_cloud`] does both and builds the organized cloud in
//!   one pass (the chain's), with the portable code here or the AVX2 / AVX-512 versions in
//!   `avx2.rs` / `avx512.rs`, which give the same bytes.
//!
//! A depth pixel is coloured only where the RGB camera sees it: after the z-buffer, a point
//! whose RGB pixel holds a nearer surface (by more than [`occluded`]'s margin) is hidden
//! from the RGB camera and left uncoloured, like a point outside the RGB image.
//!
//! `table` is the other registration: the device's own tables, as libfreenect applies them.
//!
//! All per-frame work is on slices with tables computed once, in `f32`.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(target_arch = "x86_64")]
mod lens;
pub mod table;

use crate::calib::camera::blend_2x2;
use crate::calib::KinectCalibration;
use crate::frame::pointcloud::Rgba;
use crate::frame::pointcloud::{PointCloud, PointXyzRgba};
use crate::process::kernel::Kernel;

/// Precomputed depth → RGB mapping for one calibration.
#[derive(Clone, Debug)]
pub struct Registration {
    pub depth_width: usize,
    pub depth_height: usize,
    pub rgb_width: usize,
    pub rgb_height: usize,
    ray_x: Vec<f32>,
    ray_y: Vec<f32>,
    r: [f32; 9],
    t: [f32; 3],
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    k1: f32,
    k2: f32,
    k3: f32,
    p1: f32,
    p2: f32,
    /// Which implementation runs the fused pass.
    kernel: Kernel,
}

/// Where a depth pixel lands in the RGB camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RgbHit {
    pub u: f32,
    pub v: f32,
    /// Depth along the RGB camera's optical axis.
    pub z: f32,
}

impl Registration {
    pub fn new(calib: &KinectCalibration) -> Registration {
        let rays = calib.depth_camera.ray_table(calib.ir_offset_px);
        let r = calib.rotation_matrix();
        let t = calib.translation();
        let rgb = &calib.rgb_camera;
        let d = rgb.distortion;
        Registration {
            depth_width: rays.width,
            depth_height: rays.height,
            rgb_width: rgb.width as usize,
            rgb_height: rgb.height as usize,
            ray_x: rays.x,
            ray_y: rays.y,
            r: std::array::from_fn(|i| r[(i / 3, i % 3)] as f32),
            t: [t.x as f32, t.y as f32, t.z as f32],
            fx: rgb.fx as f32,
            fy: rgb.fy as f32,
            cx: rgb.cx as f32,
            cy: rgb.cy as f32,
            k1: d.k1 as f32,
            k2: d.k2 as f32,
            k3: d.k3 as f32,
            p1: d.p1 as f32,
            p2: d.p2 as f32,
            kernel: Kernel::detect(),
        }
    }

    /// The kernel the fused pass runs (the fastest the CPU has, unless set).
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Runs the fused pass with `kernel`; `None` if this CPU cannot run it.
    pub fn with_kernel(mut self, kernel: Kernel) -> Option<Registration> {
        kernel.is_available().then(|| {
            self.kernel = kernel;
            self
        })
    }

    /// Number of depth pixels this mapping covers.
    pub fn depth_pixels(&self) -> usize {
        self.depth_width * self.depth_height
    }

    /// The ray of depth pixel `i`: a point at depth Z is (x·Z, y·Z, Z).
    #[inline(always)]
    pub fn ray(&self, i: usize) -> (f32, f32) {
        (self.ray_x[i], self.ray_y[i])
    }

    /// Projects a point on the ray (x, y, 1) at depth `z` into the RGB camera: (u, v, depth
    /// along the RGB axis). Branch-free so row loops vectorise; a NaN `z` gives NaN.
    #[inline(always)]
    fn project(&self, x: f32, y: f32, z: f32) -> (f32, f32, f32) {
        let r = &self.r;
        let qx = z * (r[0] * x + r[1] * y + r[2]) + self.t[0];
        let qy = z * (r[3] * x + r[4] * y + r[5]) + self.t[1];
        let qz = z * (r[6] * x + r[7] * y + r[8]) + self.t[2];
        let inv = 1.0 / qz;
        let xn = qx * inv;
        let yn = qy * inv;
        let r2 = xn * xn + yn * yn;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // Brown–Conrady's tangential terms regrouped around one shared factor:
        // xd = xn·radial + 2·p1·xn·yn + p2·(r² + 2·xn²) = xn·s + p2·r², and likewise yd.
        let s = radial + (2.0 * self.p1) * yn + (2.0 * self.p2) * xn;
        let xd = xn * s + self.p2 * r2;
        let yd = yn * s + self.p1 * r2;
        (self.fx * xd + self.cx, self.fy * yd + self.cy, qz)
    }

    /// Maps depth pixel `i` at depth `z` (metres, finite) into the RGB image. `None` when the
    /// point is behind the RGB camera.
    pub fn map(&self, i: usize, z: f32) -> Option<RgbHit> {
        let (x, y) = self.ray(i);
        let (u, v, qz) = self.project(x, y, z);
        (qz > 0.0 && u.is_finite() && v.is_finite()).then_some(RgbHit { u, v, z: qz })
    }

    /// Projects one row of depth pixels into `proj` (fixed-point RGB coordinates and depth).
    fn project_row(&self, row: usize, metric_row: &[f32], proj: &mut RowProjection) {
        let w = self.depth_width;
        let start = row * w;
        let (rx, ry) = (&self.ray_x[start..start + w], &self.ray_y[start..start + w]);
        let metric_row = &metric_row[..w];
        let pz = &mut proj.z[start..start + w];
        let (rw, rh) = (self.rgb_width as i32, self.rgb_height as i32);
        let (nearest, sample, fraction) = (
            &mut proj.nearest[start..start + w],
            &mut proj.sample[..w],
            &mut proj.fraction[..w],
        );
        for k in 0..w {
            let (u, v, qz) = self.project(rx[k], ry[k], metric_row[k]);
            let (u256, v256) = (to_fixed_256(u), to_fixed_256(v));
            pz[k] = qz;
            // Selects, not branches, so the loop vectorises.
            let in_front = qz > 0.0;
            let (nu, nv) = ((u256 + 128) >> 8, (v256 + 128) >> 8);
            let on_image = in_front & (nu >= 0) & (nv >= 0) & (nu < rw) & (nv < rh);
            nearest[k] = if on_image { nv * rw + nu } else { -1 };
            let (x0, y0) = (u256 >> 8, v256 >> 8);
            // The last column and row have no right/lower neighbour to blend with.
            let inside = in_front & (x0 >= 0) & (y0 >= 0) & (x0 < rw - 1) & (y0 < rh - 1);
            sample[k] = if inside { (y0 * rw + x0) * 3 } else { -1 };
            fraction[k] = ((u256 >> 4) & 15) as u32 | (((v256 >> 4) & 15) as u32) << 8;
        }
    }

    /// Scratch for one row of projections; make one per thread and reuse it.
    pub fn row_projection(&self) -> RowProjection {
        let w = self.depth_width;
        RowProjection {
            nearest: vec![-1; self.depth_pixels()],
            sample: vec![-1; w],
            fraction: vec![0; w],
            weights: vec![0; w],
            z: vec![0.0; self.depth_pixels()],
        }
    }

    /// Writes depth on the RGB camera's grid: for each RGB pixel the nearest depth (metres
    /// along the RGB camera's axis) that maps there, `NaN` where none does.
    pub fn register_depth(&self, metric: &[f32], out: &mut [f32], proj: &mut RowProjection) {
        out.fill(f32::NAN);
        let w = self.depth_width;
        for (row, metric_row) in metric.chunks_exact(w).enumerate().take(self.depth_height) {
            self.project_row(row, metric_row, proj);
            proj.register_row(row * w, w, out);
        }
    }

    /// Colours every depth pixel from the RGB image (interleaved RGB, bilinear sampling).
    pub fn colour_depth(
        &self,
        metric: &[f32],
        rgb: &[u8],
        out: &mut [Rgba],
        proj: &mut RowProjection,
    ) {
        let w = self.depth_width;
        for (row, metric_row) in metric.chunks_exact(w).enumerate().take(self.depth_height) {
            self.project_row(row, metric_row, proj);
            let stride = self.rgb_width * 3;
            for k in 0..w {
                out[row * w + k] = proj.colour(k, rgb, stride);
            }
        }
    }

    /// The whole per-pixel stage in one pass: registered depth (z-buffered), colour sampled
    /// for each depth pixel, and the organized cloud. One projection serves all three.
    pub fn register_and_build_cloud(
        &self,
        metric: &[f32],
        rgb: Option<&[u8]>,
        registered: &mut [f32],
        cloud: &mut PointCloud,
        proj: &mut RowProjection,
    ) {
        registered.fill(f32::NAN);
        let w = self.depth_width;
        cloud.width = w;
        cloud.height = self.depth_height;
        cloud
            .points
            .resize(self.depth_pixels(), PointXyzRgba::INVALID);
        let rgb_bytes = self.rgb_width * self.rgb_height * 3;
        if let Some(rgb) = rgb {
            assert_eq!(
                rgb.len(),
                rgb_bytes,
                "RGB image size does not match the calibration"
            );
        }
        // The vector kernels compute RGB row offsets with 16-bit multiplies and byte offsets
        // in 32-bit lanes; every Kinect mode is far inside both limits.
        #[cfg(target_arch = "x86_64")]
        let offsets_fit = self.rgb_width < 1 << 15 && rgb_bytes < i32::MAX as usize;
        // SAFETY (both): `with_kernel`/`detect` only select a kernel the CPU has; the RGB
        // image was checked to be whole; the width is a multiple of the lane count, the
        // offsets fit, and the cloud was sized to the depth image just above.
        let vector_pass_ran = 'vector: {
            #[cfg(target_arch = "x86_64")]
            if self.kernel == Kernel::Avx512 && w.is_multiple_of(16) && offsets_fit {
                unsafe {
                    self.register_frame_avx512(metric, rgb, registered, &mut cloud.points, proj)
                };
                break 'vector true;
            }
            #[cfg(target_arch = "x86_64")]
            if self.kernel.has_avx2() && w.is_multiple_of(8) && offsets_fit {
                unsafe {
                    self.register_frame_avx2(metric, rgb, registered, &mut cloud.points, proj)
                };
                break 'vector true;
            }
            false
        };
        if !vector_pass_ran {
            self.register_frame_portable(metric, rgb, registered, cloud, proj);
        }
        if rgb.is_some() {
            proj.uncolour_occluded(self.kernel, registered, &mut cloud.points);
        }
    }

    /// The fused pass, one pixel at a time.
    fn register_frame_portable(
        &self,
        metric: &[f32],
        rgb: Option<&[u8]>,
        registered: &mut [f32],
        cloud: &mut PointCloud,
        proj: &mut RowProjection,
    ) {
        let w = self.depth_width;
        let stride = self.rgb_width * 3;
        let rows = metric.chunks_exact(w).zip(cloud.points.chunks_exact_mut(w));
        for (row, (metric_row, points)) in rows.enumerate().take(self.depth_height) {
            self.project_row(row, metric_row, proj);
            let start = row * w;
            let (rx, ry) = (&self.ray_x[start..start + w], &self.ray_y[start..start + w]);
            for k in 0..w {
                let z = metric_row[k];
                if z.is_nan() || z <= 0.0 {
                    points[k] = PointXyzRgba::INVALID;
                    proj.nearest[start + k] = -1;
                    continue;
                }
                points[k] = PointXyzRgba {
                    x: rx[k] * z,
                    y: ry[k] * z,
                    z,
                    rgba: rgb.map_or([0; 4], |rgb| proj.colour(k, rgb, stride)),
                };
            }
            proj.register_row(start, w, registered);
        }
    }
}

/// Whether a point at depth `z` (along the RGB camera's axis) is hidden from the RGB camera
/// by `nearest`, the nearest depth registered at its RGB pixel. Neighbouring points of one
/// surface land on the same RGB pixel a few millimetres apart (the RGB image is coarser than
/// the depth image; disparity steps are ~1 % of the depth at 3 m), so only a surface nearer
/// by more than 1 cm + 3 % of the depth counts as another surface in front. The vector
/// kernels compute the same expression in the same order.
#[inline(always)]
pub fn occluded(nearest: f32, z: f32) -> bool {
    nearest < z * OCCLUSION_KEEP - OCCLUSION_MARGIN_M
}

/// Fixed part of the occlusion margin, metres.
pub const OCCLUSION_MARGIN_M: f32 = 0.01;
/// 1 − the depth-proportional part of the occlusion margin (3 %).
pub const OCCLUSION_KEEP: f32 = 0.97;

/// Takes the colour off every point hidden from the RGB camera: point `i` landed on RGB
/// pixel `target[i]` (−1: none) at depth `z[i]`, `registered` is the finished z-buffer.
/// Only occluded points are written to.
pub fn uncolour_occluded(
    kernel: Kernel,
    target: &[i32],
    z: &[f32],
    registered: &[f32],
    points: &mut [PointXyzRgba],
) {
    let n = target.len().min(z.len()).min(points.len());
    let (target, z, points) = (&target[..n], &z[..n], &mut points[..n]);
    #[cfg(target_arch = "x86_64")]
    if kernel.has_avx2() {
        // SAFETY: the kernel was only selected on a CPU with AVX2; every slice holds `n`
        // values; the gather reads `registered` only at targets checked to be inside it.
        let done = unsafe { avx2::uncolour_occluded_avx2(target, z, registered, points) };
        uncolour_occluded_portable(&target[done..], &z[done..], registered, &mut points[done..]);
        return;
    }
    let _ = kernel;
    uncolour_occluded_portable(target, z, registered, points);
}

fn uncolour_occluded_portable(
    target: &[i32],
    z: &[f32],
    registered: &[f32],
    points: &mut [PointXyzRgba],
) {
    for ((&j, &z), p) in target.iter().zip(z).zip(points) {
        if let Some(&nearest) = usize::try_from(j).ok().and_then(|j| registered.get(j)) {
            if occluded(nearest, z) {
                p.rgba = [0; 4];
            }
        }
    }
}

/// One row of depth pixels projected into the RGB camera.
#[derive(Clone, Debug)]
pub struct RowProjection {
    /// Per depth pixel of the frame (the occlusion pass needs them all after the z-buffer):
    /// the RGB pixel index it lands on (nearest centre), −1 if none.
    nearest: Vec<i32>,
    /// Byte offset of the top-left pixel of the 2×2 colour block, −1 if none.
    sample: Vec<i32>,
    /// Bilinear weights in sixteenths: x in bits 0–7, y in bits 8–15.
    fraction: Vec<u32>,
    /// The vector kernels' form of the bilinear weights: bytes (16 − fx, fx) in the low
    /// word, 16 − fy in the high word.
    weights: Vec<u32>,
    /// Per depth pixel of the frame: depth along the RGB camera's axis (not positive, or
    /// NaN, when not in front of it).
    z: Vec<f32>,
}

impl RowProjection {
    /// z-buffers the `w` pixels of the row starting at depth pixel `start` into the
    /// registered image.
    fn register_row(&self, start: usize, w: usize, registered: &mut [f32]) {
        let row = start..start + w;
        for (&j, &z) in self.nearest[row.clone()].iter().zip(&self.z[row]) {
            if let Ok(j) = usize::try_from(j) {
                keep_nearest(&mut registered[j], z);
            }
        }
    }

    /// After the whole frame is z-buffered: points whose RGB pixel shows a nearer surface
    /// lose their colour.
    fn uncolour_occluded(&self, kernel: Kernel, registered: &[f32], points: &mut [PointXyzRgba]) {
        uncolour_occluded(kernel, &self.nearest, &self.z, registered, points);
    }

    /// Pixel `k`'s colour (alpha 255), or all zero where the RGB camera does not see it.
    #[inline(always)]
    fn colour(&self, k: usize, rgb: &[u8], stride: usize) -> Rgba {
        match usize::try_from(self.sample[k]) {
            Ok(top) => {
                let f = self.fraction[k];
                let [r, g, b] = blend_2x2(rgb, top, stride, f & 0xFF, f >> 8);
                [r, g, b, 255]
            }
            Err(_) => [0; 4],
        }
    }
}

/// A pixel coordinate in 1/256 pixel, rounded. Far-off and NaN positions become −2 000 000/256
/// px, outside every image. Adding 1.5·2²³ puts the rounded value in the float's low mantissa
/// bits; unlike `as i32` this vectorises.
#[inline(always)]
// Not `clamp`: it would keep NaN, and NaN must land outside the image.
#[allow(clippy::manual_clamp)]
fn to_fixed_256(u: f32) -> i32 {
    let scaled = (u * 256.0).max(-2_000_000.0).min(2_000_000.0);
    (scaled + 12_582_912.0).to_bits() as i32 - 0x4B40_0000
}

/// z-buffer update: keeps the smaller depth; an empty (`NaN`) slot takes any depth. `z` is
/// never NaN (only points in front of the RGB camera are registered).
#[inline(always)]
pub fn keep_nearest(slot: &mut f32, z: f32) {
    // This select is exactly one `minss` (which answers its second operand when the first is
    // NaN); `f32::min` would add a NaN fix-up for `z` that cannot occur. Branch-free: which
    // surface wins is unpredictable, a branch here would mispredict often.
    *slot = if *slot < z { *slot } else { z };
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn map_agrees_with_the_double_precision_camera_model() {
        let calib = KinectCalibration::kinect_v1_default();
        let reg = Registration::new(&calib);
        let (u, v, z) = (100usize, 400usize, 1.3f64);
        let p_ir = calib.depth_camera.unproject(u as f64, v as f64, z).unwrap();
        let p_rgb: Point3<f64> = calib.depth_to_rgb * p_ir;
        let (eu, ev) = calib.rgb_camera.project(&p_rgb).unwrap();
        let hit = reg.map(v * 640 + u, z as f32).unwrap();
        assert!((hit.u as f64 - eu).abs() < 1e-3 && (hit.v as f64 - ev).abs() < 1e-3);
        assert!((hit.z as f64 - p_rgb.z).abs() < 1e-6);
    }

    #[test]
    fn fixed_point_conversion_rounds_and_sends_nan_far_away() {
        assert_eq!(to_fixed_256(1.0), 256);
        assert_eq!(to_fixed_256(-0.5), -128);
        assert_eq!(to_fixed_256(2.0 + 1.0 / 512.0 + 1e-4), 513);
        assert_eq!(to_fixed_256(f32::NAN), -2_000_000);
        assert_eq!(to_fixed_256(f32::INFINITY), 2_000_000);
    }

    #[test]
    fn nearest_surface_wins_the_z_buffer() {
        let mut slot = f32::NAN;
        keep_nearest(&mut slot, 2.0);
        keep_nearest(&mut slot, 1.0);
        keep_nearest(&mut slot, 3.0);
        assert_eq!(slot, 1.0);
    }
}
