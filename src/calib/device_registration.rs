//! Depth → RGB registration from the tables a Kinect stores in firmware (protocol sheet
//! §5.3–5.6): the registration block's incremental polynomial gives a per-pixel
//! rectification, and the zero plane gives a depth-dependent horizontal shift. This is the
//! arithmetic libfreenect's `FREENECT_DEPTH_REGISTERED` uses, reimplemented so kinectd's
//! output can be held against libfreenect pixel for pixel; the pinhole registration in
//! `process::registration` is the calibrated alternative.

use crate::calib::device::{DeviceCalibration, RegistrationInfo};

const WIDTH: usize = 640;
const HEIGHT: usize = 480;
/// Millimetre values are below this; the tables are indexed by millimetre.
pub const MAX_MM: usize = 10_000;
/// Fixed-point scale of horizontal positions.
const X_SCALE: f64 = 256.0;
/// Offset the firmware's tables count pixels from (libfreenect's DEPTH_X/Y_OFFSET).
const TABLE_OFFSET: f64 = 1.0;
/// IR ↔ RGB distance libfreenect uses instead of the stored one (the OpenNI value), in cm.
pub const LIBFREENECT_RGB_DISTANCE_CM: f32 = 2.4;

/// The device's registration, compiled into tables.
#[derive(Clone, Debug)]
pub struct DeviceRegistration {
    /// Per depth pixel: rectified x × 256 (or outside the image), rectified y.
    table: Vec<(i32, i32)>,
    /// Per millimetre: horizontal shift × 256.
    shift: Vec<i32>,
    /// Per raw value: millimetres (0 = no data), truncated as libfreenect does.
    mm: Vec<u16>,
    start_lines: u16,
}

/// A `bits`-wide two's-complement field as stored, widened (the firmware packs these).
fn sign_extend(value: i32, bits: u32) -> i64 {
    let shift = 32 - bits;
    i64::from(value.wrapping_shl(shift) >> shift)
}

impl DeviceRegistration {
    /// Tables for a device; `rgb_distance_cm` replaces the stored IR↔RGB distance when given
    /// (libfreenect always uses [`LIBFREENECT_RGB_DISTANCE_CM`]).
    pub fn new(device: &DeviceCalibration, rgb_distance_cm: Option<f32>) -> DeviceRegistration {
        let zp = device.zero_plane;
        let rgb_distance = f64::from(rgb_distance_cm.unwrap_or(zp.rgb_distance_cm));
        let (e, r, p) = (
            f64::from(zp.emitter_distance_cm),
            f64::from(zp.reference_distance_mm),
            f64::from(zp.reference_pixel_size_mm),
        );
        let s = f64::from(device.const_shift);
        let mm = (0..2048u32)
            .map(|raw| {
                if raw == 2047 {
                    return 0;
                }
                let m = (f64::from(raw) - 4.0 * s) / 4.0 - 0.375;
                let metric = m * p;
                let value = 10.0 * (metric * r / (e - metric) + r);
                // Beyond the singularity the formula is negative or huge: no data.
                if value.is_finite() && value >= 1.0 && value < MAX_MM as f64 {
                    value as u16
                } else {
                    0
                }
            })
            .collect();
        // Zero-plane pixels are for the 1280-wide sensor, the depth image is 640 wide. The
        // product is formed in single precision, as the stored float is used by libfreenect.
        let pixel = 1.0 / f64::from(zp.reference_pixel_size_mm * 2.0 * 10.0);
        let rgb_pixels = rgb_distance * pixel * 10.0;
        let reference_pixels = r * pixel * 10.0;
        let shift = (0..MAX_MM)
            .map(|z| {
                if z == 0 {
                    return 0;
                }
                let depth_pixels = z as f64 * pixel;
                ((rgb_pixels * (depth_pixels - reference_pixels) / depth_pixels + 0.375) * X_SCALE)
                    as i32
            })
            .collect();
        DeviceRegistration {
            table: rectification(&device.registration),
            shift,
            mm,
            start_lines: device.pad.start_lines,
        }
    }

    /// Raw value → millimetres (0 = no data).
    pub fn mm_table(&self) -> &[u16] {
        &self.mm
    }

    /// Per depth pixel (row-major, 640×480): rectified x × 256 (2·640·256 when outside the
    /// image) and rectified row.
    pub fn rectified(&self) -> &[(i32, i32)] {
        &self.table
    }

    /// Per millimetre below [`MAX_MM`]: the depth-dependent horizontal shift × 256.
    pub fn shift_table(&self) -> &[i32] {
        &self.shift
    }

    /// Rows the registered image is offset by (the pad's start lines).
    pub fn start_lines(&self) -> u16 {
        self.start_lines
    }

