//! The AVX2 kernels against the portable code: the same input must give the same bytes, so
//! products (and their digests) do not depend on the CPU that computed them.
//!
//! On a CPU without AVX2 these tests have nothing to compare and say so; CI sets
//! `KINECTD_REQUIRE_AVX2=1` so that there they fail instead.

use std::path::Path;

use kinectd::calib::camera::Distortion;
use kinectd::calib::KinectCalibration;
use kinectd::frame::pointcloud::PointCloud;
use kinectd::frame::{RawDepthFrame, RawVideoFrame};
use kinectd::process::chain::Chain;
use kinectd::process::demosaic::DemosaicMethod;
use kinectd::process::kernel::Kernel;
use kinectd::process::registration::Registration;
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

mod desk;
use desk::desk_capture;

/// Whether the AVX2 side can run here; panics when CI requires it and it cannot.
fn avx2_here() -> bool {
    let available = Kernel::Avx2.is_available();
    if !available {
        assert!(
            std::env::var_os("KINECTD_REQUIRE_AVX2").is_none(),
            "KINECTD_REQUIRE_AVX2 is set but this CPU has no AVX2"
        );
        eprintln!("this CPU has no AVX2: nothing to compare");
    }
    available
}

/// The vector kernels of the fused pass this CPU runs (AVX2 first).
fn vector_kernels_here() -> Vec<Kernel> {
    if !avx2_here() {
        return Vec::new();
    }
    let mut kernels = vec![Kernel::Avx2];
    if Kernel::Avx512.is_available() {
        kernels.push(Kernel::Avx512);
    } else {
        eprintln!("this CPU has no AVX-512: only AVX2 compared");
    }
    kernels
}

/// A small deterministic generator (xorshift64*), so failures reproduce.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn desk_frame(calib: &KinectCalibration) -> (Vec<f32>, Vec<u8>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/desk.toml");
    let frame = Renderer::new(&Scene::load(&path).unwrap(), calib)
        .unwrap()
        .render(0);
    let lut = calib.depth_model.lut(calib.depth_range).unwrap();
    let mut metric = vec![0.0; frame.raw_depth.len()];
    lut.apply(&frame.raw_depth, &mut metric);
    let mut rgb = vec![0; 640 * 480 * 3];
    kinectd::process::demosaic::demosaic_grbg(
        &frame.bayer,
        640,
        480,
        DemosaicMethod::Bilinear,
        &mut rgb,
    )
    .unwrap();
    (metric, rgb)
}

/// Registered depth and cloud from one kernel, as bytes.
fn fused_pass(
    calib: &KinectCalibration,
    kernel: Kernel,
    metric: &[f32],
    rgb: Option<&[u8]>,
) -> (Vec<u32>, Vec<u8>) {
    let reg = Registration::new(calib).with_kernel(kernel).unwrap();
    let mut proj = reg.row_projection();
    let mut registered = vec![0.0f32; reg.rgb_width * reg.rgb_height];
    let mut cloud = PointCloud::organized(reg.depth_width, reg.depth_height);
    reg.register_and_build_cloud(metric, rgb, &mut registered, &mut cloud, &mut proj);
    let bytes = cloud
        .points
        .iter()
        .flat_map(|p| {
            let mut b = Vec::with_capacity(16);
            for v in [p.x, p.y, p.z] {
                b.extend_from_slice(&v.to_bits().to_le_bytes());
            }
            b.extend_from_slice(&p.rgba);
            b
        })
        .collect();
    (registered.iter().map(|z| z.to_bits()).collect(), bytes)
}

fn assert_kernels_agree(calib: &KinectCalibration, metric: &[f32], rgb: Option<&[u8]>) {
    let (reg_portable, cloud_portable) = fused_pass(calib, Kernel::Portable, metric, rgb);
    // Something was actually registered and coloured, or the comparison proves little.
    assert!(
        reg_portable
            .iter()
            .filter(|z| f32::from_bits(**z).is_finite())
            .count()
            > 10_000
    );
    if rgb.is_some() {
        let coloured = cloud_portable.chunks(16).filter(|p| p[15] == 255).count();
        assert!(coloured > 10_000, "only {coloured} coloured points");
    }
    for kernel in vector_kernels_here() {
        let (reg_vector, cloud_vector) = fused_pass(calib, kernel, metric, rgb);
        let first_reg = reg_portable
            .iter()
            .zip(&reg_vector)
            .position(|(a, b)| a != b);
        assert_eq!(
            first_reg, None,
            "{kernel:?}: registered depth differs at this RGB pixel"
        );
        let first_point = cloud_portable
            .chunks(16)
            .zip(cloud_vector.chunks(16))
            .position(|(a, b)| a != b);
        assert_eq!(
            first_point, None,
            "{kernel:?}: cloud differs at this depth pixel"
        );
    }
}

