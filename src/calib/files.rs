//! Calibration files: kinectd's own TOML format (documented in `config/calibration.toml`), and
//! readers for OpenCV FileStorage YAML (the stereo `M1 D1 M2 D2 R T` layout and RGBDemo's
//! `rgb_intrinsics …` layout) and ROS `camera_info` YAML (one camera per file).
//!
//! Every error names the file, the key and the problem.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use thiserror::Error;

use super::camera::{Distortion, PinholeCamera};
use super::depth_model::{DepthModel, DepthRange};
use super::yaml::{self, Node, YamlError};
use super::{isometry_from_rt, KinectCalibration};

/// Calibration files are a few kilobytes; anything past this is not one.
const CALIBRATION_FILE_LIMIT: u64 = 1 << 20;

/// The value of `format` in our TOML files.
pub const TOML_FORMAT: &str = "kinectd-calibration/1";

#[derive(Debug, Error)]
pub enum CalibError {
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Toml { path: PathBuf, message: String },
    #[error("{}: {source}", path.display())]
    Yaml { path: PathBuf, source: YamlError },
    #[error("{}: key `{key}` is missing", path.display())]
    Missing { path: PathBuf, key: String },
    #[error("{}: key `{key}`: {problem}", path.display())]
    Invalid {
        path: PathBuf,
        key: String,
        problem: String,
    },
    #[error("{}: cannot tell whether this camera_info is the RGB or the depth camera (camera_name `{name}`); name it rgb_… or depth_…/ir_…", path.display())]
    CameraRole { path: PathBuf, name: String },
    #[error(transparent)]
    Output(#[from] crate::output::OutputError),
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// A calibration read from files, with remarks on what was assumed.
#[derive(Clone, Debug)]
pub struct LoadedCalibration {
    pub calibration: KinectCalibration,
    pub notes: Vec<String>,
}

/// Which file format a calibration file is in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileFormat {
    KinectdToml,
    OpenCvYaml,
    RosCameraInfo,
}

/// Tells the format from the content.
pub fn detect_format(text: &str) -> FileFormat {
    let head = text.trim_start();
    if head.starts_with("%YAML") || text.contains("!!opencv-matrix") {
        FileFormat::OpenCvYaml
    } else if text.contains("camera_matrix") && text.contains("image_width") {
        FileFormat::RosCameraInfo
    } else {
        FileFormat::KinectdToml
    }
}

/// Applies one calibration file's text (any of the formats) to `loaded` and checks the
/// result; returns whether the text carried a depth model. `path` names it in errors.
pub fn apply_text(
    path: &Path,
    text: &str,
    loaded: &mut LoadedCalibration,
) -> Result<bool, CalibError> {
    let has_depth_model = match detect_format(text) {
        FileFormat::KinectdToml => {
            // parse_toml validates what it returns.
            loaded.calibration = parse_toml(path, text)?;
            return Ok(loaded.calibration.depth_model_given);
        }
        FileFormat::OpenCvYaml => apply_opencv(path, text, loaded)?,
        FileFormat::RosCameraInfo => {
            apply_ros(path, text, loaded)?;
            false
        }
    };
    loaded
        .calibration
        .validate()
        .map_err(|p| CalibError::Invalid {
            path: path.to_path_buf(),
            key: p.key,
            problem: p.problem,
        })?;
    Ok(has_depth_model)
}

/// Reads one or more files into one calibration. Starts from the Kinect v1 default; each
/// file replaces what it carries (a ROS camera_info file carries one camera).
pub fn load(paths: &[PathBuf]) -> Result<LoadedCalibration, CalibError> {
    let mut loaded = LoadedCalibration {
        calibration: KinectCalibration::kinect_v1_default(),
        notes: Vec::new(),
    };
    let mut origins = Vec::new();
    let mut has_depth_model = false;
    for path in paths {
        let text =
            crate::input_file::read_text(path, CALIBRATION_FILE_LIMIT).map_err(|source| {
                CalibError::Io {
                    path: path.clone(),
                    source,
                }
            })?;
        has_depth_model |= apply_text(path, &text, &mut loaded)?;
        if toml_uses_device_tables(&text) {
            loaded.notes.push(format!(
                "{}: its device's registration tables are not in the file; registering with its pinhole cameras",
                path.display()
            ));
        }
        origins.push(path.display().to_string());
    }
    loaded.calibration.depth_model_given = has_depth_model;
    if !has_depth_model {
        loaded.notes.push(
            "no depth model in the input: a Kinect's own is used, elsewhere Burrus' reciprocal fit"
                .to_string(),
        );
    }
    if let Some(note) = loaded.calibration.for_depth_image() {
        loaded.notes.push(note);
    }
    if !origins.is_empty() && loaded.calibration.origin.starts_with("kinectd default") {
        loaded.calibration.origin = origins.join(" + ");
    }
    Ok(loaded)
}

// ---------------------------------------------------------------- our TOML

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibrationToml {
    format: String,
    #[serde(default)]
    origin: Option<String>,
    depth_camera: PinholeCamera,
    rgb_camera: PinholeCamera,
    depth_to_rgb: ExtrinsicsToml,
    /// Absent when the calibration gave none (converted from cameras-only files): a Kinect's
    /// own model is then used, elsewhere Burrus' fit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    depth_model: Option<DepthModel>,
    #[serde(default)]
    depth_range: DepthRange,
    #[serde(default)]
    ir_offset_px: [f64; 2],
    #[serde(default = "default_projector")]
    projector_offset_m: [f64; 3],
    /// `device-tables` when the calibration registered with a device's stored tables (which
    /// the file cannot hold: a recording keeps them on its device channel), `pinhole`
    /// (the default) when with the cameras above.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    registration: Option<String>,
}

/// The `registration` value of a calibration that used a device's tables.
pub const REGISTRATION_DEVICE_TABLES: &str = "device-tables";
const REGISTRATION_PINHOLE: &str = "pinhole";

/// Whether a kinectd TOML calibration says it registered with the device's tables (a
/// recording's applied calibration then needs the device record beside it).
pub fn toml_uses_device_tables(text: &str) -> bool {
    toml::from_str::<CalibrationToml>(text)
        .is_ok_and(|f| f.registration.as_deref() == Some(REGISTRATION_DEVICE_TABLES))
}

fn default_projector() -> [f64; 3] {
    KinectCalibration::kinect_v1_default().projector_offset_m
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ExtrinsicsToml {
    /// Row-major rotation matrix.
    rotation: [[f64; 3]; 3],
    translation_m: [f64; 3],
}

/// Parses our TOML calibration format.
pub fn parse_toml(path: &Path, text: &str) -> Result<KinectCalibration, CalibError> {
    let file: CalibrationToml = toml::from_str(text).map_err(|e| CalibError::Toml {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let invalid = |key: &str, problem: String| CalibError::Invalid {
        path: path.to_path_buf(),
        key: key.to_string(),
        problem,
    };
    if file.format != TOML_FORMAT {
        return Err(invalid(
            "format",
            format!("`{}` is not `{TOML_FORMAT}`", file.format),
        ));
    }
    if let Some(r) = &file.registration {
        if r != REGISTRATION_DEVICE_TABLES && r != REGISTRATION_PINHOLE {
            return Err(invalid(
                "registration",
                format!(
                    "`{r}` is neither `{REGISTRATION_PINHOLE}` nor `{REGISTRATION_DEVICE_TABLES}`"
                ),
            ));
        }
    }
    check_camera(path, "depth_camera", &file.depth_camera)?;
    check_camera(path, "rgb_camera", &file.rgb_camera)?;
    let depth_model_given = file.depth_model.is_some();
    let depth_model = file.depth_model.unwrap_or(DepthModel::BURRUS);
    depth_model
        .validate()
        .map_err(|e| invalid("depth_model", e.to_string()))?;
    file.depth_range
        .validate()
        .map_err(|e| invalid("depth_range", e.to_string()))?;
    let r = Matrix3::from_fn(|i, j| file.depth_to_rgb.rotation[i][j]);
    let t = Vector3::from(file.depth_to_rgb.translation_m);
    let depth_to_rgb = isometry_from_rt(r, t).map_err(|error| {
        invalid(
            "depth_to_rgb.rotation",
            format!("not a rotation matrix (‖RᵀR − I‖ = {error:.3e})"),
        )
    })?;
    let calibration = KinectCalibration {
        depth_camera: file.depth_camera,
        rgb_camera: file.rgb_camera,
        depth_to_rgb,
        depth_model,
        depth_model_given,
        depth_range: file.depth_range,
        ir_offset_px: file.ir_offset_px,
        projector_offset_m: file.projector_offset_m,
        origin: file.origin.unwrap_or_else(|| path.display().to_string()),
        device: None,
    };
    calibration
        .validate()
        .map_err(|p| invalid(&p.key, p.problem))?;
    Ok(calibration)
}

/// Writes `c` as our TOML to `output`, which must not be one of the files it was read from
/// and replaces an existing file only with `force`.
pub fn write_toml(
    c: &KinectCalibration,
    output: &Path,
    inputs: &[PathBuf],
    force: bool,
) -> Result<(), CalibError> {
    use crate::output::{OutputKind, PendingOutput};
    let pending = PendingOutput::plan(output, OutputKind::File, inputs, force, None)?;
    std::fs::write(pending.path(), to_toml(c)).map_err(|source| CalibError::Write {
        path: output.to_path_buf(),
        source,
    })?;
    pending.commit()?;
    Ok(())
}

/// Writes a calibration in our TOML format, with a header naming its origin.
pub fn to_toml(c: &KinectCalibration) -> String {
    let r = c.rotation_matrix();
    let file = CalibrationToml {
        format: TOML_FORMAT.to_string(),
        origin: Some(c.origin.clone()),
        depth_camera: c.depth_camera,
        rgb_camera: c.rgb_camera,
        depth_to_rgb: ExtrinsicsToml {
            rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)])),
            translation_m: c.translation().into(),
        },
        depth_model: c.depth_model_given.then_some(c.depth_model),
        depth_range: c.depth_range,
        ir_offset_px: c.ir_offset_px,
        projector_offset_m: c.projector_offset_m,
        registration: c
            .device
            .as_ref()
            .map(|_| REGISTRATION_DEVICE_TABLES.to_string()),
    };
    let body = toml::to_string(&file).expect("calibration values serialize to TOML");
    format!("# kinectd calibration (format documented in config/calibration.toml)\n{body}")
}

