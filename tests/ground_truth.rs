//! The simulator's exact geometry against what the processing chain recovers.

use std::path::Path;

use kinectd::calib::KinectCalibration;
use kinectd::frame::{DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, SourceId, VideoMode};
use kinectd::process::chain::Chain;
use kinectd::process::demosaic::DemosaicMethod;
use kinectd::process::raw::pack_11bit;
use kinectd::process::registration::Registration;
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;
use nalgebra::Point3;

fn scene(name: &str) -> Scene {
    Scene::load(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("config/scenes")
            .join(name),
    )
    .unwrap()
}

fn info() -> FrameInfo {
    FrameInfo::untimed(SourceId::new("test"))
}

/// The raw frame the sensor would send for these disparities.
fn depth_frame(raw: &[u16]) -> RawDepthFrame {
    let mut packed = vec![0u8; 422_400];
    pack_11bit(raw, &mut packed).unwrap();
    RawDepthFrame {
        mode: DepthMode::DEFAULT,
        payload: packed,
        info: info(),
    }
}

#[test]
fn plane_at_one_metre_back_projects_within_three_sigma_of_the_noise_model() {
    let scene = scene("plane-1m.toml");
    let calib = KinectCalibration::kinect_v1_default();
    let frame = Renderer::new(&scene, &calib).unwrap().render(0);
    let depth = depth_frame(&frame.raw_depth);
    let mut chain = Chain::new(&calib, DemosaicMethod::Bilinear).unwrap();
    let out = chain.process(&depth, None).unwrap();

    // Noise σ = 1.4e-3·Z², plus disparity quantisation: one raw step is ≈ 3.07 mm at 1 m for
    // Burrus' model, uniform error of step/√12.
    let z = 1.0f64;
    let step = calib
        .depth_model
        .metres(calib.depth_model.raw_for(z).round() as u16 + 1)
        .unwrap()
        - calib
            .depth_model
            .metres(calib.depth_model.raw_for(z).round() as u16)
            .unwrap();
    let sigma = ((1.4e-3 * z * z).powi(2) + step.powi(2) / 12.0).sqrt();
    let points: Vec<_> = out.cloud.points.iter().filter(|p| p.is_valid()).collect();
    assert!(
        points.len() > 600 * 470,
        "almost every pixel sees the wall: {}",
        points.len()
    );
    let residuals: Vec<f64> = points.iter().map(|p| f64::from(p.z) - z).collect();
    let within = residuals.iter().filter(|r| r.abs() <= 3.0 * sigma).count();
    let fraction = within as f64 / residuals.len() as f64;
    let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
    eprintln!(
        "plane at 1 m: {} points, rms {:.3} mm, σ model {:.3} mm, {:.4} within 3σ",
        residuals.len(),
        rms * 1e3,
        sigma * 1e3,
        fraction
    );
    assert!(
        fraction >= 0.995,
        "{:.4} of points within 3σ = {:.2} mm",
        fraction,
        3e3 * sigma
    );
    assert!(
        (rms - sigma).abs() < 0.25 * sigma,
        "rms {:.3} mm vs σ {:.3} mm",
        rms * 1e3,
        sigma * 1e3
    );
    // The plane's lateral extent follows the rays: x spans the field of view at 1 m.
    let max_x = points.iter().map(|p| p.x).fold(f32::MIN, f32::max);
    let expected = (631.0 - calib.depth_camera.cx) / calib.depth_camera.fx;
    assert!(
        (f64::from(max_x) - expected).abs() < 0.01,
        "{max_x} vs {expected}"
    );
}

#[test]
fn the_rightmost_eight_columns_never_hold_depth() {
    let calib = KinectCalibration::kinect_v1_default();
    let frame = Renderer::new(&scene("plane-1m.toml"), &calib)
        .unwrap()
        .render(0);
    for row in frame.raw_depth.chunks_exact(640) {
        assert!(row[632..].iter().all(|&r| r == 2047));
        assert!(row[..632].iter().filter(|&&r| r == 2047).count() < 5);
    }
}

