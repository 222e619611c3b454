//! PDO mapping (CiA 301 7.2.2): the objects a PDO carries, the SDO writes that
//! configure it in the standard order (disable, count 0, entries, count, enable), and
//! packing and unpacking its bytes by the mapping.

use super::sdo::SdoRequest;
use super::Object;

/// Which PDO, and which way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pdo {
    /// Received by the drive (the master's commands), 1 to 512.
    Rpdo(u16),
    /// Transmitted by the drive, 1 to 512.
    Tpdo(u16),
}

impl Pdo {
    /// The communication (0x1400/0x1800 + n − 1) and mapping (0x1600/0x1A00 + n − 1)
    /// parameter indices.
    pub fn parameter_indices(self) -> (u16, u16) {
        match self {
            Pdo::Rpdo(n) => (0x1400 + n - 1, 0x1600 + n - 1),
            Pdo::Tpdo(n) => (0x1800 + n - 1, 0x1A00 + n - 1),
        }
    }
}

/// One mapped object and its length in bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    pub object: Object,
    pub bits: u8,
}

impl Entry {
    /// The mapping parameter's value: index, sub-index, length (CiA 301 7.5.2.36).
    pub fn word(self) -> u32 {
        (u32::from(self.object.index) << 16) | (u32::from(self.object.sub) << 8) | u32::from(self.bits)
    }

    pub fn from_word(w: u32) -> Self {
        Self { object: Object::new((w >> 16) as u16, (w >> 8) as u8), bits: w as u8 }
    }
}

/// Why a mapping cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MappingError {
    #[error("PDO mapping of {bits} bits: a PDO carries at most 64")]
    TooLong { bits: u32 },
    #[error("PDO mapping entry {object} of {bits} bits: only whole bytes of 8 to 32 bits are supported")]
    Length { object: Object, bits: u8 },
    #[error("a PDO of {got} bytes, its mapping has {want}")]
    Size { got: usize, want: usize },
}

/// A PDO's mapping and COB-ID.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mapping {
    pub pdo: Pdo,
    pub cob_id: u16,
    /// CiA 301's transmission type: 0xFF event-driven (manufacturer), 1–240 every n-th SYNC.
    pub transmission_type: u8,
    pub entries: Vec<Entry>,
}

impl Mapping {
    pub fn new(pdo: Pdo, cob_id: u16, transmission_type: u8, entries: Vec<Entry>) -> Result<Self, MappingError> {
        for e in &entries {
            if !matches!(e.bits, 8 | 16 | 32) {
                return Err(MappingError::Length { object: e.object, bits: e.bits });
            }
        }
        let bits: u32 = entries.iter().map(|e| u32::from(e.bits)).sum();
        if bits > 64 {
            return Err(MappingError::TooLong { bits });
        }
        Ok(Self { pdo, cob_id, transmission_type, entries })
    }

    pub fn len_bytes(&self) -> usize {
        self.entries.iter().map(|e| usize::from(e.bits / 8)).sum()
    }

    /// The SDO writes that configure it, in the standard order: disable (bit 31 of the
    /// COB-ID), the transmission type, count 0, the entries, the count, enable.
    pub fn configuration(&self) -> Vec<SdoRequest> {
        let (comm, map) = self.pdo.parameter_indices();
        let write = |index: u16, sub: u8, data: Vec<u8>| SdoRequest::Download { object: Object::new(index, sub), data };
        let cob = u32::from(self.cob_id);
        let mut out = vec![
            write(comm, 1, (cob | 0x8000_0000).to_le_bytes().to_vec()),
            write(comm, 2, vec![self.transmission_type]),
            write(map, 0, vec![0]),
        ];
        for (i, e) in self.entries.iter().enumerate() {
            out.push(write(map, i as u8 + 1, e.word().to_le_bytes().to_vec()));
        }
        out.push(write(map, 0, vec![self.entries.len() as u8]));
        out.push(write(comm, 1, cob.to_le_bytes().to_vec()));
        out
    }

