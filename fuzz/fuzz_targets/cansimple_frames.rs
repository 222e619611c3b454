//! The CANSimple decoder takes any frame (id, RTR flag, length, 8 data bytes) without
//! panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| fuzz_bodies::cansimple_frames(data));
