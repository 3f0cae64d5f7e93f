//! `kinectd measure`, used the way a user would, on the 5-capture synthetic desk recording
//! tests/data/desk-sim-5.mcap (config/scenes/desk.toml: its geometry is the ground truth).

mod common;

use common::{kinectd, repo, text};

/// The front face of the desk scene's box (0.55 m wide, 0.45 m high, 1.6 m away, seen 30°
/// from above) on the depth image of the default calibration.
const BOX_FRONT: &str = "303.72,127.50 500.52,127.50 481.31,263.40 307.99,263.40";

fn json_lines(out: &std::process::Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_polygon_gives_the_boxs_real_size_with_its_uncertainty() {
    // From anywhere: an absolute path works as well as the repository-relative ones.
    let desk = repo("tests/data/desk-sim-5.mcap");
    let out = kinectd(&[
        "measure",
        desk.to_str().unwrap(),
        "--frame",
        "1",
        "--polygon",
        BOX_FRONT,
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let frames = json_lines(&out);
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0]["frame"], 1);
    let polygon = &frames[0]["polygons"][0];
    for (k, truth) in [0.55, 0.45, 0.55, 0.45].into_iter().enumerate() {
        let edge = polygon["edges_m"][k].as_f64().unwrap();
        let sigma = polygon["sigma"]["edges_m"][k].as_f64().unwrap();
        assert!((edge - truth).abs() < 0.01 * truth, "edge {k}: {edge}");
        assert!(sigma > 0.0 && sigma < 0.01, "edge {k}: 1σ {sigma}");
    }
    // The per-pixel footprint baseline beside it: right across, short down (it ignores the
    // face's tilt and takes the depth of whatever the edge pixels see).
    let width = polygon["footprint"]["width_m"].as_f64().unwrap();
    let height = polygon["footprint"]["height_m"].as_f64().unwrap();
    assert!((width - 0.55).abs() < 0.01, "{width}");
    assert!(height < 0.45 && height > 0.40, "{height}");
    let area = polygon["area_m2"].as_f64().unwrap();
    assert!((area - 0.2475).abs() < 0.03 * 0.2475, "{area}");
    let surface = polygon["surface_area_m2"].as_f64().unwrap();
    assert!((surface - 0.2475).abs() < 0.03 * 0.2475, "{surface}");
    let mean3 = polygon["surface_area_mean3_m2"].as_f64().unwrap();
    assert!(
        mean3 > surface,
        "the 3×3 mean leaves more of the noise's area: {mean3}"
    );
    assert!(polygon["plane"]["inliers"].as_u64().unwrap() > 10_000);
}

#[test]
fn every_frame_is_measured_and_summarised() {
    let out = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "all",
        "--polygon",
        BOX_FRONT,
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 6, "5 frames and the summary");
    let summary = &lines[5]["summary"];
    assert_eq!(summary["edges_m"][0]["n"], 5);
    let mean = summary["edges_m"][0]["mean"].as_f64().unwrap();
    assert!((mean - 0.55).abs() < 0.005, "{mean}");
}

#[test]
fn planes_are_found_with_their_distances_and_angles() {
    let out = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--time",
        "0",
        "--planes",
        "--max-planes",
        "4",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let frame = &json_lines(&out)[0];
    let planes = frame["planes"].as_array().unwrap();
    assert_eq!(planes.len(), 4);
    let distances: Vec<f64> = planes
        .iter()
        .map(|p| -p["offset_m"].as_f64().unwrap())
        .collect();
    // The floor 1 m below the camera (the largest), the panel 0.8 m, the box's front 1.6 m
    // and the wall 3.5 m away (its sensor noise 14 times the panel's).
    assert!((distances[0] - 1.0).abs() < 0.005, "{distances:?}");
    let plane_at = |want: f64, within: f64| {
        distances
            .iter()
            .position(|d| (d - want).abs() < within)
            .unwrap_or_else(|| panic!("no plane {want} m away in {distances:?}"))
    };
    plane_at(0.8, 0.005);
    plane_at(3.5, 0.015);
    // The box front's 0.2475 m², less the strip along its foot that the floor claims.
    let front = planes[plane_at(1.6, 0.005)]["area_m2"].as_f64().unwrap();
    assert!((front - 0.2475).abs() < 0.04 * 0.2475, "{front}");
    let floor_panel = frame["angles_deg"][0]["angle_deg"].as_f64().unwrap();
    assert!((floor_panel - 90.0).abs() < 0.5, "{floor_panel}");
}

