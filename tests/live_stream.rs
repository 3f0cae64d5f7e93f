//! The live stream as its clients see it: `kinectd run` serving the Foxglove WebSocket
//! protocol on loopback, subscribed to by the Foxglove project's own client, by
//! `kinectd subscribe`, and by misbehaving clients.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use kinectd::channels::catalogue::Stream;

mod common;

use common::{kinectd, repo, run_offline, text};

/// A `kinectd run` serving on a free loopback port.
struct Daemon {
    child: Child,
    url: String,
    /// Everything the daemon printed so far.
    stdout: Arc<Mutex<String>>,
    /// Taken when the daemon is waited for.
    stderr: Option<std::thread::JoinHandle<String>>,
}

/// A test that fails before it stops its daemon must not leave it running.
impl Drop for Daemon {
    fn drop(&mut self) {
        if self.stderr.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

impl Daemon {
    fn start(args: &[&str]) -> Daemon {
        Daemon::start_with(args, |_| {})
    }

    /// Starts a daemon whose command `adjust` changes first (its environment, say).
    fn start_with(args: &[&str], adjust: impl FnOnce(&mut Command)) -> Daemon {
        let mut command = Command::new(env!("CARGO_BIN_EXE_kinectd"));
        command
            .args(["run", "--listen", "127.0.0.1:0"])
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        adjust(&mut command);
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("kinectd runs");
        let stdout = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = std::sync::mpsc::channel();
        let pipe = child.stdout.take().unwrap();
        let kept = Arc::clone(&stdout);
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                if let Some(url) = line
                    .strip_prefix("live: ")
                    .and_then(|l| l.split_whitespace().next())
                {
                    let _ = tx.send(url.to_string());
                }
                let mut s = kept.lock().unwrap();
                s.push_str(&line);
                s.push('\n');
            }
        });
        // Read as it comes, so a chatty daemon never blocks on a full pipe.
        let mut pipe = child.stderr.take().unwrap();
        let stderr = std::thread::spawn(move || {
            let mut err = String::new();
            let _ = pipe.read_to_string(&mut err);
            err
        });
        let url = rx
            .recv_timeout(Duration::from_secs(20))
            .expect("kinectd says where it listens");
        Daemon {
            child,
            url,
            stdout,
            stderr: Some(stderr),
        }
    }

    fn port(&self) -> u16 {
        self.url.rsplit(':').next().unwrap().parse().unwrap()
    }

    /// The URL with the daemon's token that it prints for controlling clients.
    fn control_url(&self) -> String {
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        loop {
            let said = self.stdout.lock().unwrap().clone();
            if let Some(url) = said.lines().find_map(|l| {
                l.strip_prefix("token: ")
                    .and_then(|l| l.split_whitespace().next())
            }) {
                return url.to_string();
            }
            assert!(
                std::time::Instant::now() < deadline,
                "no token line in {said}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Ctrl-C, then everything it said.
    fn interrupt(self) -> (Option<i32>, String) {
        // SAFETY: kill(2) with a pid this test started and still owns (not yet waited on).
        unsafe { libc::kill(self.child.id() as i32, libc::SIGINT) };
        self.finish()
    }

    fn finish(mut self) -> (Option<i32>, String) {
        let status = self.child.wait().unwrap();
        let err = self.stderr.take().expect("waited once").join().unwrap();
        // The reader thread ends with the pipe.
        std::thread::sleep(Duration::from_millis(100));
        let out = self.stdout.lock().unwrap().clone();
        (status.code(), format!("{out}{err}"))
    }
}

fn subscribe(url: &str, args: &[&str]) -> Output {
    let mut all = vec!["subscribe", url];
    all.extend_from_slice(args);
    kinectd(&all)
}

/// `kinectd subscribe URL ARGS`, killed if it runs longer than `limit` (a hung subscriber
/// then fails the test instead of stalling it).
fn subscribe_within(url: &str, args: &[&str], limit: Duration) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args(["subscribe", url])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("kinectd runs");
    let started = Instant::now();
    while child.try_wait().unwrap().is_none() && started.elapsed() < limit {
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    child.wait_with_output().unwrap()
}

/// Messages of a recording: (topic, log time, bytes).
fn messages(path: &Path) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

/// Resident memory of a process, from /proc.
fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap()
}

fn channel_id(stream: Stream) -> u32 {
    Stream::ALL.iter().position(|s| *s == stream).unwrap() as u32 + 1
}

/// Whether node and the @foxglove/ws-protocol client (tests/clients, installed by .ci/run
/// with npm) are there; without them a test says so and passes, unless
/// KINECTD_REQUIRE_NODE_CLIENT=1.
fn node_client_installed() -> bool {
    let installed = repo("tests/clients/node_modules/@foxglove/ws-protocol").exists()
        && Command::new("node").arg("--version").output().is_ok();
    if !installed {
        assert!(
            std::env::var("KINECTD_REQUIRE_NODE_CLIENT").is_err(),
            "node and tests/clients/node_modules are required (npm ci --prefix tests/clients)"
        );
        eprintln!("skipped: node or tests/clients/node_modules not installed");
    }
    installed
}

/// Runs the Node client `tests/clients/SCRIPT` against the live stream at `url`.
fn node_client(script: &str, url: &str) -> Output {
    Command::new("node")
        .arg(repo(&format!("tests/clients/{script}")))
        .arg(url)
        .output()
        .unwrap()
}

/// The @foxglove/ws-protocol client decodes what kinectd publishes.
#[test]
fn the_foxglove_ws_protocol_client_decodes_a_cloud_an_image_and_the_calibration() {
    if !node_client_installed() {
        return;
    }
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let out = node_client("foxglove-client.mjs", &daemon.url);
    let (_, said) = daemon.interrupt();
    assert!(out.status.success(), "{}\n{said}", text(&out));
    let decoded: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(decoded["/kinect/points"]["points"].as_u64().unwrap() > 100_000);
    assert_eq!(decoded["/kinect/rgb/image"]["encoding"], "rgb8");
    assert_eq!(decoded["/kinect/depth/camera_info"]["width"], 640);
}

/// A wall of one colour filling the view, `z` metres in front of the Kinect: what a depth
/// image, a cloud and a colour hold there is known.
fn one_colour_wall(dir: &Path, z: f64, colour: [u8; 3]) -> PathBuf {
    let path = dir.join("wall.toml");
    let [r, g, b] = colour;
    std::fs::write(
        &path,
        format!(
            "name = \"wall\"\n[sensor]\nnoise_coefficient = 1.4e-3\nseed = 3\n\
             [[object]]\nname = \"wall\"\nshape = \"plane\"\n\
             pose = {{ position = [0.0, 0.0, {z}] }}\n\
             texture = {{ kind = \"solid\", colour = [{r}, {g}, {b}] }}\n"
        ),
    )
    .unwrap();
    path
}

/// What tests/clients/ros2-client.mjs decoded from a daemon serving `source` in the ROS 2
/// format, with the calibration the daemon used.
fn ros2_stream_of(
    source: &str,
    pacing: &[&str],
) -> (serde_json::Value, kinectd::calib::KinectCalibration) {
    let calibration = common::source_calibration(source);
    let mut args = vec!["--source", source, "--stream-format", "ros2"];
    args.extend_from_slice(pacing);
    let daemon = Daemon::start(&args);
    let out = node_client("ros2-client.mjs", &daemon.url);
    let (_, said) = daemon.interrupt();
    assert!(out.status.success(), "{}\n{said}", text(&out));
    (serde_json::from_slice(&out.stdout).unwrap(), calibration)
}

fn close(a: &serde_json::Value, b: f64, tolerance: f64) -> bool {
    (a.as_f64().unwrap() - b).abs() <= tolerance
}

/// Foxglove's ROS 2 decoders read the ROS 2 format's images, camera infos, clouds and
/// transforms with the values the scene and the calibration give.
fn ros2_messages_hold_the_scene(source: &str, pacing: &[&str], wall: f64, colour: [u8; 3]) {
    let (m, calib) = ros2_stream_of(source, pacing);
    let cloud = &m["/kinect/points"];
    assert_eq!(cloud["frame_id"], "camera_depth_optical_frame");
    assert_eq!(cloud["fields"], common::point_cloud2_fields());
    assert_eq!(cloud["point_step"], 16);
    assert_eq!(cloud["height"], 1);
    assert_eq!(cloud["is_dense"], true);
    let points = cloud["width"].as_u64().unwrap();
    assert!(points > 200_000, "{cloud}");
    assert_eq!(cloud["valid"], points);
    assert_eq!(cloud["data_bytes"].as_u64(), Some(points * 16));
    assert_eq!(cloud["row_step"].as_u64(), Some(points * 16));
    // The wall, within the sensor's noise at that distance.
    assert!(
        close(&cloud["z_min"], wall, 0.03) && close(&cloud["z_max"], wall, 0.03),
        "{cloud}"
    );
    // Red, green and blue where RViz unpacks them (a swap would show here); the edges of
    // the demosaiced image and the scene's shading pull the mean by up to 20 levels.
    for (channel, want) in colour.iter().enumerate() {
        let mean = &cloud["mean_rgb"][channel];
        assert!(close(mean, f64::from(*want), 20.0), "{cloud}");
    }
    let organized = &m["/kinect/points/organized"];
    assert_eq!(
        (organized["width"].as_u64(), organized["height"].as_u64()),
        (Some(640), Some(480))
    );
    assert_eq!(organized["is_dense"], false);
    assert_eq!(organized["row_step"], 640 * 16);
    assert!(organized["valid"].as_u64().unwrap() > 200_000);

    let depth = &m["/kinect/depth/image"];
    assert_eq!(depth["encoding"], "32FC1");
    assert_eq!(depth["step"], 640 * 4);
    assert!(close(&depth["median"], wall, 0.01), "{depth}");
    let mm = &m["/kinect/depth/image_mm"];
    assert_eq!(mm["encoding"], "16UC1");
    assert_eq!(mm["step"], 640 * 2);
    assert!(close(&mm["median"], wall * 1000.0, 10.0), "{mm}");
    let rgb = &m["/kinect/rgb/image"];
    assert_eq!(rgb["encoding"], "rgb8");
    assert_eq!(rgb["frame_id"], "camera_rgb_optical_frame");
    assert_eq!(rgb["data_bytes"], 640 * 480 * 3);
    let jpeg = &m["/kinect/rgb/compressed"];
    assert_eq!(jpeg["format"], "jpeg");
    assert_eq!(jpeg["jpeg_soi"], true);

    for (topic, camera, frame) in [
        (
            "/kinect/depth/camera_info",
            &calib.depth_camera,
            "camera_depth_optical_frame",
        ),
        (
            "/kinect/rgb/camera_info",
            &calib.rgb_camera,
            "camera_rgb_optical_frame",
        ),
    ] {
        let info = &m[topic];
        assert_eq!(info["frame_id"], frame);
        assert_eq!(info["distortion_model"], "plumb_bob");
        common::assert_k_is(&info["k"], camera);
    }
    let tf: Vec<serde_json::Value> = serde_json::from_value(m["/tf_static"].clone()).unwrap();
    let rgb_in_depth = tf
        .iter()
        .find(|t| {
            t["parent"] == "camera_depth_optical_frame" && t["child"] == "camera_rgb_optical_frame"
        })
        .unwrap_or_else(|| panic!("no depth → rgb transform in {tf:?}"));
    let want = calib.depth_to_rgb.inverse().translation.vector;
    for (axis, want) in want.iter().enumerate() {
        assert!(
            close(&rgb_in_depth["translation"][axis], *want, 1e-9),
            "{rgb_in_depth}"
        );
    }
    assert!(tf
        .iter()
        .any(|t| t["parent"] == "camera_link" && t["child"] == "camera_depth_optical_frame"));
}

#[test]
fn ros2_format_messages_from_an_emulated_kinect_decode_with_the_scenes_values() {
    if !node_client_installed() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = one_colour_wall(dir.path(), 1.2, [200, 60, 20]);
    let source = format!("emulated:{}", scene.display());
    let pacing = ["--real-time", "--frames", "900"];
    ros2_messages_hold_the_scene(&source, &pacing, 1.2, [200, 60, 20]);
}

#[test]
fn ros2_format_messages_of_a_pinhole_calibration_decode_with_the_scenes_values() {
    if !node_client_installed() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = one_colour_wall(dir.path(), 1.5, [30, 90, 210]);
    let pacing = ["--frames", "100000"];
    ros2_messages_hold_the_scene(scene.to_str().unwrap(), &pacing, 1.5, [30, 90, 210]);
}

#[test]
fn kinectd_subscribe_summarises_the_ros2_formats_messages() {
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--stream-format",
        "ros2",
    ]);
    let out = subscribe(
        &daemon.url,
        &[
            "--topic",
            "/kinect/points",
            "--topic",
            "/tf_static",
            "--topic",
            "/kinect/depth/camera_info",
            "--count",
            "12",
            "--json",
        ],
    );
    let (_, said) = daemon.interrupt();
    assert!(out.status.success(), "{}\n{said}", text(&out));
    assert!(said.contains("stream format: ros2"), "{said}");
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let on = |topic: &str| {
        lines
            .iter()
            .find(|l| l["topic"] == topic)
            .unwrap_or_else(|| panic!("nothing on {topic}: {lines:?}"))
    };
    let cloud = on("/kinect/points");
    assert_eq!(cloud["schema"], "sensor_msgs/msg/PointCloud2");
    assert!(
        cloud["message"]["points"].as_u64().unwrap() > 100_000,
        "{cloud}"
    );
    let tf = &on("/tf_static")["message"]["transforms"];
    assert_eq!(tf[0]["parent_frame_id"], "camera_link");
    assert_eq!(tf[0]["child_frame_id"], "camera_depth_optical_frame");
    let info = &on("/kinect/depth/camera_info")["message"];
    assert_eq!(info["width"], 640);
    assert!(info["k"][0].as_f64().unwrap() > 400.0, "{info}");
}

