//! `kinectd export fakenect|png|ply|ros2`: their options and what they report.

use std::path::PathBuf;

use clap::{Subcommand, ValueEnum};

use crate::console::{outln, print_warnings, progress_bar, CliResult};
use crate::errors::Outcome;

#[derive(Subcommand)]
pub enum ExportCommand {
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
        #[arg(long, value_name = "NEAR,FAR", requires = "colormap", value_parser = crate::export::colormap::parse_range, default_value = "0.5,4.5")]
        colormap_range: crate::export::colormap::DepthColouring,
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
pub enum ColormapArg {
    /// Google's Turbo: dark (near), blue, cyan, green, yellow, red, dark red (far).
    Turbo,
}

pub fn export(cmd: ExportCommand) -> CliResult {
    // Ctrl-C ends the export without leaving a half-written output.
    let stop = crate::stop::StopSignal::on_termination_signals()?;
    match cmd {
        ExportCommand::Fakenect {
            input,
            output,
            force,
        } => {
            let bar = progress_bar(None, "exporting");
            let report = crate::export::export_fakenect(&input, &output, force, |n| {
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
                crate::export::PlyLayout::Organized
            } else {
                crate::export::PlyLayout::ValidPoints
            };
            let (points, skipped) =
                crate::export::export_ply(&input, frame, &output, layout, force)?;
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
                crate::export::export_png(&input, frame, &output, force, colouring, |n| {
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
            let report = crate::export::ros2::export_ros2(&input, &output, force, |n| {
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
pub fn report_not_exported(skipped: &[String]) -> Outcome {
    outln!("not exported: {}", skipped.len());
    for reason in skipped {
        outln!("  {reason}");
    }
    Outcome::done(!skipped.is_empty())
}
