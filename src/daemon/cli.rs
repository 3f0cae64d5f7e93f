//! `kinectd run`: its options, the sources it opens, and the session it runs.

use std::error::Error;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::ValueEnum;

use crate::calib::cli::load_calibration;
use crate::channels::catalogue::MessageFormat;
use crate::console::{
    outln, parse_frames, parse_pose, parse_seconds, print_warnings, usage, CliResult, NO_ZENOH,
};
use crate::measure::cli::{parse_every, parse_polygon_arg, parse_threshold_mm, PolygonArg};
use crate::measure::command::PolygonImage;
use crate::process::demosaic::DemosaicMethod;
use crate::pubsub::cli::{parse_key_id, ZenohSessionArgs};
use crate::record::writer::{ChunkCompression, RecorderOptions};
use crate::record::writer::{ProductChoice, RecordedProducts};
use crate::source::cli::EmulatorArgs;
use crate::source::replay::{ReplayOptions, ReplayRate, ReplaySource};
use crate::source::{self, FrameSource};

#[derive(clap::Args)]
pub struct RunArgs {
    /// Read options from this TOML file first (config/kinectd.toml documents every key);
    /// options on the command line override the file's, repeatable ones add to them (but
    /// --source, --camera-name and --camera-pose, given per source, replace the file's).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Where frames come from: a kinectd MCAP recording (.mcap), a fakenect folder (with
    /// INDEX.txt), a scene file (.toml), `emulated[:SCENE.toml]` (the USB driver against an
    /// emulated Kinect rendering the scene) or `live[:SERIAL|INDEX]` (a Kinect on USB).
    /// Repeat it for several Kinects (or give `live:all` for every one connected): each
    /// Kinect's channels go under /kinect/ID (ID its serial), its frames are kinect_ID_*
    /// and --record writes one file per Kinect, OUT-ID.mcap.
    #[arg(long, value_name = "SOURCE", required = true)]
    pub source: Vec<PathBuf>,
    /// Calibration file(s) to use instead of the source's own or the Kinect v1 default:
    /// kinectd TOML, OpenCV YAML, or ROS camera_info (one per camera). Repeatable.
    #[arg(long = "calib", value_name = "FILE")]
    pub calib: Vec<PathBuf>,
    /// Stop after N captures. Without it a Kinect (live or emulated) or a scene streams until
    /// stopped (Ctrl-C, SIGTERM); recordings and folders play to their end (--loop repeats).
    #[arg(long, value_name = "N", value_parser = parse_frames)]
    pub frames: Option<u64>,
    /// Demosaicing method for Bayer video.
    #[arg(long, value_enum, default_value_t = DemosaicMethod::MalvarHeCutler)]
    pub demosaic: DemosaicMethod,
    /// A depth filter, NAME[:KEY=VALUE,...]; repeat it for several, applied in the order
    /// given to metric depth before registration (so to depth, registered depth and clouds;
    /// raw frames stay as sent). decimation[:block=2], median3, mean3,
    /// spatial[:alpha=0.5,delta=8,iterations=2], temporal[:alpha=0.4,delta=8,persistence=0],
    /// hole-fill[:min=3]. None by default; clients change them live (/kinectd/filters).
    /// docs/filters.md describes each.
    #[arg(long = "filter", value_name = "FILTER", value_parser = parse_filter)]
    pub filters: Vec<crate::process::filter::FilterSpec>,
    /// Measure this polygon on the depth image (or the RGB image with --measure-image rgb;
    /// "u,v u,v u,v …" in pixels) on every captured frame (see --measure-every) and
    /// publish it live on /kinect/measurements with
    /// its outline on /kinect/measurements/markers, recorded too. Repeatable: the polygons
    /// are measured together (angles and distances between them). docs/measure.md.
    #[arg(long = "measure-polygon", value_name = "\"u,v u,v u,v …\"", value_parser = parse_polygon_arg, allow_hyphen_values = true)]
    pub measure_polygons: Vec<PolygonArg>,
    /// The image --measure-polygon's pixels are on: depth (the default), or rgb.
    #[arg(long, value_enum, value_name = "depth|rgb")]
    pub measure_image: Option<PolygonImage>,
    /// Find up to N (1–16) dominant planes on every measured frame, published as above.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=16))]
    pub measure_planes: Option<u64>,
    /// Dimension the boxes standing on the support plane on every measured frame.
    #[arg(long)]
    pub measure_boxes: bool,
    /// Measure only every N-th capture (planes cost about 3 ms a frame, boxes 10 ms).
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = parse_every)]
    pub measure_every: u64,
    /// The plane inlier threshold of live measurements.
    #[arg(long, value_name = "MM", default_value_t = 15.0, value_parser = parse_threshold_mm)]
    pub measure_threshold_mm: f64,
    /// Record to this MCAP file: raw frames, calibration, status, and the products chosen
    /// with --record-products. Ctrl-C (SIGINT) or SIGTERM finishes the file properly.
    #[arg(long, value_name = "OUT.mcap")]
    pub record: Option<PathBuf>,
    /// Record a ROS 2 bag too (or instead): an MCAP file of CDR-encoded sensor_msgs (depth,
    /// registered depth and colour Images, both CameraInfos, the coloured PointCloud2) and
    /// the camera's frames on /tf_static, which `ros2 bag play` reads (docs/ros2.md). A
    /// capture the disk is too slow for is dropped from it and counted. Several Kinects:
    /// BAG-ID.mcap each.
    #[arg(long, value_name = "BAG.mcap")]
    pub record_ros2: Option<PathBuf>,
    /// Replace the --record (and --record-ros2) file if it exists (never one of the run's
    /// inputs).
    #[arg(long)]
    pub force: bool,
    /// What to do when the recording cannot be written (a full disk, a failing drive): stop
    /// the run, or go on processing without recording. Either way it is reported at once.
    /// Default: continue while the run serves a live stream or Zenoh (a full disk ends a
    /// recording, never the daemon), stop otherwise. A recording a client started never
    /// stops the run.
    #[arg(long, value_enum, value_name = "POLICY")]
    pub on_record_error: Option<crate::daemon::OnRecordError>,
    /// Keep MB megabytes free on a recording's disk: no recording (--record, or one a
    /// client starts) begins with less free, and one that brings the disk below it records
    /// no more captures, its file finished whole, handled as --on-record-error says. 0
    /// keeps nothing free.
    #[arg(long, value_name = "MB", default_value_t = 256)]
    pub record_min_free: u64,
    /// Split the --record recording into files of about MB megabytes: OUT.mcap is written
    /// as OUT-0001.mcap, OUT-0002.mcap, … (numbers go on after those already there), each
    /// finished whole when the next begins.
    #[arg(long, value_name = "MB", value_parser = clap::value_parser!(u64).range(1..))]
    pub record_segment_size: Option<u64>,
    /// Split the --record recording into files of SECONDS of log time each, as
    /// --record-segment-size does (with both, whichever comes first).
    #[arg(long, value_name = "SECONDS", value_parser = clap::value_parser!(u64).range(1..))]
    pub record_segment_seconds: Option<u64>,
    /// Keep only the newest N finished segments of the --record recording, removing older
    /// ones as new ones finish (an always-on recording then holds a bounded share of the
    /// disk). Needs --record-segment-size or --record-segment-seconds.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub record_keep: Option<u64>,
    /// Processed products to record beside the raw frames (also in recordings that clients
    /// start); the cloud decimated as --cloud-decimation says.
    #[arg(long, value_enum, value_name = "PRODUCTS", default_value_t = ProductChoice::Raw)]
    pub record_products: ProductChoice,
    /// Keep every N-th row and column of the recorded point cloud.
    #[arg(long, value_name = "N", default_value_t = 4)]
    pub cloud_decimation: usize,
    /// The depth camera's pose on the robot: X,Y,Z in metres and ROLL,PITCH,YAW in degrees
    /// (ROS fixed-axis convention) of `camera_link` (the camera's body frame: x forward,
    /// y left, z up; the optical frames hang under it) in `base_link`. Published and recorded
    /// as a base_link → camera_link transform on /tf.
    #[arg(long, value_name = "X,Y,Z,ROLL,PITCH,YAW", value_parser = parse_pose, allow_hyphen_values = true)]
    pub camera_pose: Vec<nalgebra::Isometry3<f64>>,
    /// The camera's name in frame ids, as ROS drivers take it: NAME_link,
    /// NAME_depth_optical_frame and NAME_rgb_optical_frame (a letter, then letters, digits
    /// and underscores). Give each Kinect of a robot its own. Default: the name a replayed
    /// recording was made with, otherwise `camera`.
    #[arg(long, value_name = "NAME", value_parser = parse_camera_name)]
    pub camera_name: Vec<crate::channels::schema::CameraFrames>,
    /// Chunk compression of the recording.
    #[arg(long, value_enum, default_value_t = ChunkCompression::Zstd)]
    pub compression: ChunkCompression,
    /// Captures that may wait for the disk; when more are behind, new ones are not recorded
    /// (counted and reported).
    #[arg(long, value_name = "N", default_value_t = 30)]
    pub queue: usize,
    /// The folder where recordings that live clients start go (the /kinectd/start_recording
    /// service; a client names only the file, never a path, and never replaces one), created
    /// if missing and printed at the start. Default: $STATE_DIRECTORY under systemd, else
    /// $XDG_DATA_HOME/kinectd/recordings, else ~/.local/share/kinectd/recordings.
    #[arg(long, value_name = "DIR")]
    pub record_dir: Option<PathBuf>,
    /// Replay pace for recordings: a multiple of the recorded rate (1.0 = as recorded) or
    /// `max` (as fast as the pipeline runs).
    #[arg(
        long,
        value_name = "RATE",
        default_value = "1.0",
        value_parser = parse_rate,
        allow_negative_numbers = true
    )]
    pub rate: ReplayRate,
    /// Replay the recording again from the start when it ends (stop with --frames or Ctrl-C).
    #[arg(long = "loop")]
    pub looped: bool,
    /// Start the replay this many seconds after the recording's first message.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    pub start: Option<Duration>,
    /// End the replay this many seconds after the recording's first message.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    pub end: Option<Duration>,
    /// Wait for Enter on standard input before each capture.
    #[arg(long)]
    pub step: bool,
    /// Print a digest of every processed output (depth, registered depth, RGB, cloud), to
    /// compare runs bit for bit.
    #[arg(long)]
    pub digest: bool,
    /// What the Kinect (live or emulated) streams as depth: packed11 as the sensor sends it;
    /// unpacked11, one u16 per pixel unpacked on the host; packed10 / unpacked10, 10-bit
    /// disparity (recorded raw, not converted to metres: no published model relates it to
    /// distance); off (no depth, for --video-mode ir-1280x1024: video frames are recorded).
    #[arg(long, value_enum, value_name = "MODE", default_value_t = DepthModeArg::Packed11)]
    pub depth_mode: DepthModeArg,
    /// What the Kinect streams as video: bayer (640x480, 30 fps); bayer-1280x1024 (asked at
    /// 15 fps, about 10 delivered; registered with the RGB camera scaled ×2); uyvy (640x480
    /// YUV 4:2:2, 15 fps); ir (640x488 10-bit, 30 fps; colours nothing); ir-1280x1024 (needs
    /// --depth-mode off); off.
    #[arg(long, value_enum, value_name = "MODE", default_value_t = VideoModeArg::Bayer)]
    pub video_mode: VideoModeArg,
    /// Serve the live stream (Foxglove WebSocket protocol) on HOST:PORT; port 0 picks a free
    /// port, printed at the start. Anything but a loopback address lets other machines
    /// connect: give it only on a network you trust.
    #[arg(long, value_name = "HOST:PORT", default_value = crate::stream::server::DEFAULT_LISTEN)]
    pub listen: std::net::SocketAddr,
    /// Serve no live stream (whatever --listen, or a config file's `listen`, says).
    #[arg(long)]
    pub no_listen: bool,
    /// Keep the live stream's token in FILE (mode 0600; made when it does not exist), so it
    /// stays the same across restarts. Without it kinectd makes a new token at every start
    /// and writes it to $XDG_RUNTIME_DIR/kinectd/port-PORT.token (the service's
    /// $RUNTIME_DIRECTORY, else /tmp/kinectd-UID, made private). Control (service calls,
    /// parameter changes) needs the token; subscribing needs it too on an address other
    /// machines reach (docs/stream.md, "Access").
    #[arg(long, value_name = "FILE", conflicts_with = "no_auth")]
    pub token_file: Option<PathBuf>,
    /// No client controls this kinectd: service calls and parameter changes are refused.
    #[arg(long, conflicts_with = "no_auth")]
    pub read_only: bool,
    /// Any client controls this kinectd without the token (and, on an address other
    /// machines reach, watches without it): only where every client is trusted.
    #[arg(long)]
    pub no_auth: bool,
    /// Let web pages of ORIGIN (scheme://host[:port], or * for any) open the live stream,
    /// besides the daemon's own, Foxglove's and Lichtblick's. Repeatable.
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    pub allow_origin: Vec<String>,
    /// Serve at most N connections at once (handshakes included); more are refused with
    /// HTTP 503. Never so many that fewer than 64 file descriptors would stay for kinectd's
    /// own files under its limit (ulimit -n).
    #[arg(long, value_name = "N", default_value_t = crate::stream::server::DEFAULT_MAX_CLIENTS as u16, value_parser = clap::value_parser!(u16).range(1..=4096))]
    pub max_clients: u16,
    /// Close a live client that subscribes to nothing and sends nothing for SECONDS (0:
    /// never), so idle connections cannot pile up; a subscriber that only reads is never
    /// idle.
    #[arg(long, value_name = "SECONDS", default_value_t = crate::stream::server::DEFAULT_IDLE_TIMEOUT.as_secs())]
    pub idle_timeout: u64,
    /// JPEG quality (1-100) of the live /kinect/rgb/compressed channel.
    #[arg(long, value_name = "Q", default_value_t = 80, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg_quality: u8,
    /// How the live stream (WebSocket and Zenoh) encodes its images, camera infos, clouds
    /// and transforms: foxglove (Foxglove's protobuf schemas, as recordings hold them) or
    /// ros2 (sensor_msgs/Image, CompressedImage, CameraInfo, PointCloud2 and
    /// tf2_msgs/TFMessage, CDR with ros2msg schemas, the transforms on /tf_static; for ROS 2
    /// tools and Foxglove's ROS panels). Raw frames, calibration, status, motor and
    /// measurements are the same in both (docs/ros2.md).
    #[arg(long, value_enum, value_name = "FORMAT", default_value_t = MessageFormat::Foxglove)]
    pub stream_format: MessageFormat,
    /// Publish every channel on Zenoh too (docs/multihost.md; needs a kinectd built with
    /// `--features zenoh`): under PREFIX/ID/… (ID the Kinect's serial), calibration and
    /// transforms answered to late joiners, the services as queries on PREFIX/ID/@srv/NAME.
    #[arg(hide = NO_ZENOH, long)]
    pub zenoh: bool,
    /// The last chunk of a Kinect's Zenoh keys instead of its serial (letters, digits, - and
    /// _). Repeatable: one per source.
    #[arg(hide = NO_ZENOH, long = "zenoh-id", value_name = "ID", value_parser = parse_key_id, requires = "zenoh")]
    pub zenoh_id: Vec<String>,
    /// The ROS domain id of the topics that --zenoh with --stream-format ros2 publishes for
    /// ROS 2 nodes using rmw_zenoh (0-232; default: $ROS_DOMAIN_ID, else 0).
    #[arg(hide = NO_ZENOH, long = "ros-domain-id", value_name = "N", value_parser = clap::value_parser!(u32).range(0..=232))]
    pub ros_domain_id: Option<u32>,
    #[command(flatten)]
    pub zenoh_session: ZenohSessionArgs,
    #[command(flatten)]
    pub emulator: EmulatorArgs,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DepthModeArg {
    Packed11,
    Unpacked11,
    Packed10,
    Unpacked10,
    Off,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum VideoModeArg {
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
    pub fn sensor_modes(&self) -> crate::source::device::SensorModes {
        use crate::frame::{DepthFormat, Resolution, VideoFormat, VideoMode};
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
        crate::source::device::SensorModes { depth, video }
    }
}

pub fn parse_camera_name(text: &str) -> Result<crate::channels::schema::CameraFrames, String> {
    crate::channels::schema::CameraFrames::named(text)
}

pub fn parse_filter(text: &str) -> Result<crate::process::filter::FilterSpec, String> {
    text.parse().map_err(|e| format!("{e}"))
}

pub fn parse_rate(text: &str) -> Result<ReplayRate, String> {
    if text == "max" {
        return Ok(ReplayRate::Max);
    }
    match text.parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(ReplayRate::Factor(f)),
        _ => Err(format!("`{text}` is neither `max` nor a positive number")),
    }
}

