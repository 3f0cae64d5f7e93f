//! `kinectd run --config FILE`: a TOML file of run options (config/kinectd.toml documents
//! every one with its default). Each key is a `kinectd run` option without its dashes
//! (`record_products = "all"` is `--record-products all`); the file's options come before
//! the command line's, so a flag given on the command line overrides the file (repeatable
//! options, such as `calib`, add to it, but the per-source ones — `source`, `camera_name`,
//! `camera_pose` — given on the command line replace the file's). Unknown keys and bad
//! values are errors that name the file and the key.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not valid TOML: {message}", path.display())]
    Toml { path: PathBuf, message: String },
    #[error("{}: unknown key `{key}` (a `kinectd run` option without its dashes; see config/kinectd.toml)", path.display())]
    UnknownKey { path: PathBuf, key: String },
    #[error("{}: key `{key}`: {message}", path.display())]
    BadValue {
        path: PathBuf,
        key: String,
        message: String,
    },
}

/// Config files are a few kilobytes; anything far larger is not one.
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The `kinectd run` arguments a config file stands for, each checked on its own against
/// `run` (the `run` subcommand's definition) so that an error names its key.
pub fn run_arguments(path: &Path, run: &clap::Command) -> Result<Vec<OsString>, ConfigError> {
    let bytes = crate::input_file::read_bounded(path, MAX_CONFIG_BYTES).map_err(|source| {
        ConfigError::Read {
            path: path.to_path_buf(),
            source,
        }
    })?;
    let text = String::from_utf8_lossy(&bytes);
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| ConfigError::Toml {
            path: path.to_path_buf(),
            message: e.message().to_string(),
        })?;
    let mut all = Vec::new();
    for (key, value) in &table {
        let flag = key.replace('_', "-");
        let known = run
            .get_arguments()
            .any(|a| a.get_long() == Some(flag.as_str()) && flag != "config" && flag != "help");
        if !known {
            return Err(ConfigError::UnknownKey {
                path: path.to_path_buf(),
                key: key.clone(),
            });
        }
        let bad = |message: String| ConfigError::BadValue {
            path: path.to_path_buf(),
            key: key.clone(),
            message,
        };
        let args = arguments(&flag, value).map_err(bad)?;
        // Parsed alone (with a stand-in source when the key is not it), so the error is
        // this key's.
        let mut alone: Vec<OsString> = vec!["run".into()];
        if flag != "source" {
            alone.extend(["--source".into(), "config-check".into()]);
        }
        alone.extend(args.iter().cloned());
        if let Err(e) = run.clone().try_get_matches_from(alone) {
            // An option that needs another (`record_products` needs `record`) is checked
            // with the whole command line.
            if e.kind() == clap::error::ErrorKind::MissingRequiredArgument {
                all.extend(args);
                continue;
            }
            let message = e.to_string();
            let first = message
                .lines()
                .next()
                .unwrap_or("")
                .trim_start_matches("error: ");
            return Err(bad(first.to_string()));
        }
        all.extend(args);
    }
    Ok(all)
}

/// A key's value as command-line words: a flag for `true`, nothing for `false`, one
/// `--flag=VALUE` per array element, `--flag=VALUE` otherwise (one word, so that a value
/// starting with `-` is the option's value and its checks speak of it).
fn arguments(flag: &str, value: &toml::Value) -> Result<Vec<OsString>, String> {
    let word = |v: &toml::Value| -> Result<String, String> {
        match v {
            toml::Value::String(s) => Ok(s.clone()),
            toml::Value::Integer(i) => Ok(i.to_string()),
            toml::Value::Float(f) => Ok(f.to_string()),
            other => Err(format!(
                "expected a string or a number, found {}",
                other.type_str()
            )),
        }
    };
    let dashed = format!("--{flag}");
    Ok(match value {
        toml::Value::Boolean(true) => vec![dashed.into()],
        toml::Value::Boolean(false) => Vec::new(),
        toml::Value::Array(items) => {
            let mut out = Vec::new();
            for item in items {
                out.push(format!("{dashed}={}", word(item)?).into());
            }
            out
        }
        other => vec![format!("{dashed}={}", word(other)?).into()],
    })
}

