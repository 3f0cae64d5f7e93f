//! The `kinectd` command line: the commands and what each runs. Each command's options and
//! the code that runs it live beside the feature it drives (`daemon/cli.rs` for `run`,
//! `measure/cli.rs`, `record/cli.rs`, …; docs/ARCHITECTURE.md has the map).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use kinectd::bench::cli::BenchArgs;
use kinectd::calib::cli::CalibCommand;
use kinectd::client::cli::{CallArgs, ParamArgs, SubscribeArgs};
use kinectd::console::Usage;
use kinectd::daemon::cli::RunArgs;
use kinectd::errors::Outcome;
use kinectd::export::cli::ExportCommand;
use kinectd::import::cli::ImportCommand;
use kinectd::measure::cli::{AccuracyArgs, MeasureArgs};
use kinectd::sim::cli::SimArgs;
use kinectd::source::cli::{parse_tilt, HeadArgs};

/// Capture daemon for the Microsoft Kinect v1.
///
/// kinectd turns the Kinect's raw 11-bit disparity and Bayer colour into metric depth,
/// depth registered to the RGB camera, and coloured point clouds, using the device's
/// calibration or one you supply. Every command works without a Kinect: sources can be
/// libfreenect "fakenect" recordings or synthetic scenes with exact ground truth.
#[derive(Parser)]
#[command(
    name = "kinectd",
    version,
    propagate_version = true,
    max_term_width = 100
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The daemon: capture from a source, process, serve the live stream, record, report.
    ///
    /// Every capture is unpacked to metres (and filtered, with --filter); demosaicing,
    /// depth-to-RGB registration and the coloured point cloud run when the recording, a live
    /// subscriber, a measurement or --digest asks for them. The live stream (Foxglove
    /// WebSocket protocol, docs/stream.md) serves every channel, parameters and services. At
    /// the end kinectd prints how many captures it processed, how
    /// much of each frame held valid depth, the per-frame processing time, and every frame
    /// the source had to skip (with the reason). Exit status 0 when all went through, 3 when
    /// the source dropped frames, some were not processed or not recorded (each is listed),
    /// 1 on an error (a recording that could not be written among them).
    Run(Box<RunArgs>),
    /// Render a synthetic scene as a Kinect v1 would deliver it, with ground truth.
    ///
    /// Writes a libfreenect fakenect folder (INDEX.txt, d-*.pgm raw disparity, r-*.ppm
    /// demosaiced RGB, a-*.dump accelerometer) that libfreenect's fakenect can play, plus
    /// groundtruth/: the calibration used, the scene, and per frame the true depth (PFM,
    /// metres), object labels, the exact Bayer mosaic and RGB image. The scene format is in
    /// docs/scenes.md.
    Sim(SimArgs),
    /// Read, check and convert calibration files.
    #[command(subcommand)]
    Calib(CalibCommand),
    /// Describe a recording, or list the Kinects attached to this machine.
    ///
    /// With FILE.mcap: duration, channels with message counts and rates, depth and video
    /// frame rates (device clock), gaps and drops, the device and the calibration applied,
    /// and whether the file is finished or was cut off.
    ///
    /// Without a file: the attached Kinects (model, serial, bus and address, the camera's
    /// firmware version words). Says so when none is found or when one cannot be opened for
    /// lack of permission (on Linux, install udev/51-kinect.rules). Exit status 1 when no
    /// Kinect is found.
    Info {
        /// A kinectd MCAP recording.
        file: Option<PathBuf>,
        /// Print the description as JSON (of the recording, or an array of the attached
        /// Kinects).
        #[arg(long)]
        json: bool,
    },
    /// Rebuild a finished recording from one that was cut off (kill -9, power loss, full disk).
    ///
    /// Copies every message of every intact chunk, with channels, schemas and metadata, into
    /// a new file with a summary and indexes, and says how much it saved and why the input
    /// ended. Exit status 0 when something was saved.
    Recover {
        /// The damaged or unfinished recording.
        input: PathBuf,
        /// The recording to write (never the input).
        #[arg(short, long, value_name = "OUT.mcap")]
        output: PathBuf,
        /// Replace OUT.mcap if it exists.
        #[arg(long)]
        force: bool,
    },
    /// Turn a dataset into a kinectd recording (raw channels, calibration, metadata).
    #[command(subcommand)]
    Import(ImportCommand),
    /// Write a recording out in other formats.
    #[command(subcommand)]
    Export(ExportCommand),
    /// Tilt the Kinect's head to an angle in degrees relative to gravity (±31°), then print
    /// the motor state and the accelerometer.
    ///
    /// Models 1473 and Kinect for Windows drive the motor through their audio device, which
    /// needs its firmware (audios.bin, from an Xbox 360 system update; not shipped) uploaded
    /// first; kinectd looks for it in $LIBFREENECT_FIRMWARE_PATH, ., ~/.libfreenect,
    /// /usr/local/share/libfreenect and /usr/share/libfreenect.
    Tilt {
        /// Degrees, within ±31; negative tilts down.
        #[arg(allow_hyphen_values = true, value_parser = parse_tilt)]
        degrees: f64,
        #[command(flatten)]
        head: HeadArgs,
    },
    /// Set the LED (on 1473 / Kinect for Windows: off, green, red, blink-green).
    Led {
        #[arg(value_enum)]
        mode: kinectd::usb::motor::LedMode,
        #[command(flatten)]
        head: HeadArgs,
    },
    /// Time each per-frame stage on 640x480 frames and print medians.
    ///
    /// Stages: unpack 11-bit, raw → metres lookup, both demosaic methods, registration,
    /// colouring, point cloud, and the whole chain. Output lines use the same RESULT format
    /// as the peer benchmark scripts, so figures can be compared in one run.
    Bench(BenchArgs),
    /// Subscribe to a running kinectd's live stream and print what arrives.
    ///
    /// Connects with the Foxglove WebSocket protocol (what `kinectd run` serves), subscribes
    /// to each --topic (default /kinect/status) and prints one line per message: JSON
    /// channels (status, motor) as they are, Foxglove messages (images, clouds, calibration)
    /// summarised. --save writes every message received, with the schemas the server
    /// advertised, as MCAP; Ctrl-C finishes the file. Exit status 1 when the server cannot be
    /// reached, offers no such topic, or closes before --count messages.
    Subscribe(SubscribeArgs),
    /// Call a service of a running kinectd: record, tilt, set the LED, measure.
    ///
    /// Services: /kinectd/start_recording [{"name": "take.mcap", "products": "raw|images|all"}]
    /// records into the daemon's --record-dir (a timestamped name when none is given);
    /// /kinectd/stop_recording finishes it; /kinectd/set_tilt {"degrees": -31..31};
    /// /kinectd/set_led {"mode": "off|green|red|yellow|blink-green|blink-red-yellow"};
    /// /kinectd/measure {"polygons": [[[u, v], …]]} (with "image": "rgb" for RGB-image
    /// pixels), {"planes": 1..16} or {"boxes": true}, each with an optional "threshold_mm",
    /// measures the next capture (as `kinectd measure --json`) and publishes it on
    /// /kinect/measurements.
    /// Prints the JSON answer; exit status 1 with the reason when the daemon refuses (already
    /// recording, a recording has no motor, …) or cannot be reached.
    Call(CallArgs),
    /// Read or set a running kinectd's parameters: JPEG quality, cloud decimation, filters.
    ///
    /// Parameters: /kinectd/jpeg_quality (1–100, of /kinect/rgb/compressed),
    /// /kinectd/points_decimation (1–16, every n-th row and column in
    /// /kinect/points/decimated), /kinectd/filters (the depth filters, as --filter writes
    /// them, space-separated; "" for none; docs/filters.md). With no NAME prints them all,
    /// with NAME that one, with NAME VALUE sets it (VALUE as JSON when it reads as JSON, else
    /// as text) and prints the value it then has, as one JSON object. Exit status 1 with the
    /// daemon's reason when it refuses the value, or when it cannot be reached.
    Param(ParamArgs),
    /// Measure objects and surfaces in a recording: polygons' real size, planes, boxes.
    ///
    /// Replays FILE.mcap through the chain (its own calibration) and measures the frame asked
    /// for (--frame N counting from 0, --time SECONDS from the first capture, or --frame all):
    /// each --polygon "u,v u,v u,v …" drawn on the depth image (pixel coordinates, vertices in
    /// order) gets the plane of its points (RANSAC, then least squares), its vertices on that
    /// plane, edges, diagonals, perimeter, area and centroid in metres, each with a 1σ, and
    /// for several polygons the angles between their planes and each centroid's distance to
    /// the others' planes; --planes finds the dominant planes and the angles between them;
    /// --boxes dimensions the boxes standing on the largest plane. A
    /// polygon that cannot be measured (a vertex more than 10 % of the image off its edge, too
    /// few valid points, not flat, a grazing view) says why instead of giving numbers; a
    /// vertex off the image within that margin is extrapolated on the plane, with a wider σ. --json prints one object per frame
    /// (docs/measure.md). Exit status 1 when the frame is not in the recording, 3 when a
    /// polygon or --points could not be measured.
    Measure(MeasureArgs),
    /// How accurate the measurements are, against exact ground truth.
    ///
    /// Renders synthetic scenes whose geometry is known exactly (rectangles of three sizes at
    /// 0.6–3.5 m, frontal and turned up to 60°; two-wall corners of 60°, 90° and 120°; boxes
    /// of three sizes on a floor at 1–3 m, square and turned 30°), sends every frame through
    /// the chain and every method `kinectd measure` has (3D polygon, per-pixel footprint,
    /// surface area, planes, boxes), and prints a Markdown report (docs/ACCURACY.md is one):
    /// error tables per method, distance and angle, the targets and whether they are met, and
    /// how often each stated 1σ covers the true error (judged on 100 samples or more). A full
    /// run takes about 18 s of processor time and --quick, a reduced grid of 14 cases, about
    /// 2 s, shared among the worker threads (measured on a two-core x86-64 machine). Exit
    /// status 3 when a target is missed.
    Accuracy(AccuracyArgs),
}

