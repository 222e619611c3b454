//! CANopen (CiA 301) and its drive profile (CiA 402), sans-IO: frames in and out,
//! time passed in (docs/src/canopen.md says what is implemented and what is not).
//!
//! * [`nmt`]: the NMT master's commands and the heartbeat consumer (boot-up and the
//!   node states on 0x700 + id, a producer that fell silent);
//! * [`sdo`]: the SDO client, expedited and segmented, every request with a timeout
//!   and bounded retries, abort codes decoded and named;
//! * [`pdo`]: a PDO mapping, the SDO writes that configure it in the standard order,
//!   and packing and unpacking by it;
//! * [`emcy`]: emergency messages, their error codes and register named;
//! * [`cia402`]: the statusword's states, the controlword's commands and the modes of
//!   operation;
//! * [`device`]: an emulated CiA 402 drive (one axis, or two on one node), for the
//!   bench and for CI.

pub mod cia402;
pub mod device;
pub mod emcy;
pub mod nmt;
pub mod pdo;
pub mod sdo;

/// A node id: 1 to 127.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

impl NodeId {
    pub fn new(id: u8) -> Option<Self> {
        (1..=127).contains(&id).then_some(Self(id))
    }

    pub fn get(self) -> u8 {
        self.0
    }
}

impl std::fmt::Display for NodeId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "node {}", self.0)
    }
}

/// An object of the object dictionary: index and sub-index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Object {
    pub index: u16,
    pub sub: u8,
}

impl Object {
    pub const fn new(index: u16, sub: u8) -> Self {
        Self { index, sub }
    }
}

impl std::fmt::Display for Object {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "0x{:04X}:{:02X}", self.index, self.sub)
    }
}

/// The function codes of the predefined connection set (CiA 301 7.3.5): COB-ID =
/// base + node id.
pub mod cob {
    pub const NMT: u16 = 0x000;
    pub const SYNC: u16 = 0x080;
    pub const EMCY: u16 = 0x080;
    pub const TPDO1: u16 = 0x180;
    pub const RPDO1: u16 = 0x200;
    pub const TPDO2: u16 = 0x280;
    pub const RPDO2: u16 = 0x300;
    pub const TPDO3: u16 = 0x380;
    pub const RPDO3: u16 = 0x400;
    pub const TPDO4: u16 = 0x480;
    pub const RPDO4: u16 = 0x500;
    pub const SDO_TX: u16 = 0x580;
    pub const SDO_RX: u16 = 0x600;
    pub const HEARTBEAT: u16 = 0x700;
}
