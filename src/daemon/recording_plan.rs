//! How recordings that clients start (`/kinectd/start_recording`) are made: in the daemon's
//! folder, named safely, never onto an input nor over an existing file.

use std::path::{Path, PathBuf};

use crate::channels::header::RecordingHeader;
use crate::output::{OutputError, OutputKind, PendingOutput};
use crate::record::writer::{ProductChoice, RecordedProducts, Recorder, RecorderOptions};

/// How recordings that clients start are made: in one folder, with the run's header and
/// options, never onto one of the run's inputs nor over an existing file.
pub struct RecordingPlan {
    pub folder: PathBuf,
    pub header: RecordingHeader,
    pub options: RecorderOptions,
    pub inputs: Vec<PathBuf>,
    pub ground_truth: bool,
    /// The Kinect's id in a session of several: its recordings are named NAME-ID.mcap.
    pub kinect: Option<String>,
}

impl RecordingPlan {
    /// Starts a recording named `name` (a plain `.mcap` file name: no folders) in the
    /// folder, or `kinectd-YYYYMMDD-HHMMSS.mcap` (UTC) when none is given.
    pub fn start(
        &self,
        name: Option<&str>,
        products: Option<ProductChoice>,
    ) -> Result<Recorder, String> {
        let name = match name {
            Some(n) => checked_name(n)?.to_string(),
            None => timestamped_name(std::time::SystemTime::now()),
        };
        let name = match &self.kinect {
            Some(id) => format!("{}-{id}.mcap", name.trim_end_matches(".mcap")),
            None => name,
        };
        let path = self.folder.join(&name);
        let pending = PendingOutput::plan(&path, OutputKind::File, &self.inputs, false, None)
            .map_err(|e| match e {
                // A client cannot force: recordings are never replaced from afar.
                OutputError::Exists { path } => format!(
                    "{}: already exists; a client never replaces a file, name another",
                    path.display()
                ),
                other => other.to_string(),
            })?;
        let mut options = self.options.clone();
        if let Some(choice) = products {
            options.products = RecordedProducts::chosen(choice, options.products.cloud_decimation);
        }
        let mut header = self.header.clone();
        header
            .metadata
            .insert("started_by".into(), "a live client".into());
        Recorder::create(pending, &header, &options, self.ground_truth).map_err(|e| e.to_string())
    }
}

/// A client's file name, refused when it could reach outside the folder, is not MCAP, or
/// holds control characters (a newline in a name would forge lines in the daemon's log).
fn checked_name(name: &str) -> Result<&str, String> {
    if name.chars().any(char::is_control) || name.len() > 255 {
        let shown: String = name.escape_debug().take(80).collect();
        return Err(format!(
            "\"{shown}\" is no file name for a recording: control characters or over 255 bytes"
        ));
    }
    let plain = Path::new(name).file_name().and_then(|n| n.to_str()) == Some(name);
    if !plain || name.starts_with('.') {
        return Err(format!(
            "`{name}` is not a plain file name: recordings go in the daemon's recording folder"
        ));
    }
    if !name.ends_with(".mcap") {
        return Err(format!("`{name}`: a recording's name ends in .mcap"));
    }
    Ok(name)
}

/// `kinectd-YYYYMMDD-HHMMSS.mcap` for a UTC time.
fn timestamped_name(time: std::time::SystemTime) -> String {
    let secs = time
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rest) = (secs / 86_400, secs % 86_400);
    let (y, m, d) = civil_from_days(days as i64);
    format!(
        "kinectd-{y:04}{m:02}{d:02}-{:02}{:02}{:02}.mcap",
        rest / 3600,
        rest / 60 % 60,
        rest % 60
    )
}

/// The proleptic Gregorian date of a day count since 1970-01-01 (Howard Hinnant's
/// days-to-civil algorithm).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recording_names_must_be_plain_mcap_file_names() {
        assert_eq!(checked_name("take-1.mcap"), Ok("take-1.mcap"));
        for bad in [
            "../x.mcap",
            "/tmp/x.mcap",
            "a/b.mcap",
            ".hidden.mcap",
            "x.txt",
            "",
        ] {
            assert!(checked_name(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_recording_name_with_a_control_character_is_refused_shown_escaped() {
        let e = checked_name("take.mcap\nkinectd: error: forged line.mcap").unwrap_err();
        assert!(e.contains("\\n") && !e.contains('\n'), "{e}");
        assert!(checked_name("tab\tname.mcap").is_err());
        assert!(checked_name(&format!("{}.mcap", "a".repeat(300))).is_err());
    }

    #[test]
    fn timestamped_names_are_utc_dates() {
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_797_379_200 + 3_723);
        assert_eq!(timestamped_name(t), "kinectd-20261216-010203.mcap");
        assert_eq!(
            timestamped_name(std::time::UNIX_EPOCH + std::time::Duration::from_secs(951_782_400)),
            "kinectd-20000229-000000.mcap"
        );
    }
}
