//! Colour only what the RGB camera sees: a red plate 1 m in front of a blue wall at 2 m.
//! The RGB camera, 2.5 cm beside the depth camera, sees a strip of wall beside the plate
//! that the depth camera sees too, and the plate hides from it another strip of wall that
//! the depth camera does see. Points of that hidden strip must be left uncoloured, not take
//! the plate's colour (the z-buffered registration shows the plate at their RGB pixels).

use std::path::Path;
use std::sync::Arc;

use kinectd::calib::KinectCalibration;
use kinectd::channels::catalogue::Stream;
use kinectd::frame::{
    Capture, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, SourceId, VideoFormat, VideoMode,
};
use kinectd::process::chain::{Chain, ChainOutput, RegistrationMethod};
use kinectd::process::demand::Demand;
use kinectd::process::demosaic::DemosaicMethod;
use kinectd::process::kernel::Kernel;
use kinectd::process::raw::pack_11bit;
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;
use kinectd::usb::emulator::Personality;

const PLATE_IN_FRONT_OF_WALL: &str = r#"
name = "plate in front of a wall"

[sensor]
noise_coefficient = 0.0
shadows = false

[[object]]
name = "wall"
shape = "plane"
pose = { position = [0.0, 0.0, 2.0] }
texture = { kind = "solid", colour = [20, 40, 230] }

[[object]]
name = "plate"
shape = "box"
size = [0.30, 0.30, 0.01]
pose = { position = [0.0, 0.0, 1.0] }
texture = { kind = "solid", colour = [230, 30, 20] }
"#;

const WALL: u8 = 1;
const PLATE: u8 = 2;

/// What the chain makes of the scene under `calib`, and the object each depth pixel shows.
struct Outcome {
    labels: Vec<u8>,
    colours: Vec<[u8; 4]>,
    method: RegistrationMethod,
}

/// The scene's depth frame and its exact colour image.
fn frames(calib: &KinectCalibration) -> (RawDepthFrame, RawVideoFrame, Vec<u8>) {
    let scene = Scene::parse(Path::new("plate.toml"), PLATE_IN_FRONT_OF_WALL).unwrap();
    let frame = Renderer::new(&scene, calib).unwrap().render(0);
    let mut packed = vec![0u8; DepthMode::DEFAULT.frame_bytes()];
    pack_11bit(&frame.raw_depth, &mut packed).unwrap();
    let info = FrameInfo::untimed(SourceId::new("test"));
    let depth = RawDepthFrame {
        mode: DepthMode::DEFAULT,
        payload: packed,
        info: info.clone(),
    };
    // The exact image the mosaic was sampled from: no demosaic blur at the plate's edge.
    let video = RawVideoFrame {
        mode: VideoMode {
            format: VideoFormat::Rgb8,
            ..VideoMode::DEFAULT
        },
        payload: frame.rgb_truth.clone(),
        info,
    };
    (depth, video, frame.labels)
}

fn process(calib: &KinectCalibration, kernel: Kernel) -> Outcome {
    let (depth, video, labels) = frames(calib);
    let mut chain = Chain::with_kernel(calib, DemosaicMethod::Bilinear, kernel).unwrap();
    let out = chain.process(&depth, Some(&video)).unwrap();
    Outcome {
        labels,
        colours: out.cloud.points.iter().map(|p| p.rgba).collect(),
        method: chain.registration_method(),
    }
}

fn plate_coloured(c: [u8; 4]) -> bool {
    c[3] == 255 && c[0] > c[2]
}

/// Wall points coloured like the plate, and wall points left uncoloured, within 30 px of
/// the plate in the rows it spans, per row (the bands' widths in pixels).
fn bands(o: &Outcome) -> (f64, f64) {
    let (mut plate_like, mut uncoloured, mut rows) = (0, 0, 0);
    for v in 0..480 {
        let row = v * 640..(v + 1) * 640;
        let labels = &o.labels[row.clone()];
        let colours = &o.colours[row];
        let Some(first) = labels.iter().position(|&l| l == PLATE) else {
            continue;
        };
        let last = labels.iter().rposition(|&l| l == PLATE).unwrap();
        rows += 1;
        for u in first.saturating_sub(30)..(last + 30).min(640) {
            if labels[u] == WALL {
                plate_like += usize::from(plate_coloured(colours[u]));
                uncoloured += usize::from(colours[u][3] == 0);
            }
        }
    }
    let rows = rows.max(1) as f64;
    (plate_like as f64 / rows, uncoloured as f64 / rows)
}

fn every_plate_point_is_coloured_like_the_plate(o: &Outcome) {
    let plate: Vec<_> = o
        .labels
        .iter()
        .zip(&o.colours)
        .filter(|(&l, _)| l == PLATE)
        .map(|(_, &c)| c)
        .collect();
    assert!(plate.len() > 10_000);
    let red = plate.iter().filter(|&&c| plate_coloured(c)).count();
    assert!(
        red as f64 >= 0.99 * plate.len() as f64,
        "{red} of {} plate points red",
        plate.len()
    );
}

