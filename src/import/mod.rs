//! Dataset import: any source (TUM, NYU, fakenect, a scene) recorded frame by frame into a
//! kinectd MCAP file with its calibration and metadata, nothing processed, nothing skipped
//! without saying so.

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;

use std::path::Path;

use crate::channels::codec;
use crate::channels::header::RecordingHeader;
use crate::output::{OutputKind, PendingOutput};
use crate::record::writer::{
    RecordError, RecordedProducts, Recorder, RecorderOptions, RecordingReport,
};
use crate::source::{FrameSource, SourceError};

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error(transparent)]
    Source(#[from] SourceError),
    #[error("cannot compute the products to record: {0}")]
    Products(String),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("interrupted: nothing was written (the recording would have been incomplete)")]
    Interrupted,
}

/// A pose to record on `/tf` at its own time.
pub struct TimedTransform {
    pub nanos: u64,
    pub parent: String,
    pub child: String,
    pub parent_from_child: nalgebra::Isometry3<f64>,
}

/// What an import wrote.
pub struct ImportReport {
    pub recording: RecordingReport,
    pub captures: u64,
    /// What the source skipped, with reasons.
    pub dropped: Vec<String>,
}

/// Where an import writes, and what.
pub struct ImportTarget<'a> {
    pub out: &'a Path,
    /// The files read, which `out` must never be.
    pub inputs: &'a [std::path::PathBuf],
    /// Replace an existing `out`.
    pub force: bool,
    /// Processed products recorded beside the raw frames.
    pub products: RecordedProducts,
}

/// Records every capture and side event of `source` into the target. An import waits for the
/// disk rather than dropping anything; the recording takes its name when it is complete.
pub fn import(
    source: &mut dyn FrameSource,
    dataset: &str,
    target: ImportTarget<'_>,
    transforms: &[TimedTransform],
    mut each: impl FnMut(u64, &mut Recorder) -> crate::stop::Progress,
) -> Result<ImportReport, ImportError> {
    let ImportTarget {
        out,
        inputs,
        force,
        products,
    } = target;
    let mut header =
        RecordingHeader::new(source.name(), source.calibration(), source.device_record());
    header
        .metadata
        .insert("imported_from".into(), dataset.to_string());
    let options = RecorderOptions {
        products,
        queue_captures: 4,
        wait_for_disk: true,
        keep_if_dropped: false,
        ..RecorderOptions::default()
    };
    let pending = PendingOutput::plan(out, OutputKind::File, inputs, force, None)
        .map_err(RecordError::from)?;
    let mut recorder = Recorder::create(pending, &header, &options, false)?;
    let mut chain = crate::process::chain::ProductsPass::new(products.any(), source.calibration())
        .map_err(|e| ImportError::Products(e.to_string()))?;
    let mut captures = 0;
    let mut pending = transforms.iter().peekable();
    loop {
        let next = source.next_capture()?;
        for event in source.side_events() {
            recorder.record_side_event(&event);
        }
        let Some(capture) = next else { break };
        let nanos = codec::unix_nanos(capture.depth.info.host_wall);
        while let Some(t) = pending.next_if(|t| t.nanos <= nanos) {
            let tf = codec::frame_transform(&t.parent, &t.child, &t.parent_from_child, t.nanos);
            recorder.record_transform(t.nanos, &tf);
        }
        chain.attach(&capture);
        recorder.record(&capture, Default::default());
        if each(captures, &mut recorder) == crate::stop::Progress::Stop {
            // Dropped unfinished, the recorder removes its file (keep_if_dropped is off).
            return Err(ImportError::Interrupted);
        }
        captures += 1;
    }
    for t in pending {
        let tf = codec::frame_transform(&t.parent, &t.child, &t.parent_from_child, t.nanos);
        recorder.record_transform(t.nanos, &tf);
    }
    Ok(ImportReport {
        recording: recorder.finish()?,
        captures,
        dropped: source.dropped().to_vec(),
    })
}
