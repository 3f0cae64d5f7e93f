//! Registration by a device's own tables (the calibration a Kinect stores, compiled by
//! [`DeviceRegistration`]): each depth pixel has a rectified RGB position, and a per-millimetre
//! shift moves it by the parallax of its depth. The registered image is what libfreenect's
//! `FREENECT_DEPTH_REGISTERED` gives (same pixels, depth kept to the fraction of a millimetre
//! where libfreenect truncates), colour is the RGB pixel a point lands on, and a point whose
//! RGB pixel shows a nearer surface is left uncoloured, as in the pinhole registration.
//!
//! Per frame it is two passes over slices — positions and z-buffer, then colour — with the
//! tables computed once; nothing is allocated.

use crate::calib::device_registration::{DeviceRegistration, MAX_MM};
use crate::calib::KinectCalibration;
use crate::process::kernel::Kernel;
use crate::process::pointcloud::{PointCloud, PointXyzRgba};
use crate::process::registration::{keep_nearest, uncolour_occluded};

/// The table registration's image sizes: the tables are for 640×480 depth and colour.
pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;
/// Rectified columns are in 1/256 pixel.
const X_SCALE: i32 = 256;

/// A device's tables, ready for the per-frame pass.
#[derive(Clone, Debug)]
pub struct TableRegistration {
    /// Depth camera rays, for the cloud (the intrinsics `KinectCalibration::from_device`
    /// derives).
    ray_x: Vec<f32>,
    ray_y: Vec<f32>,
    /// Per depth pixel: rectified column × 256, and rectified row with the pad's start lines
    /// taken off (a row outside the image when the pixel maps nowhere).
    column: Vec<i32>,
    row: Vec<i32>,
    /// Per millimetre: parallax shift × 256.
    shift: Vec<i32>,
    /// Per depth pixel, the RGB pixel it landed on in this frame (−1: none).
    target: Vec<i32>,
    /// The kernels the occlusion pass runs.
    kernel: Kernel,
}

impl TableRegistration {
    /// The tables of `calib`'s device; `None` when the calibration is not a device's own or
    /// its cameras are not the 640×480 images the tables describe.
    pub fn new(calib: &KinectCalibration) -> Option<TableRegistration> {
        let device = calib.device.as_ref()?;
        let sizes =
            [&calib.depth_camera, &calib.rgb_camera].map(|c| (c.width as usize, c.height as usize));
        if sizes != [(WIDTH, HEIGHT); 2] {
            return None;
        }
        let tables = DeviceRegistration::new(
            device,
            Some(crate::calib::device_registration::LIBFREENECT_RGB_DISTANCE_CM),
        );
        let offset = i32::from(tables.start_lines());
        let (column, row) = tables
            .rectified()
            .iter()
            .map(|&(x, y)| (x, y - offset))
            .unzip();
        let rays = calib.depth_camera.ray_table([0.0, 0.0]);
        Some(TableRegistration {
            ray_x: rays.x,
            ray_y: rays.y,
            column,
            row,
            shift: tables.shift_table().to_vec(),
            target: vec![-1; WIDTH * HEIGHT],
            kernel: Kernel::detect(),
        })
    }

    /// Runs the occlusion pass with `kernel`; `None` if this CPU cannot run it.
    pub fn with_kernel(mut self, kernel: Kernel) -> Option<TableRegistration> {
        kernel.is_available().then(|| {
            self.kernel = kernel;
            self
        })
    }

    /// Registered depth (metres, NaN where none; the nearest surface wins), the organized
    /// cloud, and its colours from the 640×480 RGB image when given.
    pub fn register_and_build_cloud(
        &mut self,
        metric: &[f32],
        rgb: Option<&[u8]>,
        registered: &mut [f32],
        cloud: &mut PointCloud,
    ) {
        let pixels = WIDTH * HEIGHT;
        registered.fill(f32::NAN);
        cloud.width = WIDTH;
        cloud.height = HEIGHT;
        cloud.points.resize(pixels, PointXyzRgba::INVALID);
        let (metric, registered) = (&metric[..pixels], &mut registered[..pixels]);
        let points = &mut cloud.points[..pixels];
        let (rx, ry) = (&self.ray_x[..pixels], &self.ray_y[..pixels]);
        let (column, row) = (&self.column[..pixels], &self.row[..pixels]);
        let target = &mut self.target[..pixels];
        for i in 0..pixels {
            let z = metric[i];
            if z.is_nan() || z <= 0.0 {
                points[i] = PointXyzRgba::INVALID;
                target[i] = -1;
                continue;
            }
            points[i] = PointXyzRgba {
                x: rx[i] * z,
                y: ry[i] * z,
                z,
                rgba: [0; 4],
            };
            // The shift is looked up by whole millimetres, as libfreenect does.
            let mm = ((z * 1000.0) as usize).min(MAX_MM - 1);
            // Integer division truncates toward zero, as in libfreenect's C: a position just
            // left of the image still lands in column 0.
            let x = (column[i] + self.shift[mm]) / X_SCALE;
            let y = row[i];
            target[i] = if (0..WIDTH as i32).contains(&x) && (0..HEIGHT as i32).contains(&y) {
                let t = y * WIDTH as i32 + x;
                keep_nearest(&mut registered[t as usize], z);
                t
            } else {
                -1
            };
        }
        let Some(rgb) = rgb else {
            return;
        };
        let rgb = &rgb[..pixels * 3];
        for (p, &t) in points.iter_mut().zip(target.iter()) {
            if let Ok(t) = usize::try_from(t) {
                let c = &rgb[t * 3..t * 3 + 3];
                p.rgba = [c[0], c[1], c[2], 255];
            }
        }
        // Registered depth is the depth camera's z here, as the tables keep it.
        uncolour_occluded(self.kernel, target, metric, registered, points);
    }
}
