//! Several kinectd hosts on one machine: each daemon, with an emulated Kinect of its own
//! serial, runs in a network namespace of its own, joined to a hub namespace by a veth pair;
//! the subscribers (kinectd's own and the independent Python `eclipse-zenoh` one) run in the
//! hub and reach every daemon over Zenoh on TCP. The namespaces are made by the test and
//! removed after it. They need root and iproute2: without them a test says so and passes,
//! unless KINECTD_REQUIRE_NETNS=1 (as CI sets) makes that a failure.
#![cfg(feature = "zenoh")]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;

use common::repo;

const PORT: u16 = 7447;
/// The token the tests' daemons keep (`--token-file`), so their clients can control them.
const TOKEN: &str = "multihost-test-token-0123456789";

/// A token file in `dir` holding [`TOKEN`], private as the daemon requires.
fn token_file(dir: &std::path::Path) -> String {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join("kinectd.token");
    std::fs::write(&path, format!("{TOKEN}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    path.to_str().unwrap().to_string()
}

/// Whether Python has `packages` (`imports` is the import line that needs them); without them
/// a test says so and passes, unless KINECTD_REQUIRE_PYZENOH=1 (as CI sets).
fn python_has(imports: &str, packages: &[&str]) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {imports}")])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var_os("KINECTD_REQUIRE_PYZENOH").is_none(),
            "the Python {} packages are required here",
            packages.join(" and ")
        );
        eprintln!("skipped: pip install {}", packages.join(" "));
    }
    ok
}

fn run(cmd: &[&str]) -> Result<(), String> {
    let out = Command::new(cmd[0])
        .args(&cmd[1..])
        .output()
        .map_err(|e| format!("{}: {e}", cmd[0]))?;
    match out.status.success() {
        true => Ok(()),
        false => Err(format!(
            "{}: {}",
            cmd.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        )),
    }
}

/// A hub namespace and one namespace per daemon host, each joined to the hub by a veth pair
/// on a /24 of its own (hub .1, host .2).
struct Network {
    hub: String,
    hosts: Vec<Host>,
}

struct Host {
    namespace: String,
    /// The veth end in the hub: set down to cut the host off.
    hub_link: String,
    address: String,
}

static NETWORKS: AtomicUsize = AtomicUsize::new(0);

impl Network {
    /// `None` (after saying why) when this machine cannot make namespaces.
    fn new(hosts: usize) -> Option<Network> {
        // Tests run in parallel: each network gets names and subnets of its own.
        let n = std::process::id() % 1000 * 10 + NETWORKS.fetch_add(1, Ordering::Relaxed) as u32;
        let tag = format!("kd{n}");
        let hub = format!("{tag}hub");
        let mut network = Network {
            hub: hub.clone(),
            hosts: Vec::new(),
        };
        let made = (|| {
            run(&["ip", "netns", "add", &hub])?;
            run(&["ip", "-n", &hub, "link", "set", "lo", "up"])?;
            for k in 1..=hosts {
                let namespace = format!("{tag}h{k}");
                let (hub_link, host_link) = (format!("{tag}a{k}"), format!("{tag}b{k}"));
                let subnet = format!("10.{}.{}", 100 + n % 150, k);
                run(&["ip", "netns", "add", &namespace])?;
                network.hosts.push(Host {
                    namespace: namespace.clone(),
                    hub_link: hub_link.clone(),
                    address: format!("{subnet}.2"),
                });
                run(&[
                    "ip", "link", "add", &hub_link, "netns", &hub, "type", "veth", "peer", "name",
                    &host_link, "netns", &namespace,
                ])?;
                run(&[
                    "ip",
                    "-n",
                    &hub,
                    "addr",
                    "add",
                    &format!("{subnet}.1/24"),
                    "dev",
                    &hub_link,
                ])?;
                run(&[
                    "ip",
                    "-n",
                    &namespace,
                    "addr",
                    "add",
                    &format!("{subnet}.2/24"),
                    "dev",
                    &host_link,
                ])?;
                run(&["ip", "-n", &hub, "link", "set", &hub_link, "up"])?;
                run(&["ip", "-n", &namespace, "link", "set", &host_link, "up"])?;
                run(&["ip", "-n", &namespace, "link", "set", "lo", "up"])?;
            }
            Ok::<(), String>(())
        })();
        match made {
            Ok(()) => Some(network),
            Err(e) => {
                assert!(
                    std::env::var_os("KINECTD_REQUIRE_NETNS").is_none(),
                    "network namespaces are required here but cannot be made: {e}"
                );
                eprintln!(
                    "skipped: cannot make network namespaces here (root and iproute2 needed): {e}"
                );
                None
            }
        }
    }

