//! Renders what a Kinect v1 would deliver for a [`Scene`]: ray casting against the exact
//! geometry, then the sensor model (projector shadows, depth noise growing with Z², disparity
//! quantisation through the inverse depth model, range limits, dead right-hand columns) for
//! depth, and a shaded image mosaicked to GRBG Bayer for the RGB camera.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::calib::camera::RayTable;
use crate::calib::depth_model::DepthLut;
use crate::calib::KinectCalibration;
use crate::frame::DEVICE_CLOCK_HZ;
use crate::process::demosaic::mosaic_grbg;
use crate::process::raw::DEPTH_NO_DATA;
use crate::scene::rng::SimRng;
use crate::scene::{Scene, Shape, Texture};

/// Device ticks between depth frames at 30 fps in a real recording (OpenISS, 2 002 155).
pub const REAL_FRAME_TICKS_30FPS: u32 = 2_002_155;
/// RGB lags depth by this many ticks in the same recording (13.5 ms).
pub const REAL_RGB_SKEW_TICKS: u32 = 810_559;
/// Wall clock of the first simulated frame (fixed, so output is reproducible).
pub const SIM_EPOCH_S: f64 = 1_700_000_000.0;
/// First device timestamp of a simulation.
pub const SIM_FIRST_TICK: u32 = 1_000_000;

/// Timing of simulated frame `index`: (wall seconds, depth ticks, rgb ticks).
pub fn frame_times(index: u64, fps: u32) -> (f64, u32, u32) {
    let ticks = (DEVICE_CLOCK_HZ / fps) as u64;
    let ticks = if fps == 30 {
        u64::from(REAL_FRAME_TICKS_30FPS)
    } else {
        ticks
    };
    let depth = (u64::from(SIM_FIRST_TICK) + index * ticks) as u32;
    let wall = SIM_EPOCH_S + index as f64 / f64::from(fps);
    (wall, depth, depth.wrapping_add(REAL_RGB_SKEW_TICKS))
}

/// Intersections closer than this (metres along the ray) are ignored (self-hits).
const EPSILON: f64 = 1e-9;

struct PlacedObject {
    shape: Shape,
    world_from_object: Isometry3<f64>,
    object_from_world: Isometry3<f64>,
    texture: Texture,
    /// Metres per second along the world axes.
    velocity: Vector3<f64>,
}

impl PlacedObject {
    /// The object where it stands `seconds` after the first frame.
    fn at(&self, seconds: f64) -> PlacedObject {
        let mut world_from_object = self.world_from_object;
        world_from_object.translation.vector += self.velocity * seconds;
        PlacedObject {
            world_from_object,
            object_from_world: world_from_object.inverse(),
            ..*self
        }
    }
}

/// The nearest surface along a ray.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter: the hit is at origin + t·direction.
    pub t: f64,
    pub object: usize,
    /// Unit normal in the world, facing the ray's origin.
    pub normal: Vector3<f64>,
    /// The hit point in the object's frame (for textures).
    pub local: Point3<f64>,
}

/// One simulated capture and its ground truth.
#[derive(Clone, Debug)]
pub struct SimFrame {
    /// Raw 11-bit disparity per depth pixel (2047 = no data).
    pub raw_depth: Vec<u16>,
    /// 640×480 GRBG Bayer mosaic.
    pub bayer: Vec<u8>,
    /// The exact RGB image the mosaic was sampled from.
    pub rgb_truth: Vec<u8>,
    /// True Z (metres, depth camera frame) per depth pixel; NaN where no surface is hit.
    pub true_depth: Vec<f32>,
    /// Object index + 1 per depth pixel; 0 where no surface is hit.
    pub labels: Vec<u8>,
    /// Accelerometer reading (counts, 819 per g) for the camera's pose.
    pub accelerometer: [i16; 3],
}

impl SimFrame {
    /// The frame as a Kinect sends it, packed 11-bit depth and the Bayer mosaic, stamped with
    /// `info` (its ground truth is left behind).
    pub fn into_device_frames(
        self,
        info: crate::frame::FrameInfo,
    ) -> (crate::frame::RawDepthFrame, crate::frame::RawVideoFrame) {
        use crate::frame::{RawVideoFrame, VideoMode};
        let depth = packed_depth_frame(&self.raw_depth, info.clone());
        let video = RawVideoFrame {
            mode: VideoMode::DEFAULT,
            payload: self.bayer,
            info,
        };
        (depth, video)
    }
}

/// Rendered raw disparity as the Kinect sends it (packed 11-bit), stamped with `info`.
fn packed_depth_frame(
    raw_depth: &[u16],
    info: crate::frame::FrameInfo,
) -> crate::frame::RawDepthFrame {
    use crate::frame::DepthMode;
    let mut packed = vec![0; DepthMode::DEFAULT.frame_bytes()];
    crate::process::raw::pack_11bit(raw_depth, &mut packed).expect("rendered disparity is 11-bit");
    crate::frame::RawDepthFrame {
        mode: DepthMode::DEFAULT,
        payload: packed,
        info,
    }
}