#[test]
fn wall_points_hidden_behind_a_plate_stay_uncoloured_with_pinhole_registration() {
    for kernel in [Kernel::Portable, Kernel::Avx2, Kernel::Avx512]
        .into_iter()
        .filter(|k| k.is_available())
    {
        let o = process(&KinectCalibration::kinect_v1_default(), kernel);
        assert_eq!(o.method, RegistrationMethod::Pinhole);
        let (plate_like, uncoloured) = bands(&o);
        // The parallax between 1 m and 2 m: 530 px · 2.5 cm · (1/1 − 1/2) ≈ 6.6 px of wall
        // hidden from the RGB camera beside the plate (on the side away from it).
        assert!(
            (5.0..9.0).contains(&uncoloured),
            "{}: hidden wall band {uncoloured:.2} px",
            kernel.name()
        );
        // At most the one column the bilinear sample straddles the plate's edge.
        assert!(
            plate_like <= 1.0,
            "{}: {plate_like:.2} px of wall coloured like the plate",
            kernel.name()
        );
        every_plate_point_is_coloured_like_the_plate(&o);
    }
}

#[test]
fn wall_points_hidden_behind_a_plate_stay_uncoloured_with_the_device_tables() {
    let o = process(&device_tables(), Kernel::detect());
    assert_eq!(o.method, RegistrationMethod::DeviceTables);
    let (plate_like, uncoloured) = bands(&o);
    // The tables' parallax: 575.8 px · 2.4 cm · (1/1 − 1/2) ≈ 6.9 px.
    assert!(
        (5.0..9.0).contains(&uncoloured),
        "hidden wall band {uncoloured:.2} px"
    );
    // The scene is drawn through the pinhole cameras fitted to the tables (1.4 px rms
    // apart), so colour may land a pixel or two off, but no hidden band takes the plate's.
    assert!(
        plate_like <= 2.0,
        "{plate_like:.2} px of wall coloured like the plate"
    );
}

/// The 2010 Xbox Kinect's own calibration: registration by its tables.
fn device_tables() -> KinectCalibration {
    let device = Personality::xbox_1414_2010().device_calibration().unwrap();
    KinectCalibration::from_device(&device, "xbox-1414-2010").unwrap()
}

/// The scene through the device tables' chain, with every product, and again for `demand`
/// alone.
fn everything_and_demanded(demand: Demand) -> (ChainOutput, Arc<Capture>) {
    let calib = device_tables();
    let (depth, video, _) = frames(&calib);
    let mut chain = Chain::with_kernel(&calib, DemosaicMethod::Bilinear, Kernel::detect()).unwrap();
    let everything = chain.process(&depth, Some(&video)).unwrap();
    let capture = Capture::new(Arc::new(depth), Some(Arc::new(video)));
    chain.attach_for(&capture, demand).unwrap();
    (everything, capture)
}

#[test]
fn a_points_subscriber_alone_gets_the_same_points_without_the_registered_image() {
    let (everything, capture) = everything_and_demanded(Stream::Points.demand());
    let p = &capture.products;
    assert!(
        p.registered_depth.get().is_none(),
        "no registered image was made"
    );
    assert!(p.cloud.get().is_none(), "no organized cloud was made");
    let points: Vec<_> = p
        .points
        .get()
        .expect("the points were made")
        .points()
        .collect();
    let valid: Vec<_> = everything
        .cloud
        .points
        .iter()
        .filter(|q| q.is_valid())
        .copied()
        .collect();
    assert!(valid.len() > 100_000);
    assert_eq!(points.len(), valid.len());
    let first_difference = points.iter().zip(&valid).position(|(a, b)| a != b);
    assert_eq!(
        first_difference, None,
        "the points are the organized cloud's valid points"
    );
    assert!(points.iter().any(|q| q.rgba[3] == 0) && points.iter().any(|q| q.rgba[3] == 255));
}

#[test]
fn a_decimated_subscriber_alone_gets_every_nth_row_and_column_of_the_same_points() {
    let (everything, capture) = everything_and_demanded(Demand::decimated_cloud(3));
    let p = &capture.products;
    assert!(
        p.cloud.get().is_none() && p.points.get().is_none() && p.registered_depth.get().is_none()
    );
    let decimated = p
        .decimated_points
        .get()
        .expect("the decimated points were made");
    assert_eq!(decimated.decimation, 3);
    let expected: Vec<_> = (0..480)
        .step_by(3)
        .flat_map(|v| (0..640).step_by(3).map(move |u| v * 640 + u))
        .map(|i| everything.cloud.points[i])
        .filter(|q| q.is_valid())
        .collect();
    assert!(expected.len() > 10_000);
    assert_eq!(decimated.points.points().collect::<Vec<_>>(), expected);
}
