//! `kinectd bench --live`: what the daemon's live stream costs, each figure beside its floor
//! measured in the same run.
//!
//! - Latency: from a capture's arrival (its depth frame's last USB packet, the log time) to
//!   the decoded `foxglove.PointCloud` at a loopback subscriber, p50 and p99. The floor is a
//!   bare [`LiveServer`] with no pipeline sending the same cloud bytes at 30 Hz, stamped when
//!   published. The same for the decimated cloud (every 4th row and column).
//! - CPU: per second of a 30 fps stream (an emulated Kinect, its USB packets included, with
//!   one cloud subscriber and a raw recording), as a share of one core; the floor is the bare
//!   server's threads sending the same bytes.
//! - Throughput: captures per second replaying a raw recording of the desk scene made by the
//!   emulated Kinect (so with its device calibration, as a user's recording is) at
//!   `--rate max` with a cloud subscriber.
//!
//! The daemon runs as a child process (`kinectd run`), measured through /proc.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use futures_util::{SinkExt, StreamExt};
use prost::Message as _;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::Message;

use crate::calib::KinectCalibration;
use crate::channels::catalogue::Stream;
use crate::channels::codec;
use crate::channels::schema::CameraFrames;
use crate::process::chain::Chain;
use crate::process::raw::unpack_11bit;
use crate::scene::render::Renderer;
use crate::scene::Scene;
use crate::stream::access::{AccessPolicy, ControlAccess, Token};
use crate::stream::protocol::{self, ServerText};
use crate::stream::server::{LiveChannel, LiveServer, ServerOptions};

pub(crate) type BenchError = Box<dyn std::error::Error>;

pub(crate) fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Percentile of sorted values.
pub(crate) fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Subscribes to `topics` and calls `each(topic, log_time, payload)` for every message until
/// it returns false or `seconds` pass.
pub(crate) fn listen(
    url: &str,
    topics: &[&str],
    seconds: f64,
    mut each: impl FnMut(&str, u64, &[u8]) -> bool,
) -> Result<(), BenchError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let mut request = url.into_client_request()?;
        request.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            protocol::SUBPROTOCOL.parse().expect("a valid header value"),
        );
        let address = url.trim_start_matches("ws://").to_string();
        let tcp = tokio::net::TcpStream::connect(address).await?;
        tcp.set_nodelay(true)?;
        let (mut ws, _) = tokio_tungstenite::client_async(request, tcp).await?;
        let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(seconds);
        let mut names = std::collections::BTreeMap::new();
        while let Ok(Some(message)) = tokio::time::timeout_at(deadline, ws.next()).await {
            match message? {
                Message::Text(text) => {
                    if let Ok(ServerText::Advertise(channels)) =
                        protocol::parse_server_text(text.as_str())
                    {
                        let mut pairs = Vec::new();
                        for c in channels
                            .iter()
                            .filter(|c| topics.contains(&c.topic.as_str()))
                        {
                            let id = names.len() as u32 + 1;
                            names.insert(id, c.topic.clone());
                            pairs.push((id, c.id));
                        }
                        ws.send(Message::text(protocol::subscribe(&pairs))).await?;
                    }
                }
                Message::Binary(bytes) => {
                    if let Ok((sub, time, payload)) = protocol::parse_message_data(&bytes) {
                        if let Some(topic) = names.get(&sub) {
                            if !each(topic, time, payload) {
                                break;
                            }
                        }
                    }
                }
                Message::Close(_) => break,
                _ => {}
            }
        }
        Ok::<(), BenchError>(())
    })
}

/// Milliseconds from each cloud's log time to its decoding here.
/// Milliseconds from each raw depth frame's capture to its decoding here: the path every
/// capture takes to the recorder too (the chain thread hands it to both).
fn raw_depth_latencies(url: &str, seconds: f64) -> Result<Vec<f64>, BenchError> {
    let mut latencies = Vec::new();
    listen(url, &[Stream::RawDepth.topic()], seconds, |_, time, _| {
        latencies.push(now_ns().saturating_sub(time) as f64 * 1e-6);
        true
    })?;
    latencies.sort_by(f64::total_cmp);
    Ok(latencies)
}

