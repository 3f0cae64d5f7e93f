//! Registration by a device's own tables (the calibration a Kinect stores, compiled by
//! [`DeviceRegistration`]): each depth pixel has a rectified RGB position, and a per-millimetre
//! shift moves it by the parallax of its depth. The registered image is what libfreenect's
//! `FREENECT_DEPTH_REGISTERED` gives (same pixels, depth kept to the fraction of a millimetre
//! where libfreenect truncates), colour is the RGB pixel a point lands on, and a point whose
//! RGB pixel shows a nearer surface is left uncoloured, found along the row rather than by the
//! z-buffer so that a cloud alone costs no registered image.
//!
//! Per frame it is passes over slices — positions, the z-buffer when the registered image is
//! wanted, then colour — with the tables computed once; nothing is allocated.

use crate::calib::device_registration::{DeviceRegistration, MAX_MM};
use crate::calib::KinectCalibration;
use crate::frame::pointcloud::{PointCloud, PointXyzRgba, WireCloud};
use crate::process::kernel::Kernel;
use crate::process::registration::keep_nearest;

/// The table registration's image sizes: the tables are for 640×480 depth and colour.
pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;
/// Rectified columns are in 1/256 pixel.
const X_SCALE: i32 = 256;
/// A landing pixel is kept as `row << TARGET_ROW_SHIFT | column`: the column, which the
/// occlusion scan compares, is then a mask away.
const TARGET_ROW_SHIFT: i32 = 10;
const TARGET_COLUMN_MASK: i32 = (1 << TARGET_ROW_SHIFT) - 1;
const _: () = assert!(WIDTH as i32 <= TARGET_COLUMN_MASK + 1);

/// The RGB pixel index of a landing pixel (non-negative).
#[inline(always)]
fn rgb_index(target: i32) -> usize {
    (target >> TARGET_ROW_SHIFT) as usize * WIDTH + (target & TARGET_COLUMN_MASK) as usize
}

/// Depths at which the parallax's direction is read off the shift table, mm.
const NEAR_MM: usize = 500;
const FAR_MM: usize = 4000;
/// Largest parallax shift kept (× 256): 65 536 px, past every image.
const SHIFT_LIMIT: i32 = 1 << 24;