/// The same client library calls the services (tests/clients/foxglove-services.mjs).
#[test]
fn the_foxglove_ws_protocol_client_calls_the_services() {
    if !node_client_installed() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--record-dir",
        dir.path().to_str().unwrap(),
    ]);
    let out = node_client("foxglove-services.mjs", &daemon.control_url());
    let (_, said) = daemon.interrupt();
    assert!(out.status.success(), "{}\n{said}", text(&out));
    let answers: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        answers["/kinectd/set_led"]["refused"]
            .as_str()
            .unwrap()
            .contains("purple"),
        "{answers}"
    );
    let path = dir.path().join("node.mcap");
    assert_eq!(
        answers["/kinectd/start_recording"]["path"],
        path.to_str().unwrap()
    );
    let captures = answers["/kinectd/stop_recording"]["captures"]
        .as_u64()
        .unwrap();
    assert!(captures > 0, "{answers}");
    let images = messages(&path)
        .iter()
        .filter(|m| m.0 == "/kinect/rgb/image")
        .count() as u64;
    assert_eq!(images, captures);
}

/// The Python subscriber of docs/stream.md (websockets + protobuf, installed by .ci/run).
/// Without them the test says so and passes, unless KINECTD_REQUIRE_PY_WEBSOCKETS=1.
#[test]
fn the_python_subscriber_decodes_clouds_by_the_advertised_schema() {
    let probe = Command::new("python3")
        .args(["-c", "import websockets, google.protobuf"])
        .output();
    if !probe.is_ok_and(|o| o.status.success()) {
        assert!(
            std::env::var("KINECTD_REQUIRE_PY_WEBSOCKETS").is_err(),
            "python3 with websockets and protobuf is required"
        );
        eprintln!("skipped: python3 websockets / protobuf not installed");
        return;
    }
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let out = Command::new("python3")
        .arg(repo("tests/python/subscribe.py"))
        .args([daemon.url.as_str(), "/kinect/points", "2"])
        .output()
        .unwrap();
    daemon.interrupt();
    assert!(out.status.success(), "{}", text(&out));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0]["fields"]["point_stride"], 16);
    assert_eq!(lines[0]["fields"]["frame_id"], "camera_depth_optical_frame");
}

#[test]
fn a_busy_port_is_a_startup_error_that_suggests_another() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let listen = format!("127.0.0.1:{}", daemon.port());
    let out = kinectd(&[
        "run",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--listen",
        &listen,
    ]);
    daemon.interrupt();
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let t = text(&out);
    assert!(t.contains("the port is in use"), "{t}");
    assert!(t.contains("--listen 127.0.0.1:0"), "{t}");
}

#[test]
fn nobody_subscribed_and_nothing_recorded_means_no_registration() {
    let out = kinectd(&[
        "run",
        "--listen",
        "127.0.0.1:0",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--rate",
        "max",
    ]);
    let t = text(&out);
    assert!(out.status.success(), "{t}");
    assert!(
        t.contains("registered depth and cloud: not computed"),
        "{t}"
    );
    assert!(t.contains("valid depth: 97."), "{t}");
}

#[test]
fn a_cloud_subscriber_gets_coloured_clouds_without_the_registered_image_being_made() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let out = subscribe(
        &daemon.url,
        &["--topic", "/kinect/points", "--count", "5", "--json"],
    );
    let (code, said) = daemon.interrupt();
    assert!(out.status.success(), "{}", text(&out));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5);
    for l in &lines {
        assert_eq!(l["topic"], "/kinect/points");
        assert_eq!(l["schema"], "foxglove.PointCloud");
        assert!(l["message"]["points"].as_u64().unwrap() > 100_000, "{l}");
    }
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("coloured points: "), "{said}");
    assert!(
        said.contains("registered depth: not computed (only the cloud was asked for)"),
        "{said}"
    );
}

/// A message of an MCAP file: topic, log time, data.
type Recorded = (String, u64, Vec<u8>);

/// Runs a daemon with `args` recording everything, saves what a subscriber with
/// `subscription` (its topics and count) receives, and returns (recorded, received).
fn recorded_and_received(args: &[&str], subscription: &[&str]) -> (Vec<Recorded>, Vec<Recorded>) {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    let saved = dir.path().join("live.mcap");
    let mut args = args.to_vec();
    args.extend([
        "--record",
        rec.to_str().unwrap(),
        "--record-products",
        "all",
        // Every product of a 30 fps Kinect is about 60 MB/s to compress: on a machine the
        // other tests load, the writer may fall seconds behind, and must not drop for it.
        "--queue",
        "150",
    ]);
    let daemon = Daemon::start(&args);
    let mut subscription = subscription.to_vec();
    subscription.extend(["--save", saved.to_str().unwrap()]);
    let out = subscribe(&daemon.url, &subscription);
    let (code, said) = daemon.interrupt();
    assert!(out.status.success(), "{}", text(&out));
    // A loaded machine may leave the chain behind a live Kinect: a capture it skips is
    // recorded and not published (exit 3 says so), which keeps what a subscriber received
    // inside the recording. Any other loss fails.
    let only_chain_skips = code == Some(3)
        && said.contains("recorded but not processed or published")
        && !said.contains("NOT RECORDED");
    assert!(code == Some(0) || only_chain_skips, "{said}");
    (messages(&rec), messages(&saved))
}

/// Whether `recorded` holds a message on `topic` at `time` with exactly `data`.
fn recorded_as(recorded: &[Recorded], topic: &str, time: u64, data: &[u8]) -> bool {
    recorded
        .iter()
        .any(|(t, at, d)| t == topic && *at == time && d == data)
}