#[test]
fn the_centroid_is_given_in_the_robots_frame_too() {
    let out = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "0",
        "--polygon",
        BOX_FRONT,
        "--camera-pose",
        "0.2,0,1,0,0,0",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let polygon = &json_lines(&out)[0]["polygons"][0];
    let c: Vec<f64> = (0..3)
        .map(|k| polygon["centroid_m"][k].as_f64().unwrap())
        .collect();
    let b: Vec<f64> = (0..3)
        .map(|k| polygon["centroid_base_m"][k].as_f64().unwrap())
        .collect();
    // Optical z (forward) is the link's x, optical x (right) its −y, optical y (down) its −z.
    let expected = [0.2 + c[2], -c[0], 1.0 - c[1]];
    for k in 0..3 {
        assert!((b[k] - expected[k]).abs() < 1e-9, "{b:?} vs {expected:?}");
    }
}

#[test]
fn what_cannot_be_measured_is_said_and_the_exit_status_shows_it() {
    let off = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "0",
        "--polygon",
        "10,10 800,10 10,40",
    ]);
    assert_eq!(off.status.code(), Some(3), "{}", text(&off));
    assert!(
        text(&off).contains("off the 640x480 depth image"),
        "{}",
        text(&off)
    );
    let missing = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "9",
        "--planes",
    ]);
    assert_eq!(missing.status.code(), Some(1));
    assert!(
        text(&missing).contains("holds 5 captures"),
        "{}",
        text(&missing)
    );
    let nothing = kinectd(&["measure", "tests/data/desk-sim-5.mcap", "--frame", "0"]);
    assert_eq!(nothing.status.code(), Some(2));
    let bad = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "0",
        "--polygon",
        "1,2 3",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(text(&bad).contains("`3` is not u,v"), "{}", text(&bad));
}

