//! Per-stage benchmarks on 640×480 frames (`kinectd bench`, also run by `cargo bench`).
//!
//! The input is the `desk` scene (config/scenes/desk.toml) rendered by the simulator: packed
//! 11-bit depth and a GRBG mosaic, as the sensor sends them. Each stage runs on buffers
//! allocated once; the figure is the median of many runs after a warm-up, printed in the same
//! `RESULT` format as the peer scripts in `../shared/peers` so the two can be set side by side.
//! [`live`] is `kinectd bench --live` (the daemon end to end) and [`fleet`] `bench --fleet`
//! (several daemons over Zenoh).

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
#[cfg(feature = "zenoh")]
pub mod fleet;
pub mod live;

use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use crate::calib::KinectCalibration;
use crate::channels::catalogue::Stream;
use crate::frame::pointcloud::PointCloud;
use crate::frame::pointcloud::Rgba;
use crate::frame::{
    Capture, DepthMode, FrameInfo, RawDepthFrame, RawVideoFrame, SourceId, VideoMode,
};
use crate::process::chain::Chain;
use crate::process::demosaic::{demosaic_grbg, demosaic_grbg_with, DemosaicMethod};
use crate::process::kernel::Kernel;
use crate::process::raw::{pack_11bit, unpack_11bit, unpack_11bit_lookup_with};
use crate::process::registration::{organized_cloud, Registration};
use crate::scene::render::Renderer;
use crate::scene::Scene;
use crate::usb::iso::{DamagePolicy, FrameAssembler, StreamKind, StreamLayout};

/// Timing of one stage, milliseconds per frame.
#[derive(Clone, Debug)]
pub struct StageTiming {
    pub name: String,
    pub median_ms: f64,
    pub p10_ms: f64,
    pub p90_ms: f64,
    pub iterations: usize,
}

impl StageTiming {
    pub fn result_line(&self) -> String {
        format!(
            "RESULT {:<48} median {:9.4} ms  p10 {:9.4}  p90 {:9.4}  ({:8.1} frames/s, n={})",
            self.name,
            self.median_ms,
            self.p10_ms,
            self.p90_ms,
            1000.0 / self.median_ms,
            self.iterations
        )
    }
}

fn time_stage(name: &str, iterations: usize, mut f: impl FnMut()) -> StageTiming {
    for _ in 0..iterations.clamp(3, 50) {
        f();
    }
    let mut samples: Vec<f64> = (0..iterations)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    let n = samples.len();
    StageTiming {
        name: name.to_string(),
        median_ms: samples[n / 2],
        p10_ms: samples[n / 10],
        p90_ms: samples[n * 9 / 10],
        iterations: n,
    }
}

/// Times `f` if the stage is selected.
fn selected_then(
    selected: &impl Fn(&str) -> bool,
    name: &str,
    iterations: usize,
    f: impl FnMut(),
) -> Option<StageTiming> {
    selected(name).then(|| time_stage(name, iterations, f))
}

/// Why `kinectd bench` timed nothing.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("this CPU cannot run the {0} kernels (--kernel portable runs on any CPU)")]
    KernelUnavailable(&'static str),
    #[error("no stage's name contains `{only}`; the stages are: {}", .stages.join("; "))]
    NoStageMatched { only: String, stages: Vec<String> },
}