fn check_camera(path: &Path, key: &str, cam: &PinholeCamera) -> Result<(), CalibError> {
    let problem = if cam.width == 0 || cam.height == 0 {
        Some(format!("image size {}x{} is empty", cam.width, cam.height))
    } else if !(cam.fx > 0.0 && cam.fy > 0.0 && cam.fx.is_finite() && cam.fy.is_finite()) {
        Some(format!(
            "focal lengths fx {} fy {} must be positive",
            cam.fx, cam.fy
        ))
    } else if !(cam.cx.is_finite() && cam.cy.is_finite()) {
        Some("principal point is not finite".to_string())
    } else if !cam.distortion.to_opencv().iter().all(|d| d.is_finite()) {
        Some("distortion coefficients are not finite".to_string())
    } else {
        None
    };
    match problem {
        Some(problem) => Err(CalibError::Invalid {
            path: path.to_path_buf(),
            key: key.to_string(),
            problem,
        }),
        None => Ok(()),
    }
}

// ---------------------------------------------------------------- YAML helpers

struct YamlDoc<'a> {
    path: &'a Path,
    root: Node,
}

impl<'a> YamlDoc<'a> {
    fn parse(path: &'a Path, text: &str) -> Result<YamlDoc<'a>, CalibError> {
        let root = yaml::parse(text).map_err(|source| CalibError::Yaml {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(YamlDoc { path, root })
    }

    fn invalid(&self, key: &str, problem: String) -> CalibError {
        CalibError::Invalid {
            path: self.path.to_path_buf(),
            key: key.to_string(),
            problem,
        }
    }

    fn missing(&self, key: &str) -> CalibError {
        CalibError::Missing {
            path: self.path.to_path_buf(),
            key: key.to_string(),
        }
    }

    fn has(&self, key: &str) -> bool {
        self.root.get(key).is_some()
    }

    fn number(&self, node: &Node, key: &str) -> Result<f64, CalibError> {
        let text = node
            .as_scalar()
            .ok_or_else(|| self.invalid(key, format!("line {}: expected a number", node.line)))?;
        text.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                self.invalid(key, format!("line {}: `{text}` is not a number", node.line))
            })
    }

    fn scalar_number(&self, key: &str) -> Result<f64, CalibError> {
        let node = self.root.get(key).ok_or_else(|| self.missing(key))?;
        self.number(node, key)
    }

    /// A matrix: an `!!opencv-matrix` / ROS `{rows, cols, data}` mapping or a plain sequence.
    /// Returns (rows, cols, row-major values).
    fn matrix(&self, key: &str) -> Result<(usize, usize, Vec<f64>), CalibError> {
        let node = self.root.get(key).ok_or_else(|| self.missing(key))?;
        let (rows, cols, data) = if let Some(data) = node.get("data") {
            let dim = |name: &str| -> Result<usize, CalibError> {
                let full = format!("{key}.{name}");
                let n = node.get(name).ok_or_else(|| self.missing(&full))?;
                let v = self.number(n, &full)?;
                if v < 0.0 || v.fract() != 0.0 || v > 16.0 {
                    return Err(self.invalid(&full, format!("{v} is not a small whole number")));
                }
                Ok(v as usize)
            };
            (Some(dim("rows")?), Some(dim("cols")?), data)
        } else {
            (None, None, node)
        };
        let full = format!("{key}.data");
        let items = data
            .as_seq()
            .ok_or_else(|| self.invalid(&full, format!("line {}: expected a list", data.line)))?;
        let values = items
            .iter()
            .map(|n| self.number(n, &full))
            .collect::<Result<Vec<_>, _>>()?;
        let rows = rows.unwrap_or(1);
        let cols = cols.unwrap_or(values.len());
        if rows * cols != values.len() {
            return Err(self.invalid(
                &full,
                format!("{} values for a {rows}x{cols} matrix", values.len()),
            ));
        }
        Ok((rows, cols, values))
    }

    fn camera_matrix(&self, key: &str) -> Result<[f64; 4], CalibError> {
        let (rows, cols, k) = self.matrix(key)?;
        if (rows, cols) != (3, 3) {
            return Err(self.invalid(key, format!("is {rows}x{cols}, a camera matrix is 3x3")));
        }
        let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
        if !(fx > 0.0 && fy > 0.0) {
            return Err(self.invalid(
                key,
                format!("focal lengths fx {fx} fy {fy} must be positive"),
            ));
        }
        if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
            return Err(self.invalid(key, "is not of the form [fx 0 cx; 0 fy cy; 0 0 1]".into()));
        }
        Ok([fx, fy, cx, cy])
    }

