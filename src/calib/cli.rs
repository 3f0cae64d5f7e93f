//! `kinectd calib show|convert`, and the `--calib` loading every command that takes one shares.

use std::error::Error;
use std::path::PathBuf;

use clap::Subcommand;

use crate::calib::files;
use crate::console::{out, outln, CliResult};
use crate::errors::Outcome;

#[derive(Subcommand)]
pub enum CalibCommand {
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

pub fn load_calibration(
    paths: &[PathBuf],
) -> Result<Option<crate::calib::KinectCalibration>, Box<dyn Error>> {
    if paths.is_empty() {
        return Ok(None);
    }
    let loaded = files::load(paths)?;
    for note in &loaded.notes {
        eprintln!("kinectd: note: {note}");
    }
    Ok(Some(loaded.calibration))
}

pub fn calib_show(paths: &[PathBuf]) -> CliResult {
    let loaded = files::load(paths)?;
    out(format_args!("{}", files::describe(&loaded.calibration)));
    for note in &loaded.notes {
        outln!("note: {note}");
    }
    Ok(Outcome::Done)
}

pub fn calib_convert(paths: &[PathBuf], output: &std::path::Path, force: bool) -> CliResult {
    let loaded = files::load(paths)?;
    for note in &loaded.notes {
        eprintln!("kinectd: note: {note}");
    }
    files::write_toml(&loaded.calibration, output, paths, force)?;
    outln!("wrote {}", output.display());
    Ok(Outcome::Done)
}
