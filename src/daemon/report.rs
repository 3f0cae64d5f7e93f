//! What a run says at its end, line by line: captures and coverage, timing, the recording,
//! the source's counters and every loss.

use crate::daemon::RunOutcome;

impl RunOutcome {
    /// The end-of-run report, in the order it is printed.
    pub fn report_lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        if self.interrupted {
            lines.push("interrupted: stopping and finishing every output".to_string());
        }
        lines.push(format!(
            "captures processed: {} ({} with colour)",
            self.captures, self.with_colour
        ));
        if self.raw_only > 0 {
            lines.push(format!(
                "captures kept raw (10-bit depth): {}",
                self.raw_only
            ));
        }
        if self.video_alone > 0 {
            lines.push(format!(
                "video frames without a depth frame: {}",
                self.video_alone
            ));
        }
        lines.push(format!(
            "valid depth: {:.1} % of pixels (mean)",
            self.valid_depth_pct
        ));
        if let Some(registered) = self.registered_pct {
            lines.push(format!(
                "registered depth: {registered:.1} % of RGB pixels (mean of {} capture(s) sampled)",
                self.registered_captures
            ));
        }
        if let Some(coloured) = self.coloured_pct {
            lines.push(format!(
                "coloured points: {coloured:.1} % of valid points (mean of {} capture(s) sampled)",
                self.coloured_captures
            ));
        }
        match (self.registered_pct, self.coloured_pct) {
            (None, None) => lines.push(
                "registered depth and cloud: not computed (no subscriber or recording asked for them)"
                    .to_string(),
            ),
            (None, Some(_)) => lines.push(
                "registered depth: not computed (only the cloud was asked for)".to_string(),
            ),
            (Some(_), None) => lines.push(
                "cloud: not computed (only the registered depth was asked for)".to_string(),
            ),
            (Some(_), Some(_)) => {}
        }
        if let Some(median) = self.median_ms {
            lines.push(format!(
                "processing: median {median:.3} ms per capture (one core, {} kernels; each capture computes only what was asked for then)",
                self.kernel
            ));
        }
        if let Some((skew, host_clock)) = self.skew {
            lines.push(format!(
                "depth→colour skew: median {skew:+.2} ms ({})",
                if host_clock {
                    "host times: the source has no device clock"
                } else {
                    "device clock"
                }
            ));
        }
        lines.push(format!("buffers allocated: {}", self.buffers_allocated));
        if let Some((digest, captures)) = self.digest {
            lines.push(format!(
                "output digest: fnv1a64 {digest:016x} over {captures} captures"
            ));
        }
        for stopped in &self.recordings_stopped {
            match stopped {
                Ok(report) => lines.extend(report.lines()),
                Err(e) => lines.push(format!("recording failed: {e}")),
            }
        }
        if let Some(segments) = &self.segments {
            lines.extend(segment_lines(segments));
        }
        if let Some(Ok(report)) = &self.recording {
            lines.extend(report.lines());
        }
        lines.extend(self.sink_lines.iter().cloned());
        lines.extend(self.measurement_lines.iter().cloned());
        lines.extend(self.source_statistics.iter().cloned());
        lines.push(format!("dropped by the source: {}", self.dropped.len()));
        lines.extend(self.dropped.iter().map(|r| format!("  {r}")));
        if !self.pipeline_dropped.is_empty() {
            lines.push("dropped in the pipeline:".to_string());
            lines.extend(self.pipeline_dropped.iter().map(|r| format!("  {r}")));
        }
        if !self.unprocessed.is_empty() {
            lines.push(format!("not processed: {}", self.unprocessed.len()));
            lines.extend(self.unprocessed.iter().map(|r| format!("  {r}")));
        }
        lines
    }

    /// Whether anything was lost: frames the source dropped, captures or messages the
    /// recorder could not write, captures the chain could not process.
    pub fn lost_anything(&self) -> bool {
        let segments = self.segments.iter().flat_map(|s| &s.finished);
        let recorder_dropped: u64 = self
            .recording
            .iter()
            .chain(&self.recordings_stopped)
            .chain(segments)
            .map(|r| match r {
                Ok(r) => r.captures_dropped + r.messages_dropped + r.captures_below_reserve,
                Err(_) => 1,
            })
            .sum();
        !self.dropped.is_empty()
            || !self.pipeline_dropped.is_empty()
            || recorder_dropped > 0
            || !self.unprocessed.is_empty()
    }
}

/// What a segmented recording did, in a few lines however many segments there were: how
/// many were finished before the last (first and last named), how many `--record-keep`
/// removed, and every failure.
fn segment_lines(segments: &crate::record::segments::SegmentsReport) -> Vec<String> {
    let name = |p: &std::path::Path| p.display().to_string();
    let span = |paths: &[std::path::PathBuf]| match paths {
        [] => String::new(),
        [one] => format!(" ({})", name(one)),
        [first, .., last] => format!(" ({} … {})", name(first), name(last)),
    };
    let finished: Vec<std::path::PathBuf> = segments
        .finished
        .iter()
        .filter_map(|r| r.as_ref().ok().map(|r| r.path.clone()))
        .collect();
    let mut lines = Vec::new();
    if !finished.is_empty() {
        lines.push(format!(
            "segments finished before the last: {}{}",
            finished.len(),
            span(&finished)
        ));
    }
    if !segments.removed.is_empty() {
        lines.push(format!(
            "segments removed by --record-keep: {}{}",
            segments.removed.len(),
            span(&segments.removed)
        ));
    }
    for failed in segments.finished.iter().filter_map(|r| r.as_ref().err()) {
        lines.push(format!("segment failed: {failed}"));
    }
    lines.extend(segments.problems.iter().map(|p| format!("segments: {p}")));
    lines
}
