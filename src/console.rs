//! What every command shares on the terminal: standard output that a closed pipe ends quietly
//! ([`outln!`]), usage errors (exit status 2), progress bars, warnings, and the value parsers
//! several commands' options use.

use std::error::Error;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

use crate::errors::Outcome;

/// A build without the `zenoh` feature keeps its Zenoh options out of `--help` (they are
/// still parsed, so using one says the build lacks Zenoh rather than that it is unknown).
pub const NO_ZENOH: bool = cfg!(not(feature = "zenoh"));

pub fn parse_pose(text: &str) -> Result<nalgebra::Isometry3<f64>, String> {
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

pub fn parse_count(text: &str) -> Result<u64, String> {
    match text.parse::<u64>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!(
            "`{text}` is not a count (a whole number, 1 or more)"
        )),
    }
}

/// `--frames N`: a count of captures; 0 is refused rather than read as "none" or "all".
pub fn parse_frames(text: &str) -> Result<u64, String> {
    parse_count(text).map_err(|_| {
        format!("`{text}` is not a number of captures (1 or more); leave --frames out to stream until stopped")
    })
}

pub fn parse_seconds(text: &str) -> Result<Duration, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s >= 0.0 => Ok(Duration::from_secs_f64(s)),
        _ => Err(format!("`{text}` is not a number of seconds ≥ 0")),
    }
}

/// Standard output went away (`kinectd info x.mcap | head`): output stops, the work (a
/// recording in progress) goes on and finishes.
pub static STDOUT_CLOSED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Writes to standard output, without panicking when it is a closed pipe.
pub fn out(args: std::fmt::Arguments) {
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
        $crate::console::out(format_args!("{}\n", format_args!($($arg)*)))
    };
}
pub(crate) use outln;

pub type CliResult = Result<Outcome, Box<dyn Error>>;

/// Options that cannot be used together (exit status 2, as for clap's usage errors).
#[derive(Debug)]
pub struct Usage(pub String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl Error for Usage {}

pub fn usage(text: impl Into<String>) -> Box<dyn Error> {
    Box::new(Usage(text.into()))
}

/// Says on standard error what a user must hear before trusting the results.
pub fn print_warnings(warnings: &[String]) {
    for warning in warnings {
        eprintln!("kinectd: warning: {warning}");
    }
}

/// A progress bar on standard error, drawn only when standard error is a terminal (so pipes,
/// logs and tests see none of it).
pub fn progress_bar(len: Option<u64>, message: &'static str) -> ProgressBar {
    let template = match len {
        Some(_) => "{msg} [{bar:30}] {pos}/{len} frames, {eta} left",
        None => "{msg} {spinner} {pos} frames",
    };
    styled_progress_bar(len, message, template)
}

/// [`progress_bar`] with its own template (a bar when `len` is known, else a spinner).
pub fn styled_progress_bar(len: Option<u64>, message: &'static str, template: &str) -> ProgressBar {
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