/// Subscribes to the points, images and camera info of a daemon recording everything, and
/// checks each message received against the recording, byte for byte.
fn received_messages_are_in_the_recording(source: &[&str]) {
    let mut args = source.to_vec();
    args.extend(["--cloud-decimation", "1"]);
    let (recorded, live) = recorded_and_received(
        &args,
        &[
            "--topic",
            "/kinect/points",
            "--topic",
            "/kinect/depth/image",
            "--topic",
            "/kinect/rgb/image",
            "--topic",
            "/kinect/depth/camera_info",
            "--count",
            "20",
        ],
    );
    assert_eq!(live.len(), 20);
    assert!(live.iter().any(|(topic, _, _)| topic == "/kinect/points"));
    for (topic, time, data) in &live {
        assert!(
            recorded_as(&recorded, topic, *time, data),
            "{topic} at {time}: not in the recording byte for byte"
        );
    }
}

#[test]
fn what_a_subscriber_receives_equals_what_the_recording_holds() {
    // The sample's calibration is a pinhole one: the exact pass, points encoded from the
    // organized cloud.
    received_messages_are_in_the_recording(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--rate",
        "2",
    ]);
}

#[test]
fn a_kinects_decimated_cloud_is_sent_as_its_decimated_recording_holds_it() {
    // The recorder and the subscriber both want every 4th row and column: the chain makes
    // them once, the server sends them as made and the recorder writes them.
    let (recorded, live) = recorded_and_received(
        &[
            "--source",
            "emulated",
            "--real-time",
            "--frames",
            "300",
            "--cloud-decimation",
            "4",
        ],
        &["--topic", "/kinect/points/decimated", "--count", "5"],
    );
    assert_eq!(live.len(), 5);
    for (_, time, data) in &live {
        assert!(
            data.len() > 100_000,
            "a decimated cloud of {} bytes",
            data.len()
        );
        assert!(
            recorded_as(&recorded, "/kinect/points", *time, data),
            "decimated cloud at {time}: not recorded byte for byte"
        );
    }
}

#[test]
fn what_a_subscriber_receives_from_a_kinect_equals_what_the_recording_holds() {
    // A device's own calibration: the table pass, points sent as the chain wrote them.
    received_messages_are_in_the_recording(&[
        "--source",
        "emulated",
        "--real-time",
        "--frames",
        "300",
    ]);
}

#[test]
fn eight_subscribers_get_every_status_message_while_capture_and_recording_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--rate",
        "2",
        "--frames",
        "240",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let url = daemon.url.clone();
    let subscribers: Vec<_> = (0..8)
        .map(|i| {
            let url = url.clone();
            let saved = dir.path().join(format!("sub{i}.mcap"));
            std::thread::spawn(move || {
                let out = subscribe(
                    &url,
                    &[
                        "--topic",
                        "/kinect/status",
                        "--topic",
                        "/kinect/points/decimated",
                        "--save",
                        saved.to_str().unwrap(),
                    ],
                );
                (out, saved)
            })
        })
        .collect();
    let (code, said) = daemon.finish();
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("captures processed: 240"), "{said}");
    assert!(said.contains("dropped by the source: 0"), "{said}");
    let recorded = messages(&rec);
    let depth = recorded
        .iter()
        .filter(|m| m.0 == "/kinect/depth/raw")
        .count();
    assert_eq!(depth, 240, "every capture recorded");
    let status: Vec<_> = recorded
        .iter()
        .filter(|m| m.0 == "/kinect/status")
        .collect();
    assert!(status.len() >= 5, "{} status messages", status.len());
    for s in subscribers {
        let (out, saved) = s.join().unwrap();
        assert!(out.status.success(), "{}", text(&out));
        let received = messages(&saved);
        let clouds = received
            .iter()
            .filter(|m| m.0 == "/kinect/points/decimated")
            .count();
        assert!(clouds > 60, "{clouds} clouds");
        let got: Vec<_> = received
            .into_iter()
            .filter(|m| m.0 == "/kinect/status")
            .collect();
        let first = got.first().expect("status messages arrive").1;
        let expected: Vec<_> = status.iter().filter(|m| m.1 >= first).collect();
        assert_eq!(got.len(), expected.len(), "a status message was lost");
        for (g, e) in got.iter().zip(&expected) {
            assert_eq!(g.2, e.2);
        }
    }
}

/// A WebSocket client that subscribes and then never reads again.
fn stalled_client(port: u16, channel: u32) -> TcpStream {
    let mut tcp = silent_client(port);
    let request = kinectd::stream::protocol::subscribe(&[(1, channel)]);
    send_masked(&mut tcp, 0x1, request.as_bytes());
    tcp
}

/// One masked client frame (RFC 6455 §5.3: a client masks everything it sends).
fn send_masked(tcp: &mut TcpStream, opcode: u8, payload: &[u8]) {
    let mask = [0x12u8, 0x34, 0x56, 0x78];
    let mut frame = vec![0x80 | opcode];
    match payload.len() {
        n if n < 126 => frame.push(0x80 | n as u8),
        n => {
            frame.push(0x80 | 126);
            frame.extend_from_slice(&(n as u16).to_be_bytes());
        }
    }
    frame.extend_from_slice(&mask);
    frame.extend(payload.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
    tcp.write_all(&frame).unwrap();
}

#[test]
fn a_client_that_stops_reading_loses_only_its_own_heavy_messages() {
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--rate",
        "2",
        "--frames",
        "180",
    ]);
    let stalled = stalled_client(daemon.port(), channel_id(Stream::Points));
    // Long enough for the stalled client's socket buffers to fill with clouds.
    std::thread::sleep(Duration::from_millis(500));
    let rss_before = rss_kib(daemon.child.id());
    let start = Instant::now();
    let out = subscribe(
        &daemon.url,
        &["--topic", "/kinect/points", "--count", "60", "--json"],
    );
    let elapsed = start.elapsed();
    let rss_after = rss_kib(daemon.child.id());
    // The stalled client holds at most one cloud queued (about 5 MB) plus its socket's.
    assert!(
        rss_after < rss_before + 40 * 1024,
        "resident memory grew from {rss_before} to {rss_after} KiB"
    );
    let (code, said) = daemon.finish();
    drop(stalled);
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(stdout.lines().count(), 60);
    // 60 clouds at 60 captures/s: about a second, not held back by the stalled client.
    assert!(elapsed < Duration::from_secs(5), "{elapsed:?}");
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("captures processed: 180"), "{said}");
    let missed: u64 = said
        .split(" heavy messages a slow client missed")
        .next()
        .and_then(|s| s.rsplit(", ").next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{said}"));
    assert!(missed > 10, "{said}");
}

#[test]
fn garbage_unknown_channels_floods_and_broken_connections_leave_the_server_serving() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let port = daemon.port();
    // Not WebSocket at all.
    let mut raw = TcpStream::connect(("127.0.0.1", port)).unwrap();
    raw.write_all(b"\x00\x01garbage\r\n\r\n").unwrap();
    drop(raw);
    // A client that sends nonsense, unknown channels, a flood, then vanishes mid-frame.
    let mut rude = stalled_client(port, 9999);
    send_masked(&mut rude, 0x1, b"{not json");
    send_masked(
        &mut rude,
        0x1,
        br#"{"op":"subscribe","subscriptions":[{"id":-1}]}"#,
    );
    send_masked(
        &mut rude,
        0x1,
        br#"{"op":"unsubscribe","subscriptionIds":[77]}"#,
    );
    send_masked(&mut rude, 0x2, &[2, 0, 0, 0]);
    send_masked(&mut rude, 0x2, &[0x7f; 40]);
    for i in 0..2000 {
        let request = format!(
            r#"{{"op":"subscribe","subscriptions":[{{"id":{},"channelId":{}}}]}}"#,
            1000 + i,
            5000 + i
        );
        send_masked(&mut rude, 0x1, request.as_bytes());
    }
    // Let the server read all that before the connection goes (a close with unread data
    // resets it, and the reset discards what the server has not read yet).
    std::thread::sleep(Duration::from_millis(500));
    rude.write_all(&[0x81, 0xfe, 0x10]).unwrap();
    drop(rude);
    let out = subscribe(
        &daemon.url,
        &["--topic", "/kinect/rgb/image", "--count", "3"],
    );
    let (code, said) = daemon.interrupt();
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 3);
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("bad request(s)"), "{said}");
    assert!(!said.contains(" 0 bad request(s)"), "{said}");
}

#[test]
fn an_unknown_topic_is_an_error_that_lists_the_topics_offered() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let out = subscribe(&daemon.url, &["--topic", "/kinect/nope"]);
    daemon.interrupt();
    assert_eq!(out.status.code(), Some(1));
    let t = text(&out);
    assert!(t.contains("no channel has topic /kinect/nope"), "{t}");
    assert!(t.contains("/kinect/points"), "{t}");
}

#[test]
fn ctrl_c_finishes_the_recording_and_closes_every_client() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let url = daemon.url.clone();
    let client = std::thread::spawn(move || subscribe(&url, &["--topic", "/kinect/points"]));
    std::thread::sleep(Duration::from_millis(1500));
    let (code, said) = daemon.interrupt();
    let out = client.join().unwrap();
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("interrupted"), "{said}");
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("the server closed the session: kinectd is stopping"),
        "{}",
        text(&out)
    );
    let info = kinectd(&["info", rec.to_str().unwrap()]);
    assert!(text(&info).contains("state: finished"), "{}", text(&info));
}

#[test]
fn a_client_with_no_server_names_the_address_and_says_to_start_kinectd_run() {
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let address = free.local_addr().unwrap().to_string();
    let url = format!("ws://{address}");
    drop(free);
    for out in [
        subscribe(&url, &[]),
        kinectd(&["call", "/kinectd/stop_recording", "--url", &url]),
        kinectd(&["param", "--url", &url]),
    ] {
        assert_eq!(out.status.code(), Some(1), "{}", text(&out));
        let said = text(&out);
        assert!(
            said.contains(&format!("{url}: connection refused at {address}: no kinectd serves there; start one with `kinectd run --source …`")),
            "{said}"
        );
    }
}