    fn endpoint(&self, k: usize) -> String {
        format!("tcp/{}:{PORT}", self.hosts[k].address)
    }

    fn endpoints(&self) -> Vec<String> {
        (0..self.hosts.len()).map(|k| self.endpoint(k)).collect()
    }

    /// Cuts (or restores) host `k`'s link to the hub.
    fn set_link(&self, k: usize, up: bool) {
        let state = if up { "up" } else { "down" };
        run(&[
            "ip",
            "-n",
            &self.hub,
            "link",
            "set",
            &self.hosts[k].hub_link,
            state,
        ])
        .unwrap();
    }

    /// A command run in `namespace`.
    fn command(namespace: &str, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", namespace, program]);
        c
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth ends in it, and so their peers.
        for host in &self.hosts {
            let _ = run(&["ip", "netns", "del", &host.namespace]);
        }
        let _ = run(&["ip", "netns", "del", &self.hub]);
    }
}

/// A process that is stopped (SIGINT, as Ctrl-C) and reaped when dropped.
struct Process {
    child: Child,
    log: std::path::PathBuf,
}

impl Process {
    /// Stops it as Ctrl-C does and returns what it wrote.
    fn stop(mut self) -> String {
        self.interrupt();
        let _ = self.child.wait();
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn interrupt(&mut self) {
        let _ = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.interrupt();
            let deadline = Instant::now() + Duration::from_secs(10);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// A daemon in host `k`'s namespace: an emulated Kinect (serial KINECTHOSTk) streaming real
/// raw frames at 30 fps, published on Zenoh only, listening on the host's address.
fn daemon(network: &Network, k: usize, dir: &std::path::Path) -> Process {
    let log = dir.join(format!("daemon{k}.log"));
    let file = std::fs::File::create(&log).unwrap();
    let listen = network.endpoint(k);
    let serial = format!("KINECTHOST{}", k + 1);
    let child = Network::command(&network.hosts[k].namespace, env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--source",
            "emulated",
            "--emulated-serial",
            &serial,
            "--emulated-depth",
            repo("tests/data/nyu-raw-depth.pgm").to_str().unwrap(),
            "--emulated-bayer",
            repo("tests/data/libfreenect-2010-bayer-grbg-640x480.raw")
                .to_str()
                .unwrap(),
            "--real-time",
            "--frames",
            "100000",
            "--no-listen",
            "--zenoh",
            "--zenoh-no-multicast",
            "--zenoh-listen",
            &listen,
            "--token-file",
            &token_file(dir),
        ])
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(file.try_clone().unwrap())
        .stderr(file)
        .spawn()
        .unwrap();
    Process { child, log }
}

/// `kinectd subscribe --zenoh --json` in the hub, connected to every host; its lines arrive
/// on the receiver as they are printed.
fn subscriber(
    network: &Network,
    keys: &[&str],
    dir: &std::path::Path,
) -> (Process, mpsc::Receiver<Value>) {
    let log = dir.join("subscriber.log");
    let mut command = Network::command(&network.hub, env!("CARGO_BIN_EXE_kinectd"));
    command.args(["subscribe", "--zenoh", "--json", "--zenoh-no-multicast"]);
    for endpoint in network.endpoints() {
        command.args(["--zenoh-connect", &endpoint]);
    }
    for key in keys {
        command.args(["--key", key]);
    }
    let mut child = command
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (lines, inbox) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
            if lines.send(value).is_err() {
                return;
            }
        }
    });
    (Process { child, log }, inbox)
}

