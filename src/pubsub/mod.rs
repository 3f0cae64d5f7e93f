//! kinectd on a pub/sub engine, for rigs and fleets beyond one host (docs/multihost.md):
//! every live channel on Zenoh under a key expression, calibration and transforms answered to
//! late joiners, requests served as queries. This module is what needs no engine, so every
//! build checks the options alike: the session's options, the key expressions, and the
//! attachment that carries each message's log time and sequence number. The engine's side,
//! built with the `zenoh` feature, is [`session`] (opening one) and [`sink`] (the daemon's);
//! the clients (`kinectd subscribe --zenoh`, `call --zenoh`) are in `client/`.

// The commands are the binary's, which is built with libusb (the usbshim build has neither).
#[cfg(feature = "libusb")]
pub mod cli;
#[cfg(feature = "zenoh")]
pub mod ros2_graph;
#[cfg(feature = "zenoh")]
pub mod session;
#[cfg(feature = "zenoh")]
pub mod sink;
#[cfg(feature = "zenoh")]
pub mod type_hash;

use thiserror::Error;

use crate::channels::catalogue::Stream;
use crate::stream::services::Service;

/// The first chunk of every key kinectd publishes, unless configured.
pub const DEFAULT_PREFIX: &str = "kinect";
/// Under a device's key: the catalogue of its channels (keys, schemas), as JSON. The `@`
/// makes the chunk verbatim: a wildcard query such as `kinect/**` never reaches it.
pub const CHANNELS_CHUNK: &str = "@channels";
/// Under a device's key: its services, one key each (`kinect/ID/@srv/measure`). Verbatim,
/// so no wildcard query can start a recording or tilt the head by accident.
pub const SERVICES_CHUNK: &str = "@srv";
/// Bytes of a message's attachment: log time (ns since the Unix epoch) and sequence number,
/// both little-endian u64.
pub const ATTACHMENT_LEN: usize = 16;

#[derive(Debug, Error)]
pub enum PubSubError {
    #[error("this kinectd was built without Zenoh; build it with `cargo build --release --features zenoh`")]
    NotBuilt,
    #[error("zenoh key prefix {prefix:?}: {reason}")]
    Prefix { prefix: String, reason: String },
    #[error("zenoh endpoint {endpoint:?}: {reason}")]
    Endpoint { endpoint: String, reason: String },
    #[error("zenoh key {key:?} (from device id {id:?}): {reason}")]
    DeviceId {
        id: String,
        key: String,
        reason: String,
    },
    #[error("cannot open a Zenoh session: {0}")]
    Open(String),
    #[error("zenoh: cannot declare {what} on {key}: {reason}")]
    Declare {
        what: &'static str,
        key: String,
        reason: String,
    },
    #[error("cannot start a thread: {0}")]
    Thread(std::io::Error),
}

/// How a session joins the Zenoh network: as a peer, which talks to other peers directly
/// (found by multicast scouting or `connect`) and to routers, or as a client, which talks
/// through one router (or peer) it connects to. (`--zenoh-mode`'s help says the same, so the
/// variants carry no doc comments of their own for clap to list.)
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    Peer,
    Client,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Peer => "peer",
            Mode::Client => "client",
        }
    }
}

/// A Zenoh session's options (`kinectd run --zenoh …`, `kinectd subscribe --zenoh …`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PubSubOptions {
    pub mode: Mode,
    /// Endpoints to connect to (`tcp/HOST:PORT`), retried until they answer.
    pub connect: Vec<String>,
    /// Endpoints to listen on (`tcp/HOST:PORT`); none: Zenoh's default for the mode.
    pub listen: Vec<String>,
    /// Multicast scouting: find peers and routers on the LAN without endpoints.
    pub multicast_scouting: bool,
    /// The first chunks of every key (`kinect`, or e.g. `site1/cell2`).
    pub prefix: String,
}

impl PubSubOptions {
    /// Checks the prefix and endpoints, so a typo stops kinectd before it starts.
    pub fn check(&self) -> Result<(), PubSubError> {
        check_prefix(&self.prefix)?;
        for endpoint in self.connect.iter().chain(&self.listen) {
            check_endpoint(endpoint)?;
        }
        Ok(())
    }
}

