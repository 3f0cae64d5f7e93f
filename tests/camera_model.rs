//! Camera model behaviour a user relies on: IR-offset correction, undistortion maps, dense
//! clouds, and buffers reused frame after frame.

use kinectd::calib::camera::remap_rgb;
use kinectd::calib::KinectCalibration;
use kinectd::frame::pointcloud::PointCloud;
use kinectd::frame::{
    Capture, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, SourceId, VideoMode,
};
use kinectd::process::chain::Chain;
use kinectd::process::demosaic::DemosaicMethod;
use kinectd::process::raw::pack_11bit;
use kinectd::process::registration::Registration;
use std::sync::Arc;

fn info() -> FrameInfo {
    FrameInfo {
        device_timestamp: 7,
        sequence: 3,
        host_monotonic: std::time::Duration::from_millis(5),
        host_wall: std::time::SystemTime::UNIX_EPOCH,
        host_estimate: None,
        source: SourceId::new("test"),
    }
}

fn flat_depth(raw: u16) -> RawDepthFrame {
    let mut packed = vec![0u8; 422_400];
    pack_11bit(&vec![raw; 640 * 480], &mut packed).unwrap();
    RawDepthFrame {
        mode: DepthMode::DEFAULT,
        payload: packed,
        info: info(),
    }
}

#[test]
fn ir_offset_shifts_the_rays_by_the_stated_pixels() {
    let mut calib = KinectCalibration::kinect_v1_default();
    calib.ir_offset_px = [-4.8, -3.9];
    let reg = Registration::new(&calib);
    let (x, y) = reg.ray(100 * 640 + 200);
    let expected = calib.depth_camera.ray(200.0 - 4.8, 100.0 - 3.9).unwrap();
    assert!((f64::from(x) - expected.x).abs() < 1e-6 && (f64::from(y) - expected.y).abs() < 1e-6);
}

#[test]
fn undistort_map_turns_a_distorted_image_into_the_ideal_one() {
    // Paint each pixel of the ideal (undistorted) image with a smooth function of its
    // normalized coordinates, make the distorted image the lens would see, then undistort.
    let cam = KinectCalibration::kinect_v1_default().rgb_camera;
    let (w, h) = (640usize, 480usize);
    let paint = |x: f64, y: f64| -> [u8; 3] {
        [
            (128.0 + 200.0 * x).clamp(0.0, 255.0) as u8,
            (128.0 + 200.0 * y).clamp(0.0, 255.0) as u8,
            90,
        ]
    };
    let mut distorted = vec![0u8; w * h * 3];
    for v in 0..h {
        for u in 0..w {
            let ray = cam.ray(u as f64, v as f64).unwrap();
            distorted[(v * w + u) * 3..(v * w + u) * 3 + 3].copy_from_slice(&paint(ray.x, ray.y));
        }
    }
    let map = cam.undistort_map();
    let mut ideal = vec![0u8; w * h * 3];
    remap_rgb(&distorted, &map, &mut ideal);
    let mut worst = 0i32;
    for v in (40..440).step_by(10) {
        for u in (40..600).step_by(10) {
            let x = (u as f64 - cam.cx) / cam.fx;
            let y = (v as f64 - cam.cy) / cam.fy;
            let expected = paint(x, y);
            let got = &ideal[(v * w + u) * 3..(v * w + u) * 3 + 3];
            for c in 0..3 {
                worst = worst.max((i32::from(got[c]) - i32::from(expected[c])).abs());
            }
        }
    }
    assert!(worst <= 2, "worst channel error {worst}");
}

#[test]
fn dense_cloud_keeps_only_valid_points_in_pixel_order() {
    let calib = KinectCalibration::kinect_v1_default();
    let mut chain = Chain::new(&calib, DemosaicMethod::Bilinear).unwrap();
    let mut raw = vec![2047u16; 640 * 480];
    raw[10] = 700;
    raw[5000] = 800;
    let mut packed = vec![0u8; 422_400];
    pack_11bit(&raw, &mut packed).unwrap();
    let depth = RawDepthFrame {
        mode: DepthMode::DEFAULT,
        payload: packed,
        info: info(),
    };
    let out = chain.process(&depth, None).unwrap();
    assert!(out.cloud.is_organized());
    assert_eq!(out.cloud.valid_count(), 2);
    assert!(out.cloud.points[11].z.is_nan());
    let mut dense = PointCloud::organized(0, 0);
    out.cloud.to_dense(&mut dense);
    assert_eq!((dense.width, dense.height), (2, 1));
    assert_eq!(dense.points[0], out.cloud.points[10]);
    assert_eq!(dense.points[1], out.cloud.points[5000]);
    assert_eq!(dense.points[0].rgba[3], 0, "no video: no colour");
}

#[test]
fn chain_reuses_its_buffers_once_consumers_let_go() {
    let calib = KinectCalibration::kinect_v1_default();
    let mut chain = Chain::new(&calib, DemosaicMethod::MalvarHeCutler).unwrap();
    let video = RawVideoFrame {
        mode: VideoMode::DEFAULT,
        payload: vec![128; 640 * 480],
        info: info(),
    };
    let depth = flat_depth(750);
    let held = chain.process(&depth, Some(&video)).unwrap();
    let after_first = chain.allocations();
    for _ in 0..5 {
        drop(chain.process(&depth, Some(&video)).unwrap());
    }
    assert_eq!(
        after_first, 5,
        "metric, registered, rgb, cloud, wire points"
    );
    assert_eq!(
        chain.allocations(),
        10,
        "one more set while the first is held, then reuse"
    );
    assert!(held.metric_depth.metres.iter().all(|z| z.is_finite()));
}

#[test]
fn products_attach_to_the_capture_and_keep_its_timing() {
    let calib = KinectCalibration::kinect_v1_default();
    let mut chain = Chain::new(&calib, DemosaicMethod::Bilinear).unwrap();
    let capture = Capture::new(Arc::new(flat_depth(700)), None);
    chain.attach(&capture).unwrap();
    let metric = capture.products.metric_depth.get().unwrap();
    // Burrus: z = 1 / (c1·raw + c2).
    let expected = 1.0 / (-0.0030711016 * 700.0 + 3.3309495161);
    assert!((f64::from(metric.at(320, 240)) - expected).abs() < 1e-6);
    assert!(capture.products.cloud.get().is_some());
    assert!(
        capture.products.rgb.get().is_none(),
        "no video, no RGB product"
    );
    assert_eq!(capture.depth.info.sequence, 3);
    assert_eq!(capture.depth.info.device_timestamp, 7);
}

#[test]
fn frames_of_the_wrong_size_or_format_are_clear_errors() {
    let calib = KinectCalibration::kinect_v1_default();
    let mut chain = Chain::new(&calib, DemosaicMethod::Bilinear).unwrap();
    let mut short = flat_depth(700);
    short.payload.truncate(1000);
    let err = chain.process(&short, None).unwrap_err().to_string();
    assert!(err.contains("422400") && err.contains("1000"), "{err}");
    let ir = RawVideoFrame {
        mode: VideoMode {
            format: kinectd::frame::VideoFormat::Ir8,
            ..VideoMode::DEFAULT
        },
        payload: vec![0; 640 * 480],
        info: info(),
    };
    // IR frames (the IR modes) are processed beside depth but colour nothing.
    let out = chain.process(&flat_depth(700), Some(&ir)).unwrap();
    assert!(out.rgb.is_none());
    assert!(out.cloud.points.iter().all(|p| p.rgba[3] == 0));
    assert!(out.cloud.valid_count() > 0);
}