/// Runs every stage (or those whose name contains `only`) `iterations` times with `kernel`'s
/// per-pixel loops and reports each through `report` as it finishes. An error if the CPU
/// cannot run `kernel`, or if `only` matches no stage (naming them all).
pub fn run(
    iterations: usize,
    only: Option<&str>,
    kernel: Kernel,
    mut report: impl FnMut(&StageTiming),
) -> Result<Vec<StageTiming>, BenchError> {
    if !kernel.is_available() {
        return Err(BenchError::KernelUnavailable(kernel.name()));
    }
    let iterations = iterations.max(5);
    let scene = Scene::parse(
        Path::new("config/scenes/desk.toml"),
        crate::scene::DESK_SCENE,
    )
    .expect("the bundled bench scene is valid");
    let calib = KinectCalibration::kinect_v1_default();
    let frame = Renderer::new(&scene, &calib)
        .expect("default calibration is valid")
        .render(0);
    let mut packed = vec![0u8; DepthMode::DEFAULT.frame_bytes()];
    pack_11bit(&frame.raw_depth, &mut packed).expect("rendered disparity is 11-bit");

    let pixels = 640 * 480;
    let mut raw = vec![0u16; pixels];
    let mut metric = vec![0f32; pixels];
    let mut rgb = vec![0u8; pixels * 3];
    let mut registered = vec![0f32; pixels];
    let mut colours: Vec<Rgba> = vec![[0; 4]; pixels];
    let mut cloud = PointCloud::organized(640, 480);
    let lut = calib
        .depth_model
        .lut(calib.depth_range)
        .expect("valid model");
    let reg = Registration::new(&calib)
        .with_kernel(kernel)
        .expect("checked above");
    let mut proj = reg.row_projection();
    // Every stage's input exists before any is timed, so stages can be run on their own.
    unpack_11bit(&packed, &mut raw).expect("sizes match");
    lut.apply(&raw, &mut metric);
    demosaic_grbg(&frame.bayer, 640, 480, DemosaicMethod::Bilinear, &mut rgb).expect("sizes match");
    reg.colour_depth(&metric, &rgb, &mut colours, &mut proj);

    let mut results = Vec::new();
    // Every stage's name passes through here, so a selection that matches none can list them.
    let stage_names = std::cell::RefCell::new(Vec::new());
    let selected = |name: &str| {
        stage_names.borrow_mut().push(name.to_string());
        only.is_none_or(|o| name.contains(o))
    };
    let mut record = |t: Option<StageTiming>| {
        if let Some(t) = t {
            report(&t);
            results.push(t);
        }
    };
    record(selected_then(
        &selected,
        "kinectd unpack 11-bit",
        iterations,
        || {
            unpack_11bit(black_box(&packed), &mut raw).expect("sizes match");
        },
    ));
    record(selected_then(
        &selected,
        "kinectd raw -> metres (LUT)",
        iterations,
        || {
            lut.apply(black_box(&raw), &mut metric);
        },
    ));
    let unpack_name = format!("kinectd unpack + metres, one pass ({})", kernel.name());
    record(selected_then(&selected, &unpack_name, iterations, || {
        unpack_11bit_lookup_with(kernel, black_box(&packed), lut.table(), &mut metric)
            .expect("sizes match");
    }));
    // Each filter on the desk's metric depth (its holes included), from a fresh copy each run
    // (the copy, ≈0.05 ms, is in the figure).
    let mut filtered = metric.clone();
    for text in [
        "decimation",
        "median3",
        "mean3",
        "spatial",
        "temporal",
        "hole-fill",
    ] {
        let specs = crate::process::filter::spec::parse_list(text).expect("default filters");
        let name = format!("kinectd filter {}", specs[0]);
        let mut filters = crate::process::filter::DepthFilters::new(&specs);
        let mut sequence = 0;
        record(selected_then(&selected, &name, iterations, || {
            filtered.copy_from_slice(black_box(&metric));
            filters.apply(&mut filtered, 640, 480, sequence);
            sequence += 1;
        }));
    }
    for (name, method) in [
        ("kinectd demosaic GRBG bilinear", DemosaicMethod::Bilinear),
        (
            "kinectd demosaic GRBG Malvar-He-Cutler",
            DemosaicMethod::MalvarHeCutler,
        ),
    ] {
        record(selected_then(&selected, name, iterations, || {
            demosaic_grbg_with(black_box(&frame.bayer), 640, 480, method, kernel, &mut rgb)
                .expect("sizes match");
        }));
    }
    record(selected_then(
        &selected,
        "kinectd register depth -> RGB (z-buffer)",
        iterations,
        || {
            reg.register_depth(black_box(&metric), &mut registered, &mut proj);
        },
    ));
    record(selected_then(
        &selected,
        "kinectd colour depth from RGB (bilinear)",
        iterations,
        || {
            reg.colour_depth(black_box(&metric), &rgb, &mut colours, &mut proj);
        },
    ));
    record(selected_then(
        &selected,
        "kinectd organized point cloud xyz+rgba",
        iterations,
        || {
            organized_cloud(&reg, black_box(&metric), Some(&colours), &mut cloud);
        },
    ));
    let fused_name = format!(
        "kinectd register+colour+cloud, one pass ({})",
        reg.kernel().name()
    );
    record(selected_then(&selected, &fused_name, iterations, || {
        reg.register_and_build_cloud(
            black_box(&metric),
            Some(&rgb),
            &mut registered,
            &mut cloud,
            &mut proj,
        );
    }));

    // The device's own calibration (the default for a Kinect): registration by its tables.
    let device = crate::usb::emulator::Personality::xbox_1414_2010()
        .device_calibration()
        .expect("the bundled personality's calibration parses");
    let device_calib =
        KinectCalibration::from_device(&device, "bench").expect("the bundled device's calibration");
    let mut tables = crate::process::registration::table::TableRegistration::new(&device_calib)
        .expect("a device calibration at 640x480");
    record(selected_then(
        &selected,
        "kinectd register+colour+cloud, device tables",
        iterations,
        || {
            tables.register_and_build_cloud(
                black_box(&metric),
                Some(&rgb),
                &mut registered,
                &mut cloud,
            );
        },
    ));
    let mut points = crate::frame::pointcloud::WireCloud::with_capacity(640 * 480);
    let mut wire_points = |points: &mut crate::frame::pointcloud::WireCloud| {
        tables.register(
            black_box(&metric),
            Some(&rgb),
            crate::process::registration::table::TableOutputs {
                registered: None,
                organized: None,
                points: Some(points),
                decimated: None,
            },
        )
    };
    record(selected_then(
        &selected,
        "kinectd register+colour, wire points only, device tables",
        iterations,
        || wire_points(&mut points),
    ));

    // The live stream's cloud in each format, from the points the pass wrote (whether or
    // not that stage was timed): Foxglove's sends them after a small head (timed here with
    // the copy a recording makes of them), ROS 2's reorders each point's colour into
    // `PointCloud2`'s packing.
    wire_points(&mut points);
    let mut encoded = Vec::with_capacity(points.as_bytes().len() + 4096);
    record(selected_then(
        &selected,
        "kinectd encode cloud, foxglove.PointCloud",
        iterations,
        || {
            encoded.clear();
            crate::channels::codec::encode_points(black_box(&points), "camera", 0, &mut encoded);
        },
    ));
    record(selected_then(
        &selected,
        "kinectd encode cloud, sensor_msgs/PointCloud2 (CDR)",
        iterations,
        || {
            encoded.clear();
            crate::channels::ros2::point_cloud2(&mut encoded, black_box(&points), "camera", 0);
        },
    ));

    let info = FrameInfo::untimed(SourceId::new("bench"));
    let depth = RawDepthFrame {
        mode: DepthMode::DEFAULT,
        payload: packed.clone(),
        info: info.clone(),
    };
    let video = RawVideoFrame {
        mode: VideoMode::DEFAULT,
        payload: frame.bayer.clone(),
        info,
    };
    for (name, method) in [
        (
            "kinectd chain (bilinear demosaic)",
            DemosaicMethod::Bilinear,
        ),
        (
            "kinectd chain (Malvar-He-Cutler demosaic)",
            DemosaicMethod::MalvarHeCutler,
        ),
    ] {
        let mut chain = Chain::with_kernel(&calib, method, kernel).expect("valid calibration");
        record(selected_then(&selected, name, iterations, || {
            let out = chain
                .process(black_box(&depth), Some(&video))
                .expect("valid frames");
            black_box(out);
        }));
    }
    let mut device_chain = Chain::with_kernel(&device_calib, DemosaicMethod::Bilinear, kernel)
        .expect("valid calibration");
    record(selected_then(
        &selected,
        "kinectd chain, device tables (bilinear demosaic)",
        iterations,
        || {
            let out = device_chain
                .process(black_box(&depth), Some(&video))
                .expect("valid frames");
            black_box(out);
        },
    ));
    // What a live points subscriber alone asks of the chain.
    let (depth_arc, video_arc) = (Arc::new(depth.clone()), Arc::new(video.clone()));
    record(selected_then(
        &selected,
        "kinectd chain, device tables, the points channel's demand",
        iterations,
        || {
            let capture = Capture::new(Arc::clone(&depth_arc), Some(Arc::clone(&video_arc)));
            device_chain
                .attach_for(black_box(&capture), Stream::Points.demand())
                .expect("valid frames");
            black_box(capture);
        },
    ));
    // The dominant plane of the desk's full cloud (the floor), seeded: the same each run.
    let desk = Chain::with_kernel(&calib, DemosaicMethod::Bilinear, kernel)
        .expect("valid calibration")
        .process(&depth, Some(&video))
        .expect("valid frames");
    let desk_cloud = desk.cloud;
    let points: Vec<nalgebra::Point3<f32>> = desk_cloud
        .points
        .iter()
        .map(|p| nalgebra::Point3::new(p.x, p.y, p.z))
        .collect();
    let mut finder = crate::measure::plane::PlaneFinder::default();
    let plane_options = crate::measure::plane::PlaneOptions {
        threshold_m: 0.01,
        ..Default::default()
    };
    record(selected_then(
        &selected,
        "kinectd measure dominant plane, full frame",
        iterations,
        || {
            black_box(finder.fit(black_box(&points), &plane_options));
        },
    ));
    // A polygon on the desk box's front face (docs/measure.md), and box dimensioning.
    let box_front = [
        (303.72, 127.50),
        (500.52, 127.50),
        (481.31, 263.40),
        (307.99, 263.40),
    ];
    record(selected_then(
        &selected,
        "kinectd measure polygon (3D, 25k points)",
        iterations,
        || {
            black_box(
                crate::measure::polygon::measure_polygon(
                    &desk_cloud,
                    &calib,
                    &box_front,
                    &crate::measure::plane::PlaneOptions::default(),
                    &mut finder,
                )
                .is_ok(),
            );
        },
    ));
    let (mut filled, mut scratch, mut smoothed) = (Vec::new(), Vec::new(), Vec::new());
    record(selected_then(
        &selected,
        "kinectd measure footprint baseline (polygon)",
        iterations,
        || {
            black_box(crate::measure::footprint::footprint(
                &desk.metric_depth,
                crate::measure::footprint::PixelScale::of_camera(&calib.depth_camera),
                &box_front,
                &mut filled,
            ));
        },
    ));
    record(selected_then(
        &selected,
        "kinectd measure surface area (polygon, spatial)",
        iterations,
        || {
            black_box(crate::measure::polygon::surface_area(
                &desk_cloud,
                &box_front,
                crate::measure::polygon::Smoothing::Spatial,
                &mut scratch,
                &mut smoothed,
            ));
        },
    ));
    record(selected_then(
        &selected,
        "kinectd measure boxes, full frame",
        iterations,
        || {
            black_box(crate::measure::boxes::find_boxes(
                &desk_cloud,
                &calib,
                &crate::measure::plane::PlaneOptions::default(),
                &mut finder,
            ));
        },
    ));
    // Reassembly: one depth frame's 242 packets and one Bayer frame's 162 through the
    // assemblers, as the driver feeds them.
    let depth_layout = StreamLayout::new(StreamKind::Depth, packed.len());
    let video_layout = StreamLayout::new(StreamKind::Video, frame.bayer.len());
    let mut packets: Vec<Vec<u8>> = Vec::new();
    depth_layout.packetize(&packed, 0, 1, |p| packets.push(p.to_vec()));
    video_layout.packetize(&frame.bayer, 0, 1, |p| packets.push(p.to_vec()));
    let mut depth_assembler = FrameAssembler::new(depth_layout, DamagePolicy::Drop);
    let mut video_assembler = FrameAssembler::new(video_layout, DamagePolicy::Drop);
    let depth_packets = depth_layout.packets();
    record(selected_then(
        &selected,
        "kinectd reassemble depth+video (404 packets)",
        iterations,
        || {
            for (k, p) in packets.iter().enumerate() {
                let assembler = if k < depth_packets {
                    &mut depth_assembler
                } else {
                    &mut video_assembler
                };
                black_box(assembler.push(black_box(p)).is_some());
            }
        },
    ));
    match only {
        Some(only) if results.is_empty() => Err(BenchError::NoStageMatched {
            only: only.to_string(),
            stages: stage_names.into_inner(),
        }),
        _ => Ok(results),
    }
}