/// A device's tables, ready for the per-frame pass.
#[derive(Clone, Debug)]
pub struct TableRegistration {
    /// Depth camera rays, for the cloud (the intrinsics `KinectCalibration::from_device`
    /// derives).
    rays: Rays,
    /// Per depth pixel: rectified column × 256, and rectified row with the pad's start lines
    /// taken off (a row outside the image when the pixel maps nowhere).
    column: Vec<i32>,
    row: Vec<i32>,
    /// Per millimetre: parallax shift × 256.
    shift: Vec<i32>,
    /// Per depth pixel, the RGB pixel it landed on in this frame, as its row shifted by
    /// [`TARGET_ROW_SHIFT`] above its column (−1: none).
    target: Vec<i32>,
    /// The kernels the position pass runs.
    kernel: Kernel,
    /// Whether nearer depths shift further right on the RGB grid (the side the RGB camera
    /// sits on decides), the direction [`visible_in_row`] scans.
    near_moves_right: bool,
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
        let shift = tables.shift_table();
        let near_moves_right = shift[NEAR_MM] >= shift[FAR_MM];
        Some(TableRegistration {
            rays: Rays::new(rays.x, rays.y),
            column,
            row,
            // Bounded so that column + shift never overflows (a shift beyond ±2^24/256 px
            // leaves every image either way): plain adds then give the saturating result.
            shift: shift
                .iter()
                .map(|&v| v.clamp(-SHIFT_LIMIT, SHIFT_LIMIT))
                .collect(),
            target: vec![-1; WIDTH * HEIGHT],
            kernel: Kernel::detect(),
            near_moves_right,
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
        self.register(
            metric,
            rgb,
            TableOutputs {
                registered: Some(registered),
                organized: Some(cloud),
                points: None,
                decimated: None,
            },
        );
    }

    /// The registration pass, writing only the outputs given: where each point lands on
    /// the RGB grid; the z-buffered registered image; then each point, coloured by the RGB
    /// pixel it landed on unless a nearer surface hides it there, into the organized cloud,
    /// the wire-layout points, and every n-th row and column of those.
    ///
    /// A point is hidden when, along its row in the direction the parallax pushes nearer
    /// surfaces, an earlier point already reached past its RGB column: the RGB camera sits
    /// beside the depth camera on the row's axis, so what covers a point's RGB pixel is a
    /// nearer surface met earlier on the same row. The test needs no z-buffer, so the
    /// cloud is the same whether or not the registered image is made.
    pub fn register(&mut self, metric: &[f32], rgb: Option<&[u8]>, out: TableOutputs<'_>) {
        let pixels = WIDTH * HEIGHT;
        let metric = &metric[..pixels];
        let landing = Landing {
            column: &self.column[..pixels],
            row: &self.row[..pixels],
            shift: &self.shift,
            kernel: self.kernel,
        };
        // The whole frame's landing pixels are kept only for the z-buffer; the colour pass
        // alone finds each row's as it goes.
        let whole_frame = match out.registered {
            Some(registered) => {
                let target = &mut self.target[..pixels];
                landing.find(0..pixels, metric, target);
                // The z-buffer stays scalar: neighbouring points land on the same RGB pixel.
                let registered = &mut registered[..pixels];
                registered.fill(f32::NAN);
                for (&t, &z) in target.iter().zip(metric) {
                    if t >= 0 {
                        keep_nearest(&mut registered[rgb_index(t)], z);
                    }
                }
                Some(&self.target[..pixels])
            }
            None => None,
        };
        let pass = ColourPass {
            metric,
            landing,
            whole_frame,
            rays: &self.rays,
            rgb: rgb.map_or(&[][..], |rgb| &rgb[..pixels * 3]),
            near_moves_right: self.near_moves_right,
        };
        if let Some((points, decimation)) = out.decimated {
            let step = decimation.max(1);
            let room = HEIGHT.div_ceil(step) * WIDTH.div_ceil(step);
            points.fill_with(room, |w| pass.run(step, false, |_, p| w.push(p)));
        }
        match (out.organized, out.points) {
            (None, Some(points)) => {
                points.fill_with(pixels, |w| pass.run(1, false, |_, p| w.push(p)));
            }
            (Some(cloud), points) => {
                cloud.width = WIDTH;
                cloud.height = HEIGHT;
                cloud.points.resize(pixels, PointXyzRgba::INVALID);
                let organized = &mut cloud.points[..pixels];
                pass.run(1, true, |i, p| organized[i] = p);
                if let Some(points) = points {
                    points.fill_from(cloud);
                }
            }
            (None, None) => {}
        }
    }
}

/// The depth camera's rays (`X = x·Z`, `Y = y·Z`): by column and by row when the camera has
/// no distortion (a device's own calibration), which reads 5 KB instead of 2.4 MB a frame.
#[derive(Clone, Debug)]
enum Rays {
    Separable { x: Vec<f32>, y: Vec<f32> },
    PerPixel { x: Vec<f32>, y: Vec<f32> },
}

impl Rays {
    fn new(x: Vec<f32>, y: Vec<f32>) -> Rays {
        let same = |a: f32, b: f32| a.to_bits() == b.to_bits();
        let separable = x.len() == WIDTH * HEIGHT
            && y.len() == WIDTH * HEIGHT
            && (0..HEIGHT).all(|v| {
                (0..WIDTH)
                    .all(|u| same(x[v * WIDTH + u], x[u]) && same(y[v * WIDTH + u], y[v * WIDTH]))
            });
        match separable {
            true => Rays::Separable {
                x: x[..WIDTH].to_vec(),
                y: (0..HEIGHT).map(|v| y[v * WIDTH]).collect(),
            },
            false => Rays::PerPixel { x, y },
        }
    }
}

/// Where points land on the RGB grid: the tables, and the kernels that apply them.
#[derive(Clone, Copy)]
struct Landing<'a> {
    column: &'a [i32],
    row: &'a [i32],
    shift: &'a [i32],
    kernel: Kernel,
}

impl Landing<'_> {
    /// The landing pixels of the depth pixels `range` (of depths `metric[range]`) into
    /// `target`: eight at a time where the CPU has AVX2 (the same integers as the portable
    /// loop).
    fn find(&self, range: std::ops::Range<usize>, metric: &[f32], target: &mut [i32]) {
        let (metric, column, row) = (
            &metric[range.clone()],
            &self.column[range.clone()],
            &self.row[range],
        );
        #[cfg(target_arch = "x86_64")]
        let done = if self.kernel.has_avx2() {
            // SAFETY: AVX2 is present (the kernel was only selected on such a CPU); the
            // function reads and writes within the shortest slice and the shift table holds
            // MAX_MM values (it was built so).
            unsafe { targets_avx2(metric, column, row, self.shift, target) }
        } else {
            0
        };
        #[cfg(not(target_arch = "x86_64"))]
        let done = 0;
        let n = metric.len().min(target.len());
        targets_portable(
            &metric[done..n],
            &column[done..n],
            &row[done..n],
            self.shift,
            &mut target[done..n],
        );
    }
}

