//! `kinectd import fakenect|tum|nyu`: the datasets' options and the conversion's progress and report.

use std::path::PathBuf;

use clap::Subcommand;

use crate::calib::cli::load_calibration;
use crate::console::{outln, print_warnings, progress_bar, CliResult};
use crate::errors::Outcome;
use crate::record::cli::print_recording_report;
use crate::record::writer::{ProductChoice, RecordedProducts};
use crate::source::FrameSource;

#[derive(Subcommand)]
pub enum ImportCommand {
    /// A TUM RGB-D benchmark sequence folder (rgb.txt, depth.txt, rgb/, depth/,
    /// optionally groundtruth.txt).
    ///
    /// Depth (16-bit PNG, 5000 per metre, pre-registered to RGB) is paired with RGB as TUM's
    /// associate.py pairs them: closest first, under 20 ms apart, each image used once; the
    /// import counts what stays unpaired. Ground-truth poses become
    /// world → RGB camera transforms. Without --calib, the published intrinsics of the
    /// sequence's camera apply: --camera, else the camera the folder's own name names
    /// (rgbd_dataset_freiburg2_desk, or a fr1/fr2/fr3 word), else ROS's default (said so).
    /// Colour may be PNG or JPEG; accelerometer.txt, when present, goes on the motor channel.
    Tum(TumImportArgs),
    /// NYU Depth V2 raw dumps: fakenect-style folders (INDEX.txt, d-*.pgm raw disparity,
    /// r-*.ppm RGB, a-*.dump) or folders of .pgm/.ppm pairs.
    ///
    /// Without --calib, the NYU toolbox calibration applies (intrinsics, extrinsics and
    /// z = 351.3 / (1092.5 − d)).
    Nyu(ImportArgs),
    /// A libfreenect fakenect folder (INDEX.txt, d-*.pgm, r-*.ppm, a-*.dump), as
    /// fakenect-record writes it. Without --calib, the folder's own calibration applies:
    /// its calibration.toml (kinectd's export writes one when the recording's calibration
    /// is not a device's), else the device's factory calibration in its device.json, else
    /// the Kinect v1 default; the import names which.
    Fakenect(ImportArgs),
}

#[derive(clap::Args)]
pub struct ImportArgs {
    /// The dataset folder.
    pub dir: PathBuf,
    /// The recording to write; it takes this name when the import is complete.
    #[arg(short, long, value_name = "OUT.mcap")]
    pub output: PathBuf,
    /// Replace OUT.mcap if it exists.
    #[arg(long)]
    pub force: bool,
    /// The data's calibration: kinectd TOML, OpenCV YAML, or ROS camera_info. Repeatable.
    #[arg(long = "calib", value_name = "FILE")]
    pub calib: Vec<PathBuf>,
    /// Processed products to record beside the raw frames (`all`: images and the cloud,
    /// every 4th row and column, so that Foxglove shows depth, colour and points).
    #[arg(long, value_enum, default_value_t = ProductChoice::Raw)]
    pub products: ProductChoice,
}

#[derive(clap::Args)]
pub struct TumImportArgs {
    #[command(flatten)]
    pub common: ImportArgs,
    /// The camera the sequence was recorded with, when its folder name does not say.
    #[arg(long, value_enum, value_name = "CAMERA")]
    pub camera: Option<crate::source::tum::TumCamera>,
}

pub fn import(cmd: ImportCommand) -> CliResult {
    use crate::import::TimedTransform;
    // Ctrl-C ends the import without leaving a half-written recording.
    let stop = crate::stop::StopSignal::on_termination_signals()?;
    let (kind, args, camera) = match cmd {
        ImportCommand::Tum(a) => ("tum", a.common, a.camera),
        ImportCommand::Nyu(a) => ("nyu", a, None),
        ImportCommand::Fakenect(a) => ("fakenect", a, None),
    };
    let calibration = load_calibration(&args.calib)?;
    let mut transforms = Vec::new();
    let mut source: Box<dyn FrameSource> = match kind {
        "tum" => {
            let tum = crate::source::tum::TumSource::open(&args.dir, calibration, camera)?;
            for pose in tum.ground_truth() {
                transforms.push(TimedTransform {
                    nanos: (pose.time * 1e6).round() as u64 * 1000,
                    parent: crate::channels::schema::FRAME_WORLD.to_string(),
                    child: crate::channels::schema::CameraFrames::default().rgb,
                    parent_from_child: pose.world_from_camera,
                });
            }
            Box::new(tum)
        }
        "nyu" => Box::new(crate::source::nyu::NyuSource::open(&args.dir, calibration)?),
        _ => {
            if !args.dir.join("INDEX.txt").is_file() {
                return Err(format!(
                    "{}: not a fakenect folder (no INDEX.txt)",
                    args.dir.display()
                )
                .into());
            }
            Box::new(crate::source::fakenect::FakenectSource::open(
                &args.dir,
                calibration,
            )?)
        }
    };
    print_warnings(&source.warnings());
    let bar = progress_bar(None, "importing");
    let dataset = format!("{kind}:{}", args.dir.display());
    let mut inputs = vec![args.dir.clone()];
    inputs.extend(args.calib.iter().cloned());
    let report = crate::import::import(
        source.as_mut(),
        &dataset,
        crate::import::ImportTarget {
            out: &args.output,
            inputs: &inputs,
            force: args.force,
            products: RecordedProducts::chosen(args.products, 4),
        },
        &transforms,
        |n, _| {
            bar.set_position(n + 1);
            stop.progress()
        },
    )?;
    bar.finish_and_clear();
    outln!(
        "imported {} captures from {} into {} (calibration: {})",
        report.captures,
        args.dir.display(),
        args.output.display(),
        source.calibration().origin
    );
    print_recording_report(&report.recording);
    for line in source.statistics() {
        outln!("{line}");
    }
    outln!("skipped by the reader: {}", report.dropped.len());
    for reason in &report.dropped {
        outln!("  {reason}");
    }
    if report.captures == 0 {
        return Err(format!("{}: no depth frames to import", args.dir.display()).into());
    }
    Ok(Outcome::done(!report.dropped.is_empty()))
}
