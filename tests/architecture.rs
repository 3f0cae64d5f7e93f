//! The layers of docs/ARCHITECTURE.md hold: no import cycle between the top-level modules of
//! `src/`, as `scripts/module-cycles.py` computes them from the `crate::` paths.

mod common;

use std::path::Path;
use std::process::{Command, Output};

use common::repo;

fn module_cycles(src: &Path) -> Output {
    Command::new("python3")
        .arg(repo("scripts/module-cycles.py"))
        .arg("--src")
        .arg(src)
        .output()
        .expect("python3 runs scripts/module-cycles.py")
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn the_top_level_modules_import_one_another_without_a_cycle() {
    let out = module_cycles(&repo("src"));
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_cycle_planted_between_two_layers_fails_the_check_and_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    copy_tree(&repo("src"), &src);
    // The bottom layer reaching up to the top one, as a misplaced type would make it.
    let frame = src.join("frame/mod.rs");
    let mut text = std::fs::read_to_string(&frame).unwrap();
    text.push_str("\npub type Misplaced = crate::daemon::RunOptions;\n");
    std::fs::write(&frame, text).unwrap();

    let out = module_cycles(&src);
    let said = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(said.contains("import cycle between:"), "{said}");
    assert!(
        said.contains("frame -> daemon (e.g. src/frame/mod.rs)"),
        "{said}"
    );
}

#[test]
fn a_path_in_a_comment_is_no_import() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    copy_tree(&repo("src"), &src);
    let frame = src.join("frame/mod.rs");
    let mut text = std::fs::read_to_string(&frame).unwrap();
    text.push_str("\n// See crate::daemon::RunOptions for who reads this.\n");
    std::fs::write(&frame, text).unwrap();

    assert!(module_cycles(&src).status.success());
}