/// What a frame of a scene shows before the sensor's noise, cast once per renderer when
/// nothing in the scene moves (and for every frame when something does): per depth pixel the depth Z of the nearest surface (NaN where the ray
/// hits none), its object, and whether the sensor measures it (neither a dead column nor in
/// the projector's shadow).
#[derive(Default)]
struct StaticView {
    depth_z: Vec<f64>,
    labels: Vec<u8>,
    measured: Vec<bool>,
}

/// The colour image of a scene and its GRBG mosaic, which carry no noise: of a still scene,
/// cast on the first frame that needs them (depth-only work, such as `kinectd accuracy`,
/// never does).
struct ColourView {
    rgb: Vec<u8>,
    bayer: Vec<u8>,
}

/// Renders frames of one scene with one calibration.
pub struct Renderer {
    /// Cast once in [`Renderer::new`]: frames of a still scene differ only by their noise.
    view: StaticView,
    /// Whether an object moves (its frames are then cast one by one).
    moving: bool,
    /// Frames per second, which set where moving objects stand at each frame.
    fps: f64,
    colour: std::sync::OnceLock<ColourView>,
    objects: Vec<PlacedObject>,
    calib: KinectCalibration,
    world_from_depth: Isometry3<f64>,
    world_from_rgb: Isometry3<f64>,
    depth_rays: RayTable,
    lut: DepthLut,
    noise_coefficient: f64,
    seed: u64,
    dead_columns: usize,
    shadows: bool,
    background: [u8; 3],
}

impl Renderer {
    pub fn new(
        scene: &Scene,
        calib: &KinectCalibration,
    ) -> Result<Renderer, crate::calib::depth_model::DepthModelError> {
        let objects: Vec<PlacedObject> = scene
            .objects
            .iter()
            .map(|o| {
                let world_from_object = o.pose.isometry();
                PlacedObject {
                    shape: o.geometry().expect("scenes are validated when loaded"),
                    world_from_object,
                    object_from_world: world_from_object.inverse(),
                    texture: o.texture,
                    velocity: Vector3::from(o.velocity_m_s.unwrap_or_default()),
                }
            })
            .collect();
        let moving = objects.iter().any(|o| o.velocity != Vector3::zeros());
        let world_from_depth = scene.camera.isometry();
        let mut renderer = Renderer {
            view: StaticView::default(),
            moving,
            fps: f64::from(scene.sensor.fps),
            colour: std::sync::OnceLock::new(),
            objects,
            world_from_depth,
            world_from_rgb: world_from_depth * calib.depth_to_rgb.inverse(),
            depth_rays: calib.depth_camera.ray_table(calib.ir_offset_px),
            lut: calib.depth_model.lut(calib.depth_range)?,
            calib: calib.clone(),
            noise_coefficient: scene.sensor.noise_coefficient,
            seed: scene.sensor.seed,
            dead_columns: scene.sensor.dead_columns as usize,
            shadows: scene.sensor.shadows,
            background: scene.background,
        };
        renderer.view = renderer.cast_view(&renderer.objects);
        Ok(renderer)
    }

    pub fn calibration(&self) -> &KinectCalibration {
        &self.calib
    }

