//! Calibration: camera models, depth models, the IR→RGB extrinsics, and the files they are
//! read from. [`KinectCalibration`] is everything the pipeline needs to turn raw frames into
//! metric, registered, coloured points.

pub mod camera;
// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
pub mod depth_model;
pub mod device;
pub mod device_registration;
pub mod files;
pub mod yaml;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::calib::device::DeviceCalibration;
use camera::{Distortion, PinholeCamera};
use depth_model::{DepthModel, DepthRange};

/// A Kinect's complete calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct KinectCalibration {
    /// The IR (depth) camera, on the depth image's pixel grid.
    pub depth_camera: PinholeCamera,
    pub rgb_camera: PinholeCamera,
    /// Maps points from the depth camera frame to the RGB camera frame: `P_rgb = R·P_ir + T`.
    pub depth_to_rgb: Isometry3<f64>,
    pub depth_model: DepthModel,
    /// Whether `depth_model` came with the calibration (a file that has one, a device's own)
    /// rather than standing in for one a calibration did not give (cameras-only files): a
    /// Kinect's stored model then replaces the stand-in.
    pub depth_model_given: bool,
    pub depth_range: DepthRange,
    /// Where depth pixel (u, v) lies in the IR image: (u + dx, v + dy). The depth map is offset
    /// from the IR image by a few pixels (the correlation window, ROS kinect_calibration); use
    /// this when the intrinsics were calibrated on IR images.
    pub ir_offset_px: [f64; 2],
    /// Projector position in the depth camera frame (metres); used to simulate shadows.
    pub projector_offset_m: [f64; 3],
    /// Where these values came from, for metadata and `calib show`.
    pub origin: String,
    /// The device's stored calibration when this is the device's own (see
    /// [`KinectCalibration::from_device`]): registration then uses its tables, exactly as
    /// libfreenect's `FREENECT_DEPTH_REGISTERED` does, and the cameras above are the pinhole
    /// models fitted to them.
    pub device: Option<DeviceCalibration>,
}

impl KinectCalibration {
    /// A generic Kinect v1: depth intrinsics from libfreenect's `glpclview.c` (Burrus' values),
    /// RGB intrinsics and distortion from RGBDemo's sample calibration, Burrus' depth fit, the
    /// RGB camera 2.5 cm along +x of the IR camera and the projector 7.5 cm along +x (the
    /// layout the real OpenISS recording's projector shadows show), no rotation.
    pub fn kinect_v1_default() -> KinectCalibration {
        KinectCalibration {
            depth_camera: PinholeCamera {
                width: 640,
                height: 480,
                fx: 594.21,
                fy: 591.04,
                cx: 339.5,
                cy: 242.7,
                distortion: Distortion::NONE,
            },
            rgb_camera: PinholeCamera {
                width: 640,
                height: 480,
                fx: 530.09,
                fy: 526.36,
                cx: 328.22,
                cy: 268.73,
                distortion: Distortion::from_opencv(&[0.2617, -0.8210, -0.0011, 0.00085, 0.8901]),
            },
            depth_to_rgb: Isometry3::from_parts(
                Translation3::new(-0.025, 0.0, 0.0),
                UnitQuaternion::identity(),
            ),
            depth_model: DepthModel::BURRUS,
            depth_model_given: false,
            depth_range: DepthRange::KINECT_V1,
            ir_offset_px: [0.0, 0.0],
            projector_offset_m: [0.075, 0.0, 0.0],
            origin: "kinectd default Kinect v1 calibration".to_string(),
            device: None,
        }
    }

