//! The one ingest path: every message of a run becomes a [`Sample`] once — decoded
//! from the wire by its key's topic, or built from a typed message in process — and
//! that sample feeds the trace recorder and the MCAP writer alike.

use proto::keys::{parse_key, Keys};
use proto::{AnyMessage, DecodeError};

/// A message of a run: the key it came on, its payload bytes, and what they are.
#[derive(Debug)]
pub struct Sample {
    pub key: String,
    pub payload: Vec<u8>,
    pub decoded: Decoded,
    /// When the recorder received it (CLOCK_MONOTONIC); for a copy from the plant
    /// side's tap, when the plant side put or got it (the same clock); 0 for a message
    /// made in process.
    pub received_ns: u64,
}

/// What a sample's payload turned out to be.
#[derive(Debug)]
pub enum Decoded {
    Message(AnyMessage),
    /// The key is not a data key of this protocol version ([`parse_key`]).
    UnknownKey,
    /// The key is known, the payload is not a message of its topic.
    Malformed(DecodeError),
}

impl Sample {
    /// A sample as it arrived, decoded by its key's topic.
    pub fn from_wire(key: &str, payload: Vec<u8>) -> Self {
        Self::received_at(key, payload, rig_node::monotonic_ns())
    }

    /// A sample that was received (or, from the tap, put or got) at `received_ns`.
    pub fn received_at(key: &str, payload: Vec<u8>, received_ns: u64) -> Self {
        let decoded = match parse_key(key) {
            None => Decoded::UnknownKey,
            Some(k) => match AnyMessage::decode(k.topic, &payload) {
                Ok(m) => Decoded::Message(m),
                Err(e) => Decoded::Malformed(e),
            },
        };
        Self { key: key.to_owned(), payload, decoded, received_ns }
    }

    /// A message made in this process, on `keys`' key for its topic; encoded once, for
    /// the recording's raw channel.
    pub fn from_message(keys: &Keys, msg: impl Into<AnyMessage>) -> Self {
        let msg = msg.into();
        Self { key: keys.key(msg.topic()), payload: msg.encode(), decoded: Decoded::Message(msg), received_ns: 0 }
    }

    pub fn message(&self) -> Option<&AnyMessage> {
        match &self.decoded {
            Decoded::Message(m) => Some(m),
            _ => None,
        }
    }
}

/// Samples that were not messages, counted (and reported in the run's summary),
/// never taken as fine.
#[derive(Debug, Default, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Rejected {
    /// Samples on a key that is no topic of this protocol version.
    pub unknown_keys: u64,
    pub malformed: u64,
    /// The malformed ones by key: junk on any key of the robot is counted here.
    #[serde(default)]
    pub malformed_by_key: std::collections::BTreeMap<String, u64>,
}

impl Rejected {
    pub fn count(&mut self, s: &Sample) {
        match s.decoded {
            Decoded::Message(_) => {}
            Decoded::UnknownKey => self.unknown_keys += 1,
            Decoded::Malformed(_) => {
                self.malformed += 1;
                *self.malformed_by_key.entry(s.key.clone()).or_default() += 1;
            }
        }
    }

    /// Logs the counts, if any.
    pub fn report(&self) {
        if *self != Self::default() {
            tracing::warn!(
                unknown_keys = self.unknown_keys,
                malformed = self.malformed,
                "recorder dropped samples that were no message of the protocol"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{ClockKind, EStop, Header, Role, SenderId};

    fn estop() -> EStop {
        let sender = SenderId { role: Role::Tool, instance: 1 };
        EStop { header: Header { seq: 3, stamp_ns: 5, clock: ClockKind::Monotonic, sender }, engaged: true }
    }

    #[test]
    fn a_message_made_here_and_one_from_the_wire_are_the_same_sample() {
        let keys = Keys::new("bot").unwrap();
        let here = Sample::from_message(&keys, estop());
        let wire = Sample::from_wire(&keys.estop(), proto::encode(&estop()));
        assert_eq!(here.key, wire.key);
        assert_eq!(here.payload, wire.payload);
        assert_eq!(here.message(), Some(&AnyMessage::EStop(estop())));
        assert_eq!(wire.message(), here.message());
    }

    #[test]
    fn unknown_keys_and_malformed_payloads_are_counted_apart() {
        let keys = Keys::new("bot").unwrap();
        let mut r = Rejected::default();
        for s in [
            Sample::from_wire("rig/v3/bot/estopp", proto::encode(&estop())),
            Sample::from_wire(&keys.state(), proto::encode(&estop())),
            Sample::from_wire(&keys.estop(), vec![]),
            Sample::from_wire(&keys.sim_control(), vec![0xFF]),
            Sample::from_wire(&keys.estop(), proto::encode(&estop())),
        ] {
            r.count(&s);
        }
        let by_key = [(keys.state(), 1), (keys.estop(), 1), (keys.sim_control(), 1)].into_iter().collect();
        assert_eq!(r, Rejected { unknown_keys: 1, malformed: 3, malformed_by_key: by_key });
    }
}
