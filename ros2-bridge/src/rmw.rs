//! What rmw_zenoh_cpp 0.2.x (the Zenoh RMW of ROS 2 Jazzy) puts on the wire, and the
//! zenoh-bridge-ros2dds mapping (docs/src/ros2.md, "On the wire"):
//!
//! - data key `<domain>/<topic without its leading />/<pkg>::msg::dds_::<Type>_/<hash>`;
//! - a liveliness token per node and per publisher or subscription, under `@ros2_lv`;
//! - a 33-byte attachment on every sample: sequence number and source timestamp
//!   (i64, little-endian), then the 16-byte GID after its length byte.
//!
//! With zenoh-bridge-ros2dds the key is the topic without its leading `/` and samples
//! carry no attachment.

use crate::msg::RosMessage;

/// A ROS 2 type: its name, its DDS name and its RIHS01 type hash (REP-2016), which is
/// part of the key: a publisher and a subscription of different hashes never meet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    pub name: &'static str,
    pub hash: &'static str,
}

/// The RIHS01 hashes of the Jazzy definitions (`tests/ros2_check.py` holds them
/// against the `rosbags` package's computation).
pub const TYPES: [RosType; 5] = [
    RosType {
        name: "nav_msgs/msg/Odometry",
        hash: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    },
    RosType {
        name: "tf2_msgs/msg/TFMessage",
        hash: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    },
    RosType {
        name: "sensor_msgs/msg/JointState",
        hash: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
    },
    RosType {
        name: "geometry_msgs/msg/Twist",
        hash: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    },
    RosType {
        name: "geometry_msgs/msg/TwistStamped",
        hash: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    },
];

impl RosType {
    /// The type of message `M`.
    pub fn of<M: RosMessage>() -> RosType {
        *TYPES.iter().find(|t| t.name == M::TYPE).expect("every RosMessage has its type in TYPES")
    }

    /// `pkg::msg::dds_::Name_`, the name rmw_zenoh keys by.
    pub fn dds_name(&self) -> String {
        let mut parts = self.name.split('/');
        let (pkg, kind, name) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""), parts.next().unwrap_or(""));
        format!("{pkg}::{kind}::dds_::{name}_")
    }
}

/// Which Zenoh mapping of ROS 2 to speak.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mapping {
    /// rmw_zenoh_cpp (ROS 2 Jazzy with `RMW_IMPLEMENTATION=rmw_zenoh_cpp`).
    RmwZenoh { domain_id: u32 },
    /// zenoh-bridge-ros2dds in front of a DDS ROS 2.
    Ros2Dds,
}

/// A topic name checked for ROS 2: absolute, of `[A-Za-z0-9_/]`, no `//`, no
/// trailing `/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicName(String);

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{name:?} is no absolute ROS 2 topic name (/ then [A-Za-z0-9_] tokens separated by /)")]
pub struct InvalidTopicName {
    pub name: String,
}

impl TopicName {
    pub fn new(name: &str) -> Result<Self, InvalidTopicName> {
        let err = || InvalidTopicName { name: name.to_owned() };
        let rest = name.strip_prefix('/').ok_or_else(err)?;
        let tokens_ok = rest.split('/').all(|t| {
            !t.is_empty()
                && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                && !t.starts_with(|c: char| c.is_ascii_digit())
        });
        if !tokens_ok {
            return Err(err());
        }
        Ok(Self(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// The key expression samples of `ty` on `topic` travel on.
pub fn data_key(mapping: Mapping, topic: &TopicName, ty: &RosType) -> String {
    let bare = topic.0.trim_start_matches('/');
    match mapping {
        Mapping::RmwZenoh { domain_id } => format!("{domain_id}/{bare}/{}/{}", ty.dds_name(), ty.hash),
        Mapping::Ros2Dds => bare.to_owned(),
    }
}

/// rmw_zenoh's mangling of a name in a liveliness token: `/` becomes `%`, and an
/// empty name is `%`.
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_owned()
    } else {
        name.replace('/', "%")
    }
}

/// Which kind of entity a liveliness token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    Node,
    Publisher,
    Subscription,
}

impl EntityKind {
    const fn code(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// The quality of service of an entity, as its liveliness token states it:
/// `reliability:durability:history,depth:deadline:lifespan:liveliness`, each
/// field empty where it is the system default. Reliable, volatile, keep last.
pub fn qos_string(depth: u32) -> String {
    format!("1:2:1,{depth}:,:,:,,")
}

/// The node this adapter is in the ROS 2 graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    pub domain_id: u32,
    /// The Zenoh session id, in hex as Zenoh prints it.
    pub zid: String,
    pub id: u32,
    pub namespace: String,
    pub name: String,
}

impl Node {
    /// `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<name>`.
    pub fn token(&self) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{}/NN/%/{}/{}",
            self.domain_id,
            self.zid,
            self.id,
            self.id,
            mangle(&self.namespace),
            self.name
        )
    }