    /// A device's own calibration, from the factory data it stores: the zero-plane depth
    /// model; the depth camera as libfreenect's `freenect_camera_to_world` derives it (focal
    /// length reference distance / (2 · reference pixel size), principal point (320, 240));
    /// registration by the device's tables, with the IR↔RGB distance libfreenect and OpenNI
    /// use ([`LIBFREENECT_RGB_DISTANCE_CM`]); and, for camera_info, rendering and 1280×1024
    /// colour, the RGB pinhole camera and baseline fitted to those tables.
    ///
    /// [`LIBFREENECT_RGB_DISTANCE_CM`]: device_registration::LIBFREENECT_RGB_DISTANCE_CM
    ///
    /// Refused when the stored values make no usable camera (a damaged or hostile record).
    pub fn from_device(
        device: &DeviceCalibration,
        origin: &str,
    ) -> Result<KinectCalibration, CalibrationProblem> {
        let zp = device.zero_plane;
        // Zero-plane pixels are the 1280-wide sensor's; the depth image is binned 2×2.
        let focal =
            f64::from(zp.reference_distance_mm) / (2.0 * f64::from(zp.reference_pixel_size_mm));
        let tables = device_registration::DeviceRegistration::new(
            device,
            Some(device_registration::LIBFREENECT_RGB_DISTANCE_CM),
        );
        let fit = tables.fit_pinhole(focal);
        let default = KinectCalibration::kinect_v1_default();
        let calibration = KinectCalibration {
            depth_camera: PinholeCamera {
                width: 640,
                height: 480,
                fx: focal,
                fy: focal,
                cx: 320.0,
                cy: 240.0,
                distortion: Distortion::NONE,
            },
            rgb_camera: PinholeCamera {
                width: 640,
                height: 480,
                fx: fit.fx,
                fy: fit.fy,
                cx: fit.cx,
                cy: fit.cy,
                distortion: Distortion::NONE,
            },
            depth_to_rgb: Isometry3::from_parts(
                Translation3::new(fit.baseline_m, 0.0, 0.0),
                UnitQuaternion::identity(),
            ),
            depth_model: device.depth_model(),
            depth_model_given: true,
            depth_range: default.depth_range,
            ir_offset_px: [0.0, 0.0],
            projector_offset_m: [f64::from(zp.emitter_distance_cm) / 100.0, 0.0, 0.0],
            origin: format!(
                "{origin}: the device's factory calibration (zero-plane depth model, registration tables; RGB pinhole fitted to the tables, {:.2} px rms)",
                fit.rms_px
            ),
            device: Some(device.clone()),
        };
        calibration.validate()?;
        Ok(calibration)
    }

    /// The same calibration for colour at `resolution`. The 640×480 colour image is the
    /// 1280×1024 sensor's top 1280×960 binned 2×2 (libfreenect's registration notes; Herrera's
    /// 1280×1024 calibration, cy 513.7, agrees with 640×480 ones, cy ≈ 256, only with the crop
    /// at the top), so the RGB camera scales by 2 about pixel centres: f' = 2f, c' = 2c + 0.5.
    /// A device's tables describe 640×480 colour: at 1280×1024 the fitted pinhole registers.
    /// Any other change of size is returned unchanged (the chain then names the mismatch).
    pub fn for_rgb_resolution(mut self, resolution: crate::frame::Resolution) -> KinectCalibration {
        let rgb = &mut self.rgb_camera;
        let (from, to) = (
            (rgb.width, rgb.height),
            (resolution.width, resolution.height),
        );
        let scale = match (from, to) {
            ((640, 480), (1280, 1024)) => 2.0,
            ((1280, 1024), (640, 480)) => 0.5,
            _ => return self,
        };
        rgb.fx *= scale;
        rgb.fy *= scale;
        rgb.cx = (rgb.cx + 0.5) * scale - 0.5;
        rgb.cy = (rgb.cy + 0.5) * scale - 0.5;
        (rgb.width, rgb.height) = to;
        self.device = None;
        self.origin = format!("{} (RGB camera scaled to {}x{})", self.origin, to.0, to.1);
        self
    }

    /// The calibration of the 640×480 depth image, from one whose depth camera was
    /// calibrated on IR images (640×488, or 1280×1024 binned 2×2 over its top 1280×960 as the
    /// sensor does). The depth image is the IR image shifted by half the sensor's correlation
    /// window: depth pixel (u, v) is IR pixel (u + 5, v + 4), ROS openni/freenect_camera's
    /// default `depth_ir_offset_x/_y`, applied through `ir_offset_px` unless the calibration
    /// sets its own. Returns what was done, to be said; `None` when the depth camera already
    /// is 640×480.
    pub fn for_depth_image(&mut self) -> Option<String> {
        let cam = &mut self.depth_camera;
        let from = (cam.width, cam.height);
        match from {
            (640, 488) => {}
            (1280, 1024) => {
                cam.fx *= 0.5;
                cam.fy *= 0.5;
                cam.cx = (cam.cx + 0.5) * 0.5 - 0.5;
                cam.cy = (cam.cy + 0.5) * 0.5 - 0.5;
            }
            _ => return None,
        }
        (cam.width, cam.height) = (640, 480);
        let offset_set = self.ir_offset_px != [0.0, 0.0];
        if !offset_set {
            self.ir_offset_px = DEPTH_IN_IR_OFFSET_PX;
        }
        Some(format!(
            "the depth camera is a {}x{} IR calibration: used for the 640x480 depth image{}, depth pixel (u, v) at IR pixel (u + {}, v + {})",
            from.0,
            from.1,
            if from == (1280, 1024) { " (scaled by 1/2)" } else { "" },
            self.ir_offset_px[0],
            self.ir_offset_px[1],
        ))
    }

