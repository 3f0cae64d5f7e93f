//! Conversions that keep what a recording holds: a fakenect export keeps the calibration the
//! import reads back, every conversion that drops or replaces a recording's calibration says
//! so, a TUM import pairs each image once, and a PNG export can show depth in colour.

use std::path::{Path, PathBuf};

mod common;

use common::{kinectd, run_offline, text};

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Records `frames` captures of the emulated Kinect looking at the box on the floor, with
/// `extra` options, into `dir/NAME`.
fn emulated_recording(dir: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let rec = dir.join(name);
    let mut args = vec![
        "run",
        "--no-listen",
        "--source",
        "emulated:config/scenes/box-on-floor.toml",
        "--frames",
        "2",
        "--record",
        s(&rec),
    ];
    args.extend(extra);
    let out = kinectd(&args);
    assert!(out.status.success(), "{}", text(&out));
    rec
}

/// `export fakenect` then `import fakenect` of `rec`, into `dir`; returns the re-imported
/// recording and the export's output.
fn through_fakenect(dir: &Path, rec: &Path) -> (PathBuf, String) {
    let folder = dir.join("fk");
    let export = kinectd(&["export", "fakenect", s(rec), "-o", s(&folder)]);
    assert!(export.status.success(), "{}", text(&export));
    let back = dir.join("back.mcap");
    let import = kinectd(&["import", "fakenect", s(&folder), "-o", s(&back)]);
    assert!(import.status.success(), "{}", text(&import));
    (back, text(&export))
}

/// The planes `measure --planes` finds in the first capture.
fn planes(rec: &Path) -> String {
    let out = kinectd(&["measure", s(rec), "--planes", "--frame", "0"]);
    assert!(out.status.success(), "{}", text(&out));
    String::from_utf8(out.stdout).unwrap()
}

fn recorded_calibration(rec: &Path) -> kinectd::calib::KinectCalibration {
    use kinectd::source::FrameSource;
    kinectd::source::replay::ReplaySource::open(rec, Default::default())
        .unwrap()
        .calibration()
        .clone()
}

#[test]
fn a_fakenect_round_trip_measures_the_floor_where_the_recording_does() {
    let dir = tempfile::tempdir().unwrap();
    let rec = emulated_recording(dir.path(), "emu.mcap", &[]);
    let (back, export) = through_fakenect(dir.path(), &rec);
    assert!(
        export.contains("calibration kept in device.json"),
        "{export}"
    );
    assert_eq!(planes(&back), planes(&rec));
    let (before, after) = (recorded_calibration(&rec), recorded_calibration(&back));
    assert_eq!(after.device, before.device);
    assert_eq!(after.depth_camera, before.depth_camera);
    assert_eq!(after.depth_model, before.depth_model);
}

#[test]
fn a_calibration_that_is_not_the_devices_survives_a_fakenect_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let rec = emulated_recording(
        dir.path(),
        "calib.mcap",
        &["--calib", "config/calibration.toml"],
    );
    let (back, export) = through_fakenect(dir.path(), &rec);
    assert!(
        export.contains("calibration kept in calibration.toml"),
        "{export}"
    );
    assert!(
        export.contains("warning: libfreenect's fakenect does not read calibration.toml"),
        "{export}"
    );
    let (before, after) = (recorded_calibration(&rec), recorded_calibration(&back));
    assert_eq!(after.depth_camera, before.depth_camera);
    assert_eq!(after.rgb_camera, before.rgb_camera);
    assert_eq!(after.depth_to_rgb, before.depth_to_rgb);
    assert_eq!(after.depth_model, before.depth_model);
    assert_eq!(planes(&back), planes(&rec));
}

#[test]
fn importing_a_folder_with_calib_warns_that_its_device_json_is_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let rec = emulated_recording(dir.path(), "emu.mcap", &[]);
    let folder = dir.path().join("fk");
    let export = kinectd(&["export", "fakenect", s(&rec), "-o", s(&folder)]);
    assert!(export.status.success(), "{}", text(&export));
    let out = kinectd(&[
        "import",
        "fakenect",
        s(&folder),
        "-o",
        s(&dir.path().join("other.mcap")),
        "--calib",
        "config/calibration.toml",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("warning: the calibration of")
            && stderr.contains("device.json is replaced by --calib"),
        "{stderr}"
    );
}

