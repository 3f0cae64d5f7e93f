//! The `kinectd` command line.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use kinectd::calib::files;
use kinectd::process::demosaic::DemosaicMethod;
use kinectd::record::writer::{ChunkCompression, RecordedProducts, RecorderOptions};
use kinectd::source::replay::{ReplayOptions, ReplayRate, ReplaySource};
use kinectd::source::{self, FrameSource};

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
    /// polygon could not be measured.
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

#[derive(clap::Args)]
struct AccuracyArgs {
    /// Write the report here instead of printing it (an existing file only with --force).
    #[arg(long, value_name = "FILE.md")]
    out: Option<PathBuf>,
    /// Replace an existing --out file.
    #[arg(long, requires = "out")]
    force: bool,
    /// Frames (independent sensor noise) per case.
    #[arg(long, value_name = "N", default_value_t = kinectd::measure::accuracy::DEFAULT_FRAMES, value_parser = clap::value_parser!(u64).range(1..=100))]
    frames: u64,
    /// A reduced grid: one size of each kind; rectangles and corners at 1, 2 and 3.5 m turned
    /// 0, 30 and 45°, boxes at 1.5 and 2.5 m turned 30°.
    #[arg(long)]
    quick: bool,
    /// Worker threads; the machine's cores by default.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=64))]
    threads: Option<u64>,
}

#[derive(clap::Args)]
struct MeasureArgs {
    /// The recording.
    file: PathBuf,
    /// The capture to measure, counting from 0, or `all`.
    #[arg(long, value_name = "N|all", conflicts_with = "time")]
    frame: Option<String>,
    /// Measure the first capture at or after this many seconds from the first one.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    time: Option<Duration>,
    /// A polygon, "u,v u,v u,v …" in pixels of the depth image (or of --image). Repeatable.
    #[arg(long = "polygon", value_name = "\"u,v u,v u,v …\"", value_parser = parse_polygon_arg, allow_hyphen_values = true)]
    polygons: Vec<PolygonArg>,
    /// The image the polygons are drawn on: depth, or rgb (carried onto the depth image
    /// through the plane the RGB camera sees inside each).
    #[arg(long, value_enum, value_name = "depth|rgb")]
    image: Option<PolygonImageArg>,
    /// Find the dominant planes instead.
    #[arg(long, conflicts_with = "polygons")]
    planes: bool,
    /// Find the support plane (the largest: a floor, a table) and dimension the boxes
    /// standing on it: length × width on the plane, height above it, centre and yaw.
    #[arg(long, conflicts_with_all = ["polygons", "planes"])]
    boxes: bool,
    /// With --planes: at most this many (1–16).
    #[arg(long, value_name = "N", default_value_t = 4, requires = "planes", value_parser = clap::value_parser!(u64).range(1..=16))]
    max_planes: u64,
    /// A point within this distance of a plane belongs to it.
    #[arg(long, value_name = "MM", default_value_t = 15.0)]
    threshold_mm: f64,
    /// The pose of camera_link in base_link (as `kinectd run --camera-pose`): centroids are
    /// also given in the robot's frame.
    #[arg(long, value_name = "X,Y,Z,ROLL,PITCH,YAW", value_parser = parse_pose, allow_hyphen_values = true)]
    camera_pose: Option<nalgebra::Isometry3<f64>>,
    /// One JSON object per frame.
    #[arg(long)]
    json: bool,
}

#[derive(Clone)]
struct PolygonArg(Vec<(f64, f64)>);

#[derive(Clone, Copy, ValueEnum)]
enum PolygonImageArg {
    Depth,
    Rgb,
}

impl From<PolygonImageArg> for kinectd::measure::command::PolygonImage {
    fn from(a: PolygonImageArg) -> Self {
        match a {
            PolygonImageArg::Depth => kinectd::measure::command::PolygonImage::Depth,
            PolygonImageArg::Rgb => kinectd::measure::command::PolygonImage::Rgb,
        }
    }
}

fn parse_every(text: &str) -> Result<u64, String> {
    match text.parse::<u64>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "`{text}` is not a number of captures: a whole number, 1 or more"
        )),
    }
}

fn parse_threshold_mm(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(mm) if mm.is_finite() && mm > 0.0 && mm <= 1000.0 => Ok(mm),
        _ => Err(format!(
            "`{text}` is not a threshold: a number of millimetres, 0 < MM ≤ 1000"
        )),
    }
}

fn parse_polygon_arg(text: &str) -> Result<PolygonArg, String> {
    kinectd::measure::command::parse_polygon(text).map(PolygonArg)
}

#[derive(clap::Args)]
struct CallArgs {
    /// The service, e.g. /kinectd/start_recording.
    service: String,
    /// The request as JSON (`{}` when left out).
    #[arg(default_value = "{}")]
    request: String,
    /// The server, ws://HOST:PORT.
    #[arg(long, default_value = kinectd::stream::client::DEFAULT_URL)]
    url: String,
    /// Call it as a Zenoh query instead, on PREFIX/ID/@srv/NAME (needs a kinectd built with
    /// `--features zenoh`), with --zenoh-connect, --zenoh-mode … as `run` takes them.
    #[arg(hide = NO_ZENOH, long, requires = "zenoh_id", conflicts_with = "url")]
    zenoh: bool,
    /// With --zenoh: the Kinect's key chunk (its serial, or the daemon's --zenoh-id).
    #[arg(hide = NO_ZENOH, long = "zenoh-id", value_name = "ID", value_parser = parse_key_id, requires = "zenoh")]
    zenoh_id: Option<String>,
    #[command(flatten)]
    zenoh_session: ZenohSessionArgs,
}

#[derive(clap::Args)]
struct ParamArgs {
    /// The parameter, e.g. /kinectd/points_decimation (all of them when left out).
    name: Option<String>,
    /// The value to set it to.
    value: Option<String>,
    /// The server, ws://HOST:PORT.
    #[arg(long, default_value = kinectd::stream::client::DEFAULT_URL)]
    url: String,
}