#[test]
fn an_unplugged_and_replugged_kinect_resumes_publishing_and_recording_with_the_gap_reported() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    let saved = dir.path().join("live.mcap");
    let daemon = Daemon::start(&[
        "--source",
        "emulated",
        "--real-time",
        "--frames",
        "75",
        "--unplug-after",
        "30",
        "--replug-after",
        "0.6",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let out = subscribe(
        &daemon.url,
        &[
            "--topic",
            "/kinect/depth/image_mm",
            "--save",
            saved.to_str().unwrap(),
        ],
    );
    let (code, said) = daemon.finish();
    assert!(out.status.success(), "{}", text(&out));
    // Exit 3: frames were lost while it was unplugged, and the report says so.
    assert_eq!(code, Some(3), "{said}");
    assert!(said.contains("device reconnections: 1"), "{said}");
    assert!(said.contains("captures processed: 75"), "{said}");
    let recorded = messages(&rec);
    let depth = recorded
        .iter()
        .filter(|m| m.0 == "/kinect/depth/raw")
        .count();
    assert_eq!(depth, 75);
    let times: Vec<u64> = messages(&saved).iter().map(|m| m.1).collect();
    let gap = times
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .max()
        .unwrap();
    assert!(
        gap > 500_000_000,
        "the gap shows in what was published: {gap} ns"
    );
    let after = times.iter().filter(|&&t| t > times[0] + gap).count();
    assert!(
        after > 20,
        "publishing resumed after the replug: {after} images"
    );
}

/// Sends `requests` as text messages and returns the server's text replies that follow the
/// channel list, up to `replies` of them.
fn ask(url: &str, requests: &[String], replies: usize) -> Vec<serde_json::Value> {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::tungstenite::Message;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let mut request = url.into_client_request().unwrap();
        request.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.websocket.v1".parse().unwrap(),
        );
        let address = url.trim_start_matches("ws://").split('/').next().unwrap();
        let tcp = tokio::net::TcpStream::connect(address).await.unwrap();
        let (mut ws, response) = tokio_tungstenite::client_async(request, tcp).await.unwrap();
        assert_eq!(
            response.headers()["Sec-WebSocket-Protocol"],
            "foxglove.websocket.v1"
        );
        let mut got = Vec::new();
        let mut sent = false;
        while got.len() < replies {
            let m = tokio::time::timeout(Duration::from_secs(10), ws.next())
                .await
                .expect("a reply")
                .unwrap()
                .unwrap();
            let Message::Text(t) = m else { continue };
            let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => {
                    assert_eq!(
                        v["capabilities"],
                        serde_json::json!(["parameters", "services"])
                    );
                }
                Some("advertiseServices") => {}
                Some("advertise") if !sent => {
                    for r in requests {
                        ws.send(Message::text(r.clone())).await.unwrap();
                    }
                    sent = true;
                }
                _ => got.push(v),
            }
        }
        got
    })
}

fn decimated_points(url: &str) -> u64 {
    let out = subscribe(
        url,
        &[
            "--topic",
            "/kinect/points/decimated",
            "--count",
            "1",
            "--json",
        ],
    );
    let line: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    line["message"]["points"].as_u64().unwrap()
}

#[test]
fn clients_read_and_set_the_jpeg_quality_and_the_cloud_decimation_as_parameters() {
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--jpeg-quality",
        "55",
    ]);
    let all = ask(
        &daemon.url,
        &[r#"{"op":"getParameters","parameterNames":[],"id":"a"}"#.to_string()],
        1,
    );
    assert_eq!(all[0]["op"], "parameterValues");
    assert_eq!(all[0]["id"], "a");
    let values = all[0]["parameters"].as_array().unwrap();
    assert!(values.contains(&serde_json::json!({"name": "/kinectd/jpeg_quality", "value": 55})));
    assert!(values.contains(&serde_json::json!({"name": "/kinectd/points_decimation", "value": 4})));
    let every_fourth = decimated_points(&daemon.url);
    let set = ask(
        &daemon.control_url(),
        &[
            r#"{"op":"setParameters","parameters":[{"name":"/kinectd/points_decimation","value":16}],"id":"b"}"#.to_string(),
            r#"{"op":"setParameters","parameters":[{"name":"/kinectd/jpeg_quality","value":0}]}"#.to_string(),
        ],
        2,
    );
    assert_eq!(set[0]["parameters"][0]["value"], 16);
    assert_eq!(set[1]["op"], "status");
    assert!(
        set[1]["message"]
            .as_str()
            .unwrap()
            .contains("from 1 to 100"),
        "{}",
        set[1]
    );
    let every_sixteenth = decimated_points(&daemon.url);
    daemon.interrupt();
    // A sixteenth of the rows and columns of what a fourth kept: about a sixteenth the points.
    let ratio = every_fourth as f64 / every_sixteenth as f64;
    assert!(
        (12.0..20.0).contains(&ratio),
        "{every_fourth} → {every_sixteenth}"
    );
}

#[test]
fn a_kinects_decimated_cloud_follows_the_decimation_parameter_down_to_the_whole_cloud() {
    // A device's own calibration: the table pass makes the decimated points it is asked for.
    let daemon = Daemon::start(&["--source", "emulated", "--real-time", "--frames", "900"]);
    let every_fourth = decimated_points(&daemon.url);
    let set = ask(
        &daemon.control_url(),
        &[r#"{"op":"setParameters","parameters":[{"name":"/kinectd/points_decimation","value":1}],"id":"w"}"#.to_string()],
        1,
    );
    assert_eq!(set[0]["parameters"][0]["value"], 1);
    let whole = decimated_points(&daemon.url);
    let full = subscribe(
        &daemon.url,
        &["--topic", "/kinect/points", "--count", "1", "--json"],
    );
    daemon.interrupt();
    let line: serde_json::Value = serde_json::from_slice(&full.stdout).unwrap();
    let points = line["message"]["points"].as_u64().unwrap();
    let ratio = whole as f64 / every_fourth as f64;
    assert!((12.0..20.0).contains(&ratio), "{every_fourth} → {whole}");
    // The emulated scene is still: every frame has the same valid points.
    assert_eq!(whole, points, "a decimation of 1 is the whole cloud");
}

#[test]
fn kinectd_param_reads_and_sets_parameters_and_says_why_a_value_is_refused() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let url = daemon.url.as_str();
    let all = kinectd(&["param", "--url", url]);
    assert!(all.status.success(), "{}", text(&all));
    let values: serde_json::Value = serde_json::from_slice(&all.stdout).unwrap();
    assert_eq!(values["/kinectd/points_decimation"], 4);
    assert_eq!(values["/kinectd/jpeg_quality"], 80);
    assert_eq!(values["/kinectd/filters"], "");
    let set = kinectd(&["param", "/kinectd/points_decimation", "8", "--url", url]);
    assert!(set.status.success(), "{}", text(&set));
    let set: serde_json::Value = serde_json::from_slice(&set.stdout).unwrap();
    assert_eq!(set, serde_json::json!({"/kinectd/points_decimation": 8}));
    let filters = kinectd(&["param", "/kinectd/filters", "median3", "--url", url]);
    assert!(filters.status.success(), "{}", text(&filters));
    let refused = kinectd(&["param", "/kinectd/points_decimation", "99", "--url", url]);
    assert_eq!(refused.status.code(), Some(1));
    assert!(
        text(&refused).contains("from 1 to 16"),
        "{}",
        text(&refused)
    );
    let unknown = kinectd(&["param", "/kinectd/nope", "--url", url]);
    assert_eq!(unknown.status.code(), Some(1));
    assert!(
        text(&unknown).contains("no parameter /kinectd/nope"),
        "{}",
        text(&unknown)
    );
    let now = kinectd(&["param", "/kinectd/points_decimation", "--url", url]);
    let now: serde_json::Value = serde_json::from_slice(&now.stdout).unwrap();
    assert_eq!(
        now["/kinectd/points_decimation"], 8,
        "the refused value changed nothing"
    );
    daemon.interrupt();
}

#[test]
fn clients_change_the_depth_filters_while_the_daemon_runs() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let unfiltered = decimated_points(&daemon.url);
    let set = ask(
        &daemon.control_url(),
        &[
            r#"{"op":"setParameters","parameters":[{"name":"/kinectd/filters","value":"hole-fill:min=1"}],"id":"f"}"#.to_string(),
            r#"{"op":"setParameters","parameters":[{"name":"/kinectd/filters","value":"blur"}]}"#.to_string(),
        ],
        2,
    );
    assert_eq!(set[0]["parameters"][0]["value"], "hole-fill:min=1");
    assert_eq!(set[1]["op"], "status");
    assert!(
        set[1]["message"].as_str().unwrap().contains("blur"),
        "{}",
        set[1]
    );
    // The next captures' clouds are of filled depth: more points.
    let mut filled = 0;
    for _ in 0..3 {
        filled = filled.max(decimated_points(&daemon.url));
    }
    daemon.interrupt();
    assert!(filled > unfiltered, "{unfiltered} → {filled}");
}

/// `kinectd call SERVICE REQUEST` against a daemon.
fn call(url: &str, service: &str, request: &str) -> Output {
    kinectd(&["call", service, request, "--url", url])
}