/// Opens `spec`, the `index`-th source of the run (an emulated Kinect gets serial
/// EMULATED0000000N, N = index + 1, so several are told apart).
pub fn open_source(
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
    if !device && args.sensor_modes() != crate::source::device::SensorModes::default() {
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

pub fn recorder_options(args: &RunArgs) -> RecorderOptions {
    RecorderOptions {
        compression: args.compression,
        queue_captures: args.queue,
        products: RecordedProducts::chosen(args.record_products, args.cloud_decimation),
        min_free_bytes: args.record_min_free.saturating_mul(1_000_000),
        ..RecorderOptions::default()
    }
}

/// The files a run reads, which its recording must never replace.
pub fn run_inputs(args: &RunArgs) -> Vec<PathBuf> {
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
pub fn expand_sources(sources: &[PathBuf]) -> Result<Vec<PathBuf>, Box<dyn Error>> {
    let mut out = Vec::new();
    for source in sources {
        if source.as_os_str() != "live:all" {
            out.push(source.clone());
            continue;
        }
        let bus = crate::usb::libusb::LibusbBus::new()?;
        let connected = crate::usb::session::list_kinects(&bus)?.len();
        if connected == 0 {
            return Err("live:all: no Kinect is connected (kinectd info lists what is)".into());
        }
        out.extend((0..connected).map(|i| PathBuf::from(format!("live:{i}"))));
    }
    Ok(out)
}

/// `ROS_DOMAIN_ID`, as ROS 2 nodes read it: 0 when unset.
pub fn ros_domain_from_environment() -> Result<u32, Box<dyn Error>> {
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

pub fn run(args: RunArgs) -> CliResult {
    use crate::daemon::session::{self, Recording, SessionConfig};
    // Before anything can wait: a stop request must end every wait and finish the outputs.
    let stop = crate::stop::StopSignal::on_termination_signals()?;
    // The Zenoh options are checked (and a build without Zenoh refuses them) before any
    // source opens or the server starts.
    let zenoh = match args.zenoh {
        true => Some(args.zenoh_session.options()?),
        false => None,
    };
    let ros_graph = args.zenoh && args.stream_format == MessageFormat::Ros2;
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
        if record == bag || crate::output::same_file(record, bag) {
            return Err(format!(
                "--record and --record-ros2 are both {}: give them different files",
                bag.display()
            )
            .into());
        }
    }
    let segment_rule = crate::record::segments::SegmentRule {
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
        (Some(path), false) => Some(Recording::Planned(crate::output::PendingOutput::plan(
            path,
            crate::output::OutputKind::File,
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
        demosaic: args.demosaic,
        filters: args.filters.clone(),
        listen: (!args.no_listen).then_some(args.listen),
        access: crate::stream::access::AccessOptions {
            no_auth: args.no_auth,
            read_only: args.read_only,
            token_file: args.token_file.clone(),
            allow_origins: args.allow_origin.clone(),
        },
        max_clients: usize::from(args.max_clients),
        idle_timeout: (args.idle_timeout > 0)
            .then(|| std::time::Duration::from_secs(args.idle_timeout)),
        record_ros2: args.record_ros2.clone().map(|path| (path, args.force)),
        zenoh: zenoh.map(|options| crate::daemon::session::ZenohConfig {
            options,
            ids: args.zenoh_id.clone(),
            ros_domain,
        }),
        jpeg_quality: args.jpeg_quality,
        format: args.stream_format,
        camera_names: args.camera_name.clone(),
        camera_poses: args.camera_pose.clone(),
        record,
        recorder: recorder_options(&args),
        record_dir: args.record_dir.clone(),
        inputs: run_inputs(&args),
        run: crate::daemon::RunOptions {
            frames: args.frames,
            step: args.step,
            digest: args.digest,
            status_line: true,
            on_record_error: match args.on_record_error {
                Some(policy) => policy,
                None if !args.no_listen || args.zenoh => crate::daemon::OnRecordError::Continue,
                None => crate::daemon::OnRecordError::Stop,
            },
            label: None,
            measure: crate::daemon::measurements::LiveMeasureOptions {
                tasks: live_measure_tasks(&args),
                every: args.measure_every,
                planes: crate::measure::plane::PlaneOptions {
                    threshold_m: args.measure_threshold_mm * 1e-3,
                    ..Default::default()
                },
                ..Default::default()
            },
        },
        command_line: std::env::args().collect::<Vec<_>>().join(" "),
    };
    let outcome = session::run_session(sources, config, &stop, &mut |line| outln!("{line}"))?;
    Ok(outcome.exit)
}

/// The tasks `--measure-*` ask `run` to measure on every frame.
pub fn live_measure_tasks(args: &RunArgs) -> Vec<crate::measure::command::Task> {
    use crate::measure::command::Task;
    let mut tasks = Vec::new();
    if !args.measure_polygons.is_empty() {
        tasks.push(Task::Polygons(
            args.measure_polygons.iter().map(|p| p.0.clone()).collect(),
            args.measure_image.unwrap_or_default(),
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
