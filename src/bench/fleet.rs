//! `kinectd bench --fleet`: several daemons to one subscriber, on Zenoh and on the WebSocket
//! stream in the same run. For 1, 2 and 4 daemons (each a `kinectd run` child with an
//! emulated Kinect of its own serial streaming the desk scene at 30 fps, both transports on
//! loopback), one subscriber takes every daemon's full `/kinect/points` for a while, first
//! over one Zenoh session connected to all of them, then over one WebSocket connection per
//! daemon. Reported per transport and fleet size: clouds and MB per second in all, latency
//! from each capture's log time to the decoded cloud (p50, p99), and the clouds Zenoh's
//! sequence numbers say were missed.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use prost::Message as _;
use zenoh::Wait;

use crate::bench::live::{self, path_str, percentile, BenchError, Daemon};
use crate::channels::catalogue::Stream;
use crate::pubsub::{self, Attachment, Mode, PubSubOptions};

/// Time for a fleet to settle (sessions connected, the chain warm) before measuring.
const SETTLE: Duration = Duration::from_millis(1500);

/// What one transport delivered to the subscriber in one measurement.
#[derive(Default)]
struct Delivery {
    latencies_ms: Vec<f64>,
    bytes: u64,
    /// What the sequence numbers say never arrived (Zenoh's; the WebSocket stream has none).
    missed: Option<u64>,
}

impl Delivery {
    fn line(&mut self, transport: &str, daemons: usize, seconds: f64) -> String {
        self.latencies_ms.sort_by(f64::total_cmp);
        let clouds = self.latencies_ms.len();
        format!(
            "RESULT stage=fleet_{transport} daemons={daemons} clouds_per_s={:.1} mb_per_s={:.1} p50_ms={:.2} p99_ms={:.2} missed={} n={clouds} (of {} made at 30 fps)",
            clouds as f64 / seconds,
            self.bytes as f64 / seconds / 1e6,
            percentile(&self.latencies_ms, 0.5),
            percentile(&self.latencies_ms, 0.99),
            self.missed.map_or("n/a".into(), |m| m.to_string()),
            (30.0 * seconds) as usize * daemons,
        )
    }
}

