//! The CANSimple decoder takes any frame (id, RTR flag, length, 8 data bytes) without
//! panicking.
#![no_main]

use can_bridge::frame::Frame;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 12 {
        return;
    }
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&data[4..12]);
    let frame = Frame {
        id: u16::from_le_bytes([data[0], data[1]]) & 0x7FF,
        rtr: data[2] & 1 == 1,
        len: data[3],
        data: bytes,
    };
    let _ = can_bridge::odrive::decode(&frame);
});