    /// Where depth pixel `i` at `mm` millimetres lands on the 640×480 RGB grid, before
    /// truncation to a pixel: (column, row) in libfreenect's convention, in which pixel n
    /// covers [n, n + 1). `None` outside the image or without a depth.
    pub fn rgb_position(&self, i: usize, mm: usize) -> Option<(f64, f64)> {
        let (tx, ty) = *self.table.get(i)?;
        let shift = *self.shift.get(mm).filter(|_| mm > 0)?;
        let x = f64::from(tx.saturating_add(shift)) / X_SCALE;
        let y = f64::from(ty) - f64::from(self.start_lines);
        ((0.0..WIDTH as f64).contains(&x) && (0.0..HEIGHT as f64).contains(&y)).then_some((x, y))
    }

    /// The pinhole cameras these tables amount to, fitted by least squares (see
    /// [`PinholeFit`]). `depth_focal_px` and the depth principal point (320, 240) are the
    /// depth camera's, as libfreenect's `freenect_camera_to_world` derives them from the
    /// zero plane.
    pub fn fit_pinhole(&self, depth_focal_px: f64) -> PinholeFit {
        use nalgebra::{Matrix3, Vector3};
        // u_rgb = A·(u − 320) + B + C/z and v_rgb = D·(v − 240) + E, in kinectd's pixel
        // convention (pixel n centred on n, so half a pixel less than libfreenect's).
        let (mut nu, mut bu) = (Matrix3::<f64>::zeros(), Vector3::<f64>::zeros());
        let (mut nv, mut bv) = (
            nalgebra::Matrix2::<f64>::zeros(),
            nalgebra::Vector2::zeros(),
        );
        let mut samples = Vec::new();
        for z_mm in [600usize, 800, 1000, 1400, 2000, 3000, 4500] {
            for v in (4..HEIGHT).step_by(8) {
                for u in (4..WIDTH).step_by(8) {
                    let Some((x, y)) = self.rgb_position(v * WIDTH + u, z_mm) else {
                        continue;
                    };
                    let (du, dv, inv_z) =
                        (u as f64 - 320.0, v as f64 - 240.0, 1000.0 / z_mm as f64);
                    let (ur, vr) = (x - 0.5, y);
                    let a = Vector3::new(du, 1.0, inv_z);
                    nu += a * a.transpose();
                    bu += a * ur;
                    let b = nalgebra::Vector2::new(dv, 1.0);
                    nv += b * b.transpose();
                    bv += b * vr;
                    samples.push((du, dv, inv_z, ur, vr));
                }
            }
        }
        let pu = nu.lu().solve(&bu).unwrap_or_else(Vector3::zeros);
        let pv = nv.lu().solve(&bv).unwrap_or_else(nalgebra::Vector2::zeros);
        let mut worst: f64 = 0.0;
        let mut sum = 0.0;
        for &(du, dv, inv_z, ur, vr) in &samples {
            let eu = pu[0] * du + pu[1] + pu[2] * inv_z - ur;
            let ev = pv[0] * dv + pv[1] - vr;
            let e2 = eu * eu + ev * ev;
            sum += e2;
            worst = worst.max(e2.sqrt());
        }
        let fx = pu[0] * depth_focal_px;
        PinholeFit {
            fx,
            fy: pv[0] * depth_focal_px,
            cx: pu[1],
            cy: pv[1],
            baseline_m: pu[2] / fx,
            rms_px: (sum / samples.len().max(1) as f64).sqrt(),
            worst_px: worst,
        }
    }
}

/// The RGB camera and the depth→RGB translation that best reproduce a device's table
/// registration with a pinhole model (no distortion, no rotation), and how far the tables
/// are from it: the tables also undo the lenses' distortion, which a pinhole cannot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeFit {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// x of the depth→RGB translation, metres.
    pub baseline_m: f64,
    /// Root-mean-square and largest distance, in RGB pixels, between the table's position
    /// and the pinhole's over a grid of pixels at 0.6–4.5 m.
    pub rms_px: f64,
    pub worst_px: f64,
}

impl DeviceRegistration {
    /// Registers raw depth onto the RGB grid in millimetres (0 = no data), nearest surface
    /// winning. Rows are offset by the pad's start lines (libfreenect multiplies them by the
    /// image height instead, which only agrees when they are 0, as on every known device).
    pub fn register(&self, raw: &[u16], out_mm: &mut [u16]) {
        out_mm.fill(0);
        let offset = usize::from(self.start_lines) * WIDTH;
        for (i, &r) in raw.iter().enumerate().take(WIDTH * HEIGHT) {
            let mm = self.mm[usize::from(r.min(2047))];
            if mm == 0 {
                continue;
            }
            let (tx, ty) = self.table[i];
            let nx = tx.saturating_add(self.shift[usize::from(mm)]) / X_SCALE as i32;
            if !(0..WIDTH as i32).contains(&nx) || !(0..HEIGHT as i32).contains(&ty) {
                continue;
            }
            let Some(target) = (ty as usize * WIDTH + nx as usize).checked_sub(offset) else {
                continue;
            };
            let slot = &mut out_mm[target];
            if *slot == 0 || *slot > mm {
                *slot = mm;
            }
        }
    }
}