fn answer(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", text(out));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn clients_start_and_stop_recordings_in_the_record_folder() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().to_str().unwrap();
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--record-dir",
        folder,
    ]);
    let started = answer(&call(
        &daemon.url,
        "/kinectd/start_recording",
        r#"{"name": "take.mcap", "products": "images"}"#,
    ));
    let path = dir.path().join("take.mcap");
    assert_eq!(started["path"], path.to_str().unwrap());
    let again = call(&daemon.url, "/kinectd/start_recording", "{}");
    assert_eq!(again.status.code(), Some(1));
    assert!(
        text(&again).contains("already recording"),
        "{}",
        text(&again)
    );
    std::thread::sleep(Duration::from_millis(800));
    let stopped = answer(&call(&daemon.url, "/kinectd/stop_recording", ""));
    let captures = stopped["captures"].as_u64().unwrap();
    assert!(captures > 5, "{stopped}");
    assert_eq!(stopped["captures_dropped"], 0);
    let recorded = messages(&path);
    let count = |topic: &str| recorded.iter().filter(|m| m.0 == topic).count() as u64;
    assert_eq!(count("/kinect/depth/raw"), captures);
    assert_eq!(
        count("/kinect/depth/image"),
        captures,
        "the products asked for"
    );
    assert_eq!(count("/kinect/points"), 0, "and only those");
    assert_eq!(count("/kinect/depth/camera_info"), 1);
    let not_recording = call(&daemon.url, "/kinectd/stop_recording", "");
    assert!(text(&not_recording).contains("not recording"));
    for (request, says) in [
        (r#"{"name": "../escape.mcap"}"#, "not a plain file name"),
        (r#"{"name": "take.mcap"}"#, "already exists"),
        (r#"{"name": "take.txt"}"#, ".mcap"),
        (r#"{"products": "some"}"#, "raw, images or all"),
        (r#"{"nmae": "x.mcap"}"#, "unknown field"),
        ("not json", "not JSON"),
    ] {
        let out = call(&daemon.url, "/kinectd/start_recording", request);
        assert_eq!(out.status.code(), Some(1), "{request}");
        assert!(text(&out).contains(says), "{request}: {}", text(&out));
    }
    assert_eq!(messages(&path).len(), recorded.len(), "take.mcap untouched");
    // A recording started without a name gets a timestamped one and is finished by Ctrl-C.
    let unnamed = answer(&call(&daemon.url, "/kinectd/start_recording", ""));
    let unnamed = PathBuf::from(unnamed["path"].as_str().unwrap());
    assert!(unnamed.starts_with(dir.path()));
    std::thread::sleep(Duration::from_millis(300));
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
    assert!(
        said.contains(&format!("recorded: {}", path.display())),
        "{said}"
    );
    assert!(!messages(&unnamed).is_empty(), "{said}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

#[test]
fn the_emulated_kinect_tilts_and_lights_its_led_when_a_client_asks() {
    let daemon = Daemon::start(&["--source", "emulated", "--real-time", "--frames", "600"]);
    let tilted = answer(&call(
        &daemon.url,
        "/kinectd/set_tilt",
        r#"{"degrees": 15}"#,
    ));
    assert_eq!(tilted["degrees"], 15.0);
    let lit = answer(&call(
        &daemon.url,
        "/kinectd/set_led",
        r#"{"mode": "blink-green"}"#,
    ));
    assert_eq!(lit["mode"], "blink-green");
    let out = subscribe(
        &daemon.url,
        &["--topic", "/kinect/motor", "--count", "2", "--json"],
    );
    assert!(out.status.success(), "{}", text(&out));
    let last: serde_json::Value = serde_json::from_slice(
        out.stdout
            .split(|b| *b == b'\n')
            .rfind(|l| !l.is_empty())
            .unwrap(),
    )
    .unwrap();
    assert_eq!(last["message"]["tilt_deg"], 15.0, "{last}");
    let steep = call(&daemon.url, "/kinectd/set_tilt", r#"{"degrees": 40}"#);
    assert_eq!(steep.status.code(), Some(1));
    assert!(text(&steep).contains("31"), "{}", text(&steep));
    let colour = call(&daemon.url, "/kinectd/set_led", r#"{"mode": "purple"}"#);
    assert!(text(&colour).contains("purple"), "{}", text(&colour));
    let unknown = call(&daemon.url, "/kinectd/fly", "{}");
    assert!(
        text(&unknown).contains("/kinectd/set_tilt"),
        "lists the services"
    );
    daemon.interrupt();
}

#[test]
fn a_recording_source_refuses_tilt_and_led_saying_why() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let out = call(&daemon.url, "/kinectd/set_led", r#"{"mode": "red"}"#);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).contains("has no motor"), "{}", text(&out));
    daemon.interrupt();
}

#[test]
fn two_kinects_publish_under_their_own_names_and_record_a_file_each() {
    let dir = tempfile::tempdir().unwrap();
    let take = dir.path().join("take.mcap");
    let daemon = Daemon::start(&[
        "--source",
        "emulated",
        "--source",
        "emulated:config/scenes/plane-1m.toml",
        "--frames",
        "60",
        "--record",
        take.to_str().unwrap(),
    ]);
    let out = subscribe(
        &daemon.url,
        &[
            "--topic",
            "/kinect/EMULATED00000001/depth/camera_info",
            "--topic",
            "/kinect/EMULATED00000002/depth/camera_info",
            "--count",
            "2",
            "--json",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let mut frames: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .map(|v| v["message"]["frame_id"].as_str().unwrap().to_string())
        .collect();
    frames.sort();
    assert_eq!(
        frames,
        [
            "kinect_EMULATED00000001_depth_optical_frame",
            "kinect_EMULATED00000002_depth_optical_frame"
        ]
    );
    let (code, said) = daemon.finish();
    assert_eq!(code, Some(0), "{said}");
    for id in ["EMULATED00000001", "EMULATED00000002"] {
        let file = dir.path().join(format!("take-{id}.mcap"));
        let recorded = messages(&file);
        let depth = recorded
            .iter()
            .filter(|m| m.0 == "/kinect/depth/raw")
            .count();
        assert_eq!(depth, 60, "{id}: every capture recorded");
        // Each file is a plain one-Kinect recording: it replays, under its Kinect's frames.
        let replay = kinectd(&[
            "run",
            "--no-listen",
            "--rate",
            "max",
            "--source",
            file.to_str().unwrap(),
        ]);
        assert!(replay.status.success(), "{}", text(&replay));
        assert!(
            text(&replay).contains("captures processed: 60"),
            "{}",
            text(&replay)
        );
    }
}

#[test]
fn per_source_options_must_match_the_sources() {
    let out = run_offline(
        "emulated",
        &["--source", "emulated", "--camera-name", "left"],
    );
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("once per --source"), "{}", text(&out));
    let out = run_offline(
        "emulated",
        &[
            "--source",
            "tests/data/desk-sim-5.mcap",
            "--calib",
            "config/calibration.toml",
        ],
    );
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out).contains("--calib applies to one source"),
        "{}",
        text(&out)
    );
}

#[test]
fn the_organized_cloud_holds_a_point_for_every_depth_pixel() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let points = |topic: &str| {
        let out = subscribe(&daemon.url, &["--topic", topic, "--count", "1", "--json"]);
        let line: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        line["message"]["points"].as_u64().unwrap()
    };
    let organized = points("/kinect/points/organized");
    let valid = points("/kinect/points");
    daemon.interrupt();
    assert_eq!(organized, 640 * 480);
    assert!(valid < organized && valid > organized / 2, "{valid}");
}

#[test]
fn clients_ask_the_running_daemon_to_measure_the_next_capture() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    // The desk box's front face (0.55 × 0.45 m), as in tests/measure.rs.
    let polygon = answer(&call(
        &daemon.url,
        "/kinectd/measure",
        r#"{"polygons": [[[303.72, 127.5], [500.52, 127.5], [481.31, 263.4], [307.99, 263.4]]]}"#,
    ));
    let edges: Vec<f64> = (0..4)
        .map(|k| polygon["polygons"][0]["edges_m"][k].as_f64().unwrap())
        .collect();
    for (edge, truth) in edges.iter().zip([0.55, 0.45, 0.55, 0.45]) {
        assert!((edge - truth).abs() < 0.01 * truth, "{edges:?}");
    }
    assert!(polygon["sequence"].is_u64() && polygon["log_time_ns"].is_u64());
    let planes = answer(&call(&daemon.url, "/kinectd/measure", r#"{"planes": 2}"#));
    let angle = planes["angles_deg"][0]["angle_deg"].as_f64().unwrap();
    assert!((angle - 90.0).abs() < 0.5, "{planes}");
    let bad = call(
        &daemon.url,
        "/kinectd/measure",
        r#"{"planes": 2, "polygons": []}"#,
    );
    assert_eq!(bad.status.code(), Some(1));
    assert!(
        text(&bad).contains("either polygons, points or planes"),
        "{}",
        text(&bad)
    );
    let off = answer(&call(
        &daemon.url,
        "/kinectd/measure",
        r#"{"polygons": [[[1, 1], [900, 1], [1, 5]]]}"#,
    ));
    assert!(
        off["polygons"][0]["refused"]
            .as_str()
            .unwrap()
            .contains("off the"),
        "{off}"
    );
    daemon.interrupt();
}

#[test]
fn clients_measure_the_distance_between_two_points_on_the_running_daemon() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    // Two points 0.45 m apart on the desk box's front, in the depth camera's frame (the
    // scene's truth, as tests/measure.rs computes it).
    let reply = answer(&call(
        &daemon.url,
        "/kinectd/measure",
        r#"{"points": [[-0.05, -0.2804, 1.6856], [0.40, -0.2804, 1.6856]]}"#,
    ));
    let distance = reply["distance"]["distance_m"].as_f64().unwrap();
    assert!((distance - 0.45).abs() < 0.001, "{reply}");
    assert!(
        reply["distance"]["from"]["snapped_mm"].as_f64().unwrap() < 10.0,
        "{reply}"
    );
    assert!(reply["sequence"].is_u64(), "{reply}");
    let refused = answer(&call(
        &daemon.url,
        "/kinectd/measure",
        r#"{"points": [[0, 0, 0.3], [0.1, 0, 0.3]]}"#,
    ));
    assert!(
        refused["refused"]
            .as_str()
            .unwrap()
            .contains("from the surface under it"),
        "{refused}"
    );
    daemon.interrupt();
}

/// The desk box's front face (0.55 × 0.45 m) on the depth image, as in tests/measure.rs.
const BOX_FRONT: &str = "303.72,127.50 500.52,127.50 481.31,263.40 307.99,263.40";

/// The `message` of each JSON line `kinectd subscribe --json` printed.
fn received(out: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| v["message"].clone())
        .collect()
}

#[test]
fn configured_regions_are_measured_on_every_frame_and_published_with_markers() {
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--measure-polygon",
        BOX_FRONT,
        "--measure-boxes",
    ]);
    let got = subscribe(
        &daemon.url,
        &["--topic", "/kinect/measurements", "--count", "4", "--json"],
    );
    assert!(got.status.success(), "{}", text(&got));
    let messages = received(&got);
    assert_eq!(messages.len(), 4, "{}", text(&got));
    let polygon = messages
        .iter()
        .find(|m| m["task"] == "polygons")
        .expect("a polygon measurement");
    assert_eq!(polygon["origin"], "config");
    assert_eq!(polygon["frame_id"], "camera_depth_optical_frame");
    for (k, truth) in [0.55, 0.45, 0.55, 0.45].into_iter().enumerate() {
        let edge = polygon["polygons"][0]["edges_m"][k].as_f64().unwrap();
        assert!((edge - truth).abs() < 0.01 * truth, "{polygon}");
    }
    let boxes = messages
        .iter()
        .find(|m| m["task"] == "boxes")
        .expect("a box measurement");
    assert!(
        boxes["boxes"].as_array().is_some_and(|b| !b.is_empty()),
        "{boxes}"
    );
    // Every measured frame gives both tasks, in order.
    let sequences: Vec<u64> = messages
        .iter()
        .map(|m| m["sequence"].as_u64().unwrap())
        .collect();
    assert!(sequences.windows(2).all(|w| w[0] <= w[1]), "{sequences:?}");

    let markers = subscribe(
        &daemon.url,
        &[
            "--topic",
            "/kinect/measurements/markers",
            "--count",
            "2",
            "--json",
        ],
    );
    let markers = received(&markers);
    let outline = markers
        .iter()
        .flat_map(|m| m["entities"].as_array().cloned().unwrap_or_default())
        .find(|e| e["id"] == "config/0")
        .expect("the polygon's markers");
    assert_eq!(outline["lines"], 1, "{outline}");
    assert!(
        outline["texts"][0]
            .as_str()
            .unwrap()
            .contains("0.550 × 0.450"),
        "{outline}"
    );
    let cubes = markers
        .iter()
        .flat_map(|m| m["entities"].as_array().cloned().unwrap_or_default())
        .find(|e| e["id"] == "config/1")
        .expect("the boxes' markers");
    assert!(cubes["cubes"].as_u64().unwrap() >= 1, "{cubes}");
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains("published on /kinect/measurements"), "{said}");
}

#[test]
fn a_requested_measurement_is_published_on_the_measurements_channel_and_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("m.mcap");
    let daemon = Daemon::start(&[
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--loop",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let url = daemon.url.clone();
    let listener = std::thread::spawn(move || {
        subscribe(
            &url,
            &["--topic", "/kinect/measurements", "--count", "1", "--json"],
        )
    });
    // The subscriber connects before the request is made.
    std::thread::sleep(Duration::from_millis(500));
    let reply = answer(&call(&daemon.url, "/kinectd/measure", r#"{"planes": 2}"#));
    let got = listener.join().unwrap();
    let published = received(&got);
    assert_eq!(published.len(), 1, "{}", text(&got));
    assert_eq!(published[0]["origin"], "request");
    assert_eq!(published[0]["sequence"], reply["sequence"]);
    assert_eq!(published[0]["planes"], reply["planes"]);
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
    let recorded: Vec<serde_json::Value> = messages(&rec)
        .into_iter()
        .filter(|(topic, _, _)| topic == "/kinect/measurements")
        .map(|(_, _, data)| serde_json::from_slice(&data).unwrap())
        .collect();
    assert_eq!(recorded.len(), 1);
    assert_eq!(recorded[0], published[0]);
    let markers = messages(&rec)
        .into_iter()
        .filter(|(topic, _, _)| topic == "/kinect/measurements/markers")
        .count();
    assert_eq!(markers, 1);
}

#[test]
fn live_measurement_options_are_checked_before_the_daemon_starts() {
    let bad = kinectd(&[
        "run",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--measure-polygon",
        "1,2 3",
    ]);
    assert_eq!(bad.status.code(), Some(2), "{}", text(&bad));
    let zero = kinectd(&[
        "run",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--measure-boxes",
        "--measure-every",
        "0",
    ]);
    assert_eq!(zero.status.code(), Some(2), "{}", text(&zero));
}

/// The next frame the server sends: (opcode, payload).
fn read_frame(tcp: &mut TcpStream) -> (u8, Vec<u8>) {
    let mut head = [0u8; 2];
    tcp.read_exact(&mut head).unwrap();
    assert_eq!(head[1] & 0x80, 0, "server frames are unmasked");
    let length = match head[1] & 0x7F {
        126 => {
            let mut n = [0u8; 2];
            tcp.read_exact(&mut n).unwrap();
            u16::from_be_bytes(n) as usize
        }
        127 => {
            let mut n = [0u8; 8];
            tcp.read_exact(&mut n).unwrap();
            u64::from_be_bytes(n) as usize
        }
        n => n as usize,
    };
    let mut payload = vec![0u8; length];
    tcp.read_exact(&mut payload).unwrap();
    (head[0] & 0x0F, payload)
}

#[test]
fn the_server_answers_pings_and_closes_as_the_websocket_rfc_says() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let mut tcp = stalled_client(daemon.port(), channel_id(Stream::Status));
    tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    send_masked(&mut tcp, 0x9, b"are you there");
    let pong = loop {
        let (opcode, payload) = read_frame(&mut tcp);
        if opcode == 0xA {
            break payload;
        }
    };
    assert_eq!(pong, b"are you there");
    send_masked(&mut tcp, 0x8, &1000u16.to_be_bytes());
    let close = loop {
        let (opcode, payload) = read_frame(&mut tcp);
        if opcode == 0x8 {
            break payload;
        }
    };
    assert_eq!(u16::from_be_bytes([close[0], close[1]]), 1000);
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
}

/// A WebSocket handshake from a client offering the protocol, with these extra header lines;
/// the server's answer (status line and headers, and the body of a refusal).
fn handshake(port: u16, path: &str, headers: &str) -> String {
    let mut tcp = TcpStream::connect(("127.0.0.1", port)).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        tcp,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n{headers}\r\n"
    )
    .unwrap();
    let mut answer = vec![0u8; 4096];
    let n = tcp.read(&mut answer).unwrap_or(0);
    String::from_utf8_lossy(&answer[..n]).into_owned()
}

#[test]
fn a_web_page_of_another_origin_is_refused_and_the_viewers_origins_are_let_in() {
    let daemon = Daemon::start(&["--source", "recordings/desk-sim.mcap", "--loop"]);
    let port = daemon.port();
    let evil = handshake(port, "/", "Origin: https://evil.example\r\n");
    assert!(evil.starts_with("HTTP/1.1 403"), "{evil}");
    assert!(
        evil.contains("--allow-origin https://evil.example"),
        "{evil}"
    );
    for origin in [
        "https://app.foxglove.dev".to_string(),
        "file://".to_string(),
        format!("http://127.0.0.1:{port}"),
    ] {
        let answer = handshake(port, "/", &format!("Origin: {origin}\r\n"));
        assert!(answer.starts_with("HTTP/1.1 101"), "{origin}: {answer}");
    }
    let program = handshake(port, "/", "");
    assert!(program.starts_with("HTTP/1.1 101"), "{program}");
    let (_, said) = daemon.interrupt();
    assert!(said.contains("1 connection(s) refused"), "{said}");
}

#[test]
fn control_needs_the_token_that_kinectd_call_finds_by_itself() {
    let dir = tempfile::tempdir().unwrap();
    let daemon = Daemon::start(&[
        "--source",
        "recordings/desk-sim.mcap",
        "--loop",
        "--record-dir",
        dir.path().to_str().unwrap(),
    ]);
    let refused = ask(
        &daemon.url,
        &[r#"{"op":"setParameters","parameters":[{"name":"/kinectd/jpeg_quality","value":20}],"id":"t"}"#.to_string()],
        2,
    );
    assert_eq!(refused[0]["op"], "status", "{refused:?}");
    assert!(
        refused[0]["message"]
            .as_str()
            .unwrap()
            .contains("control needs this kinectd's token"),
        "{refused:?}"
    );
    assert_eq!(refused[1]["parameters"][0]["value"], 80, "unchanged");
    let wrong = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "call",
            "/kinectd/start_recording",
            "{}",
            "--url",
            &daemon.url,
        ])
        .env("KINECTD_TOKEN", "not-the-token-at-all")
        .output()
        .unwrap();
    assert_eq!(wrong.status.code(), Some(1));
    assert!(text(&wrong).contains("401"), "{}", text(&wrong));
    let started = call(
        &daemon.url,
        "/kinectd/start_recording",
        r#"{"name":"t.mcap"}"#,
    );
    assert!(started.status.success(), "{}", text(&started));
    let stopped = call(&daemon.url, "/kinectd/stop_recording", "{}");
    assert!(stopped.status.success(), "{}", text(&stopped));
    let (_, said) = daemon.interrupt();
    assert!(said.contains("1 control request(s) refused"), "{said}");
}

#[test]
fn the_token_file_is_private_and_gone_when_the_daemon_ends() {
    let runtime = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--listen",
            "127.0.0.1:0",
            "--source",
            "recordings/desk-sim.mcap",
            "--loop",
        ])
        .env("XDG_RUNTIME_DIR", runtime.path())
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let token_line = lines
        .by_ref()
        .map_while(Result::ok)
        .find(|l| l.starts_with("token: "))
        .expect("a token line");
    let path = runtime.path().join("kinectd").join(format!(
        "port-{}.token",
        token_line
            .split(':')
            .nth(3)
            .unwrap()
            .split('/')
            .next()
            .unwrap()
    ));
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&path).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600, "{}", path.display());
    let token = std::fs::read_to_string(&path).unwrap();
    assert!(
        token_line.contains(&format!("?token={}", token.trim())),
        "{token_line}"
    );
    // SAFETY: kill(2) with a pid this test started and has not waited on.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    for _ in lines.map_while(Result::ok) {}
    child.wait().unwrap();
    assert!(!path.exists(), "the token file outlived the daemon");
}

