//! The bodies of the rig's fuzz targets, one function per target of `fuzz/` (the
//! cargo-fuzz crate, nightly only, whose targets call these). Each takes any bytes and
//! must not panic; `tests/corpora.rs` replays the committed corpora
//! (`fuzz/corpus/<target>/`) through them on the stable toolchain.

use can_bridge::canopen::{emcy, nmt, pdo, sdo, NodeId, Object};
use can_bridge::frame::Frame;
use proto::{AnyMessage, Topic};
use std::path::{Path, PathBuf};

/// A target's body: any bytes, no panic.
pub type Body = fn(&[u8]);

/// The targets, by name (the corpus directory of each), and their bodies.
pub const TARGETS: &[(&str, Body)] = &[
    ("proto_messages", proto_messages),
    ("cansimple_frames", cansimple_frames),
    ("config_loaders", config_loaders),
    ("canopen_frames", canopen_frames),
];

/// Every message type of the protocol decodes arbitrary bytes without panicking, and
/// what decodes encodes back to bytes that decode to the same message.
pub fn proto_messages(data: &[u8]) {
    for topic in Topic::ALL {
        if let Ok(m) = AnyMessage::decode(topic, data) {
            let again = AnyMessage::decode(topic, &m.encode()).expect("an encoded message decodes");
            // NaN fields compare unequal; compare the bytes instead.
            assert_eq!(again.encode(), m.encode(), "{topic}: re-encoding changed the message");
        }
    }
}

/// A frame from fuzz bytes: id (2, little-endian, 11 bits), RTR flag, length, 8 data
/// bytes; `None` under 12 bytes.
pub fn frame(data: &[u8]) -> Option<Frame> {
    if data.len() < 12 {
        return None;
    }
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&data[4..12]);
    Some(Frame { id: u16::from_le_bytes([data[0], data[1]]) & 0x7FF, rtr: data[2] & 1 == 1, len: data[3], data: bytes })
}

/// The CANSimple decoder takes any frame (id, RTR flag, length, 8 data bytes) without
/// panicking.
pub fn cansimple_frames(data: &[u8]) {
    if let Some(f) = frame(data) {
        let _ = can_bridge::odrive::decode(&f);
    }
}

/// The scenario (plant and controller sides), fuzzy-system, bridge-config and
/// delay-histogram loaders take any text without panicking: a bad text is an error.
pub fn config_loaders(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let file = Path::new("fuzz.toml");
    let _ = plant_sim::PlantConfig::from_text(file, text);
    let _ = params::scenario::check_sections(file, text);
    let _ = controller::config::fuzzy_from_text(file, text);
    let _ = can_bridge::config::BridgeConfig::from_text(file, text);
    let _ = plant_sim::parse_histogram(text);
    // The fuzzy system of a fuzzy controller is the same text.
    let same = |_: &Path| -> Result<(PathBuf, String), params::LoadError> { Ok((file.to_owned(), text.to_owned())) };
    for kind in proto::ControllerKind::ALL {
        let _ = controller::config::ControllerConfig::from_texts(file, text, kind, &same);
    }
}

/// The CANopen decoders take any sequence of frames without panicking: heartbeat,
/// NMT, EMCY, an SDO client mid-transfer (expedited and segmented, both ways), PDO
/// unpacking by a mapping, and the emulated drive's SDO server and PDOs; the bytes
/// are 12-byte frames one after another.
pub fn canopen_frames(data: &[u8]) {
    let node = NodeId::new(1).expect("node 1");
    let mut clients =
        [sdo::SdoClient::new(node, 1_000, 2), sdo::SdoClient::new(node, 1_000, 2), sdo::SdoClient::new(node, 1_000, 2)];
    let o = Object::new(0x6041, 0);
    let _ = clients[0].start(sdo::SdoRequest::Upload { object: o }, 0);
    let _ = clients[1].start(sdo::SdoRequest::Download { object: o, data: vec![1, 2] }, 0);
    let _ = clients[2].start(sdo::SdoRequest::Download { object: o, data: vec![7; 20] }, 0);
    let entry = |index, sub, bits| pdo::Entry { object: Object::new(index, sub), bits };
    let mapping = pdo::Mapping::new(pdo::Pdo::Tpdo(1), 0x181, 0xFF, vec![entry(0x6041, 0, 16), entry(0x606C, 0, 32)])
        .expect("a mapping");
    let p = can_bridge::canopen::device::DeviceParams {
        channels: 2,
        heartbeat_ms: 100,
        velocity_time_constant_s: 0.01,
        accel_limit_counts_s2: 1e6,
        counts_s_per_unit: 1.0,
        actual_counts_s_per_unit: 1.0,
    };
    let mut device = can_bridge::canopen::device::VirtualCia402::new(node, p);
    device.poll(0);
    for (k, chunk) in data.chunks(12).enumerate() {
        let Some(f) = frame(chunk) else { break };
        let now = k as u64 * 500;
        let _ = nmt::decode_heartbeat(&f);
        let _ = nmt::NmtCommand::decode(&f);
        if let Some(Ok(e)) = emcy::decode(&f) {
            let _ = e.to_string();
        }
        for c in &mut clients {
            let step = c.on_frame(&f, now);
            if let Some(Err(e)) = step.done {
                let _ = e.to_string();
            }
            let _ = c.poll(now);
        }
        let _ = mapping.unpack(f.payload(), |o| o.index != 0x6041);
        let _ = device.handle_frame(&f, now);
        let _ = device.poll(now);
    }
}
