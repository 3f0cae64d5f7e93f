//! A `kinectd run` session: one or several opened sources, each given its chain, header,
//! recording, live sink and requests, run together ([`super::run_all`]), and what the session
//! says and exits with at its end. `main.rs` parses and checks the arguments and opens the
//! sources; everything after that is here.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use thiserror::Error;

use crate::channels::catalogue::MessageFormat;
use crate::channels::header::RecordingHeader;
use crate::channels::schema::{CameraFrames, METADATA_CAMERA_NAME};
use crate::channels::sink::Sink;
use crate::control;
use crate::daemon::measurements::LiveMeasureOptions;
use crate::daemon::recording_plan::RecordingPlan;
use crate::daemon::{Pipeline, Requests, RunError, RunOptions};
use crate::errors::Outcome;
use crate::output::{OutputError, OutputKind, PendingOutput};
use crate::process::chain::{Chain, ProcessError};
use crate::process::demosaic::DemosaicMethod;
use crate::process::filter::{spec, FilterSetting, FilterSpec};
use crate::record::ros2_recording::Ros2Recording;
use crate::record::segments::{SegmentRule, Segments};
use crate::record::writer::{RecordError, Recorder, RecorderOptions};
use crate::source::FrameSource;
use crate::stop::StopSignal;
use crate::stream::access::{self, AccessOptions, AccessPolicy, ControlAccess, Published};
use crate::stream::publish::{LiveDevice, LiveSink};
use crate::stream::server::{ServeError, ServerOptions};
use crate::stream::settings::LiveSettings;