#[test]
fn registration_maps_known_points_within_half_a_pixel_of_the_analytic_projection() {
    let scene = scene("box-on-floor.toml");
    let calib = KinectCalibration::kinect_v1_default();
    let renderer = Renderer::new(&scene, &calib).unwrap();
    let frame = renderer.render(0);
    let lut = calib.depth_model.lut(calib.depth_range).unwrap();
    let reg = Registration::new(&calib);
    let mut worst = 0.0f64;
    let mut checked = 0;
    for v in (0..480).step_by(9) {
        for u in (0..632).step_by(9) {
            let i = v * 640 + u;
            let truth = f64::from(frame.true_depth[i]);
            let z = lut.metres(frame.raw_depth[i]);
            if !z.is_finite() || !truth.is_finite() {
                continue;
            }
            // The true 3D point this pixel sees, projected exactly into the RGB camera.
            let p = calib
                .depth_camera
                .unproject(u as f64, v as f64, truth)
                .unwrap();
            let Some((eu, ev)) = calib.rgb_camera.project(&(calib.depth_to_rgb * p)) else {
                continue;
            };
            let hit = reg.map(i, z).unwrap();
            worst = worst.max((f64::from(hit.u) - eu).hypot(f64::from(hit.v) - ev));
            checked += 1;
        }
    }
    eprintln!("registration: {checked} pixels, worst {worst:.4} px from the analytic projection");
    assert!(checked > 2000, "{checked}");
    assert!(worst < 0.5, "worst registration error {worst:.3} px");
}

#[test]
fn registered_depth_sits_where_the_rgb_camera_sees_the_surface() {
    // A fronto-parallel wall: registered depth at an RGB pixel equals the RGB-frame depth of
    // the wall point that pixel sees.
    let calib = KinectCalibration::kinect_v1_default();
    let renderer = Renderer::new(&scene("plane-1m.toml"), &calib).unwrap();
    let frame = renderer.render(0);
    let depth = depth_frame(&frame.raw_depth);
    let video = RawVideoFrame {
        mode: VideoMode::DEFAULT,
        payload: frame.bayer.clone(),
        info: info(),
    };
    let mut chain = Chain::new(&calib, DemosaicMethod::MalvarHeCutler).unwrap();
    let out = chain.process(&depth, Some(&video)).unwrap();
    let registered = &out.registered_depth;
    let coverage = registered.valid_count() as f64 / registered.metres.len() as f64;
    // The RGB camera's field of view (62°×48.6°) is wider than the depth camera's
    // (58.5°×45.6°), so about a fifth of the RGB image has no depth behind it.
    assert!(coverage > 0.78, "coverage {coverage}");
    let rgb_to_depth = calib.depth_to_rgb.inverse();
    let mut worst = 0.0f64;
    for v in (20..460).step_by(20) {
        for u in (20..600).step_by(20) {
            let z = f64::from(registered.at(u, v));
            if !z.is_finite() {
                continue;
            }
            let ray = calib.rgb_camera.ray(u as f64, v as f64).unwrap();
            // Where the RGB ray meets the wall z = 1 (depth frame), in RGB-frame depth.
            let origin = rgb_to_depth * Point3::origin();
            let dir = rgb_to_depth.rotation * ray;
            let t = (1.0 - origin.z) / dir.z;
            worst = worst.max((t * ray.z - z).abs());
        }
    }
    eprintln!(
        "registered depth: coverage {coverage:.3}, worst error {:.2} mm",
        worst * 1e3
    );
    assert!(
        worst < 0.012,
        "worst registered depth error {:.1} mm",
        worst * 1e3
    );
    // The checkerboard colours reach the cloud: both light and dark points exist.
    let lum: Vec<u8> = out
        .cloud
        .points
        .iter()
        .filter(|p| p.rgba[3] == 255)
        .map(|p| p.rgba[1])
        .collect();
    assert!(lum.iter().any(|&g| g > 150) && lum.iter().any(|&g| g < 60));
}

/// A wall 1 m ahead of a level Kinect, coming closer at `speed` m/s.
fn approaching_wall(speed: &str) -> String {
    format!(
        r#"
name = "approaching wall"

[[object]]
name = "wall"
shape = "plane"
pose = {{ position = [0.0, 0.0, 1.0] }}
velocity_m_s = [0.0, 0.0, {speed}]
"#
    )
}

#[test]
fn an_objects_velocity_moves_it_from_frame_to_frame_at_the_scenes_rate() {
    let scene = Scene::parse(Path::new("wall.toml"), &approaching_wall("-0.3")).unwrap();
    let renderer = Renderer::new(&scene, &KinectCalibration::kinect_v1_default()).unwrap();
    let centre = 240 * 640 + 320;
    // 30 frames at the default 30 fps: a second, 0.3 m closer.
    for (frame, depth) in [(0, 1.0), (15, 0.85), (30, 0.7)] {
        let z = renderer.render(frame).true_depth[centre];
        assert!((f64::from(z) - depth).abs() < 1e-6, "frame {frame}: {z}");
    }
}

#[test]
fn a_velocity_that_is_not_finite_is_refused_naming_the_key() {
    let error = Scene::parse(Path::new("wall.toml"), &approaching_wall("nan")).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("object[0] (wall).velocity_m_s: must be finite"),
        "{error}"
    );
}