#[derive(clap::Args)]
struct SubscribeArgs {
    /// The server, ws://HOST:PORT.
    #[arg(default_value = kinectd::stream::client::DEFAULT_URL)]
    url: String,
    /// Subscribe on Zenoh instead (needs a kinectd built with `--features zenoh`): to the
    /// --key expressions, with --zenoh-connect, --zenoh-mode … as `run` takes them. Latched
    /// messages (calibration, camera info, transforms) are asked for at once; a gap in a
    /// key's sequence numbers is printed as it is seen, and counted at the end.
    #[arg(hide = NO_ZENOH, long, conflicts_with_all = ["topics", "save"])]
    zenoh: bool,
    /// A Zenoh key expression to subscribe to, e.g. kinect/*/points/decimated or kinect/**
    /// (every key of every Kinect: every product is then computed). Repeatable; default
    /// PREFIX/*/status.
    #[arg(hide = NO_ZENOH, long = "key", value_name = "KEYEXPR", requires = "zenoh")]
    keys: Vec<String>,
    #[command(flatten)]
    zenoh_session: ZenohSessionArgs,
    /// A topic to subscribe to (exactly as advertised, e.g. /kinect/points). Repeatable.
    #[arg(long = "topic", value_name = "TOPIC")]
    topics: Vec<String>,
    /// Stop after N messages. Latched channels (camera info, calibration, transforms) send
    /// what they hold once: when they are all that is subscribed to and have sent it, a count
    /// beyond it ends the subscription with an error saying so.
    #[arg(long, value_name = "N", value_parser = parse_count)]
    count: Option<u64>,
    /// End after SECONDS, whatever has arrived (an error if --count was not reached).
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    timeout: Option<Duration>,
    /// One JSON object per line: topic, log_time_ns, schema, bytes, message.
    #[arg(long)]
    json: bool,
    /// Save what arrives as MCAP.
    #[arg(long, value_name = "OUT.mcap")]
    save: Option<PathBuf>,
    /// Replace the --save file if it exists.
    #[arg(long, requires = "save")]
    force: bool,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Read options from this TOML file first (config/kinectd.toml documents every key);
    /// options on the command line override the file's, repeatable ones add to them (but
    /// --source, --camera-name and --camera-pose, given per source, replace the file's).
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Where frames come from: a kinectd MCAP recording (.mcap), a fakenect folder (with
    /// INDEX.txt), a scene file (.toml), `emulated[:SCENE.toml]` (the USB driver against an
    /// emulated Kinect rendering the scene) or `live[:SERIAL|INDEX]` (a Kinect on USB).
    /// Repeat it for several Kinects (or give `live:all` for every one connected): each
    /// Kinect's channels go under /kinect/ID (ID its serial), its frames are kinect_ID_*
    /// and --record writes one file per Kinect, OUT-ID.mcap.
    #[arg(long, value_name = "SOURCE", required = true)]
    source: Vec<PathBuf>,
    /// Calibration file(s) to use instead of the source's own or the Kinect v1 default:
    /// kinectd TOML, OpenCV YAML, or ROS camera_info (one per camera). Repeatable.
    #[arg(long = "calib", value_name = "FILE")]
    calib: Vec<PathBuf>,
    /// Stop after N captures. Without it a Kinect (live or emulated) or a scene streams until
    /// stopped (Ctrl-C, SIGTERM); recordings and folders play to their end (--loop repeats).
    #[arg(long, value_name = "N", value_parser = parse_frames)]
    frames: Option<u64>,
    /// Demosaicing method for Bayer video.
    #[arg(long, value_enum, default_value_t = Demosaic::Mhc)]
    demosaic: Demosaic,
    /// A depth filter, NAME[:KEY=VALUE,...]; repeat it for several, applied in the order
    /// given to metric depth before registration (so to depth, registered depth and clouds;
    /// raw frames stay as sent). decimation[:block=2], median3, mean3,
    /// spatial[:alpha=0.5,delta=8,iterations=2], temporal[:alpha=0.4,delta=8,persistence=0],
    /// hole-fill[:min=3]. None by default; clients change them live (/kinectd/filters).
    /// docs/filters.md describes each.
    #[arg(long = "filter", value_name = "FILTER", value_parser = parse_filter)]
    filters: Vec<kinectd::process::filter::FilterSpec>,
    /// Measure this polygon on the depth image (or the RGB image with --measure-image rgb;
    /// "u,v u,v u,v …" in pixels) on every captured frame (see --measure-every) and
    /// publish it live on /kinect/measurements with
    /// its outline on /kinect/measurements/markers, recorded too. Repeatable: the polygons
    /// are measured together (angles and distances between them). docs/measure.md.
    #[arg(long = "measure-polygon", value_name = "\"u,v u,v u,v …\"", value_parser = parse_polygon_arg, allow_hyphen_values = true)]
    measure_polygons: Vec<PolygonArg>,
    /// The image --measure-polygon's pixels are on: depth (the default), or rgb.
    #[arg(long, value_enum, value_name = "depth|rgb")]
    measure_image: Option<PolygonImageArg>,
    /// Find up to N (1–16) dominant planes on every measured frame, published as above.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=16))]
    measure_planes: Option<u64>,
    /// Dimension the boxes standing on the support plane on every measured frame.
    #[arg(long)]
    measure_boxes: bool,
    /// Measure only every N-th capture (planes cost about 3 ms a frame, boxes 10 ms).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = parse_every)]
    measure_every: u64,
    /// The plane inlier threshold of live measurements.
    #[arg(long, value_name = "MM", default_value_t = 15.0, value_parser = parse_threshold_mm)]
    measure_threshold_mm: f64,
    /// Record to this MCAP file: raw frames, calibration, status, and the products chosen
    /// with --record-products. Ctrl-C (SIGINT) or SIGTERM finishes the file properly.
    #[arg(long, value_name = "OUT.mcap")]
    record: Option<PathBuf>,
    /// Record a ROS 2 bag too (or instead): an MCAP file of CDR-encoded sensor_msgs (depth,
    /// registered depth and colour Images, both CameraInfos, the coloured PointCloud2) and
    /// the camera's frames on /tf_static, which `ros2 bag play` reads (docs/ros2.md). A
    /// capture the disk is too slow for is dropped from it and counted. Several Kinects:
    /// BAG-ID.mcap each.
    #[arg(long, value_name = "BAG.mcap")]
    record_ros2: Option<PathBuf>,
    /// Replace the --record (and --record-ros2) file if it exists (never one of the run's
    /// inputs).
    #[arg(long)]
    force: bool,
    /// What to do when the recording cannot be written (a full disk, a failing drive): stop
    /// the run, or go on processing without recording. Either way it is reported at once.
    /// Default: continue while the run serves a live stream or Zenoh (a full disk ends a
    /// recording, never the daemon), stop otherwise. A recording a client started never
    /// stops the run.
    #[arg(long, value_enum, value_name = "POLICY")]
    on_record_error: Option<OnRecordError>,
    /// Keep MB megabytes free on a recording's disk: no recording (--record, or one a
    /// client starts) begins with less free, and one that brings the disk below it records
    /// no more captures, its file finished whole, handled as --on-record-error says. 0
    /// keeps nothing free.
    #[arg(long, value_name = "MB", default_value_t = 256)]
    record_min_free: u64,
    /// Split the --record recording into files of about MB megabytes: OUT.mcap is written
    /// as OUT-0001.mcap, OUT-0002.mcap, … (numbers go on after those already there), each
    /// finished whole when the next begins.
    #[arg(long, value_name = "MB", value_parser = clap::value_parser!(u64).range(1..))]
    record_segment_size: Option<u64>,
    /// Split the --record recording into files of SECONDS of log time each, as
    /// --record-segment-size does (with both, whichever comes first).
    #[arg(long, value_name = "SECONDS", value_parser = clap::value_parser!(u64).range(1..))]
    record_segment_seconds: Option<u64>,
    /// Keep only the newest N finished segments of the --record recording, removing older
    /// ones as new ones finish (an always-on recording then holds a bounded share of the
    /// disk). Needs --record-segment-size or --record-segment-seconds.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    record_keep: Option<u64>,
    /// Processed products to record beside the raw frames (also in recordings that clients
    /// start).
    #[arg(long, value_enum, default_value_t = Products::Raw)]
    record_products: Products,
    /// Keep every N-th row and column of the recorded point cloud.
    #[arg(long, value_name = "N", default_value_t = 4)]
    cloud_decimation: usize,
    /// The depth camera's pose on the robot: X,Y,Z in metres and ROLL,PITCH,YAW in degrees
    /// (ROS fixed-axis convention) of `camera_link` (the camera's body frame: x forward,
    /// y left, z up; the optical frames hang under it) in `base_link`. Published and recorded
    /// as a base_link → camera_link transform on /tf.
    #[arg(long, value_name = "X,Y,Z,ROLL,PITCH,YAW", value_parser = parse_pose, allow_hyphen_values = true)]
    camera_pose: Vec<nalgebra::Isometry3<f64>>,
    /// The camera's name in frame ids, as ROS drivers take it: NAME_link,
    /// NAME_depth_optical_frame and NAME_rgb_optical_frame (a letter, then letters, digits
    /// and underscores). Give each Kinect of a robot its own. Default: the name a replayed
    /// recording was made with, otherwise `camera`.
    #[arg(long, value_name = "NAME", value_parser = parse_camera_name)]
    camera_name: Vec<kinectd::record::schema::CameraFrames>,
    /// Chunk compression of the recording.
    #[arg(long, value_enum, default_value_t = Compression::Zstd)]
    compression: Compression,
    /// Captures that may wait for the disk; when more are behind, new ones are not recorded
    /// (counted and reported).
    #[arg(long, value_name = "N", default_value_t = 30)]
    queue: usize,
    /// The folder where recordings that live clients start go (the /kinectd/start_recording
    /// service; a client names only the file, never a path, and never replaces one), created
    /// if missing and printed at the start. Default: $STATE_DIRECTORY under systemd, else
    /// $XDG_DATA_HOME/kinectd/recordings, else ~/.local/share/kinectd/recordings.
    #[arg(long, value_name = "DIR")]
    record_dir: Option<PathBuf>,
    /// Replay pace for recordings: a multiple of the recorded rate (1.0 = as recorded) or
    /// `max` (as fast as the pipeline runs).
    #[arg(long, value_name = "RATE", default_value = "1.0", value_parser = parse_rate)]
    rate: ReplayRate,
    /// Replay the recording again from the start when it ends (stop with --frames or Ctrl-C).
    #[arg(long = "loop")]
    looped: bool,
    /// Start the replay this many seconds after the recording's first message.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    start: Option<Duration>,
    /// End the replay this many seconds after the recording's first message.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    end: Option<Duration>,
    /// Wait for Enter on standard input before each capture.
    #[arg(long)]
    step: bool,
    /// Print a digest of every processed output (depth, registered depth, RGB, cloud), to
    /// compare runs bit for bit.
    #[arg(long)]
    digest: bool,
    /// What the Kinect (live or emulated) streams as depth: packed11 as the sensor sends it;
    /// unpacked11, one u16 per pixel unpacked on the host; packed10 / unpacked10, 10-bit
    /// disparity (recorded raw, not converted to metres: no published model relates it to
    /// distance); off (no depth, for --video-mode ir-1280x1024: video frames are recorded).
    #[arg(long, value_enum, value_name = "MODE", default_value_t = DepthModeArg::Packed11)]
    depth_mode: DepthModeArg,
    /// What the Kinect streams as video: bayer (640x480, 30 fps); bayer-1280x1024 (asked at
    /// 15 fps, about 10 delivered; registered with the RGB camera scaled ×2); uyvy (640x480
    /// YUV 4:2:2, 15 fps); ir (640x488 10-bit, 30 fps; colours nothing); ir-1280x1024 (needs
    /// --depth-mode off); off.
    #[arg(long, value_enum, value_name = "MODE", default_value_t = VideoModeArg::Bayer)]
    video_mode: VideoModeArg,
    /// Serve the live stream (Foxglove WebSocket protocol) on HOST:PORT; port 0 picks a free
    /// port, printed at the start. Anything but a loopback address lets other machines
    /// connect: give it only on a network you trust.
    #[arg(long, value_name = "HOST:PORT", default_value = kinectd::stream::server::DEFAULT_LISTEN)]
    listen: std::net::SocketAddr,
    /// Serve no live stream (whatever --listen, or a config file's `listen`, says).
    #[arg(long)]
    no_listen: bool,
    /// Keep the live stream's token in FILE (mode 0600; made when it does not exist), so it
    /// stays the same across restarts. Without it kinectd makes a new token at every start
    /// and writes it to $XDG_RUNTIME_DIR/kinectd/port-PORT.token (the service's
    /// $RUNTIME_DIRECTORY, else /tmp/kinectd-UID, made private). Control (service calls,
    /// parameter changes) needs the token; subscribing needs it too on an address other
    /// machines reach (docs/stream.md, "Access").
    #[arg(long, value_name = "FILE", conflicts_with = "no_auth")]
    token_file: Option<PathBuf>,
    /// No client controls this kinectd: service calls and parameter changes are refused.
    #[arg(long, conflicts_with = "no_auth")]
    read_only: bool,
    /// Any client controls this kinectd without the token (and, on an address other
    /// machines reach, watches without it): only where every client is trusted.
    #[arg(long)]
    no_auth: bool,
    /// Let web pages of ORIGIN (scheme://host[:port], or * for any) open the live stream,
    /// besides the daemon's own, Foxglove's and Lichtblick's. Repeatable.
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    allow_origin: Vec<String>,
    /// Serve at most N connections at once (handshakes included); more are refused with
    /// HTTP 503. Never so many that fewer than 64 file descriptors would stay for kinectd's
    /// own files under its limit (ulimit -n).
    #[arg(long, value_name = "N", default_value_t = kinectd::stream::server::DEFAULT_MAX_CLIENTS as u16, value_parser = clap::value_parser!(u16).range(1..=4096))]
    max_clients: u16,
    /// Close a live client that subscribes to nothing and sends nothing for SECONDS (0:
    /// never), so idle connections cannot pile up; a subscriber that only reads is never
    /// idle.
    #[arg(long, value_name = "SECONDS", default_value_t = kinectd::stream::server::DEFAULT_IDLE_TIMEOUT.as_secs())]
    idle_timeout: u64,
    /// JPEG quality (1-100) of the live /kinect/rgb/compressed channel.
    #[arg(long, value_name = "Q", default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg_quality: u8,
    /// How the live stream (WebSocket and Zenoh) encodes its images, camera infos, clouds
    /// and transforms: foxglove (Foxglove's protobuf schemas, as recordings hold them) or
    /// ros2 (sensor_msgs/Image, CompressedImage, CameraInfo, PointCloud2 and
    /// tf2_msgs/TFMessage, CDR with ros2msg schemas, the transforms on /tf_static; for ROS 2
    /// tools and Foxglove's ROS panels). Raw frames, calibration, status, motor and
    /// measurements are the same in both (docs/ros2.md).
    #[arg(long, value_enum, value_name = "FORMAT", default_value_t = StreamFormatArg::Foxglove)]
    stream_format: StreamFormatArg,
    /// Publish every channel on Zenoh too (docs/multihost.md; needs a kinectd built with
    /// `--features zenoh`): under PREFIX/ID/… (ID the Kinect's serial), calibration and
    /// transforms answered to late joiners, the services as queries on PREFIX/ID/@srv/NAME.
    #[arg(hide = NO_ZENOH, long)]
    zenoh: bool,
    /// The last chunk of a Kinect's Zenoh keys instead of its serial (letters, digits, - and
    /// _). Repeatable: one per source.
    #[arg(hide = NO_ZENOH, long = "zenoh-id", value_name = "ID", value_parser = parse_key_id, requires = "zenoh")]
    zenoh_id: Vec<String>,
    /// The ROS domain id of the topics that --zenoh with --stream-format ros2 publishes for
    /// ROS 2 nodes using rmw_zenoh (0-232; default: $ROS_DOMAIN_ID, else 0).
    #[arg(hide = NO_ZENOH, long = "ros-domain-id", value_name = "N", value_parser = clap::value_parser!(u32).range(0..=232))]
    ros_domain_id: Option<u32>,
    #[command(flatten)]
    zenoh_session: ZenohSessionArgs,
    #[command(flatten)]
    emulator: EmulatorArgs,
}

/// A build without the `zenoh` feature keeps its Zenoh options out of `--help` (they are
/// still parsed, so using one says the build lacks Zenoh rather than that it is unknown).
const NO_ZENOH: bool = cfg!(not(feature = "zenoh"));

/// How a Zenoh session joins the network (`run --zenoh`, `subscribe --zenoh`).
#[derive(clap::Args)]
struct ZenohSessionArgs {
    /// Zenoh: peer (talks to other peers directly, found by multicast scouting or
    /// --zenoh-connect, and to routers) or client (through the router or peer given by
    /// --zenoh-connect).
    #[arg(hide = NO_ZENOH, long = "zenoh-mode", value_enum, value_name = "MODE", default_value_t = ZenohModeArg::Peer)]
    zenoh_mode: ZenohModeArg,
    /// Zenoh: connect to this endpoint, tcp/HOST:PORT (retried until it answers, and again
    /// whenever the link is lost). Repeatable.
    #[arg(hide = NO_ZENOH, long = "zenoh-connect", value_name = "ENDPOINT")]
    zenoh_connect: Vec<String>,
    /// Zenoh: listen on this endpoint, tcp/HOST:PORT (a peer listens on a free port of every
    /// interface when none is given). Repeatable.
    #[arg(hide = NO_ZENOH, long = "zenoh-listen", value_name = "ENDPOINT")]
    zenoh_listen: Vec<String>,
    /// Zenoh: no multicast scouting (peers are found through --zenoh-connect only).
    #[arg(hide = NO_ZENOH, long = "zenoh-no-multicast")]
    zenoh_no_multicast: bool,
    /// Zenoh: the first chunk(s) of every key.
    #[arg(hide = NO_ZENOH, long = "zenoh-prefix", value_name = "PREFIX", default_value = kinectd::pubsub::DEFAULT_PREFIX)]
    zenoh_prefix: String,
}

impl ZenohSessionArgs {
    fn options(&self) -> Result<kinectd::pubsub::PubSubOptions, kinectd::pubsub::PubSubError> {
        if !cfg!(feature = "zenoh") {
            return Err(kinectd::pubsub::PubSubError::NotBuilt);
        }
        let options = kinectd::pubsub::PubSubOptions {
            mode: match self.zenoh_mode {
                ZenohModeArg::Peer => kinectd::pubsub::Mode::Peer,
                ZenohModeArg::Client => kinectd::pubsub::Mode::Client,
            },
            connect: self.zenoh_connect.clone(),
            listen: self.zenoh_listen.clone(),
            multicast_scouting: !self.zenoh_no_multicast,
            prefix: self.zenoh_prefix.clone(),
        };
        options.check()?;
        Ok(options)
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum StreamFormatArg {
    Foxglove,
    Ros2,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ZenohModeArg {
    Peer,
    Client,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum DepthModeArg {
    Packed11,
    Unpacked11,
    Packed10,
    Unpacked10,
    Off,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum VideoModeArg {
    Bayer,
    #[value(name = "bayer-1280x1024")]
    Bayer1280,
    Uyvy,
    Ir,
    #[value(name = "ir-1280x1024")]
    Ir1280,
    Off,
}

impl RunArgs {
    fn sensor_modes(&self) -> kinectd::source::device::SensorModes {
        use kinectd::frame::{DepthFormat, Resolution, VideoFormat, VideoMode};
        let depth = match self.depth_mode {
            DepthModeArg::Packed11 => Some(DepthFormat::Packed11),
            DepthModeArg::Unpacked11 => Some(DepthFormat::Unpacked11),
            DepthModeArg::Packed10 => Some(DepthFormat::Packed10),
            DepthModeArg::Unpacked10 => Some(DepthFormat::Unpacked10),
            DepthModeArg::Off => None,
        };
        let mode = |format, resolution, fps| {
            Some(VideoMode {
                format,
                resolution,
                fps,
            })
        };
        let video = match self.video_mode {
            VideoModeArg::Bayer => Some(VideoMode::DEFAULT),
            VideoModeArg::Bayer1280 => mode(VideoFormat::BayerGrbg, Resolution::SXGA, 15),
            VideoModeArg::Uyvy => mode(VideoFormat::Uyvy, Resolution::VGA, 15),
            VideoModeArg::Ir => mode(VideoFormat::Ir10Packed, Resolution::IR_VGA, 30),
            VideoModeArg::Ir1280 => mode(VideoFormat::Ir10Packed, Resolution::SXGA, 15),
            VideoModeArg::Off => None,
        };
        kinectd::source::device::SensorModes { depth, video }
    }
}

/// Whose head `tilt` and `led` drive.
#[derive(clap::Args)]
struct HeadArgs {
    /// Which Kinect, by index in enumeration order of their heads (the device that carries
    /// motor, LED and accelerometer).
    #[arg(long, default_value_t = 0)]
    device: usize,
    /// `live` (a Kinect on USB) or `emulated` (the emulated Kinect's head, through the same
    /// driver code; it starts level; personality xbox-1414-2010 unless --personality).
    #[arg(long, value_name = "SOURCE", default_value = "live")]
    source: HeadSource,
    /// The emulated Kinect's personality (its model decides which device carries the motor).
    #[arg(long, value_name = "NAME", value_parser = parse_personality, requires = "source")]
    personality: Option<kinectd::usb::emulator::Personality>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum HeadSource {
    Live,
    Emulated,
}

fn parse_tilt(text: &str) -> Result<f64, String> {
    let degrees: f64 = text
        .parse()
        .map_err(|_| format!("`{text}` is not a number of degrees"))?;
    kinectd::usb::head::check_tilt(degrees).map_err(|e| e.to_string())?;
    Ok(degrees)
}

/// How `--source emulated` behaves: the driver runs unchanged against it.
#[derive(clap::Args)]
#[command(next_help_heading = "Emulated Kinect (--source emulated)")]
struct EmulatorArgs {
    /// Whose Kinect to emulate: its stored calibration and model. xbox-1414-2010 (the
    /// replies transcribed from a 2010 Xbox Kinect; the default) or openiss-2017 (OpenISS's
    /// device), each optionally as a model 1473 or Kinect for Windows: NAME+1473, NAME+k4w.
    #[arg(long, value_name = "NAME", value_parser = parse_personality)]
    personality: Option<kinectd::usb::emulator::Personality>,
    /// Stream these real raw-disparity frames (640x480 PGM, as fakenect and NYU dumps keep
    /// them) in turn instead of rendering a scene. Repeatable.
    #[arg(long = "emulated-depth", value_name = "FILE.pgm")]
    emulated_depth: Vec<PathBuf>,
    /// Stream this raw 640x480 GRBG mosaic as every video frame (with --emulated-depth).
    #[arg(
        long = "emulated-bayer",
        value_name = "FILE",
        requires = "emulated_depth"
    )]
    emulated_bayer: Option<PathBuf>,
    /// Damage one USB packet: STREAM:FRAME:PACKET:KIND, KIND one of drop, corrupt,
    /// truncate=BYTES, swap, duplicate, slot-error (frames and packets from 0). Repeatable.
    #[arg(long, value_name = "SPEC")]
    fault: Vec<kinectd::usb::emulator::FaultAt>,
    /// Stall the stream: nothing arrives for SECONDS before frame period FRAME.
    #[arg(long, value_name = "FRAME:SECONDS", value_parser = parse_stall)]
    stall: Option<(u64, Duration)>,
    /// The emulated Kinect's serial number (EMULATED00000001, …02 for the next source, …),
    /// which names it on the stream and on Zenoh. Repeatable: one per emulated source.
    #[arg(long = "emulated-serial", value_name = "SERIAL", value_parser = parse_serial)]
    emulated_serial: Vec<String>,
    /// Unplug the emulated Kinect after it sent this many frame periods.
    #[arg(long, value_name = "N", value_parser = parse_count)]
    unplug_after: Option<u64>,
    /// Plug it back in this long after the driver noticed it was gone (with --unplug-after).
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds, requires = "unplug_after")]
    replug_after: Option<Duration>,
    /// Send frames at the sensor's 30 fps instead of as fast as the driver takes them.
    #[arg(long)]
    real_time: bool,
}

impl EmulatorArgs {
    /// Whether any option was given (they apply only to `--source emulated`).
    fn any(&self) -> bool {
        self.personality.is_some()
            || !self.emulated_depth.is_empty()
            || !self.fault.is_empty()
            || self.stall.is_some()
            || self.unplug_after.is_some()
            || self.real_time
    }

    /// Refuses a fault or stall that can never happen: past the packets of its stream's
    /// frame, past the frames the run captures, or on a stream that is off.
    fn check_faults(
        &self,
        frames: Option<u64>,
        modes: kinectd::source::device::SensorModes,
    ) -> Result<(), String> {
        use kinectd::usb::iso::{StreamKind, StreamLayout};
        let frames = frames.unwrap_or(kinectd::source::UNTIL_STOPPED);
        for f in &self.fault {
            let bytes = match f.stream {
                // The sensor sends packed depth whatever the host unpacks it to.
                StreamKind::Depth => modes.wire_depth().map(|m| m.frame_bytes()),
                StreamKind::Video => modes.video.map(|v| v.frame_bytes()),
            };
            let Some(bytes) = bytes else {
                return Err(format!("--fault {f}: the {} stream is off", f.stream));
            };
            let packets = StreamLayout::new(f.stream, bytes).packets();
            if f.packet >= packets {
                return Err(format!(
                    "--fault {f}: there is no packet {} of a {} frame, which has {packets} packets (0 to {})",
                    f.packet,
                    f.stream,
                    packets - 1
                ));
            }
            if f.frame >= frames.saturating_add(self.fault.len() as u64) {
                return Err(format!(
                    "--fault {f}: there is no frame {}: the run captures {frames} (--frames)",
                    f.frame
                ));
            }
        }
        if let Some((frame, _)) = self.stall {
            if frame >= frames {
                return Err(format!(
                    "--stall before frame {frame}: the run captures {frames} (--frames)"
                ));
            }
        }
        // The device as first plugged in is the one that stalls and faults; a replugged one
        // streams cleanly, so nothing planned at or past the unplug ever happens.
        if let Some(unplug) = self.unplug_after {
            let stall = self.stall.map(|(frame, _)| frame).filter(|&f| f >= unplug);
            if let Some(frame) = stall {
                return Err(format!(
                    "--stall before frame {frame} never happens: the Kinect is unplugged after {unplug} frames (--unplug-after) and a replugged one streams cleanly"
                ));
            }
            if let Some(f) = self.fault.iter().find(|f| f.frame >= unplug) {
                return Err(format!(
                    "--fault {f} never happens: the Kinect is unplugged after {unplug} frames (--unplug-after) and a replugged one streams cleanly"
                ));
            }
        }
        Ok(())
    }

    fn setup(&self) -> Result<kinectd::source::device::EmulatedSetup, Box<dyn Error>> {
        use kinectd::source::device::{EmulatedFrames, EmulatedSetup};
        let mut setup = EmulatedSetup::default();
        if let Some(p) = &self.personality {
            setup.personality = p.clone();
        }
        if !self.emulated_depth.is_empty() {
            setup.frames =
                EmulatedFrames::Recorded(kinectd::usb::recorded_frames::RecordedFrames::load(
                    &self.emulated_depth,
                    self.emulated_bayer.as_deref(),
                )?);
        }
        setup.options.faults = self.fault.clone();
        setup.options.stall = self.stall;
        setup.options.disconnect_after_frames = self.unplug_after;
        setup.options.one_shot = true;
        if self.real_time {
            setup.options.pacing = kinectd::usb::emulator::Pacing::RealTime;
        }
        setup.replug_after = self.replug_after;
        Ok(setup)
    }
}

fn parse_personality(name: &str) -> Result<kinectd::usb::emulator::Personality, String> {
    kinectd::usb::emulator::Personality::by_name(name).ok_or_else(|| {
        format!(
            "no such personality; known: {}",
            kinectd::usb::emulator::Personality::NAMES.join(", ")
        )
    })
}

fn parse_stall(text: &str) -> Result<(u64, Duration), String> {
    let (frame, seconds) = text
        .split_once(':')
        .ok_or("expected FRAME:SECONDS, e.g. 10:0.5")?;
    Ok((parse_count(frame)?, parse_seconds(seconds)?))
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum OnRecordError {
    /// End the run; the file keeps what reached the disk.
    Stop,
    /// Keep processing (and reporting) without recording.
    Continue,
}

#[derive(Clone, Copy, ValueEnum)]
enum Products {
    /// Raw frames, calibration, camera info, transforms, status and motor only.
    Raw,
    /// Also metric depth, registered depth and RGB as foxglove.RawImage.
    Images,
    /// Also the coloured point cloud as foxglove.PointCloud (see --cloud-decimation).
    All,
}

#[derive(Clone, Copy, ValueEnum)]
enum Compression {
    Zstd,
    Lz4,
    None,
}

fn parse_camera_name(text: &str) -> Result<kinectd::record::schema::CameraFrames, String> {
    kinectd::record::schema::CameraFrames::named(text)
}

fn parse_filter(text: &str) -> Result<kinectd::process::filter::FilterSpec, String> {
    text.parse().map_err(|e| format!("{e}"))
}

fn parse_rate(text: &str) -> Result<ReplayRate, String> {
    if text == "max" {
        return Ok(ReplayRate::Max);
    }
    match text.parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(ReplayRate::Factor(f)),
        _ => Err(format!("`{text}` is neither `max` nor a positive number")),
    }
}

fn parse_pose(text: &str) -> Result<nalgebra::Isometry3<f64>, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{text}` is not six comma-separated numbers"))?;
    match v[..] {
        [x, y, z, roll, pitch, yaw] if v.iter().all(|n| n.is_finite()) => {
            Ok(nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(x, y, z),
                nalgebra::UnitQuaternion::from_euler_angles(
                    roll.to_radians(),
                    pitch.to_radians(),
                    yaw.to_radians(),
                ),
            ))
        }
        _ => Err(format!(
            "`{text}` is not X,Y,Z,ROLL,PITCH,YAW (six finite numbers)"
        )),
    }
}

fn parse_count(text: &str) -> Result<u64, String> {
    match text.parse::<u64>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("`{text}` is not a count of frames (1 or more)")),
    }
}

/// `--frames N`: a count of captures; 0 is refused rather than read as "none" or "all".
fn parse_frames(text: &str) -> Result<u64, String> {
    parse_count(text).map_err(|_| {
        format!("`{text}` is not a number of captures (1 or more); leave --frames out to stream until stopped")
    })
}

fn parse_serial(text: &str) -> Result<String, String> {
    match (1..=32).contains(&text.len()) && text.chars().all(|c| c.is_ascii_alphanumeric()) {
        true => Ok(text.to_string()),
        false => Err(format!(
            "`{text}` is not a serial number (1 to 32 letters and digits)"
        )),
    }
}

fn parse_key_id(text: &str) -> Result<String, String> {
    let plain = |c: char| c.is_ascii_alphanumeric() || c == '-' || c == '_';
    match (1..=64).contains(&text.len()) && text.chars().all(plain) {
        true => Ok(text.to_string()),
        false => Err(format!(
            "`{text}` is not an id (1 to 64 letters, digits, - and _)"
        )),
    }
}

fn parse_seconds(text: &str) -> Result<Duration, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s >= 0.0 => Ok(Duration::from_secs_f64(s)),
        _ => Err(format!("`{text}` is not a number of seconds ≥ 0")),
    }
}

#[derive(Subcommand)]
enum ImportCommand {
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
struct ImportArgs {
    /// The dataset folder.
    dir: PathBuf,
    /// The recording to write; it takes this name when the import is complete.
    #[arg(short, long, value_name = "OUT.mcap")]
    output: PathBuf,
    /// Replace OUT.mcap if it exists.
    #[arg(long)]
    force: bool,
    /// The data's calibration: kinectd TOML, OpenCV YAML, or ROS camera_info. Repeatable.
    #[arg(long = "calib", value_name = "FILE")]
    calib: Vec<PathBuf>,
    /// Processed products to record beside the raw frames (`all`: images and the cloud,
    /// every 4th row and column, so that Foxglove shows depth, colour and points).
    #[arg(long, value_enum, default_value_t = Products::Raw)]
    products: Products,
}

#[derive(clap::Args)]
struct TumImportArgs {
    #[command(flatten)]
    common: ImportArgs,
    /// The camera the sequence was recorded with, when its folder name does not say.
    #[arg(long, value_enum, value_name = "CAMERA")]
    camera: Option<TumCameraArg>,
}

#[derive(Clone, Copy, ValueEnum)]
enum TumCameraArg {
    /// TUM's freiburg1 Kinect.
    Fr1,
    /// TUM's freiburg2 Kinect.
    Fr2,
    /// TUM's freiburg3 Kinect (factory-calibrated by the device).
    Fr3,
    /// ROS's default OpenNI intrinsics (525, 525, 319.5, 239.5).
    Ros,
}

impl From<TumCameraArg> for kinectd::source::tum::TumCamera {
    fn from(c: TumCameraArg) -> Self {
        use kinectd::source::tum::TumCamera;
        match c {
            TumCameraArg::Fr1 => TumCamera::Freiburg1,
            TumCameraArg::Fr2 => TumCamera::Freiburg2,
            TumCameraArg::Fr3 => TumCamera::Freiburg3,
            TumCameraArg::Ros => TumCamera::RosDefault,
        }
    }
}

#[derive(Subcommand)]
enum ExportCommand {
    /// A libfreenect fakenect folder that libfreenect's fakenect library can play:
    /// raw disparity (d-*.pgm), RGB (r-*.ppm; Bayer is demosaiced bilinearly, as
    /// libfreenect does), accelerometer (a-*.dump), listed in time order in INDEX.txt, and
    /// the recording's calibration: the device's as libfreenect's device.json, one that is
    /// not a device's as kinectd's calibration.toml (which kinectd's import reads and
    /// libfreenect ignores, said so).
    ///
    /// A cut-off or damaged recording exports everything readable and says where it
    /// stopped (exit status 3).
    Fakenect {
        /// The kinectd recording to export.
        input: PathBuf,
        /// The folder to write; it takes this name when the export is complete.
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Replace DIR if an earlier fakenect export wrote it (a folder holding anything
        /// else is never replaced).
        #[arg(long)]
        force: bool,
    },
    /// One capture's coloured point cloud as binary PLY (metres, depth camera frame).
    ///
    /// By default the valid points only; with --organized every pixel in row order, each
    /// with its pixel column and row, invalid ones as NaN, and the depth camera's intrinsics
    /// in the header comments.
    Ply {
        /// The kinectd recording to export from.
        input: PathBuf,
        /// The capture, counting from 0.
        #[arg(long, value_name = "N", default_value_t = 0)]
        frame: u64,
        /// The PLY file to write.
        #[arg(short, long, value_name = "OUT.ply")]
        output: PathBuf,
        /// Every pixel, in row order, with its pixel index (an organized cloud).
        #[arg(long)]
        organized: bool,
        /// Replace OUT.ply if it exists.
        #[arg(long)]
        force: bool,
    },
    /// Depth (16-bit millimetres), registered depth and RGB of every capture (or one) as PNG.
    ///
    /// Writes depth-NNNNNN.png (depth camera grid), registered-NNNNNN.png (RGB camera grid)
    /// and rgb-NNNNNN.png; 0 means no depth. A cut-off or damaged recording exports what is
    /// readable and says where it stopped (exit status 3).
    ///
    /// 16-bit millimetres look black in an image viewer: --colormap turbo also writes each
    /// depth image as an 8-bit RGB view, depth-NNNNNN-turbo-NEAR-FARm.png (and registered-…),
    /// NEAR metres and nearer the map's dark start, then blue, cyan, green, yellow and red to
    /// its dark red at FAR metres and farther; no depth is black.
    Png {
        /// The kinectd recording to export.
        input: PathBuf,
        /// Also write each depth image colour-mapped for looking at.
        #[arg(long, value_enum, value_name = "MAP")]
        colormap: Option<ColormapArg>,
        /// With --colormap: the depths at the map's two ends, in metres.
        #[arg(long, value_name = "NEAR,FAR", requires = "colormap", value_parser = kinectd::export::colormap::parse_range, default_value = "0.5,4.5")]
        colormap_range: kinectd::export::colormap::DepthColouring,
        /// Only this capture, counting from 0.
        #[arg(long, value_name = "N")]
        frame: Option<u64>,
        /// The folder to write; it takes this name when the export is complete.
        #[arg(short, long, value_name = "DIR")]
        output: PathBuf,
        /// Replace DIR if an earlier PNG export wrote it (a folder holding anything else is
        /// never replaced).
        #[arg(long)]
        force: bool,
    },
    /// A ROS 2 bag (MCAP of CDR-encoded ROS 2 messages) that `ros2 bag play` plays.
    ///
    /// Every capture replayed through the chain: metric and registered depth (32FC1
    /// metres) and colour (rgb8) as sensor_msgs/Image, both cameras' sensor_msgs/CameraInfo
    /// with each capture, the coloured cloud's valid points as sensor_msgs/PointCloud2
    /// (x y z float32, rgba packed as PCL's PointXYZRGBA), and camera_link → depth optical
    /// → RGB optical frames on /tf_static; the topics are kinectd's (docs/stream.md). The
    /// bag holds ROS 2 messages only, since rosbag2 refuses files that mix serializations;
    /// replaying still needs the kinectd recording.
    Ros2 {
        /// The kinectd recording to export.
        input: PathBuf,
        /// The bag to write; it takes this name when the export is complete.
        #[arg(short, long, value_name = "OUT.mcap")]
        output: PathBuf,
        /// Replace OUT.mcap if it exists (never the input).
        #[arg(long)]
        force: bool,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum ColormapArg {
    /// Google's Turbo: dark (near), blue, cyan, green, yellow, red, dark red (far).
    Turbo,
}

#[derive(Clone, Copy, ValueEnum)]
enum Demosaic {
    /// Bilinear interpolation (what libfreenect does).
    Bilinear,
    /// Malvar–He–Cutler gradient-corrected interpolation (sharper edges).
    Mhc,
}

impl From<Demosaic> for DemosaicMethod {
    fn from(d: Demosaic) -> DemosaicMethod {
        match d {
            Demosaic::Bilinear => DemosaicMethod::Bilinear,
            Demosaic::Mhc => DemosaicMethod::MalvarHeCutler,
        }
    }
}

#[derive(clap::Args)]
struct SimArgs {
    /// The scene description (TOML).
    scene: PathBuf,
    /// Number of frames to render.
    #[arg(long, value_name = "N", default_value_t = 30, value_parser = parse_count)]
    frames: u64,
    /// Output folder (or .mcap file with --format mcap); it takes this name when every frame
    /// is written.
    #[arg(short, long, value_name = "OUT")]
    output: PathBuf,
    /// Replace OUT if an earlier simulation wrote it.
    #[arg(long)]
    force: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = SimFormat::Fakenect)]
    format: SimFormat,
    /// Write only what a Kinect would have recorded, without groundtruth/.
    #[arg(long)]
    without_ground_truth: bool,
    /// With --format mcap: processed products to record beside the raw frames (`all`:
    /// images and the cloud, every 4th row and column).
    #[arg(long, value_enum, default_value_t = Products::Raw)]
    products: Products,
}

#[derive(Clone, Copy, ValueEnum)]
enum SimFormat {
    /// A libfreenect fakenect folder.
    Fakenect,
    /// A kinectd MCAP recording (OUTPUT is the .mcap file), with the true depth on
    /// /groundtruth/depth and the scene in the metadata.
    Mcap,
}

#[derive(Subcommand)]
enum CalibCommand {
    /// Print a calibration: intrinsics, distortion, extrinsics, depth model.
    ///
    /// Several files merge in order, each replacing what it carries (a ROS camera_info
    /// file carries one camera, chosen by its camera_name: rgb_… or depth_…/ir_…).
    Show {
        /// kinectd TOML, OpenCV FileStorage YAML, or ROS camera_info YAML.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Convert calibration file(s) to kinectd's TOML format.
    Convert {
        /// kinectd TOML, OpenCV FileStorage YAML, or ROS camera_info YAML.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// The TOML file to write (never one of the inputs).
        #[arg(short, long, value_name = "OUT.toml")]
        output: PathBuf,
        /// Replace OUT.toml if it exists.
        #[arg(long)]
        force: bool,
    },
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Timed runs per stage.
    #[arg(long, value_name = "N", default_value_t = 300)]
    iterations: usize,
    /// Only the stages whose name contains this text (e.g. "chain", "demosaic").
    #[arg(long, value_name = "TEXT")]
    only: Option<String>,
    /// Per-pixel kernels to time: the portable code, AVX2 or AVX-512 (all give the same
    /// results). The fastest this CPU runs unless told.
    #[arg(long, value_name = "KERNEL")]
    kernel: Option<KernelArg>,
    /// Instead of the stages: the live stream's cost, each beside its floor in the same run
    /// (a bare server sending the same bytes): cloud latency from capture to a decoded cloud
    /// at a loopback subscriber (p50, p99), CPU of a 30 fps stream with one subscriber and a
    /// raw recording (its CPU also split by thread), captures per second at --rate max
    /// replaying the emulated Kinect's raw recording with one cloud subscriber. Run it from
    /// the repository (it renders config/scenes/desk.toml).
    #[arg(long)]
    live: bool,
    /// Instead of the stages: fleets of daemons (--daemons) to one loopback subscriber, on
    /// Zenoh and on the WebSocket stream in the same run: clouds and MB per second in all,
    /// cloud latency from capture to decoded (p50, p99), clouds missed. Each daemon streams
    /// the desk scene from an emulated Kinect at 30 fps. Needs a kinectd built with
    /// `--features zenoh`; run it from the repository.
    #[arg(hide = NO_ZENOH, long, conflicts_with = "live")]
    fleet: bool,
    /// With --fleet: the fleet sizes, comma-separated.
    #[arg(hide = NO_ZENOH, long, value_name = "N,N,…", value_delimiter = ',', default_value = "1,2,4", value_parser = clap::value_parser!(u16).range(1..=16))]
    daemons: Vec<u16>,
    /// With --live or --fleet: seconds per measurement.
    #[arg(long, value_name = "SECONDS", default_value_t = 5.0)]
    seconds: f64,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum KernelArg {
    Portable,
    Avx2,
    Avx512,
}

impl From<KernelArg> for kinectd::process::kernel::Kernel {
    fn from(k: KernelArg) -> Self {
        use kinectd::process::kernel::Kernel;
        match k {
            KernelArg::Portable => Kernel::Portable,
            KernelArg::Avx2 => Kernel::Avx2,
            KernelArg::Avx512 => Kernel::Avx512,
        }
    }
}

/// Standard output went away (`kinectd info x.mcap | head`): output stops, the work (a
/// recording in progress) goes on and finishes.
static STDOUT_CLOSED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Writes to standard output, without panicking when it is a closed pipe.
fn out(args: std::fmt::Arguments) {
    use std::io::Write;
    use std::sync::atomic::Ordering;
    if STDOUT_CLOSED.load(Ordering::Relaxed) {
        return;
    }
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_fmt(args).and_then(|()| stdout.flush()) {
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            STDOUT_CLOSED.store(true, Ordering::Relaxed);
        }
    }
}

/// `println!` through [`out`].
macro_rules! outln {
    ($($arg:tt)*) => {
        out(format_args!("{}\n", format_args!($($arg)*)))
    };
}

fn main() -> ExitCode {
    kinectd::pool::return_large_buffers_to_the_system();
    // RUST_LOG=kinectd=trace shows every camera command and reply; warnings by default.
    init_logging();
    let cli = match parse_command_line() {
        Ok(cli) => cli,
        Err(e) => {
            eprintln!("kinectd: error: {e}");
            return ExitCode::from(2);
        }
    };
    let result = match cli.command {
        Command::Run(args) => run(*args),
        Command::Sim(args) => sim(args),
        Command::Calib(CalibCommand::Show { files }) => calib_show(&files),
        Command::Calib(CalibCommand::Convert {
            files,
            output,
            force,
        }) => calib_convert(&files, &output, force),
        Command::Bench(args) => bench(args),
        Command::Subscribe(args) => subscribe(args),
        Command::Call(args) => call(args),
        Command::Param(args) => param(args),
        Command::Measure(args) => measure(args),
        Command::Accuracy(args) => accuracy(args),
        Command::Info { file: None, json } => info(json),
        Command::Info {
            file: Some(file),
            json,
        } => info_recording(&file, json),
        Command::Recover {
            input,
            output,
            force,
        } => recover(&input, &output, force),
        Command::Import(cmd) => import(cmd),
        Command::Export(cmd) => export(cmd),
        Command::Tilt { degrees, head: h } => head(&h, Some(degrees), None),
        Command::Led { mode, head: h } => head(&h, None, Some(mode)),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!(
                "kinectd: error: {}",
                kinectd::errors::full_message(e.as_ref())
            );
            // Options that do not go together are usage errors, like clap's own.
            if e.is::<Usage>() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

type CliResult = Result<ExitCode, Box<dyn Error>>;

/// Options that cannot be used together (exit status 2, as for clap's usage errors).
#[derive(Debug)]
struct Usage(String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Error for Usage {}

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

fn usage(text: impl Into<String>) -> Box<dyn Error> {
    Box::new(Usage(text.into()))
}

fn load_calibration(
    paths: &[PathBuf],
) -> Result<Option<kinectd::calib::KinectCalibration>, Box<dyn Error>> {
    if paths.is_empty() {
        return Ok(None);
    }
    let loaded = files::load(paths)?;
    for note in &loaded.notes {
        eprintln!("kinectd: note: {note}");
    }
    Ok(Some(loaded.calibration))
}

/// Opens `spec`, the `index`-th source of the run (an emulated Kinect gets serial
/// EMULATED0000000N, N = index + 1, so several are told apart).
fn open_source(
    args: &RunArgs,
    spec: &Path,
    index: usize,
) -> Result<Box<dyn FrameSource>, Box<dyn Error>> {
    let emulated = spec.to_string_lossy().starts_with("emulated");
    if args.emulator.any() && !emulated {
        return Err(usage(
            "--personality, --emulated-depth, --fault, --stall, --unplug-after and --real-time apply to --source emulated",
        ));
    }
    let text = spec.to_string_lossy();
    let device = emulated || text == "live" || text.starts_with("live:");
    if !device && args.sensor_modes() != kinectd::source::device::SensorModes::default() {
        return Err(usage(
            "--depth-mode and --video-mode choose what a Kinect streams (--source live or emulated); a recorded source holds the modes it was recorded in",
        ));
    }
    let modes = args.sensor_modes();
    if modes.depth.is_none() && modes.video.is_none() {
        return Err(usage(
            "--depth-mode off with --video-mode off streams nothing",
        ));
    }
    if args.video_mode == VideoModeArg::Ir1280 && modes.depth.is_some() {
        return Err(usage(
            "--video-mode ir-1280x1024 cannot stream beside depth (the sensor refuses it): add --depth-mode off",
        ));
    }
    if emulated {
        args.emulator
            .check_faults(args.frames, modes)
            .map_err(usage)?;
    }
    let calibration = load_calibration(&args.calib)?;
    if let (Some(start), Some(end)) = (args.start, args.end) {
        if end <= start {
            return Err(format!(
                "--end {} s is not after --start {} s",
                end.as_secs_f64(),
                start.as_secs_f64()
            )
            .into());
        }
    }
    if spec.extension().is_some_and(|e| e == "mcap") {
        if !spec.exists() {
            return Err(source::unknown_source(spec).into());
        }
        let options = ReplayOptions {
            rate: args.rate,
            looped: args.looped,
            start: args.start,
            end: args.end,
            calibration,
        };
        let replay = ReplaySource::open(spec, options)?;
        print_warnings(&replay.warnings());
        return Ok(Box::new(replay));
    }
    if args.looped || args.start.is_some() || args.end.is_some() {
        return Err(
            "--loop, --start and --end apply to .mcap recordings (a Kinect or a scene streams until stopped unless --frames N)"
                .into(),
        );
    }
    if let (Some(n), None) = (args.emulator.unplug_after, args.emulator.replug_after) {
        eprintln!(
            "kinectd: note: the emulated Kinect unplugs after {n} frame periods and stays unplugged \
             (--replug-after SECONDS plugs it back); the run then waits for it as for a live Kinect: Ctrl-C ends it"
        );
    }
    let setup = if emulated {
        let mut setup = args.emulator.setup()?;
        setup.options.serial = args
            .emulator
            .emulated_serial
            .get(index)
            .cloned()
            .unwrap_or_else(|| format!("EMULATED{:08}", index + 1));
        setup
    } else {
        Default::default()
    };
    let source = source::open(spec, calibration, args.frames, setup, modes)?;
    print_warnings(&source.warnings());
    Ok(source)
}

/// Says on standard error what a user must hear before trusting the results.
fn print_warnings(warnings: &[String]) {
    for warning in warnings {
        eprintln!("kinectd: warning: {warning}");
    }
}

fn recorder_options(args: &RunArgs) -> RecorderOptions {
    RecorderOptions {
        compression: match args.compression {
            Compression::Zstd => ChunkCompression::Zstd,
            Compression::Lz4 => ChunkCompression::Lz4,
            Compression::None => ChunkCompression::None,
        },
        queue_captures: args.queue,
        products: recorded_products(args.record_products, args.cloud_decimation),
        min_free_bytes: args.record_min_free.saturating_mul(1_000_000),
        ..RecorderOptions::default()
    }
}

fn recorded_products(products: Products, cloud_decimation: usize) -> RecordedProducts {
    RecordedProducts {
        images: !matches!(products, Products::Raw),
        cloud: matches!(products, Products::All),
        cloud_decimation: cloud_decimation.max(1),
    }
}

/// The files a run reads, which its recording must never replace.
fn run_inputs(args: &RunArgs) -> Vec<PathBuf> {
    let mut inputs = args.calib.clone();
    inputs.extend(args.emulator.emulated_depth.iter().cloned());
    inputs.extend(args.emulator.emulated_bayer.iter().cloned());
    for source in &args.source {
        let text = source.to_string_lossy();
        match text.strip_prefix("emulated:") {
            Some(scene) => inputs.push(PathBuf::from(scene)),
            None => inputs.push(source.clone()),
        }
    }
    inputs
}

/// `live:all` as every Kinect on the bus (`live:0`, `live:1`, …); other sources as given.
fn expand_sources(sources: &[PathBuf]) -> Result<Vec<PathBuf>, Box<dyn Error>> {
    let mut out = Vec::new();
    for source in sources {
        if source.as_os_str() != "live:all" {
            out.push(source.clone());
            continue;
        }
        let bus = kinectd::usb::libusb::LibusbBus::new()?;
        let connected = kinectd::usb::session::list_kinects(&bus)?.len();
        if connected == 0 {
            return Err("live:all: no Kinect is connected (kinectd info lists what is)".into());
        }
        out.extend((0..connected).map(|i| PathBuf::from(format!("live:{i}"))));
    }
    Ok(out)
}

/// `ROS_DOMAIN_ID`, as ROS 2 nodes read it: 0 when unset.
fn ros_domain_from_environment() -> Result<u32, Box<dyn Error>> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(text) => text
            .trim()
            .parse()
            .ok()
            .filter(|d| *d <= 232)
            .ok_or_else(|| {
                usage(format!(
                    "ROS_DOMAIN_ID={text:?} is not a ROS domain id (0-232)"
                ))
            }),
    }
}

fn run(args: RunArgs) -> CliResult {
    use kinectd::daemon::session::{self, Recording, SessionConfig};
    // Before anything can wait: a stop request must end every wait and finish the outputs.
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    // The Zenoh options are checked (and a build without Zenoh refuses them) before any
    // source opens or the server starts.
    let zenoh = match args.zenoh {
        true => Some(args.zenoh_session.options()?),
        false => None,
    };
    let ros_graph = args.zenoh && args.stream_format == StreamFormatArg::Ros2;
    if args.ros_domain_id.is_some() && !ros_graph {
        return Err(usage(
            "--ros-domain-id is the domain of the ROS 2 topics kinectd publishes on Zenoh: it needs --zenoh and --stream-format ros2",
        ));
    }
    // Only the ROS 2 format on Zenoh names a domain: a stray ROS_DOMAIN_ID stops no other run.
    let ros_domain = match args.ros_domain_id {
        Some(domain) => domain,
        None if ros_graph => ros_domain_from_environment()?,
        None => 0,
    };
    let specs = expand_sources(&args.source)?;
    let several = specs.len() > 1;
    if args.measure_image.is_some() && args.measure_polygons.is_empty() {
        return Err(usage(
            "--measure-image says which image the --measure-polygon pixels are on; it needs --measure-polygon",
        ));
    }
    if several && !args.calib.is_empty() {
        return Err(usage(
            "--calib applies to one source; with several, each Kinect or recording brings its own calibration",
        ));
    }
    for (flag, given) in [
        ("--camera-name", args.camera_name.len()),
        ("--camera-pose", args.camera_pose.len()),
    ] {
        if given > 0 && given != specs.len() {
            return Err(usage(format!(
                "{flag} is given {given} time(s) for {} source(s): give it once per --source, in the same order",
                specs.len()
            )));
        }
    }
    // Planned before any source opens, so a bad --record fails at once.
    if let (Some(record), Some(bag)) = (&args.record, &args.record_ros2) {
        if record == bag || kinectd::output::same_file(record, bag) {
            return Err(format!(
                "--record and --record-ros2 are both {}: give them different files",
                bag.display()
            )
            .into());
        }
    }
    let segment_rule = kinectd::record::segments::SegmentRule {
        max_bytes: args
            .record_segment_size
            .map(|mb| mb.saturating_mul(1_000_000)),
        max_duration: args
            .record_segment_seconds
            .map(std::time::Duration::from_secs),
        keep: args.record_keep.map(|n| n as usize),
    };
    let segmented = segment_rule.max_bytes.is_some() || segment_rule.max_duration.is_some();
    if segmented && args.record.is_none() {
        return Err(usage("--record-segment-size and --record-segment-seconds split the --record recording: give --record OUT.mcap"));
    }
    if segment_rule.keep.is_some() && !segmented {
        return Err(usage("--record-keep keeps the newest segments of a recording: give --record-segment-size or --record-segment-seconds too"));
    }
    let record = match (&args.record, several) {
        (Some(path), _) if segmented => Some(Recording::Segmented {
            path: path.clone(),
            rule: segment_rule,
        }),
        (Some(path), false) => Some(Recording::Planned(kinectd::output::PendingOutput::plan(
            path,
            kinectd::output::OutputKind::File,
            &run_inputs(&args),
            args.force,
            None,
        )?)),
        (Some(path), true) => Some(Recording::PerKinect {
            path: path.clone(),
            force: args.force,
        }),
        (None, _) => None,
    };
    let mut sources = Vec::new();
    for (index, spec) in specs.iter().enumerate() {
        let mut source = open_source(&args, spec, index)?;
        source.stop_on(stop.clone());
        sources.push(source);
    }
    if matches!(
        args.depth_mode,
        DepthModeArg::Packed10 | DepthModeArg::Unpacked10
    ) {
        outln!("10-bit depth: recorded raw, not converted to metres (no published model relates it to distance)");
    }
    let config = SessionConfig {
        demosaic: args.demosaic.into(),
        filters: args.filters.clone(),
        listen: (!args.no_listen).then_some(args.listen),
        access: kinectd::stream::access::AccessOptions {
            no_auth: args.no_auth,
            read_only: args.read_only,
            token_file: args.token_file.clone(),
            allow_origins: args.allow_origin.clone(),
        },
        max_clients: usize::from(args.max_clients),
        idle_timeout: (args.idle_timeout > 0)
            .then(|| std::time::Duration::from_secs(args.idle_timeout)),
        record_ros2: args.record_ros2.clone().map(|path| (path, args.force)),
        zenoh: zenoh.map(|options| kinectd::daemon::session::ZenohConfig {
            options,
            ids: args.zenoh_id.clone(),
            ros_domain,
        }),
        jpeg_quality: args.jpeg_quality,
        format: match args.stream_format {
            StreamFormatArg::Foxglove => kinectd::stream::catalogue::MessageFormat::Foxglove,
            StreamFormatArg::Ros2 => kinectd::stream::catalogue::MessageFormat::Ros2,
        },
        camera_names: args.camera_name.clone(),
        camera_poses: args.camera_pose.clone(),
        record,
        recorder: recorder_options(&args),
        record_dir: args.record_dir.clone(),
        inputs: run_inputs(&args),
        run: kinectd::daemon::RunOptions {
            frames: args.frames,
            step: args.step,
            digest: args.digest,
            status_line: true,
            on_record_error: match args.on_record_error {
                Some(OnRecordError::Stop) => kinectd::daemon::OnRecordError::Stop,
                Some(OnRecordError::Continue) => kinectd::daemon::OnRecordError::Continue,
                None if !args.no_listen || args.zenoh => kinectd::daemon::OnRecordError::Continue,
                None => kinectd::daemon::OnRecordError::Stop,
            },
            label: None,
            measure: kinectd::daemon::measurements::LiveMeasureOptions {
                tasks: live_measure_tasks(&args),
                every: args.measure_every,
                planes: kinectd::measure::plane::PlaneOptions {
                    threshold_m: args.measure_threshold_mm * 1e-3,
                    ..Default::default()
                },
                ..Default::default()
            },
        },
        command_line: std::env::args().collect::<Vec<_>>().join(" "),
    };
    let outcome = session::run_session(sources, config, &stop, &mut |line| outln!("{line}"))?;
    Ok(ExitCode::from(outcome.exit_code))
}

fn measure(args: MeasureArgs) -> CliResult {
    use kinectd::measure::command::{self, FrameChoice, MeasureOptions, Task};
    let frames = match (args.frame.as_deref(), args.time) {
        (Some("all"), _) => FrameChoice::All,
        (Some(n), _) => FrameChoice::Index(n.parse().map_err(|_| {
            usage(format!(
                "--frame takes a capture number or `all`, not `{n}`"
            ))
        })?),
        (None, Some(t)) => FrameChoice::Time(t.as_secs_f64()),
        (None, None) => {
            return Err(usage(
                "say which frame: --frame N, --frame all or --time SECONDS",
            ))
        }
    };
    if args.image.is_some() && args.polygons.is_empty() {
        return Err(usage(
            "--image says which image the --polygon pixels are on; it needs --polygon",
        ));
    }
    let task = match (args.planes, args.polygons.is_empty()) {
        _ if args.boxes => Task::Boxes,
        (true, _) => Task::Planes(args.max_planes as usize),
        (false, false) => Task::Polygons(
            args.polygons.into_iter().map(|p| p.0).collect(),
            args.image.unwrap_or(PolygonImageArg::Depth).into(),
        ),
        (false, true) => {
            return Err(usage(
                "say what to measure: --polygon \"u,v u,v u,v …\", --planes or --boxes",
            ))
        }
    };
    if !(args.threshold_mm.is_finite() && args.threshold_mm > 0.0) {
        return Err(usage(
            "--threshold-mm must be a positive number of millimetres",
        ));
    }
    let options = MeasureOptions {
        frames,
        task,
        planes: kinectd::measure::plane::PlaneOptions {
            threshold_m: args.threshold_mm * 1e-3,
            ..Default::default()
        },
        base_from_camera: args.camera_pose,
        json: args.json,
    };
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    let bar = styled_progress_bar(None, "measuring", "{msg} {spinner} {pos} captures read");
    let report = command::measure_recording(
        &args.file,
        &options,
        &stop,
        &mut |l| bar.suspend(|| outln!("{l}")),
        &mut |n| bar.set_position(n),
    );
    bar.finish_and_clear();
    let report = report?;
    Ok(match report.refused {
        0 => ExitCode::SUCCESS,
        _ => ExitCode::from(3),
    })
}

fn accuracy(args: AccuracyArgs) -> CliResult {
    use kinectd::measure::accuracy;
    let options = accuracy::AccuracyOptions {
        frames: args.frames,
        quick: args.quick,
        threads: args.threads.map_or_else(
            || std::thread::available_parallelism().map_or(1, |n| n.get()),
            |n| n as usize,
        ),
    };
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    let bar = styled_progress_bar(
        None,
        "accuracy",
        "{msg} [{bar:30}] {pos}/{len} cases, {eta} left",
    );
    let progress = |done: usize, total: usize| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let missed = accuracy::accuracy_command(
        &options,
        args.out.as_deref(),
        args.force,
        &stop,
        &progress,
        &mut |line| {
            bar.finish_and_clear();
            outln!("{line}");
        },
    );
    bar.finish_and_clear();
    Ok(match missed? {
        0 => ExitCode::SUCCESS,
        _ => ExitCode::from(3),
    })
}

/// The tasks `--measure-*` ask `run` to measure on every frame.
fn live_measure_tasks(args: &RunArgs) -> Vec<kinectd::measure::command::Task> {
    use kinectd::measure::command::Task;
    let mut tasks = Vec::new();
    if !args.measure_polygons.is_empty() {
        tasks.push(Task::Polygons(
            args.measure_polygons.iter().map(|p| p.0.clone()).collect(),
            args.measure_image.unwrap_or(PolygonImageArg::Depth).into(),
        ));
    }
    if let Some(n) = args.measure_planes {
        tasks.push(Task::Planes(n as usize));
    }
    if args.measure_boxes {
        tasks.push(Task::Boxes);
    }
    tasks
}

#[cfg(feature = "zenoh")]
fn call_zenoh(args: &CallArgs) -> CliResult {
    let options = args.zenoh_session.options()?;
    let id = args.zenoh_id.as_deref().unwrap_or_default();
    let device = kinectd::pubsub::device_key(&options.prefix, id)?;
    let answer = kinectd::pubsub::call::call(&options, &device, &args.service, &args.request)?;
    outln!("{answer}");
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "zenoh"))]
fn call_zenoh(_: &CallArgs) -> CliResult {
    Err(kinectd::pubsub::PubSubError::NotBuilt.into())
}

fn call(args: CallArgs) -> CliResult {
    if args.zenoh {
        return call_zenoh(&args);
    }
    let answer = kinectd::stream::call::call(&args.url, &args.service, &args.request)?;
    outln!("{answer}");
    Ok(ExitCode::SUCCESS)
}

fn param(args: ParamArgs) -> CliResult {
    let value = args
        .value
        .as_deref()
        .map(kinectd::stream::param::value_from_text);
    let values = kinectd::stream::param::param(&args.url, args.name.as_deref(), value)?;
    outln!("{values}");
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "zenoh")]
fn subscribe_zenoh(args: SubscribeArgs) -> CliResult {
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    let started = std::time::Instant::now();
    let options = kinectd::pubsub::subscriber::ZenohSubscribeOptions {
        session: args.zenoh_session.options()?,
        keys: args.keys,
        count: args.count,
        json: args.json,
        timeout: args.timeout,
    };
    let report = kinectd::pubsub::subscriber::subscribe(
        options,
        &stop,
        &mut |line| outln!("{line}"),
        &mut |line| eprintln!("kinectd: {line}"),
    )?;
    for line in kinectd::pubsub::subscriber::report_lines(&report, started) {
        eprintln!("kinectd: {line}");
    }
    if let Some(unmet) = report.unmet(args.count) {
        return Err(unmet.into());
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "zenoh"))]
fn subscribe_zenoh(_: SubscribeArgs) -> CliResult {
    Err(kinectd::pubsub::PubSubError::NotBuilt.into())
}

fn subscribe(args: SubscribeArgs) -> CliResult {
    if args.zenoh {
        return subscribe_zenoh(args);
    }
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    let save = match &args.save {
        Some(path) => Some(kinectd::output::PendingOutput::plan(
            path,
            kinectd::output::OutputKind::File,
            &[],
            args.force,
            None,
        )?),
        None => None,
    };
    let options = kinectd::stream::client::SubscribeOptions {
        url: args.url,
        topics: args.topics,
        count: args.count,
        json: args.json,
        save,
        timeout: args.timeout,
    };
    let report = kinectd::stream::client::subscribe(
        options,
        &stop,
        &mut |line| outln!("{line}"),
        &mut |line| eprintln!("kinectd: {line}"),
    )?;
    let counts: Vec<String> = report
        .messages
        .iter()
        .map(|(topic, n)| format!("{topic} {n}"))
        .collect();
    eprintln!(
        "kinectd: received {} messages ({} bytes){}",
        report.total(),
        report.bytes,
        if counts.is_empty() {
            String::new()
        } else {
            format!(": {}", counts.join(", "))
        }
    );
    if let Some(path) = &report.saved {
        eprintln!("kinectd: saved {}", path.display());
    }
    if let Some(unmet) = report.unmet(args.count) {
        return Err(unmet.into());
    }
    match (&report.closed_by_server, args.count) {
        (Some(reason), Some(n)) if report.total() < n => Err(format!(
            "the server closed after {} of {n} messages: {reason}",
            report.total()
        )
        .into()),
        (Some(reason), _) => {
            eprintln!("kinectd: the server closed the session: {reason}");
            Ok(ExitCode::SUCCESS)
        }
        _ => Ok(ExitCode::SUCCESS),
    }
}

fn print_recording_report(report: &kinectd::record::writer::RecordingReport) {
    for line in kinectd::daemon::report::recording_lines(report) {
        outln!("{line}");
    }
}

/// A progress bar on standard error, drawn only when standard error is a terminal (so pipes,
/// logs and tests see none of it).
fn progress_bar(len: Option<u64>, message: &'static str) -> ProgressBar {
    let template = match len {
        Some(_) => "{msg} [{bar:30}] {pos}/{len} frames, {eta} left",
        None => "{msg} {spinner} {pos} frames",
    };
    styled_progress_bar(len, message, template)
}

/// [`progress_bar`] with its own template (a bar when `len` is known, else a spinner).
fn styled_progress_bar(len: Option<u64>, message: &'static str, template: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(len, indicatif::ProgressDrawTarget::hidden());
    bar.set_style(
        ProgressStyle::with_template(template)
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(message);
    // Styled before it is drawn, so its first frame is already in its own words.
    if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
    }
    bar
}

fn sim(args: SimArgs) -> CliResult {
    // Ctrl-C ends the job without leaving a half-written output.
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    let bar = progress_bar(Some(args.frames), "rendering");
    let with_truth = !args.without_ground_truth;
    let summary = match args.format {
        SimFormat::Fakenect => kinectd::sim::simulate_to_fakenect(
            &args.scene,
            args.frames,
            &args.output,
            args.force,
            with_truth,
            |n| {
                bar.set_position(n);
                stop.progress()
            },
        )?,
        SimFormat::Mcap => {
            if args.without_ground_truth {
                return Err("--without-ground-truth applies to fakenect output; an MCAP simulation carries its ground truth on /groundtruth/depth".into());
            }
            kinectd::sim::simulate_to_mcap(
                &args.scene,
                args.frames,
                &args.output,
                args.force,
                recorded_products(args.products, 4),
                |n| {
                    bar.set_position(n);
                    stop.progress()
                },
            )?
        }
    };
    bar.finish_and_clear();
    outln!(
        "wrote {} frames to {} ({:.1} % valid depth)",
        summary.frames,
        summary.output.display(),
        100.0 * summary.valid_depth_fraction,
    );
    if with_truth {
        match args.format {
            SimFormat::Fakenect => outln!(
                "ground truth in {}",
                summary.output.join("groundtruth").display()
            ),
            SimFormat::Mcap => outln!(
                "ground truth on {}",
                kinectd::record::schema::TOPIC_GROUND_TRUTH_DEPTH
            ),
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn info_recording(path: &std::path::Path, json: bool) -> CliResult {
    let info = kinectd::record::inspect::inspect(path)?;
    if json {
        outln!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        out(format_args!("{}", info.describe()));
    }
    Ok(if info.finished {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

fn recover(input: &std::path::Path, output: &std::path::Path, force: bool) -> CliResult {
    let bytes = std::fs::metadata(input).map_or(0, |m| m.len());
    let bar = styled_progress_bar(
        Some(bytes),
        "recovering",
        "{msg} [{bar:30}] {bytes}/{total_bytes}, {eta} left",
    );
    let report =
        kinectd::record::recover::recover(input, output, force, &mut |read| bar.set_position(read));
    bar.finish_and_clear();
    let report = report?;
    outln!("{}", report.summary_line(input));
    for (topic, n) in &report.messages {
        outln!("  {topic}: {n}");
    }
    for skipped in &report.skipped {
        outln!("skipped: {skipped}");
    }
    match (&report.stopped_by, report.skipped.is_empty()) {
        (Some(e), _) => outln!("input ended: {e}"),
        (None, true) => outln!("input was a finished recording; copied whole"),
        (None, false) => {
            outln!("input was a finished recording with damaged parts; every intact chunk copied")
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn import(cmd: ImportCommand) -> CliResult {
    use kinectd::import::TimedTransform;
    // Ctrl-C ends the import without leaving a half-written recording.
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    let (kind, args, camera) = match cmd {
        ImportCommand::Tum(a) => ("tum", a.common, a.camera.map(Into::into)),
        ImportCommand::Nyu(a) => ("nyu", a, None),
        ImportCommand::Fakenect(a) => ("fakenect", a, None),
    };
    let calibration = load_calibration(&args.calib)?;
    let mut transforms = Vec::new();
    let mut source: Box<dyn FrameSource> = match kind {
        "tum" => {
            let tum = kinectd::source::tum::TumSource::open(&args.dir, calibration, camera)?;
            for pose in tum.ground_truth() {
                transforms.push(TimedTransform {
                    nanos: (pose.time * 1e6).round() as u64 * 1000,
                    parent: kinectd::record::schema::FRAME_WORLD.to_string(),
                    child: kinectd::record::schema::CameraFrames::default().rgb,
                    parent_from_child: pose.world_from_camera,
                });
            }
            Box::new(tum)
        }
        "nyu" => Box::new(kinectd::source::nyu::NyuSource::open(
            &args.dir,
            calibration,
        )?),
        _ => {
            if !args.dir.join("INDEX.txt").is_file() {
                return Err(format!(
                    "{}: not a fakenect folder (no INDEX.txt)",
                    args.dir.display()
                )
                .into());
            }
            Box::new(kinectd::source::fakenect::FakenectSource::open(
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
    let report = kinectd::import::import(
        source.as_mut(),
        &dataset,
        kinectd::import::ImportTarget {
            out: &args.output,
            inputs: &inputs,
            force: args.force,
            products: recorded_products(args.products, 4),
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
    Ok(if report.dropped.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

fn export(cmd: ExportCommand) -> CliResult {
    // Ctrl-C ends the export without leaving a half-written output.
    let stop = kinectd::stop::StopSignal::on_termination_signals()?;
    match cmd {
        ExportCommand::Fakenect {
            input,
            output,
            force,
        } => {
            let bar = progress_bar(None, "exporting");
            let report = kinectd::export::export_fakenect(&input, &output, force, |n| {
                bar.set_position(n);
                stop.progress()
            })?;
            bar.finish_and_clear();
            outln!(
                "wrote {} depth, {} RGB and {} accelerometer files to {}",
                report.depth_frames,
                report.video_frames,
                report.motor_readings,
                output.display()
            );
            for file in &report.calibration_files {
                outln!("calibration kept in {file}");
            }
            print_warnings(&report.warnings);
            Ok(report_not_exported(&report.skipped))
        }
        ExportCommand::Ply {
            input,
            frame,
            output,
            organized,
            force,
        } => {
            let layout = if organized {
                kinectd::export::PlyLayout::Organized
            } else {
                kinectd::export::PlyLayout::ValidPoints
            };
            let (points, skipped) =
                kinectd::export::export_ply(&input, frame, &output, layout, force)?;
            outln!(
                "wrote {points} points of capture {frame} to {}",
                output.display()
            );
            Ok(report_not_exported(&skipped))
        }
        ExportCommand::Png {
            input,
            colormap,
            colormap_range,
            frame,
            output,
            force,
        } => {
            let bar = progress_bar(None, "exporting");
            let colouring = colormap.map(|ColormapArg::Turbo| colormap_range);
            let report =
                kinectd::export::export_png(&input, frame, &output, force, colouring, |n| {
                    bar.set_position(n);
                    stop.progress()
                })?;
            bar.finish_and_clear();
            outln!(
                "wrote {} captures as PNG to {}",
                report.captures,
                output.display()
            );
            Ok(report_not_exported(&report.skipped))
        }
        ExportCommand::Ros2 {
            input,
            output,
            force,
        } => {
            let bar = progress_bar(None, "exporting");
            let report = kinectd::export::ros2::export_ros2(&input, &output, force, |n| {
                bar.set_position(n);
                stop.progress()
            })?;
            bar.finish_and_clear();
            outln!(
                "wrote {} captures ({} ROS 2 messages) to {}",
                report.captures,
                report.messages,
                output.display()
            );
            Ok(report_not_exported(&report.skipped))
        }
    }
}

/// Lists what an export skipped; exit status 3 when it skipped anything.
fn report_not_exported(skipped: &[String]) -> ExitCode {
    outln!("not exported: {}", skipped.len());
    for reason in skipped {
        outln!("  {reason}");
    }
    if skipped.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    }
}

fn calib_show(paths: &[PathBuf]) -> CliResult {
    let loaded = files::load(paths)?;
    out(format_args!("{}", files::describe(&loaded.calibration)));
    for note in &loaded.notes {
        outln!("note: {note}");
    }
    Ok(ExitCode::SUCCESS)
}

fn calib_convert(paths: &[PathBuf], output: &std::path::Path, force: bool) -> CliResult {
    let loaded = files::load(paths)?;
    for note in &loaded.notes {
        eprintln!("kinectd: note: {note}");
    }
    files::write_toml(&loaded.calibration, output, paths, force)?;
    outln!("wrote {}", output.display());
    Ok(ExitCode::SUCCESS)
}

fn info(json: bool) -> CliResult {
    let bus = kinectd::usb::libusb::LibusbBus::new()?;
    let kinects = kinectd::usb::session::list_kinects(&bus)?;
    if kinects.is_empty() && !json {
        eprintln!(
            "kinectd: no Kinect found. Check that it is plugged in and powered (the Xbox 360 \
             Kinect needs its 12 V adapter); on Linux the kernel should list 045e:02ae in lsusb."
        );
        return Ok(ExitCode::FAILURE);
    }
    let mut unreadable = false;
    use kinectd::usb::transport::UsbBus;
    let mut listed = Vec::new();
    for (i, k) in kinects.iter().enumerate() {
        unreadable |= k.device.serial.is_none();
        // The camera's GET_VERSION reply; its layout is not documented, so shown as words.
        let firmware = bus
            .open(&k.device)
            .map_err(kinectd::usb::camera::CameraError::from)
            .and_then(kinectd::usb::camera::Camera::open)
            .and_then(|mut camera| camera.version_words())
            .map(|words| {
                words
                    .iter()
                    .map(|w| format!("{w:04x}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            });
        listed.push(serde_json::json!({
            "index": i,
            "model": format!("{:?}", k.model),
            "serial": k.serial,
            "serial_readable": k.device.serial.is_some(),
            "bus": k.bus,
            "address": k.address,
            "firmware": firmware.as_ref().ok(),
            "firmware_error": firmware.as_ref().err().map(|e| e.to_string()),
        }));
    }
    if json {
        outln!("{}", serde_json::to_string_pretty(&listed)?);
    } else {
        outln!(
            "{:<5} {:<18} {:<20} {:>3}:{:<3} firmware",
            "index",
            "model",
            "serial",
            "bus",
            "adr"
        );
        for k in &listed {
            let firmware = k["firmware"]
                .as_str()
                .map(str::to_string)
                .unwrap_or_else(|| {
                    format!(
                        "unreadable ({})",
                        k["firmware_error"].as_str().unwrap_or("?")
                    )
                });
            outln!(
                "{:<5} {:<18} {:<20} {:>3}:{:<3} {firmware}",
                k["index"],
                k["model"].as_str().unwrap_or(""),
                k["serial"].as_str().unwrap_or(""),
                k["bus"],
                k["address"]
            );
        }
    }
    if unreadable {
        eprintln!(
            "kinectd: a serial number could not be read: permission denied? Install the udev rule: \
             sudo cp udev/51-kinect.rules /etc/udev/rules.d/ && sudo udevadm control --reload, then replug"
        );
    }
    Ok(if kinects.is_empty() {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn head(
    args: &HeadArgs,
    tilt: Option<f64>,
    led: Option<kinectd::usb::motor::LedMode>,
) -> CliResult {
    let state = match args.source {
        HeadSource::Emulated => {
            let personality = args
                .personality
                .clone()
                .unwrap_or_else(kinectd::usb::emulator::Personality::xbox_1414_2010);
            let bus = kinectd::source::device::emulated_head_bus(&personality);
            kinectd::usb::head::drive(bus.as_ref(), args.device, tilt, led)?
        }
        HeadSource::Live => {
            if args.personality.is_some() {
                return Err("--personality applies to --source emulated".into());
            }
            drive_live(args.device, tilt, led)?
        }
    };
    if let Some(l) = led {
        outln!(
            "LED: {}",
            clap::ValueEnum::to_possible_value(&l)
                .map_or_else(|| format!("{l:?}"), |v| v.get_name().to_string())
        );
    }
    let [ax, ay, az] = state.acceleration();
    outln!(
        "tilt {:+.1}° ({:?}); accelerometer [{ax:+.2}, {ay:+.2}, {az:+.2}] m/s², pitch {:+.1}°, roll {:+.1}°",
        state.tilt_deg,
        state.status,
        // Rounded as shown, so a level head reads +0.0°, not -0.0°.
        (state.pitch_deg() * 10.0).round() / 10.0 + 0.0,
        (state.roll_deg() * 10.0).round() / 10.0 + 0.0
    );
    Ok(ExitCode::SUCCESS)
}

fn drive_live(
    index: usize,
    tilt: Option<f64>,
    led: Option<kinectd::usb::motor::LedMode>,
) -> Result<kinectd::usb::motor::TiltState, Box<dyn Error>> {
    let bus = kinectd::usb::libusb::LibusbBus::new()?;
    Ok(kinectd::usb::head::drive(&bus, index, tilt, led)?)
}

#[cfg(feature = "zenoh")]
fn bench_fleet(args: &BenchArgs) -> CliResult {
    outln!(
        "# kinectd {} fleet bench: {} s per measurement, loopback, full /kinect/points",
        env!("CARGO_PKG_VERSION"),
        args.seconds
    );
    let exe = kinectd::bench_live::this_executable()?;
    let sizes: Vec<usize> = args.daemons.iter().map(|&n| usize::from(n)).collect();
    kinectd::bench_fleet::run(&exe, args.seconds, &sizes, |line| outln!("{line}"))?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(feature = "zenoh"))]
fn bench_fleet(_: &BenchArgs) -> CliResult {
    Err(kinectd::pubsub::PubSubError::NotBuilt.into())
}

fn bench(args: BenchArgs) -> CliResult {
    use kinectd::process::kernel::Kernel;
    if args.fleet {
        return bench_fleet(&args);
    }
    if args.live {
        outln!(
            "# kinectd {} live bench: {} s per measurement, loopback",
            env!("CARGO_PKG_VERSION"),
            args.seconds
        );
        let exe = kinectd::bench_live::this_executable()?;
        kinectd::bench_live::run(&exe, args.seconds, |line| outln!("{line}"))?;
        return Ok(ExitCode::SUCCESS);
    }
    let kernel = args.kernel.map_or_else(Kernel::detect, Kernel::from);
    // Refused before the header, so a refusal is all the output.
    if !kernel.is_available() {
        return Err(Usage(
            kinectd::bench::BenchError::KernelUnavailable(kernel.name()).to_string(),
        )
        .into());
    }
    outln!(
        "# kinectd {} bench: 640x480, one thread, {} runs per stage, {} kernels",
        env!("CARGO_PKG_VERSION"),
        args.iterations,
        kernel.name()
    );
    kinectd::bench::run(args.iterations, args.only.as_deref(), kernel, |t| {
        outln!("{}", t.result_line())
    })
    .map_err(|e| Usage(e.to_string()))?;
    Ok(ExitCode::SUCCESS)
}
