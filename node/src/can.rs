//! The CAN edge: conversions between the codecs' [`Frame`] and the `socketcan` crate's
//! frames, used by the `can-bridge` and `virtual-drive` binaries.

use can_bridge::Frame;
use socketcan::{CanDataFrame, CanFrame, CanRemoteFrame, EmbeddedFrame, Id, StandardId};

/// A received frame as a codec frame; `None` for error frames and extended ids (not
/// CANSimple).
pub fn from_socketcan(f: &CanFrame) -> Option<Frame> {
    let Id::Standard(id) = f.id() else { return None };
    match f {
        CanFrame::Data(d) => Some(Frame::data(id.as_raw(), d.data())),
        CanFrame::Remote(r) => Some(Frame::remote(id.as_raw(), r.dlc() as u8)),
        CanFrame::Error(_) => None,
    }
}

/// A codec frame, ready to write.
pub fn to_socketcan(f: &Frame) -> CanFrame {
    let id = StandardId::new(f.id).expect("codec ids are 11-bit");
    if f.rtr {
        CanFrame::Remote(CanRemoteFrame::new_remote(id, f.len as usize).expect("dlc ≤ 8"))
    } else {
        CanFrame::Data(CanDataFrame::new(id, f.payload()).expect("≤ 8 bytes"))
    }
}

/// How to bring `interface` up, for the error of a socket that could not be opened: a
/// virtual interface (`vcan…`) is made, a real one gets its bit rate.
pub fn bring_up_hint(interface: &str) -> String {
    if interface.starts_with("vcan") {
        format!("is it there? `sudo modprobe vcan && sudo ip link add dev {interface} type vcan && sudo ip link set up {interface}`")
    } else {
        format!(
            "is it up? `sudo ip link set {interface} up type can bitrate 1000000`, or deploy/network/80-can0.network"
        )
    }
}

#[cfg(test)]
mod hint_tests {
    #[test]
    fn a_virtual_interface_is_made_and_a_real_one_given_its_bit_rate() {
        let v = super::bring_up_hint("vcan0");
        assert!(v.contains("ip link add dev vcan0 type vcan") && !v.contains("bitrate"), "{v}");
        let c = super::bring_up_hint("can1");
        assert!(c.contains("ip link set can1 up type can bitrate 1000000"), "{c}");
    }
}
