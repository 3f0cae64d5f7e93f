//! Scene descriptions (TOML, documented in `docs/scenes.md`): the Kinect's pose, its sensor
//! model, and planes, boxes and spheres placed by pose, each with a colour or a texture.
//!
//! World axes are those of a level Kinect's depth camera: x right, y down (gravity is +y),
//! z forward, metres. Rotations are roll, pitch, yaw in degrees about x, y, z, applied as
//! R = Rz(yaw)·Ry(pitch)·Rx(roll).
//!
//! The world the simulator and the emulated Kinect show, with its exact geometry: [`render`]
//! draws it as the Kinect's sensors would see it, [`rng`] is the noise they add. It builds on
//! the calibration, the frames, the chain's raw formats and the file reader only, so a
//! source, a measurement check and the `sim` command can all use it.

pub mod render;
pub mod rng;

/// The bundled desk scene (`config/scenes/desk.toml`), which the benchmarks, the emulated
/// Kinect and tests render when given no scene of their own.
pub const DESK_SCENE: &str = include_str!("../../config/scenes/desk.toml");

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum SceneError {
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    Toml { path: PathBuf, message: String },
    #[error("{}: {key}: {problem}", path.display())]
    Invalid {
        path: PathBuf,
        key: String,
        problem: String,
    },
    #[error(transparent)]
    CalibrationFile(#[from] crate::calib::files::CalibError),
    #[error("depth model: {0}")]
    DepthModel(#[from] crate::calib::depth_model::DepthModelError),
    #[error("the simulator renders 640x480 depth and RGB; the calibration has {what}")]
    Size { what: String },
}

/// The calibration a scene asks for.
pub fn scene_calibration(scene: &Scene) -> Result<crate::calib::KinectCalibration, SceneError> {
    let calib = match &scene.sensor.calibration {
        Some(path) => crate::calib::files::load(std::slice::from_ref(path))?.calibration,
        None => crate::calib::KinectCalibration::kinect_v1_default(),
    };
    for (name, cam) in [("depth", &calib.depth_camera), ("rgb", &calib.rgb_camera)] {
        if (cam.width, cam.height) != (640, 480) {
            return Err(SceneError::Size {
                what: format!("a {}x{} {name} camera", cam.width, cam.height),
            });
        }
    }
    Ok(calib)
}

/// A position and orientation.
#[derive(Clone, Copy, Debug, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    #[serde(default)]
    pub position: [f64; 3],
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

impl Pose {
    pub fn isometry(&self) -> Isometry3<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.position)),
            UnitQuaternion::from_euler_angles(r, p, y),
        )
    }
}

/// Surface appearance.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Texture {
    Solid {
        colour: [u8; 3],
    },
    /// A 3D checkerboard in the object's own frame, `square_m` on a side.
    Checker {
        square_m: f64,
        colours: [[u8; 3]; 2],
    },
}

impl Default for Texture {
    fn default() -> Texture {
        Texture::Solid {
            colour: [180, 180, 180],
        }
    }
}

impl Texture {
    /// Colour at a point given in the object's frame.
    pub fn colour_at(&self, local: &Point3<f64>) -> [u8; 3] {
        match *self {
            Texture::Solid { colour } => colour,
            Texture::Checker { square_m, colours } => {
                // A small bias keeps faces lying on cell boundaries from flickering.
                let cell = |c: f64| ((c + 1e-7) / square_m).floor() as i64;
                let parity = (cell(local.x) + cell(local.y) + cell(local.z)).rem_euclid(2);
                colours[parity as usize]
            }
        }
    }
}

/// The kinds of object a scene holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeKind {
    Plane,
    Box,
    Sphere,
}

/// An object's geometry in its own frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// The plane z = 0 of its pose, normal +z; infinite unless `size` (x, y extent) is given.
    Plane { size: Option<[f64; 2]> },
    /// A box centred on its pose, `size` along its x, y, z axes.
    Box { size: [f64; 3] },
    /// A sphere centred on its pose.
    Sphere { radius: f64 },
}

/// One object as the scene file states it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneObject {
    pub name: String,
    pub shape: ShapeKind,
    /// Plane: [x, y] extent (optional); box: [x, y, z] edge lengths.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size: Option<Vec<f64>>,
    /// Sphere radius.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius: Option<f64>,
    /// Where the object is at the first frame.
    #[serde(default)]
    pub pose: Pose,
    /// How fast it moves (metres per second along the world axes): at frame n it stands
    /// `velocity_m_s · n / fps` from its pose. Still when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_m_s: Option<[f64; 3]>,
    #[serde(default)]
    pub texture: Texture,
}

