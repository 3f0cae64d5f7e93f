//! `kinectd measure` and `kinectd accuracy`: their options and what they print.

use std::path::PathBuf;
use std::time::Duration;

use crate::console::{outln, parse_pose, parse_seconds, styled_progress_bar, usage, CliResult};
use crate::errors::Outcome;

#[derive(clap::Args)]
pub struct AccuracyArgs {
    /// Write the report here instead of printing it (an existing file only with --force).
    #[arg(long, value_name = "FILE.md")]
    pub out: Option<PathBuf>,
    /// Replace an existing --out file.
    #[arg(long, requires = "out")]
    pub force: bool,
    /// Frames (independent sensor noise) per case.
    #[arg(long, value_name = "N", default_value_t = crate::measure::accuracy::DEFAULT_FRAMES, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub frames: u64,
    /// A reduced grid: one size of each kind; rectangles and corners at 1, 2 and 3.5 m turned
    /// 0, 30 and 45°, boxes at 1.5 and 2.5 m turned 30°.
    #[arg(long)]
    pub quick: bool,
    /// Worker threads; the machine's cores by default.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=64))]
    pub threads: Option<u64>,
}

#[derive(clap::Args)]
pub struct MeasureArgs {
    /// The recording.
    pub file: PathBuf,
    /// The capture to measure, counting from 0, or `all`.
    #[arg(long, value_name = "N|all", conflicts_with = "time")]
    pub frame: Option<String>,
    /// Measure the first capture at or after this many seconds from the first one.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    pub time: Option<Duration>,
    /// A polygon, "u,v u,v u,v …" in pixels of the depth image (or of --image). Repeatable.
    #[arg(long = "polygon", value_name = "\"u,v u,v u,v …\"", value_parser = parse_polygon_arg, allow_hyphen_values = true)]
    pub polygons: Vec<PolygonArg>,
    /// Points "x,y,z x,y,z …" in metres in the depth camera's optical frame, as a 3D view's
    /// clicks give them: two give the distance between the surface points under them (each
    /// snapped to the surface within a few pixels), three or more the polygon they outline,
    /// measured as --polygon measures one (a last point within 2 cm of the first closes it).
    #[arg(long, value_name = "\"x,y,z x,y,z …\"", value_parser = parse_points_arg, allow_hyphen_values = true, conflicts_with_all = ["polygons", "planes", "boxes"])]
    pub points: Option<PointsArg>,
    /// The image the polygons are drawn on: depth, or rgb (carried onto the depth image
    /// through the plane the RGB camera sees inside each).
    #[arg(long, value_enum, value_name = "depth|rgb")]
    pub image: Option<crate::measure::command::PolygonImage>,
    /// Find the dominant planes instead.
    #[arg(long, conflicts_with = "polygons")]
    pub planes: bool,
    /// Find the support plane (the largest: a floor, a table) and dimension the boxes
    /// standing on it: length × width on the plane, height above it, centre and yaw.
    #[arg(long, conflicts_with_all = ["polygons", "planes"])]
    pub boxes: bool,
    /// With --planes: at most this many (1–16).
    #[arg(long, value_name = "N", default_value_t = 4, requires = "planes", value_parser = clap::value_parser!(u64).range(1..=16))]
    pub max_planes: u64,
    /// A point within this distance of a plane belongs to it.
    #[arg(long, value_name = "MM", default_value_t = 15.0)]
    pub threshold_mm: f64,
    /// The pose of camera_link in base_link (as `kinectd run --camera-pose`): centroids are
    /// also given in the robot's frame.
    #[arg(long, value_name = "X,Y,Z,ROLL,PITCH,YAW", value_parser = parse_pose, allow_hyphen_values = true)]
    pub camera_pose: Option<nalgebra::Isometry3<f64>>,
    /// One JSON object per frame.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone)]
pub struct PolygonArg(pub Vec<(f64, f64)>);

#[derive(Clone)]
pub struct PointsArg(pub Vec<nalgebra::Point3<f64>>);

/// `--points`: two or more "x,y,z" triples in metres, separated by spaces.
pub fn parse_points_arg(text: &str) -> Result<PointsArg, String> {
    let points = text
        .split_whitespace()
        .map(|triple| {
            let values: Vec<f64> = triple
                .split(',')
                .map(|v| v.parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| format!("`{triple}` is not a point x,y,z in metres"))?;
            match values[..] {
                [x, y, z] if values.iter().all(|v| v.is_finite()) => {
                    Ok(nalgebra::Point3::new(x, y, z))
                }
                [_, _, _] => Err(format!("`{triple}` is not a finite point")),
                _ => Err(format!("`{triple}` is not a point x,y,z in metres")),
            }
        })
        .collect::<Result<Vec<_>, _>>()?;
    match points.len() {
        0 | 1 => Err(format!(
            "{} point(s): two give a distance, three or more a polygon",
            points.len()
        )),
        n if n > crate::measure::points::MAX_POINTS => Err(format!(
            "{n} points: at most {} (corners of a polygon, or two for a distance)",
            crate::measure::points::MAX_POINTS
        )),
        _ => Ok(PointsArg(points)),
    }
}

pub fn parse_every(text: &str) -> Result<u64, String> {
    match text.parse::<u64>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "`{text}` is not a number of captures: a whole number, 1 or more"
        )),
    }
}

pub fn parse_threshold_mm(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(mm) if mm.is_finite() && mm > 0.0 && mm <= 1000.0 => Ok(mm),
        _ => Err(format!(
            "`{text}` is not a threshold: a number of millimetres, 0 < MM ≤ 1000"
        )),
    }
}

pub fn parse_polygon_arg(text: &str) -> Result<PolygonArg, String> {
    crate::measure::command::parse_polygon(text).map(PolygonArg)
}

pub fn measure(args: MeasureArgs) -> CliResult {
    use crate::measure::command::{self, FrameChoice, MeasureOptions, Task};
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
    let task = match (args.points, args.planes, args.polygons.is_empty()) {
        (Some(PointsArg(points)), ..) => Task::Points(points),
        _ if args.boxes => Task::Boxes,
        (None, true, _) => Task::Planes(args.max_planes as usize),
        (None, false, false) => Task::Polygons(
            args.polygons.into_iter().map(|p| p.0).collect(),
            args.image.unwrap_or_default(),
        ),
        (None, false, true) => {
            return Err(usage(
                "say what to measure: --polygon \"u,v u,v u,v …\", --points \"x,y,z x,y,z …\", --planes or --boxes",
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
        planes: crate::measure::plane::PlaneOptions {
            threshold_m: args.threshold_mm * 1e-3,
            ..Default::default()
        },
        base_from_camera: args.camera_pose,
        json: args.json,
    };
    let stop = crate::stop::StopSignal::on_termination_signals()?;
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
    Ok(Outcome::done(report.refused > 0))
}

pub fn accuracy(args: AccuracyArgs) -> CliResult {
    use crate::measure::accuracy;
    let options = accuracy::AccuracyOptions {
        frames: args.frames,
        quick: args.quick,
        threads: args.threads.map_or_else(
            || std::thread::available_parallelism().map_or(1, |n| n.get()),
            |n| n as usize,
        ),
    };
    let stop = crate::stop::StopSignal::on_termination_signals()?;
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
    Ok(Outcome::done(missed? > 0))
}