/// The path given with `--config` (or `--config=`) in a `run` command line, if any.
/// Options given once per source: the command line's replace the file's rather than add to
/// them (another `--source` on the command line is a different run, not a second Kinect).
pub const PER_SOURCE_OPTIONS: [&str; 3] = ["source", "camera-name", "camera-pose"];

/// The file's arguments without those of the per-source options the command line gives.
pub fn without_replaced(from_file: Vec<OsString>, command_line: &[OsString]) -> Vec<OsString> {
    let given = |flag: &str| {
        command_line.iter().any(|w| {
            let w = w.to_string_lossy();
            w == format!("--{flag}") || w.starts_with(&format!("--{flag}="))
        })
    };
    let replaced: Vec<&str> = PER_SOURCE_OPTIONS
        .into_iter()
        .filter(|f| given(f))
        .collect();
    let mut out = Vec::with_capacity(from_file.len());
    for word in from_file {
        let text = word.to_string_lossy();
        // `arguments` writes every option with a value as one `--flag=VALUE` word.
        if replaced
            .iter()
            .any(|f| text.starts_with(&format!("--{f}=")))
        {
            continue;
        }
        out.push(word);
    }
    out
}

pub fn config_path(args: &[OsString]) -> Option<PathBuf> {
    if args.get(1).and_then(|a| a.to_str()) != Some("run") {
        return None;
    }
    let mut words = args.iter().skip(2);
    while let Some(w) = words.next() {
        let text = w.to_string_lossy();
        if text == "--" {
            return None;
        }
        if text == "--config" {
            return words.next().map(PathBuf::from);
        }
        if let Some(path) = text.strip_prefix("--config=") {
            return Some(PathBuf::from(path));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_source_on_the_command_line_replaces_the_files_while_other_options_stay() {
        let words = |w: &[&str]| w.iter().map(OsString::from).collect::<Vec<_>>();
        let file = words(&["--source=a.mcap", "--filter=median3", "--camera-name=x"]);
        assert_eq!(
            without_replaced(
                file.clone(),
                &words(&["kinectd", "run", "--source", "b.mcap"])
            ),
            words(&["--filter=median3", "--camera-name=x"])
        );
        assert_eq!(
            without_replaced(file.clone(), &words(&["kinectd", "run", "--frames", "3"])),
            file
        );
    }

    #[test]
    fn values_become_command_line_words() {
        let words = |toml: &str| {
            let t: toml::Table = toml.parse().unwrap();
            let (k, v) = t.iter().next().unwrap();
            arguments(&k.replace('_', "-"), v)
        };
        assert_eq!(
            words("loop = true").unwrap(),
            vec![OsString::from("--loop")]
        );
        assert!(words("loop = false").unwrap().is_empty());
        assert_eq!(
            words("record_products = \"all\"").unwrap(),
            vec![OsString::from("--record-products=all")]
        );
        assert_eq!(
            words("calib = [\"a.toml\", \"b.yaml\"]").unwrap(),
            vec![OsString::from("--calib=a.toml"), "--calib=b.yaml".into()]
        );
        assert_eq!(
            words("measure_every = -1").unwrap(),
            vec![OsString::from("--measure-every=-1")]
        );
        assert!(words("rate = { x = 1 }").is_err());
    }

    #[test]
    fn the_config_path_is_found_in_a_run_command_line_only() {
        let args = |words: &[&str]| words.iter().map(OsString::from).collect::<Vec<_>>();
        assert_eq!(
            config_path(&args(&["kinectd", "run", "--config", "k.toml"])),
            Some(PathBuf::from("k.toml"))
        );
        assert_eq!(
            config_path(&args(&["kinectd", "run", "--config=k.toml"])),
            Some(PathBuf::from("k.toml"))
        );
        assert_eq!(
            config_path(&args(&["kinectd", "info", "--config", "x"])),
            None
        );
    }
}
