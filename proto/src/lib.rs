//! The rig's wire protocol, and nothing else.
//!
//! Every message that crosses a process boundary is defined here, together with its
//! encoding and the Zenoh key expression it travels on. A payload is one byte of
//! protocol major version ([`PROTOCOL_MAJOR`]) followed by the message in postcard.
//! The major version is also a segment of every key (`rig/v3/<robot>/...`), so peers
//! of different major versions never exchange samples; [`keys::version_of`] lets a
//! node notice and report such a peer instead of decoding it.
//!
//! Use: build a message, [`encode`] it, publish on the key from [`keys::Keys`]; on the
//! other side [`decode`] the bytes, which never panics and reports a typed
//! [`DecodeError`] for anything malformed. A recorder that sees every key takes it
//! apart with [`keys::parse_key`] and decodes by topic into an [`AnyMessage`].

mod any;
pub mod delay;
pub mod keys;
mod messages;

pub use any::AnyMessage;
pub use delay::{DelayHistogram, DelayMeter, LoopDelay};
pub use keys::Topic;
pub use messages::*;

use serde::{de::DeserializeOwned, Serialize};

/// Major version of the protocol. Bump on any incompatible change of a message.
/// 2: `ControllerTelemetry` carries the prediction horizon and the predicted pose.
/// 3: `ControllerTelemetry` says whether the wheel limits cut the command, and by how much.
pub const PROTOCOL_MAJOR: u8 = 3;

/// The schema of the Zenoh encoding every publication of `M` carries:
/// `rig.v3.RobotState` in `application/octet-stream;rig.v3.RobotState`
/// (proto/WIRE.md, "Zenoh encoding"). A reader can pick the decoder from it
/// without knowing the key space.
pub fn encoding_schema<M: Message>() -> String {
    format!("rig.v{PROTOCOL_MAJOR}.{}", M::NAME)
}

/// The MIME type of every publication's Zenoh encoding, before the schema.
pub const ENCODING_MIME: &str = "application/octet-stream";

/// Why bytes could not be decoded into a message.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    #[error("empty payload")]
    Empty,
    #[error("payload speaks protocol v{got}, this node speaks v{PROTOCOL_MAJOR}")]
    VersionMismatch { got: u8 },
    #[error("malformed {message} payload: {source}")]
    Malformed {
        message: &'static str,
        #[source]
        source: postcard::Error,
    },
    #[error("{count} trailing bytes after a {message} payload")]
    TrailingBytes { message: &'static str, count: usize },
}

/// A message of the protocol.
pub trait Message: Serialize + DeserializeOwned {
    /// Human-readable name, used in errors and logs.
    const NAME: &'static str;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
}

/// Encodes a message: protocol major version byte, then postcard.
pub fn encode<M: Message>(msg: &M) -> Vec<u8> {
    let mut out = vec![PROTOCOL_MAJOR];
    // Serialising plain structs of numbers and enums into a Vec cannot fail.
    postcard::to_io(msg, &mut out).expect("postcard serialisation into a Vec is infallible");
    out
}

/// Decodes a message. Never panics; every failure is a [`DecodeError`].
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let (&version, body) = bytes.split_first().ok_or(DecodeError::Empty)?;
    if version != PROTOCOL_MAJOR {
        return Err(DecodeError::VersionMismatch { got: version });
    }
    let (msg, rest) =
        postcard::take_from_bytes::<M>(body).map_err(|source| DecodeError::Malformed { message: M::NAME, source })?;
    if !rest.is_empty() {
        return Err(DecodeError::TrailingBytes { message: M::NAME, count: rest.len() });
    }
    Ok(msg)
}