#[test]
fn replaying_a_recording_with_calib_warns_that_its_calibration_is_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let rec = emulated_recording(dir.path(), "emu.mcap", &[]);
    let out = run_offline(s(&rec), &["--calib", "config/calibration.toml"]);
    assert!(out.status.success(), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("warning: the calibration")
            && stderr.contains("the device's factory calibration")
            && stderr.contains("is replaced by --calib"),
        "{stderr}"
    );
}

#[test]
fn a_replay_with_its_own_calibration_warns_of_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let rec = emulated_recording(dir.path(), "emu.mcap", &[]);
    let out = run_offline(s(&rec), &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        !String::from_utf8_lossy(&out.stderr).contains("warning"),
        "{}",
        text(&out)
    );
}

#[test]
fn fakenect_import_help_names_the_folders_own_calibration() {
    let out = kinectd(&["import", "fakenect", "--help"]);
    assert!(out.status.success(), "{}", text(&out));
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(
        help.contains("Without --calib, the folder's own calibration applies"),
        "{help}"
    );
    assert!(
        help.contains("device.json") && help.contains("calibration.toml"),
        "{help}"
    );
}

/// A TUM folder at `dir` with 16-bit depth PNGs and RGB PNGs at the given times (seconds).
fn tum_folder(dir: &Path, depth_times: &[&str], rgb_times: &[&str]) {
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    let write = |path: PathBuf, colour: png::ColorType, depth: png::BitDepth, data: &[u8]| {
        let mut e = png::Encoder::new(std::fs::File::create(path).unwrap(), 640, 480);
        e.set_color(colour);
        e.set_depth(depth);
        e.write_header().unwrap().write_image_data(data).unwrap();
    };
    let mut list = String::new();
    for t in depth_times {
        write(
            dir.join(format!("depth/{t}.png")),
            png::ColorType::Grayscale,
            png::BitDepth::Sixteen,
            &[0x27, 0x10].repeat(640 * 480),
        );
        list.push_str(&format!("{t} depth/{t}.png\n"));
    }
    std::fs::write(dir.join("depth.txt"), list).unwrap();
    let mut list = String::new();
    for t in rgb_times {
        write(
            dir.join(format!("rgb/{t}.png")),
            png::ColorType::Rgb,
            png::BitDepth::Eight,
            &[90u8; 640 * 480 * 3],
        );
        list.push_str(&format!("{t} rgb/{t}.png\n"));
    }
    std::fs::write(dir.join("rgb.txt"), list).unwrap();
}

#[test]
fn a_tum_import_uses_each_colour_image_once_closest_pair_first() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("fr1-pairs");
    // Both depth images are nearest to the first colour image; associate.py gives it to the
    // closer one and the second depth image the second colour image.
    tum_folder(&folder, &["1.000", "1.012"], &["1.005", "1.027"]);
    let rec = dir.path().join("tum.mcap");
    let out = kinectd(&["import", "tum", s(&folder), "-o", s(&rec)]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(
        t.contains("tum: 2 depth and RGB images paired one to one"),
        "{t}"
    );
    assert!(t.contains("skipped by the reader: 0"), "{t}");
}

#[test]
fn a_tum_import_counts_what_stays_unpaired() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("fr1-gap");
    tum_folder(&folder, &["1.000", "1.100"], &["1.005", "1.200"]);
    let rec = dir.path().join("tum.mcap");
    let out = kinectd(&["import", "tum", s(&folder), "-o", s(&rec)]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    let t = text(&out);
    assert!(
        t.contains("1 of 2 depth images have no RGB image of their own under 20 ms away"),
        "{t}"
    );
    assert!(
        t.contains("1 of 2 RGB images have no depth image of their own under 20 ms away"),
        "{t}"
    );
}

