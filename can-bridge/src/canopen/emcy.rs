//! Emergency messages (CiA 301 7.2.7): 0x80 + id, the error code, the error register
//! (object 0x1001) and five manufacturer-specific bytes; the codes CiA 301 and CiA 402
//! define, named.

use super::{cob, NodeId};
use crate::Frame;

/// A decoded EMCY.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emcy {
    pub node: NodeId,
    /// 0x0000: error reset or no error.
    pub code: u16,
    pub register: u8,
    pub manufacturer: [u8; 5],
}

impl Emcy {
    /// Whether this EMCY says the errors are gone (code 0x0000).
    pub fn is_reset(&self) -> bool {
        self.code == 0
    }

    pub fn frame(&self) -> Frame {
        let [lo, hi] = self.code.to_le_bytes();
        let m = self.manufacturer;
        Frame::data(cob::EMCY + u16::from(self.node.get()), &[lo, hi, self.register, m[0], m[1], m[2], m[3], m[4]])
    }
}

impl std::fmt::Display for Emcy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} EMCY 0x{:04X} ({}), error register 0x{:02X}",
            self.node,
            self.code,
            code_name(self.code),
            self.register
        )
    }
}

/// Why an EMCY frame was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EmcyError {
    #[error("an EMCY is 8 bytes, this one has {0}")]
    Length(usize),
}

/// An EMCY frame's contents; `None` for frames that are no EMCY (SYNC, 0x80 itself, is
/// not one), an error for a malformed one.
pub fn decode(f: &Frame) -> Option<Result<Emcy, EmcyError>> {
    let node = f.id.checked_sub(cob::EMCY).filter(|n| (1..=127).contains(n))?;
    let node = NodeId::new(node as u8)?;
    if f.rtr {
        return None;
    }
    Some(match f.payload() {
        [lo, hi, register, m @ ..] if m.len() == 5 => Ok(Emcy {
            node,
            code: u16::from_le_bytes([*lo, *hi]),
            register: *register,
            manufacturer: [m[0], m[1], m[2], m[3], m[4]],
        }),
        other => Err(EmcyError::Length(other.len())),
    })
}

/// Error codes of CiA 301 table 21 and CiA 402 (drive and motion), most specific first.
const CODES: &[(u16, u16, &str)] = &[
    (0x0000, 0xFFFF, "error reset or no error"),
    (0x2310, 0xFFFF, "continuous over-current"),
    (0x2320, 0xFFFF, "short circuit at outputs"),
    (0x3210, 0xFFFF, "DC link over-voltage"),
    (0x3220, 0xFFFF, "DC link under-voltage"),
    (0x4210, 0xFFFF, "excess temperature device"),
    (0x4310, 0xFFFF, "excess temperature drive"),
    (0x5441, 0xFFFF, "enable input inactive"),
    (0x7121, 0xFFFF, "motor blocked"),
    (0x7305, 0xFFFF, "incremental sensor 1 fault"),
    (0x8110, 0xFFFF, "CAN overrun (objects lost)"),
    (0x8120, 0xFFFF, "CAN in error passive mode"),
    (0x8130, 0xFFFF, "life guard error or heartbeat error"),
    (0x8140, 0xFFFF, "recovered from bus off"),
    (0x8150, 0xFFFF, "CAN-ID collision"),
    (0x8210, 0xFFFF, "PDO not processed due to length error"),
    (0x8220, 0xFFFF, "PDO length exceeded"),
    (0x8250, 0xFFFF, "RPDO timeout"),
    (0x8611, 0xFFFF, "following error"),
    (0x8612, 0xFFFF, "reference limit"),
    (0x1000, 0xFF00, "generic error"),
    (0x2000, 0xF000, "current"),
    (0x3000, 0xF000, "voltage"),
    (0x4000, 0xF000, "temperature"),
    (0x5000, 0xF000, "device hardware"),
    (0x6000, 0xF000, "device software"),
    (0x7000, 0xFF00, "additional modules"),
    (0x8000, 0xF000, "monitoring"),
    (0x9000, 0xFF00, "external error"),
    (0xF000, 0xFF00, "additional functions"),
    (0xFF00, 0xFF00, "device specific"),
];

/// The name of an EMCY error code: its own where CiA 301/402 name it, else its class.
pub fn code_name(code: u16) -> &'static str {
    CODES.iter().find(|(c, mask, _)| code & mask == *c).map_or("an error code CiA 301 does not define", |(_, _, n)| n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_emcy_decodes_to_its_code_register_and_bytes_and_is_named() {
        let f = Frame::data(0x081, &[0x10, 0x23, 0x03, 1, 2, 3, 4, 5]);
        let e = decode(&f).unwrap().unwrap();
        assert_eq!((e.node.get(), e.code, e.register, e.manufacturer), (1, 0x2310, 0x03, [1, 2, 3, 4, 5]));
        assert_eq!(e.frame(), f);
        assert!(e.to_string().contains("0x2310 (continuous over-current)"), "{e}");
        assert_eq!(code_name(0x8130), "life guard error or heartbeat error");
        assert_eq!(code_name(0x2399), "current", "the class of an unnamed code");
        assert_eq!(code_name(0xFF42), "device specific");
        assert_eq!(code_name(0x0001), "an error code CiA 301 does not define");
        assert!(decode(&Frame::data(0x081, &[0, 0, 0, 0, 0, 0, 0, 0])).unwrap().unwrap().is_reset());
    }

    #[test]
    fn sync_and_short_frames_are_not_emcys() {
        assert_eq!(decode(&Frame::data(0x080, &[])), None, "SYNC");
        assert_eq!(decode(&Frame::data(0x081, &[0x10, 0x23])), Some(Err(EmcyError::Length(2))));
        assert_eq!(decode(&Frame::data(0x100, &[0; 8])), None);
    }
}