    /// The token of entity `id` of this node: a publisher or a subscription of `ty`
    /// on `topic` with history `depth`.
    pub fn entity_token(&self, id: u32, kind: EntityKind, topic: &TopicName, ty: &RosType, depth: u32) -> String {
        format!(
            "@ros2_lv/{}/{}/{}/{id}/{}/%/{}/{}/{}/{}/{}/{}",
            self.domain_id,
            self.zid,
            self.id,
            kind.code(),
            mangle(&self.namespace),
            self.name,
            mangle(topic.as_str()),
            ty.dds_name(),
            ty.hash,
            qos_string(depth)
        )
    }
}

/// The attachment rmw_zenoh requires on every sample (it drops a sample without
/// one): 33 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Per publisher, from 1.
    pub sequence_number: i64,
    /// Nanoseconds since the Unix epoch.
    pub source_timestamp_ns: i64,
    pub source_gid: [u8; 16],
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("an rmw_zenoh attachment is 33 bytes (i64, i64, 16, 16-byte GID); got {len} bytes")]
pub struct InvalidAttachment {
    pub len: usize,
}

impl Attachment {
    pub const LEN: usize = 33;

    pub fn encode(&self) -> [u8; Self::LEN] {
        let mut out = [0u8; Self::LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        out[16] = 16; // the GID's length, as Zenoh's serializer writes a sequence
        out[17..].copy_from_slice(&self.source_gid);
        out
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, InvalidAttachment> {
        if bytes.len() != Self::LEN || bytes[16] != 16 {
            return Err(InvalidAttachment { len: bytes.len() });
        }
        let i64_at = |i: usize| i64::from_le_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
        let mut source_gid = [0u8; 16];
        source_gid.copy_from_slice(&bytes[17..]);
        Ok(Self { sequence_number: i64_at(0), source_timestamp_ns: i64_at(8), source_gid })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_domain_topic_dds_type_and_hash() {
        let topic = TopicName::new("/wheelbot/cmd_vel").unwrap();
        let twist = RosType::of::<crate::msg::Twist>();
        assert_eq!(twist.dds_name(), "geometry_msgs::msg::dds_::Twist_");
        assert_eq!(
            data_key(Mapping::RmwZenoh { domain_id: 0 }, &topic, &twist),
            "0/wheelbot/cmd_vel/geometry_msgs::msg::dds_::Twist_/\
             RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
        );
        assert_eq!(data_key(Mapping::Ros2Dds, &topic, &twist), "wheelbot/cmd_vel");
        for bad in ["odom", "/a//b", "/a/", "/1a", "/a b", ""] {
            assert!(TopicName::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn liveliness_tokens_mangle_names() {
        let node = Node { domain_id: 3, zid: "aac3178e".into(), id: 0, namespace: String::new(), name: "rig".into() };
        assert_eq!(node.token(), "@ros2_lv/3/aac3178e/0/0/NN/%/%/rig");
        let odom = RosType::of::<crate::msg::Odometry>();
        let t = node.entity_token(4, EntityKind::Publisher, &TopicName::new("/wheelbot/odom").unwrap(), &odom, 10);
        assert_eq!(
            t,
            format!(
                "@ros2_lv/3/aac3178e/0/4/MP/%/%/rig/%wheelbot%odom/nav_msgs::msg::dds_::Odometry_/{}/1:2:1,10:,:,:,,",
                odom.hash
            )
        );
    }

    #[test]
    fn attachments_round_trip_and_refuse_other_lengths() {
        let a = Attachment { sequence_number: 1, source_timestamp_ns: -2, source_gid: [7; 16] };
        let bytes = a.encode();
        assert_eq!(&bytes[..8], &[1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&bytes[8..16], &[0xFE, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF]);
        assert_eq!(bytes[16], 16);
        assert_eq!(Attachment::decode(&bytes), Ok(a));
        assert!(Attachment::decode(&bytes[..32]).is_err());
    }
}
