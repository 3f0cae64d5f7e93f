//! A long recording split into finished files (`run --record-segment-size` and
//! `--record-segment-seconds`): `take.mcap` is written as `take-0001.mcap`, `take-0002.mcap`,
//! …, each a whole recording (header, calibration, index) finished when the next begins;
//! `--record-keep N` removes the oldest finished ones beyond N, so an always-on recording
//! holds a bounded share of the disk. Numbers go on after the highest segment already in
//! the folder, so a restarted daemon never collides with what it wrote before.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::channels::header::RecordingHeader;
use crate::output::{folder_of, OutputKind, PendingOutput};
use crate::record::writer::{RecordError, Recorder, RecorderOptions};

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

/// The number of the segment of `base` a file `name` is, and what follows its extension
/// (nothing for a finished segment, `.partial…` for one being written or cut off).
fn segment_number<'a>(base: &Path, name: &'a str) -> Option<(u32, &'a str)> {
    let (stem, extension) = stem_and_extension(base);
    let rest = name.strip_prefix(&stem)?.strip_prefix('-')?;
    let digits_end = rest
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(rest.len());
    let tail = rest[digits_end..].strip_prefix(extension.as_str())?;
    (digits_end >= 4)
        .then(|| rest[..digits_end].parse().ok().map(|n| (n, tail)))
        .flatten()
}

/// The files of `base`'s segments in its folder whose tail (after the extension) `wanted`
/// accepts, by number.
fn segment_files(base: &Path, wanted: impl Fn(&str) -> bool) -> Vec<(u32, PathBuf)> {
    let Ok(entries) = std::fs::read_dir(folder_of(base)) else {
        return Vec::new();
    };
    let mut found: Vec<(u32, PathBuf)> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let (number, tail) = segment_number(base, &name)?;
            wanted(tail).then(|| (number, e.path()))
        })
        .collect();
    found.sort();
    found
}

/// The finished segments of `base` in its folder (names `STEM-NNNN.EXT`, regular files),
/// by number.
pub fn existing_segments(base: &Path) -> Vec<(u32, PathBuf)> {
    segment_files(base, str::is_empty)
}

/// Unfinished segments of `base` an earlier run left (killed mid-segment):
/// `STEM-NNNN.EXT.partial…`, by number. They are numbered past and never removed: `kinectd
/// recover` makes whole files of them.
pub fn unfinished_segments(base: &Path) -> Vec<(u32, PathBuf)> {
    segment_files(base, |tail| tail.starts_with(".partial"))
}

/// The list of the segments this recording (of `base`) finished, beside them as
/// `STEM.segments`: `--record-keep` removes only files named there, never another file that
/// happens to be named like a segment (a recording a client started).
struct Manifest {
    path: PathBuf,
    folder: PathBuf,
    /// One segment's list is written by one thread at a time.
    lock: Mutex<()>,
}

impl Manifest {
    fn of(base: &Path) -> Manifest {
        let (stem, _) = stem_and_extension(base);
        let folder = folder_of(base);
        Manifest {
            path: folder.join(format!("{stem}.segments")),
            folder,
            lock: Mutex::new(()),
        }
    }