    /// Whether registration uses the device's tables.
    pub fn registers_with_device_tables(&self) -> bool {
        self.device.is_some()
    }

    /// The rotation of `depth_to_rgb` as a row-major matrix.
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.depth_to_rgb.rotation.to_rotation_matrix().into_inner()
    }

    pub fn translation(&self) -> Vector3<f64> {
        self.depth_to_rgb.translation.vector
    }

    /// Checks that the calibration can drive the pipeline: every number finite, focal lengths
    /// positive, image sizes among the sensor's modes (so no buffer is ever sized by a
    /// hostile file), a usable depth model and range. Returns the first problem, naming the
    /// key as the TOML file spells it.
    pub fn validate(&self) -> Result<(), CalibrationProblem> {
        let problem = |key: &str, text: String| CalibrationProblem {
            key: key.to_string(),
            problem: text,
        };
        for (name, cam, sizes) in [
            ("depth_camera", &self.depth_camera, DEPTH_CAMERA_SIZES),
            ("rgb_camera", &self.rgb_camera, RGB_CAMERA_SIZES),
        ] {
            if !sizes.contains(&(cam.width, cam.height)) {
                let list: Vec<String> = sizes.iter().map(|(w, h)| format!("{w}x{h}")).collect();
                return Err(problem(
                    &format!("{name}.width/height"),
                    format!(
                        "{}x{} is not a Kinect v1 image size (the sensor's modes: {})",
                        cam.width,
                        cam.height,
                        list.join(", ")
                    ),
                ));
            }
            let d = &cam.distortion;
            for (key, value, positive) in [
                ("fx", cam.fx, true),
                ("fy", cam.fy, true),
                ("cx", cam.cx, false),
                ("cy", cam.cy, false),
                ("distortion.k1", d.k1, false),
                ("distortion.k2", d.k2, false),
                ("distortion.p1", d.p1, false),
                ("distortion.p2", d.p2, false),
                ("distortion.k3", d.k3, false),
            ] {
                if !value.is_finite() || (positive && value <= 0.0) {
                    return Err(problem(
                        &format!("{name}.{key}"),
                        format!("{value} is not a usable value"),
                    ));
                }
            }
        }
        let t = self.translation();
        let q = self.depth_to_rgb.rotation.quaternion();
        if t.iter().chain(q.coords.iter()).any(|v| !v.is_finite()) {
            return Err(problem(
                "depth_to_rgb",
                format!("rotation or translation is not finite (translation {t:?})"),
            ));
        }
        if t.norm() > 1.0 {
            return Err(problem(
                "depth_to_rgb.translation",
                format!(
                    "the cameras are {:.3} m apart; a Kinect's are a few centimetres",
                    t.norm()
                ),
            ));
        }
        for (key, values) in [
            ("ir_offset_px", &self.ir_offset_px[..]),
            ("projector_offset_m", &self.projector_offset_m[..]),
        ] {
            if values.iter().any(|v| !v.is_finite()) {
                return Err(problem(key, format!("{values:?} is not finite")));
            }
        }
        self.depth_model
            .validate()
            .map_err(|e| problem("depth_model", e.to_string()))?;
        self.depth_range
            .validate()
            .map_err(|e| problem("depth_range", e.to_string()))
    }
}

/// Where depth pixel (u, v) lies in the IR image by default: half the correlation window
/// (ROS openni_camera / freenect_camera `depth_ir_offset_x` 5, `depth_ir_offset_y` 4).
pub const DEPTH_IN_IR_OFFSET_PX: [f64; 2] = [5.0, 4.0];

/// Image sizes of the IR/depth camera's modes: depth, IR, and IR at high resolution.
pub const DEPTH_CAMERA_SIZES: &[(u32, u32)] = &[(640, 480), (640, 488), (1280, 1024)];
/// Image sizes of the RGB camera's modes.
pub const RGB_CAMERA_SIZES: &[(u32, u32)] = &[(640, 480), (1280, 1024)];

/// Why a calibration cannot be used.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("key `{key}`: {problem}")]
pub struct CalibrationProblem {
    pub key: String,
    pub problem: String,
}

/// Builds an isometry from a rotation matrix and translation, refusing matrices that are not
/// rotations (‖RᵀR − I‖ > 1e-4 or det ≠ +1). Returns the orthonormality error on failure.
pub fn isometry_from_rt(r: Matrix3<f64>, t: Vector3<f64>) -> Result<Isometry3<f64>, f64> {
    let error = (r.transpose() * r - Matrix3::identity()).norm();
    if !error.is_finite() || error > 1e-4 || r.determinant() < 0.0 {
        return Err(error);
    }
    let rotation = Rotation3::from_matrix_eps(&r, 1e-15, 0, Rotation3::identity());
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}