/// A key prefix is one or more `/`-separated chunks of plain characters: no wildcards
/// (`*`), no `$`, `?` or `#`, no verbatim (`@`) chunk, no empty chunk.
pub fn check_prefix(prefix: &str) -> Result<(), PubSubError> {
    let fail = |reason: &str| {
        Err(PubSubError::Prefix {
            prefix: prefix.to_string(),
            reason: reason.to_string(),
        })
    };
    if prefix.is_empty() {
        return fail("empty");
    }
    match prefix.split('/').find_map(chunk_problem) {
        Some(problem) => fail(problem),
        None => Ok(()),
    }
}

/// What makes `chunk` no plain chunk of a key, if anything.
fn chunk_problem(chunk: &str) -> Option<&'static str> {
    if chunk.is_empty() {
        Some("an empty chunk (a leading, trailing or doubled /)")
    } else if chunk.contains(['*', '$', '?', '#']) {
        Some("keys may not hold *, $, ? or #")
    } else if chunk.starts_with('@') {
        Some("a chunk may not start with @ (kinectd keeps those for its catalogue and services)")
    } else {
        None
    }
}

/// This build speaks Zenoh over TCP: an endpoint is `tcp/HOST:PORT` (an IPv6 host in
/// brackets), optionally with `#` configuration as Zenoh writes it.
pub fn check_endpoint(endpoint: &str) -> Result<(), PubSubError> {
    let fail = |reason: String| {
        Err(PubSubError::Endpoint {
            endpoint: endpoint.to_string(),
            reason,
        })
    };
    let Some((protocol, address)) = endpoint.split_once('/') else {
        return fail("not PROTOCOL/HOST:PORT, e.g. tcp/192.168.1.10:7447".into());
    };
    if protocol != "tcp" {
        return fail(format!(
            "this kinectd speaks Zenoh over tcp only, not {protocol}"
        ));
    }
    let address = address.split('#').next().unwrap_or_default();
    match address.rsplit_once(':') {
        Some((host, port)) if !host.is_empty() && port.parse::<u16>().is_ok() => Ok(()),
        _ => fail("the address must be HOST:PORT, e.g. tcp/192.168.1.10:7447".into()),
    }
}

/// The key of one device's channels: `PREFIX/ID`, ID its serial (or what `--zenoh-id`
/// says), checked as a chunk of its own.
pub fn device_key(prefix: &str, id: &str) -> Result<String, PubSubError> {
    let key = format!("{prefix}/{id}");
    let fail = |reason: &str| {
        Err(PubSubError::DeviceId {
            id: id.to_string(),
            key: key.clone(),
            reason: reason.to_string(),
        })
    };
    if id.contains('/') {
        return fail("an id is one chunk: no /");
    }
    match chunk_problem(id) {
        Some(problem) => fail(problem),
        None => Ok(key),
    }
}

/// A stream's key under a device's: its topic without `/kinect/` (`kinect/ID/points`,
/// `kinect/ID/depth/camera_info`), other topics whole (`kinect/ID/tf`).
pub fn stream_key(device_key: &str, stream: Stream) -> String {
    let topic = stream.topic();
    let rest = topic
        .strip_prefix("/kinect/")
        .unwrap_or_else(|| topic.trim_start_matches('/'));
    format!("{device_key}/{rest}")
}

/// The stream a key under a device's key stands for.
pub fn stream_of(device_key: &str, key: &str) -> Option<Stream> {
    Stream::ALL
        .into_iter()
        .find(|s| stream_key(device_key, *s) == key)
}

/// A service's key: `kinect/ID/@srv/start_recording` for `/kinectd/start_recording`.
pub fn service_key(device_key: &str, service: Service) -> String {
    let name = service.name().rsplit('/').next().unwrap_or_default();
    format!("{device_key}/{SERVICES_CHUNK}/{name}")
}

/// Splits a key kinectd published into its device's key and the rest, given the prefix:
/// `kinect/A1/points` is (`kinect/A1`, `points`).
pub fn split_key<'k>(prefix: &str, key: &'k str) -> Option<(&'k str, &'k str)> {
    let after = key.strip_prefix(prefix)?.strip_prefix('/')?;
    let (id, rest) = after.split_once('/')?;
    Some((&key[..prefix.len() + 1 + id.len()], rest))
}