    /// Casts every depth ray of the scene with its `objects` where they stand (see
    /// [`StaticView`]).
    fn cast_view(&self, objects: &[PlacedObject]) -> StaticView {
        let (w, h) = (self.depth_rays.width, self.depth_rays.height);
        let mut view = StaticView {
            depth_z: vec![f64::NAN; w * h],
            labels: vec![0u8; w * h],
            measured: vec![false; w * h],
        };
        let origin = Point3::from(self.world_from_depth.translation.vector);
        let projector = self.world_from_depth * Point3::from(self.calib.projector_offset_m);
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                let (x, y) = (self.depth_rays.x[i], self.depth_rays.y[i]);
                if !x.is_finite() {
                    continue;
                }
                let dir =
                    self.world_from_depth.rotation * Vector3::new(f64::from(x), f64::from(y), 1.0);
                let Some(hit) = cast(objects, &origin, &dir) else {
                    continue;
                };
                // The camera-frame ray has z = 1, so t is the depth Z.
                let z = hit.t;
                view.depth_z[i] = z;
                view.labels[i] = (hit.object + 1) as u8;
                let dead = u >= w.saturating_sub(self.dead_columns);
                let shadowed = self.shadows && {
                    let point = origin + dir * z;
                    cast(objects, &projector, &(point - projector))
                        .is_some_and(|blocker| blocker.t < 1.0 - 1e-6)
                };
                view.measured[i] = !dead && !shadowed;
            }
        }
        view
    }

    /// The objects where they stand at frame `index`, at the scene's rate.
    fn objects_at(&self, index: u64) -> Vec<PlacedObject> {
        let seconds = index as f64 / self.fps;
        self.objects.iter().map(|o| o.at(seconds)).collect()
    }

    /// Renders frame `index` (the index picks the noise, so frames differ but repeat exactly;
    /// moving objects stand where `index` frames at the scene's rate have taken them).
    pub fn render(&self, index: u64) -> SimFrame {
        let moved;
        let (view, colour) = match self.moving {
            true => {
                let objects = self.objects_at(index);
                moved = (self.cast_view(&objects), self.render_rgb(&objects));
                (&moved.0, &moved.1)
            }
            false => (
                &self.view,
                self.colour.get_or_init(|| self.render_rgb(&self.objects)),
            ),
        };
        let gravity_in_camera = self.world_from_depth.rotation.inverse() * Vector3::y();
        let accelerometer = (gravity_in_camera * crate::frame::events::ACCELEROMETER_COUNTS_PER_G)
            .map(|c| c.round() as i16)
            .into();
        SimFrame {
            raw_depth: self.raw_depth(index, view),
            bayer: colour.bayer.clone(),
            rgb_truth: colour.rgb.clone(),
            true_depth: view.depth_z.iter().map(|&z| z as f32).collect(),
            labels: view.labels.clone(),
            accelerometer,
        }
    }

    /// Frame `index`'s depth alone, as the Kinect sends it (packed 11-bit), stamped with
    /// `info`: what [`Renderer::render`] gives without the colour image and ground truth.
    pub fn depth_frame(
        &self,
        index: u64,
        info: crate::frame::FrameInfo,
    ) -> crate::frame::RawDepthFrame {
        let raw = match self.moving {
            true => self.raw_depth(index, &self.cast_view(&self.objects_at(index))),
            false => self.raw_depth(index, &self.view),
        };
        packed_depth_frame(&raw, info)
    }

    /// Frame `index`'s raw disparity: its `view` through the sensor model.
    fn raw_depth(&self, index: u64, view: &StaticView) -> Vec<u16> {
        let mut rng = SimRng::new(self.seed ^ index.wrapping_mul(0xA076_1D64_78BD_642F));
        let mut raw_depth = vec![DEPTH_NO_DATA; view.depth_z.len()];
        for (i, &z) in view.depth_z.iter().enumerate() {
            if z.is_nan() {
                continue;
            }
            // Every pixel with a surface draws its noise, measured or not, so a pixel's noise
            // does not depend on which others the sensor misses.
            let noise = rng.normal();
            if !view.measured[i] {
                continue;
            }
            let sigma = self.noise_coefficient * z * z;
            let measured = z + sigma * noise;
            let raw = self.calib.depth_model.raw_for(measured).round();
            if raw >= 0.0 && raw < f64::from(DEPTH_NO_DATA) {
                let raw = raw as u16;
                if self.lut.metres(raw).is_finite() {
                    raw_depth[i] = raw;
                }
            }
        }
        raw_depth
    }

    /// Casts the colour image of `objects`, shaded by the angle of each surface to the ray.
    fn render_rgb(&self, objects: &[PlacedObject]) -> ColourView {
        let rays = self.calib.rgb_camera.ray_table([0.0, 0.0]);
        let (w, h) = (rays.width, rays.height);
        let mut rgb = vec![0u8; w * h * 3];
        let origin = Point3::from(self.world_from_rgb.translation.vector);
        for i in 0..w * h {
            let (x, y) = (rays.x[i], rays.y[i]);
            let colour = if x.is_finite() {
                let dir =
                    self.world_from_rgb.rotation * Vector3::new(f64::from(x), f64::from(y), 1.0);
                match cast(objects, &origin, &dir) {
                    Some(hit) => {
                        let base = objects[hit.object].texture.colour_at(&hit.local);
                        let shade = 0.3 + 0.7 * hit.normal.dot(&dir.normalize()).abs();
                        base.map(|c| (f64::from(c) * shade).round().clamp(0.0, 255.0) as u8)
                    }
                    None => self.background,
                }
            } else {
                self.background
            };
            rgb[i * 3..i * 3 + 3].copy_from_slice(&colour);
        }
        let mut bayer = vec![0u8; w * h];
        mosaic_grbg(&rgb, w, h, &mut bayer);
        ColourView { rgb, bayer }
    }
}

