//! Hostile input never panics: mutated calibration files, scene files and fakenect frames
//! give errors (or, by chance, valid values), nothing else.

use std::path::Path;

use kinectd::calib::files;
use kinectd::scene::rng::SimRng;
use kinectd::scene::Scene;

fn mutate(bytes: &[u8], rng: &mut SimRng) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for _ in 0..(1 + rng.next_u64() % 8) {
        if out.is_empty() {
            break;
        }
        let i = (rng.next_u64() as usize) % out.len();
        match rng.next_u64() % 4 {
            0 => out[i] = rng.next_u64() as u8,
            1 => {
                out.remove(i);
            }
            2 => {
                let specials = b"[]{}:,-\n\t\"#!%";
                out.insert(i, specials[(rng.next_u64() as usize) % specials.len()]);
            }
            _ => out.truncate(i),
        }
    }
    out
}

#[test]
fn mutated_calibration_files_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let sources = [
        std::fs::read(data.join("stereo-thesis.yml")).unwrap(),
        std::fs::read(data.join("ros-rgb-camera-info.yaml")).unwrap(),
        files::to_toml(&kinectd::calib::KinectCalibration::kinect_v1_default()).into_bytes(),
    ];
    let mut rng = SimRng::new(77);
    let path = dir.path().join("calib");
    let mut errors = 0;
    for round in 0..3000 {
        let source = &sources[round % sources.len()];
        std::fs::write(&path, mutate(source, &mut rng)).unwrap();
        if let Err(e) = files::load(std::slice::from_ref(&path)) {
            assert!(e.to_string().contains("calib"), "error names the file: {e}");
            errors += 1;
        }
    }
    assert!(errors > 1000, "most mutations are caught: {errors}");
}

#[test]
fn mutated_scene_files_never_panic() {
    let text = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenes/desk.toml"))
        .unwrap();
    let mut rng = SimRng::new(78);
    for _ in 0..2000 {
        let bytes = mutate(&text, &mut rng);
        let _ = Scene::parse(Path::new("desk.toml"), &String::from_utf8_lossy(&bytes));
    }
}

#[test]
fn mutated_fakenect_frames_are_errors_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let header = b"P5 640 480 65535\n";
    let mut rng = SimRng::new(79);
    let path = dir.path().join("d-1.0-2.pgm");
    for _ in 0..300 {
        let mut bytes = header.to_vec();
        bytes.extend(std::iter::repeat_n(
            7u8,
            (rng.next_u64() % 700_000) as usize,
        ));
        let bytes = mutate(&bytes, &mut rng);
        std::fs::write(&path, &bytes).unwrap();
        if let Ok((w, h, raw)) = kinectd::fakenect::read_depth(&path) {
            assert_eq!(raw.len(), w * h);
        }
    }
}