    fn distortion(&self, key: &str) -> Result<Distortion, CalibError> {
        let (_, _, d) = self.matrix(key)?;
        match d.len() {
            0 | 4 | 5 => Ok(Distortion::from_opencv(&d)),
            n if n > 5 && d[5..].iter().all(|v| *v == 0.0) => Ok(Distortion::from_opencv(&d)),
            n => Err(self.invalid(
                key,
                format!("{n} coefficients; only k1 k2 p1 p2 k3 (plumb_bob) are supported"),
            )),
        }
    }

    fn size(&self, key: &str) -> Result<Option<(u32, u32)>, CalibError> {
        if !self.has(key) {
            return Ok(None);
        }
        let (_, _, v) = self.matrix(key)?;
        match v.as_slice() {
            [w, h] if *w >= 1.0 && *h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 => {
                Ok(Some((*w as u32, *h as u32)))
            }
            _ => Err(self.invalid(key, "expected [width, height]".into())),
        }
    }

    fn extrinsics(
        &self,
        calib: &mut KinectCalibration,
        notes: &mut Vec<String>,
    ) -> Result<(), CalibError> {
        let (rows, cols, r) = self.matrix("R")?;
        if (rows, cols) != (3, 3) {
            return Err(self.invalid("R", format!("is {rows}x{cols}, a rotation is 3x3")));
        }
        let (_, _, t) = self.matrix("T")?;
        if t.len() != 3 {
            return Err(self.invalid("T", format!("has {} values, a translation has 3", t.len())));
        }
        let mut t = Vector3::new(t[0], t[1], t[2]);
        // OpenCV stereo calibration keeps the chessboard's unit; a Kinect baseline is a few
        // centimetres, so anything over 1 must be millimetres.
        if t.norm() > 1.0 {
            t /= 1000.0;
            notes.push(format!("{}: T read as millimetres", self.path.display()));
        }
        let r = Matrix3::from_row_slice(&r);
        calib.depth_to_rgb = isometry_from_rt(r, t).map_err(|error| {
            self.invalid(
                "R",
                format!("not a rotation matrix (‖RᵀR − I‖ = {error:.3e})"),
            )
        })?;
        Ok(())
    }
}

