//! kinectd as a ROS 2 node on Zenoh, the way `rmw_zenoh` (ROS 2 Jazzy and later) sees one:
//! the names of its data keys and liveliness tokens, the QoS they advertise and the
//! attachment each sample carries. With `--stream-format ros2` the Zenoh sink publishes the
//! ROS 2 messages under these keys too, so ROS 2 nodes on the same Zenoh network find
//! kinectd's topics (`ros2 topic list`) and subscribe to them like any other.
//!
//! - data key: `DOMAIN/TOPIC/TYPE/HASH`, e.g.
//!   `0/kinect/points/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_…` (the topic without its
//!   leading slash, the type as DDS names it, its RIHS01 hash);
//! - node token: `@ros2_lv/DOMAIN/ZID/NODE/NODE/NN/ENCLAVE/NAMESPACE/NAME`;
//! - publisher token: `@ros2_lv/DOMAIN/ZID/NODE/ENTITY/MP/ENCLAVE/NAMESPACE/NAME/TOPIC/TYPE/HASH/QOS`,
//!   names with `/` written `%` and an empty one `%`;
//! - attachment: sequence number and source time (i64, little-endian), then the publisher's
//!   16-byte GID after its length;
//! - a transient-local topic (`/tf_static`) answers late joiners as Zenoh's advanced
//!   publisher does: a queryable and a token on `KEY/@adv/pub/ZID/ENTITY/_`.

use crate::channels::catalogue::{MessageFormat, Stream};
use crate::pubsub::type_hash;

/// The node kinectd's topics belong to.
pub const NODE_NAME: &str = "kinectd";
/// Where ROS 2 keeps its graph on Zenoh.
const LIVELINESS_ROOT: &str = "@ros2_lv";
/// The QoS of a topic as `rmw_zenoh` writes it in a token (reliability : durability :
/// history,depth : deadline : lifespan : liveliness; an empty field is the default):
/// reliable, volatile, keep the last 10.
const QOS_VOLATILE: &str = "::,10:,:,:,,";
/// Reliable, transient local, keep the last 1: a latched topic such as `/tf_static`.
const QOS_TRANSIENT_LOCAL: &str = ":1:,1:,:,:,,";

/// `name` as a token chunk: `/` written `%`, an empty name `%`.
pub fn mangle(name: &str) -> String {
    match name {
        "" => "%".to_string(),
        n => n.replace('/', "%"),
    }
}

/// A ROS 2 type as DDS names it: `sensor_msgs/msg/Image` is `sensor_msgs::msg::dds_::Image_`.
pub fn dds_type_name(type_name: &str) -> Option<String> {
    let (package, rest) = type_name.split_once("/msg/")?;
    Some(format!("{package}::msg::dds_::{rest}_"))
}

/// One of kinectd's streams as a ROS 2 topic.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RosTopic {
    /// `/kinect/points`, or `/kinect/ID/points` when a session has several Kinects.
    pub name: String,
    pub dds_type: String,
    pub hash: String,
    pub transient_local: bool,
}

impl RosTopic {
    /// `stream` as a topic under `namespace` (none: a single Kinect's `/kinect/…`); `None`
    /// for a stream with no ROS 2 message. The transforms are on `/tf_static` whatever the
    /// namespace: that is the one topic tf2 listens to for them (each Kinect's frames have
    /// names of their own).
    pub fn of(stream: Stream, namespace: Option<&str>) -> Option<RosTopic> {
        let type_name = stream.ros2_type()?;
        let name = match stream {
            Stream::Transforms => crate::channels::ros2_bag::TOPIC_TF_STATIC.to_string(),
            s => s.topic_under(namespace, MessageFormat::Ros2),
        };
        Some(RosTopic {
            name,
            dds_type: dds_type_name(type_name)?,
            hash: type_hash::rihs01(type_name)?,
            transient_local: stream == Stream::Transforms,
        })
    }

    /// Its data key on `domain`.
    pub fn data_key(&self, domain: u32) -> String {
        let topic = self.name.trim_start_matches('/');
        format!("{domain}/{topic}/{}/{}", self.dds_type, self.hash)
    }

