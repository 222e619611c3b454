//! The ROS 2 messages the adapter speaks, field for field as their `.msg` files
//! define them (ROS 2 Jazzy), and their CDR encoding: the 4-byte encapsulation
//! header `00 01 00 00` (CDR, little-endian), then the fields, each aligned to its
//! own size from the end of the header; a string is a u32 length counting its NUL,
//! the bytes and the NUL; a sequence a u32 count, then the elements; a fixed array
//! just its elements.

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// A time of `ns` nanoseconds (saturating at the i32 seconds of ROS 2 time).
    pub fn from_ns(ns: u64) -> Self {
        let sec = (ns / 1_000_000_000).min(i32::MAX as u64) as i32;
        Self { sec, nanosec: (ns % 1_000_000_000) as u32 }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3` (and `Point`, which has the same fields).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quaternion {
    /// The rotation by `theta_rad` about z.
    pub fn yaw(theta_rad: f64) -> Self {
        let (s, c) = (theta_rad / 2.0).sin_cos();
        Self { x: 0.0, y: 0.0, z: s, w: c }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

/// A row-major 6×6 covariance, `float64[36]`: a fixed array, written without a count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Serialize for Covariance {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut out = [0.0; 36];
                for (i, v) in out.iter_mut().enumerate() {
                    *v = seq.next_element()?.ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(out))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TwistStamped {
    pub header: Header,
    pub twist: Twist,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// Why bytes are not a CDR message of the type asked for.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error("{0} bytes: shorter than the 4-byte encapsulation header")]
    NoHeader(usize),
    #[error("encapsulation {0:02x} {1:02x}: only CDR (00 00 big-endian, 00 01 little-endian) is read")]
    Encapsulation(u8, u8),
    #[error("malformed {ty}: {source}")]
    Malformed {
        ty: &'static str,
        #[source]
        source: cdr_encoding::Error,
    },
    #[error("{count} bytes after a {ty}")]
    Trailing { ty: &'static str, count: usize },
}

/// A message with its ROS 2 type.
pub trait RosMessage: Serialize + for<'de> Deserialize<'de> {
    /// `package/msg/Name`.
    const TYPE: &'static str;
}

macro_rules! ros_type {
    ($($t:ty => $name:literal),* $(,)?) => {$(
        impl RosMessage for $t { const TYPE: &'static str = $name; }
    )*};
}

ros_type!(
    Odometry => "nav_msgs/msg/Odometry",
    TfMessage => "tf2_msgs/msg/TFMessage",
    JointState => "sensor_msgs/msg/JointState",
    Twist => "geometry_msgs/msg/Twist",
    TwistStamped => "geometry_msgs/msg/TwistStamped",
);

/// CDR little-endian with its encapsulation header.
pub fn encode<M: RosMessage>(m: &M) -> Vec<u8> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    // Plain structs of numbers, strings and sized sequences always serialise.
    out.extend(cdr_encoding::to_vec::<M, byteorder::LittleEndian>(m).expect("CDR serialisation of a ROS message"));
    out
}

/// Decodes CDR (either byte order) into `M`; never panics. Up to 3 bytes of padding
/// after the message are allowed (publishers pad to a multiple of 4).
pub fn decode<M: RosMessage>(bytes: &[u8]) -> Result<M, CdrError> {
    if bytes.len() < 4 {
        return Err(CdrError::NoHeader(bytes.len()));
    }
    let body = &bytes[4..];
    let malformed = |source| CdrError::Malformed { ty: M::TYPE, source };
    let (m, used) = match (bytes[0], bytes[1]) {
        (0x00, 0x01) => cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(body).map_err(malformed)?,
        (0x00, 0x00) => cdr_encoding::from_bytes::<M, byteorder::BigEndian>(body).map_err(malformed)?,
        (a, b) => return Err(CdrError::Encapsulation(a, b)),
    };
    let rest = body.len() - used;
    if rest > 3 {
        return Err(CdrError::Trailing { ty: M::TYPE, count: rest });
    }
    Ok(m)
}