/// Clients that ask the daemon at `url` to measure (boxes and planes, the costliest) as
/// fast as it answers until `running` falls; their (answered, refused) calls.
fn flood_measurements(
    url: &str,
    clients: usize,
    running: &Arc<AtomicBool>,
) -> Vec<std::thread::JoinHandle<(u64, u64)>> {
    (0..clients)
        .map(|_| {
            let (url, running) = (url.to_string(), Arc::clone(running));
            std::thread::spawn(move || {
                let (mut answered, mut refused) = (0, 0);
                let requests = [r#"{"boxes":true}"#, r#"{"planes":4}"#];
                while running.load(Ordering::Relaxed) {
                    let request = requests[(answered + refused) as usize % 2];
                    match crate::client::call::call(&url, "/kinectd/measure", request) {
                        Ok(_) => answered += 1,
                        Err(_) => refused += 1,
                    }
                }
                (answered, refused)
            })
        })
        .collect()
}

/// The latest status report of the daemon at `url`.
fn latest_status(url: &str) -> Result<serde_json::Value, BenchError> {
    let mut status = None;
    listen(url, &[Stream::Status.topic()], 3.0, |_, _, payload| {
        status = serde_json::from_slice(payload).ok();
        status.is_none()
    })?;
    status.ok_or_else(|| "no status report within 3 s".into())
}

fn cloud_latencies(url: &str, stream: Stream, seconds: f64) -> Result<Vec<f64>, BenchError> {
    let mut latencies = Vec::new();
    listen(url, &[stream.topic()], seconds, |_, time, payload| {
        if foxglove::messages::PointCloud::decode(payload).is_ok() {
            latencies.push(now_ns().saturating_sub(time) as f64 * 1e-6);
        }
        true
    })?;
    latencies.sort_by(f64::total_cmp);
    Ok(latencies)
}

/// CPU time (user + system) of a process or thread from its /proc stat file, seconds.
fn cpu_seconds(stat: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(stat).ok()?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let rest = text.rsplit(')').next()?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf only reads a configuration value.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

/// CPU seconds so far per thread name of the process whose threads `/proc` lists in
/// `tasks` (threads of one name summed; a thread that ended is no longer counted).
fn cpu_by_thread(tasks: &Path) -> std::collections::BTreeMap<String, f64> {
    let mut by_name = std::collections::BTreeMap::new();
    for task in std::fs::read_dir(tasks).into_iter().flatten().flatten() {
        let name = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if let Some(cpu) = cpu_seconds(&task.path().join("stat")) {
            *by_name.entry(name.trim().to_string()).or_insert(0.0) += cpu;
        }
    }
    by_name
}

/// CPU seconds of this process's threads whose names start with one of `prefixes`.
fn threads_cpu(prefixes: &[&str]) -> f64 {
    cpu_by_thread(Path::new("/proc/self/task"))
        .into_iter()
        .filter(|(name, _)| prefixes.iter().any(|p| name.starts_with(p)))
        .map(|(_, cpu)| cpu)
        .sum()
}

/// The frames the benchmarks use: the desk scene as the sensor sends it, and its cloud
/// message as the daemon publishes it.
pub(crate) struct BenchFrames {
    disparity: Vec<u16>,
    bayer: Vec<u8>,
    cloud_message: Vec<u8>,
    decimated_message: Vec<u8>,
}

impl BenchFrames {
    /// The scene's frames as the emulated Kinect streams them (`--emulated-depth` PGM,
    /// `--emulated-bayer` mosaic), written into `dir`.
    pub(crate) fn write_for_emulator(&self, dir: &Path) -> Result<(PathBuf, PathBuf), BenchError> {
        let pgm = dir.join("depth.pgm");
        let mut bytes = b"P5\n640 480\n65535\n".to_vec();
        for d in &self.disparity {
            bytes.extend_from_slice(&d.to_be_bytes());
        }
        std::fs::write(&pgm, bytes)?;
        let bayer = dir.join("bayer.raw");
        std::fs::write(&bayer, &self.bayer)?;
        Ok((pgm, bayer))
    }
}

pub(crate) fn bench_frames() -> Result<BenchFrames, BenchError> {
    let scene = Scene::parse(
        Path::new("config/scenes/desk.toml"),
        crate::scene::DESK_SCENE,
    )?;
    let calib = KinectCalibration::kinect_v1_default();
    let frame = Renderer::new(&scene, &calib)?.render(0);
    let mut packed = vec![0u8; crate::frame::DepthMode::DEFAULT.frame_bytes()];
    crate::process::raw::pack_11bit(&frame.raw_depth, &mut packed)?;
    let mut disparity = vec![0u16; 640 * 480];
    unpack_11bit(&packed, &mut disparity)?;
    let source = crate::frame::SourceId::new("bench");
    let depth = crate::frame::RawDepthFrame {
        mode: crate::frame::DepthMode::DEFAULT,
        payload: packed,
        info: crate::frame::FrameInfo::untimed(source.clone()),
    };
    let video = crate::frame::RawVideoFrame {
        mode: crate::frame::VideoMode::DEFAULT,
        payload: frame.bayer.clone(),
        info: crate::frame::FrameInfo::untimed(source),
    };
    let out = Chain::new(&calib, Default::default())?.process(&depth, Some(&video))?;
    let (mut cloud_message, mut decimated_message) = (Vec::new(), Vec::new());
    let frame_id = CameraFrames::default().depth;
    codec::encode_point_cloud(&out.cloud, 1, &frame_id, 0, &mut cloud_message);
    let decimation = crate::channels::catalogue::POINTS_DECIMATION;
    codec::encode_point_cloud(&out.cloud, decimation, &frame_id, 0, &mut decimated_message);
    Ok(BenchFrames {
        disparity,
        bayer: frame.bayer,
        cloud_message,
        decimated_message,
    })
}

/// A `kinectd run` child serving on a free loopback port.
pub(crate) struct Daemon {
    child: Child,
    pub(crate) url: String,
    /// The URL with the daemon's token, for control.
    control_url: Arc<std::sync::Mutex<Option<String>>>,
}

impl Daemon {
    pub(crate) fn start(exe: &Path, args: &[&str]) -> Result<Daemon, BenchError> {
        let mut child = Command::new(exe)
            .args(["run", "--listen", "127.0.0.1:0"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()?;
        let stdout = child.stdout.take().expect("piped");
        let (tx, rx) = std::sync::mpsc::channel();
        let control_url = Arc::new(std::sync::Mutex::new(None));
        let said = Arc::clone(&control_url);
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let first_word = |l: &str| l.split_whitespace().next().unwrap_or("").to_string();
                if let Some(url) = line.strip_prefix("live: ") {
                    let _ = tx.send(first_word(url));
                }
                if let Some(url) = line.strip_prefix("token: ") {
                    *said.lock().unwrap_or_else(|p| p.into_inner()) = Some(first_word(url));
                }
            }
        });
        let url = rx
            .recv_timeout(Duration::from_secs(30))
            .map_err(|_| "the daemon did not say where it listens")?;
        Ok(Daemon {
            child,
            url,
            control_url,
        })
    }

    /// The URL with the token, once the daemon has said it.
    fn control_url(&self) -> Result<String, BenchError> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(url) = self
                .control_url
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .clone()
            {
                return Ok(url);
            }
            if Instant::now() > deadline {
                return Err("the daemon did not print its token".into());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn cpu(&self) -> f64 {
        cpu_seconds(Path::new(&format!("/proc/{}/stat", self.child.id()))).unwrap_or(f64::NAN)
    }

    /// CPU seconds so far per thread name (a thread that ended is not counted, which the
    /// per-process figure still holds).
    fn cpu_by_thread(&self) -> std::collections::BTreeMap<String, f64> {
        cpu_by_thread(Path::new(&format!("/proc/{}/task", self.child.id())))
    }

    pub(crate) fn stop(mut self) {
        // SAFETY: kill(2) on the child this process started and has not yet waited on.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        let _ = self.child.wait();
    }
}

/// Runs the live benchmarks for `seconds` each, printing RESULT lines through `out`.
pub fn run(exe: &Path, seconds: f64, mut out: impl FnMut(String)) -> Result<(), BenchError> {
    let frames = bench_frames()?;
    let dir = std::env::temp_dir().join(format!("kinectd-bench-live-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = measure(exe, seconds, &frames, &dir, &mut out);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn latency_lines(name: &str, latencies: &[f64], out: &mut impl FnMut(String)) {
    out(format!(
        "RESULT stage={name} p50_ms={:.3} p99_ms={:.3} n={}",
        percentile(latencies, 0.5),
        percentile(latencies, 0.99),
        latencies.len()
    ));
}

fn measure(
    exe: &Path,
    seconds: f64,
    frames: &BenchFrames,
    dir: &Path,
    out: &mut impl FnMut(String),
) -> Result<(), BenchError> {
    // The floor: a bare server sending the same cloud bytes at 30 Hz.
    let address = "127.0.0.1:0".parse()?;
    // Like the daemon's: subscribing open on loopback, and no one controls this one.
    let access = AccessPolicy::new(ControlAccess::NoOne(Token::generate()?), address, &[]);
    let options = ServerOptions::new(address, "bench", access);
    let server = Arc::new(LiveServer::start(
        options,
        &[Stream::Points, Stream::PointsDecimated].map(|stream| LiveChannel {
            device: 0,
            stream,
            topic: stream.topic().to_string(),
        }),
    )?);
    let url = format!("ws://{}", server.local_addr());
    let running = Arc::new(AtomicBool::new(true));
    let publisher = {
        let (server, running) = (Arc::clone(&server), Arc::clone(&running));
        let payload = frames.cloud_message.clone();
        let decimated = frames.decimated_message.clone();
        std::thread::Builder::new()
            .name("kinectd-floor".into())
            .spawn(move || {
                let start = Instant::now();
                let mut n = 0u32;
                while running.load(Ordering::Relaxed) {
                    server.publish(0, Stream::Points, now_ns(), &payload);
                    server.publish(0, Stream::PointsDecimated, now_ns(), &decimated);
                    n += 1;
                    let next = start + Duration::from_secs_f64(f64::from(n) / 30.0);
                    std::thread::sleep(next.saturating_duration_since(Instant::now()));
                }
            })?
    };
    let cpu_before = threads_cpu(&["kinectd-live", "kinectd-floor"]);
    let wall = Instant::now();
    let floor = cloud_latencies(&url, Stream::Points, seconds)?;
    let floor_cpu = (threads_cpu(&["kinectd-live", "kinectd-floor"]) - cpu_before)
        / wall.elapsed().as_secs_f64();
    let floor_decimated = cloud_latencies(&url, Stream::PointsDecimated, seconds)?;
    running.store(false, Ordering::Relaxed);
    let _ = publisher.join();
    latency_lines("live_cloud_latency_floor", &floor, out);
    latency_lines("live_decimated_cloud_latency_floor", &floor_decimated, out);

    // The daemon: an emulated Kinect streaming the same scene at 30 fps, recording raw.
    let (pgm, bayer) = frames.write_for_emulator(dir)?;
    let frames_wanted = ((2.0 * seconds + 5.0) * 30.0) as u64;
    // An emulated Kinect at 30 fps showing the bench frames, recording raw to `rec`.
    let emulated_kinect = |rec: &Path| -> Result<Daemon, BenchError> {
        Daemon::start(
            exe,
            &[
                "--source",
                "emulated",
                "--real-time",
                "--emulated-depth",
                path_str(&pgm)?,
                "--emulated-bayer",
                path_str(&bayer)?,
                "--frames",
                &frames_wanted.to_string(),
                "--record",
                path_str(rec)?,
            ],
        )
    };
    let daemon = emulated_kinect(&dir.join("bench.mcap"))?;
    // Let the stream settle before measuring.
    std::thread::sleep(Duration::from_millis(500));
    let (cpu_start, threads_start, wall) = (daemon.cpu(), daemon.cpu_by_thread(), Instant::now());
    let live = cloud_latencies(&daemon.url, Stream::Points, seconds)?;
    let elapsed = wall.elapsed().as_secs_f64();
    let daemon_cpu = (daemon.cpu() - cpu_start) / elapsed;
    let threads: Vec<String> = daemon
        .cpu_by_thread()
        .into_iter()
        .map(|(name, cpu)| {
            let before = threads_start.get(&name).copied().unwrap_or(0.0);
            (thread_role(&name), 100.0 * (cpu - before) / elapsed)
        })
        .filter(|(_, pct)| *pct >= 0.05)
        .map(|(role, pct)| format!("{role}:{pct:.1}"))
        .collect();
    let decimated = cloud_latencies(&daemon.url, Stream::PointsDecimated, seconds)?;
    daemon.stop();
    latency_lines("live_cloud_latency", &live, out);
    latency_lines("live_decimated_cloud_latency", &decimated, out);
    out(format!(
        "RESULT stage=live_cpu_30fps core_pct={:.1} floor_core_pct={:.1} threads_pct={} (daemon process: emulated Kinect and its USB packets, chain, one cloud subscriber, raw recording)",
        daemon_cpu * 100.0,
        floor_cpu * 100.0,
        threads.join(",")
    ));

    // Capture → recording while clients flood the daemon with measurement requests: the
    // raw frames' latency (the path to the recorder) quiet, then flooded, in one run.
    let daemon = emulated_kinect(&dir.join("flooded.mcap"))?;
    std::thread::sleep(Duration::from_millis(500));
    let quiet = raw_depth_latencies(&daemon.url, seconds)?;
    let flooding = Arc::new(AtomicBool::new(true));
    let flooders = flood_measurements(&daemon.control_url()?, 4, &flooding);
    let flooded = raw_depth_latencies(&daemon.url, seconds)?;
    flooding.store(false, Ordering::Relaxed);
    let (mut answered, mut refused) = (0, 0);
    for f in flooders {
        let (a, r) = f.join().unwrap_or((0, 0));
        answered += a;
        refused += r;
    }
    let status = latest_status(&daemon.url)?;
    daemon.stop();
    let (quiet_p99, flooded_p99) = (percentile(&quiet, 0.99), percentile(&flooded, 0.99));
    out(format!(
        "RESULT stage=live_recording_under_flood quiet_p50_ms={:.3} quiet_p99_ms={quiet_p99:.3} flooded_p50_ms={:.3} flooded_p99_ms={flooded_p99:.3} p99_ratio={:.2} measure_calls_answered={answered} refused={refused} captures_quiet={} captures_flooded={} dropped_by_chain={} dropped_by_pipeline={} dropped_by_recorder={} (emulated Kinect at 30 fps recording raw; 4 clients asking for boxes or 4 planes as fast as answered)",
        percentile(&quiet, 0.5),
        percentile(&flooded, 0.5),
        flooded_p99 / quiet_p99,
        quiet.len(),
        flooded.len(),
        status["dropped_by_chain"],
        status["dropped_by_pipeline"],
        status["dropped_by_recorder"],
    ));

    // Throughput: a raw recording of the scene as a Kinect records it (the emulated one's,
    // so it carries the device's calibration and replays through its tables, as a user's own
    // recording does), replayed as fast as the pipeline runs with a cloud subscriber.
    let raw = dir.join("desk-raw.mcap");
    let recorded = Command::new(exe)
        .args([
            "run",
            "--no-listen",
            "--source",
            "emulated",
            "--emulated-depth",
        ])
        .arg(&pgm)
        .arg("--emulated-bayer")
        .arg(&bayer)
        .args(["--frames", "30", "--record"])
        .arg(&raw)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()?;
    if !recorded.success() {
        return Err(format!("recording {} failed: {recorded}", raw.display()).into());
    }
    let daemon = Daemon::start(
        exe,
        &["--source", path_str(&raw)?, "--loop", "--rate", "max"],
    )?;
    let mut first: Option<(Instant, u64)> = None;
    let mut last = None;
    listen(
        &daemon.url,
        &[Stream::Points.topic(), Stream::Status.topic()],
        seconds,
        |topic, _, payload| {
            if topic == Stream::Status.topic() {
                let captures = serde_json::from_slice::<serde_json::Value>(payload)
                    .ok()
                    .and_then(|v| v["captures"].as_u64());
                if let Some(n) = captures {
                    let at = (Instant::now(), n);
                    if first.is_none() {
                        first = Some(at);
                    }
                    last = Some(at);
                }
            }
            true
        },
    )?;
    daemon.stop();
    // The rate is taken between two status reports (one a second): a shorter run has none.
    let rate = match (first, last) {
        (Some((t0, n0)), Some((t1, n1))) if t1 > t0 => {
            format!("{:.0}", (n1 - n0) as f64 / (t1 - t0).as_secs_f64())
        }
        _ => {
            format!("n/a (fewer than two status reports in {seconds} s: give --seconds 3 or more)")
        }
    };
    out(format!(
        "RESULT stage=live_captures_per_s_rate_max captures_per_s={rate} (replay of the emulated Kinect's raw recording of the desk scene, device tables, one cloud subscriber)"
    ));
    Ok(())
}

/// What a daemon thread does, from its name.
fn thread_role(name: &str) -> String {
    match name {
        "kinectd-pipelin" | "kinectd-pipeline" => "capture".into(),
        "kinectd-chain" => "chain".into(),
        "kinectd-recorde" | "kinectd-recorder" => "recorder".into(),
        "kinectd-publish" => "publisher".into(),
        "kinectd-live" => "server".into(),
        // The main thread waits; zstd's compression workers take its name.
        "kinectd" => "main+zstd".into(),
        other => other.to_string(),
    }
}

pub(crate) fn path_str(p: &Path) -> Result<&str, BenchError> {
    p.to_str()
        .ok_or_else(|| format!("{}: not UTF-8", p.display()).into())
}

/// The kinectd binary that runs the daemon: this one.
pub fn this_executable() -> std::io::Result<PathBuf> {
    std::env::current_exe()
}