    /// The liveliness token of its publisher `entity` in session `zid`.
    pub fn publisher_token(&self, domain: u32, zid: &str, entity: u64) -> String {
        let qos = match self.transient_local {
            true => QOS_TRANSIENT_LOCAL,
            false => QOS_VOLATILE,
        };
        format!(
            "{}/{}/{}/{}/{qos}",
            node_prefix(domain, zid, entity, "MP"),
            mangle(&self.name),
            self.dds_type,
            self.hash
        )
    }
}

/// `@ros2_lv/DOMAIN/ZID/0/ENTITY/KIND/%/%/kinectd`: kinectd's one node (id 0) in the root
/// namespace, no enclave.
fn node_prefix(domain: u32, zid: &str, entity: u64, kind: &str) -> String {
    format!(
        "{LIVELINESS_ROOT}/{domain}/{zid}/0/{entity}/{kind}/%/{}/{NODE_NAME}",
        mangle("/")
    )
}

/// The liveliness token of kinectd's node in session `zid`.
pub fn node_token(domain: u32, zid: &str) -> String {
    node_prefix(domain, zid, 0, "NN")
}

/// Where a transient-local publisher answers late joiners, and the token that announces it.
pub fn history_key(data_key: &str, zid: &str, entity: u64) -> String {
    format!("{data_key}/@adv/pub/{zid}/{entity}/_")
}

/// A publisher's GID: its session's id, then its entity id.
pub fn gid(zid_bytes: &[u8], entity: u64) -> [u8; 16] {
    let mut gid = [0u8; 16];
    let n = zid_bytes.len().min(8);
    gid[..n].copy_from_slice(&zid_bytes[..n]);
    gid[8..].copy_from_slice(&entity.to_le_bytes());
    gid
}

/// What every sample of a ROS 2 topic carries: its sequence number (from 1), its source
/// time in nanoseconds, its publisher's GID.
pub fn attachment(sequence: u64, nanos: u64, gid: &[u8; 16]) -> [u8; 33] {
    let mut out = [0u8; 33];
    out[..8].copy_from_slice(&(sequence as i64).to_le_bytes());
    out[8..16].copy_from_slice(&(nanos.min(i64::MAX as u64) as i64).to_le_bytes());
    // The GID as Zenoh's serializer writes a byte sequence: its length, then the bytes.
    out[16] = 16;
    out[17..].copy_from_slice(gid);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clouds_key_and_token_are_as_rmw_zenoh_names_them() {
        let points = RosTopic::of(Stream::Points, None).unwrap();
        let hash = "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5";
        assert_eq!(
            points.data_key(0),
            format!("0/kinect/points/sensor_msgs::msg::dds_::PointCloud2_/{hash}")
        );
        assert_eq!(
            points.publisher_token(7, "abc123", 4),
            format!("@ros2_lv/7/abc123/0/4/MP/%/%/kinectd/%kinect%points/sensor_msgs::msg::dds_::PointCloud2_/{hash}/::,10:,:,:,,")
        );
        assert_eq!(
            node_token(7, "abc123"),
            "@ros2_lv/7/abc123/0/0/NN/%/%/kinectd"
        );
    }

    #[test]
    fn the_static_transforms_are_transient_local_on_tf_static_for_every_kinect() {
        let tf = RosTopic::of(Stream::Transforms, Some("/kinect/A")).unwrap();
        assert_eq!(tf.name, "/tf_static");
        let points = RosTopic::of(Stream::Points, Some("/kinect/A")).unwrap();
        assert_eq!(points.name, "/kinect/A/points");
        assert!(tf.publisher_token(0, "z", 1).ends_with("/:1:,1:,:,:,,"));
        assert!(RosTopic::of(Stream::Status, None).is_none());
        assert!(RosTopic::of(Stream::RawDepth, None).is_none());
    }

    #[test]
    fn the_attachment_is_sequence_time_and_a_sized_gid() {
        let gid = gid(&[1, 2, 3], 9);
        let a = attachment(5, 1_000, &gid);
        assert_eq!(&a[..8], &5i64.to_le_bytes());
        assert_eq!(&a[8..16], &1_000i64.to_le_bytes());
        assert_eq!(a[16], 16);
        assert_eq!(&a[17..20], &[1, 2, 3]);
        assert_eq!(&a[25..], &9u64.to_le_bytes());
    }
}