/// What travels beside each message: its log time and its place in its key's sequence, so
/// a subscriber sees what it missed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attachment {
    /// ns since the Unix epoch (the capture's time, as on the WebSocket stream).
    pub log_time: u64,
    /// 1 for a key's first message, then one more for each.
    pub sequence: u64,
}

impl Attachment {
    pub fn encode(self) -> [u8; ATTACHMENT_LEN] {
        let mut bytes = [0; ATTACHMENT_LEN];
        bytes[..8].copy_from_slice(&self.log_time.to_le_bytes());
        bytes[8..].copy_from_slice(&self.sequence.to_le_bytes());
        bytes
    }

    /// `None` unless exactly [`ATTACHMENT_LEN`] bytes.
    pub fn decode(bytes: &[u8]) -> Option<Attachment> {
        let bytes: &[u8; ATTACHMENT_LEN] = bytes.try_into().ok()?;
        let (time, sequence) = bytes.split_at(8);
        Some(Attachment {
            log_time: u64::from_le_bytes(time.try_into().ok()?),
            sequence: u64::from_le_bytes(sequence.try_into().ok()?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_keys_drop_the_kinect_topic_root_and_keep_other_topics_whole() {
        let device = device_key("kinect", "A00362A07425045A").unwrap();
        assert_eq!(
            stream_key(&device, Stream::Points),
            "kinect/A00362A07425045A/points"
        );
        assert_eq!(
            stream_key(&device, Stream::DepthCameraInfo),
            "kinect/A00362A07425045A/depth/camera_info"
        );
        assert_eq!(
            stream_key(&device, Stream::Transforms),
            "kinect/A00362A07425045A/tf"
        );
        assert_eq!(
            stream_key(&device, Stream::GroundTruthDepth),
            "kinect/A00362A07425045A/groundtruth/depth"
        );
    }

    #[test]
    fn every_stream_has_its_own_key_and_is_found_from_it() {
        let device = device_key("site1/cell2", "K1").unwrap();
        for stream in Stream::ALL {
            let key = stream_key(&device, stream);
            assert_eq!(stream_of(&device, &key), Some(stream), "{key}");
            assert_eq!(split_key("site1/cell2", &key).unwrap().0, device);
        }
    }

    #[test]
    fn services_sit_under_a_verbatim_chunk() {
        let device = device_key("kinect", "K1").unwrap();
        assert_eq!(
            service_key(&device, Service::StartRecording),
            "kinect/K1/@srv/start_recording"
        );
        assert_eq!(
            service_key(&device, Service::Measure),
            "kinect/K1/@srv/measure"
        );
    }

    #[test]
    fn prefixes_with_wildcards_empty_chunks_or_verbatim_chunks_are_refused() {
        assert!(check_prefix("kinect").is_ok());
        assert!(check_prefix("site1/cell2").is_ok());
        for bad in [
            "", "/kinect", "kinect/", "a//b", "kinect/*", "a/**", "a$b", "@x", "a/@b",
        ] {
            assert!(check_prefix(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn device_ids_are_one_plain_chunk() {
        assert!(device_key("kinect", "EMULATED00000002").is_ok());
        for bad in ["", "a/b", "*", "@srv", "a#b"] {
            let e = device_key("kinect", bad).unwrap_err().to_string();
            assert!(e.contains("id"), "{e}");
        }
    }

    #[test]
    fn endpoints_are_tcp_host_port() {
        for good in ["tcp/10.0.0.1:7447", "tcp/[::1]:7447", "tcp/host.local:1"] {
            assert!(check_endpoint(good).is_ok(), "{good}");
        }
        for (bad, why) in [
            ("10.0.0.1:7447", "PROTOCOL/HOST:PORT"),
            ("udp/10.0.0.1:7447", "tcp only"),
            ("tcp/10.0.0.1", "HOST:PORT"),
            ("tcp/:7447", "HOST:PORT"),
            ("tcp/10.0.0.1:99999", "HOST:PORT"),
        ] {
            let e = check_endpoint(bad).unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn attachments_round_trip_and_other_lengths_are_refused() {
        let a = Attachment {
            log_time: 1_765_000_000_123_456_789,
            sequence: 42,
        };
        assert_eq!(Attachment::decode(&a.encode()), Some(a));
        assert_eq!(Attachment::decode(&a.encode()[..15]), None);
        assert_eq!(Attachment::decode(&[0; 17]), None);
    }
}
