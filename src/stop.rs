//! Stopping at any moment. SIGINT and SIGTERM set a flag instead of killing the process; every
//! place that can wait (a replay pacing a long gap, a device that was unplugged, `--step`
//! waiting for Enter) waits in short slices and looks at the flag between them, so a stop
//! request ends the run within a fraction of a second and the outputs are finished.

use std::io::BufRead;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How long a wait goes on before it looks at the flag again.
const SLICE: Duration = Duration::from_millis(20);

/// A request to stop, shared by the signal handlers, the run loop and the sources.
#[derive(Clone, Debug, Default)]
pub struct StopSignal {
    flag: Arc<AtomicBool>,
}

impl StopSignal {
    /// A signal nobody raises but the caller (tests, library users).
    pub fn new() -> StopSignal {
        StopSignal::default()
    }

    /// A signal raised by SIGINT (Ctrl-C) and SIGTERM.
    pub fn on_termination_signals() -> std::io::Result<StopSignal> {
        let stop = StopSignal::new();
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(signal, Arc::clone(&stop.flag))?;
        }
        Ok(stop)
    }

    pub fn raise(&self) {
        self.flag.store(true, Ordering::SeqCst);
    }

    pub fn is_raised(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }

    /// Sleeps for `duration` unless a stop is requested first; returns whether the whole
    /// time passed.
    pub fn sleep(&self, duration: Duration) -> bool {
        let until = Instant::now() + duration;
        loop {
            if self.is_raised() {
                return false;
            }
            let now = Instant::now();
            if now >= until {
                return true;
            }
            std::thread::sleep((until - now).min(SLICE));
        }
    }
}

/// What a long offline job's progress callback answers: go on, or stop (the job then ends
/// with an error and leaves no half-written output).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    Continue,
    Stop,
}

impl StopSignal {
    /// The answer for a progress callback: stop once a stop was requested.
    pub fn progress(&self) -> Progress {
        if self.is_raised() {
            Progress::Stop
        } else {
            Progress::Continue
        }
    }
}

/// What a wait for a line of input ended with.
#[derive(Debug, PartialEq, Eq)]
pub enum LineWait {
    Line,
    EndOfInput,
    Stopped,
}

/// Lines of standard input read on a thread of their own, so waiting for one can be stopped.
pub struct InputLines {
    lines: mpsc::Receiver<std::io::Result<String>>,
}

impl InputLines {
    /// Starts reading standard input. Only call it when input is wanted: the thread keeps
    /// reading for the life of the process.
    pub fn stdin() -> InputLines {
        let (sender, lines) = mpsc::sync_channel(1);
        std::thread::Builder::new()
            .name("kinectd-stdin".into())
            .spawn(move || {
                let stdin = std::io::stdin();
                let mut lock = stdin.lock();
                loop {
                    let mut line = String::new();
                    let read = lock.read_line(&mut line);
                    let end = matches!(read, Ok(0) | Err(_));
                    if sender.send(read.map(|_| line)).is_err() || end {
                        return;
                    }
                }
            })
            .expect("a thread can be started");
        InputLines { lines }
    }

    /// Waits for the next line, the end of input, or a stop request.
    pub fn next(&self, stop: &StopSignal) -> std::io::Result<LineWait> {
        loop {
            if stop.is_raised() {
                return Ok(LineWait::Stopped);
            }
            match self.lines.recv_timeout(SLICE) {
                Ok(Ok(line)) if line.is_empty() => return Ok(LineWait::EndOfInput),
                Ok(Ok(_)) => return Ok(LineWait::Line),
                Ok(Err(e)) => return Err(e),
                Err(mpsc::RecvTimeoutError::Timeout) => continue,
                Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(LineWait::EndOfInput),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sleep_ends_soon_after_a_stop_request() {
        let stop = StopSignal::new();
        let raiser = stop.clone();
        let started = Instant::now();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            raiser.raise();
        });
        assert!(!stop.sleep(Duration::from_secs(30)));
        assert!(started.elapsed() < Duration::from_secs(2));
    }

    #[test]
    fn a_sleep_without_a_stop_request_lasts_its_time() {
        let stop = StopSignal::new();
        let started = Instant::now();
        assert!(stop.sleep(Duration::from_millis(60)));
        assert!(started.elapsed() >= Duration::from_millis(60));
    }
}
