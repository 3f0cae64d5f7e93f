//! The live stream's client commands on both transports: `kinectd subscribe`, `call` and `param`.

use std::path::PathBuf;
use std::time::Duration;

use crate::console::{outln, parse_count, parse_seconds, CliResult, NO_ZENOH};
use crate::errors::Outcome;
use crate::pubsub::cli::{parse_key_id, ZenohSessionArgs};

#[derive(clap::Args)]
pub struct CallArgs {
    /// The service, e.g. /kinectd/start_recording.
    pub service: String,
    /// The request as JSON (`{}` when left out).
    #[arg(default_value = "{}")]
    pub request: String,
    /// The server, ws://HOST:PORT.
    #[arg(long, default_value = crate::client::subscribe::DEFAULT_URL)]
    pub url: String,
    /// Call it as a Zenoh query instead, on PREFIX/ID/@srv/NAME (needs a kinectd built with
    /// `--features zenoh`), with --zenoh-connect, --zenoh-mode … as `run` takes them.
    #[arg(hide = NO_ZENOH, long, requires = "zenoh_id", conflicts_with = "url")]
    pub zenoh: bool,
    /// With --zenoh: the Kinect's key chunk (its serial, or the daemon's --zenoh-id).
    #[arg(hide = NO_ZENOH, long = "zenoh-id", value_name = "ID", value_parser = parse_key_id, requires = "zenoh")]
    pub zenoh_id: Option<String>,
    #[command(flatten)]
    pub zenoh_session: ZenohSessionArgs,
}

#[derive(clap::Args)]
pub struct ParamArgs {
    /// The parameter, e.g. /kinectd/points_decimation (all of them when left out).
    pub name: Option<String>,
    /// The value to set it to.
    pub value: Option<String>,
    /// The server, ws://HOST:PORT.
    #[arg(long, default_value = crate::client::subscribe::DEFAULT_URL)]
    pub url: String,
}

#[derive(clap::Args)]
pub struct SubscribeArgs {
    /// The server, ws://HOST:PORT.
    #[arg(default_value = crate::client::subscribe::DEFAULT_URL)]
    pub url: String,
    /// Subscribe on Zenoh instead (needs a kinectd built with `--features zenoh`): to the
    /// --key expressions, with --zenoh-connect, --zenoh-mode … as `run` takes them. Latched
    /// messages (calibration, camera info, transforms) are asked for at once; a gap in a
    /// key's sequence numbers is printed as it is seen, and counted at the end.
    #[arg(hide = NO_ZENOH, long, conflicts_with_all = ["topics", "save"])]
    pub zenoh: bool,
    /// A Zenoh key expression to subscribe to, e.g. kinect/*/points/decimated or kinect/**
    /// (every key of every Kinect: every product is then computed). Repeatable; default
    /// PREFIX/*/status.
    #[arg(hide = NO_ZENOH, long = "key", value_name = "KEYEXPR", requires = "zenoh")]
    pub keys: Vec<String>,
    #[command(flatten)]
    pub zenoh_session: ZenohSessionArgs,
    /// A topic to subscribe to (exactly as advertised, e.g. /kinect/points). Repeatable.
    #[arg(long = "topic", value_name = "TOPIC")]
    pub topics: Vec<String>,
    /// Stop after N messages. Latched channels (camera info, calibration, transforms) send
    /// what they hold once: when they are all that is subscribed to and have sent it, a count
    /// beyond it ends the subscription with an error saying so.
    #[arg(long, value_name = "N", value_parser = parse_count)]
    pub count: Option<u64>,
    /// End after SECONDS, whatever has arrived (an error if --count was not reached).
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds)]
    pub timeout: Option<Duration>,
    /// One JSON object per line: topic, log_time_ns, schema, bytes, message.
    #[arg(long)]
    pub json: bool,
    /// Save what arrives as MCAP.
    #[arg(long, value_name = "OUT.mcap")]
    pub save: Option<PathBuf>,
    /// Replace the --save file if it exists.
    #[arg(long, requires = "save")]
    pub force: bool,
}