fn camera_from(k: [f64; 4], distortion: Distortion, size: (u32, u32)) -> PinholeCamera {
    PinholeCamera {
        width: size.0,
        height: size.1,
        fx: k[0],
        fy: k[1],
        cx: k[2],
        cy: k[3],
        distortion,
    }
}

// ---------------------------------------------------------------- OpenCV FileStorage

/// Applies an OpenCV YAML file. Layouts:
/// - stereo (`M1 D1 M2 D2 R T`, as written by OpenCV's stereo calibration): camera 1 is the
///   IR/depth camera, camera 2 the RGB camera, and `P_rgb = R·P_ir + T`;
/// - RGBDemo (`depth_intrinsics depth_distortion rgb_intrinsics rgb_distortion R T`, optional
///   `depth_base_and_offset`), same convention.
///
/// Returns whether the file carried a depth model.
fn apply_opencv(
    path: &Path,
    text: &str,
    loaded: &mut LoadedCalibration,
) -> Result<bool, CalibError> {
    let doc = YamlDoc::parse(path, text)?;
    let calib = &mut loaded.calibration;
    let (depth_k, depth_d, rgb_k, rgb_d) = if doc.has("M1") {
        ("M1", "D1", "M2", "D2")
    } else if doc.has("depth_intrinsics") {
        (
            "depth_intrinsics",
            "depth_distortion",
            "rgb_intrinsics",
            "rgb_distortion",
        )
    } else {
        return Err(doc.missing("M1 (stereo layout) or depth_intrinsics (RGBDemo layout)"));
    };
    let depth_size = doc
        .size("depth_size")?
        .or(doc.size("imageSize")?)
        .unwrap_or((640, 480));
    let rgb_size = doc
        .size("rgb_size")?
        .or(doc.size("imageSize")?)
        .unwrap_or((640, 480));
    calib.depth_camera = camera_from(
        doc.camera_matrix(depth_k)?,
        doc.distortion(depth_d)?,
        depth_size,
    );
    calib.rgb_camera = camera_from(doc.camera_matrix(rgb_k)?, doc.distortion(rgb_d)?, rgb_size);
    doc.extrinsics(calib, &mut loaded.notes)?;
    if doc.has("depth_base_and_offset") {
        let (_, _, v) = doc.matrix("depth_base_and_offset")?;
        let [baseline, offset] = v[..] else {
            return Err(doc.invalid(
                "depth_base_and_offset",
                "expected [baseline, offset]".into(),
            ));
        };
        // ROS / RGBDemo: z = b·f / ((offset − raw) / 8).
        calib.depth_model = DepthModel::Inverse {
            numerator: 8.0 * baseline * calib.depth_camera.fx,
            denominator: offset,
        };
        calib
            .depth_model
            .validate()
            .map_err(|e| doc.invalid("depth_base_and_offset", e.to_string()))?;
        return Ok(true);
    }
    Ok(false)
}

