//! A long recording split into finished files (`run --record-segment-size` and
//! `--record-segment-seconds`): `take.mcap` is written as `take-0001.mcap`, `take-0002.mcap`,
//! …, each a whole recording (header, calibration, index) finished when the next begins;
//! `--record-keep N` removes the oldest finished ones beyond N, so an always-on recording
//! holds a bounded share of the disk. Numbers go on after the highest segment already in
//! the folder, so a restarted daemon never collides with what it wrote before.

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::output::{OutputKind, PendingOutput};
use crate::record::writer::{RecordError, Recorder, RecorderOptions, RecordingHeader};

/// When a segment ends and how many are kept.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SegmentRule {
    /// A segment ends once its file holds this many bytes.
    pub max_bytes: Option<u64>,
    /// A segment ends once it spans this much log time.
    pub max_duration: Option<Duration>,
    /// Finished segments kept (the oldest beyond them removed); `None`: all.
    pub keep: Option<usize>,
}

/// `take.mcap`'s segment `number`: `take-0001.mcap`.
pub fn segment_path(base: &Path, number: u32) -> PathBuf {
    let (stem, extension) = stem_and_extension(base);
    base.with_file_name(format!("{stem}-{number:04}{extension}"))
}

fn stem_and_extension(base: &Path) -> (String, String) {
    let stem = base
        .file_stem()
        .map_or_else(|| "kinectd".into(), |s| s.to_string_lossy().into_owned());
    let extension = base
        .extension()
        .map_or(String::new(), |e| format!(".{}", e.to_string_lossy()));
    (stem, extension)
}

/// The finished segments of `base` in its folder (names `STEM-NNNN.EXT`, regular files),
/// by number.
pub fn existing_segments(base: &Path) -> Vec<(u32, PathBuf)> {
    let (stem, extension) = stem_and_extension(base);
    let folder = match base.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let Ok(entries) = std::fs::read_dir(&folder) else {
        return Vec::new();
    };
    let mut found: Vec<(u32, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let digits = name
                .strip_prefix(&format!("{stem}-"))?
                .strip_suffix(&extension)?;
            let number = (digits.len() >= 4 && digits.bytes().all(|b| b.is_ascii_digit()))
                .then(|| digits.parse().ok())??;
            Some((number, e.path()))
        })
        .collect();
    found.sort();
    found
}

/// What a segmented recording did, for the run's report.
#[derive(Debug, Default)]
pub struct SegmentsReport {
    /// Segments finished before the last one (which is the run's recording), in order.
    pub finished: Vec<Result<crate::record::writer::RecordingReport, RecordError>>,
    /// Segments removed by `--record-keep`.
    pub removed: Vec<PathBuf>,
    /// What went wrong finishing or removing segments.
    pub problems: Vec<String>,
}

/// A recording being written as segments: how to start the next one, and the ones being
/// finished in the background.
pub struct Segments {
    base: PathBuf,
    rule: SegmentRule,
    header: RecordingHeader,
    options: RecorderOptions,
    inputs: Vec<PathBuf>,
    ground_truth: bool,
    next: u32,
    /// Log time of the current segment's first capture.
    started_nanos: Option<u64>,
    /// Segments whose writers are draining, each on a thread of its own so that capture
    /// never waits for a file to be finished.
    finishing: Vec<JoinHandle<Result<crate::record::writer::RecordingReport, RecordError>>>,
    report: SegmentsReport,
}

impl Segments {
    /// Starts the first segment of `base` (the number after the highest in its folder).
    pub fn start(
        base: &Path,
        rule: SegmentRule,
        header: &RecordingHeader,
        options: &RecorderOptions,
        inputs: &[PathBuf],
        ground_truth: bool,
    ) -> Result<(Segments, Recorder), RecordError> {
        let next = existing_segments(base).last().map_or(1, |(n, _)| n + 1);
        let mut segments = Segments {
            base: base.to_path_buf(),
            rule,
            header: header.clone(),
            options: options.clone(),
            inputs: inputs.to_vec(),
            ground_truth,
            next,
            started_nanos: None,
            finishing: Vec::new(),
            report: SegmentsReport::default(),
        };
        let first = segments.open_next()?;
        Ok((segments, first))
    }

    fn open_next(&mut self) -> Result<Recorder, RecordError> {
        let path = segment_path(&self.base, self.next);
        let pending = PendingOutput::plan(&path, OutputKind::File, &self.inputs, false, None)?;
        self.next += 1;
        self.started_nanos = None;
        Recorder::create(pending, &self.header, &self.options, self.ground_truth)
    }

