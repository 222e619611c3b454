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