    /// The finished segments' file names, oldest first.
    fn names(&self) -> Vec<String> {
        std::fs::read_to_string(&self.path)
            .map(|t| {
                t.lines()
                    .map(str::to_string)
                    .filter(|l| !l.is_empty())
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Replaces the list (a whole new file renamed over the old, so it is never half written).
    fn write(&self, names: &[String]) -> std::io::Result<()> {
        let temp = self.path.with_extension("segments.partial");
        let mut text = names.join("\n");
        text.push('\n');
        std::fs::write(&temp, text)?;
        std::fs::rename(&temp, &self.path)
    }

    /// Adds a finished segment and removes the oldest beyond `keep` (never one of `inputs`);
    /// the files removed, and what went wrong.
    fn add_and_prune(
        &self,
        finished: &Path,
        keep: Option<usize>,
        inputs: &[PathBuf],
    ) -> (Vec<PathBuf>, Vec<String>) {
        let _one_at_a_time = self.lock.lock().unwrap_or_else(|p| p.into_inner());
        let mut names = self.names();
        if let Some(name) = finished.file_name().and_then(|n| n.to_str()) {
            names.push(name.to_string());
        }
        let (mut removed, mut problems) = (Vec::new(), Vec::new());
        if let Some(keep) = keep {
            let excess = names.len().saturating_sub(keep);
            let mut kept = Vec::new();
            for (k, name) in names.into_iter().enumerate() {
                let path = self.folder.join(&name);
                let read = inputs.iter().any(|i| crate::output::same_file(&path, i));
                if k >= excess || read {
                    kept.push(name);
                    continue;
                }
                match std::fs::remove_file(&path) {
                    Ok(()) => {
                        tracing::info!("{}: removed (--record-keep {keep})", path.display());
                        removed.push(path);
                    }
                    // Gone already (removed by hand): it leaves the list.
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                    Err(e) => {
                        problems.push(format!("{}: cannot remove: {e}", path.display()));
                        kept.push(name);
                    }
                }
            }
            names = kept;
        }
        if let Err(e) = self.write(&names) {
            problems.push(format!("{}: cannot write: {e}", self.path.display()));
        }
        (removed, problems)
    }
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

/// What a background finish hands back: the segment's report, what `--record-keep` removed
/// after it, and what went wrong.
type Finished = (
    Result<crate::record::writer::RecordingReport, RecordError>,
    Vec<PathBuf>,
    Vec<String>,
);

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
    manifest: Arc<Manifest>,
    /// Segments whose writers are draining, each on a thread of its own so that capture
    /// never waits for a file to be finished.
    finishing: Vec<JoinHandle<Finished>>,
    report: SegmentsReport,
}

impl Segments {
    /// Starts the first segment of `base`, numbered past every segment of it in its folder,
    /// finished or not; warns of unfinished ones an earlier run left.
    pub fn start(
        base: &Path,
        rule: SegmentRule,
        header: &RecordingHeader,
        options: &RecorderOptions,
        inputs: &[PathBuf],
        ground_truth: bool,
    ) -> Result<(Segments, Recorder), RecordError> {
        let unfinished = unfinished_segments(base);
        for (_, path) in &unfinished {
            eprintln!(
                "kinectd: warning: {}: an unfinished segment an earlier run left (`kinectd recover` makes a whole file of it; --record-keep leaves it)",
                path.display()
            );
        }
        let manifest = Manifest::of(base);
        let listed = manifest
            .names()
            .iter()
            .filter_map(|n| segment_number(base, n).map(|(number, _)| number))
            .max();
        let highest = existing_segments(base)
            .iter()
            .chain(&unfinished)
            .map(|(n, _)| *n)
            .chain(listed)
            .max();
        let mut segments = Segments {
            base: base.to_path_buf(),
            rule,
            header: header.clone(),
            options: options.clone(),
            inputs: inputs.to_vec(),
            ground_truth,
            next: highest.map_or(1, |n| n + 1),
            started_nanos: None,
            manifest: Arc::new(manifest),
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

    /// Starts the next segment and finishes `current` in the background (then lists it and
    /// removes the oldest beyond `--record-keep`); when the next cannot start, `current` goes
    /// on and the reason is returned.
    pub fn roll(&mut self, current: Recorder) -> (Recorder, Result<PathBuf, RecordError>) {
        match self.open_next() {
            Ok(next) => {
                let path = next.path().to_path_buf();
                self.collect_finished();
                let (manifest, keep, inputs) = (
                    Arc::clone(&self.manifest),
                    self.rule.keep,
                    self.inputs.clone(),
                );
                let finishing = std::thread::Builder::new()
                    .name("kinectd-segment".into())
                    .spawn(move || finish_and_prune(current, &manifest, keep, &inputs));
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

    /// Takes in the segments finished so far.
    fn collect_finished(&mut self) {
        let (done, running): (Vec<_>, Vec<_>) =
            self.finishing.drain(..).partition(|h| h.is_finished());
        self.finishing = running;
        for handle in done {
            self.take(handle);
        }
    }

    fn take(&mut self, handle: JoinHandle<Finished>) {
        let (report, removed, problems) = handle.join().unwrap_or_else(|_| {
            (
                Err(RecordError::WriterGone {
                    path: self.base.clone(),
                }),
                Vec::new(),
                Vec::new(),
            )
        });
        self.report.finished.push(report);
        self.report.removed.extend(removed);
        self.report.problems.extend(problems);
    }

    /// Waits for every segment being finished, lists `last` (the run's last segment, finished
    /// by then) and removes the oldest beyond `--record-keep`, and says what was done.
    pub fn finish(mut self, last: Option<&Path>) -> SegmentsReport {
        for handle in std::mem::take(&mut self.finishing) {
            self.take(handle);
        }
        if let Some(last) = last {
            let (removed, problems) =
                self.manifest
                    .add_and_prune(last, self.rule.keep, &self.inputs);
            self.report.removed.extend(removed);
            self.report.problems.extend(problems);
        }
        self.report
    }
}

/// Finishes a segment, lists it, and removes the oldest beyond `keep`: on its own thread.
fn finish_and_prune(
    segment: Recorder,
    manifest: &Manifest,
    keep: Option<usize>,
    inputs: &[PathBuf],
) -> Finished {
    let report = segment.finish();
    let path = match &report {
        Ok(r) => r.path.clone(),
        Err(RecordError::Failed { path, .. }) => path.clone(),
        Err(_) => return (report, Vec::new(), Vec::new()),
    };
    let (removed, problems) = manifest.add_and_prune(&path, keep, inputs);
    (report, removed, problems)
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
