//! Real recorded frames for the emulated Kinect to stream instead of a rendered scene: raw
//! disparity images (PGM, as fakenect and the NYU dumps keep them) in turn, and a raw Bayer
//! mosaic as every video frame. With them, `run --source emulated` and the libusb stand-in
//! send a real device's frames through the whole driver.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;

use crate::frame::{DepthFormat, DepthMode, VideoFormat, VideoMode};
use crate::usb::emulator::FrameSupplier;

/// A 640×480 GRBG mosaic's size in bytes.
const BAYER_BYTES: usize = 640 * 480;

#[derive(Debug, Error)]
pub enum RecordedFramesError {
    #[error("no depth file given")]
    NoDepth,
    #[error("{}: {problem}", path.display())]
    File { path: PathBuf, problem: String },
    #[error(transparent)]
    Read(#[from] crate::fakenect::FakenectError),
}

/// Depth frames (raw disparity, one per file, streamed in turn) and an optional mosaic.
#[derive(Clone, Debug)]
pub struct RecordedFrames {
    depth: Arc<Vec<Vec<u16>>>,
    /// The same frames packed as the default 11-bit mode sends them, packed once: the
    /// stand-in for the camera should not cost the host what the camera's own chip does.
    packed11: Arc<Vec<Vec<u8>>>,
    bayer: Option<Arc<Vec<u8>>>,
}

impl RecordedFrames {
    /// Reads 640×480 raw disparity PGMs and, optionally, a raw 640×480 GRBG mosaic.
    pub fn load(
        depth: &[PathBuf],
        bayer: Option<&Path>,
    ) -> Result<RecordedFrames, RecordedFramesError> {
        if depth.is_empty() {
            return Err(RecordedFramesError::NoDepth);
        }
        let mut frames = Vec::with_capacity(depth.len());
        for path in depth {
            let bad = |problem: String| RecordedFramesError::File {
                path: path.clone(),
                problem,
            };
            let (w, h, raw) = crate::fakenect::read_depth(path)?;
            if (w, h) != (640, 480) {
                return Err(bad(format!("{w}x{h} depth; the camera streams 640x480")));
            }
            // Values past 11 bits cannot be sent: the sensor's "no data" is 2047.
            frames.push(raw.iter().map(|&r| r.min(2047)).collect());
        }
        let bayer = match bayer {
            Some(path) => {
                let bad = |problem: String| RecordedFramesError::File {
                    path: path.to_path_buf(),
                    problem,
                };
                let bytes = crate::input_file::read_bounded(path, BAYER_BYTES as u64)
                    .map_err(|e| bad(e.to_string()))?;
                if bytes.len() != BAYER_BYTES {
                    return Err(bad(format!(
                        "{} bytes; a raw 640x480 mosaic has {BAYER_BYTES}",
                        bytes.len()
                    )));
                }
                Some(Arc::new(bytes))
            }
            None => None,
        };
        let packed11 = frames
            .iter()
            .map(|raw: &Vec<u16>| {
                let mut packed = vec![0u8; DepthMode::DEFAULT.frame_bytes()];
                crate::process::raw::pack_11bit(raw, &mut packed).expect("11-bit values");
                packed
            })
            .collect();
        Ok(RecordedFrames {
            depth: Arc::new(frames),
            packed11: Arc::new(packed11),
            bayer,
        })
    }

    /// How many depth frames there are (they repeat after that).
    pub fn depth_frames(&self) -> usize {
        self.depth.len()
    }
}

impl FrameSupplier for RecordedFrames {
    fn depth(&mut self, index: u64, mode: DepthMode) -> Vec<u8> {
        let i = (index % self.depth.len() as u64) as usize;
        if mode == DepthMode::DEFAULT {
            return self.packed11[i].clone();
        }
        let raw = &self.depth[i];
        let mut packed = vec![0u8; mode.frame_bytes()];
        match mode.format {
            DepthFormat::Packed10 => {
                let ten: Vec<u16> = raw.iter().map(|&r| r.min(1023)).collect();
                crate::process::raw::pack_10bit(&ten, &mut packed).expect("10-bit values");
            }
            _ => crate::process::raw::pack_11bit(raw, &mut packed).expect("11-bit values"),
        }
        packed
    }

    fn video(&mut self, _index: u64, mode: VideoMode) -> Vec<u8> {
        match &self.bayer {
            Some(b) if mode.format == VideoFormat::BayerGrbg && b.len() == mode.frame_bytes() => {
                b.to_vec()
            }
            // Modes the recording has no frame for: mid-grey of the right size.
            _ => vec![128; mode.frame_bytes()],
        }
    }
}