fn main() -> ExitCode {
    kinectd::pool::return_large_buffers_to_the_system();
    // RUST_LOG=kinectd=trace shows every camera command and reply; warnings by default.
    init_logging();
    let cli = match parse_command_line() {
        Ok(cli) => cli,
        Err(e) => {
            eprintln!("kinectd: error: {e}");
            return Outcome::Usage.into();
        }
    };
    let result = match cli.command {
        Command::Run(args) => kinectd::daemon::cli::run(*args),
        Command::Sim(args) => kinectd::sim::cli::sim(args),
        Command::Calib(CalibCommand::Show { files }) => kinectd::calib::cli::calib_show(&files),
        Command::Calib(CalibCommand::Convert {
            files,
            output,
            force,
        }) => kinectd::calib::cli::calib_convert(&files, &output, force),
        Command::Bench(args) => kinectd::bench::cli::bench(args),
        Command::Subscribe(args) => kinectd::client::cli::subscribe(args),
        Command::Call(args) => kinectd::client::cli::call(args),
        Command::Param(args) => kinectd::client::cli::param(args),
        Command::Measure(args) => kinectd::measure::cli::measure(args),
        Command::Accuracy(args) => kinectd::measure::cli::accuracy(args),
        Command::Info { file: None, json } => kinectd::source::cli::info(json),
        Command::Info {
            file: Some(file),
            json,
        } => kinectd::record::cli::info_recording(&file, json),
        Command::Recover {
            input,
            output,
            force,
        } => kinectd::record::cli::recover(&input, &output, force),
        Command::Import(cmd) => kinectd::import::cli::import(cmd),
        Command::Export(cmd) => kinectd::export::cli::export(cmd),
        Command::Tilt { degrees, head: h } => kinectd::source::cli::head(&h, Some(degrees), None),
        Command::Led { mode, head: h } => kinectd::source::cli::head(&h, None, Some(mode)),
    };
    match result {
        Ok(outcome) => outcome.into(),
        Err(e) => {
            eprintln!(
                "kinectd: error: {}",
                kinectd::errors::full_message(e.as_ref())
            );
            // Options that do not go together are usage errors, like clap's own.
            match e.is::<Usage>() {
                true => Outcome::Usage.into(),
                false => Outcome::Failed.into(),
            }
        }
    }
}

/// Logs on standard error through `tracing`, warnings by default; `RUST_LOG` tunes them
/// (`RUST_LOG=kinectd=debug` adds each capture's stage spans with their times).
fn init_logging() {
    use tracing_subscriber::fmt::format::FmtSpan;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_span_events(FmtSpan::CLOSE)
        .with_writer(std::io::stderr)
        // Colours for a person at a terminal; a log file or a pipe gets plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

/// The command line, with a `run --config FILE`'s options before the command line's own
/// (so the command line overrides them: the last of a repeated option wins).
fn parse_command_line() -> Result<Cli, kinectd::config::ConfigError> {
    use clap::{CommandFactory, FromArgMatches};
    let command = Cli::command().mut_subcommand("run", |run| run.args_override_self(true));
    let mut args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    if let Some(path) = kinectd::config::config_path(&args) {
        let run = command
            .find_subcommand("run")
            .expect("kinectd has a run command");
        let from_file = kinectd::config::run_arguments(&path, run)?;
        let from_file = kinectd::config::without_replaced(from_file, &args);
        args.splice(2..2, from_file);
    }
    let matches = command.get_matches_from(args);
    Ok(Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit()))
}
