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
use crate::process::registration::{keep_nearest, occluded};

/// The table registration's image sizes: the tables are for 640×480 depth and colour.
pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;
/// Rectified columns are in 1/256 pixel.
const X_SCALE: i32 = 256;
/// Largest parallax shift kept (× 256): 65 536 px, past every image.
const SHIFT_LIMIT: i32 = 1 << 24;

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
            .map(|&(x, y)| (x, y.saturating_sub(offset)))
            .unzip();
        let rays = calib.depth_camera.ray_table([0.0, 0.0]);
        Some(TableRegistration {
            ray_x: rays.x,
            ray_y: rays.y,
            column,
            row,
            // Bounded so that column + shift never overflows (a shift beyond ±2^24/256 px
            // leaves every image either way): plain adds then give the saturating result.
            shift: tables
                .shift_table()
                .iter()
                .map(|&v| v.clamp(-SHIFT_LIMIT, SHIFT_LIMIT))
                .collect(),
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
        // Pass 1: where each point lands, and the z-buffer. The targets are computed eight
        // at a time where the CPU has AVX2 (the same integers as the portable loop); the
        // z-buffer stays scalar, as neighbouring points land on the same RGB pixel.
        #[cfg(target_arch = "x86_64")]
        let done = if self.kernel.has_avx2() {
            // SAFETY: AVX2 is present (the kernel was only selected on such a CPU); every
            // slice holds `pixels` values and the shift table MAX_MM.
            unsafe { targets_avx2(metric, column, row, &self.shift, target) }
        } else {
            0
        };
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        targets_portable(
            &metric[done..],
            &column[done..],
            &row[done..],
            &self.shift,
            &mut target[done..],
        );
        for (&t, &z) in target.iter().zip(metric) {
            if let Ok(t) = usize::try_from(t) {
                keep_nearest(&mut registered[t], z);
            }
        }
        // Pass 2, on the finished z-buffer: every cloud point written once, coloured by the
        // RGB pixel it landed on unless a nearer surface hides it there (registered depth is
        // the depth camera's z here, as the tables keep it).
        let rgb = rgb.map(|rgb| &rgb[..pixels * 3]);
        for i in 0..pixels {
            let z = metric[i];
            if z.is_nan() || z <= 0.0 {
                points[i] = PointXyzRgba::INVALID;
                continue;
            }
            let rgba = match (rgb, usize::try_from(target[i])) {
                (Some(rgb), Ok(t)) if !occluded(registered[t], z) => {
                    [rgb[t * 3], rgb[t * 3 + 1], rgb[t * 3 + 2], 255]
                }
                _ => [0; 4],
            };
            points[i] = PointXyzRgba {
                x: rx[i] * z,
                y: ry[i] * z,
                z,
                rgba,
            };
        }
    }
}

/// Where each depth point lands on the RGB grid (−1: no depth, or outside the image).
fn targets_portable(
    metric: &[f32],
    column: &[i32],
    row: &[i32],
    shift: &[i32],
    target: &mut [i32],
) {
    for (i, t) in target.iter_mut().enumerate() {
        let z = metric[i];
        if z.is_nan() || z <= 0.0 {
            *t = -1;
            continue;
        }
        // The shift is looked up by whole millimetres, as libfreenect does.
        let mm = ((z * 1000.0) as usize).min(MAX_MM - 1);
        // Integer division truncates toward zero, as in libfreenect's C: a position just
        // left of the image still lands in column 0.
        let x = (column[i] + shift[mm]) / X_SCALE;
        let y = row[i];
        *t = if (0..WIDTH as i32).contains(&x) && (0..HEIGHT as i32).contains(&y) {
            y * WIDTH as i32 + x
        } else {
            -1
        };
    }
}

/// `targets_portable` eight points at a time; returns how many leading points it did (a
/// multiple of 8).
///
/// # Safety
/// The CPU must support AVX2; `shift` must hold [`MAX_MM`] values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn targets_avx2(
    metric: &[f32],
    column: &[i32],
    row: &[i32],
    shift: &[i32],
    target: &mut [i32],
) -> usize {
    use std::arch::x86_64::*;
    let n = metric
        .len()
        .min(column.len())
        .min(row.len())
        .min(target.len());
    let whole = n - n % 8;
    assert!(shift.len() >= MAX_MM);
    let (zero, thousand) = (_mm256_setzero_ps(), _mm256_set1_ps(1000.0));
    let last_mm = _mm256_set1_ps((MAX_MM - 1) as f32);
    let minus_one = _mm256_set1_epi32(-1);
    let (width, height) = (
        _mm256_set1_epi32(WIDTH as i32),
        _mm256_set1_epi32(HEIGHT as i32),
    );
    let round_toward_zero = _mm256_set1_epi32(X_SCALE - 1);
    for c in (0..whole).step_by(8) {
        // SAFETY: c + 8 ≤ n, the length of every per-pixel slice; the gather reads shift
        // only at indices clamped to 0..MAX_MM, and only for lanes with a depth.
        unsafe {
            let z = _mm256_loadu_ps(metric.as_ptr().add(c));
            // Ordered compare: NaN is no depth, like the portable test.
            let valid = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_GT_OQ>(z, zero));
            // Clamped as a float first: a depth past 2^31 mm would convert to i32::MIN,
            // where the portable `as usize` saturates (both then take the last entry).
            let mm = _mm256_cvttps_epi32(_mm256_min_ps(_mm256_mul_ps(z, thousand), last_mm));
            let mm = _mm256_max_epi32(mm, _mm256_setzero_si256());
            let s =
                _mm256_mask_i32gather_epi32::<4>(_mm256_setzero_si256(), shift.as_ptr(), mm, valid);
            let sum = _mm256_add_epi32(_mm256_loadu_si256(column.as_ptr().add(c).cast()), s);
            // Division by 256 truncating toward zero: add 255 to negatives, shift.
            let bias = _mm256_and_si256(_mm256_srai_epi32::<31>(sum), round_toward_zero);
            let x = _mm256_srai_epi32::<8>(_mm256_add_epi32(sum, bias));
            let y = _mm256_loadu_si256(row.as_ptr().add(c).cast());
            let inside = _mm256_and_si256(
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(x, minus_one),
                    _mm256_cmpgt_epi32(width, x),
                ),
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(y, minus_one),
                    _mm256_cmpgt_epi32(height, y),
                ),
            );
            let t = _mm256_add_epi32(_mm256_mullo_epi32(y, width), x);
            let t = _mm256_blendv_epi8(minus_one, t, _mm256_and_si256(inside, valid));
            _mm256_storeu_si256(target.as_mut_ptr().add(c).cast(), t);
        }
    }
    whole
}