/// Takes lines until `done` says so or `seconds` pass; returns them.
fn until(
    inbox: &mpsc::Receiver<Value>,
    seconds: u64,
    mut done: impl FnMut(&Value) -> bool,
) -> Vec<Value> {
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let mut seen = Vec::new();
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match inbox.recv_timeout(left) {
            Ok(v) => {
                let finished = done(&v);
                seen.push(v);
                if finished {
                    break;
                }
            }
            Err(_) => break,
        }
    }
    seen
}

fn key_of(v: &Value) -> &str {
    v["key"].as_str().unwrap_or_default()
}

fn device_key(k: usize) -> String {
    format!("kinect/KINECTHOST{}", k + 1)
}

#[test]
fn one_subscriber_in_another_namespace_receives_every_daemon_with_its_calibration() {
    let Some(network) = Network::new(3) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let daemons: Vec<Process> = (0..3).map(|k| daemon(&network, k, dir.path())).collect();
    let (sub, inbox) = subscriber(
        &network,
        &[
            "kinect/*/points/decimated",
            "kinect/*/depth/camera_info",
            "kinect/*/tf",
        ],
        dir.path(),
    );
    let mut clouds = [0; 3];
    let mut infos = [false; 3];
    let mut transforms = [false; 3];
    let seen = until(&inbox, 90, |v| {
        for k in 0..3 {
            let key = key_of(v);
            if key == format!("{}/points/decimated", device_key(k)) {
                clouds[k] += 1;
            }
            infos[k] |= key == format!("{}/depth/camera_info", device_key(k));
            transforms[k] |= key == format!("{}/tf", device_key(k));
        }
        clouds.iter().all(|&n| n >= 5) && infos.iter().chain(&transforms).all(|&i| i)
    });
    let report = sub.stop();
    let logs: Vec<String> = daemons.into_iter().map(Process::stop).collect();
    assert!(
        clouds.iter().all(|&n| n >= 5) && infos.iter().chain(&transforms).all(|&i| i),
        "clouds {clouds:?}, camera infos {infos:?}, transforms {transforms:?}\nsubscriber: {report}\ndaemons: {logs:#?}"
    );
    for (k, log) in logs.iter().enumerate() {
        let info = seen
            .iter()
            .find(|v| key_of(v) == format!("{}/depth/camera_info", device_key(k)))
            .unwrap();
        assert_eq!(info["schema"], "foxglove.CameraCalibration");
        assert_eq!(info["message"]["width"], 640);
        assert_eq!(info["message"]["frame_id"], "camera_depth_optical_frame");
        // Each daemon's own calibration: the emulated Kinect's stored one.
        let fx = info["message"]["k"][0].as_f64().unwrap();
        assert!((500.0..650.0).contains(&fx), "fx {fx}");
        let tf = seen
            .iter()
            .find(|v| key_of(v) == format!("{}/tf", device_key(k)))
            .unwrap();
        assert_eq!(tf["schema"], "foxglove.FrameTransform");
        assert!(
            tf["message"]["child_frame_id"]
                .as_str()
                .unwrap()
                .starts_with("camera_"),
            "{tf}"
        );
        let cloud = seen
            .iter()
            .find(|v| key_of(v) == format!("{}/points/decimated", device_key(k)))
            .unwrap();
        assert_eq!(cloud["schema"], "foxglove.PointCloud");
        assert!(
            cloud["message"]["points"].as_u64().unwrap() > 10_000,
            "{cloud}"
        );
        assert!(
            log.contains(&format!("zenoh: {}/**", device_key(k))),
            "{log}"
        );
    }
    assert!(report.contains("from 3 device(s)"), "{report}");
}