    /// Whether `current` is due to end, at a capture of log time `nanos`.
    pub fn due(&mut self, current: &Recorder, nanos: u64) -> bool {
        let started = *self.started_nanos.get_or_insert(nanos);
        let by_time = self
            .rule
            .max_duration
            .is_some_and(|d| nanos.saturating_sub(started) >= d.as_nanos() as u64);
        let by_size = self
            .rule
            .max_bytes
            .is_some_and(|b| current.file_bytes() >= b);
        by_time || by_size
    }

    /// Starts the next segment and finishes `current` in the background; when the next
    /// cannot start, `current` goes on and the reason is returned.
    pub fn roll(&mut self, current: Recorder) -> (Recorder, Result<PathBuf, RecordError>) {
        match self.open_next() {
            Ok(next) => {
                let path = next.path().to_path_buf();
                self.collect_finished();
                let finishing = std::thread::Builder::new()
                    .name("kinectd-segment".into())
                    .spawn(move || current.finish());
                match finishing {
                    Ok(handle) => self.finishing.push(handle),
                    // The segment was finished where it was dropped, in the spawn's closure.
                    Err(e) => self.report.problems.push(format!(
                        "a segment was finished in the foreground (no thread for it: {e})"
                    )),
                }
                (next, Ok(path))
            }
            Err(e) => (current, Err(e)),
        }
    }

    /// Joins the segments finished so far and removes the oldest beyond `--record-keep`.
    fn collect_finished(&mut self) {
        let (done, running): (Vec<_>, Vec<_>) =
            self.finishing.drain(..).partition(|h| h.is_finished());
        self.finishing = running;
        for handle in done {
            let report = handle.join().unwrap_or_else(|_| {
                Err(RecordError::WriterGone {
                    path: self.base.clone(),
                })
            });
            self.report.finished.push(report);
        }
        self.prune();
    }

    fn prune(&mut self) {
        let Some(keep) = self.rule.keep else {
            return;
        };
        // What the run reads is never removed (a replay of an earlier segment).
        let finished: Vec<_> = existing_segments(&self.base)
            .into_iter()
            .filter(|(_, p)| !self.inputs.iter().any(|i| crate::output::same_file(p, i)))
            .collect();
        let excess = finished.len().saturating_sub(keep);
        for (_, path) in finished.into_iter().take(excess) {
            match std::fs::remove_file(&path) {
                Ok(()) => {
                    tracing::info!("{}: removed (--record-keep {keep})", path.display());
                    self.report.removed.push(path);
                }
                Err(e) => self
                    .report
                    .problems
                    .push(format!("{}: cannot remove: {e}", path.display())),
            }
        }
    }

    /// Waits for every segment being finished, removes the oldest beyond `--record-keep`
    /// (the run's last segment, finished by then, counts), and says what was done.
    pub fn finish(mut self) -> SegmentsReport {
        for handle in self.finishing.drain(..) {
            let report = handle.join().unwrap_or_else(|_| {
                Err(RecordError::WriterGone {
                    path: self.base.clone(),
                })
            });
            self.report.finished.push(report);
        }
        self.prune();
        self.report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn segments_are_numbered_beside_the_base_name() {
        let base = Path::new("/data/take.mcap");
        assert_eq!(segment_path(base, 1), Path::new("/data/take-0001.mcap"));
        assert_eq!(
            segment_path(base, 12345),
            Path::new("/data/take-12345.mcap")
        );
    }

    #[test]
    fn only_files_named_as_segments_of_the_base_are_found_in_order() {
        let dir = tempfile::tempdir().unwrap();
        for name in [
            "take-0002.mcap",
            "take-0010.mcap",
            "take-0001.mcap",
            "take.mcap",
            "take-01.mcap",
            "take-0003.mcap.partial",
            "other-0004.mcap",
            "take-00x5.mcap",
        ] {
            std::fs::write(dir.path().join(name), b"").unwrap();
        }
        std::fs::create_dir(dir.path().join("take-0007.mcap")).unwrap();
        let found: Vec<u32> = existing_segments(&dir.path().join("take.mcap"))
            .into_iter()
            .map(|(n, _)| n)
            .collect();
        assert_eq!(found, [1, 2, 10]);
    }
}
