//! `kinectd sim`: a scene (`scene/`) rendered as a Kinect v1 would see it and written out
//! with its exact ground truth, as a libfreenect fakenect folder or, through the recorder
//! and the same sim source `run` replays, as an MCAP recording.

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::calib::files;
use crate::fakenect::{FakenectError, FakenectWriter};
use crate::frame::events::TiltState;
use crate::output::{OutputError, OutputKind, PendingOutput};
use crate::process::demosaic::{demosaic_grbg, DemosaicMethod};
use crate::scene::render::{frame_times, Renderer, SimFrame};
use crate::scene::{scene_calibration, Scene, SceneError};
use crate::stop::Progress;

#[derive(Debug, Error)]
pub enum SimError {
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Output(#[from] FakenectError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Record(#[from] crate::record::writer::RecordError),
    #[error("{0}")]
    Source(String),
    #[error(transparent)]
    Destination(#[from] OutputError),
    #[error("interrupted: nothing was written (the output would have been incomplete)")]
    Interrupted,
}

/// What a simulation wrote.
#[derive(Debug)]
pub struct SimSummary {
    pub frames: u64,
    pub valid_depth_fraction: f64,
    pub output: PathBuf,
}

/// Renders `frames` frames of the scene at `scene_path` into `out`: a fakenect folder, plus
/// `groundtruth/` when `with_truth`. `progress` is called after each frame.
///
/// `out` is a new folder, or with `force` one an earlier simulation wrote; it takes its name
/// only when every frame is written.
pub fn simulate_to_fakenect(
    scene_path: &Path,
    frames: u64,
    out: &Path,
    force: bool,
    with_truth: bool,
    mut progress: impl FnMut(u64) -> Progress,
) -> Result<SimSummary, SimError> {
    let scene = Scene::load(scene_path)?;
    let calib = scene_calibration(&scene)?;
    let renderer = Renderer::new(&scene, &calib).map_err(SceneError::from)?;
    let pending = PendingOutput::plan(
        out,
        OutputKind::Folder,
        &scene_inputs(scene_path, &scene),
        force,
        Some(is_simulation_folder),
    )?;
    let mut writer = FakenectWriter::create(pending.path())?;
    let truth_dir = pending.path().join("groundtruth");
    if with_truth {
        fs::create_dir_all(&truth_dir).map_err(|source| SimError::Io {
            path: truth_dir.clone(),
            source,
        })?;
    }
    let write = |name: &str, parts: &[&[u8]]| -> Result<(), SimError> {
        if !with_truth {
            return Ok(());
        }
        let path = truth_dir.join(name);
        let mut f = fs::File::create(&path).map_err(|source| SimError::Io {
            path: path.clone(),
            source,
        })?;
        for p in parts {
            f.write_all(p).map_err(|source| SimError::Io {
                path: path.clone(),
                source,
            })?;
        }
        Ok(())
    };
    write("calibration.toml", &[files::to_toml(&calib).as_bytes()])?;
    let scene_text = toml::to_string(&scene).expect("a parsed scene serializes");
    write("scene.toml", &[scene_text.as_bytes()])?;

    let (w, h) = (640usize, 480usize);
    let mut index_toml = String::from(
        "# Ground truth of a kinectd simulation; see docs/scenes.md.\n\
         # true depth: PFM (metres, depth camera frame, NaN = no surface); labels: object index + 1\n",
    );
    let mut rgb = vec![0u8; w * h * 3];
    let mut valid = 0usize;
    for index in 0..frames {
        let frame: SimFrame = renderer.render(index);
        let (wall, depth_ts, rgb_ts) = frame_times(index, scene.sensor.fps);
        demosaic_grbg(&frame.bayer, w, h, DemosaicMethod::Bilinear, &mut rgb)
            .expect("640x480 buffers");
        writer.write_rgb(wall, rgb_ts, w, h, &rgb)?;
        writer.write_depth(wall + 0.001, depth_ts, w, h, &frame.raw_depth)?;
        let tilt = TiltState {
            accelerometer: frame.accelerometer,
            tilt_angle: 0,
            tilt_status: 0,
        };
        writer.write_tilt(wall + 0.002, depth_ts, &tilt)?;
        valid += frame.raw_depth.iter().filter(|&&r| r < 2047).count();

        let depth_name = format!("depth-{index:04}.pfm");
        write(&depth_name, &[&pfm(w, h, &frame.true_depth)])?;
        let label_name = format!("labels-{index:04}.pgm");
        write(
            &label_name,
            &[format!("P5 {w} {h} 255\n").as_bytes(), &frame.labels],
        )?;
        let bayer_name = format!("bayer-{index:04}.pgm");
        write(
            &bayer_name,
            &[format!("P5 {w} {h} 255\n").as_bytes(), &frame.bayer],
        )?;
        let rgb_name = format!("rgb-{index:04}.ppm");
        write(
            &rgb_name,
            &[format!("P6 {w} {h} 255\n").as_bytes(), &frame.rgb_truth],
        )?;
        index_toml.push_str(&format!(
            "\n[[frame]]\nindex = {index}\ndepth_timestamp = {depth_ts}\nrgb_timestamp = {rgb_ts}\n\
             true_depth = \"{depth_name}\"\nlabels = \"{label_name}\"\nbayer = \"{bayer_name}\"\nrgb = \"{rgb_name}\"\n"
        ));
        if progress(index + 1) == Progress::Stop {
            return Err(SimError::Interrupted);
        }
    }
    write("frames.toml", &[index_toml.as_bytes()])?;
    writer.finish()?;
    pending.commit()?;
    Ok(SimSummary {
        frames,
        valid_depth_fraction: valid as f64 / (frames.max(1) as f64 * (w * h) as f64),
        output: out.to_path_buf(),
    })
}

/// Renders `frames` frames of the scene into an MCAP recording: the raw channels as a live
/// Kinect would produce them, the true depth of every capture on `/groundtruth/depth`, and
/// the scene itself in the `kinectd` metadata record (key `scene_toml`).
pub fn simulate_to_mcap(
    scene_path: &Path,
    frames: u64,
    out: &Path,
    force: bool,
    products: crate::record::writer::RecordedProducts,
    mut progress: impl FnMut(u64) -> Progress,
) -> Result<SimSummary, SimError> {
    use crate::channels::header::RecordingHeader;
    use crate::record::writer::{Recorder, RecorderOptions};
    use crate::source::FrameSource;
    let scene = Scene::load(scene_path)?;
    let pending = PendingOutput::plan(
        out,
        OutputKind::File,
        &scene_inputs(scene_path, &scene),
        force,
        None,
    )?;
    let mut source = crate::source::sim::SimSource::open(scene_path, None, frames)?;
    let mut header = RecordingHeader::new(source.name(), source.calibration(), None);
    header.metadata.insert(
        "scene_toml".into(),
        toml::to_string(&scene).expect("a parsed scene serializes"),
    );
    let options = RecorderOptions {
        products,
        wait_for_disk: true,
        keep_if_dropped: false,
        ..RecorderOptions::default()
    };
    let mut recorder = Recorder::create(pending, &header, &options, true)?;
    let mut chain = crate::process::chain::ProductsPass::new(products.any(), source.calibration())
        .map_err(|e| SimError::Source(e.to_string()))?;
    let (mut count, mut valid) = (0u64, 0usize);
    let mut pixels = 0usize;
    let mut raw = vec![0u16; 640 * 480];
    while let Some(capture) = source
        .next_capture()
        .map_err(|e| SimError::Source(e.to_string()))?
    {
        // The capture's true depth and accelerometer reading come as side events.
        for event in source.side_events() {
            recorder.record_side_event(&event);
        }
        // Coverage as the sensor delivered it (the raw frame), not of the ground truth.
        crate::process::raw::unpack_11bit(&capture.depth.payload, &mut raw)
            .map_err(|e| SimError::Source(e.to_string()))?;
        valid += raw.iter().filter(|&&r| r < 2047).count();
        pixels += raw.len();
        chain.attach(&capture);
        recorder.record(&capture, Default::default());
        count += 1;
        if progress(count) == Progress::Stop {
            return Err(SimError::Interrupted);
        }
    }
    recorder.finish()?;
    Ok(SimSummary {
        frames: count,
        valid_depth_fraction: valid as f64 / pixels.max(1) as f64,
        output: out.to_path_buf(),
    })
}

/// The files a simulation reads: the scene and the calibration it names.
fn scene_inputs(scene_path: &Path, scene: &Scene) -> Vec<PathBuf> {
    let mut inputs = vec![scene_path.to_path_buf()];
    inputs.extend(scene.sensor.calibration.clone());
    inputs
}

/// Whether a folder holds only what a simulation writes (so `--force` may replace it).
fn is_simulation_folder(dir: &Path) -> Result<(), String> {
    crate::fakenect::holds_only_a_recording(dir, Some("groundtruth"))
}

/// Portable Float Map, little-endian (negative scale), rows bottom to top as the format says.
pub fn pfm(width: usize, height: usize, values: &[f32]) -> Vec<u8> {
    let mut out = format!("Pf\n{width} {height}\n-1.0\n").into_bytes();
    for row in values.chunks_exact(width).rev().take(height) {
        for v in row {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}