/// A loopback TCP port free right now (for a daemon's Zenoh listener).
fn free_port() -> Result<u16, BenchError> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// Runs the fleet benchmark for `seconds` per measurement over fleets of `sizes` daemons.
pub fn run(
    exe: &Path,
    seconds: f64,
    sizes: &[usize],
    mut out: impl FnMut(String),
) -> Result<(), BenchError> {
    let frames = live::bench_frames()?;
    let dir = std::env::temp_dir().join(format!("kinectd-bench-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = (|| {
        let (pgm, bayer) = frames.write_for_emulator(&dir)?;
        for &n in sizes {
            measure(exe, seconds, n, (&pgm, &bayer), &mut out)?;
        }
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn measure(
    exe: &Path,
    seconds: f64,
    n: usize,
    (pgm, bayer): (&Path, &Path),
    out: &mut impl FnMut(String),
) -> Result<(), BenchError> {
    let frames_wanted = ((2.0 * seconds + 10.0) * 30.0) as u64;
    let mut daemons = Vec::new();
    let mut endpoints = Vec::new();
    for k in 0..n {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
        let serial = format!("FLEET{k:03}");
        daemons.push(Daemon::start(
            exe,
            &[
                "--source",
                "emulated",
                "--emulated-serial",
                &serial,
                "--real-time",
                "--emulated-depth",
                path_str(pgm)?,
                "--emulated-bayer",
                path_str(bayer)?,
                "--frames",
                &frames_wanted.to_string(),
                "--zenoh",
                "--zenoh-no-multicast",
                "--zenoh-listen",
                &endpoint,
            ],
        )?);
        endpoints.push(endpoint);
    }
    let result = (|| {
        let mut zenoh = zenoh_delivery(&endpoints, seconds)?;
        out(zenoh.line("zenoh", n, seconds));
        let urls: Vec<String> = daemons.iter().map(|d| d.url.clone()).collect();
        let mut websocket = websocket_delivery(&urls, seconds)?;
        out(websocket.line("websocket", n, seconds));
        Ok(())
    })();
    for d in daemons {
        d.stop();
    }
    result
}

/// One Zenoh session connected to every daemon, subscribed to every daemon's points.
fn zenoh_delivery(endpoints: &[String], seconds: f64) -> Result<Delivery, BenchError> {
    let options = PubSubOptions {
        mode: Mode::Peer,
        connect: endpoints.to_vec(),
        listen: Vec::new(),
        multicast_scouting: false,
        prefix: pubsub::DEFAULT_PREFIX.into(),
    };
    let session = pubsub::session::open(&options)?;
    let measuring = Arc::new(Mutex::new(None::<Instant>));
    let delivery = Arc::new(Mutex::new(Delivery::default()));
    let last: Arc<Mutex<BTreeMap<String, u64>>> = Arc::default();
    let key = format!("{}/*/points", pubsub::DEFAULT_PREFIX);
    let (on, into, seen) = (
        Arc::clone(&measuring),
        Arc::clone(&delivery),
        Arc::clone(&last),
    );
    let subscriber = session
        .declare_subscriber(key.as_str())
        .callback(move |sample| {
            let payload = sample.payload().to_bytes();
            let decoded = foxglove::messages::PointCloud::decode(&payload[..]).is_ok();
            let now = live::now_ns();
            let Some(a) = sample
                .attachment()
                .and_then(|a| Attachment::decode(&a.to_bytes()))
            else {
                return;
            };
            let previous = seen
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert(sample.key_expr().as_str().to_string(), a.sequence);
            if on.lock().unwrap_or_else(|p| p.into_inner()).is_none() || !decoded {
                return;
            }
            let mut d = into.lock().unwrap_or_else(|p| p.into_inner());
            d.latencies_ms
                .push(now.saturating_sub(a.log_time) as f64 * 1e-6);
            d.bytes += payload.len() as u64;
            if let Some(p) = previous {
                *d.missed.get_or_insert(0) += a.sequence.saturating_sub(p + 1);
            }
        })
        .wait()
        .map_err(|e| format!("zenoh: cannot subscribe to {key}: {e}"))?;
    std::thread::sleep(SETTLE);
    *measuring.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
    std::thread::sleep(Duration::from_secs_f64(seconds));
    *measuring.lock().unwrap_or_else(|p| p.into_inner()) = None;
    drop(subscriber);
    let _ = session.close().wait();
    let taken = std::mem::take(&mut *delivery.lock().unwrap_or_else(|p| p.into_inner()));
    Ok(taken)
}

/// One WebSocket connection per daemon, each on a thread of its own, subscribed to its
/// points.
fn websocket_delivery(urls: &[String], seconds: f64) -> Result<Delivery, BenchError> {
    let threads: Vec<_> = urls
        .iter()
        .cloned()
        .map(|url| {
            std::thread::spawn(move || {
                let started = Instant::now();
                let mut d = Delivery::default();
                let total = SETTLE.as_secs_f64() + seconds;
                live::listen(
                    &url,
                    &[Stream::Points.topic()],
                    total,
                    |_, time, payload| {
                        let decoded = foxglove::messages::PointCloud::decode(payload).is_ok();
                        if decoded && started.elapsed() >= SETTLE {
                            d.latencies_ms
                                .push(live::now_ns().saturating_sub(time) as f64 * 1e-6);
                            d.bytes += payload.len() as u64;
                        }
                        true
                    },
                )
                .map(|()| d)
                .map_err(|e| e.to_string())
            })
        })
        .collect();
    let mut all = Delivery::default();
    for t in threads {
        let d = t
            .join()
            .map_err(|_| "a WebSocket subscriber thread panicked")??;
        all.latencies_ms.extend(d.latencies_ms);
        all.bytes += d.bytes;
    }
    Ok(all)
}