// ---------------------------------------------------------------- ROS camera_info

/// Applies a ROS camera_info file to the RGB or depth camera, chosen by `camera_name`.
fn apply_ros(path: &Path, text: &str, loaded: &mut LoadedCalibration) -> Result<(), CalibError> {
    let doc = YamlDoc::parse(path, text)?;
    let camera = parse_ros_camera(&doc)?;
    let name = doc
        .root
        .get("camera_name")
        .and_then(Node::as_scalar)
        .unwrap_or("")
        .to_ascii_lowercase();
    let calib = &mut loaded.calibration;
    if name.starts_with("rgb") || name.contains("color") || name.contains("rgb_") {
        calib.rgb_camera = camera;
    } else if name.starts_with("depth") || name.starts_with("ir") || name.contains("depth") {
        // An IR-sized camera is fitted to the depth image once every file is read.
        calib.depth_camera = camera;
    } else {
        return Err(CalibError::CameraRole {
            path: path.to_path_buf(),
            name,
        });
    }
    Ok(())
}

/// Reads the camera a ROS camera_info YAML file describes.
pub fn parse_ros_camera_file(path: &Path) -> Result<PinholeCamera, CalibError> {
    let text = crate::input_file::read_text(path, CALIBRATION_FILE_LIMIT).map_err(|source| {
        CalibError::Io {
            path: path.to_path_buf(),
            source,
        }
    })?;
    parse_ros_camera(&YamlDoc::parse(path, &text)?)
}