#[test]
fn a_cut_link_shows_as_a_gap_and_the_subscriber_resumes_after_it() {
    let Some(network) = Network::new(2) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let daemons: Vec<Process> = (0..2).map(|k| daemon(&network, k, dir.path())).collect();
    let (sub, inbox) = subscriber(&network, &["kinect/*/points/decimated"], dir.path());
    let cut_key = format!("{}/points/decimated", device_key(1));
    let other_key = format!("{}/points/decimated", device_key(0));
    let mut counts = [0; 2];
    until(&inbox, 90, |v| {
        counts[0] += (key_of(v) == other_key) as usize;
        counts[1] += (key_of(v) == cut_key) as usize;
        counts.iter().all(|&n| n >= 5)
    });
    assert!(counts.iter().all(|&n| n >= 5), "before the cut: {counts:?}");

    network.set_link(1, false);
    // Whatever was in flight when the link went down may still arrive: wait it out.
    until(&inbox, 1, |_| false);
    let during = until(&inbox, 3, |_| false);
    network.set_link(1, true);
    let from_cut = during.iter().filter(|v| key_of(v) == cut_key).count();
    let from_other = during.iter().filter(|v| key_of(v) == other_key).count();
    assert_eq!(from_cut, 0, "messages crossed a cut link");
    assert!(
        from_other >= 10,
        "the other host stopped too: {from_other} in 3 s"
    );

    let mut gap = None;
    let mut after = 0;
    let resumed = until(&inbox, 60, |v| {
        if v["gap"]["key"] == cut_key.as_str() {
            gap = Some(v["gap"].clone());
        }
        after += (key_of(v) == cut_key) as usize;
        gap.is_some() && after >= 5
    });
    let report = sub.stop();
    for d in daemons {
        d.stop();
    }
    let gap = gap.unwrap_or_else(|| panic!("no gap reported: {resumed:?}\n{report}"));
    assert!(after >= 5, "the cut host did not resume: {after}\n{report}");
    // Three seconds at up to 30 clouds a second were lost, and said to be.
    let missed = gap["missed"].as_u64().unwrap();
    assert!(missed >= 10, "{gap}");
    assert_eq!(
        gap["sequence"].as_u64().unwrap() - gap["after_sequence"].as_u64().unwrap() - 1,
        missed
    );
    assert!(
        report.contains(&format!("{cut_key}: ")) && report.contains("missed in"),
        "{report}"
    );
}