impl SceneObject {
    /// The geometry, or what is wrong with the stated sizes.
    pub fn geometry(&self) -> Result<Shape, &'static str> {
        let positive = |v: &f64| v.is_finite() && *v > 0.0;
        match (self.shape, self.size.as_deref(), self.radius) {
            (ShapeKind::Plane, None, None) => Ok(Shape::Plane { size: None }),
            (ShapeKind::Plane, Some(&[x, y]), None) if positive(&x) && positive(&y) => {
                Ok(Shape::Plane { size: Some([x, y]) })
            }
            (ShapeKind::Plane, _, _) => {
                Err("a plane takes an optional size = [x, y] > 0 and no radius")
            }
            (ShapeKind::Box, Some(&[x, y, z]), None) if [x, y, z].iter().all(positive) => {
                Ok(Shape::Box { size: [x, y, z] })
            }
            (ShapeKind::Box, _, _) => Err("a box takes size = [x, y, z] > 0 and no radius"),
            (ShapeKind::Sphere, None, Some(r)) if positive(&r) => Ok(Shape::Sphere { radius: r }),
            (ShapeKind::Sphere, _, _) => Err("a sphere takes radius > 0 and no size"),
        }
    }
}

/// How the simulated sensor behaves.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSettings {
    /// A calibration file (our TOML, OpenCV YAML or ROS camera_info), relative to the scene
    /// file; the Kinect v1 default when absent.
    #[serde(default)]
    pub calibration: Option<PathBuf>,
    /// Depth noise σ_Z = noise_coefficient · Z² (metres); 0 turns noise off.
    #[serde(default = "default_noise")]
    pub noise_coefficient: f64,
    /// Seed of the noise; the same seed gives the same frames.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Rightmost depth columns that never hold data on a real Kinect.
    #[serde(default = "default_dead_columns")]
    pub dead_columns: u32,
    /// Simulate projector shadows (surfaces the projector cannot see give no depth).
    #[serde(default = "default_true")]
    pub shadows: bool,
    #[serde(default = "default_fps")]
    pub fps: u32,
}

fn default_noise() -> f64 {
    1.4e-3
}
fn default_seed() -> u64 {
    1
}
fn default_dead_columns() -> u32 {
    8
}
fn default_true() -> bool {
    true
}
fn default_fps() -> u32 {
    30
}

impl Default for SensorSettings {
    fn default() -> SensorSettings {
        SensorSettings {
            calibration: None,
            noise_coefficient: default_noise(),
            seed: default_seed(),
            dead_columns: default_dead_columns(),
            shadows: true,
            fps: default_fps(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub name: String,
    /// Pose of the Kinect's depth camera in the world.
    #[serde(default)]
    pub camera: Pose,
    #[serde(default)]
    pub sensor: SensorSettings,
    /// Colour where no object is hit.
    #[serde(default = "default_background")]
    pub background: [u8; 3],
    #[serde(rename = "object", default)]
    pub objects: Vec<SceneObject>,
}

fn default_background() -> [u8; 3] {
    [40, 40, 48]
}

impl Scene {
    /// Reads and checks a scene file; relative calibration paths are made relative to it.
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        // Scenes are a few kilobytes.
        let text =
            crate::input_file::read_text(path, 4 << 20).map_err(|source| SceneError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        let mut scene = Scene::parse(path, &text)?;
        if let Some(c) = &scene.sensor.calibration {
            if c.is_relative() {
                let base = path.parent().unwrap_or(Path::new("."));
                scene.sensor.calibration = Some(base.join(c));
            }
        }
        Ok(scene)
    }

    /// Parses scene text; `path` only names the source in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Scene, SceneError> {
        let scene: Scene = toml::from_str(text).map_err(|e| SceneError::Toml {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        scene.validate(path)?;
        Ok(scene)
    }

    fn validate(&self, path: &Path) -> Result<(), SceneError> {
        let invalid = |key: String, problem: &str| SceneError::Invalid {
            path: path.to_path_buf(),
            key,
            problem: problem.to_string(),
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(self.sensor.noise_coefficient.is_finite() && self.sensor.noise_coefficient >= 0.0) {
            return Err(invalid("sensor.noise_coefficient".into(), "must be ≥ 0"));
        }
        if self.sensor.fps == 0 || self.sensor.fps > 120 {
            return Err(invalid("sensor.fps".into(), "must be 1..=120"));
        }
        if self.sensor.dead_columns > 640 {
            return Err(invalid("sensor.dead_columns".into(), "must be at most 640"));
        }
        if !self
            .camera
            .position
            .iter()
            .chain(&self.camera.rpy_deg)
            .all(|v| v.is_finite())
        {
            return Err(invalid(
                "camera".into(),
                "position and rpy_deg must be finite",
            ));
        }
        for (i, o) in self.objects.iter().enumerate() {
            let key = |k: &str| format!("object[{i}] ({}).{k}", o.name);
            if let Err(problem) = o.geometry() {
                return Err(invalid(key("shape"), problem));
            }
            if !o
                .pose
                .position
                .iter()
                .chain(&o.pose.rpy_deg)
                .all(|v| v.is_finite())
            {
                return Err(invalid(key("pose"), "must be finite"));
            }
            if !o
                .velocity_m_s
                .unwrap_or_default()
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(invalid(key("velocity_m_s"), "must be finite"));
            }
            if let Texture::Checker { square_m, .. } = o.texture {
                if !positive(square_m) {
                    return Err(invalid(key("texture.square_m"), "must be positive"));
                }
            }
        }
        if self.objects.len() > 254 {
            return Err(invalid("object".into(), "at most 254 objects"));
        }
        Ok(())
    }
}