/// The default calibration turned and shifted, with strong distortion, so every term of the
/// projection matters.
fn skewed_calibration() -> KinectCalibration {
    let mut calib = KinectCalibration::kinect_v1_default();
    calib.depth_to_rgb = Isometry3::from_parts(
        Translation3::new(-0.024, 0.003, -0.002),
        UnitQuaternion::from_euler_angles(0.01, -0.02, 0.015),
    );
    calib.rgb_camera.distortion = Distortion {
        k1: 0.21,
        k2: -0.55,
        k3: 0.4,
        p1: 0.004,
        p2: -0.003,
    };
    calib
}

#[test]
fn fused_registration_pass_gives_the_same_bytes_on_a_rendered_scene() {
    let calib = KinectCalibration::kinect_v1_default();
    let (metric, rgb) = desk_frame(&calib);
    assert_kernels_agree(&calib, &metric, Some(&rgb));
}

#[test]
fn fused_registration_pass_gives_the_same_bytes_without_colour() {
    let calib = KinectCalibration::kinect_v1_default();
    let (metric, _) = desk_frame(&calib);
    assert_kernels_agree(&calib, &metric, None);
}

#[test]
fn fused_registration_pass_gives_the_same_bytes_for_hostile_depths_and_a_skewed_calibration() {
    let calib = skewed_calibration();
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let specials = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -0.0,
        -1.0,
        1e-30,
        1e30,
        f32::MIN_POSITIVE,
        f32::MAX,
    ];
    let metric: Vec<f32> = (0..640 * 480)
        .map(|_| match rng.next() % 8 {
            0 => specials[(rng.next() % specials.len() as u64) as usize],
            _ => 0.3 + 9.0 * rng.unit(),
        })
        .collect();
    let rgb: Vec<u8> = (0..640 * 480 * 3).map(|_| rng.next() as u8).collect();
    assert_kernels_agree(&calib, &metric, Some(&rgb));
}

#[test]
fn fused_registration_pass_gives_the_same_bytes_for_an_rgb_image_too_wide_for_16_bit_offsets() {
    // The vector kernels compute row offsets with 16-bit multiplies; wider images must take
    // the portable path rather than read the wrong pixels.
    let mut calib = KinectCalibration::kinect_v1_default();
    let rgb_camera = &mut calib.rgb_camera;
    (rgb_camera.width, rgb_camera.height) = (33_000, 16);
    (rgb_camera.fx, rgb_camera.cx) = (530.09 * 52.0, 16_500.0);
    (rgb_camera.fy, rgb_camera.cy) = (526.36 / 30.0, 8.0);
    let (metric, _) = desk_frame(&KinectCalibration::kinect_v1_default());
    let mut rng = Rng(11);
    let rgb: Vec<u8> = (0..33_000 * 16 * 3).map(|_| rng.next() as u8).collect();
    assert_kernels_agree(&calib, &metric, Some(&rgb));
}

#[test]
fn unpacking_with_the_depth_lookup_gives_the_same_values_for_every_raw_value() {
    if !avx2_here() {
        return;
    }
    use kinectd::process::raw::{pack_11bit, unpack_11bit_lookup_with};
    let calib = KinectCalibration::kinect_v1_default();
    let lut = calib.depth_model.lut(calib.depth_range).unwrap();
    let mut rng = Rng(7);
    // Every 11-bit value, then random ones, in a 640×480 frame.
    let raw: Vec<u16> = (0..640 * 480u32)
        .map(|i| match i {
            0..2048 => i as u16,
            _ => (rng.next() % 2048) as u16,
        })
        .collect();
    let mut packed = vec![0; raw.len() / 8 * 11];
    pack_11bit(&raw, &mut packed).unwrap();
    let mut portable = vec![0.0f32; raw.len()];
    let mut avx2 = vec![1.0f32; raw.len()];
    unpack_11bit_lookup_with(Kernel::Portable, &packed, lut.table(), &mut portable).unwrap();
    unpack_11bit_lookup_with(Kernel::Avx2, &packed, lut.table(), &mut avx2).unwrap();
    for (i, (a, b)) in portable.iter().zip(&avx2).enumerate() {
        assert_eq!(a.to_bits(), b.to_bits(), "pixel {i} (raw {})", raw[i]);
        assert_eq!(a.to_bits(), lut.metres(raw[i]).to_bits(), "pixel {i}");
    }
}

