//! The `kinectd` binary, used the way a user would.

use kinectd::calib::KinectCalibration;
use kinectd::fakenect::{self, EntryKind};
use kinectd::scene::render::Renderer;
use kinectd::scene::Scene;

mod common;

use common::{captures_processed, interrupted_past, kinectd, replay, repo, run_offline, text};

#[test]
fn every_subcommand_has_help() {
    for args in [
        vec!["--help"],
        vec!["run", "--no-listen", "--help"],
        vec!["sim", "--help"],
        vec!["calib", "show", "--help"],
        vec!["calib", "convert", "--help"],
        vec!["bench", "--help"],
        vec!["info", "--help"],
        vec!["recover", "--help"],
        vec!["import", "tum", "--help"],
        vec!["import", "nyu", "--help"],
        vec!["import", "fakenect", "--help"],
        vec!["export", "fakenect", "--help"],
        vec!["export", "ply", "--help"],
        vec!["export", "png", "--help"],
        vec!["tilt", "--help"],
        vec!["led", "--help"],
    ] {
        let out = kinectd(&args);
        assert!(out.status.success(), "{args:?}: {}", text(&out));
        assert!(text(&out).contains("Usage:"), "{args:?}");
    }
}

#[test]
fn sim_writes_a_fakenect_folder_with_the_rendered_frames_and_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("box");
    let scene_path = repo("config/scenes/box-on-floor.toml");
    let out = kinectd(&[
        "sim",
        scene_path.to_str().unwrap(),
        "--frames",
        "2",
        "-o",
        out_dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));

    let index = fakenect::read_index(&out_dir).unwrap();
    let count = |k| index.iter().filter(|e| e.kind == k).count();
    assert_eq!(
        (
            count(EntryKind::Depth),
            count(EntryKind::Rgb),
            count(EntryKind::Accelerometer)
        ),
        (2, 2, 2)
    );
    let depth = index
        .iter()
        .filter(|e| e.kind == EntryKind::Depth)
        .collect::<Vec<_>>();
    assert_eq!(
        depth[1].timestamp - depth[0].timestamp,
        2_002_155,
        "30 fps in 60 MHz ticks"
    );

    let scene = Scene::load(&scene_path).unwrap();
    let renderer = Renderer::new(&scene, &KinectCalibration::kinect_v1_default()).unwrap();
    for (k, entry) in depth.iter().enumerate() {
        let (w, h, raw) = fakenect::read_depth(&out_dir.join(&entry.file_name)).unwrap();
        assert_eq!((w, h), (640, 480));
        assert_eq!(
            raw,
            renderer.render(k as u64).raw_depth,
            "frame {k} bit for bit"
        );
    }
    for name in [
        "calibration.toml",
        "scene.toml",
        "frames.toml",
        "depth-0001.pfm",
        "labels-0001.pgm",
        "bayer-0001.pgm",
        "rgb-0001.ppm",
    ] {
        assert!(out_dir.join("groundtruth").join(name).is_file(), "{name}");
    }
    let pfm = std::fs::read(out_dir.join("groundtruth/depth-0000.pfm")).unwrap();
    assert!(pfm.starts_with(b"Pf\n640 480\n-1.0\n"));
    assert_eq!(pfm.len(), 16 + 640 * 480 * 4);

    let again = kinectd(&[
        "sim",
        scene_path.to_str().unwrap(),
        "--frames",
        "1",
        "-o",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!again.status.success());
    assert!(
        text(&again).contains("already exists; pass --force"),
        "{}",
        text(&again)
    );

    let run = run_offline(out_dir.to_str().unwrap(), &[]);
    assert!(run.status.success(), "{}", text(&run));
    assert!(
        text(&run).contains("captures processed: 2 (2 with colour)"),
        "{}",
        text(&run)
    );
    // The summary says which per-pixel kernels ran.
    let kernel = kinectd::process::kernel::Kernel::detect().name();
    assert!(
        text(&run).contains(&format!("one core, {kernel} kernels")),
        "{}",
        text(&run)
    );
}

