//! A classic CAN frame with an 11-bit id, as the codecs see it: plain data, no socket.
//! The binaries convert to and from the `socketcan` crate's frames at the edge.

/// A classic CAN 2.0A frame (11-bit id, up to 8 bytes, or a remote request).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    /// 11-bit identifier.
    pub id: u16,
    /// Remote transmission request: `len` is the requested length, `data` unused.
    pub rtr: bool,
    pub len: u8,
    pub data: [u8; 8],
}

impl Frame {
    /// A data frame. `bytes` longer than 8 are a programming error.
    pub fn data(id: u16, bytes: &[u8]) -> Self {
        assert!(bytes.len() <= 8 && id <= 0x7FF, "a classic CAN frame");
        let mut data = [0; 8];
        data[..bytes.len()].copy_from_slice(bytes);
        Self { id, rtr: false, len: bytes.len() as u8, data }
    }

    /// A remote request for `len` bytes.
    pub fn remote(id: u16, len: u8) -> Self {
        Self { id, rtr: true, len: len.min(8), data: [0; 8] }
    }

    /// The data bytes: `len` of them, at most 8 (a `len` past 8 is no classic frame;
    /// the decoder refuses it).
    pub fn payload(&self) -> &[u8] {
        if self.rtr {
            &[]
        } else {
            &self.data[..usize::from(self.len.min(8))]
        }
    }
}