#[test]
fn unpacking_short_streams_uses_the_vector_path_only_where_it_may_read() {
    if !avx2_here() {
        return;
    }
    use kinectd::process::raw::{pack_11bit, unpack_11bit_lookup_with};
    let calib = KinectCalibration::kinect_v1_default();
    let lut = calib.depth_model.lut(calib.depth_range).unwrap();
    for groups in 0..6 {
        let raw: Vec<u16> = (0..groups * 8).map(|i| (i * 97 % 2048) as u16).collect();
        let mut packed = vec![0; groups * 11];
        pack_11bit(&raw, &mut packed).unwrap();
        let mut out = vec![0.0f32; raw.len()];
        unpack_11bit_lookup_with(Kernel::Avx2, &packed, lut.table(), &mut out).unwrap();
        for (r, z) in raw.iter().zip(&out) {
            assert_eq!(z.to_bits(), lut.metres(*r).to_bits(), "{groups} groups");
        }
    }
}

/// Every product of one chain pass, as bytes.
fn chain_products(kernel: Kernel, depth: &RawDepthFrame, video: &RawVideoFrame) -> Vec<Vec<u8>> {
    let calib = KinectCalibration::kinect_v1_default();
    let mut chain = Chain::with_kernel(&calib, DemosaicMethod::Bilinear, kernel).unwrap();
    let out = chain.process(depth, Some(video)).unwrap();
    let floats = |v: &[f32]| v.iter().flat_map(|z| z.to_bits().to_le_bytes()).collect();
    vec![
        floats(&out.metric_depth.metres),
        floats(&out.registered_depth.metres),
        out.rgb.unwrap().data.clone(),
        out.cloud
            .points
            .iter()
            .flat_map(|p| {
                let mut b = floats(&[p.x, p.y, p.z]);
                b.extend_from_slice(&p.rgba);
                b
            })
            .collect(),
    ]
}

#[test]
fn the_whole_chain_gives_the_same_products_with_every_kernel() {
    let (depth, video) = desk_capture(3);
    let portable = chain_products(Kernel::Portable, &depth, &video);
    for kernel in vector_kernels_here() {
        let vector = chain_products(kernel, &depth, &video);
        for (name, (a, b)) in ["metric depth", "registered depth", "rgb", "cloud"]
            .iter()
            .zip(portable.iter().zip(&vector))
        {
            let first = a.iter().zip(b).position(|(x, y)| x != y);
            assert_eq!(first, None, "{kernel:?}: {name} differs at byte");
        }
    }
}

/// Registered depth and cloud from the device-table registration with one kernel, as bits.
fn table_pass(
    calib: &KinectCalibration,
    kernel: Kernel,
    metric: &[f32],
    rgb: Option<&[u8]>,
) -> (Vec<u32>, Vec<[u32; 4]>) {
    let mut tables = kinectd::process::registration::table::TableRegistration::new(calib)
        .unwrap()
        .with_kernel(kernel)
        .unwrap();
    let mut registered = vec![0.0f32; 640 * 480];
    let mut cloud = PointCloud::organized(640, 480);
    tables.register_and_build_cloud(metric, rgb, &mut registered, &mut cloud);
    let points = cloud
        .points
        .iter()
        .map(|p| {
            [
                p.x.to_bits(),
                p.y.to_bits(),
                p.z.to_bits(),
                u32::from_le_bytes(p.rgba),
            ]
        })
        .collect();
    (registered.iter().map(|z| z.to_bits()).collect(), points)
}

#[test]
fn device_table_registration_gives_the_same_bytes_with_every_kernel() {
    let device = kinectd::usb::emulator::Personality::openiss_2017()
        .device_calibration()
        .unwrap();
    let calib = KinectCalibration::from_device(&device, "test").unwrap();
    let (mut metric, rgb) = desk_frame(&calib);
    // Hostile depths too: NaN, zero, negative, infinite and far beyond the tables' 10 m.
    let mut rng = Rng(7);
    for z in metric.iter_mut().step_by(97) {
        *z =
            [f32::NAN, 0.0, -1.0, f32::INFINITY, 3e7, rng.unit() * 12.0][(rng.next() % 6) as usize];
    }
    let (reg_portable, cloud_portable) = table_pass(&calib, Kernel::Portable, &metric, Some(&rgb));
    let registered = reg_portable
        .iter()
        .filter(|z| f32::from_bits(**z).is_finite())
        .count();
    let coloured = cloud_portable.iter().filter(|p| p[3] >> 24 == 255).count();
    assert!(
        registered > 100_000 && coloured > 100_000,
        "{registered} {coloured}"
    );
    for kernel in vector_kernels_here() {
        let (reg, cloud) = table_pass(&calib, kernel, &metric, Some(&rgb));
        assert_eq!(
            reg_portable.iter().zip(&reg).position(|(a, b)| a != b),
            None,
            "{kernel:?}"
        );
        assert_eq!(
            cloud_portable.iter().zip(&cloud).position(|(a, b)| a != b),
            None,
            "{kernel:?}"
        );
    }
}