#[test]
fn an_independent_zenoh_client_decodes_every_daemon_and_calls_its_services() {
    let Some(network) = Network::new(2) else {
        return;
    };
    if !python_has("zenoh, google.protobuf", &["eclipse-zenoh", "protobuf"]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let daemons: Vec<Process> = (0..2).map(|k| daemon(&network, k, dir.path())).collect();
    let tilt = format!("{}/@srv/set_tilt?token={TOKEN}", device_key(0));
    let measure = format!("{}/@srv/measure?token={TOKEN}", device_key(1));
    let mut command = Network::command(&network.hub, "python3");
    command.arg(repo("tests/python/zenoh_subscribe.py"));
    command.args(network.endpoints());
    command.args(["--seconds", "4"]);
    command.args(["--call", &tilt, r#"{"degrees": 10}"#]);
    command.args(["--call", &tilt, r#"{"degrees": 99}"#]);
    command.args(["--call", &measure, r#"{"planes": 1}"#]);
    command.args(["--call", &measure, "not json"]);
    let out = command.output().unwrap();
    let logs: Vec<String> = daemons.into_iter().map(Process::stop).collect();
    assert!(
        out.status.success(),
        "{}\n{logs:#?}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    for k in 0..2 {
        let d = &v["devices"][device_key(k)];
        assert!(d["channels"].as_u64().unwrap() >= 20, "{d}");
        let depth = &d["camera_info"]["depth/camera_info"];
        assert_eq!(depth["width"], 640);
        assert_eq!(depth["height"], 480);
        assert_eq!(depth["frame_id"], "camera_depth_optical_frame");
        assert_eq!(
            depth["encoding"],
            "application/protobuf;foxglove.CameraCalibration"
        );
        assert_eq!(
            d["camera_info"]["rgb/camera_info"]["frame_id"],
            "camera_rgb_optical_frame"
        );
        assert!(d["clouds"].as_u64().unwrap() >= 10, "{d}");
        let sequences: Vec<u64> = d["sequences"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_u64().unwrap())
            .collect();
        assert!(sequences.windows(2).all(|w| w[1] > w[0]), "{sequences:?}");
        let cloud = &d["cloud"];
        assert_eq!(cloud["point_stride"], 16);
        assert_eq!(
            cloud["fields"],
            serde_json::json!(["x", "y", "z", "red", "green", "blue", "alpha"])
        );
        assert!(cloud["points"].as_u64().unwrap() > 10_000, "{cloud}");
    }
    assert_eq!(v["wildcard_reached_services"], false);
    let calls = v["calls"].as_array().unwrap();
    assert_eq!(calls.len(), 4, "{calls:?}");
    assert_eq!(calls[0]["ok"]["degrees"], 10.0);
    assert!(
        calls[1]["error"].as_str().unwrap().contains("±31°"),
        "{}",
        calls[1]
    );
    assert_eq!(calls[2]["ok"]["task"], "planes");
    assert_eq!(calls[2]["ok"]["planes"].as_array().unwrap().len(), 1);
    assert!(
        calls[3]["error"].as_str().unwrap().contains("bad request"),
        "{}",
        calls[3]
    );
    for log in &logs {
        assert!(log.contains("1 bad request(s)"), "{log}");
    }
}

/// A daemon on this host with an emulated Kinect at 30 fps, on Zenoh only, listening on
/// `endpoint` (no multicast), with `extra` options; its output in `dir/daemon.log`.
fn loopback_daemon(dir: &std::path::Path, endpoint: &str, extra: &[&str]) -> Process {
    let log = dir.join("daemon.log");
    let file = std::fs::File::create(&log).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--source",
            "emulated",
            "--real-time",
            "--frames",
            "100000",
        ])
        .args([
            "--no-listen",
            "--zenoh",
            "--zenoh-no-multicast",
            "--zenoh-listen",
            endpoint,
            "--token-file",
            &token_file(dir),
        ])
        .args(extra)
        // The ROS 2 format's domain is the default one, whatever the environment says.
        .env_remove("ROS_DOMAIN_ID")
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(file.try_clone().unwrap())
        .stderr(file)
        .spawn()
        .unwrap();
    Process { child, log }
}

#[test]
fn a_zenoh_service_call_without_the_token_is_refused_saying_why() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let daemon = loopback_daemon(dir.path(), &endpoint, &[]);
    // A client of another user's runtime folder: no token file to find.
    let elsewhere = tempfile::tempdir().unwrap();
    let refused = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .env_remove("KINECTD_TOKEN")
        .env("XDG_RUNTIME_DIR", elsewhere.path())
        .args(["call", "/kinectd/set_tilt", r#"{"degrees": 5}"#, "--zenoh"])
        .args(["--zenoh-id", "EMULATED00000001", "--zenoh-no-multicast"])
        .args(["--zenoh-connect", &endpoint])
        .output()
        .unwrap();
    let report = daemon.stop();
    assert!(!refused.status.success(), "{refused:?}");
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(why.contains("control needs this kinectd's token"), "{why}");
    assert!(
        report.contains("1 service call(s) refused for want of the token"),
        "{report}"
    );
}

#[test]
fn a_late_joiner_gets_every_latched_transform_not_only_the_last() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let daemon = loopback_daemon(dir.path(), &endpoint, &[]);
    // Joins once the daemon has published its header (both transforms on one key), so
    // what it gets of /tf is the answers to its query, which must be both.
    let mut latched = Vec::new();
    for _ in 0..10 {
        std::thread::sleep(Duration::from_secs(1));
        let out = Command::new(env!("CARGO_BIN_EXE_kinectd"))
            .args(["subscribe", "--zenoh", "--json", "--zenoh-no-multicast"])
            .args(["--zenoh-connect", &endpoint, "--key", "kinect/*/tf"])
            .args(["--count", "2", "--timeout", "5"])
            .output()
            .unwrap();
        latched = String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .filter(|v| v["latched"] == true)
            .map(|v| {
                v["message"]["child_frame_id"]
                    .as_str()
                    .unwrap_or("")
                    .to_string()
            })
            .collect::<Vec<_>>();
        if !latched.is_empty() {
            break;
        }
    }
    let report = daemon.stop();
    latched.sort();
    assert_eq!(
        latched,
        ["camera_depth_optical_frame", "camera_rgb_optical_frame"],
        "{report}"
    );
}

/// A free loopback TCP port.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn kinectd_call_over_zenoh_is_answered_and_a_refusal_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let daemon = loopback_daemon(dir.path(), &endpoint, &[]);
    let call = |service: &str, request: &str| {
        Command::new(env!("CARGO_BIN_EXE_kinectd"))
            .env("KINECTD_TOKEN", TOKEN)
            .args([
                "call",
                service,
                request,
                "--zenoh",
                "--zenoh-id",
                "EMULATED00000001",
            ])
            .args(["--zenoh-no-multicast", "--zenoh-connect", &endpoint])
            .output()
            .unwrap()
    };
    let tilted = call("/kinectd/set_tilt", r#"{"degrees": 5}"#);
    let refused = call("set_tilt", r#"{"degrees": 99}"#);
    let unknown = call("/kinectd/dance", "{}");
    let report = daemon.stop();
    assert!(tilted.status.success(), "{tilted:?}\n{report}");
    let answer: Value = serde_json::from_slice(&tilted.stdout).unwrap();
    assert_eq!(answer["degrees"], 5.0);
    assert!(!refused.status.success());
    let why = String::from_utf8_lossy(&refused.stderr);
    assert!(
        why.contains("/kinectd/set_tilt") && why.contains("±31°"),
        "{why}"
    );
    assert!(!unknown.status.success());
    let why = String::from_utf8_lossy(&unknown.stderr);
    assert!(why.contains("/kinectd/start_recording"), "{why}");
    assert!(report.contains("1 bad request(s)"), "{report}");
}

#[test]
fn in_the_ros2_format_an_independent_zenoh_client_decodes_cdr_by_the_catalogues_definitions() {
    if !python_has(
        "zenoh, mcap_ros2._dynamic",
        &["eclipse-zenoh", "mcap-ros2-support"],
    ) {
        return;
    }
    let calibration = common::source_calibration("emulated");
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let daemon = loopback_daemon(dir.path(), &endpoint, &["--stream-format", "ros2"]);
    let out = Command::new("python3")
        .arg(repo("tests/python/zenoh_ros2.py"))
        .args([endpoint.as_str(), "--seconds", "20"])
        .output()
        .unwrap();
    let report = daemon.stop();
    assert!(
        out.status.success(),
        "{}\n{report}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = &v["kinect/EMULATED00000001"];
    let catalogue = &d["catalogue"];
    assert_eq!(catalogue["tf"]["topic"], "/tf_static");
    assert_eq!(catalogue["tf"]["schemaName"], "tf2_msgs/msg/TFMessage");
    assert_eq!(catalogue["points"]["encoding"], "cdr");
    assert_eq!(catalogue["points"]["schemaEncoding"], "ros2msg");
    assert_eq!(catalogue["depth/camera_info"]["latched"], true);

    let m = &d["messages"];
    let info = &m["depth/camera_info"];
    assert_eq!(
        info["encoding"],
        "application/cdr;sensor_msgs/msg/CameraInfo"
    );
    assert_eq!(info["frame_id"], "camera_depth_optical_frame");
    common::assert_k_is(&info["k"], &calibration.depth_camera);
    assert_eq!(m["rgb/camera_info"]["frame_id"], "camera_rgb_optical_frame");
    let tf = m["tf"].as_array().unwrap();
    let rgb = tf
        .iter()
        .find(|t| t["child"] == "camera_rgb_optical_frame")
        .unwrap();
    let want = calibration.depth_to_rgb.inverse().translation.vector;
    let got: Vec<f64> = serde_json::from_value(rgb["translation"].clone()).unwrap();
    assert!(
        got.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-9),
        "{got:?}"
    );

    let cloud = &m["points"];
    assert_eq!(
        cloud["encoding"],
        "application/cdr;sensor_msgs/msg/PointCloud2"
    );
    assert_eq!(cloud["fields"], common::point_cloud2_fields());
    let points = cloud["width"].as_u64().unwrap();
    assert!(points > 100_000, "{cloud}");
    assert_eq!(cloud["data_bytes"].as_u64(), Some(points * 16));
    assert!(cloud["z_min"].as_f64().unwrap() > 0.3 && cloud["z_max"].as_f64().unwrap() < 10.0);
}

#[test]
fn ros_2_nodes_on_rmw_zenoh_find_kinectds_topics_and_receive_them() {
    if !python_has(
        "zenoh, zenoh_ros2_sdk",
        &["eclipse-zenoh", "zenoh-ros2-sdk"],
    ) {
        return;
    }
    let calibration = common::source_calibration("emulated");
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let daemon = loopback_daemon(dir.path(), &endpoint, &["--stream-format", "ros2"]);
    let messages = dir.path().join("msg");
    let out = Command::new("python3")
        .arg(repo("tests/python/ros2_node.py"))
        .args(["127.0.0.1", &port.to_string(), messages.to_str().unwrap()])
        .args(["--seconds", "30"])
        .output()
        .unwrap();
    let report = daemon.stop();
    assert!(
        out.status.success(),
        "{}\n{report}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(
        report.contains("ROS 2 node /kinectd on domain 0"),
        "{report}"
    );
    assert!(report.contains("messages put on ROS 2 topics"), "{report}");

    // `ros2 topic list -t`, by liveliness tokens.
    let topics = &v["topics"];
    for (topic, type_name) in [
        ("/kinect/points", "sensor_msgs/msg/PointCloud2"),
        ("/kinect/points/organized", "sensor_msgs/msg/PointCloud2"),
        ("/kinect/depth/image", "sensor_msgs/msg/Image"),
        ("/kinect/rgb/compressed", "sensor_msgs/msg/CompressedImage"),
        ("/kinect/depth/camera_info", "sensor_msgs/msg/CameraInfo"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
    ] {
        assert_eq!(topics[topic], serde_json::json!([type_name]), "{topics}");
    }
    assert!(topics.get("/kinect/status").is_none(), "{topics}");
    // The SDK's own type hashes (from the definitions) are those in kinectd's keys.
    for (topic, type_name) in [
        ("/kinect/points", "sensor_msgs/msg/PointCloud2"),
        ("/kinect/depth/camera_info", "sensor_msgs/msg/CameraInfo"),
        ("/tf_static", "tf2_msgs/msg/TFMessage"),
    ] {
        let ours = kinectd::pubsub::type_hash::rihs01(type_name).unwrap();
        assert_eq!(v["hashes"][topic], ours.as_str(), "{topic}");
    }
    let publishers = v["tf_static_publishers"].as_array().unwrap();
    assert_eq!(publishers.len(), 1, "{publishers:?}");
    assert_eq!(publishers[0]["node"], "kinectd");
    assert_eq!(publishers[0]["qos"], ":1:,1:,:,:,,");

    // What a subscription receives, decoded by rosbags.
    let points = &v["points"];
    assert_eq!(points["frame_id"], "camera_depth_optical_frame");
    assert_eq!(
        points["fields"],
        serde_json::json!([["x", 0, 7], ["y", 4, 7], ["z", 8, 7], ["rgba", 12, 6]])
    );
    let n = points["width"].as_u64().unwrap();
    assert!(n > 100_000, "{points}");
    assert_eq!(points["data_bytes"].as_u64(), Some(n * 16));
    assert_eq!(points["z_in_range"], true);
    let info = &v["camera_info"];
    assert_eq!(info["frame_id"], "camera_depth_optical_frame");
    common::assert_k_is(&info["k"], &calibration.depth_camera);
    // The late joiners' transforms came from the publisher's history: to the SDK's
    // subscription, and to zenoh-ext's advanced subscriber (rmw_zenoh's transient local).
    for tf in [&v["tf_static"], &v["advanced_tf_static"]] {
        let tf = tf
            .as_array()
            .unwrap_or_else(|| panic!("no transforms in {v}"));
        assert!(
            tf.iter().any(|t| t["parent"] == "camera_link" && t["child"] == "camera_depth_optical_frame"),
            "{tf:?}"
        );
    }
}

#[test]
fn a_ros_domain_id_in_the_environment_that_is_no_domain_stops_the_run_saying_so() {
    let out = Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args(["run", "--source", "emulated", "--stream-format", "ros2"])
        .args(["--no-listen", "--zenoh", "--zenoh-no-multicast"])
        .env("ROS_DOMAIN_ID", "seven")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("ROS_DOMAIN_ID=\"seven\" is not a ROS domain id"),
        "{said}"
    );
}