#[test]
fn read_only_refuses_every_control_request_even_with_the_token() {
    let daemon = Daemon::start(&[
        "--source",
        "recordings/desk-sim.mcap",
        "--loop",
        "--read-only",
    ]);
    let out = call(&daemon.url, "/kinectd/set_tilt", r#"{"degrees": 5}"#);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).contains("read-only"), "{}", text(&out));
    let (_, said) = daemon.interrupt();
    assert!(said.contains("access: read-only"), "{said}");
}

#[test]
fn no_auth_warns_and_lets_any_client_control() {
    let daemon = Daemon::start(&[
        "--source",
        "recordings/desk-sim.mcap",
        "--loop",
        "--no-auth",
    ]);
    let set = ask(
        &daemon.url,
        &[r#"{"op":"setParameters","parameters":[{"name":"/kinectd/jpeg_quality","value":20}],"id":"n"}"#.to_string()],
        1,
    );
    assert_eq!(set[0]["parameters"][0]["value"], 20, "{set:?}");
    let (_, said) = daemon.interrupt();
    assert!(said.contains("warning: --no-auth"), "{said}");
}

#[test]
fn on_an_address_other_machines_reach_subscribing_needs_the_token_too() {
    let daemon = Daemon::start(&[
        "--source",
        "recordings/desk-sim.mcap",
        "--loop",
        "--listen",
        "0.0.0.0:0",
    ]);
    let port = daemon.port();
    let anonymous = handshake(port, "/", "");
    assert!(anonymous.starts_with("HTTP/1.1 401"), "{anonymous}");
    let token = daemon.control_url();
    let token = token.rsplit("token=").next().unwrap();
    let admitted = handshake(port, &format!("/?token={token}"), "");
    assert!(admitted.starts_with("HTTP/1.1 101"), "{admitted}");
    let bearer = handshake(port, "/", &format!("Authorization: Bearer {token}\r\n"));
    assert!(bearer.starts_with("HTTP/1.1 101"), "{bearer}");
    // kinectd subscribe, on the same machine, reads the token file.
    let out = subscribe(&format!("ws://127.0.0.1:{port}"), &["--count", "1"]);
    assert!(out.status.success(), "{}", text(&out));
    let (_, said) = daemon.interrupt();
    assert!(said.contains("is reachable from other machines"), "{said}");
}

/// Opens `connections` connections to `url` and sends `calls` `/kinectd/measure` requests on
/// each at once; returns how many were answered and how many refused (with a reason).
fn flood_measure(url: &str, connections: usize, calls: u32, request: &str) -> (usize, usize) {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::tungstenite::Message;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let one = |url: String, request: String| async move {
        let mut handshake = url.as_str().into_client_request().unwrap();
        handshake.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.websocket.v1".parse().unwrap(),
        );
        let address = url
            .trim_start_matches("ws://")
            .split('/')
            .next()
            .unwrap()
            .to_string();
        let tcp = tokio::net::TcpStream::connect(address).await.unwrap();
        let (mut ws, _) = tokio_tungstenite::client_async(handshake, tcp)
            .await
            .unwrap();
        let (mut answered, mut refused) = (0, 0);
        while answered + refused < calls as usize {
            let m = tokio::time::timeout(Duration::from_secs(60), ws.next())
                .await
                .expect("every call is answered")
                .unwrap()
                .unwrap();
            match m {
                Message::Text(t) => {
                    let v: serde_json::Value = serde_json::from_str(t.as_str()).unwrap();
                    match v["op"].as_str() {
                        Some("advertiseServices") => {
                            let id = v["services"]
                                .as_array()
                                .unwrap()
                                .iter()
                                .find(|s| s["name"] == "/kinectd/measure")
                                .unwrap()["id"]
                                .as_u64()
                                .unwrap() as u32;
                            for call in 0..calls {
                                let mut b = vec![0x02];
                                b.extend(id.to_le_bytes());
                                b.extend(call.to_le_bytes());
                                b.extend(4u32.to_le_bytes());
                                b.extend(b"json");
                                b.extend(request.as_bytes());
                                ws.send(Message::binary(b)).await.unwrap();
                            }
                        }
                        Some("serviceCallFailure") => refused += 1,
                        _ => {}
                    }
                }
                Message::Binary(b) if b.first() == Some(&0x03) => answered += 1,
                _ => {}
            }
        }
        (answered, refused)
    };
    runtime.block_on(async {
        let all = (0..connections).map(|_| one(url.to_string(), request.to_string()));
        futures_util::future::join_all(all)
            .await
            .into_iter()
            .fold((0, 0), |(a, r), (x, y)| (a + x, r + y))
    })
}

#[test]
fn a_flood_of_measure_requests_never_costs_the_recording_a_capture() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    // Recorded frames at the sensor's 30 fps: a chain thread that measured would fall behind.
    let depth = repo("tests/data/nyu-raw-depth.pgm");
    let bayer = repo("tests/data/libfreenect-2010-bayer-grbg-640x480.raw");
    let daemon = Daemon::start(&[
        "--source",
        "emulated",
        "--emulated-depth",
        depth.to_str().unwrap(),
        "--emulated-bayer",
        bayer.to_str().unwrap(),
        "--real-time",
        "--frames",
        "60",
        "--record",
        rec.to_str().unwrap(),
    ]);
    let (answered, refused) = flood_measure(&daemon.control_url(), 8, 12, r#"{"boxes": true}"#);
    let (code, said) = daemon.finish();
    assert!(answered > 0, "{said}");
    assert_eq!(answered + refused, 96);
    assert!(
        refused >= 32,
        "each client has 8 calls in flight at most: {refused}"
    );
    assert!(!said.contains("the chain thread was behind"), "{said}");
    assert_eq!(code, Some(0), "{said}");
    let depth = messages(&rec)
        .iter()
        .filter(|m| m.0 == "/kinect/depth/raw")
        .count();
    assert_eq!(depth, 60, "every capture recorded");
}

#[test]
fn a_measure_request_beyond_the_limits_is_refused_saying_them() {
    let daemon = Daemon::start(&["--source", "recordings/desk-sim.mcap", "--loop"]);
    let vertices: Vec<String> = (0..300)
        .map(|k| format!("[{}, {}]", 100 + k % 400, 100 + k / 400))
        .collect();
    let request = format!(r#"{{"polygons": [[{}]]}}"#, vertices.join(","));
    let out = call(&daemon.url, "/kinectd/measure", &request);
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out).contains("at most 256"), "{}", text(&out));
    daemon.interrupt();
}