#[test]
fn run_processes_the_bundled_sample_recording() {
    let out = replay("tests/data/desk-sim-5.mcap", &[]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(t.contains("captures processed: 5 (5 with colour)"), "{t}");
    assert!(t.contains("dropped by the source: 0"), "{t}");
}

/// The "valid depth: N %" and digest lines of a digest run on the bundled sample.
fn valid_depth_and_digest(filters: &[&str]) -> (f64, String) {
    let mut args = vec![
        "run",
        "--no-listen",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--rate",
        "max",
        "--digest",
    ];
    for f in filters {
        args.extend(["--filter", f]);
    }
    let out = kinectd(&args);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    let valid = t
        .lines()
        .find_map(|l| l.strip_prefix("valid depth: "))
        .and_then(|l| l.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no valid depth line: {t}"));
    let digest = t
        .lines()
        .find(|l| l.starts_with("output digest:"))
        .unwrap_or_else(|| panic!("no digest: {t}"))
        .to_string();
    (valid, digest)
}

#[test]
fn depth_filters_given_on_the_command_line_change_the_products() {
    let (valid, digest) = valid_depth_and_digest(&[]);
    let (filled, filled_digest) = valid_depth_and_digest(&["hole-fill"]);
    assert!(
        filled > valid,
        "hole filling covers more: {valid} → {filled}"
    );
    assert_ne!(filled_digest, digest);
    let (smoothed, smoothed_digest) = valid_depth_and_digest(&["median3", "spatial:alpha=0.3"]);
    assert_eq!(smoothed, valid, "smoothing opens and fills no holes");
    assert_ne!(smoothed_digest, digest);
    let out = run_offline(
        "tests/data/desk-sim-5.mcap",
        &["--filter", "spatial:alpha=2"],
    );
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("alpha must be"), "{}", text(&out));
}

#[test]
fn run_reports_and_fails_on_a_damaged_recording() {
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("rec");
    let out = kinectd(&[
        "export",
        "fakenect",
        "tests/data/desk-sim-5.mcap",
        "-o",
        copy.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let index = fakenect::read_index(&copy).unwrap();
    let first_depth = index.iter().find(|e| e.kind == EntryKind::Depth).unwrap();
    let path = copy.join(&first_depth.file_name);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..1000]).unwrap();
    let out = run_offline(copy.to_str().unwrap(), &[]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    let t = text(&out);
    assert!(
        t.contains("captures processed: 4") && t.contains("dropped by the source: 1"),
        "{t}"
    );
    assert!(
        t.contains(&first_depth.file_name),
        "the damaged file is named: {t}"
    );
}

#[test]
fn run_on_a_scene_source_renders_and_processes_it() {
    let out = run_offline(
        "config/scenes/plane-1m.toml",
        &["--frames", "2", "--demosaic", "bilinear"],
    );
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("captures processed: 2"));
}

#[test]
fn calib_convert_writes_toml_that_calib_show_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("kinect.toml");
    let out = kinectd(&[
        "calib",
        "convert",
        "tests/data/stereo-thesis.yml",
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let show = kinectd(&["calib", "show", out_path.to_str().unwrap()]);
    assert!(show.status.success(), "{}", text(&show));
    assert!(text(&show).contains("fx 594.2546"), "{}", text(&show));
}

#[test]
fn calib_show_of_a_broken_file_names_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.yaml");
    std::fs::write(&bad, "image_width: 640\nimage_height: 480\ncamera_name: rgb\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 2]\n").unwrap();
    let out = kinectd(&["calib", "show", bad.to_str().unwrap()]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("bad.yaml")
            && t.contains("camera_matrix.data")
            && t.contains("3 values for a 3x3"),
        "{t}"
    );
}

#[test]
fn a_scene_with_a_bad_object_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("s.toml");
    std::fs::write(
        &scene,
        "name = \"x\"\n[[object]]\nname = \"ball\"\nshape = \"sphere\"\nradius = -1.0\n",
    )
    .unwrap();
    let out = kinectd(&[
        "sim",
        scene.to_str().unwrap(),
        "--frames",
        "1",
        "-o",
        dir.path().join("o").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("s.toml") && t.contains("object[0] (ball)") && t.contains("radius"),
        "{t}"
    );
}

#[test]
fn run_against_the_emulated_kinect_goes_through_the_driver() {
    let out = run_offline(
        "emulated:config/scenes/box-on-floor.toml",
        &["--frames", "3"],
    );
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(t.contains("source: emulated:"), "{t}");
    assert!(
        t.contains("the device's factory calibration"),
        "a device with no --calib uses its own: {t}"
    );
    assert!(
        t.contains("registration: the device's registration tables"),
        "{t}"
    );
    assert!(
        t.contains("depth stream: 726 packets, 3 frames delivered"),
        "{t}"
    );
    assert!(
        t.contains("video stream: 486 packets, 3 frames delivered"),
        "{t}"
    );
    assert!(t.contains("captures processed: 3 (3 with colour)"), "{t}");
    assert!(t.contains("dropped by the source: 0"), "{t}");
}

#[test]
fn info_without_a_kinect_says_so_and_fails() {
    let out = kinectd(&["info"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let t = text(&out);
    assert!(
        t.contains("no Kinect found") || t.contains("no USB host"),
        "{t}"
    );
}

#[test]
fn live_source_without_a_kinect_is_a_clear_error() {
    let out = run_offline("live:A00366A20113045A", &["--frames", "1"]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("no Kinect found") || t.contains("no USB host"),
        "{t}"
    );
}

#[test]
fn tilt_refuses_without_a_motor_and_clap_refuses_bad_led_modes() {
    let out = kinectd(&["tilt", "-10"]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("no Kinect motor") || t.contains("no USB host"),
        "{t}"
    );
    let out = kinectd(&["led", "purple"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).contains("blink-green"), "{}", text(&out));
}

#[test]
fn a_fakenect_folder_with_an_empty_index_says_the_recording_was_cut_off() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("INDEX.txt"), "").unwrap();
    std::fs::write(dir.path().join("d-1.000000-100.pgm"), b"P5 640 480 65535\n").unwrap();
    let out = run_offline(dir.path().to_str().unwrap(), &[]);
    assert!(!out.status.success());
    let t = text(&out);
    assert!(
        t.contains("holds 1 recorded files") && t.contains("cut off"),
        "{t}"
    );
}

#[test]
fn bench_times_the_chain_with_the_kernels_asked_for() {
    let out = kinectd(&[
        "bench",
        "--iterations",
        "5",
        "--only",
        "unpack + metres",
        "--kernel",
        "portable",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("portable kernels"), "{stdout}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("RESULT kinectd unpack + metres, one pass (portable)"))
        .unwrap_or_else(|| panic!("no result line in {stdout}"));
    let median: f64 = line
        .split_whitespace()
        .skip_while(|w| *w != "median")
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(median > 0.0 && median < 1000.0, "{line}");
}

#[test]
fn zenoh_options_are_in_the_help_only_of_a_build_with_zenoh() {
    for (command, zenoh_option) in [
        ("run", "--zenoh-connect"),
        ("subscribe", "--zenoh-mode"),
        ("call", "--zenoh-id"),
        ("bench", "--fleet"),
    ] {
        let args = [command, "--help"];
        let out = kinectd(&args);
        assert!(out.status.success(), "{}", text(&out));
        let help = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            help.contains(zenoh_option),
            cfg!(feature = "zenoh"),
            "`kinectd {}`:\n{help}",
            args.join(" ")
        );
    }
}

#[test]
fn bench_with_a_selection_that_matches_no_stage_is_a_usage_error_listing_the_stages() {
    let out = kinectd(&["bench", "--iterations", "5", "--only", "nothing"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.starts_with("kinectd: error: no stage's name contains `nothing`")
            && stderr.contains("kinectd unpack 11-bit"),
        "{stderr}"
    );
    assert!(!String::from_utf8_lossy(&out.stdout).contains("RESULT"));
}

#[test]
fn bench_with_kernels_this_cpu_lacks_is_an_error_saying_so() {
    if kinectd::process::kernel::Kernel::Avx512.is_available() {
        eprintln!("skipped: this CPU runs every kernel");
        return;
    }
    let out = kinectd(&["bench", "--iterations", "5", "--kernel", "avx512"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.starts_with("kinectd: error: this CPU cannot run the avx512 kernels"),
        "{stderr}"
    );
}

/// The systemd unit's command line is one kinectd accepts: run with the unit's own flags
/// (the source, the port and the recording's folder swapped for a test's), it records its
/// first segment.
#[test]
fn the_systemd_units_command_line_runs() {
    let unit = std::fs::read_to_string(repo("config/kinectd.service")).unwrap();
    let exec = unit
        .lines()
        .find_map(|l| l.strip_prefix("ExecStart="))
        .expect("an ExecStart line");
    let command = exec
        .strip_prefix("/usr/local/bin/kinectd ")
        .expect("the unit runs kinectd");
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("kinect.mcap");
    let mut args: Vec<String> = Vec::new();
    let mut words = command.split_whitespace();
    while let Some(w) = words.next() {
        match w {
            "--source" => {
                words.next();
                args.extend(["--source".into(), "tests/data/desk-sim-5.mcap".into()]);
            }
            "--listen" => {
                words.next();
                args.extend(["--listen".into(), "127.0.0.1:0".into()]);
            }
            "--record" => {
                words.next();
                args.extend(["--record".into(), rec.to_str().unwrap().into()]);
            }
            other => args.push(other.to_string()),
        }
    }
    assert_eq!(args[0], "run");
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = kinectd(&args);
    assert!(out.status.success(), "{args:?}: {}", text(&out));
    assert!(
        dir.path().join("kinect-0001.mcap").exists(),
        "{}",
        text(&out)
    );
    assert!(unit.contains("KillSignal=SIGINT"));
    assert!(unit.contains("User=kinectd"));
}

#[test]
fn the_udev_rules_grant_the_kinect_to_the_seat_and_the_kinect_group_only() {
    let rules = std::fs::read_to_string(repo("udev/51-kinect.rules")).unwrap();
    let rules: Vec<&str> = rules
        .lines()
        .filter(|l| l.starts_with("SUBSYSTEM"))
        .collect();
    assert_eq!(rules.len(), 8);
    for r in rules {
        assert!(r.contains(r#"TAG+="uaccess""#), "{r}");
        assert!(
            r.contains(r#"GROUP="kinect""#) && r.contains(r#"MODE="0660""#),
            "{r}"
        );
    }
}

fn run_options() -> Vec<String> {
    let help = text(&kinectd(&["run", "--help"]));
    let mut options: Vec<String> = help
        .lines()
        .filter(|l| l.starts_with("      --"))
        .filter_map(|l| l.trim_start().strip_prefix("--"))
        .filter_map(|l| l.split([' ', '<']).next())
        .filter(|o| *o != "help" && *o != "config")
        .map(|o| o.replace('-', "_"))
        .collect();
    options.sort();
    options.dedup();
    options
}

#[test]
fn the_documented_config_file_names_every_run_option() {
    let config = std::fs::read_to_string(repo("config/kinectd.toml")).unwrap();
    let mut keys: Vec<String> = config
        .lines()
        .filter_map(|l| l.strip_prefix("# "))
        .filter(|l| !l.starts_with("---"))
        .filter_map(|l| l.split_once(" = ").map(|(k, _)| k.to_string()))
        .collect();
    keys.sort();
    assert_eq!(keys, run_options());
}

#[test]
fn a_config_file_sets_options_and_the_command_line_overrides_them() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("k.toml");
    std::fs::write(
        &config,
        "source = \"tests/data/desk-sim-5.mcap\"\nrate = \"max\"\nloop = true\nframes = 7\nno_listen = true\n",
    )
    .unwrap();
    let out = kinectd(&["run", "--config", config.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        text(&out).contains("captures processed: 7"),
        "{}",
        text(&out)
    );
    let out = kinectd(&["run", "--config", config.to_str().unwrap(), "--frames", "2"]);
    assert!(
        text(&out).contains("captures processed: 2"),
        "{}",
        text(&out)
    );
    std::fs::write(
        &config,
        "source = \"tests/data/desk-sim-5.mcap\"\nrate = \"max\"\nno_listen = true\nfilter = [\"median3\", \"temporal:persistence=2\"]\n",
    )
    .unwrap();
    let out = kinectd(&["run", "--config", config.to_str().unwrap()]);
    assert!(
        text(&out).contains("depth filters: median3 temporal:alpha=0.4,delta=8,persistence=2"),
        "{}",
        text(&out)
    );
    // The documented file, all defaults, changes nothing.
    let out = kinectd(&[
        "run",
        "--config",
        "config/kinectd.toml",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--no-listen",
    ]);
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn an_unknown_key_or_a_bad_value_in_the_config_is_a_startup_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("k.toml");
    for (line, expected) in [
        ("sauce = \"live\"", "unknown key `sauce`"),
        ("rate = \"fast\"", "key `rate`"),
        ("jpeg_quality = 500", "key `jpeg_quality`"),
        ("loop = \"yes\"", "key `loop`"),
        ("source = [", "not valid TOML"),
        ("filter = [\"blur\"]", "key `filter`"),
    ] {
        std::fs::write(&config, format!("{line}\n")).unwrap();
        let out = kinectd(&["run", "--config", config.to_str().unwrap(), "--no-listen"]);
        assert_eq!(out.status.code(), Some(2), "{line}: {}", text(&out));
        let t = text(&out);
        assert!(t.contains(expected) && t.contains("k.toml"), "{line}: {t}");
    }
    let out = kinectd(&["run", "--config", "/nonexistent/k.toml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).contains("/nonexistent/k.toml"), "{}", text(&out));
}

#[test]
fn a_ros_domain_needs_the_ros2_format_on_zenoh_and_is_a_ros_domain() {
    let alone = kinectd(&[
        "run",
        "--source",
        "tests/data/desk-sim-5.mcap",
        "--ros-domain-id",
        "3",
    ]);
    assert!(!alone.status.success());
    let said = text(&alone);
    assert!(
        said.contains("--ros-domain-id") && said.contains("--zenoh and --stream-format ros2"),
        "{said}"
    );
    let too_big = kinectd(&["run", "--ros-domain-id", "300"]);
    assert!(!too_big.status.success());
    assert!(text(&too_big).contains("300"), "{}", text(&too_big));
}

#[test]
fn a_scene_streams_past_30_captures_until_interrupted() {
    let (code, t) = interrupted_past(
        &[
            "run",
            "--no-listen",
            "--source",
            "config/scenes/plane-1m.toml",
        ],
        30,
    );
    assert_eq!(code, Some(0), "{t}");
    assert!(
        t.contains("interrupted: stopping and finishing every output"),
        "{t}"
    );
    assert!(captures_processed(&t) > 30, "{t}");
}

#[test]
fn zero_frames_is_refused_saying_a_run_without_frames_streams_until_stopped() {
    let out = run_offline("emulated", &["--frames", "0"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out).contains("`0` is not a number of captures (1 or more); leave --frames out to stream until stopped"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_negative_replay_rate_is_refused_as_a_rate_not_as_an_unknown_option() {
    let out = run_offline("tests/data/desk-sim-5.mcap", &["--rate", "-1"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out).contains("`-1` is neither `max` nor a positive number"),
        "{}",
        text(&out)
    );
}

#[test]
fn sim_to_a_file_named_mcap_writes_a_recording_without_being_told_the_format() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("desk.mcap");
    let out = kinectd(&[
        "sim",
        "config/scenes/desk.toml",
        "--frames",
        "2",
        "-o",
        out_path.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(out_path.is_file(), "a recording, not a folder named .mcap");
    let info = kinectd(&["info", out_path.to_str().unwrap()]);
    assert!(info.status.success(), "{}", text(&info));
    assert!(
        text(&info).contains("/groundtruth/depth"),
        "{}",
        text(&info)
    );
}

#[test]
fn log_lines_to_a_pipe_carry_no_terminal_colour_codes() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_kinectd"))
        .args([
            "run",
            "--no-listen",
            "--source",
            "emulated",
            "--frames",
            "2",
        ])
        .env("RUST_LOG", "kinectd=trace")
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("TRACE"), "{log}");
    assert!(!log.contains('\u{1b}'), "escape codes in: {log}");
}