/// A one-pair TUM sequence in `dir`, in a folder named `sequence` (the name says which TUM
/// camera's intrinsics the import takes), imported as `dir/NAME.mcap`. Each image is
/// (file in `data`, its name in the sequence, its time).
fn tum_recording(
    dir: &std::path::Path,
    sequence: &str,
    data: &str,
    rgb: (&str, &str, &str),
    depth: (&str, &str, &str),
) -> std::path::PathBuf {
    let seq = dir.join(sequence);
    let data = repo(data);
    for (folder, (file, name, time)) in [("rgb", rgb), ("depth", depth)] {
        std::fs::create_dir_all(seq.join(folder)).unwrap();
        std::fs::copy(data.join(file), seq.join(folder).join(name)).unwrap();
        std::fs::write(
            seq.join(format!("{folder}.txt")),
            format!("{time} {folder}/{name}\n"),
        )
        .unwrap();
    }
    let rec = dir.join(format!("{sequence}.mcap"));
    let out = kinectd(&[
        "import",
        "tum",
        seq.to_str().unwrap(),
        "-o",
        rec.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    rec
}

/// The fr3/cabinet keyframe (tests/data/tum-fr3-cabinet-1, real Kinect v1 data; provenance in
/// tests/data/README.md) imported as a TUM sequence.
fn cabinet_recording(dir: &std::path::Path) -> std::path::PathBuf {
    tum_recording(
        dir,
        "rgbd_dataset_freiburg3_cabinet",
        "tests/data/tum-fr3-cabinet-1",
        ("0000_rgb_raw.jpg", "0.jpg", "1.000"),
        ("0000_depth_raw.png", "0.png", "1.001"),
    )
}

/// The real cabinet (78.7 × 43.7 × 56.5 cm by its maker's figures; CubeSLAM's cuboid gives
/// 54.5 cm high): its top is found parallel to the floor at its height above it, its faces
/// upright.
#[test]
fn the_real_cabinets_height_and_upright_faces_come_from_its_planes() {
    let dir = tempfile::tempdir().unwrap();
    let rec = cabinet_recording(dir.path());
    let out = kinectd(&[
        "measure",
        rec.to_str().unwrap(),
        "--frame",
        "0",
        "--planes",
        "--max-planes",
        "4",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let frame = &json_lines(&out)[0];
    let planes = frame["planes"].as_array().unwrap();
    let normal =
        |p: &serde_json::Value| -> [f64; 3] { [0, 1, 2].map(|k| p["normal"][k].as_f64().unwrap()) };
    let angle = |a: [f64; 3], b: [f64; 3]| {
        let dot: f64 = (0..3).map(|k| a[k] * b[k]).sum();
        dot.abs().min(1.0).acos().to_degrees()
    };
    // The floor is the largest plane; the cabinet's top is the one parallel to it.
    let floor = &planes[0];
    let top = planes[1..]
        .iter()
        .find(|p| angle(normal(floor), normal(p)) < 1.0)
        .expect("a plane parallel to the floor");
    let height = top["offset_m"].as_f64().unwrap() - floor["offset_m"].as_f64().unwrap();
    println!("cabinet height above the floor: {height:.4} m");
    assert!((0.535..0.575).contains(&height), "{height}");
    let upright: Vec<f64> = planes[1..]
        .iter()
        .map(|p| angle(normal(floor), normal(p)))
        .filter(|a| *a > 45.0)
        .collect();
    assert!(upright.len() >= 2, "the front and a side: {upright:?}");
    for a in &upright {
        assert!((a - 90.0).abs() < 1.5, "{upright:?}");
    }
}

/// The `boxes` of a `--boxes --json` frame as (length, width, height).
fn boxes(rec: &str) -> Vec<[f64; 3]> {
    let out = kinectd(&["measure", rec, "--frame", "0", "--boxes", "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    json_lines(&out)[0]["boxes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| [0, 1, 2].map(|k| b["size_m"][k].as_f64().unwrap()))
        .collect()
}

#[test]
fn the_simulated_box_on_the_floor_is_dimensioned() {
    let found = boxes("tests/data/desk-sim-5.mcap");
    // The wall's foot stands on the floor too (a long, thin object at 3.5 m).
    let off = |b: &[f64; 3]| (b[0] - 0.55).abs() + (b[1] - 0.40).abs() + (b[2] - 0.45).abs();
    let b = found
        .iter()
        .min_by(|a, b| off(a).total_cmp(&off(b)))
        .unwrap_or_else(|| panic!("no boxes found"));
    for (got, want) in b.iter().zip([0.55, 0.40, 0.45]) {
        assert!((got - want).abs() < 0.02 * want.max(0.5), "{b:?}");
    }
}

#[test]
fn the_real_cabinet_is_dimensioned_within_a_few_centimetres() {
    let dir = tempfile::tempdir().unwrap();
    let rec = cabinet_recording(dir.path());
    let found = boxes(rec.to_str().unwrap());
    // The largest object on the floor; the maker's 78.7 × 43.7 × 56.5 cm.
    let b = found[0];
    println!("cabinet {b:?}");
    for (got, want) in b.iter().zip([0.787, 0.437, 0.565]) {
        assert!((got - want).abs() < 0.03, "{b:?}");
    }
}

/// A wall 1 m in front of the camera filling the view (config/scenes/plane-1m.toml): the area
/// it shows is the depth camera's field of view at 1 m, less the sensor's 8 dead columns.
#[test]
fn a_planes_area_is_the_surface_the_camera_sees_of_it() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("wall.mcap");
    let out = kinectd(&[
        "sim",
        "config/scenes/plane-1m.toml",
        "--frames",
        "1",
        "--format",
        "mcap",
        "-o",
        rec.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let out = kinectd(&[
        "measure",
        rec.to_str().unwrap(),
        "--frame",
        "0",
        "--planes",
        "--max-planes",
        "1",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let plane = &json_lines(&out)[0]["planes"][0];
    let area = plane["area_m2"].as_f64().unwrap();
    let inliers = plane["inliers"].as_f64().unwrap();
    // The default calibration's fx 594.21, fy 591.04: each pixel covers 1/(fx·fy) m² at 1 m.
    let expected = inliers / (594.21 * 591.04);
    assert!(
        (area - expected).abs() < 0.002 * expected,
        "{area} vs {expected}"
    );
    let field = 632.0 * 480.0 / (594.21 * 591.04);
    assert!(
        (area - field).abs() < 0.01 * field,
        "{area} vs the field of view's {field}"
    );
}

/// The rows of the report's targets table: (target, met).
fn target_rows(report: &str) -> Vec<(String, bool)> {
    report
        .lines()
        .skip_while(|l| !l.starts_with("## Targets"))
        .skip(4)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            (cells[1].to_string(), cells[4] != "**no**")
        })
        .collect()
}

#[test]
fn the_accuracy_run_meets_the_dimension_targets_against_exact_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ACCURACY.md");
    let run = kinectd(&[
        "accuracy",
        "--quick",
        "--frames",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    let report = std::fs::read_to_string(&out).unwrap_or_else(|_| panic!("{}", text(&run)));
    let rows = target_rows(&report);
    assert!(rows.len() >= 10, "{report}");
    for (target, met) in &rows {
        assert!(met, "{target} missed:\n{report}");
    }
    assert!(rows
        .iter()
        .any(|(t, _)| t.starts_with("1σ covers the error: 3D polygon edges")));
    assert!(report.contains("**footprint edges**"), "{report}");
    assert!(report.contains("**corner angles**"), "{report}");
    assert!(report.contains("**box heights**"), "{report}");
    let all_met = rows.iter().all(|(_, met)| *met);
    assert_eq!(
        run.status.code(),
        Some(if all_met { 0 } else { 3 }),
        "{}",
        text(&run)
    );
}

#[test]
fn the_accuracy_report_never_replaces_a_file_unasked() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("notes.md");
    std::fs::write(&out, "mine").unwrap();
    let run = kinectd(&["accuracy", "--quick", "--out", out.to_str().unwrap()]);
    assert_eq!(run.status.code(), Some(1), "{}", text(&run));
    assert!(text(&run).contains("--force"), "{}", text(&run));
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "mine");
}

#[test]
fn a_polygon_drawn_on_the_rgb_image_gives_the_same_size() {
    // The box front's corners as the RGB camera sees them (the default calibration).
    let out = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "0",
        "--image",
        "rgb",
        "--polygon",
        "287.93,165.06 466.66,164.01 449.13,287.35 293.04,287.18",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let polygon = &json_lines(&out)[0]["polygons"][0];
    for (k, truth) in [0.55, 0.45, 0.55, 0.45].into_iter().enumerate() {
        let edge = polygon["edges_m"][k].as_f64().unwrap();
        assert!((edge - truth).abs() < 0.01 * truth, "{polygon}");
    }
    // Where it lies on the depth image (BOX_FRONT's corners, to a pixel).
    let on_depth = polygon["depth_polygon"].as_array().unwrap();
    let expected: Vec<(f64, f64)> = BOX_FRONT
        .split_whitespace()
        .map(|p| {
            let (u, v) = p.split_once(',').unwrap();
            (u.parse().unwrap(), v.parse().unwrap())
        })
        .collect();
    for (got, want) in on_depth.iter().zip(&expected) {
        let (u, v) = (got[0].as_f64().unwrap(), got[1].as_f64().unwrap());
        assert!(
            (u - want.0).abs() < 1.0 && (v - want.1).abs() < 1.0,
            "{got} vs {want:?}"
        );
    }
}

#[test]
fn image_rgb_is_only_for_polygons() {
    let out = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "0",
        "--image",
        "rgb",
        "--planes",
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
}

/// The book of the TUM fr1/xyz frame (tests/data/tum-fr1-xyz-1, real Kinect v1 data) as a
/// TUM sequence recording; TUM's depth is registered to its RGB image, so a polygon placed
/// on the colour image is one on the depth image.
fn fr1_recording(dir: &std::path::Path) -> std::path::PathBuf {
    let (rgb, depth) = ("1305031102.175304.png", "1305031102.160407.png");
    tum_recording(
        dir,
        "rgbd_dataset_freiburg1_xyz",
        "tests/data/tum-fr1-xyz-1",
        (rgb, rgb, "1305031102.175304"),
        (depth, depth, "1305031102.160407"),
    )
}

/// The "Multiple View Geometry" book lying on the desk, 1.3 m from a real Kinect: its cover
/// (24.3 × 17.0 cm) with its corners placed by eye on the colour image (to about a pixel,
/// 2.5 mm there).
#[test]
fn the_real_books_cover_is_measured_within_a_few_percent() {
    let dir = tempfile::tempdir().unwrap();
    let rec = fr1_recording(dir.path());
    let out = kinectd(&[
        "measure",
        rec.to_str().unwrap(),
        "--frame",
        "0",
        "--polygon",
        "57.3,261.3 126.6,257.3 107.4,327.0 22.6,335.4",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let polygon = &json_lines(&out)[0]["polygons"][0];
    let edges: Vec<f64> = (0..4)
        .map(|k| polygon["edges_m"][k].as_f64().unwrap())
        .collect();
    let (width, length) = ((edges[0] + edges[2]) / 2.0, (edges[1] + edges[3]) / 2.0);
    println!(
        "book cover: edges {edges:.4?} m; width {width:.4} m (true 0.170), length {length:.4} m (true 0.243); area {:.5} m² (true 0.04131)",
        polygon["area_m2"].as_f64().unwrap()
    );
    assert!((width - 0.170).abs() < 0.05 * 0.170, "{width}");
    assert!((length - 0.243).abs() < 0.05 * 0.243, "{length}");
    for (edge, truth) in edges.iter().zip([0.170, 0.243, 0.170, 0.243]) {
        assert!((edge - truth).abs() < 0.08 * truth, "{edges:?}");
    }
    // The cover is the top of a 4 cm thick book on the desk: flat to the sensor's noise.
    let rms = polygon["plane"]["rms_m"].as_f64().unwrap();
    assert!(rms < 0.005, "{rms}");
}

/// A scene of a 0.6 × 0.4 m panel 1.5 m away, turned 25° about the vertical, whose left
/// side runs out of the depth image's frame, in front of a wall.
const PANEL_OUT_OF_FRAME: &str = r#"
name = "panel-out-of-frame"

[sensor]
seed = 3

[[object]]
name = "wall"
shape = "plane"
pose = { position = [0.0, 0.0, 3.0] }

[[object]]
name = "panel"
shape = "plane"
size = [0.6, 0.4]
pose = { position = [-0.71, 0.0, 1.5], rpy_deg = [0.0, 25.0, 0.0] }
"#;

/// The panel's corners (top left, top right, bottom right, bottom left) on the depth image
/// of the default calibration, from the scene's truth.
fn panel_corners() -> Vec<(f64, f64)> {
    use kinectd::scene::Scene;
    use nalgebra::Point3;
    let calib = kinectd::calib::KinectCalibration::kinect_v1_default();
    let scene = Scene::parse(std::path::Path::new("panel.toml"), PANEL_OUT_OF_FRAME).unwrap();
    let pose = scene.objects[1].pose.isometry();
    [(-0.3, -0.2), (0.3, -0.2), (0.3, 0.2), (-0.3, 0.2)]
        .into_iter()
        .map(|(x, y)| {
            let (u, v) = calib
                .depth_camera
                .project(&(pose * Point3::new(x, y, 0.0)))
                .unwrap();
            (u - calib.ir_offset_px[0], v - calib.ir_offset_px[1])
        })
        .collect()
}

/// The out-of-frame panel rendered into `dir` as a one-capture recording.
fn panel_recording(dir: &std::path::Path) -> std::path::PathBuf {
    let scene = dir.join("panel.toml");
    std::fs::write(&scene, PANEL_OUT_OF_FRAME).unwrap();
    let rec = dir.join("panel.mcap");
    let out = kinectd(&[
        "sim",
        scene.to_str().unwrap(),
        "--frames",
        "1",
        "--format",
        "mcap",
        "-o",
        rec.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    rec
}

fn polygon_arg(vertices: &[(f64, f64)]) -> String {
    vertices
        .iter()
        .map(|(u, v)| format!("{u:.2},{v:.2}"))
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn a_vertex_just_off_the_image_is_extrapolated_on_the_plane() {
    let dir = tempfile::tempdir().unwrap();
    let rec = panel_recording(dir.path());
    let corners = panel_corners();
    // The left corners lie about 20 px left of the image, within its 10 % margin.
    for &(u, _) in [corners[0], corners[3]].iter() {
        assert!((-30.0..-10.0).contains(&u), "{corners:?}");
    }
    let polygon = polygon_arg(&corners);
    let measure = |json: bool| {
        let mut args = vec!["measure", rec.to_str().unwrap(), "--frame", "0"];
        args.extend(["--polygon", &polygon]);
        if json {
            args.push("--json");
        }
        let out = kinectd(&args);
        assert!(out.status.success(), "{}", text(&out));
        out
    };
    let out = measure(true);
    let polygon = &json_lines(&out)[0]["polygons"][0];
    assert_eq!(
        polygon["extrapolated"],
        serde_json::json!([true, false, false, true]),
        "{polygon}"
    );
    let edge = |k: usize| polygon["edges_m"][k].as_f64().unwrap();
    let sigma = |k: usize| polygon["sigma"]["edges_m"][k].as_f64().unwrap();
    for (k, truth) in [0.6, 0.4, 0.6, 0.4].into_iter().enumerate() {
        assert!(
            (edge(k) - truth).abs() < 0.01 * truth,
            "edge {k}: {polygon}"
        );
        assert!(
            (edge(k) - truth).abs() < 3.0 * sigma(k),
            "edge {k}: {polygon}"
        );
    }
    // The left edge, both ends extrapolated, is known less well than the right one, which
    // is as long and nearer.
    assert!(sigma(3) > 3.0 * sigma(1), "{polygon}");
    let text_out = text(&measure(false));
    for vertex in [0, 3] {
        assert!(
            text_out.contains(&format!("vertex {vertex} extrapolated on the plane")),
            "{text_out}"
        );
    }
    // The per-pixel footprint walks the image and cannot measure an edge with an end off
    // it: those three edges are n/a (null in JSON), not a length of nothing.
    let footprint = &json_lines(&out)[0]["polygons"][0]["footprint"];
    assert_eq!(
        footprint["edges_m"][0],
        serde_json::Value::Null,
        "{footprint}"
    );
    assert!(
        footprint["edges_m"][1].as_f64().unwrap() > 0.3,
        "{footprint}"
    );
    assert_eq!(
        footprint["edges_m"][3],
        serde_json::Value::Null,
        "{footprint}"
    );
    let line = text_out
        .lines()
        .find(|l| l.contains("per-pixel footprint"))
        .unwrap();
    assert_eq!(line.matches("n/a").count(), 3, "{line}");
}

#[test]
fn a_vertex_a_fifth_of_the_image_off_it_is_refused_naming_the_margin() {
    let dir = tempfile::tempdir().unwrap();
    let rec = panel_recording(dir.path());
    let mut corners = panel_corners();
    corners[0].0 = -0.2 * 640.0;
    let out = kinectd(&[
        "measure",
        rec.to_str().unwrap(),
        "--frame",
        "0",
        "--polygon",
        &polygon_arg(&corners),
    ]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(
        text(&out).contains(
            "vertex 0 (-128, "
        ) && text(&out).contains("off the 640x480 depth image by more than the 10 % margin (64 px across, 48 px down)"),
        "{}",
        text(&out)
    );
}

/// A box of `size` (x, y, z in its own frame; y is its height) standing on the floor 1.5 m
/// in front of a Kinect 0.8 m up, pitched 20° down, turned `yaw_deg` about the vertical.
fn box_scene(size: [f64; 3], yaw_deg: f64) -> String {
    format!(
        r#"
name = "turned box"

[camera]
rpy_deg = [-20.0, 0.0, 0.0]

[[object]]
name = "floor"
shape = "plane"
pose = {{ position = [0.0, 0.8, 0.0], rpy_deg = [90.0, 0.0, 0.0] }}

[[object]]
name = "box"
shape = "box"
size = [{}, {}, {}]
pose = {{ position = [0.0, {}, 1.5], rpy_deg = [0.0, {yaw_deg}, 0.0] }}
"#,
        size[0],
        size[1],
        size[2],
        0.8 - size[1] / 2.0
    )
}

/// The (length, width, yaw) of the box on the floor in each of `frames` captures of `scene`
/// (a scene file's path, or a scene's text to write into `dir`).
fn turned_box(dir: &std::path::Path, scene: &str, frames: u64) -> Vec<(f64, f64, f64)> {
    let path = match scene.ends_with(".toml") {
        true => repo(scene),
        false => {
            let path = dir.join("box.toml");
            std::fs::write(&path, scene).unwrap();
            path
        }
    };
    let rec = dir.join("box.mcap");
    let frames = frames.to_string();
    let out = kinectd(&[
        "sim",
        path.to_str().unwrap(),
        "--frames",
        &frames,
        "--format",
        "mcap",
        "--force",
        "-o",
        rec.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let out = kinectd(&[
        "measure",
        rec.to_str().unwrap(),
        "--frame",
        "all",
        "--boxes",
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    json_lines(&out)
        .iter()
        .map(|frame| {
            let boxes = frame["boxes"].as_array().unwrap();
            assert_eq!(boxes.len(), 1, "{frame}");
            let b = &boxes[0];
            let size = |k: usize| b["size_m"][k].as_f64().unwrap();
            (size(0), size(1), b["yaw_deg"].as_f64().unwrap())
        })
        .collect()
}

#[test]
fn a_box_turned_15_degrees_reads_15_degrees() {
    let dir = tempfile::tempdir().unwrap();
    // The bundled scene's 40 × 30 cm box, turned 15° about y.
    for (length, width, yaw) in turned_box(dir.path(), "config/scenes/box-on-floor.toml", 3) {
        assert!((yaw - 15.0).abs() < 1.5, "yaw {yaw}°");
        assert!((length - 0.40).abs() < 0.02 && (width - 0.30).abs() < 0.02);
    }
}

#[test]
fn a_box_square_to_the_camera_reads_0_degrees_on_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let scene = box_scene([0.5, 0.25, 0.3], 0.0);
    for (length, width, yaw) in turned_box(dir.path(), &scene, 6) {
        assert!(yaw.abs() < 1.5, "yaw {yaw}°");
        assert!((length - 0.5).abs() < 0.02 && (width - 0.3).abs() < 0.02);
    }
}

#[test]
fn a_box_long_along_its_other_axis_reads_its_length_first_and_yaw_a_quarter_turn_on() {
    let dir = tempfile::tempdir().unwrap();
    // Its long side along its own z: turned 15°, the length runs at 15° − 90°.
    let scene = box_scene([0.3, 0.25, 0.5], 15.0);
    for (length, width, yaw) in turned_box(dir.path(), &scene, 3) {
        assert!((yaw + 75.0).abs() < 1.5, "yaw {yaw}°");
        assert!((length - 0.5).abs() < 0.03 && (width - 0.3).abs() < 0.02);
    }
}

#[test]
fn a_yaw_that_rounds_to_zero_reads_0_not_minus_0() {
    let out = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "all",
        "--boxes",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    // The box square to the camera turns by hundredths of a degree either way with the noise.
    assert!(text(&out).contains("yaw 0.0°"), "{}", text(&out));
    assert!(!text(&out).contains("-0.0°"), "{}", text(&out));
}

/// `kinectd measure` of capture `frame` of the 5-capture desk recording at `points`
/// ("x,y,z x,y,z …"), with `extra` options.
fn measure_desk_points(frame: &str, points: &str, extra: &[&str]) -> std::process::Output {
    let desk = repo("tests/data/desk-sim-5.mcap");
    let mut args = vec![
        "measure",
        desk.to_str().unwrap(),
        "--frame",
        frame,
        "--points",
        points,
    ];
    args.extend_from_slice(extra);
    kinectd(&args)
}

/// Points on the desk scene's box front (x across, y down its face, metres from its top left
/// corner), in the depth camera's frame, from the scene's truth, as "x,y,z x,y,z …".
fn box_front_points(on_face: &[(f64, f64)]) -> String {
    let on_box: Vec<_> = on_face.iter().map(|&(x, y)| (x, y, 0.0)).collect();
    box_points(&on_box)
}

/// Points of the desk scene's box (x across, y down, z back from its front face's top left
/// corner, metres), as [`box_front_points`] gives them.
fn box_points(on_box: &[(f64, f64, f64)]) -> String {
    use kinectd::scene::Scene;
    use nalgebra::Point3;
    let scene = Scene::load(&repo("config/scenes/desk.toml")).unwrap();
    let camera_from_world = scene.camera.isometry().inverse();
    let the_box = scene.objects.iter().find(|o| o.name == "box").unwrap();
    let centre = the_box.pose.isometry() * Point3::origin();
    // The face towards the camera: 0.55 m wide, 0.45 m high, 0.20 m before the centre.
    let top_left = centre + nalgebra::Vector3::new(-0.275, -0.225, -0.20);
    on_box
        .iter()
        .map(|&(x, y, z)| {
            let p = camera_from_world * (top_left + nalgebra::Vector3::new(x, y, z));
            format!("{:.5},{:.5},{:.5}", p.x, p.y, p.z)
        })
        .collect::<Vec<_>>()
        .join(" ")
}

#[test]
fn points_clicked_on_the_box_front_give_its_size_as_a_polygon_does() {
    // The four corners, then the closing click a few millimetres from the first.
    let points = box_front_points(&[
        (0.0, 0.0),
        (0.55, 0.0),
        (0.55, 0.45),
        (0.0, 0.45),
        (0.004, 0.0),
    ]);
    let out = measure_desk_points("1", &points, &["--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let frame = &json_lines(&out)[0];
    assert_eq!(frame["points_m"].as_array().unwrap().len(), 5);
    let polygon = &frame["polygons"][0];
    assert_eq!(polygon["edges_m"].as_array().unwrap().len(), 4, "{polygon}");
    for (k, truth) in [0.55, 0.45, 0.55, 0.45].into_iter().enumerate() {
        let edge = polygon["edges_m"][k].as_f64().unwrap();
        assert!((edge - truth).abs() < 0.002 * truth, "edge {k}: {edge}");
    }
    let area = polygon["area_m2"].as_f64().unwrap();
    assert!((area - 0.2475).abs() < 0.005 * 0.2475, "{area}");
}

#[test]
fn two_points_on_a_face_give_their_distance_within_a_millimetre() {
    let points = box_front_points(&[(0.05, 0.05), (0.50, 0.05)]);
    for frame in ["0", "2", "4"] {
        let out = measure_desk_points(frame, &points, &["--json"]);
        assert!(out.status.success(), "{}", text(&out));
        let d = &json_lines(&out)[0]["distance"];
        let distance = d["distance_m"].as_f64().unwrap();
        let sigma = d["sigma"]["distance_m"].as_f64().unwrap();
        assert!((distance - 0.45).abs() < 0.001, "frame {frame}: {distance}");
        assert!(sigma > 0.0 && sigma < 0.005, "frame {frame}: 1σ {sigma}");
        for end in ["from", "to"] {
            let snapped = d[end]["snapped_mm"].as_f64().unwrap();
            assert!(snapped < 10.0, "{end} moved {snapped} mm onto the surface");
        }
    }
}

#[test]
fn a_point_clicked_beside_an_edge_snaps_to_the_face_it_is_on() {
    // On the box's top, 1 cm behind its front edge: the snapping window holds front-face and
    // top-face points, and the point belongs to the top.
    let points = box_points(&[(0.05, 0.0, 0.01), (0.50, 0.0, 0.01)]);
    let out = measure_desk_points("1", &points, &["--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let d = &json_lines(&out)[0]["distance"];
    let distance = d["distance_m"].as_f64().unwrap();
    assert!((distance - 0.45).abs() < 0.002, "{distance}");
    for end in ["from", "to"] {
        let normal_y = d[end]["normal"][1].as_f64().unwrap();
        let snapped = d[end]["snapped_mm"].as_f64().unwrap();
        // The top's normal points up (−y in the world, mostly −y and −z in the camera's
        // frame, tilted 30° down); the front's has a large +y part seen from above.
        assert!(normal_y < 0.0, "{end}: normal {}", d[end]["normal"]);
        assert!(snapped < 5.0, "{end}: moved {snapped} mm");
    }
}

#[test]
fn a_point_far_from_any_surface_is_refused_saying_so() {
    let out = measure_desk_points("1", "0,0,0.5 0.1,0,0.5", &[]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(
        text(&out).contains("point 0 is") && text(&out).contains("from the surface under it"),
        "{}",
        text(&out)
    );
    let one = measure_desk_points("1", "0,0,1", &[]);
    assert_eq!(one.status.code(), Some(2), "{}", text(&one));
    assert!(
        text(&one).contains("two give a distance, three or more a polygon"),
        "{}",
        text(&one)
    );
}

#[test]
fn a_polygon_of_points_off_every_surface_is_refused_not_measured_where_it_lands() {
    // Three points 0.3 m in front of the camera: their pixels land on the floor and the box,
    // but no surface of this capture is where they are.
    let out = measure_desk_points("1", "0,0,0.3 0.1,0,0.3 0.1,0.1,0.3", &[]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(
        text(&out).contains("from the surface under it"),
        "{}",
        text(&out)
    );
}

#[test]
fn a_repeated_vertex_is_refused_instead_of_a_nan_uncertainty() {
    let out = kinectd(&[
        "measure",
        "tests/data/desk-sim-5.mcap",
        "--frame",
        "1",
        "--polygon",
        "303.72,127.50 500.52,127.50 500.52,127.50 481.31,263.40 307.99,263.40",
    ]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out));
    assert!(text(&out).contains("vertex 2 repeats"), "{}", text(&out));
    assert!(!text(&out).contains("NaN"), "{}", text(&out));
}

#[test]
fn more_points_than_a_polygon_may_have_are_a_usage_error() {
    let many = (0..300)
        .map(|k| format!("{:.3},0,1.5", k as f64 * 0.001))
        .collect::<Vec<_>>()
        .join(" ");
    let out = measure_desk_points("1", &many, &[]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("at most 256"), "{}", text(&out));
}
