//! `kinectd info FILE` and `kinectd recover`, and the recorded-products choice the commands that
//! record share.

use crate::console::{out, outln, styled_progress_bar, CliResult};
use crate::errors::Outcome;

pub fn print_recording_report(report: &crate::record::writer::RecordingReport) {
    for line in report.lines() {
        outln!("{line}");
    }
}

pub fn info_recording(path: &std::path::Path, json: bool) -> CliResult {
    let info = crate::record::inspect::inspect(path)?;
    if json {
        outln!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        out(format_args!("{}", info.describe()));
    }
    Ok(Outcome::done(!info.finished))
}

pub fn recover(input: &std::path::Path, output: &std::path::Path, force: bool) -> CliResult {
    let bytes = std::fs::metadata(input).map_or(0, |m| m.len());
    let bar = styled_progress_bar(
        Some(bytes),
        "recovering",
        "{msg} [{bar:30}] {bytes}/{total_bytes}, {eta} left",
    );
    let report =
        crate::record::recover::recover(input, output, force, &mut |read| bar.set_position(read));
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
    Ok(Outcome::Done)
}