/// The per-pixel rectification: the registration block's cubic polynomial, evaluated
/// incrementally in fixed point, row by row and then along each row.
fn rectification(reg: &RegistrationInfo) -> Vec<(i32, i32)> {
    let f = |name: &str| reg.get(name).unwrap_or(0);
    let (ax, bx, cx, dx) = (
        i64::from(f("ax")),
        i64::from(f("bx")),
        i64::from(f("cx")),
        i64::from(f("dx")),
    );
    let (ay, by, cy, dy) = (
        i64::from(f("ay")),
        i64::from(f("by")),
        i64::from(f("cy")),
        i64::from(f("dy")),
    );
    // Start terms are 19-bit fields scaled by 2^9, second-order terms 21-bit scaled by 2^8,
    // third-order terms 27-bit scaled by 2^8 (the scaling wraps at 32 bits, as the firmware's
    // consumers compute it).
    let start = |name| sign_extend(f(name), 19) << 9;
    let second = |name| sign_extend(f(name), 21) << 8;
    let third = |name: &str| i64::from((sign_extend(f(name), 27) as i32).wrapping_shl(8));
    let (mut x0, mut y0) = (start("dx_start"), start("dy_start"));
    let (mut xdx0, mut xdy0) = (second("dxdx_start"), second("dxdy_start"));
    let (mut ydx0, mut ydy0) = (second("dydx_start"), second("dydy_start"));
    let (mut xxdx0, mut yxdx0) = (third("dxdxdx_start"), third("dydxdx_start"));
    let (mut yxdy0, mut xxdy0) = (third("dydxdy_start"), third("dxdxdy_start"));
    let (mut yydx0, mut yydy0) = (third("dydydx_start"), third("dydydy_start"));
    let mut table = Vec::with_capacity(WIDTH * HEIGHT);
    for y in 0..HEIGHT {
        xxdx0 += cx;
        xdx0 += yxdx0 >> 8;
        yxdx0 += dx;
        x0 += ydx0 >> 6;
        ydx0 += yydx0 >> 8;
        yydx0 += bx;

        xxdy0 += cy;
        xdy0 += yxdy0 >> 8;
        yxdy0 += dy;
        y0 += ydy0 >> 6;
        ydy0 += yydy0 >> 8;
        yydy0 += by;

        let (mut colx, mut colxdx, mut colxxdx) = (x0, xdx0, xxdx0);
        let (mut coly, mut colxdy, mut colxxdy) = (y0, xdy0, xxdy0);
        for x in 0..WIDTH {
            let new_x = x as f64 + colx as f64 / f64::from(1 << 17) + TABLE_OFFSET;
            let new_y = y as f64 + coly as f64 / f64::from(1 << 17) + TABLE_OFFSET;
            let inside =
                new_x >= 0.0 && new_y >= 0.0 && new_x < WIDTH as f64 && new_y < HEIGHT as f64;
            // Outside the image: a position no shift brings back in.
            let new_x = if inside { new_x } else { 2.0 * WIDTH as f64 };
            table.push(((new_x * X_SCALE) as i32, new_y as i32));
            colx += colxdx >> 6;
            colxdx += colxxdx >> 8;
            colxxdx += ax;
            coly += colxdy >> 6;
            colxdy += colxxdy >> 8;
            colxxdy += ay;
        }
    }
    table
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stored_fields_sign_extend_from_their_width() {
        // dxdx_start = 2096139 in 21 bits is −1013; dxdxdx_start = 134215349 in 27 bits is −2379.
        assert_eq!(sign_extend(2_096_139, 21), -1_013);
        assert_eq!(sign_extend(134_215_349, 27), -2_379);
        assert_eq!(sign_extend(3269, 19), 3269);
    }
}

#[cfg(test)]
mod fit_tests {
    use crate::calib::KinectCalibration;
    use crate::usb::emulator::Personality;

    #[test]
    fn a_devices_tables_amount_to_a_plausible_rgb_camera_beside_the_ir_camera() {
        for p in [Personality::xbox_1414_2010(), Personality::openiss_2017()] {
            let c =
                KinectCalibration::from_device(&p.device_calibration().unwrap(), "test").unwrap();
            // 120 mm / (2 · 0.1042 mm): libfreenect's camera_to_world focal length.
            assert!(
                (c.depth_camera.fx - 575.816).abs() < 0.01,
                "{}",
                c.depth_camera.fx
            );
            let rgb = c.rgb_camera;
            assert!((500.0..560.0).contains(&rgb.fx) && (500.0..560.0).contains(&rgb.fy));
            assert!((300.0..340.0).contains(&rgb.cx) && (240.0..290.0).contains(&rgb.cy));
            let t = c.translation();
            assert!((-0.03..-0.02).contains(&t.x), "baseline {}", t.x);
            assert!(c.validate().is_ok());
        }
    }
}
