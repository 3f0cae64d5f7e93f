//! Every command's `--help` is what its snapshot in `tests/data/help/` says, so moving code
//! around never changes what a user reads by accident. After a deliberate change of a help
//! text, `KINECTD_UPDATE_HELP=1 cargo test --features zenoh --test help_snapshot` rewrites
//! the snapshots, and the diff shows the change for review. The snapshots are of a build with
//! Zenoh (the one CI tests), whose `run`, `subscribe`, `call` and `bench` have more options.

#![cfg(feature = "zenoh")]

use std::path::PathBuf;

mod common;

use common::repo;

/// The subcommands a help text lists under `Commands:`, but `help`.
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter(|l| l.starts_with("  ") && !l.starts_with("   "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|name| *name != "help")
        .map(str::to_string)
        .collect()
}

/// Every command path (`[]`, `["run"]`, `["import", "tum"]`, …) with its `--help` output.
fn every_help() -> Vec<(Vec<String>, String)> {
    let mut found = Vec::new();
    let mut waiting = vec![Vec::<String>::new()];
    while let Some(path) = waiting.pop() {
        let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
        args.push("--help");
        // clap wraps help to $COLUMNS when output is not a terminal: a fixed width here.
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_kinectd"))
            .args(&args)
            .env("COLUMNS", "100")
            .output()
            .unwrap();
        assert!(out.status.success(), "{args:?}");
        let help = String::from_utf8(out.stdout).unwrap();
        for sub in subcommands(&help) {
            let mut next = path.clone();
            next.push(sub);
            waiting.push(next);
        }
        found.push((path, help));
    }
    found.sort();
    found
}

fn snapshot_path(path: &[String]) -> PathBuf {
    let name = match path.is_empty() {
        true => "kinectd".to_string(),
        false => format!("kinectd-{}", path.join("-")),
    };
    repo("tests/data/help").join(format!("{name}.txt"))
}

#[test]
fn every_commands_help_is_its_snapshot() {
    let update = std::env::var_os("KINECTD_UPDATE_HELP").is_some();
    let helps = every_help();
    assert!(helps.len() > 15, "{} commands found", helps.len());
    let mut differ = Vec::new();
    for (path, help) in &helps {
        let file = snapshot_path(path);
        if update {
            std::fs::write(&file, help).unwrap();
            continue;
        }
        let snapshot = std::fs::read_to_string(&file).unwrap_or_else(|_| {
            panic!(
                "no snapshot {} (KINECTD_UPDATE_HELP=1 makes it)",
                file.display()
            )
        });
        if &snapshot != help {
            differ.push(file.display().to_string());
        }
    }
    assert!(
        differ.is_empty(),
        "--help differs from its snapshot (if meant, KINECTD_UPDATE_HELP=1 rewrites it): {differ:?}"
    );
    // A command that went away leaves no snapshot behind.
    let expected: Vec<PathBuf> = helps.iter().map(|(p, _)| snapshot_path(p)).collect();
    for entry in std::fs::read_dir(repo("tests/data/help")).unwrap() {
        let file = entry.unwrap().path();
        assert!(
            expected.contains(&file),
            "{} belongs to no command",
            file.display()
        );
    }
}