fn parse_ros_camera(doc: &YamlDoc<'_>) -> Result<PinholeCamera, CalibError> {
    let dim = |key: &str| -> Result<u32, CalibError> {
        let v = doc.scalar_number(key)?;
        if v < 1.0 || v.fract() != 0.0 || v > 65535.0 {
            return Err(doc.invalid(key, format!("{v} is not an image size")));
        }
        Ok(v as u32)
    };
    let size = (dim("image_width")?, dim("image_height")?);
    if let Some(model) = doc.root.get("distortion_model").and_then(Node::as_scalar) {
        if model != "plumb_bob" && model != "rational_polynomial" {
            return Err(doc.invalid(
                "distortion_model",
                format!("`{model}` is not supported (plumb_bob is)"),
            ));
        }
    }
    let k = doc.camera_matrix("camera_matrix")?;
    let d = if doc.has("distortion_coefficients") {
        doc.distortion("distortion_coefficients")?
    } else {
        Distortion::NONE
    };
    Ok(camera_from(k, d, size))
}

// ---------------------------------------------------------------- description

/// A human-readable summary (what `kinectd calib show` prints).
pub fn describe(c: &KinectCalibration) -> String {
    let mut s = String::new();
    let cam = |s: &mut String, name: &str, p: &PinholeCamera| {
        let d = p.distortion;
        let _ = writeln!(
            s,
            "{name}: {}x{}  fx {:.4}  fy {:.4}  cx {:.4}  cy {:.4}",
            p.width, p.height, p.fx, p.fy, p.cx, p.cy
        );
        let _ = writeln!(
            s,
            "  distortion k1 {:.6} k2 {:.6} p1 {:.6} p2 {:.6} k3 {:.6}",
            d.k1, d.k2, d.p1, d.p2, d.k3
        );
    };
    let _ = writeln!(s, "origin: {}", c.origin);
    if c.device.is_some() {
        let _ = writeln!(
            s,
            "registration: the device's stored tables (as libfreenect's FREENECT_DEPTH_REGISTERED, IR-RGB distance 2.4 cm); the cameras below are the pinhole models fitted to them"
        );
    }
    cam(&mut s, "depth camera", &c.depth_camera);
    cam(&mut s, "rgb camera", &c.rgb_camera);
    let r = c.rotation_matrix();
    let t = c.translation();
    let _ = writeln!(s, "depth → rgb (P_rgb = R·P_ir + T):");
    for i in 0..3 {
        let _ = writeln!(
            s,
            "  R [{:>10.7} {:>10.7} {:>10.7}]",
            r[(i, 0)],
            r[(i, 1)],
            r[(i, 2)]
        );
    }
    let _ = writeln!(
        s,
        "  T [{:.5} {:.5} {:.5}] m  (baseline {:.1} mm)",
        t.x,
        t.y,
        t.z,
        t.norm() * 1000.0
    );
    if c.depth_model_given {
        let _ = writeln!(s, "depth model: {}", c.depth_model);
    } else {
        let _ = writeln!(
            s,
            "depth model: none given (a Kinect's own; elsewhere {})",
            c.depth_model
        );
    }
    let _ = writeln!(
        s,
        "depth range: {} .. {} m",
        c.depth_range.min_m, c.depth_range.max_m
    );
    for raw in [500u16, 700, 900, 1000] {
        match c.depth_model.metres(raw) {
            Some(z) => {
                let _ = writeln!(s, "  raw {raw:>4} → {z:.4} m");
            }
            None => {
                let _ = writeln!(s, "  raw {raw:>4} → no data");
            }
        }
    }
    let _ = writeln!(
        s,
        "ir offset: ({}, {}) px   projector at [{}, {}, {}] m",
        c.ir_offset_px[0],
        c.ir_offset_px[1],
        c.projector_offset_m[0],
        c.projector_offset_m[1],
        c.projector_offset_m[2]
    );
    s
}