#[test]
fn a_handshake_without_the_foxglove_subprotocol_is_refused_saying_so() {
    let daemon = Daemon::start(&["--source", "recordings/desk-sim.mcap", "--loop"]);
    let mut tcp = TcpStream::connect(("127.0.0.1", daemon.port())).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        tcp,
        "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    .unwrap();
    let mut answer = String::new();
    let _ = tcp.read_to_string(&mut answer);
    assert!(answer.starts_with("HTTP/1.1 400"), "{answer}");
    assert!(answer.contains("foxglove.websocket.v1"), "{answer}");
    daemon.interrupt();
}

#[test]
fn connections_past_the_cap_are_refused_with_503_and_served_again_once_one_leaves() {
    let daemon = Daemon::start(&[
        "--source",
        "recordings/desk-sim.mcap",
        "--loop",
        "--max-clients",
        "3",
    ]);
    let port = daemon.port();
    let status = channel_id(Stream::Status);
    let mut held: Vec<TcpStream> = (0..3).map(|_| stalled_client(port, status)).collect();
    let refused = handshake(port, "/", "");
    assert!(refused.starts_with("HTTP/1.1 503"), "{refused}");
    assert!(refused.contains("--max-clients"), "{refused}");
    drop(held.pop());
    std::thread::sleep(Duration::from_millis(300));
    let out = subscribe(&daemon.url, &["--count", "1"]);
    assert!(out.status.success(), "{}", text(&out));
    drop(held);
    daemon.interrupt();
}

#[test]
fn a_client_that_takes_nothing_is_closed_after_the_write_timeout() {
    let daemon = Daemon::start(&["--source", "recordings/desk-sim.mcap", "--loop"]);
    let mut stalled = stalled_client(daemon.port(), channel_id(Stream::Points));
    // Its socket's buffers fill within a second; ten seconds later the server gives up.
    std::thread::sleep(Duration::from_secs(14));
    stalled
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut buffer = vec![0u8; 1 << 20];
    let closed = loop {
        match stalled.read(&mut buffer) {
            Ok(0) => break true,
            Ok(_) => continue,
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => break true,
            Err(_) => break false,
        }
    };
    assert!(
        closed,
        "the server kept a client that took nothing for 14 s"
    );
    daemon.interrupt();
}

#[test]
fn a_count_beyond_what_a_latched_channel_holds_ends_saying_so() {
    let daemon = Daemon::start(&["--source", "recordings/desk-sim.mcap", "--loop"]);
    let out = subscribe_within(
        &daemon.url,
        &["--topic", "/kinect/depth/camera_info", "--count", "2"],
        Duration::from_secs(20),
    );
    daemon.interrupt();
    assert_eq!(
        out.status.code(),
        Some(1),
        "it ends by itself: {}",
        text(&out)
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 1);
    assert!(
        text(&out).contains(
            "--count 2 cannot be met: /kinect/depth/camera_info latched and sent all it holds (1 message)"
        ),
        "{}",
        text(&out)
    );
}