    /// The PDO's bytes for `values`, one per entry (little-endian, truncated to the
    /// entry's length: signed values are two's complement).
    pub fn pack(&self, values: &[i64]) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.len_bytes());
        for (e, v) in self.entries.iter().zip(values) {
            out.extend_from_slice(&v.to_le_bytes()[..usize::from(e.bits / 8)]);
        }
        out
    }

    /// The entries' values of a received PDO, each sign-extended if `signed` says so
    /// for its object.
    pub fn unpack(&self, data: &[u8], signed: impl Fn(Object) -> bool) -> Result<Vec<i64>, MappingError> {
        if data.len() != self.len_bytes() {
            return Err(MappingError::Size { got: data.len(), want: self.len_bytes() });
        }
        let mut at = 0;
        let mut out = Vec::with_capacity(self.entries.len());
        for e in &self.entries {
            let n = usize::from(e.bits / 8);
            let mut b = [0u8; 8];
            b[..n].copy_from_slice(&data[at..at + n]);
            let raw = u64::from_le_bytes(b);
            let shift = 64 - 8 * n as u32;
            out.push(if signed(e.object) { ((raw << shift) as i64) >> shift } else { raw as i64 });
            at += n;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::cia402::{CONTROLWORD, TARGET_VELOCITY};

    fn rpdo1() -> Mapping {
        let entries = vec![Entry { object: CONTROLWORD, bits: 16 }, Entry { object: TARGET_VELOCITY, bits: 32 }];
        Mapping::new(Pdo::Rpdo(1), 0x201, 0xFF, entries).unwrap()
    }

    #[test]
    fn a_mapping_is_configured_disable_count_zero_entries_count_enable() {
        let writes = rpdo1().configuration();
        let at = |i: usize| match &writes[i] {
            SdoRequest::Download { object, data } => (object.index, object.sub, data.clone()),
            other => panic!("{other:?}"),
        };
        assert_eq!(at(0), (0x1400, 1, vec![0x01, 0x02, 0x00, 0x80]), "COB-ID with bit 31: disabled");
        assert_eq!(at(1), (0x1400, 2, vec![0xFF]));
        assert_eq!(at(2), (0x1600, 0, vec![0]));
        assert_eq!(at(3), (0x1600, 1, vec![0x10, 0x00, 0x40, 0x60]), "0x60400010");
        assert_eq!(at(4), (0x1600, 2, vec![0x20, 0x00, 0xFF, 0x60]), "0x60FF0020");
        assert_eq!(at(5), (0x1600, 0, vec![2]));
        assert_eq!(at(6), (0x1400, 1, vec![0x01, 0x02, 0x00, 0x00]), "enabled");
        assert_eq!(writes.len(), 7);
        assert_eq!(Pdo::Tpdo(2).parameter_indices(), (0x1801, 0x1A01));
        assert_eq!(Entry::from_word(0x606C_0020), Entry { object: Object::new(0x606C, 0), bits: 32 });
    }

    #[test]
    fn pdos_pack_and_unpack_by_their_mapping() {
        let m = rpdo1();
        let bytes = m.pack(&[0x000F, -1000]);
        assert_eq!(bytes, [0x0F, 0x00, 0x18, 0xFC, 0xFF, 0xFF]);
        let signed = |o: Object| o == TARGET_VELOCITY;
        assert_eq!(m.unpack(&bytes, signed).unwrap(), [0x000F, -1000]);
        assert_eq!(m.unpack(&bytes[..5], signed), Err(MappingError::Size { got: 5, want: 6 }));
        let long = vec![Entry { object: TARGET_VELOCITY, bits: 32 }; 3];
        assert_eq!(Mapping::new(Pdo::Tpdo(1), 0x181, 1, long), Err(MappingError::TooLong { bits: 96 }));
        let odd = vec![Entry { object: CONTROLWORD, bits: 12 }];
        assert!(matches!(Mapping::new(Pdo::Tpdo(1), 0x181, 1, odd), Err(MappingError::Length { bits: 12, .. })));
    }
}