/// The colour pass's inputs: depth, where points land (for the whole frame when the
/// z-buffer needed it), the rays, the RGB image (empty: none) and the parallax's direction.
struct ColourPass<'a> {
    metric: &'a [f32],
    landing: Landing<'a>,
    whole_frame: Option<&'a [i32]>,
    rays: &'a Rays,
    rgb: &'a [u8],
    near_moves_right: bool,
}

impl ColourPass<'_> {
    /// Calls `emit(pixel, point)` for each valid point of every `step`-th row and column
    /// (from 0) in pixel order (and for each pixel without depth too, with an invalid point,
    /// if `with_invalid`), coloured where the RGB camera sees it. Occlusion is judged on
    /// whole rows whatever the step.
    #[inline(always)]
    fn run(&self, step: usize, with_invalid: bool, mut emit: impl FnMut(usize, PointXyzRgba)) {
        let rgb = self.rgb;
        let mut seen = [false; WIDTH];
        let mut row_targets = [-1i32; WIDTH];
        let mut row_ys = [0f32; WIDTH];
        for v in (0..HEIGHT).step_by(step) {
            let line = v * WIDTH..(v + 1) * WIDTH;
            let targets = match self.whole_frame {
                Some(all) => &all[line.clone()],
                None => {
                    self.landing
                        .find(line.clone(), self.metric, &mut row_targets);
                    &row_targets[..]
                }
            };
            if rgb.is_empty() {
                seen.fill(false);
            } else {
                visible_in_row(targets, self.near_moves_right, &mut seen);
            }
            let (xs, ys) = match self.rays {
                Rays::Separable { x, y } => {
                    row_ys.fill(y[v]);
                    (&x[..WIDTH], &row_ys[..])
                }
                Rays::PerPixel { x, y } => (&x[line.clone()], &y[line.clone()]),
            };
            let zs = &self.metric[line];
            for u in (0..WIDTH).step_by(step) {
                let z = zs[u];
                if z.is_nan() || z <= 0.0 {
                    if with_invalid {
                        emit(v * WIDTH + u, PointXyzRgba::INVALID);
                    }
                    continue;
                }
                let colour = match seen[u] {
                    true => rgb
                        .get(rgb_index(targets[u]) * 3..)
                        .and_then(|c| c.get(..3)),
                    false => None,
                };
                let rgba = colour.map_or([0; 4], |c| [c[0], c[1], c[2], 255]);
                emit(
                    v * WIDTH + u,
                    PointXyzRgba {
                        x: xs[u] * z,
                        y: ys[u] * z,
                        z,
                        rgba,
                    },
                );
            }
        }
    }
}

/// What [`TableRegistration::register`] writes; `None` skips that output.
pub struct TableOutputs<'a> {
    pub registered: Option<&'a mut [f32]>,
    pub organized: Option<&'a mut PointCloud>,
    pub points: Option<&'a mut WireCloud>,
    /// Every n-th row and column of the valid points, and n.
    pub decimated: Option<(&'a mut WireCloud, usize)>,
}

/// Which of a row's points the RGB camera sees: scanning the row in the direction the
/// parallax pushes nearer surfaces (`near_moves_right`: towards higher RGB columns), a point
/// whose RGB column is behind the furthest one reached so far is hidden by what reached it.
/// Points that land nowhere (`target` −1) are not seen and hide nothing.
fn visible_in_row(target: &[i32], near_moves_right: bool, seen: &mut [bool]) {
    let n = target.len().min(seen.len());
    let (target, seen) = (&target[..n], &mut seen[..n]);
    let column = |t: i32| t & TARGET_COLUMN_MASK;
    if near_moves_right {
        let mut reach = i32::MIN;
        for (s, &t) in seen.iter_mut().zip(target) {
            *s = t >= 0 && column(t) >= reach;
            if t >= 0 {
                reach = reach.max(column(t));
            }
        }
    } else {
        let mut reach = i32::MAX;
        for (s, &t) in seen.iter_mut().zip(target).rev() {
            *s = t >= 0 && column(t) <= reach;
            if t >= 0 {
                reach = reach.min(column(t));
            }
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
            (y << TARGET_ROW_SHIFT) | x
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
            let t = _mm256_or_si256(_mm256_slli_epi32::<TARGET_ROW_SHIFT>(y), x);
            let t = _mm256_blendv_epi8(minus_one, t, _mm256_and_si256(inside, valid));
            _mm256_storeu_si256(target.as_mut_ptr().add(c).cast(), t);
        }
    }
    whole
}