#[test]
fn real_fr1_rpy_lists_pair_one_to_one_as_tums_associations() {
    use kinectd::source::tum::{associate, order_list, parse_list};
    let lists = common::repo("tests/data/tum-fr1-rpy-lists");
    let mut depth = parse_list(&lists.join("depth.txt")).unwrap();
    let mut rgb = parse_list(&lists.join("rgb.txt")).unwrap();
    order_list("depth.txt", &mut depth);
    order_list("rgb.txt", &mut rgb);
    let pairs = associate(&depth, &rgb);
    let mut used = std::collections::HashSet::new();
    for r in pairs.iter().flatten() {
        assert!(used.insert(*r), "RGB image {} is used twice", rgb[*r].file);
    }
    let ours: Vec<(String, String)> = pairs
        .iter()
        .enumerate()
        .filter_map(|(d, r)| r.map(|r| (rgb[r].file.clone(), depth[d].file.clone())))
        .collect();
    let theirs: Vec<(String, String)> = std::fs::read_to_string(lists.join("associations.txt"))
        .unwrap()
        .lines()
        .map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            (w[1].to_string(), w[3].to_string())
        })
        .collect();
    assert_eq!(ours.len(), 120);
    assert_eq!(ours, theirs);
}

/// A PNG's colour type, bit depth and samples.
fn read_png(path: &Path) -> (png::ColorType, png::BitDepth, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.color_type, info.bit_depth, buf)
}

/// `export png --frame 0 --colormap turbo --colormap-range RANGE` of the bundled desk
/// recording: the 16-bit millimetres and the colour view of capture 0's depth.
fn colour_mapped_depth(dir: &Path, range: &str) -> (Vec<u16>, Vec<[u8; 3]>) {
    let out_dir = dir.join(format!("png-{range}"));
    let out = kinectd(&[
        "export",
        "png",
        "recordings/desk-sim.mcap",
        "--frame",
        "0",
        "-o",
        s(&out_dir),
        "--colormap",
        "turbo",
        "--colormap-range",
        range,
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let (near, far) = range.split_once(',').unwrap();
    let name = format!(
        "depth-000000-turbo-{:.2}-{:.2}m.png",
        near.parse::<f64>().unwrap(),
        far.parse::<f64>().unwrap()
    );
    let (colour, bits, rgb) = read_png(&out_dir.join(name));
    assert_eq!((colour, bits), (png::ColorType::Rgb, png::BitDepth::Eight));
    let (_, _, mm) = read_png(&out_dir.join("depth-000000.png"));
    let mm = mm
        .chunks_exact(2)
        .map(|b| u16::from_be_bytes([b[0], b[1]]))
        .collect();
    (
        mm,
        rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect(),
    )
}

#[test]
fn a_turbo_depth_view_is_the_maps_dark_start_near_dark_red_far_and_black_without_depth() {
    let dir = tempfile::tempdir().unwrap();
    // Every surface of the desk lies between 0.3 and 5 m: a range beyond it puts all of them
    // at the near end, a range before it all at the far end.
    for (range, end) in [("5,6", "near"), ("0.1,0.2", "far")] {
        let (mm, rgb) = colour_mapped_depth(dir.path(), range);
        assert_eq!(mm.len(), rgb.len());
        let (mut valid, mut invalid) = (0, 0);
        for (&d, &[r, g, b]) in mm.iter().zip(&rgb) {
            if d == 0 {
                assert_eq!([r, g, b], [0, 0, 0], "no depth is black");
                invalid += 1;
                continue;
            }
            valid += 1;
            match end {
                "near" => assert!(
                    [r, g, b] != [0, 0, 0] && r < 40 && g < 40 && b < 40,
                    "near end, {d} mm: {r} {g} {b}"
                ),
                _ => assert!(
                    r > 100 && g < 30 && b < 30,
                    "far end (dark red), {d} mm: {r} {g} {b}"
                ),
            }
        }
        assert!(
            valid > 100_000 && invalid > 0,
            "{valid} valid, {invalid} without depth"
        );
    }
}

#[test]
fn a_png_export_without_colormap_writes_millimetres_alone() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("png");
    let out = kinectd(&[
        "export",
        "png",
        "recordings/desk-sim.mcap",
        "--frame",
        "0",
        "-o",
        s(&out_dir),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let mut names: Vec<String> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "depth-000000.png",
            "registered-000000.png",
            "rgb-000000.png"
        ]
    );
    let (colour, bits, _) = read_png(&out_dir.join("depth-000000.png"));
    assert_eq!(
        (colour, bits),
        (png::ColorType::Grayscale, png::BitDepth::Sixteen)
    );
}