#[test]
fn a_quiet_channel_is_waited_for_aloud_until_the_timeout() {
    let daemon = Daemon::start(&["--source", "recordings/desk-sim.mcap", "--loop"]);
    let quiet = subscribe(
        &daemon.url,
        &["--topic", "/kinect/measurements", "--timeout", "2"],
    );
    let short = subscribe(
        &daemon.url,
        &[
            "--topic",
            "/kinect/measurements",
            "--count",
            "1",
            "--timeout",
            "1.5",
        ],
    );
    daemon.interrupt();
    assert!(quiet.status.success(), "{}", text(&quiet));
    let said = String::from_utf8_lossy(&quiet.stderr);
    assert!(
        said.contains("kinectd: waiting for /kinect/measurements (no message for 1.5 s)"),
        "{said}"
    );
    assert_eq!(short.status.code(), Some(1), "{}", text(&short));
    assert!(
        text(&short).contains("--timeout 1.5 s passed after 0 of 1 messages"),
        "{}",
        text(&short)
    );
}

/// Starts a daemon with `vars` as its environment's data folders, has a client record
/// `take-1.mcap`, and returns what the daemon printed.
fn record_take_with(vars: &[(&str, &Path)]) -> String {
    let daemon = Daemon::start_with(&["--source", "recordings/desk-sim.mcap", "--loop"], |c| {
        c.env_remove("STATE_DIRECTORY").env_remove("XDG_DATA_HOME");
        for (name, value) in vars {
            c.env(name, value);
        }
    });
    for (service, request) in [
        ("/kinectd/start_recording", r#"{"name": "take-1.mcap"}"#),
        ("/kinectd/stop_recording", "{}"),
    ] {
        let out = kinectd(&["call", service, request, "--url", &daemon.url]);
        assert!(out.status.success(), "{service}: {}", text(&out));
    }
    daemon.interrupt().1
}

#[test]
fn a_client_started_recording_goes_to_the_users_data_folder_printed_at_the_start() {
    use std::os::unix::fs::PermissionsExt;
    let home = tempfile::tempdir().unwrap();
    let said = record_take_with(&[("HOME", home.path())]);
    let folder = home.path().join(".local/share/kinectd/recordings");
    assert!(
        said.contains(&format!("recordings: {}", folder.display())),
        "{said}"
    );
    assert!(folder.join("take-1.mcap").is_file(), "{said}");
    let mode = std::fs::metadata(&folder).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o700);
    assert!(
        !repo("take-1.mcap").exists(),
        "nothing in the folder it started in"
    );

    let data = home.path().join("xdg");
    let said = record_take_with(&[("HOME", home.path()), ("XDG_DATA_HOME", &data)]);
    let folder = data.join("kinectd/recordings");
    assert!(
        said.contains(&format!("recordings: {}", folder.display())),
        "{said}"
    );
    assert!(folder.join("take-1.mcap").is_file(), "{said}");
}

#[test]
fn published_transforms_hold_no_negative_zero() {
    for (format, topic) in [("foxglove", "/tf"), ("ros2", "/tf_static")] {
        let daemon = Daemon::start(&[
            "--source",
            "recordings/desk-sim.mcap",
            "--loop",
            "--stream-format",
            format,
        ]);
        let out = subscribe(&daemon.url, &["--topic", topic, "--json", "--count", "1"]);
        daemon.interrupt();
        assert!(out.status.success(), "{}", text(&out));
        let line = String::from_utf8_lossy(&out.stdout);
        assert!(line.contains("camera_depth_optical_frame"), "{line}");
        assert!(!line.contains("-0.0"), "{format}: {line}");
    }
}

/// The close code the server answers `frame` (raw bytes a client sends) with.
fn close_code_for(daemon: &Daemon, frame: &[u8]) -> u16 {
    let mut tcp = stalled_client(daemon.port(), channel_id(Stream::Status));
    tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    tcp.write_all(frame).unwrap();
    loop {
        let (opcode, payload) = read_frame(&mut tcp);
        if opcode == 0x8 {
            return u16::from_be_bytes([payload[0], payload[1]]);
        }
    }
}

#[test]
fn a_client_breaking_the_protocol_is_closed_with_the_rfcs_code_for_it() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    // An unmasked client frame is a protocol error.
    assert_eq!(close_code_for(&daemon, &[0x81, 0x02, b'h', b'i']), 1002);
    // Text that is not UTF-8.
    let mask = [1u8, 2, 3, 4];
    let bad: Vec<u8> = [0xffu8, 0xfe]
        .iter()
        .zip(mask)
        .map(|(b, m)| b ^ m)
        .collect();
    let mut frame = vec![0x81, 0x80 | 2];
    frame.extend(mask);
    frame.extend(bad);
    assert_eq!(close_code_for(&daemon, &frame), 1007);
    // A message over a request's 1 MiB: its header is enough.
    let mut big = vec![0x82, 0x80 | 127];
    big.extend((2u64 << 20).to_be_bytes());
    big.extend(mask);
    assert_eq!(close_code_for(&daemon, &big), 1009);
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
}

/// A client's raw WebSocket connection, handshaken and subscribed to nothing.
fn silent_client(port: u16) -> TcpStream {
    let mut tcp = TcpStream::connect(("127.0.0.1", port)).unwrap();
    write!(
        tcp,
        "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\
         Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n"
    )
    .unwrap();
    let mut response = Vec::new();
    let mut byte = [0u8];
    while !response.ends_with(b"\r\n\r\n") {
        tcp.read_exact(&mut byte).unwrap();
        response.push(byte[0]);
    }
    assert!(String::from_utf8_lossy(&response).starts_with("HTTP/1.1 101"));
    tcp
}

#[test]
fn a_client_subscribed_to_nothing_and_silent_is_closed_after_the_idle_timeout() {
    let daemon = Daemon::start(&[
        "--source",
        "recordings/desk-sim.mcap",
        "--loop",
        "--idle-timeout",
        "1",
    ]);
    let mut idle = silent_client(daemon.port());
    let mut reader = stalled_client(daemon.port(), channel_id(Stream::Status));
    idle.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let started = Instant::now();
    let close = loop {
        let (opcode, payload) = read_frame(&mut idle);
        if opcode == 0x8 {
            break payload;
        }
    };
    assert!(started.elapsed() < Duration::from_secs(5));
    assert_eq!(u16::from_be_bytes([close[0], close[1]]), 1000);
    assert!(String::from_utf8_lossy(&close[2..]).contains("idle"));
    // A subscriber that only reads is never idle: it still gets its status messages.
    reader
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        let (opcode, _) = read_frame(&mut reader);
        assert_ne!(opcode, 0x8, "the reading subscriber was closed");
    }
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
    assert!(
        said.contains(
            "0 for asking faster than they read, 0 for breaking the protocol, 1 for idling"
        ),
        "{said}"
    );
}

#[test]
fn a_plain_http_request_gets_told_what_the_address_serves() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let mut tcp = TcpStream::connect(("127.0.0.1", daemon.port())).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        tcp,
        "GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/html\r\n\r\n"
    )
    .unwrap();
    let mut answer = String::new();
    let _ = tcp.read_to_string(&mut answer);
    assert!(answer.starts_with("HTTP/1.1 426"), "{answer}");
    assert!(
        answer.contains(&format!("ws://127.0.0.1:{}", daemon.port())),
        "{answer}"
    );
    assert!(answer.contains("kinectd subscribe"), "{answer}");
    daemon.interrupt();
}

#[test]
fn a_client_flooding_requests_unread_is_closed_as_flooding_not_as_too_slow() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let mut rude = silent_client(daemon.port());
    // Bad requests, each answered with an error the client never reads, until the server
    // stops taking them (its answers fill the socket) and then closes the client.
    let request = br#"{"op":"unsubscribe","subscriptionIds":[77]}"#;
    let mask = [0x12u8, 0x34, 0x56, 0x78];
    let mut frame = vec![0x81, 0x80 | request.len() as u8];
    frame.extend_from_slice(&mask);
    frame.extend(request.iter().enumerate().map(|(i, b)| b ^ mask[i % 4]));
    let frames = frame.repeat(1000);
    rude.set_write_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let started = Instant::now();
    while rude.write_all(&frames).is_ok() && started.elapsed() < Duration::from_secs(40) {}
    assert!(started.elapsed() < Duration::from_secs(40), "never closed");
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
    assert!(
        said.contains("0 client(s) disconnected for falling behind"),
        "{said}"
    );
    assert!(
        said.contains("1 for asking faster than they read"),
        "{said}"
    );
}

#[test]
fn a_control_request_without_the_token_is_counted_refused_not_bad() {
    let daemon = Daemon::start(&["--source", "tests/data/desk-sim-5.mcap", "--loop"]);
    let refused = ask(
        &daemon.url,
        &[r#"{"op":"setParameters","parameters":[{"name":"/kinectd/jpeg_quality","value":20}],"id":"t"}"#.to_string()],
        2,
    );
    assert_eq!(refused[0]["op"], "status", "{refused:?}");
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
    assert!(said.contains(" 0 bad request(s)"), "{said}");
    assert!(said.contains("1 control request(s) refused"), "{said}");
}

#[test]
fn two_hundred_stalled_cloud_subscribers_cost_less_than_50_mb_more_than_one() {
    let daemon = Daemon::start(&[
        "--source",
        "recordings/desk-sim.mcap",
        "--loop",
        "--max-clients",
        "256",
    ]);
    let port = daemon.port();
    let points = channel_id(Stream::Points);
    let mut stalled = vec![stalled_client(port, points)];
    // Long enough for its socket to fill and the cloud it waits on to be the latest.
    std::thread::sleep(Duration::from_secs(3));
    let one = rss_kib(daemon.child.id());
    stalled.extend((1..200).map(|_| stalled_client(port, points)));
    // All of them stalled on full sockets, well within the 10 s write timeout.
    std::thread::sleep(Duration::from_secs(4));
    let many = rss_kib(daemon.child.id());
    let grown_mb = (many.saturating_sub(one)) as f64 / 1024.0;
    eprintln!("RSS: 1 stalled cloud subscriber {one} KiB, 200: {many} KiB (+{grown_mb:.1} MB)");
    assert!(
        grown_mb < 50.0,
        "+{grown_mb:.1} MB for 199 more stalled clients"
    );
    drop(stalled);
    let (code, said) = daemon.interrupt();
    assert_eq!(code, Some(0), "{said}");
}
