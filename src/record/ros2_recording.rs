//! `kinectd run --record-ros2 BAG.mcap`: the live run recorded as a ROS 2 bag, beside (or
//! instead of) the kinectd recording. A sink of the pipeline: the chain hands it each
//! processed capture through a bounded queue and a writer thread encodes and writes it
//! ([`Ros2Bag`]), so the disk never holds the chain up; a capture that finds the queue full
//! is dropped and counted. The bag is written under a temporary name and takes its own only
//! when finished, so a run that fails leaves no partial bag behind its name.

use std::collections::VecDeque;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use crate::calib::KinectCalibration;
use crate::channels::catalogue::Stream;
use crate::channels::ros2_bag::Ros2Bag;
use crate::channels::schema::CameraFrames;
use crate::channels::sink::Sink;
use crate::frame::events::SideEvent;
use crate::frame::Capture;
use crate::output::PendingOutput;
use crate::process::demand::Demand;
use crate::record::writer::ChunkCompression;

/// Captures that may wait for the disk before new ones are dropped.
const QUEUE: usize = 30;

#[derive(Default)]
struct Queue {
    captures: VecDeque<Arc<Capture>>,
    closed: bool,
    dropped: u64,
    /// Why writing stopped, once it did.
    failed: Option<String>,
}

struct Shared {
    queue: Mutex<Queue>,
    /// Work for the writer, or the end.
    ready: Condvar,
    /// Room in the queue (for a source that waits for the disk).
    room: Condvar,
}

fn lock(m: &Mutex<Queue>) -> MutexGuard<'_, Queue> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A finished bag: where it is, its captures and messages; or why it is not.
type Written = Result<(PathBuf, u64, u64), String>;

pub struct Ros2Recording {
    shared: Arc<Shared>,
    /// A replay waits for the disk; a live source never does (it drops and counts).
    wait_for_disk: bool,
    thread: Option<JoinHandle<Written>>,
}

impl Ros2Recording {
    /// Starts the bag `pending` (its schemas and channels are written at once) and its
    /// writer thread; with `wait_for_disk` (an offline source) a full queue holds the chain
    /// up instead of dropping.
    pub fn create(
        mut pending: PendingOutput,
        calibration: KinectCalibration,
        frames: CameraFrames,
        compression: ChunkCompression,
        wait_for_disk: bool,
    ) -> Result<Ros2Recording, String> {
        let target = pending.target().display().to_string();
        let file = pending
            .take_file()
            .ok_or_else(|| format!("{target}: its temporary file was already taken"))?;
        let compression = match compression {
            ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
            ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
            ChunkCompression::None => None,
        };
        let bag = Ros2Bag::create(BufWriter::new(file), compression)
            .map_err(|e| format!("{target}: {e}"))?;
        let shared = Arc::new(Shared {
            queue: Mutex::new(Queue::default()),
            ready: Condvar::new(),
            room: Condvar::new(),
        });
        let writing = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("kinectd-ros2-bag".into())
            .spawn(move || write_bag(bag, pending, &calibration, &frames, &writing))
            .map_err(|e| format!("cannot start the ROS 2 bag's writer: {e}"))?;
        Ok(Ros2Recording {
            shared,
            wait_for_disk,
            thread: Some(thread),
        })
    }
}

/// The writer thread: each queued capture into the bag, then the bag finished and given its
/// name. On an error it stops writing (the captures after it are counted as dropped).
fn write_bag(
    mut bag: Ros2Bag<BufWriter<std::fs::File>>,
    pending: PendingOutput,
    calibration: &KinectCalibration,
    frames: &CameraFrames,
    shared: &Shared,
) -> Written {
    let target = pending.target().display().to_string();
    loop {
        let capture = {
            let mut q = lock(&shared.queue);
            while q.captures.is_empty() && !q.closed {
                q = shared.ready.wait(q).unwrap_or_else(|p| p.into_inner());
            }
            let next = q.captures.pop_front();
            shared.room.notify_one();
            match next {
                Some(c) => c,
                None => break,
            }
        };
        if let Err(e) = bag.capture(&capture, calibration, frames) {
            let message = format!("{target}: writing capture {}: {e}", bag.captures() + 1);
            let mut q = lock(&shared.queue);
            q.dropped += 1 + q.captures.len() as u64;
            q.captures.clear();
            q.failed = Some(message.clone());
            shared.room.notify_all();
            return Err(message);
        }
    }
    let (captures, messages) = (bag.captures(), bag.messages());
    let file = bag
        .finish()
        .map_err(|e| format!("{target}: finishing: {e}"))?
        .into_inner()
        .map_err(|e| format!("{target}: {}", e.into_error()))?;
    file.sync_all().map_err(|e| format!("{target}: {e}"))?;
    let path = pending.commit().map_err(|e| e.to_string())?;
    Ok((path, captures, messages))
}

impl Sink for Ros2Recording {
    fn demand(&self) -> Demand {
        Demand {
            rgb: true,
            registered_depth: true,
            points: true,
            ..Demand::NOTHING
        }
    }

    fn capture(&mut self, capture: &Arc<Capture>) {
        let mut q = lock(&self.shared.queue);
        while self.wait_for_disk && q.failed.is_none() && q.captures.len() >= QUEUE {
            q = self.shared.room.wait(q).unwrap_or_else(|p| p.into_inner());
        }
        if q.failed.is_some() || q.captures.len() >= QUEUE {
            q.dropped += 1;
        } else {
            q.captures.push_back(Arc::clone(capture));
        }
        drop(q);
        self.shared.ready.notify_one();
    }

    fn side_event(&mut self, _: &SideEvent) {}

    fn message(&mut self, _: Stream, _: u64, _: &[u8]) {}

    fn status(&mut self, _: u64, _: &serde_json::Value) {}

    fn status_fields(&self) -> Vec<(&'static str, serde_json::Value)> {
        vec![("ros2_bag_dropped", lock(&self.shared.queue).dropped.into())]
    }

    fn dropped(&self) -> Vec<String> {
        let q = lock(&self.shared.queue);
        let mut lines = Vec::new();
        if q.dropped > 0 {
            lines.push(format!(
                "ros2 bag: {} capture(s) not written (the disk was behind, or writing had failed)",
                q.dropped
            ));
        }
        if let Some(e) = &q.failed {
            lines.push(format!("ros2 bag: FAILED: {e}"));
        }
        lines
    }

    fn finish(mut self: Box<Self>) -> Vec<String> {
        lock(&self.shared.queue).closed = true;
        self.shared.ready.notify_one();
        let outcome = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(outcome)) => outcome,
            _ => Err("the ROS 2 bag's writer panicked".into()),
        };
        match outcome {
            Ok((path, captures, messages)) => vec![format!(
                "ros2 bag: {}: {captures} captures, {messages} messages (`ros2 bag play` reads it)",
                path.display()
            )],
            // Already said by `dropped` when it happened while the run went on.
            Err(e) if lock(&self.shared.queue).failed.is_some() => vec![format!(
                "ros2 bag: not written ({e}); its temporary file is removed"
            )],
            Err(e) => vec![format!("ros2 bag: FAILED: {e}; not written")],
        }
    }
}

impl Drop for Ros2Recording {
    fn drop(&mut self) {
        lock(&self.shared.queue).closed = true;
        self.shared.ready.notify_one();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