#[derive(Debug, Error)]
pub enum SessionError {
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error(transparent)]
    Process(#[from] ProcessError),
    #[error(transparent)]
    Serve(#[from] ServeError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error("{0}: no depth frames")]
    NoDepth(String),
    #[error("{0}")]
    CameraName(String),
    #[error(transparent)]
    PubSub(#[from] crate::pubsub::PubSubError),
    #[error("ros2 bag: {0}")]
    Ros2Bag(String),
    #[error("live stream access: {0}")]
    Access(#[from] crate::stream::access::AccessError),
    #[error(transparent)]
    RecordingsFolder(#[from] crate::daemon::recordings_folder::RecordingsFolderError),
}

/// How a session runs, besides its sources.
pub struct SessionConfig {
    pub demosaic: DemosaicMethod,
    pub filters: Vec<FilterSpec>,
    /// Where to serve the live stream; `None`: no server.
    pub listen: Option<SocketAddr>,
    /// Who may connect to it and who may control the daemon through it.
    pub access: AccessOptions,
    /// Its connections at once.
    pub max_clients: usize,
    /// How long a client may stay subscribed to nothing and silent (`None`: forever).
    pub idle_timeout: Option<std::time::Duration>,
    /// A ROS 2 bag to record too, and whether it may replace a file (several Kinects:
    /// BAG-ID.mcap each).
    pub record_ros2: Option<(PathBuf, bool)>,
    /// Publish on Zenoh as well (or instead); `None`: not.
    pub zenoh: Option<ZenohConfig>,
    pub jpeg_quality: u8,
    /// How the live stream (WebSocket and Zenoh) encodes its channels.
    pub format: MessageFormat,
    /// One per source, or none (each source's own name, else `camera` alone or
    /// `kinect_ID` among several).
    pub camera_names: Vec<CameraFrames>,
    /// One per source, or none.
    pub camera_poses: Vec<nalgebra::Isometry3<f64>>,
    /// The recording planned for a single source, or the path that several sources record
    /// to as PATH-ID.mcap.
    pub record: Option<Recording>,
    pub recorder: RecorderOptions,
    /// Where recordings that clients start go; `None`: the default folder
    /// ([`crate::daemon::recordings_folder`]).
    pub record_dir: Option<PathBuf>,
    /// What the session reads, which no recording may replace.
    pub inputs: Vec<PathBuf>,
    pub run: RunOptions,
    /// Recorded in each recording's metadata.
    pub command_line: String,
}

/// The Zenoh side of a session.
pub struct ZenohConfig {
    pub options: crate::pubsub::PubSubOptions,
    /// Each source's key chunk, or none (each Kinect's id: its serial, else its place).
    pub ids: Vec<String>,
    /// The ROS domain id of the ROS 2 format's topics on Zenoh.
    pub ros_domain: u32,
}

/// The `--record` of a session.
pub enum Recording {
    /// One source: its recording, planned before the source opened.
    Planned(PendingOutput),
    /// Several: each Kinect's recording is this path with `-ID` before its extension.
    PerKinect { path: PathBuf, force: bool },
    /// In segments by this rule: PATH-0001.mcap, … (several Kinects: PATH-ID-0001.mcap, …).
    Segmented { path: PathBuf, rule: SegmentRule },
}

/// How the session ended: done, done with losses, or failed (a recording failed).
pub struct SessionOutcome {
    pub exit: Outcome,
}

/// A Kinect's channels' namespace: `/kinect/ID` in a session of several, none alone.
fn kinect_namespace(id: &str, several: bool) -> Option<String> {
    several.then(|| format!("/kinect/{id}"))
}

/// A Kinect's id in a session of several: its serial (letters and digits), or its place
/// among the sources; made unique with its place when two agree.
pub fn kinect_ids(sources: &[Box<dyn FrameSource>]) -> Vec<String> {
    let mut ids: Vec<String> = Vec::new();
    for (index, source) in sources.iter().enumerate() {
        let serial: String = source
            .device_record()
            .map(|d| {
                d.serial
                    .chars()
                    .filter(char::is_ascii_alphanumeric)
                    .collect()
            })
            .unwrap_or_default();
        let id = if serial.is_empty() {
            index.to_string()
        } else {
            serial
        };
        let id = if ids.contains(&id) {
            format!("{id}_{index}")
        } else {
            id
        };
        ids.push(id);
    }
    ids
}

/// `take.mcap` as `take-ID.mcap`, one recording per Kinect of a session of several.
pub fn per_kinect_path(path: &Path, id: &str) -> PathBuf {
    let stem = path
        .file_stem()
        .map_or_else(|| "kinectd".into(), |s| s.to_string_lossy());
    let extension = path
        .extension()
        .map_or(String::new(), |e| format!(".{}", e.to_string_lossy()));
    path.with_file_name(format!("{stem}-{id}{extension}"))
}

/// Runs `sources` as one session until they end or `stop`; `say` prints the session's
/// lines (what runs, where to connect, the report).
pub fn run_session(
    mut sources: Vec<Box<dyn FrameSource>>,
    config: SessionConfig,
    stop: &StopSignal,
    say: &mut dyn FnMut(&str),
) -> Result<SessionOutcome, SessionError> {
    let several = sources.len() > 1;
    let ids = kinect_ids(&sources);
    let mut chains = Vec::new();
    let mut headers = Vec::new();
    for (k, source) in sources.iter().enumerate() {
        let chain = Chain::new(source.calibration(), config.demosaic)?;
        let prefix = match several {
            true => format!("kinect {}: ", ids[k]),
            false => String::new(),
        };
        say(&format!("{prefix}source: {}", source.name()));
        say(&format!(
            "{prefix}calibration: {}",
            source.calibration().origin
        ));
        say(&format!(
            "{prefix}registration: {}",
            chain.registration_method().name()
        ));
        headers.push(header_for(
            source.as_ref(),
            &config,
            k,
            several.then(|| ids[k].as_str()),
        )?);
        chains.push(chain);
    }
    let filters = Arc::new(FilterSetting::new(config.filters.clone()));
    for chain in &mut chains {
        chain.follow_filters(filters.clone());
    }
    if !config.filters.is_empty() {
        let text = spec::list_text(&config.filters);
        say(&format!("depth filters: {text}"));
        for header in &mut headers {
            header.metadata.insert("depth_filters".into(), text.clone());
        }
    }
    let mut sinks: Vec<Vec<Box<dyn Sink>>> = sources.iter().map(|_| Vec::new()).collect();
    let mut requests: Vec<Option<Requests>> = sources.iter().map(|_| None).collect();
    let serving = config.listen.is_some() || config.zenoh.is_some();
    // Who may control, through either transport; its token files live as long as the
    // session serves.
    let control_access = match serving {
        true => Some(config.access.control()?),
        false => None,
    };
    let mut access_published = Vec::new();
    let (control, inboxes) = match several {
        true => control::control_channels(&ids),
        false => {
            let (control, inbox) = control::control_channel();
            (control, vec![inbox])
        }
    };
    let settings = Arc::new(LiveSettings::new(
        config.jpeg_quality,
        crate::channels::catalogue::POINTS_DECIMATION as u8,
        filters,
    ));
    if let Some(listen) = config.listen {
        let name = match several {
            true => format!("{} Kinects", sources.len()),
            false => sources[0].name().to_string(),
        };
        let control_access = control_access.clone().expect("made when serving");
        let policy =
            AccessPolicy::new(control_access.clone(), listen, &config.access.allow_origins);
        let mut server = ServerOptions::new(listen, &name, policy);
        server.control = Some(control.clone());
        server.settings = Arc::clone(&settings);
        server.format = config.format;
        server.max_clients = config.max_clients;
        server.idle_timeout = config.idle_timeout;
        let devices: Vec<LiveDevice> = sources
            .iter()
            .zip(&headers)
            .zip(&ids)
            .map(|((source, header), id)| LiveDevice {
                namespace: kinect_namespace(id, several),
                header,
                ground_truth: source.has_ground_truth(),
            })
            .collect();
        let live = LiveSink::listen_all(server, &devices)?;
        let addr = live[0].server().local_addr();
        // The token file is there before anyone is told where to connect.
        let published = access::publish(&config.access, &control_access, addr)?;
        // Listening on every address, this machine reaches it on loopback.
        let reach = match addr.ip().is_unspecified() {
            true => std::net::SocketAddr::from(([127, 0, 0, 1], addr.port())),
            false => addr,
        };
        say(&format!(
            "live: ws://{reach} (Foxglove: Open connection → Foxglove WebSocket; or `kinectd subscribe ws://{reach}`)"
        ));
        for line in &published.lines {
            say(line);
        }
        access_published.push(published);
        if config.format == MessageFormat::Ros2 {
            say("stream format: ros2 (images, camera infos, clouds and transforms as ROS 2 messages: CDR, ros2msg schemas, /tf_static)");
        }
        if several {
            let namespaces: Vec<String> = ids.iter().map(|id| format!("/kinect/{id}")).collect();
            say(&format!(
                "live: each Kinect's channels under /kinect/ID: {}",
                namespaces.join(", ")
            ));
        }
        for (k, sink) in live.into_iter().enumerate() {
            sinks[k].push(Box::new(sink));
        }
    }
    if let Some(zenoh) = &config.zenoh {
        let format = config.format;
        let access = control_access.as_ref().expect("made when serving");
        let (zenoh_sinks, published) = open_zenoh(
            zenoh, format, &sources, &headers, &control, access, &settings, say,
        )?;
        for (k, sink) in zenoh_sinks.into_iter().enumerate() {
            sinks[k].push(sink);
        }
        access_published.push(published);
    }
    // Read-only, no client may start a recording: there is no folder for one to make.
    if serving && !config.access.read_only {
        let folder = crate::daemon::recordings_folder::prepare(config.record_dir.as_deref())?;
        say(&format!(
            "recordings: {} (where /kinectd/start_recording writes)",
            folder.display()
        ));
        for (k, inbox) in inboxes.into_iter().enumerate() {
            requests[k] = Some(Requests {
                inbox,
                plan: RecordingPlan {
                    folder: folder.clone(),
                    header: headers[k].clone(),
                    options: recorder_options(&config.recorder, sources[k].as_ref()),
                    inputs: config.inputs.clone(),
                    ground_truth: sources[k].has_ground_truth(),
                    kinect: several.then(|| ids[k].clone()),
                },
            });
        }
    }
    if let Some((path, force)) = &config.record_ros2 {
        for (k, source) in sources.iter().enumerate() {
            let path = match several {
                true => per_kinect_path(path, &ids[k]),
                false => path.clone(),
            };
            let pending =
                PendingOutput::plan(&path, OutputKind::File, &config.inputs, *force, None)?;
            let bag = Ros2Recording::create(
                pending,
                source.calibration().clone(),
                headers[k].frames.clone(),
                config.recorder.compression,
                !source.is_live(),
            )
            .map_err(SessionError::Ros2Bag)?;
            say(&format!("ros2 bag: {}", path.display()));
            sinks[k].push(Box::new(bag));
        }
    }
    let mut recorders = Vec::new();
    let mut all_segments = Vec::new();
    let (mut planned, per_kinect, segmented) = match config.record {
        Some(Recording::Planned(pending)) => (Some(pending), None, None),
        Some(Recording::PerKinect { path, force }) => (None, Some((path, force)), None),
        Some(Recording::Segmented { path, rule }) => (None, None, Some((path, rule))),
        None => (None, None, None),
    };
    for (k, source) in sources.iter().enumerate() {
        if let Some((path, rule)) = &segmented {
            let base = match several {
                true => per_kinect_path(path, &ids[k]),
                false => path.clone(),
            };
            let (segments, first) = Segments::start(
                &base,
                *rule,
                &headers[k],
                &recorder_options(&config.recorder, source.as_ref()),
                &config.inputs,
                source.has_ground_truth(),
            )?;
            say(&format!(
                "recording: {} and on, a new file {}",
                first.path().display(),
                segment_rule_text(rule)
            ));
            recorders.push(Some(first));
            all_segments.push(Some(segments));
            continue;
        }
        all_segments.push(None);
        let pending = match (planned.take(), &per_kinect) {
            (Some(pending), _) => Some(pending),
            (None, Some((path, force))) => Some(PendingOutput::plan(
                &per_kinect_path(path, &ids[k]),
                OutputKind::File,
                &config.inputs,
                *force,
                None,
            )?),
            (None, None) => None,
        };
        recorders.push(match pending {
            Some(pending) => Some(Recorder::create(
                pending,
                &headers[k],
                &recorder_options(&config.recorder, source.as_ref()),
                source.has_ground_truth(),
            )?),
            None => None,
        });
    }
    let pipelines: Vec<Pipeline> = sources
        .iter_mut()
        .zip(chains.iter_mut())
        .zip(recorders.into_iter().zip(all_segments))
        .zip(sinks)
        .zip(requests)
        .zip(&ids)
        .zip(&headers)
        .map(
            |((((((source, chain), (recorder, segments)), sinks), requests), id), header)| {
                Pipeline {
                    source: source.as_mut(),
                    chain,
                    recorder,
                    segments,
                    sinks,
                    requests,
                    options: RunOptions {
                        label: several.then(|| id.clone()),
                        measure: LiveMeasureOptions {
                            frames: header.frames.clone(),
                            base_from_camera: header.base_from_camera,
                            ..config.run.measure.clone()
                        },
                        ..config.run.clone()
                    },
                }
            },
        )
        .collect();
    let outcomes = super::run_all(pipelines, stop);
    drop(access_published);
    report(outcomes, &ids, several, say)
}

/// When a segment ends and how many are kept, as the session's start says it.
fn segment_rule_text(rule: &SegmentRule) -> String {
    let mut when = Vec::new();
    if let Some(bytes) = rule.max_bytes {
        when.push(format!("every {} MB", bytes / 1_000_000));
    }
    if let Some(d) = rule.max_duration {
        when.push(format!("every {} s", d.as_secs()));
    }
    let mut text = when.join(" or ");
    match rule.keep {
        Some(n) => text.push_str(&format!(", the newest {n} kept")),
        None => text.push_str(", all kept"),
    }
    text
}

/// Opens the session's Zenoh sinks, one per source, and says where each publishes.
#[cfg(feature = "zenoh")]
#[allow(clippy::too_many_arguments)]
fn open_zenoh(
    zenoh: &ZenohConfig,
    format: MessageFormat,
    sources: &[Box<dyn FrameSource>],
    headers: &[RecordingHeader],
    control: &control::Control,
    access: &ControlAccess,
    settings: &Arc<LiveSettings>,
    say: &mut dyn FnMut(&str),
) -> Result<(Vec<Box<dyn Sink>>, Published), SessionError> {
    use crate::pubsub::sink::{ZenohDevice, ZenohSink};
    let ids = kinect_ids(sources);
    let devices: Vec<ZenohDevice> = sources
        .iter()
        .enumerate()
        .map(|(k, source)| ZenohDevice {
            id: zenoh.ids.get(k).unwrap_or(&ids[k]).clone(),
            header: &headers[k],
            ground_truth: source.has_ground_truth(),
            control: control.for_kinect(k),
            access: access.clone(),
            namespace: kinect_namespace(&ids[k], sources.len() > 1),
        })
        .collect();
    let keyed: Vec<String> = devices.iter().map(|d| d.id.clone()).collect();
    let ros = crate::pubsub::sink::RosGraph {
        domain: zenoh.ros_domain,
    };
    let sinks = ZenohSink::open_all(&zenoh.options, &devices, Arc::clone(settings), format, ros)?;
    let o = &zenoh.options;
    let mut how = vec![format!("mode {}", o.mode.name())];
    if !o.listen.is_empty() {
        how.push(format!("listening on {}", o.listen.join(", ")));
    }
    if !o.connect.is_empty() {
        how.push(format!("connecting to {}", o.connect.join(", ")));
    }
    how.push(match o.multicast_scouting {
        true => "multicast scouting".into(),
        false => "no multicast scouting".into(),
    });
    for sink in &sinks {
        say(&format!(
            "zenoh: {}/** (session {}, {}; `kinectd subscribe --zenoh`)",
            sink.device_key(),
            sink.zid(),
            how.join(", ")
        ));
    }
    if format == MessageFormat::Ros2 {
        say(&format!(
            "zenoh: ROS 2 node /{} on domain {} (rmw_zenoh): `ros2 topic list` shows its topics",
            crate::pubsub::ros2_graph::NODE_NAME,
            zenoh.ros_domain
        ));
    }
    let published = access::publish_zenoh(access, &keyed)?;
    for line in &published.lines {
        say(line);
    }
    let sinks = sinks
        .into_iter()
        .map(|s| Box::new(s) as Box<dyn Sink>)
        .collect();
    Ok((sinks, published))
}

#[cfg(not(feature = "zenoh"))]
#[allow(clippy::too_many_arguments)]
fn open_zenoh(
    _: &ZenohConfig,
    _: MessageFormat,
    _: &[Box<dyn FrameSource>],
    _: &[RecordingHeader],
    _: &control::Control,
    _: &ControlAccess,
    _: &Arc<LiveSettings>,
    _: &mut dyn FnMut(&str),
) -> Result<(Vec<Box<dyn Sink>>, Published), SessionError> {
    Err(crate::pubsub::PubSubError::NotBuilt.into())
}

/// The session's recorder options for `source`: a live one never waits for the disk.
fn recorder_options(session: &RecorderOptions, source: &dyn FrameSource) -> RecorderOptions {
    RecorderOptions {
        wait_for_disk: !source.is_live(),
        ..session.clone()
    }
}

/// A source's recording header: the command line, the camera's pose and name, which it
/// records as `camera_name`.
fn header_for(
    source: &dyn FrameSource,
    config: &SessionConfig,
    k: usize,
    several_id: Option<&str>,
) -> Result<RecordingHeader, SessionError> {
    let mut header =
        RecordingHeader::new(source.name(), source.calibration(), source.device_record());
    header
        .metadata
        .insert("command_line".into(), config.command_line.clone());
    header.base_from_camera = config.camera_poses.get(k).copied();
    let fallback = match several_id {
        Some(id) => {
            CameraFrames::named(&format!("kinect_{id}")).map_err(SessionError::CameraName)?
        }
        None => CameraFrames::default(),
    };
    header.frames = config
        .camera_names
        .get(k)
        .cloned()
        .or_else(|| source.camera_frames())
        .unwrap_or(fallback);
    header
        .metadata
        .insert(METADATA_CAMERA_NAME.into(), header.frames.name.clone());
    Ok(header)
}

/// Says each Kinect's report and works out the exit status.
fn report(
    outcomes: Vec<Result<super::RunOutcome, RunError>>,
    ids: &[String],
    several: bool,
    say: &mut dyn FnMut(&str),
) -> Result<SessionOutcome, SessionError> {
    let mut exit = Outcome::Done;
    let mut first_error = None;
    let indent = if several { "  " } else { "" };
    for (outcome, id) in outcomes.into_iter().zip(ids) {
        if several {
            say(&format!("kinect {id}:"));
        }
        let mut outcome = match outcome {
            Ok(o) => o,
            Err(e) => {
                first_error.get_or_insert(e);
                continue;
            }
        };
        for line in outcome.report_lines() {
            say(&format!("{indent}{line}"));
        }
        let lost = outcome.lost_anything();
        match outcome.recording.take() {
            Some(Err(e @ RecordError::Failed { .. })) => {
                // The write error itself was reported when it happened.
                say(&format!("{indent}recorded: {e}"));
                exit = Outcome::Failed;
                continue;
            }
            Some(Err(e)) => return Err(e.into()),
            _ => {}
        }
        if outcome.nothing && outcome.unprocessed.is_empty() && !outcome.interrupted {
            return Err(SessionError::NoDepth(outcome.source));
        }
        if lost && exit == Outcome::Done {
            exit = Outcome::DoneWithLosses;
        }
    }
    match first_error {
        Some(e) => Err(e.into()),
        None => Ok(SessionOutcome { exit }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_kinect_recordings_put_the_id_before_the_extension() {
        assert_eq!(
            per_kinect_path(Path::new("/data/rig.mcap"), "A0"),
            PathBuf::from("/data/rig-A0.mcap")
        );
        assert_eq!(
            per_kinect_path(Path::new("take"), "7"),
            PathBuf::from("take-7")
        );
    }
}