#[cfg(feature = "zenoh")]
pub fn call_zenoh(args: &CallArgs) -> CliResult {
    let options = args.zenoh_session.options()?;
    let id = args.zenoh_id.as_deref().unwrap_or_default();
    let device = crate::pubsub::device_key(&options.prefix, id)?;
    let answer = crate::client::zenoh_call::call(&options, &device, &args.service, &args.request)?;
    outln!("{answer}");
    Ok(Outcome::Done)
}

#[cfg(not(feature = "zenoh"))]
pub fn call_zenoh(_: &CallArgs) -> CliResult {
    Err(crate::pubsub::PubSubError::NotBuilt.into())
}

pub fn call(args: CallArgs) -> CliResult {
    if args.zenoh {
        return call_zenoh(&args);
    }
    let answer = crate::client::call::call(&args.url, &args.service, &args.request)?;
    outln!("{answer}");
    Ok(Outcome::Done)
}

pub fn param(args: ParamArgs) -> CliResult {
    let value = args
        .value
        .as_deref()
        .map(crate::client::param::value_from_text);
    let values = crate::client::param::param(&args.url, args.name.as_deref(), value)?;
    outln!("{values}");
    Ok(Outcome::Done)
}

#[cfg(feature = "zenoh")]
pub fn subscribe_zenoh(args: SubscribeArgs) -> CliResult {
    let stop = crate::stop::StopSignal::on_termination_signals()?;
    let started = std::time::Instant::now();
    let options = crate::client::zenoh_subscribe::ZenohSubscribeOptions {
        session: args.zenoh_session.options()?,
        keys: args.keys,
        count: args.count,
        json: args.json,
        timeout: args.timeout,
    };
    let report = crate::client::zenoh_subscribe::subscribe(
        options,
        &stop,
        &mut |line| outln!("{line}"),
        &mut |line| eprintln!("kinectd: {line}"),
    )?;
    for line in crate::client::zenoh_subscribe::report_lines(&report, started) {
        eprintln!("kinectd: {line}");
    }
    if let Some(unmet) = report.unmet(args.count) {
        return Err(unmet.into());
    }
    Ok(Outcome::Done)
}

#[cfg(not(feature = "zenoh"))]
pub fn subscribe_zenoh(_: SubscribeArgs) -> CliResult {
    Err(crate::pubsub::PubSubError::NotBuilt.into())
}

pub fn subscribe(args: SubscribeArgs) -> CliResult {
    if args.zenoh {
        return subscribe_zenoh(args);
    }
    let stop = crate::stop::StopSignal::on_termination_signals()?;
    let save = match &args.save {
        Some(path) => Some(crate::output::PendingOutput::plan(
            path,
            crate::output::OutputKind::File,
            &[],
            args.force,
            None,
        )?),
        None => None,
    };
    let options = crate::client::subscribe::SubscribeOptions {
        url: args.url,
        topics: args.topics,
        count: args.count,
        json: args.json,
        save,
        timeout: args.timeout,
    };
    let report = crate::client::subscribe::subscribe(
        options,
        &stop,
        &mut |line| outln!("{line}"),
        &mut |line| eprintln!("kinectd: {line}"),
    )?;
    let counts: Vec<String> = report
        .messages
        .iter()
        .map(|(topic, n)| format!("{topic} {n}"))
        .collect();
    eprintln!(
        "kinectd: received {} messages ({} bytes){}",
        report.total(),
        report.bytes,
        if counts.is_empty() {
            String::new()
        } else {
            format!(": {}", counts.join(", "))
        }
    );
    if let Some(path) = &report.saved {
        eprintln!("kinectd: saved {}", path.display());
    }
    if let Some(unmet) = report.unmet(args.count) {
        return Err(unmet.into());
    }
    match (&report.closed_by_server, args.count) {
        (Some(reason), Some(n)) if report.total() < n => Err(format!(
            "the server closed after {} of {n} messages: {reason}",
            report.total()
        )
        .into()),
        (Some(reason), _) => {
            eprintln!("kinectd: the server closed the session: {reason}");
            Ok(Outcome::Done)
        }
        _ => Ok(Outcome::Done),
    }
}
