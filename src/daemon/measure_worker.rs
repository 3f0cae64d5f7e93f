//! Measurements on a thread of their own, so that no measurement a client asks for (a big
//! polygon, a flood of box requests) ever holds up capture, recording or the stream. The
//! chain thread hands each capture that is due over a short bounded queue and takes the
//! results back between captures; when the queue is full a run's task skips that capture
//! and a request is refused saying so, both counted.

use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;

use crate::calib::KinectCalibration;
use crate::control::{Call, Request};
use crate::daemon::measurements::{LiveMeasureOptions, LiveMeasurements, Published};
use crate::frame::Capture;

/// Captures waiting to be measured: one measuring and one waiting keeps the thread busy
/// without letting a backlog (and the clouds it holds) grow.
const QUEUE: usize = 2;

/// One capture to measure: the run's tasks if it is due for them, and clients' requests.
struct Job {
    capture: Arc<Capture>,
    /// The capture's place in the run (for the `every` schedule and the JSON's `capture`).
    index: u64,
    due: bool,
    requests: Vec<Call>,
}

/// The chain thread's side of the measurement thread.
pub struct MeasureWorker {
    jobs: Option<SyncSender<Job>>,
    results: Receiver<Published>,
    thread: Option<JoinHandle<LiveMeasurements>>,
    /// The run's tasks are measured on every `every`-th capture; none when it has none.
    every: Option<u64>,
    /// Captures seen so far.
    captures: u64,
    /// Due captures skipped, and requests refused, because the thread was still busy.
    skipped: u64,
    refused: u64,
}

impl MeasureWorker {
    /// Starts the measurement thread for a source of calibration `calib`.
    pub fn start(
        calib: &KinectCalibration,
        options: LiveMeasureOptions,
    ) -> std::io::Result<MeasureWorker> {
        let every = (!options.tasks.is_empty()).then_some(options.every.max(1));
        let measurements = LiveMeasurements::new(calib, options);
        let (jobs, inbox) = mpsc::sync_channel(QUEUE);
        let (outbox, results) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("kinectd-measure".into())
            .spawn(move || measure_jobs(measurements, inbox, outbox))?;
        Ok(MeasureWorker {
            jobs: Some(jobs),
            results,
            thread: Some(thread),
            every,
            captures: 0,
            skipped: 0,
            refused: 0,
        })
    }

    /// Whether the next capture needs the cloud: the run's tasks are due, or `pending`
    /// requests wait for it.
    pub fn wants_next(&self, pending: bool) -> bool {
        pending || self.next_is_due()
    }

    fn next_is_due(&self) -> bool {
        self.every
            .is_some_and(|every| self.captures.is_multiple_of(every))
    }

    /// Hands `capture` to the measurement thread if it is due or `requests` wait for it;
    /// never waits. A full queue skips the run's tasks and refuses the requests.
    pub fn submit(&mut self, capture: &Arc<Capture>, requests: Vec<Call>) {
        let due = self.next_is_due();
        let index = self.captures;
        self.captures += 1;
        if !due && requests.is_empty() {
            return;
        }
        let Some(jobs) = &self.jobs else {
            return;
        };
        let job = Job {
            capture: Arc::clone(capture),
            index,
            due,
            requests,
        };
        match jobs.try_send(job) {
            Ok(()) => {}
            Err(TrySendError::Full(job) | TrySendError::Disconnected(job)) => {
                self.skipped += u64::from(job.due);
                for call in job.requests {
                    self.refused += 1;
                    call.answer(Err(
                        "the measurement thread is busy with earlier captures; ask again".into(),
                    ));
                }
            }
        }
    }

    /// The measurements made since the last call, to record and publish.
    pub fn results(&self) -> impl Iterator<Item = Published> + '_ {
        self.results.try_iter()
    }

    /// Waits for the measurements still queued; returns them and the report's lines. Later
    /// captures are no longer measured.
    pub fn finish(&mut self) -> (Vec<Published>, Vec<String>) {
        drop(self.jobs.take());
        let measurements = self.thread.take().and_then(|t| t.join().ok());
        let remaining: Vec<Published> = self.results.try_iter().collect();
        let mut lines = measurements.map_or_else(Vec::new, |m| m.report_lines());
        if self.skipped + self.refused > 0 {
            lines.push(format!(
                "measurements: {} due capture(s) skipped and {} request(s) refused while the measurement thread was busy",
                self.skipped, self.refused
            ));
        }
        (remaining, lines)
    }
}

/// The measurement thread: measures each job and sends the results back, answering each
/// request with its own, until the chain thread hangs up.
fn measure_jobs(
    mut measurements: LiveMeasurements,
    jobs: Receiver<Job>,
    results: mpsc::Sender<Published>,
) -> LiveMeasurements {
    for job in jobs {
        if job.due {
            for p in measurements.on_due_capture(&job.capture, job.index) {
                let _ = results.send(p);
            }
        }
        for call in job.requests {
            let Request::Measure { task, threshold_m } = &call.request else {
                continue;
            };
            match measurements.on_request(&job.capture, job.index, task, *threshold_m) {
                Ok(p) => {
                    call.answer(Ok(p.json.clone()));
                    let _ = results.send(p);
                }
                Err(why) => call.answer(Err(why)),
            }
        }
    }
    measurements
}