/// The nearest surface of `objects` along `origin + t·direction`, t > 0.
fn cast(objects: &[PlacedObject], origin: &Point3<f64>, direction: &Vector3<f64>) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    for (index, object) in objects.iter().enumerate() {
        let o = object.object_from_world * origin;
        let d = object.object_from_world.rotation * direction;
        if let Some((t, local_normal)) = intersect(&object.shape, &o, &d) {
            if best.is_none_or(|b| t < b.t) {
                let mut normal = object.world_from_object.rotation * local_normal;
                if normal.dot(direction) > 0.0 {
                    normal = -normal;
                }
                best = Some(Hit {
                    t,
                    object: index,
                    normal,
                    local: o + d * t,
                });
            }
        }
    }
    best
}

/// Ray–shape intersection in the object's frame: (t, outward normal in the object frame).
fn intersect(shape: &Shape, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    match *shape {
        Shape::Plane { size } => {
            if d.z.abs() < 1e-15 {
                return None;
            }
            let t = -o.z / d.z;
            if t <= EPSILON {
                return None;
            }
            let p = o + d * t;
            if let Some([sx, sy]) = size {
                if p.x.abs() > sx / 2.0 || p.y.abs() > sy / 2.0 {
                    return None;
                }
            }
            Some((t, Vector3::z()))
        }
        Shape::Box { size } => {
            let half = Vector3::from(size) / 2.0;
            let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
            let mut near_axis = 0;
            for axis in 0..3 {
                if d[axis].abs() < 1e-15 {
                    if o[axis].abs() > half[axis] {
                        return None;
                    }
                    continue;
                }
                let t1 = (-half[axis] - o[axis]) / d[axis];
                let t2 = (half[axis] - o[axis]) / d[axis];
                let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                if lo > t_near {
                    t_near = lo;
                    near_axis = axis;
                }
                t_far = t_far.min(hi);
            }
            if t_near > t_far || t_far <= EPSILON {
                return None;
            }
            let (t, axis) = if t_near > EPSILON {
                (t_near, near_axis)
            } else {
                // Origin inside the box: the exit face.
                let p = o + d * t_far;
                let axis = (0..3)
                    .max_by(|&a, &b| (p[a].abs() / half[a]).total_cmp(&(p[b].abs() / half[b])))
                    .unwrap_or(0);
                (t_far, axis)
            };
            let p = o + d * t;
            let mut normal = Vector3::zeros();
            normal[axis] = p[axis].signum();
            Some((t, normal))
        }
        Shape::Sphere { radius } => {
            let oc = o.coords;
            let a = d.dot(d);
            let b = 2.0 * oc.dot(d);
            let c = oc.dot(&oc) - radius * radius;
            let disc = b * b - 4.0 * a * c;
            if disc < 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            let t0 = (-b - sq) / (2.0 * a);
            let t1 = (-b + sq) / (2.0 * a);
            let t = if t0 > EPSILON {
                t0
            } else if t1 > EPSILON {
                t1
            } else {
                return None;
            };
            let p = o + d * t;
            Some((t, p.coords / radius))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_depth_frame_alone_is_the_rendered_frames_depth_without_casting_colour() {
        let scene = Scene::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("config/scenes/box-on-floor.toml"),
        )
        .unwrap();
        let renderer = Renderer::new(&scene, &KinectCalibration::kinect_v1_default()).unwrap();
        let info = || crate::frame::FrameInfo::untimed(crate::frame::SourceId::new("test"));
        let alone = renderer.depth_frame(4, info());
        assert!(
            renderer.colour.get().is_none(),
            "depth alone casts no colour"
        );
        let (whole, _) = renderer.render(4).into_device_frames(info());
        assert_eq!(alone.payload, whole.payload);
    }

    #[test]
    fn ray_hits_the_near_face_of_a_box() {
        let shape = Shape::Box {
            size: [1.0, 1.0, 1.0],
        };
        let (t, n) = intersect(&shape, &Point3::new(0.0, 0.0, -3.0), &Vector3::z()).unwrap();
        assert!((t - 2.5).abs() < 1e-12);
        assert_eq!(n, Vector3::new(0.0, 0.0, -1.0));
    }

    #[test]
    fn ray_hits_the_front_of_a_sphere() {
        let shape = Shape::Sphere { radius: 0.5 };
        let (t, _) = intersect(&shape, &Point3::new(0.0, 0.0, -2.0), &Vector3::z()).unwrap();
        assert!((t - 1.5).abs() < 1e-12);
    }

    #[test]
    fn finite_plane_is_missed_outside_its_size() {
        let shape = Shape::Plane {
            size: Some([1.0, 1.0]),
        };
        let d = Vector3::new(0.6, 0.0, 1.0);
        assert!(intersect(&shape, &Point3::new(0.0, 0.0, -1.0), &d).is_none());
        assert!(intersect(&shape, &Point3::new(0.0, 0.0, -1.0), &Vector3::z()).is_some());
    }
}
